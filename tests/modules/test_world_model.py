"""Tests of the two-stream world-model factory (veorl_torchrl.modules.world_model)."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules import (
    RSSM,
    ConvDecoder,
    ConvEncoder,
    MLPDecoder,
    MLPEncoder,
    VeoRLWorldModel,
    make_rssm,
    make_world_model,
)

SMALL = dict(deter_dim=12, hidden_dim=8, stoch_dim=4, num_classes=3, num_codes=5, units=8, ban_hidden=8)


def _pixel_model(**kwargs):
    args = dict(action_dim=2, image_size=32, cnn_depth=4, **SMALL)
    args.update(kwargs)
    return make_world_model(**args)


@pytest.mark.parametrize(("projection", "code_dim"), [("identity", None), ("mlp", 3)])
def test_trunk_and_plan_are_two_instances_of_one_class(projection, code_dim):
    wm = _pixel_model(ban_projection=projection, code_dim=code_dim or 8)
    assert isinstance(wm, VeoRLWorldModel)
    assert type(wm.trunk) is type(wm.plan) is RSSM
    assert wm.trunk is not wm.plan
    assert wm.trunk.action_dim == wm.action_dim == 2
    expected = 2 * wm.encoder.out_features if projection == "identity" else code_dim
    assert wm.ban.code_dim == expected
    assert wm.plan.action_dim == wm.ban.code_dim
    assert wm.trunk.embed_dim == wm.plan.embed_dim == wm.encoder.out_features
    assert wm.trunk.feature_dim == wm.plan.feature_dim
    assert wm.behavior_head.code_dim == wm.ban.code_dim
    assert wm.behavior_head.num_codes == 5


def test_shared_encoder_and_decoder_by_default():
    wm = _pixel_model()
    assert wm.ban_encoder is wm.encoder
    assert wm.plan_decoder is wm.decoder
    assert wm.discount_head is None


def test_separate_encoder_and_decoder_start_equal_but_distinct():
    wm = _pixel_model(separate_ban_encoder=True, separate_plan_decoder=True, discount_head=True)
    assert wm.discount_head is not None
    for a, b in ((wm.encoder, wm.ban_encoder), (wm.decoder, wm.plan_decoder)):
        assert a is not b
        sa, sb = a.state_dict(), b.state_dict()
        assert sa.keys() == sb.keys()
        for key in sa:
            assert torch.equal(sa[key], sb[key]), key
            assert sa[key].data_ptr() != sb[key].data_ptr(), key
    with torch.no_grad():
        next(wm.ban_encoder.parameters()).add_(1.0)
    assert not torch.equal(next(wm.ban_encoder.parameters()), next(wm.encoder.parameters()))


def test_vector_observations_build_mlps():
    wm = make_world_model(action_dim=3, obs_type="vector", obs_dim=7, **SMALL)
    assert isinstance(wm.encoder, MLPEncoder)
    assert isinstance(wm.decoder, MLPDecoder)
    assert wm.encoder.out_features == 8
    obs = torch.randn(2, 4, 7)
    embed = wm.encoder(obs)
    post = wm.trunk.observe(embed, torch.randn(2, 4, 3))
    assert wm.decoder(wm.trunk.feature(post)).shape == (2, 4, 7)
    with pytest.raises(ValueError, match="obs_dim"):
        make_world_model(action_dim=3, obs_type="vector", **SMALL)
    with pytest.raises(ValueError, match="obs_type"):
        make_world_model(action_dim=3, obs_type="audio", **SMALL)


@pytest.mark.parametrize("separate", [False, True])
def test_parameter_groups_list_each_parameter_once(separate):
    wm = _pixel_model(separate_ban_encoder=separate, separate_plan_decoder=separate, discount_head=True)
    groups = wm.parameter_groups()
    flat = [id(p) for params in groups.values() for p in params]
    assert len(flat) == len(set(flat))
    assert set(flat) == {id(p) for p in wm.parameters()}
    assert {"encoder", "ban", "trunk", "plan", "decoder", "reward_head", "behavior_head"} <= set(groups)
    if separate:
        assert len(groups["ban_encoder"]) == len(groups["encoder"]) > 0
        assert len(groups["plan_decoder"]) == len(groups["decoder"]) > 0
    else:
        assert groups.get("ban_encoder", []) == [] and groups.get("plan_decoder", []) == []


@pytest.mark.parametrize("stoch_type", ["gaussian", "categorical"])
def test_small_images_run_end_to_end(stoch_type):
    wm = _pixel_model(image_size=32, cnn_depth=8, stoch_type=stoch_type)
    assert isinstance(wm.encoder, ConvEncoder) and isinstance(wm.decoder, ConvDecoder)
    pixels = torch.randint(0, 256, (2, 3, 3, 32, 32), dtype=torch.uint8)
    embed = wm.encoder(pixels)
    assert embed.shape == (2, 3, wm.encoder.out_features)
    post = wm.trunk.observe(embed, torch.randn(2, 3, 2))
    features = wm.trunk.feature(post)
    recon = wm.decoder(features)
    assert recon.shape == (2, 3, 3, 32, 32)
    assert wm.reward_head(features).shape == (2, 3)
    ban = wm.ban(wm.ban_encoder(pixels))
    plan = wm.plan.observe(embed[:, 1:], ban["quantized"])
    assert wm.plan_decoder(wm.plan.feature(plan)).shape == (2, 2, 3, 32, 32)
    loss = recon.float().pow(2).mean() + wm.plan.feature(plan).pow(2).mean()
    loss.backward()
    assert next(wm.encoder.parameters()).grad is not None


def test_64px_default_encoder_gives_1024_features():
    wm = make_world_model(action_dim=2, image_size=64, cnn_depth=32, **SMALL)
    assert wm.encoder.out_features == 1024
    assert wm.decoder(torch.randn(1, wm.trunk.feature_dim)).shape == (1, 3, 64, 64)


def test_encoder_kernel_3_reads_the_paper_table_as_3x3_convs():
    wm = make_world_model(action_dim=2, image_size=64, cnn_depth=32, encoder_kernel=3, **SMALL)
    convs = [m for m in wm.encoder.modules() if isinstance(m, torch.nn.Conv2d)]
    assert [c.kernel_size for c in convs] == [(3, 3)] * 4 and all(c.stride == (2, 2) for c in convs)
    assert wm.encoder.out_features == 256 * 3 * 3  # 64 -> 31 -> 15 -> 7 -> 3
    assert wm.encoder(torch.zeros(2, 3, 64, 64, dtype=torch.uint8)).shape == (2, 2304)


def test_make_rssm_passes_sizes():
    rssm = make_rssm(action_dim=3, embed_dim=5, deter_dim=7, hidden_dim=6, stoch_dim=2, stoch_type="categorical")
    assert (rssm.action_dim, rssm.embed_dim, rssm.deter_dim) == (3, 5, 7)
    assert rssm.stoch_size == 2 * 32


def test_world_model_rejects_different_rssm_classes():
    class OtherRSSM(RSSM):
        pass

    wm = _pixel_model()
    other = OtherRSSM(action_dim=wm.ban.code_dim, embed_dim=wm.encoder.out_features, deter_dim=12, hidden_dim=8)
    with pytest.raises(TypeError, match="same RSSM class"):
        VeoRLWorldModel(
            encoder=wm.encoder,
            ban_encoder=wm.encoder,
            ban=wm.ban,
            trunk=wm.trunk,
            plan=other,
            decoder=wm.decoder,
            plan_decoder=wm.decoder,
            reward_head=wm.reward_head,
            behavior_head=wm.behavior_head,
        )
