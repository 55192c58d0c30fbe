"""Tests of the pure tensor maths in veorl_torchrl.objectives.functional."""

from __future__ import annotations

import math

import pytest
import torch
from torch.distributions import Normal, OneHotCategorical, kl_divergence

from veorl_torchrl.objectives.functional import (
    embedding_stats,
    feature_distance,
    gaussian_kl,
    gaussian_nll,
    kl_balanced,
    masked_mean,
    mmd_kernel,
    mmd_linear,
    refine_shortcuts,
    vq_losses,
)

# ---------------------------------------------------------------------------------------------------------------
# refine_shortcuts
# ---------------------------------------------------------------------------------------------------------------


def _row(result, name):
    """Field ``name`` of a single-row result as a list, cut to the row's length."""
    length = int(result.length[0])
    return getattr(result, name)[0, :length].tolist()


# (indices, paper frames, paper actions (None where there is no behaviour), reference actions, reference frames)
HAND_WORKED = [
    ([3, 3, 5, 5, 5, 2], [0, 1, 3, 6], [None, 0, 2, 5], [0, 2, 5], [2, 5, 6]),
    ([1, 1, 1], [0, 1], [None, 0], [0], [3]),
    ([1, 2, 3], [0, 1, 2, 3], [None, 0, 1, 2], [0, 1, 2], [1, 2, 3]),
    ([1, 1, 2], [0, 1, 3], [None, 0, 2], [0, 2], [2, 3]),
    ([7], [0, 1], [None, 0], [0], [1]),  # N = 1: a single transition
]


@pytest.mark.parametrize(("indices", "frames", "actions", "_ref_actions", "_ref_frames"), HAND_WORKED)
def test_refine_shortcuts_paper_hand_worked(indices, frames, actions, _ref_actions, _ref_frames):
    r = refine_shortcuts(torch.tensor([indices]), form="paper")
    assert int(r.length[0]) == len(frames)
    assert r.frame_index.shape == (1, len(frames))
    assert _row(r, "frame_index") == frames
    valid = [a is not None for a in actions]
    assert _row(r, "action_valid") == valid
    got_actions = _row(r, "action_index")
    assert [a for a, v in zip(got_actions, valid, strict=True) if v] == [a for a in actions if a is not None]
    assert r.mask.all()
    assert int(r.dropped[0]) == 0


@pytest.mark.parametrize(("indices", "_frames", "_actions", "ref_actions", "ref_frames"), HAND_WORKED)
def test_refine_shortcuts_reference_hand_worked(indices, _frames, _actions, ref_actions, ref_frames):
    r = refine_shortcuts(torch.tensor([indices]), form="reference")
    assert int(r.length[0]) == len(ref_actions)
    assert r.action_index.shape == (1, len(ref_actions))
    assert _row(r, "action_index") == ref_actions
    assert _row(r, "frame_index") == ref_frames
    assert r.action_valid.all() and r.mask.all()
    assert int(r.dropped[0]) == 0


def test_refine_shortcuts_default_form_is_paper():
    idx = torch.tensor([[3, 3, 5, 5, 5, 2]])
    default, paper = refine_shortcuts(idx), refine_shortcuts(idx, form="paper")
    for a, b in zip(default, paper, strict=True):
        assert torch.equal(a, b)


def test_refine_shortcuts_batch_of_mixed_lengths_is_padded_and_compacted():
    idx = torch.tensor([[3, 3, 5, 5, 5, 2], [1, 1, 1, 1, 1, 1], [4, 1, 1, 1, 1, 1]])
    paper = refine_shortcuts(idx, form="paper")
    assert paper.length.tolist() == [4, 2, 3]
    assert paper.frame_index.tolist() == [[0, 1, 3, 6], [0, 1, 0, 0], [0, 1, 2, 0]]
    assert paper.mask.tolist() == [[True] * 4, [True, True, False, False], [True, True, True, False]]
    assert paper.action_valid.tolist() == [
        [False, True, True, True],
        [False, True, False, False],
        [False, True, True, False],
    ]
    assert paper.action_index[0, 1:].tolist() == [0, 2, 5]
    assert paper.action_index[2, 1:3].tolist() == [0, 1]
    # padding holds index 0
    assert paper.action_index[~paper.mask].eq(0).all() and paper.frame_index[~paper.mask].eq(0).all()
    assert paper.dropped.tolist() == [0, 0, 0]

    ref = refine_shortcuts(idx, form="reference")
    assert ref.length.tolist() == [3, 1, 2]
    assert ref.action_index.tolist() == [[0, 2, 5], [0, 0, 0], [0, 1, 0]]
    assert ref.frame_index.tolist() == [[2, 5, 6], [6, 0, 0], [1, 6, 0]]
    assert ref.mask.tolist() == [[True] * 3, [True, False, False], [True, True, False]]
    assert torch.equal(ref.action_valid, ref.mask)
    assert ref.dropped.tolist() == [0, 0, 0]


