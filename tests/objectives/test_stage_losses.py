"""Stage-1 and stage-2 world-model losses: outputs, gradient routing, masking, keys and bad input."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.objectives import (
    BehaviorAbstractionLoss,
    MMDLoss,
    PlanNetLoss,
    TrunkLoss,
    TwoStreamWorldModelLoss,
    VQLoss,
)
from veorl_torchrl.objectives.sequence_terms import PlanSequence, plan_sequence_terms
from veorl_torchrl.testing.tiny_models import tiny_world_model

SIZE = 32
ACTION_DIM = 3


def small_world_model(**kwargs):
    return tiny_world_model(kwargs.pop("action_dim", ACTION_DIM), **kwargs)


def pixels(*shape):
    return torch.randint(0, 256, (*shape, 3, SIZE, SIZE), dtype=torch.uint8)


def batch(b=2, t=6, window=9, source=5, action_dim=ACTION_DIM):
    is_init = torch.zeros(b, t, dtype=torch.bool)
    is_init[:, 0] = True
    target = TensorDict(
        pixels=pixels(b, t),
        action=torch.rand(b, t, action_dim) * 2 - 1,
        reward=torch.randn(b, t),
        is_init=is_init,
        batch_size=[b, t],
    )
    return TensorDict(
        {
            "target": target,
            "target_window": TensorDict(pixels=pixels(b, window), batch_size=[b, window]),
            "source": TensorDict(pixels=pixels(b, source), batch_size=[b, source]),
        },
        batch_size=[],
    )


def total(out):
    return sum(v for k, v in out.items() if k.startswith("loss_"))


def grads(module, loss):
    """Gradient norm per parameter of ``module`` (0 for parameters that get no gradient)."""
    params = [p for p in module.parameters() if p.requires_grad]
    got = torch.autograd.grad(loss, params, allow_unused=True, retain_graph=True)
    return [0.0 if g is None else float(g.norm()) for g in got]


def reaches(module, loss):
    return any(g > 0 for g in grads(module, loss))


@pytest.fixture
def wm():
    return small_world_model()


LOSSES = {
    "stage1": lambda wm: BehaviorAbstractionLoss(wm),
    "stage2": lambda wm: TwoStreamWorldModelLoss(wm),
    "trunk": lambda wm: TrunkLoss(wm),
    "plan": lambda wm: PlanNetLoss(wm),
    "vq": lambda wm: VQLoss(wm.ban_encoder, wm.ban),
    "mmd": lambda wm: MMDLoss(wm.encoder),
}


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_losses_return_finite_scalars_and_leave_input_unchanged(wm, name):
    loss = LOSSES[name](wm)
    td = batch()
    before = td.clone()
    out = loss(td)
    assert any(k.startswith("loss_") for k in out.keys())
    for key, value in out.items():
        assert value.shape == (), key
        assert torch.isfinite(value), key
    assert set(td.keys(True, True)) == set(before.keys(True, True))
    for key in before.keys(True, True):
        torch.testing.assert_close(td[key], before[key], rtol=0, atol=0)
    total(out).backward()


def test_stage1_terms_and_diagnostics(wm):
    out = BehaviorAbstractionLoss(wm)(batch())
    expected = {"loss_vq_codebook", "loss_vq_commitment", "loss_plan_image", "loss_plan_kl", "loss_plan_bc"}
    assert expected | {"loss_mmd"} == {k for k in out.keys() if k.startswith("loss_")}
    assert 1 <= out["codes_in_use"] <= 5
    assert 1.0 <= out["perplexity"] <= 5.0 + 1e-5
    assert out["loss_plan_kl"] >= 1.0 - 1e-6  # free nats floor


def test_encoder_health_diagnostics_in_both_stages_are_detached_and_not_losses(wm):
    from veorl_torchrl.objectives.functional import embedding_stats

    td = batch()
    expected = {
        "stage1": (BehaviorAbstractionLoss(wm), {"embed_var", "embed_norm", "source_embed_var", "source_embed_norm"}),
        "stage1 (no MMD)": (BehaviorAbstractionLoss(wm, mmd_weight=0.0), {"embed_var", "embed_norm"}),
        "trunk": (TrunkLoss(wm), {"embed_var", "embed_norm"}),
        "stage2": (TwoStreamWorldModelLoss(wm), {"embed_var", "embed_norm", "source_embed_var", "source_embed_norm"}),
        "stage2 (no source)": (TwoStreamWorldModelLoss(wm, use_source=False), {"embed_var", "embed_norm"}),
    }
    for name, (loss, keys) in expected.items():
        out = loss(td)
        assert keys == {k for k in out.keys() if "embed_" in k}, name
        for key in keys:
            assert not out[key].requires_grad and out[key].shape == () and float(out[key]) > 0, (name, key)
    # they are the statistics of the encoder's target embeddings (the trunk's: wm.encoder on the target frames)
    with torch.no_grad():
        var, norm = embedding_stats(wm.encoder(td["target", "pixels"]))
    out = TrunkLoss(wm)(td)
    torch.testing.assert_close((out["embed_var"], out["embed_norm"]), (var, norm))
    stage2 = TwoStreamWorldModelLoss(wm)(td)
    torch.testing.assert_close((stage2["embed_var"], stage2["embed_norm"]), (var, norm))


def test_stage1_straight_through_reaches_ban_but_not_codebook():
    wm = small_world_model(ban_projection="mlp", code_dim=3)
    out = BehaviorAbstractionLoss(wm, mmd_weight=0.0)(batch())
    plan_loss = out["loss_plan_image"] + out["loss_plan_kl"]
    # the plan net's prediction error trains the BAN projection and the encoder through straight-through
    assert reaches(wm.ban.project, plan_loss)
    assert reaches(wm.ban_encoder, plan_loss)
    # ... but never the codebook: only the VQ codebook term moves it
    assert not reaches(wm.ban.quantizer, plan_loss)
    assert reaches(wm.ban.quantizer, out["loss_vq_codebook"])
    assert not reaches(wm.ban_encoder, out["loss_vq_codebook"])
    assert not reaches(wm.ban.quantizer, out["loss_vq_commitment"])
    assert reaches(wm.ban_encoder, out["loss_vq_commitment"])


def test_stage1_behavior_cloning_flags(wm):
    td = batch()
    out = BehaviorAbstractionLoss(wm, behavior_cloning=False, mmd_weight=0.0)(td)
    assert "loss_plan_bc" not in out.keys()
    out = BehaviorAbstractionLoss(wm, bc_detach_input=True, mmd_weight=0.0)(td)
    assert reaches(wm.behavior_head, out["loss_plan_bc"])
    assert not reaches(wm.plan, out["loss_plan_bc"])
    out = BehaviorAbstractionLoss(wm, mmd_weight=0.0)(td)
    assert reaches(wm.plan, out["loss_plan_bc"])


def test_stage1_alpha_scales_plan_terms(wm):
    td = batch()
    torch.manual_seed(1)
    one = BehaviorAbstractionLoss(wm, alpha=1.0)(td)
    torch.manual_seed(1)
    half = BehaviorAbstractionLoss(wm, alpha=0.5)(td)
    for key in ("loss_plan_image", "loss_plan_kl", "loss_plan_bc"):
        torch.testing.assert_close(half[key], 0.5 * one[key])
    torch.testing.assert_close(half["loss_vq_codebook"], one["loss_vq_codebook"])


def test_mmd_weight_zero_makes_source_optional(wm):
    td = batch().exclude("source")
    out = BehaviorAbstractionLoss(wm, mmd_weight=0.0)(td)
    assert "loss_mmd" not in out.keys()
    with pytest.raises(KeyError, match="source_pixels"):
        BehaviorAbstractionLoss(wm)(td)


def test_stage2_routes_gradients_and_keeps_ban_frozen(wm):
    out = TwoStreamWorldModelLoss(wm)(batch())
    loss = total(out)
    for part in (wm.encoder, wm.trunk, wm.plan, wm.decoder, wm.reward_head, wm.behavior_head):
        assert reaches(part, loss)
    # the BAN only labels data in stage 2
    assert not reaches(wm.ban, loss)
    # plan-net terms reach the shared encoder, trunk terms never touch the plan net
    plan_terms = out["loss_plan_target_image"] + out["loss_plan_source_image"]
    assert reaches(wm.encoder, plan_terms)
    assert not reaches(wm.plan, out["loss_trunk_image"] + out["loss_trunk_kl"])
    assert not reaches(wm.trunk, plan_terms)
    assert reaches(wm.encoder, out["loss_mmd"])


def test_stage2_without_source_never_reads_source(wm):
    loss = TwoStreamWorldModelLoss(wm, use_source=False)
    td = batch().exclude("source")
    out = loss(td)
    assert not any("source" in k for k in out.keys())
    assert "loss_mmd" not in out.keys()
    assert ("source", "pixels") not in loss.in_keys


def test_stage2_reference_flags_run(wm):
    ref = small_world_model(
        ban_projection="mlp", behavior_head_mode="regression", separate_ban_encoder=True, separate_plan_decoder=True
    )
    loss = TwoStreamWorldModelLoss(ref, plan_kwargs=dict(form="reference", mask_kl=False, bc_detach_input=True))
    out = loss(batch())
    assert torch.isfinite(total(out))
    assert not reaches(ref.ban_encoder, total(out))
    assert reaches(ref.plan_decoder, out["loss_plan_target_image"])
    assert not reaches(ref.decoder, out["loss_plan_target_image"])


def test_plan_length_cap_counts_dropped_positions(wm):
    out = PlanNetLoss(wm, target_max_length=2)(batch(window=12))
    assert out["plan_target_length"] <= 2
    uncapped = PlanNetLoss(wm, target_max_length=None)(batch(window=12))
    assert uncapped["plan_target_dropped"] == 0


def test_categorical_latents_end_to_end():
    wm = small_world_model(stoch_type="categorical", stoch_dim=3, num_classes=4)
    for loss in (BehaviorAbstractionLoss(wm), TwoStreamWorldModelLoss(wm)):
        out = loss(batch())
        assert torch.isfinite(total(out))
        assert reaches(wm.encoder, total(out))


def _sequence(wm, b, length, valid):
    mask = torch.arange(length)[None].expand(b, -1) < torch.tensor(valid)[:, None]
    next_mask = torch.zeros_like(mask)
    next_mask[:, :-1] = mask[:, 1:]
    return PlanSequence(
        embed=torch.randn(b, length, wm.encoder.out_features),
        behavior=torch.randn(b, length, wm.ban.code_dim),
        pixels=pixels(b, length),
        mask=mask,
        next_index=torch.randint(0, wm.ban.num_codes, (b, length)),
        next_codes=torch.randn(b, length, wm.ban.code_dim),
        next_mask=next_mask,
    )


def _pad(seq, extra):
    def grow(x, fill):
        pad = fill(x[:, :extra])
        return torch.cat([x, pad], 1)

    garbage = torch.randn_like
    return PlanSequence(
        embed=grow(seq.embed, garbage),
        behavior=grow(seq.behavior, garbage),
        pixels=grow(seq.pixels, lambda x: torch.randint_like(x, 0, 256)),
        mask=grow(seq.mask, torch.zeros_like),
        next_index=grow(seq.next_index, lambda x: torch.randint_like(x, 0, 5)),
        next_codes=grow(seq.next_codes, garbage),
        next_mask=grow(seq.next_mask, torch.zeros_like),
    )


@pytest.mark.parametrize("mode", ["categorical", "regression"])
def test_plan_terms_ignore_padding(mode):
    wm = small_world_model(behavior_head_mode=mode)
    seq = _sequence(wm, 2, 4, [4, 2])
    padded = _pad(seq, 3)
    kwargs = dict(kl_balance=0.8, free_nats=0.0)
    torch.manual_seed(3)
    plain = plan_sequence_terms(wm.plan, wm.plan_decoder, wm.behavior_head, seq, wm.ban.codebook, **kwargs)
    torch.manual_seed(3)
    pad = plan_sequence_terms(wm.plan, wm.plan_decoder, wm.behavior_head, padded, wm.ban.codebook, **kwargs)
    for a, b in zip(plain, pad, strict=True):
        torch.testing.assert_close(a, b)
    torch.manual_seed(3)
    unmasked = plan_sequence_terms(
        wm.plan, wm.plan_decoder, wm.behavior_head, padded, wm.ban.codebook, mask_kl=False, **kwargs
    )
    assert not torch.allclose(unmasked.kl, plain.kl)
    torch.testing.assert_close(unmasked.image, plain.image)


def test_same_seed_same_losses(wm):
    td = batch()
    results = []
    for _ in range(2):
        torch.manual_seed(7)
        results.append(TwoStreamWorldModelLoss(wm)(td))
    for key in results[0].keys():
        torch.testing.assert_close(results[0][key], results[1][key])


def test_set_keys_and_key_errors(wm):
    loss = TwoStreamWorldModelLoss(wm)
    td = batch()
    td["long"] = td["target_window"].clone()
    del td["target_window"]
    with pytest.raises(KeyError, match=r"target_pixels.*set_keys"):
        loss(td)
    loss.set_keys(target_pixels=("long", "pixels"))
    assert ("long", "pixels") in loss.in_keys
    assert loss.plan_loss.tensor_keys.target_pixels == ("long", "pixels")
    assert torch.isfinite(total(loss(td)))
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(nonsense="x")


def test_trunk_reward_weight_and_kl_scale(wm):
    td = batch()
    torch.manual_seed(0)
    base = TrunkLoss(wm)(td)
    torch.manual_seed(0)
    scaled = TrunkLoss(wm, reward_weight=0.0, kl_scale=0.1)(td)
    assert scaled["loss_trunk_reward"] == 0
    torch.testing.assert_close(scaled["loss_trunk_kl"], 0.1 * base["loss_trunk_kl"])
    torch.testing.assert_close(scaled["loss_trunk_image"], base["loss_trunk_image"])


def test_trunk_discount_head():
    wm = small_world_model(discount_head=True)
    td = batch()
    with pytest.raises(KeyError, match="discount"):
        TrunkLoss(wm)(td)
    td["target", "discount"] = torch.ones(2, 6)
    out = TrunkLoss(wm)(td)
    assert reaches(wm.discount_head, out["loss_trunk_discount"])


def test_bad_inputs_raise_clear_errors(wm):
    td = batch()
    wrong_size = td.clone()
    wrong_size["target", "pixels"] = torch.zeros(2, 6, 3, 16, 16, dtype=torch.uint8)
    with pytest.raises(ValueError, match=r"expected images of shape \[\*, 3, 32, 32\]"):
        TrunkLoss(wm)(wrong_size)
    wrong_action = td.clone()
    wrong_action["target", "action"] = torch.zeros(2, 6, ACTION_DIM + 2)
    with pytest.raises(ValueError, match=f"expected actions of size {ACTION_DIM}"):
        TrunkLoss(wm)(wrong_action)
    short = TensorDict(target=TensorDict(pixels=pixels(2, 1), batch_size=[2, 1]), batch_size=[])
    with pytest.raises(ValueError, match="at least two frames"):
        BehaviorAbstractionLoss(wm, mmd_weight=0.0)(short)
    short_window = td.clone()
    short_window["target_window"] = TensorDict(pixels=pixels(2, 1), batch_size=[2, 1])
    with pytest.raises(ValueError, match="time >= 2"):
        PlanNetLoss(wm)(short_window)
    bad_reward = td.clone()
    bad_reward["target", "reward"] = torch.zeros(2, 6, 2)
    with pytest.raises(ValueError, match="reward of shape"):
        TrunkLoss(wm)(bad_reward)
    with pytest.raises(ValueError, match="at least 2"):
        small_world_model(num_codes=1)
    with pytest.raises(ValueError, match="expected one of"):
        PlanNetLoss(wm, form="literal")
    with pytest.raises(ValueError, match="expected one of"):
        BehaviorAbstractionLoss(wm, vq_distance="l1")


def test_losses_run_under_bf16_autocast(wm):
    td = batch()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = TwoStreamWorldModelLoss(wm)(td)
        out1 = BehaviorAbstractionLoss(wm)(td)
    for value in list(out.values()) + list(out1.values()):
        assert value.dtype == torch.float32
        assert torch.isfinite(value)


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("max_length", [1, 3, 6, None])
def test_early_stopping_labels_give_the_same_refined_sequence(form, max_length):
    from veorl_torchrl.objectives.functional import refine_shortcuts
    from veorl_torchrl.objectives.plan_net import build_shortcut_sequence, label_window

    wm = small_world_model(num_codes=3)
    window = pixels(3, 23)
    full = wm.ban.label(wm.ban_encoder(window))
    prefix = label_window(wm, window, max_length=max_length, chunk=4)
    assert torch.equal(prefix, full[:, : prefix.shape[1]])
    if max_length is None:
        assert prefix.shape[1] == 22
    expected = refine_shortcuts(full, form=form, max_length=max_length)
    _, got, _ = build_shortcut_sequence(wm, window, form=form, max_length=max_length)
    for name in ("frame_index", "action_index", "action_valid", "mask", "length"):
        assert torch.equal(getattr(got, name), getattr(expected, name)), name


def test_windows_crossing_an_episode_start_are_refused(wm):
    td = batch()
    td["target", "is_init"][:, 3] = True
    with pytest.raises(ValueError, match="episode start inside a sequence"):
        BehaviorAbstractionLoss(wm)(td)
    td = batch()
    td["target_window", "is_init"] = torch.zeros(2, 9, dtype=torch.bool)
    td["target_window", "is_init"][1, 4] = True
    with pytest.raises(ValueError, match="target_window"):
        PlanNetLoss(wm)(td)
    td["target_window", "is_init"][1, 4] = False
    td["target_window", "is_init"][:, 0] = True  # a start at the first frame is fine
    assert torch.isfinite(total(PlanNetLoss(wm)(td)))


def test_float_pixels_outside_the_model_range_are_refused(wm):
    td = batch()
    td["target", "pixels"] = td["target", "pixels"].float()  # 0..255 as float: a common mistake
    with pytest.raises(ValueError, match=r"\[-0.5, 0.5\]"):
        TrunkLoss(wm)(td)
