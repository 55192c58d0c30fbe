"""Stage 3 recomputed by hand: the actor and value losses against an independent computation in this file.

Each test rolls the two streams itself, step by step, with the world model's public parts (F_BC's latent
behaviour, the plan and trunk priors, the actor, the heads) under the same random seed as the loss, so both see
the same draws. From those raw tensors it computes the rewards, discounts, lambda-returns, weights and the loss
with its own loops and indices, and compares the loss's value and its gradient into the actor (or critic).
Nothing here reads the loss's intermediate outputs.
"""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives.actor_critic import (
    ImaginationActorLoss,
    ImaginationValueLoss,
    frozen,
    make_target_updater,
)
from veorl_torchrl.testing.target_critic import TargetCritic
from veorl_torchrl.testing.tiny_models import tiny_world_model

HORIZON = 4
STARTS = 6
GAMMA, LMBDA = 0.9, 0.8  # far from the defaults, so that a swapped or hard-coded constant shows


def _perturb(module: torch.nn.Module, seed: int, scale: float = 0.3) -> None:
    """Move every parameter by seeded noise: fresh heads output near-constants that hide index mistakes."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            p.add_(scale * torch.randn(p.shape, generator=gen))


def _setup(
    action_dim=2,
    distribution="truncated_normal",
    discount_head=False,
    plan_stream="rerooted",
    intrinsic_states="sample",
    **loss_kw,
):
    wm = tiny_world_model(action_dim, discount_head=discount_head)
    _perturb(wm, 1)
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    actor = LatentActor(features, code, action_dim, distribution=distribution, units=16, layers=2)
    critic = LatentCritic(features, code, units=16, layers=2)
    imagination = TwoStreamImagination(
        wm, actor, horizon=HORIZON, plan_stream=plan_stream, intrinsic_states=intrinsic_states
    )
    loss = ImaginationActorLoss(imagination, critic, gamma=GAMMA, lmbda=LMBDA, **loss_kw)  # targets: critic now
    make_target_updater(loss, "hard", interval=100)
    slow = TargetCritic(loss)
    _perturb(critic, 2)  # the online critic (the REINFORCE baseline) now differs from the slow critic
    gen = torch.Generator().manual_seed(3)
    start = TensorDict(
        stoch=torch.randn(STARTS, wm.trunk.stoch_size, generator=gen),
        deter=torch.randn(STARTS, wm.trunk.deter_dim, generator=gen),
        batch_size=[STARTS],
    )
    if wm.trunk.stoch_type != "gaussian":
        raise AssertionError("these tests use Gaussian latents")
    return wm, actor, critic, slow, loss, start


def _hand_rollout(wm, actor, start, plan_stream="rerooted", means=None):
    """Lists of per-step tensors: trunk features F_0..F_H, plan predictions P_1..P_H (None at 0), latents
    L_0..L_H, actions A_0..A_{H-1} and the actor's distributions at s_0..s_{H-1}. Draw order per step, as the
    rollout: plan prior, actor sample, trunk prior. With a ``means`` dict, it also collects the priors' mean
    features ``cat(loc, h)`` of both streams at steps 1..H under ``"trunk"`` and ``"plan"`` (None at 0)."""
    trunk_state = (start["stoch"], start["deter"])
    plan_state = trunk_state
    feats, plans, latents, actions, dists = [wm.trunk.feature(trunk_state)], [None], [], [], []
    for _ in range(HORIZON):
        latent, _ = wm.behavior_head.latent_behavior(feats[-1], wm.ban.codebook)
        root = trunk_state if plan_stream == "rerooted" else plan_state
        plan_stats, plan_state = wm.plan.prior_step(root, latent)
        dist = actor(feats[-1], latent)
        action = dist.rsample()
        trunk_stats, trunk_state = wm.trunk.prior_step(trunk_state, action)
        if means is not None:  # Gaussian latents: the mean of z is the prior's loc
            means.setdefault("trunk", [None]).append(torch.cat([trunk_stats[0], trunk_state[1]], -1))
            means.setdefault("plan", [None]).append(torch.cat([plan_stats[0], plan_state[1]], -1))
        latents.append(latent)
        actions.append(action)
        dists.append(dist)
        feats.append(wm.trunk.feature(trunk_state))
        plans.append(wm.plan.feature(plan_state))
    latents.append(wm.behavior_head.latent_behavior(feats[-1], wm.ban.codebook)[0])
    return feats, plans, latents, actions, dists


def _hand_targets(wm, slow, feats, plans, latents, *, omega, alignment, discount_head, means=None):
    """``(targets [N, H], weights [N, H])`` by the paper's recursion, written out step by step. With ``means``, the
    intrinsic reward compares the priors' mean features instead of the sampled states."""
    h = HORIZON
    near, far = (feats, plans) if means is None else (means["trunk"], means["plan"])
    rewards = []
    for t in range(h):
        # the transition s_t -> s_{t+1}
        if alignment == "next":  # r_hat(s_{t+1}) + omega * (-||F_{t+1} - P_{t+1}||)
            task = wm.reward_head(feats[t + 1])
            intrinsic = -(near[t + 1] - far[t + 1]).pow(2).sum(-1).sqrt()
        else:  # Eq. 6 literally: r_hat(s_t) + omega * r_bar_t, with r_bar_0 = 0 (no prediction for s_0)
            task = wm.reward_head(feats[t])
            intrinsic = torch.zeros_like(task) if t == 0 else -(near[t] - far[t]).pow(2).sum(-1).sqrt()
        rewards.append(task + omega * intrinsic)
    discounts = []
    for t in range(h):  # gamma times the continuation of s_{t+1}
        if discount_head:
            discounts.append(GAMMA * torch.sigmoid(wm.discount_head(feats[t + 1])))
        else:
            discounts.append(torch.full_like(rewards[t], GAMMA))
    values = [None] + [slow(feats[t], latents[t], detach_input=False) for t in range(1, h + 1)]
    targets = [None] * h
    nxt = values[h]  # V_H = v(s_H)
    for t in reversed(range(h)):
        targets[t] = rewards[t] + discounts[t] * ((1 - LMBDA) * values[t + 1] + LMBDA * nxt)
        nxt = targets[t]
    weights, running = [], torch.ones_like(rewards[0])
    for t in range(h):  # w_0 = 1, w_t = prod_{k < t} gamma_k
        weights.append(running)
        running = running * discounts[t]
    return torch.stack(targets, 1), torch.stack(weights, 1).detach()