def test_refine_shortcuts_max_length_truncates_and_counts_dropped():
    idx = torch.tensor([[1, 2, 3, 4, 5], [1, 1, 1, 1, 1]])
    paper = refine_shortcuts(idx, form="paper", max_length=3)
    assert paper.frame_index.shape == (2, 3)
    assert paper.frame_index.tolist() == [[0, 1, 2], [0, 1, 0]]
    assert paper.length.tolist() == [3, 2]
    assert paper.dropped.tolist() == [3, 0]  # full paper lengths 6 and 2

    ref = refine_shortcuts(idx, form="reference", max_length=2)
    assert ref.action_index.tolist() == [[0, 1], [0, 0]]
    # the last kept position of a truncated row still observes the end of its own segment
    assert ref.frame_index.tolist() == [[1, 2], [5, 0]]
    assert ref.length.tolist() == [2, 1]
    assert ref.dropped.tolist() == [3, 0]

    # a max_length above the longest row changes nothing
    full = refine_shortcuts(idx, form="paper")
    loose = refine_shortcuts(idx, form="paper", max_length=100)
    for a, b in zip(full, loose, strict=True):
        assert torch.equal(a, b)
    assert full.frame_index.shape[1] == 6


def test_refine_shortcuts_width_is_longest_row():
    r = refine_shortcuts(torch.tensor([[1, 1, 1, 1], [2, 2, 2, 2]]), form="reference")
    assert r.frame_index.shape == (2, 1)
    assert r.frame_index.tolist() == [[4], [4]]


def test_refine_shortcuts_rejects_bad_inputs():
    with pytest.raises(ValueError, match="batch, transitions"):
        refine_shortcuts(torch.tensor([1, 2, 3]))
    with pytest.raises(ValueError, match="two frames"):
        refine_shortcuts(torch.zeros(2, 0, dtype=torch.long))
    with pytest.raises(ValueError, match="paper") as info:
        refine_shortcuts(torch.tensor([[1, 2]]), form="bogus")
    assert "reference" in str(info.value) and "bogus" in str(info.value)
    with pytest.raises(ValueError, match="max_length"):
        refine_shortcuts(torch.tensor([[1, 2]]), max_length=0)


@pytest.mark.parametrize("form", ["paper", "reference"])
@pytest.mark.parametrize("max_length", [None, 5])
def test_refine_shortcuts_batch_equals_rows_alone(form, max_length):
    idx = torch.randint(0, 3, (512, 12))
    batch = refine_shortcuts(idx, form=form, max_length=max_length)
    width = batch.frame_index.shape[1]
    for b in range(idx.shape[0]):
        alone = refine_shortcuts(idx[b : b + 1], form=form, max_length=max_length)
        n = int(alone.length[0])
        assert int(batch.length[b]) == n
        assert int(batch.dropped[b]) == int(alone.dropped[0])
        for name in ("frame_index", "action_index", "action_valid", "mask"):
            got, want = getattr(batch, name)[b], getattr(alone, name)[0]
            assert torch.equal(got[:n], want[:n]), (b, name)
            assert not got[n:].any(), (b, name)  # padding is zero / false
        assert width >= n


# ---------------------------------------------------------------------------------------------------------------
# kl_balanced
# ---------------------------------------------------------------------------------------------------------------


def _kl_1d(m1, s1, m2, s2):
    """KL(N(m1, s1^2) || N(m2, s2^2)) by the closed form."""
    return math.log(s2 / s1) + (s1**2 + (m1 - m2) ** 2) / (2 * s2**2) - 0.5


def _leaves(*values):
    return tuple(torch.tensor([[v]], dtype=torch.float32, requires_grad=True) for v in values)


