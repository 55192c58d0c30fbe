"""The scale-normalised MMD kinds: no gradient towards smaller embeddings, a hand-worked value, the dispatch."""

import copy

import pytest
import torch

from veorl_torchrl.objectives.functional import mmd_linear, pooled_scale_normalize
from veorl_torchrl.objectives.mmd import MMDLoss, mmd


def _pair(seed=0):
    gen = torch.Generator().manual_seed(seed)
    return torch.randn(12, 5, generator=gen) + 1.0, torch.randn(9, 5, generator=gen) * 2.0


def test_linear_normalized_hand_worked():
    source = torch.tensor([[0.0, 2.0], [2.0, 2.0]])  # mean (1, 2)
    target = torch.tensor([[0.0, 0.0], [0.0, 0.0]])  # mean (0, 0)
    # pooled: dim 0 values (0, 2, 0, 0): var 0.75; dim 1 (2, 2, 0, 0): var 1.0; mean var 0.875
    expected = (1.0 + 4.0) / (0.875 + 1e-6)
    assert mmd(source, target, "linear_normalized").item() == pytest.approx(expected, rel=1e-6)
    assert mmd(source, target, "linear").item() == pytest.approx(5.0)


@pytest.mark.parametrize("kind", ["linear_normalized", "kernel_normalized"])
def test_normalized_kinds_are_invariant_to_a_common_scale(kind):
    source, target = _pair()
    base = mmd(source, target, kind)
    for factor in (0.1, 0.3, 7.0):  # (up to eps = 1e-6 in the pooled variance)
        assert mmd(factor * source, factor * target, kind).item() == pytest.approx(base.item(), rel=1e-4)


@pytest.mark.parametrize(
    ("kind", "shrinks"), [("linear", True), ("linear_normalized", False), ("kernel_normalized", False)]
)
def test_only_the_raw_mmd_has_a_gradient_towards_smaller_embeddings(kind, shrinks):
    # e = c * e0: d MMD / d c at c = 1 is 2 * MMD for the raw linear MMD (it scales with c^2), 0 when normalised
    source, target = _pair(1)
    scale = torch.ones((), requires_grad=True)
    value = mmd(scale * source, scale * target, kind)
    (grad,) = torch.autograd.grad(value, scale)
    if shrinks:
        assert grad.item() == pytest.approx(2.0 * value.item(), rel=1e-5)
    else:
        assert abs(grad.item()) < 1e-4 * max(value.item(), 1.0)


def test_pooled_scale_normalize_gives_unit_pooled_variance_and_keeps_inputs():
    source, target = _pair(2)
    before = (source.clone(), target.clone())
    s, t = pooled_scale_normalize(source, target)
    pooled = torch.cat([s, t]).var(0, correction=0).mean()
    assert pooled.item() == pytest.approx(1.0, rel=1e-4)
    assert torch.equal(source, before[0]) and torch.equal(target, before[1])
    # leading dims are flattened like mmd_linear's
    s3, _ = pooled_scale_normalize(source.reshape(3, 4, 5), target)
    assert s3.shape == (12, 5)
    assert mmd_linear(s, t).item() == pytest.approx(mmd(source, target, "linear_normalized").item(), rel=1e-6)


def test_a_constant_encoder_gives_a_finite_normalized_mmd():
    const = torch.ones(4, 3)
    assert torch.isfinite(mmd(const, const, "linear_normalized"))
    assert mmd(const, const, "linear_normalized").item() == 0.0


def test_unknown_kind_is_named():
    with pytest.raises(ValueError, match="kind='linear_norm'.*kernel_normalized"):
        mmd(torch.zeros(2, 3), torch.zeros(2, 3), "linear_norm")
    with pytest.raises(ValueError, match="MMDLoss: kind='rbf'"):
        MMDLoss(torch.nn.Identity(), kind="rbf")


def test_ban_mmd_on_behavior_input_aligns_the_quantizer_inputs_without_touching_the_quantizer():
    from tensordict import TensorDict

    from veorl_torchrl.objectives import BehaviorAbstractionLoss
    from veorl_torchrl.testing import source_batch, target_batch, tiny_world_model

    torch.manual_seed(0)
    wm = tiny_world_model(2, ban_projection="mlp", ban_input="difference")
    size = wm.ban_encoder.image_shape[-1]
    parts = {
        "target": target_batch(2, 5, image_size=size, seed=0),
        "source": source_batch(2, 5, image_size=size, seed=1),
    }
    td = TensorDict({k: TensorDict(pixels=v["pixels"], batch_size=v.batch_size) for k, v in parts.items()}, [])
    plain = copy.deepcopy(wm)
    out = BehaviorAbstractionLoss(wm, mmd_weight=1.0, mmd_kind="linear_normalized", mmd_on="behavior_input")(td)
    BehaviorAbstractionLoss(plain, mmd_weight=0.0)(td)
    expected = plain.ban.quantizer.state_dict()
    for key, value in wm.ban.quantizer.state_dict().items():  # the source pass adds no usage counts or restarts
        assert torch.equal(value, expected[key]), key
    source = wm.ban.project(wm.ban.pair_inputs(wm.ban_encoder(td["source", "pixels"])))
    target = wm.ban.project(wm.ban.pair_inputs(wm.ban_encoder(td["target", "pixels"])))
    assert out["mmd"].item() == pytest.approx(mmd(source, target, "linear_normalized").item(), rel=1e-5)
    embedding = BehaviorAbstractionLoss(wm, mmd_weight=1.0, mmd_kind="linear_normalized")(td)["mmd"]
    assert embedding.item() != pytest.approx(out["mmd"].item())
    out["loss_mmd"].backward()  # the projection learns from it (and the encoder)
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in wm.ban.project.parameters())
    with pytest.raises(ValueError, match="mmd_on='codes'"):
        BehaviorAbstractionLoss(wm, mmd_on="codes")