def _loss_and_hand(loss, wm, actor, critic, slow, start, *, seed=7, plan_stream="rerooted"):
    torch.manual_seed(seed)
    out = loss(start)
    torch.manual_seed(seed)
    means = {} if loss.imagination.intrinsic_states == "mean" else None
    with frozen(wm), frozen(critic):
        feats, plans, latents, actions, dists = _hand_rollout(wm, actor, start, plan_stream, means)
        targets, weights = _hand_targets(
            wm,
            slow,
            feats,
            plans,
            latents,
            omega=loss.omega,
            alignment=loss.reward_alignment,
            discount_head=loss.use_discount_head,
            means=means,
        )
        entropy = torch.stack([d.entropy() for d in dists], 1)
        objective = (1 - loss.rho) * targets + loss.entropy_coef * entropy
        if loss.rho > 0:
            log_prob = torch.stack([d.log_prob(a.detach()) for d, a in zip(dists, actions, strict=True)], 1)
            baseline = torch.stack([critic(feats[t], latents[t]) for t in range(HORIZON)], 1)
            objective = objective + loss.rho * log_prob * (targets - baseline).detach()
        expected = -(weights * objective).sum() / weights.numel()
    hand = dict(feats=feats, latents=latents, actions=actions, targets=targets, weights=weights)
    return out, expected, hand


def _actor_grads(value, actor):
    return torch.autograd.grad(value, list(actor.parameters()), retain_graph=True, allow_unused=True)