def test_gaussian_kl_matches_closed_form_and_torch():
    q_loc, q_scale, p_loc, p_scale = _leaves(2.0, 0.5, 0.0, 1.0)
    kl = gaussian_kl(q_loc, q_scale, p_loc, p_scale)
    assert kl.shape == (1,)
    assert kl.item() == pytest.approx(math.log(2.0) + (0.25 + 4.0) / 2.0 - 0.5, rel=1e-6)
    ref = kl_divergence(Normal(q_loc, q_scale), Normal(p_loc, p_scale)).sum(-1)
    assert torch.allclose(kl, ref)


def test_kl_balanced_above_free_nats_equals_kl():
    post, prior = _leaves(2.0, 0.5), _leaves(0.0, 1.0)
    expected = _kl_1d(2.0, 0.5, 0.0, 1.0)  # log 2 + 2.125 - 0.5 ~ 2.318
    assert expected > 1.0
    loss, kl = kl_balanced(post, prior, balance=0.8, free_nats=1.0)
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    assert kl.item() == pytest.approx(expected, rel=1e-6)
    assert not kl.requires_grad


def test_kl_balanced_below_free_nats_is_free_nats_with_zero_grad():
    post, prior = _leaves(1.0, 0.5), _leaves(0.0, 1.0)
    expected = _kl_1d(1.0, 0.5, 0.0, 1.0)  # log 2 + 0.625 - 0.5 ~ 0.818
    assert expected < 1.0
    loss, kl = kl_balanced(post, prior, balance=0.8, free_nats=1.0)
    assert loss.item() == 1.0
    assert kl.item() == pytest.approx(expected, rel=1e-6)
    loss.backward()
    for t in (*post, *prior):
        assert t.grad is None or torch.count_nonzero(t.grad) == 0


@pytest.mark.parametrize("balance", [0.8, 0.3])
def test_kl_balanced_gradient_split(balance):
    post, prior = _leaves(2.0, 0.5), _leaves(-0.5, 1.2)
    loss, _ = kl_balanced(post, prior, balance=balance, free_nats=0.0)
    grads = torch.autograd.grad(loss, (*post, *prior))
    kl = kl_divergence(Normal(*post), Normal(*prior)).sum()
    kl_grads = torch.autograd.grad(kl, (*post, *prior))
    for got, full in zip(grads[:2], kl_grads[:2], strict=True):  # posterior params
        assert torch.count_nonzero(full) > 0
        assert torch.allclose(got, (1.0 - balance) * full, atol=1e-6)
    for got, full in zip(grads[2:], kl_grads[2:], strict=True):  # prior params
        assert torch.count_nonzero(full) > 0
        assert torch.allclose(got, balance * full, atol=1e-6)


def test_kl_balanced_mask_ignores_masked_positions():
    # position 1 has a huge KL but is masked out
    q_loc = torch.tensor([[2.0], [50.0]])
    q_scale = torch.tensor([[0.5], [0.01]])
    p_loc, p_scale = torch.zeros(2, 1), torch.ones(2, 1)
    mask = torch.tensor([True, False])
    loss, kl = kl_balanced((q_loc, q_scale), (p_loc, p_scale), free_nats=0.0, mask=mask)
    expected = _kl_1d(2.0, 0.5, 0.0, 1.0)
    assert loss.item() == pytest.approx(expected, rel=1e-6)
    assert kl.item() == pytest.approx(expected, rel=1e-6)


def test_kl_balanced_free_average_false_clamps_per_position():
    q_loc, q_scale = torch.tensor([[1.0], [2.0]]), torch.tensor([[0.5], [0.5]])
    p_loc, p_scale = torch.zeros(2, 1), torch.ones(2, 1)
    small, large = _kl_1d(1.0, 0.5, 0.0, 1.0), _kl_1d(2.0, 0.5, 0.0, 1.0)
    per_pos, _ = kl_balanced((q_loc, q_scale), (p_loc, p_scale), free_nats=1.0, free_average=False)
    averaged, kl = kl_balanced((q_loc, q_scale), (p_loc, p_scale), free_nats=1.0, free_average=True)
    assert per_pos.item() == pytest.approx((1.0 + large) / 2.0, rel=1e-6)
    assert averaged.item() == pytest.approx(max((small + large) / 2.0, 1.0), rel=1e-6)
    assert kl.item() == pytest.approx((small + large) / 2.0, rel=1e-6)
    assert per_pos.item() > averaged.item()


