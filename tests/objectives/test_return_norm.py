"""The actor's return normalisation (DreamerV3's percentile scale) and the return-scaled entropy, by hand.

The loss is fed a fixed trajectory (a stand-in rollout returning leaf tensors), so every input of its maths is
known: the tests recompute the lambda-returns, ``S = EMA(P95 - P5)`` (with numpy's percentiles), ``max(1, S)``,
the weights and the loss with their own loops, and compare the loss's value and its gradients.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torch import nn

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives.actor_critic import (
    ImaginationActorLoss,
    ReturnScale,
    make_target_updater,
    percentile_spread,
    start_states,
)
from veorl_torchrl.testing.synthetic import target_batch
from veorl_torchrl.testing.target_critic import TargetCritic
from veorl_torchrl.testing.tiny_models import tiny_world_model

HORIZON, STARTS, ACTIONS = 5, 7, 2
GAMMA, LMBDA = 0.9, 0.8


class FixedRollout(nn.Module):
    """Stands in for the rollout: returns the given trajectories in turn (a trunk-only one: no plan stream)."""

    plan_stream = "none"

    def __init__(self, world_model, actor, trajectories):
        super().__init__()
        self.world_model, self.actor, self.horizon = world_model, actor, HORIZON
        self.trajectories, self.calls = list(trajectories), 0

    def forward(self, start):
        traj = self.trajectories[min(self.calls, len(self.trajectories) - 1)]
        self.calls += 1
        return traj


def _trajectory(feature_dim: int, seed: int, reward_scale: float) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        feature=torch.randn(STARTS, HORIZON + 1, feature_dim, generator=gen).requires_grad_(),
        action=(torch.rand(STARTS, HORIZON + 1, ACTIONS, generator=gen) * 1.8 - 0.9),
        reward=(reward_scale * torch.randn(STARTS, HORIZON + 1, generator=gen)).requires_grad_(),
        batch_size=[STARTS, HORIZON + 1],
    )


def _setup(reward_scale=30.0, seeds=(5,), **loss_kw):
    torch.manual_seed(0)
    wm = tiny_world_model(ACTIONS)
    features = wm.trunk.feature_dim
    actor = LatentActor(features, 1, ACTIONS, units=16, layers=2, use_latent=False)
    critic = LatentCritic(features, 1, units=16, layers=2, use_latent=False)
    trajectories = [_trajectory(features, seed, reward_scale) for seed in seeds]
    rollout = FixedRollout(wm, actor, trajectories)
    loss_kw = {"omega": 0.0, "gamma": GAMMA, "lmbda": LMBDA, **loss_kw}
    loss = ImaginationActorLoss(rollout, critic, **loss_kw)  # its target params: a copy of the critic now
    make_target_updater(loss, "hard", interval=100)
    with torch.no_grad():  # the online critic (REINFORCE baseline) differs from the slow critic
        for p in critic.parameters():
            p.add_(0.3 * torch.randn_like(p))
    return loss, actor, critic, TargetCritic(loss), trajectories


def _hand_returns(traj, slow):
    """Lambda-returns ``[N, H]`` with the reward of arriving at ``s_{t+1}``, by the backward recursion."""
    reward = traj["reward"][:, 1:]
    value = slow(traj["feature"], None, detach_input=False)  # the slow critic on every state, gradient into them
    last, out = value[:, -1], [None] * HORIZON
    for t in reversed(range(HORIZON)):
        last = reward[:, t] + GAMMA * ((1 - LMBDA) * value[:, t + 1] + LMBDA * last)
        out[t] = last
    return torch.stack(out, 1)


def _numpy_spread(returns: torch.Tensor) -> float:
    low, high = np.percentile(returns.detach().double().numpy().reshape(-1), [5, 95])
    return float(high - low)


def _weights() -> torch.Tensor:
    return (GAMMA ** torch.arange(HORIZON, dtype=torch.float32)).expand(STARTS, HORIZON)


def _hand_loss(traj, actor, critic, slow, *, rho, divisor, eta):
    """``-mean w [(1 - rho) R / d + rho ln pi(a) sg((R - v) / d) + eta H]``, ``d`` the divisor."""
    returns = _hand_returns(traj, slow)
    dist = actor(traj["feature"][:, :-1])
    objective = (1 - rho) * returns / divisor
    if rho > 0:
        with torch.no_grad():
            baseline = critic.net(traj["feature"][:, :-1].detach()).squeeze(-1)
        advantage = ((returns - baseline) / divisor).detach()
        objective = objective + rho * dist.log_prob(traj["action"][:, :-1]) * advantage
    return -(_weights() * (objective + eta * dist.entropy())).mean(), returns


def _start():
    return TensorDict(stoch=torch.zeros(STARTS, 1), deter=torch.zeros(STARTS, 1), batch_size=[STARTS])


def _grads(loss_value, tensors):
    """Gradients of ``loss_value`` into ``tensors``, zeros where it does not reach."""
    grads = torch.autograd.grad(loss_value, tensors, allow_unused=True, retain_graph=True)
    return [torch.zeros_like(t) if g is None else g for g, t in zip(grads, tensors, strict=True)]


# ------------------------------------------------------------------------------------------------ the spread
def test_percentile_spread_matches_numpy_and_a_hand_value():
    x = torch.arange(11.0)  # P5 = 0.5, P95 = 9.5 by linear interpolation between order statistics
    assert float(percentile_spread(x)) == pytest.approx(9.0)
    y = torch.randn(13, 17, generator=torch.Generator().manual_seed(1)) * 4
    assert float(percentile_spread(y)) == pytest.approx(_numpy_spread(y), rel=1e-5)
    assert float(percentile_spread(y.flip(0).t())) == pytest.approx(_numpy_spread(y), rel=1e-5)  # order-free
    before = y.clone()
    percentile_spread(y)
    assert torch.equal(y, before)  # the input is left unchanged (the sort is on a copy)
    with pytest.raises(ValueError, match="no returns"):
        percentile_spread(torch.zeros(0))


def test_return_scale_ema_first_value_then_decay_and_divisor_floor():
    scale = ReturnScale(decay=0.9)
    assert float(scale.divisor()) == 1.0 and int(scale.count) == 0
    scale.update(torch.tensor(5.0))
    assert float(scale.scale) == 5.0  # the first batch sets S
    scale.update(torch.tensor(2.0))
    assert float(scale.scale) == pytest.approx(0.9 * 5.0 + 0.1 * 2.0)
    assert float(scale.divisor()) == pytest.approx(4.7) and int(scale.count) == 2
    small = ReturnScale()
    small.update(torch.tensor(0.25))
    assert float(small.divisor()) == 1.0  # max(1, S): small returns are not blown up
    for bad in (1.0, -0.1):
        with pytest.raises(ValueError, match=rf"decay={bad}; expected a value in \[0, 1\)"):
            ReturnScale(decay=bad)


def test_return_scale_is_state_and_a_restored_one_continues_the_ema():
    scale = ReturnScale()
    scale.update(torch.tensor(8.0))
    state = scale.state_dict()
    assert set(state) == {"scale", "count"}
    restored = ReturnScale()
    restored.load_state_dict(state)
    restored.update(torch.tensor(3.0))
    assert float(restored.scale) == pytest.approx(0.99 * 8.0 + 0.01 * 3.0)  # continued, not re-initialised


# ------------------------------------------------------------------------------------------------ the loss
@pytest.mark.parametrize("rho", [0.0, 1.0, 0.5])
def test_percentile_normalised_loss_and_gradients_by_hand(rho):
    loss, actor, critic, slow, (traj,) = _setup(return_norm="percentile", rho=rho, entropy_coef=0.05)
    out = loss(_start())
    hand_returns = _hand_returns(traj, slow)
    spread = _numpy_spread(hand_returns)
    assert spread > 2.0  # large returns: the divisor matters
    assert float(out["return_scale"]) == pytest.approx(spread, rel=1e-5)  # first update: S = the batch spread
    assert float(out["return_spread"]) == pytest.approx(spread, rel=1e-5)
    expected, _ = _hand_loss(traj, actor, critic, slow, rho=rho, divisor=spread, eta=0.05)
    torch.testing.assert_close(out["loss_actor"], expected, rtol=1e-5, atol=1e-6)
    # the critic still regresses the unscaled returns, and return_mean is in reward units
    torch.testing.assert_close(out["imagination", "target"], hand_returns.detach(), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(out["return_mean"], hand_returns.detach().mean(), rtol=1e-5, atol=1e-5)
    leaves = [traj["reward"], traj["feature"], *actor.parameters()]
    got, want = _grads(out["loss_actor"], leaves), _grads(expected, leaves)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)
    reward_grad = got[0]
    if rho == 1.0:  # REINFORCE: the returns enter only through the detached advantage
        assert reward_grad.abs().max() == 0
    else:  # dynamics backprop: d loss / d r_{t+1} = -(1 - rho) / (N H) sum_{k<=t} w_k (gamma lambda)^(t-k) / max(1, S)
        assert reward_grad[:, 1:].abs().min() > 0
        assert reward_grad[:, 0].abs().max() == 0  # row 0 is not a reward of the rollout
    assert all(p.grad is None for p in critic.parameters())  # nothing reaches the critic from the actor loss


def test_percentile_changes_nothing_when_the_spread_is_below_one():
    plain, *_ = _setup(reward_scale=0.01)
    normed, *_ = _setup(reward_scale=0.01, return_norm="percentile")
    a, b = plain(_start()), normed(_start())
    assert float(b["return_scale"]) < 1.0
    torch.testing.assert_close(a["loss_actor"], b["loss_actor"])


def test_ema_updates_in_training_only_and_is_used_on_the_next_batch():
    loss, actor, critic, slow, (first, second) = _setup(return_norm="percentile", seeds=(5, 6), entropy_coef=0.0)
    s1 = _numpy_spread(_hand_returns(first, slow))
    loss(_start())
    out = loss(_start())
    s2 = _numpy_spread(_hand_returns(second, slow))
    ema = 0.99 * s1 + 0.01 * s2
    assert float(out["return_scale"]) == pytest.approx(ema, rel=1e-5)
    expected, _ = _hand_loss(second, actor, critic, slow, rho=0.0, divisor=max(1.0, ema), eta=0.0)
    torch.testing.assert_close(out["loss_actor"], expected, rtol=1e-5, atol=1e-6)
    loss.eval()
    count = int(loss.return_scale.count)
    frozen = loss(_start())
    assert int(loss.return_scale.count) == count and float(frozen["return_scale"]) == pytest.approx(ema, rel=1e-6)
    expected, _ = _hand_loss(second, actor, critic, slow, rho=0.0, divisor=max(1.0, ema), eta=0.0)
    torch.testing.assert_close(frozen["loss_actor"], expected, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("rho", [0.0, 1.0])
def test_return_scaled_entropy_by_hand(rho):
    loss, actor, critic, slow, (traj,) = _setup(entropy_scale="return_scale", rho=rho, entropy_coef=0.05)
    out = loss(_start())
    spread = _numpy_spread(_hand_returns(traj, slow))
    assert float(out["entropy_coef"]) == pytest.approx(0.05 * spread, rel=1e-5)
    expected, _ = _hand_loss(traj, actor, critic, slow, rho=rho, divisor=1.0, eta=0.05 * spread)
    torch.testing.assert_close(out["loss_actor"], expected, rtol=1e-5, atol=1e-6)
    params = list(actor.parameters())
    for g, w in zip(_grads(out["loss_actor"], params), _grads(expected, params), strict=True):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)


def test_defaults_keep_no_scale_and_log_the_spread():
    loss, _, _, slow, (traj,) = _setup()
    out = loss(_start())
    assert loss.return_scale is None
    assert "return_scale" not in out.keys() and "entropy_coef" not in out.keys()
    assert float(out["return_spread"]) == pytest.approx(_numpy_spread(_hand_returns(traj, slow)), rel=1e-5)


def test_bad_options_name_the_field_and_the_fix():
    with pytest.raises(ValueError, match=r"return_norm='dreamerv3'; expected one of \['none', 'percentile'\]"):
        _setup(return_norm="dreamerv3")
    with pytest.raises(ValueError, match=r"entropy_scale='x'; expected one of \['none', 'return_scale'\]"):
        _setup(entropy_scale="x")
    with pytest.raises(ValueError, match=r"counts the return scale twice .* set the other to 'none'"):
        _setup(return_norm="percentile", entropy_scale="return_scale")


@pytest.mark.parametrize("plan_stream", ["rerooted", "none"])
def test_both_algorithms_rollouts_train_the_actor_only(plan_stream):
    """The real rollouts of VeoRL and offline DreamerV2 with the normalisation: the actor gets gradients, the
    world model none, and the start states are left unchanged."""
    torch.manual_seed(0)
    wm = tiny_world_model(ACTIONS)
    use_latent = plan_stream != "none"
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, ACTIONS, units=16, layers=2, use_latent=use_latent)
    critic = LatentCritic(wm.trunk.feature_dim, wm.ban.code_dim, units=16, layers=2, use_latent=use_latent)
    imagination = TwoStreamImagination(wm, actor, horizon=3, plan_stream=plan_stream)
    loss = ImaginationActorLoss(imagination, critic, omega=0.1 if use_latent else 0.0, return_norm="percentile")
    make_target_updater(loss)
    start = start_states(wm, target_batch(2, 3, image_size=32, seed=0))
    before = start.clone()
    out = loss(start)
    out["loss_actor"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
    assert all(p.grad is None for p in wm.parameters())
    assert (start == before).all()
    assert torch.isfinite(out["return_scale"]) and int(loss.return_scale.count) == 1