def _assert_grads_close(got, want):
    for g, w in zip(got, want, strict=True):
        assert w is not None and w.abs().max() > 0  # the expected objective does reach every actor weight
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("alignment", ["next", "current"])
def test_dynamics_backprop_actor_loss_equals_the_hand_computation(alignment):
    """rho = 0 (continuous control), eta != 0: value and gradient of L_actor, both reward alignments."""
    wm, actor, critic, slow, loss, start = _setup(omega=0.5, rho=0.0, entropy_coef=0.3, reward_alignment=alignment)
    out, expected, hand = _loss_and_hand(loss, wm, actor, critic, slow, start)
    torch.testing.assert_close(out["imagination", "target"], hand["targets"].detach(), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(out["imagination", "weight"], hand["weights"])
    torch.testing.assert_close(out["loss_actor"], expected, rtol=1e-4, atol=1e-6)
    _assert_grads_close(_actor_grads(out["loss_actor"], actor), _actor_grads(expected, actor))


@pytest.mark.parametrize("alignment", ["next", "current"])
def test_reinforce_actor_loss_with_discount_head_equals_the_hand_computation(alignment):
    """rho = 1 (discrete control, the MineDojo setting): log-probabilities times the detached advantage against
    the online critic, the discount head's continuation of s_{t+1}, and the cumulative weights."""
    wm, actor, critic, slow, loss, start = _setup(
        action_dim=3,
        distribution="onehot",
        discount_head=True,
        omega=0.5,
        rho=1.0,
        entropy_coef=0.3,
        use_discount_head=True,
        reward_alignment=alignment,
    )
    out, expected, hand = _loss_and_hand(loss, wm, actor, critic, slow, start)
    weights = hand["weights"]
    assert (weights[:, 0] == 1).all() and (weights[:, 1:] < GAMMA + 1e-6).all()  # the head lowers the discount
    torch.testing.assert_close(out["imagination", "weight"], weights)
    torch.testing.assert_close(out["imagination", "target"], hand["targets"].detach(), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(out["loss_actor"], expected, rtol=1e-4, atol=1e-6)
    _assert_grads_close(_actor_grads(out["loss_actor"], actor), _actor_grads(expected, actor))


def test_a_mixed_rho_and_the_persistent_plan_stream_equal_the_hand_computation():
    wm, actor, critic, slow, loss, start = _setup(
        omega=0.5, rho=0.4, entropy_coef=0.3, use_discount_head=True, discount_head=True, plan_stream="persistent"
    )
    out, expected, _ = _loss_and_hand(loss, wm, actor, critic, slow, start, plan_stream="persistent")
    torch.testing.assert_close(out["loss_actor"], expected, rtol=1e-4, atol=1e-6)
    _assert_grads_close(_actor_grads(out["loss_actor"], actor), _actor_grads(expected, actor))


def test_the_entropy_term_lowers_the_loss_by_eta_times_the_weighted_entropy():
    """Same rollout, two values of eta: the losses differ by exactly -delta_eta * mean_t w_t H_t."""
    wm, actor, critic, slow, loss, start = _setup(omega=0.5, rho=0.0, entropy_coef=0.0)
    out0, _, hand = _loss_and_hand(loss, wm, actor, critic, slow, start)
    loss.entropy_coef = 0.25
    out1, _, _ = _loss_and_hand(loss, wm, actor, critic, slow, start)
    torch.manual_seed(7)
    entropy = torch.stack([d.entropy() for d in _hand_rollout(wm, actor, start)[4]], 1)
    assert entropy.mean() != 0
    delta = -0.25 * (hand["weights"] * entropy).mean()
    torch.testing.assert_close(out1["loss_actor"] - out0["loss_actor"], delta.detach(), rtol=1e-4, atol=1e-6)


def test_intrinsic_reward_enters_with_weight_omega_and_a_minus_sign():
    """The target moves by omega * sum_k (prod gamma lambda ...) r_bar: with lambda = 1, rho = 0 and a constant
    discount, V_0 = sum_t gamma^t r_t + gamma^H v(s_H), so d V_0 / d omega = sum_t gamma^t r_bar_t < 0."""
    wm, actor, critic, slow, loss, start = _setup(omega=0.0, rho=0.0, entropy_coef=0.0)
    loss.lmbda = 1.0
    torch.manual_seed(7)
    base = loss(start)["imagination", "target"][:, 0]
    loss.omega = 2.0
    torch.manual_seed(7)
    raised = loss(start)["imagination", "target"][:, 0]
    torch.manual_seed(7)
    feats, plans, *_ = _hand_rollout(wm, actor, start)
    intrinsic = sum(GAMMA**t * -(feats[t + 1] - plans[t + 1]).norm(dim=-1) for t in range(HORIZON))
    assert (intrinsic < 0).all()
    torch.testing.assert_close(raised - base, 2.0 * intrinsic.detach(), rtol=1e-4, atol=1e-5)


def test_value_loss_equals_the_hand_computation_and_trains_only_the_critic():
    wm, actor, critic, slow, loss, start = _setup(
        omega=0.5, rho=0.0, entropy_coef=0.3, use_discount_head=True, discount_head=True
    )
    out, _, hand = _loss_and_hand(loss, wm, actor, critic, slow, start)
    value_loss = ImaginationValueLoss(critic)
    result = value_loss(out)
    feats, latents = hand["feats"], hand["latents"]
    values = torch.stack([critic(feats[t], latents[t]) for t in range(HORIZON)], 1)  # v(s_0) .. v(s_{H-1})
    expected = 0.5 * (hand["weights"] * (values - hand["targets"].detach()).pow(2)).mean()
    torch.testing.assert_close(result["loss_value"], expected, rtol=1e-4, atol=1e-6)
    params = list(critic.parameters())
    got = torch.autograd.grad(result["loss_value"], params)
    want = torch.autograd.grad(expected, params)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w, rtol=1e-4, atol=1e-6)
    # behind the stop-gradients: no actor, slow critic or world-model weight gets a gradient from the value loss
    others = list(actor.parameters()) + list(wm.parameters())
    assert all(p.requires_grad for p in others) and not any(p.requires_grad for p in slow.params.values())
    leaked = torch.autograd.grad(result["loss_value"], others, allow_unused=True)
    assert all(g is None for g in leaked)


def test_shifting_the_slow_critic_moves_each_target_by_its_lambda_weight():
    """Add 1 to every slow-critic value (its output bias): with omega = 0 the targets move by
    c_{H-1} = gamma and c_t = gamma ((1 - lambda) + lambda c_{t+1}): the bootstrap v(s_H) and the (1 - lambda)
    terms of v(s_1) .. v(s_{H-1}) come from the slow critic, and nothing else in the targets does."""
    wm, actor, critic, slow, loss, start = _setup(omega=0.0, rho=0.0, entropy_coef=0.0)
    torch.manual_seed(7)
    base = loss(start)["imagination", "target"]
    with torch.no_grad():
        slow.params[f"net.net.{len(critic.net.net) - 1}.bias"].add_(1.0)
    torch.manual_seed(7)
    shifted = loss(start)["imagination", "target"]
    c = [0.0] * HORIZON
    c[-1] = GAMMA
    for t in reversed(range(HORIZON - 1)):
        c[t] = GAMMA * ((1 - LMBDA) + LMBDA * c[t + 1])
    torch.testing.assert_close(shifted - base, torch.tensor(c).expand_as(base), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("alignment", ["next", "current"])
def test_intrinsic_reward_on_prior_means_equals_the_hand_computation(alignment):
    """intrinsic_states="mean": r_bar = -||cat(loc_trunk, h_trunk) - cat(loc_plan, h_plan)|| at each step, the
    rollout still stepping on samples; value and actor gradient, both alignments, rho = 0."""
    wm, actor, critic, slow, loss, start = _setup(
        omega=0.5, rho=0.0, entropy_coef=0.3, reward_alignment=alignment, intrinsic_states="mean"
    )
    out, expected, hand = _loss_and_hand(loss, wm, actor, critic, slow, start)
    torch.testing.assert_close(out["imagination", "target"], hand["targets"].detach(), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(out["loss_actor"], expected, rtol=1e-4, atol=1e-6)
    _assert_grads_close(_actor_grads(out["loss_actor"], actor), _actor_grads(expected, actor))
    # and it is not the sampled form's reward
    loss.imagination.intrinsic_states = "sample"
    torch.manual_seed(7)
    sampled = loss(start)
    assert (sampled["reward_intrinsic"] - out["reward_intrinsic"]).abs() > 1e-3


def test_prior_mean_intrinsic_reward_does_not_move_with_the_draws_of_the_last_step():
    """With fixed states s_0 .. s_{H-1} and actions, the mean form's r_bar_H depends on no draw of step H; the
    sampled form's does. Two rollouts share every draw but the last trunk and plan samples."""
    wm, actor, *_ = _setup()
    gen = torch.Generator().manual_seed(5)
    state = (
        torch.randn(STARTS, wm.trunk.stoch_size, generator=gen),
        torch.randn(STARTS, wm.trunk.deter_dim, generator=gen),
    )
    action = torch.rand(STARTS, 2, generator=gen) * 2 - 1
    latent, _ = wm.behavior_head.latent_behavior(wm.trunk.feature(state), wm.ban.codebook)
    rewards = {"mean": [], "sample": []}
    for seed in (0, 1):
        torch.manual_seed(seed)
        plan_stats, plan_state = wm.plan.prior_step(state, latent)
        trunk_stats, trunk_state = wm.trunk.prior_step(state, action)
        for form, (a, b) in {
            "mean": (
                wm.trunk.feature((wm.trunk.mean_stoch(trunk_stats), trunk_state[1])),
                wm.plan.feature((wm.plan.mean_stoch(plan_stats), plan_state[1])),
            ),
            "sample": (wm.trunk.feature(trunk_state), wm.plan.feature(plan_state)),
        }.items():
            rewards[form].append(-(a - b).norm(dim=-1))
    torch.testing.assert_close(rewards["mean"][0], rewards["mean"][1], rtol=0, atol=0)
    assert (rewards["sample"][0] - rewards["sample"][1]).abs().max() > 1e-3


def test_prior_means_on_a_trunk_only_rollout_are_refused():
    wm = tiny_world_model(2)
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 2, units=8, layers=1, use_latent=False)
    with pytest.raises(ValueError, match="intrinsic_states='mean'.*plan_stream='none'"):
        TwoStreamImagination(wm, actor, horizon=2, plan_stream="none", intrinsic_states="mean")
    with pytest.raises(ValueError, match="intrinsic_states='x'"):
        TwoStreamImagination(wm, actor, horizon=2, intrinsic_states="x")