def test_kl_balanced_categorical_matches_torch_distributions():
    q_logits, p_logits = torch.randn(3, 4, 5), torch.randn(3, 4, 5)
    loss, kl = kl_balanced((q_logits,), (p_logits,), free_nats=0.0)
    ref = kl_divergence(OneHotCategorical(logits=q_logits), OneHotCategorical(logits=p_logits)).sum(-1).mean()
    assert torch.allclose(kl, ref, atol=1e-6)
    assert torch.allclose(loss, ref, atol=1e-6)


def test_kl_balanced_rejects_mismatched_structures():
    loc, scale, logits = torch.zeros(2, 3), torch.ones(2, 3), torch.zeros(2, 3, 4)
    with pytest.raises(ValueError, match="loc, scale"):
        kl_balanced((loc, scale), (logits,))
    with pytest.raises(ValueError):
        kl_balanced((loc, scale, scale), (loc, scale, scale))


# ---------------------------------------------------------------------------------------------------------------
# MMD
# ---------------------------------------------------------------------------------------------------------------


def test_mmd_linear_identical_is_zero():
    x = torch.randn(5, 3)
    assert mmd_linear(x, x.clone()).item() == 0.0


def test_mmd_linear_hand_worked():
    source = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    target = torch.tensor([[0.0, 0.0]])
    # mean difference [2, 3] -> 4 + 9
    assert mmd_linear(source, target).item() == pytest.approx(13.0)
    # leading dims are flattened
    assert mmd_linear(source[None], target[None, None]).item() == pytest.approx(13.0)


def test_mmd_linear_bf16_input_returns_fp32():
    source = torch.tensor([[1.0, 2.0], [3.0, 4.0]], dtype=torch.bfloat16)
    target = torch.tensor([[0.0, 0.0]], dtype=torch.bfloat16)
    out = mmd_linear(source, target)
    assert out.dtype == torch.float32
    assert out.item() == pytest.approx(13.0)


# ---------------------------------------------------------------------------------------------------------------
# embedding_stats (encoder health)
# ---------------------------------------------------------------------------------------------------------------


def test_embedding_stats_hand_worked():
    # four frames [B=2, T=2, D=2]: norms 3, 4, 5, 0 -> mean 3; dim 0 is (3, 0, 3, 0): variance 2.25 around 1.5,
    # dim 1 is (0, 4, 4, 0): variance 4 around 2 (population variances, over all frames) -> mean 3.125
    embed = torch.tensor([[[3.0, 0.0], [0.0, 4.0]], [[3.0, 4.0], [0.0, 0.0]]], dtype=torch.bfloat16, requires_grad=True)
    var, norm = embedding_stats(embed)
    assert var.item() == pytest.approx(3.125) and norm.item() == pytest.approx(3.0)
    assert var.dtype == norm.dtype == torch.float32 and var.shape == norm.shape == ()
    assert not var.requires_grad and not norm.requires_grad  # a diagnostic: no gradient
    # a shrunk encoder: both scale down (variance with the square)
    var_small, norm_small = embedding_stats(0.1 * embed.detach())
    assert var_small.item() == pytest.approx(0.03125, rel=1e-2) and norm_small.item() == pytest.approx(0.3, rel=1e-2)
    # one frame: variance 0, not NaN
    assert embedding_stats(torch.tensor([[1.0, 2.0]]))[0].item() == 0.0


def test_mmd_rejects_mismatched_dims():
    with pytest.raises(ValueError, match="embedding size 3 != target embedding size 4"):
        mmd_linear(torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="mmd_kernel"):
        mmd_kernel(torch.zeros(2, 3), torch.zeros(2, 4))


def test_mmd_kernel_properties():
    x = torch.randn(8, 4)
    y = torch.randn(6, 4) + 3.0
    assert mmd_kernel(x, x.clone()).item() == pytest.approx(0.0, abs=1e-6)
    shifted = mmd_kernel(x, y)
    assert shifted.item() > 0.1
    assert torch.allclose(shifted, mmd_kernel(y, x), atol=1e-6)
    fixed = mmd_kernel(x, y, bandwidths=(1.0, 2.0))
    assert fixed.item() > 0.0
    assert torch.allclose(fixed, mmd_kernel(y, x, bandwidths=(1.0, 2.0)), atol=1e-6)


# ---------------------------------------------------------------------------------------------------------------
# vq_losses
# ---------------------------------------------------------------------------------------------------------------


