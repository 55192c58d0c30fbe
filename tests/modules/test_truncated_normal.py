"""VeoRL's truncated Normal against TorchRL's (the same distribution, computed lazily)."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.modules.distributions import TruncatedNormal as TorchRLTruncatedNormal

from veorl_torchrl.modules.truncated_normal import TruncatedNormal


def _params(seed=0, shape=(64, 3)):
    gen = torch.Generator().manual_seed(seed)
    loc = (torch.randn(*shape, generator=gen) * 1.5).requires_grad_()
    scale = (torch.rand(*shape, generator=gen) * 2 + 0.05).requires_grad_()
    return loc, scale


LOW, HIGH = torch.tensor([-1.0, -2.0, 0.0]), torch.tensor([1.0, 0.5, 3.0])


def test_same_samples_log_prob_entropy_and_mean_as_torchrl():
    loc, scale = _params()
    ours = TruncatedNormal(loc, scale, LOW, HIGH)
    theirs = TorchRLTruncatedNormal(loc, scale, low=LOW, high=HIGH, tanh_loc=False)
    torch.manual_seed(3)
    a = ours.rsample()
    torch.manual_seed(3)
    b = theirs.rsample()
    torch.testing.assert_close(a, b)
    torch.testing.assert_close(ours.log_prob(b.detach()), theirs.log_prob(b.detach()))
    torch.testing.assert_close(ours.entropy(), theirs.entropy())
    torch.testing.assert_close(ours.mean, theirs.base_dist.mean)
    torch.testing.assert_close(ours.mode, theirs.mode)
    torch.testing.assert_close(ours.variance, theirs.base_dist.variance)
    torch.testing.assert_close(ours.deterministic_sample, theirs.base_dist.mean)
    assert bool(ours.support.check(b.detach()).all())
    assert ours.batch_shape == (64,) and ours.event_shape == (3,)


def test_gradients_match_torchrl():
    grads = []
    for cls in (TruncatedNormal, TorchRLTruncatedNormal):
        loc, scale = _params(1)
        kwargs = {} if cls is TruncatedNormal else {"tanh_loc": False}
        dist = cls(loc, scale, low=LOW, high=HIGH, **kwargs)
        torch.manual_seed(5)
        value = (dist.rsample() * torch.arange(1.0, 4.0)).sum() + dist.entropy().sum()
        value.backward()
        grads.append((loc.grad, scale.grad))
    torch.testing.assert_close(grads[0][0], grads[1][0])
    torch.testing.assert_close(grads[0][1], grads[1][1])


def test_samples_stay_exactly_inside_the_bounds_and_keep_the_gradient():
    loc = torch.full((4096, 3), 5.0, requires_grad=True)  # far above every upper bound: samples clip
    dist = TruncatedNormal(loc, torch.full((4096, 3), 3.0), LOW, HIGH)
    sample = dist.rsample((2,))
    assert sample.shape == (2, 4096, 3)
    assert bool((sample >= LOW).all()) and bool((sample <= HIGH).all())
    sample.sum().backward()
    assert loc.grad is not None and bool((loc.grad != 0).all())


def test_log_prob_is_minus_inf_outside_and_finite_inside():
    loc, scale = _params(2, (2, 3))
    dist = TruncatedNormal(loc, scale, LOW, HIGH)
    value = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.9, 1.0]])  # 0.9 > HIGH[1] = 0.5
    lp = dist.log_prob(value)
    assert math.isfinite(float(lp[0])) and lp[1] == -math.inf


@pytest.mark.parametrize("shape", [(5,), (2, 7, 3)])
def test_sample_has_no_graph_and_the_requested_shape(shape):
    loc, scale = _params(3, (7, 3))
    dist = TruncatedNormal(loc, scale, LOW, HIGH)
    sample = dist.sample(shape[:-2] if len(shape) == 3 else ())
    assert not sample.requires_grad and sample.shape[-2:] == (7, 3)


def test_sample_then_log_prob_differentiates_like_torchrl():
    """What ``sample`` computes without a graph is not reused by a later differentiable call (REINFORCE)."""
    grads = []
    for cls in (TruncatedNormal, TorchRLTruncatedNormal):
        loc, scale = _params(4, (8, 3))
        kwargs = {} if cls is TruncatedNormal else {"tanh_loc": False}
        dist = cls(loc, scale, low=LOW, high=HIGH, **kwargs)
        torch.manual_seed(2)
        action = dist.sample()
        value = dist.log_prob(action).sum() + dist.entropy().sum()
        grads.append(torch.autograd.grad(value, (loc, scale)))
    for a, b in zip(*grads, strict=True):
        torch.testing.assert_close(a, b)


def test_infinite_bounds_give_a_finite_entropy_like_torchrl():
    loc, scale = torch.zeros(2, 1), torch.ones(2, 1)
    low, high = torch.tensor([-math.inf]), torch.tensor([1.0])
    ours = TruncatedNormal(loc, scale, low, high).entropy()
    theirs = TorchRLTruncatedNormal(loc, scale, low=low, high=high, tanh_loc=False).entropy()
    assert bool(torch.isfinite(ours).all())
    torch.testing.assert_close(ours, theirs)