def test_vq_losses_l2_is_mean_euclidean_norm():
    inputs = torch.tensor([[3.0, 4.0], [1.0, 1.0]])
    codes = torch.tensor([[0.0, 0.0], [1.0, 2.0]])
    codebook, commitment = vq_losses(inputs, codes, distance="l2")
    expected = (5.0 + 1.0) / 2.0
    assert codebook.item() == pytest.approx(expected, abs=1e-6)
    assert commitment.item() == pytest.approx(expected, abs=1e-6)


def test_vq_losses_squared_is_mean_squared_error():
    inputs = torch.tensor([[3.0, 4.0], [1.0, 1.0]])
    codes = torch.tensor([[0.0, 0.0], [1.0, 2.0]])
    codebook, commitment = vq_losses(inputs, codes, distance="squared")
    expected = (9.0 + 16.0 + 0.0 + 1.0) / 4.0
    assert codebook.item() == pytest.approx(expected)
    assert commitment.item() == pytest.approx(expected)


@pytest.mark.parametrize("distance", ["l2", "squared"])
def test_vq_losses_gradient_routing(distance):
    inputs = torch.randn(4, 3, requires_grad=True)
    codes = torch.randn(4, 3, requires_grad=True)
    codebook, commitment = vq_losses(inputs, codes, distance=distance)
    g_in, g_codes = torch.autograd.grad(codebook, (inputs, codes), allow_unused=True)
    assert g_in is None or torch.count_nonzero(g_in) == 0
    assert g_codes is not None and torch.count_nonzero(g_codes) > 0
    g_in, g_codes = torch.autograd.grad(commitment, (inputs, codes), allow_unused=True)
    assert g_in is not None and torch.count_nonzero(g_in) > 0
    assert g_codes is None or torch.count_nonzero(g_codes) == 0


def test_vq_losses_are_float32_for_bf16_inputs():
    inputs = torch.tensor([[3.0, 4.0]], dtype=torch.bfloat16)
    codes = torch.zeros(1, 2, dtype=torch.bfloat16)
    for distance, expected in (("l2", 5.0), ("squared", 12.5)):
        codebook, commitment = vq_losses(inputs, codes, distance=distance)
        assert codebook.dtype == commitment.dtype == torch.float32
        assert codebook.item() == pytest.approx(expected, abs=1e-5)


def test_vq_losses_rejects_bad_inputs():
    with pytest.raises(ValueError, match="must match"):
        vq_losses(torch.zeros(2, 3), torch.zeros(2, 4))
    with pytest.raises(ValueError, match="distance"):
        vq_losses(torch.zeros(2, 3), torch.zeros(2, 3), distance="cosine")


def test_vq_losses_l2_gradient_finite_at_zero_error():
    inputs = torch.ones(2, 3, requires_grad=True)
    _, commitment = vq_losses(inputs, torch.ones(2, 3), distance="l2")
    (grad,) = torch.autograd.grad(commitment, inputs)
    assert torch.isfinite(grad).all()


# ---------------------------------------------------------------------------------------------------------------
# gaussian_nll, masked_mean
# ---------------------------------------------------------------------------------------------------------------


def test_gaussian_nll_by_hand():
    pred = torch.tensor([[0.0, 1.0], [2.0, 2.0]])
    target = torch.tensor([[1.0, 1.0], [0.0, 2.0]])
    half_log_2pi = 0.5 * math.log(2.0 * math.pi)
    nll = gaussian_nll(pred, target, event_dims=1)
    assert nll.shape == (2,)
    assert nll.tolist() == pytest.approx([0.5 + 2 * half_log_2pi, 2.0 + 2 * half_log_2pi])
    total = gaussian_nll(pred, target, event_dims=2)
    assert total.shape == ()
    assert total.item() == pytest.approx(2.5 + 4 * half_log_2pi)
    per_elem = gaussian_nll(pred, target, event_dims=0)
    assert per_elem.shape == (2, 2)
    ref = -Normal(pred, 1.0).log_prob(target)
    assert torch.allclose(per_elem, ref)


def test_gaussian_nll_is_float32_for_half_inputs():
    pred = torch.zeros(2, 3, dtype=torch.bfloat16)
    assert gaussian_nll(pred, pred, event_dims=1).dtype == torch.float32


def test_masked_mean_by_hand():
    value = torch.tensor([1.0, 2.0, 3.0, 4.0])
    assert masked_mean(value).item() == pytest.approx(2.5)
    assert masked_mean(value, torch.tensor([True, False, True, False])).item() == pytest.approx(2.0)
    # broadcasting mask over a trailing dim
    grid = torch.tensor([[1.0, 3.0], [10.0, 20.0]])
    assert masked_mean(grid, torch.tensor([[True], [False]])).item() == pytest.approx(2.0)


def test_masked_mean_all_false_is_zero_not_nan():
    value = torch.tensor([1.0, 2.0, 3.0], requires_grad=True)
    out = masked_mean(value, torch.zeros(3, dtype=torch.bool))
    assert out.item() == 0.0
    out.backward()
    assert torch.isfinite(value.grad).all()


def test_masked_mean_accepts_trailing_singleton_mask():
    value = torch.tensor([[1.0, 2.0], [3.0, 4.0]])
    mask = torch.tensor([[[True], [False]], [[True], [True]]])
    assert masked_mean(value, mask) == pytest.approx((1.0 + 3.0 + 4.0) / 3)


def test_refine_shortcuts_empty_batch_raises():
    with pytest.raises(ValueError, match="empty"):
        refine_shortcuts(torch.zeros(0, 4, dtype=torch.long))


def test_masked_mean_refuses_a_mask_of_another_shape():
    with pytest.raises(ValueError, match="does not match"):
        masked_mean(torch.ones(3, 3), torch.ones(3, dtype=torch.bool))


# ---------------------------------------------------------------------------------------------------------------
# feature_distance
# ---------------------------------------------------------------------------------------------------------------


def test_feature_distance_matches_the_norm_in_values_and_gradients_and_is_zero_safe():
    gen = torch.Generator().manual_seed(0)
    a0, b0 = torch.randn(4, 5, 6, generator=gen), torch.randn(4, 5, 6, generator=gen)
    b0[1, 2] = a0[1, 2]  # one pair agrees: distance 0, gradient 0 (not NaN)
    grads = []
    for fn in (lambda a, b: torch.linalg.vector_norm(a - b, dim=-1), feature_distance):
        a, b = a0.clone().requires_grad_(), b0.clone().requires_grad_()
        out = fn(a, b)
        (out * torch.arange(20.0).reshape(4, 5)).sum().backward()
        grads.append((out.detach(), a.grad, b.grad))
    for x, y in zip(*grads, strict=True):
        torch.testing.assert_close(x, y)
    assert grads[1][0][1, 2] == 0 and bool(torch.isfinite(grads[1][1]).all())
    assert bool((grads[1][1][1, 2] == 0).all())
    with pytest.raises(ValueError, match=r"a \(2, 3\) and b \(2, 4\)"):
        feature_distance(torch.zeros(2, 3), torch.zeros(2, 4))


def test_feature_distance_second_derivatives_and_torch_func():
    from veorl_torchrl.objectives.functional import feature_distance

    gen = torch.Generator().manual_seed(0)
    a = torch.randn(3, 4, 5, dtype=torch.float64, generator=gen, requires_grad=True)
    b = torch.randn(3, 4, 5, dtype=torch.float64, generator=gen, requires_grad=True)
    assert torch.autograd.gradgradcheck(feature_distance, (a, b))
    grads = torch.func.vmap(torch.func.grad(lambda x, y: feature_distance(x, y).sum()))(a.detach(), b.detach())
    diff = (a - b).detach()
    torch.testing.assert_close(grads, diff / diff.norm(dim=-1, keepdim=True))


@pytest.mark.parametrize("shape", [(5,), (3, 4), (2, 3, 2)])
def test_mask_index_selects_what_boolean_indexing_selects_with_one_host_read(shape):
    from veorl_torchrl.objectives.functional import mask_index
    from veorl_torchrl.testing.host_syncs import HostReads

    gen = torch.Generator().manual_seed(0)
    mask = torch.rand(shape, generator=gen) > 0.4
    x = torch.randn(*shape, 3, generator=gen, requires_grad=True)
    y = torch.randn(*shape, 2, generator=gen)
    with HostReads() as reads:
        index = mask_index(mask)
        picked_x, picked_y = x.flatten(0, mask.dim() - 1)[index], y.flatten(0, mask.dim() - 1)[index]
    assert reads.total == 1  # the count, once, for both tensors (boolean indexing reads it per tensor)
    assert torch.equal(picked_x, x[mask]) and torch.equal(picked_y, y[mask])
    (picked_x * torch.arange(3.0)).sum().backward()
    expected = torch.zeros_like(x)
    expected[mask] = torch.arange(3.0)
    assert torch.equal(x.grad, expected)
    assert mask_index(torch.zeros(shape, dtype=torch.bool)).shape == (0,)
