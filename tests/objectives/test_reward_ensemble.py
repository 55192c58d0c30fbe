"""The reward ensemble and the rollout's uncertainty penalty ``mean - kappa * std`` (MOPO-style), by hand.

Every expected value is recomputed from the members' own outputs (each head called on its own) with explicit
sums: the ensemble's mean, the unbiased std, the trunk loss's mean Gaussian NLL over members, the rollout's
pessimistic reward and the actor loss's ``reward_disagreement``.
"""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.heads import RewardEnsemble, RewardHead, reward_members
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives.actor_critic import ImaginationActorLoss, frozen, make_target_updater, start_states
from veorl_torchrl.objectives.trunk import TrunkLoss
from veorl_torchrl.testing.synthetic import target_batch
from veorl_torchrl.testing.tiny_models import tiny_world_model

HEADS = 4


def _members(head: RewardEnsemble, features: torch.Tensor) -> list[torch.Tensor]:
    return [member(features) for member in head.heads]


def _hand_std(values: list[torch.Tensor]) -> torch.Tensor:
    mean = sum(values) / len(values)
    return (sum((v - mean) ** 2 for v in values) / (len(values) - 1)).sqrt()


# ------------------------------------------------------------------------------------------------ the heads
def test_ensemble_mean_members_and_different_initialisations():
    torch.manual_seed(0)
    head = RewardEnsemble(6, num_heads=HEADS, hidden=8)
    features = torch.randn(3, 5, 6)
    before = features.clone()
    members = head.members(features)
    assert members.shape == (HEADS, 3, 5)
    by_hand = _members(head, features)
    for i in range(HEADS):
        torch.testing.assert_close(members[i], by_hand[i])
    torch.testing.assert_close(head(features), sum(by_hand) / HEADS)  # forward: the members' mean
    assert torch.equal(features, before)
    weights = [m.net[0].weight for m in head.heads]
    assert all(not torch.equal(weights[0], w) for w in weights[1:])  # each member its own initialisation
    assert _hand_std(by_hand).min() > 0  # so they disagree before any training


def test_single_head_is_a_plain_reward_head_with_one_member():
    head = RewardHead(6, hidden=8)
    features = torch.randn(4, 6)
    torch.testing.assert_close(head.members(features), head(features)[None])
    torch.testing.assert_close(reward_members(head, features), head(features)[None])
    custom = torch.nn.Linear(6, 1)  # a head without members(): one member
    assert reward_members(lambda x: custom(x).squeeze(-1), features).shape == (1, 4)


def test_ensemble_size_errors_name_the_argument():
    for bad in (1, 0, 2.0, True):
        with pytest.raises(ValueError, match=rf"num_heads={bad!r}; expected an int >= 2"):
            RewardEnsemble(6, num_heads=bad)
    with pytest.raises(ValueError, match=r"reward_ensemble=0; expected an int >= 1 \(1: one reward head\)"):
        tiny_world_model(2, reward_ensemble=0)


def test_make_world_model_keeps_the_one_head_state_dict_and_builds_the_ensemble():
    one = tiny_world_model(2)
    assert type(one.reward_head) is RewardHead
    assert {k for k in one.state_dict() if k.startswith("reward_head.")} == {
        f"reward_head.net.{i}.{p}" for i in (0, 2, 4) for p in ("weight", "bias")
    }
    many = tiny_world_model(2, reward_ensemble=HEADS)
    assert isinstance(many.reward_head, RewardEnsemble) and len(many.reward_head.heads) == HEADS
    features = torch.randn(3, many.trunk.feature_dim)
    assert many.reward_head(features).shape == (3,)  # the callers' form: one reward per state


# ------------------------------------------------------------------------------------------------ trunk loss
def test_trunk_loss_averages_the_members_nll_and_trains_every_member():
    torch.manual_seed(0)
    wm = tiny_world_model(2, reward_ensemble=HEADS)
    loss = TrunkLoss(wm)
    batch = TensorDict({"target": target_batch(2, 5, image_size=32, seed=1)}, batch_size=[])
    torch.manual_seed(3)
    out = loss(batch)
    torch.manual_seed(3)
    _, post = loss.observe(batch)  # the same posterior draws
    features = torch.cat([post["stoch"], post["deter"]], -1)
    reward = batch["target", "reward"]
    nll = [
        (0.5 * (reward - pred) ** 2 + 0.5 * math.log(2 * math.pi)).mean() for pred in _members(wm.reward_head, features)
    ]
    expected = sum(nll) / HEADS
    torch.testing.assert_close(out["loss_trunk_reward"], expected)
    out["loss_trunk_reward"].backward()
    for i, member in enumerate(wm.reward_head.heads):  # each member gets 1/N of its own regression gradient
        want = torch.autograd.grad(nll[i] / HEADS, list(member.parameters()), retain_graph=True)
        for p, w in zip(member.parameters(), want, strict=True):
            torch.testing.assert_close(p.grad, w, rtol=1e-4, atol=1e-7)


# ------------------------------------------------------------------------------------------------ the rollout
def _rollout(plan_stream="rerooted", pessimism=1.0, heads=HEADS):
    torch.manual_seed(0)
    wm = tiny_world_model(2, reward_ensemble=heads)
    use_latent = plan_stream != "none"
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 2, units=16, layers=2, use_latent=use_latent)
    critic = LatentCritic(wm.trunk.feature_dim, wm.ban.code_dim, units=16, layers=2, use_latent=use_latent)
    imagination = TwoStreamImagination(wm, actor, horizon=3, plan_stream=plan_stream, pessimism=pessimism)
    start = start_states(wm, target_batch(2, 3, image_size=32, seed=0))
    return wm, actor, critic, imagination, start


@pytest.mark.parametrize("plan_stream", ["rerooted", "persistent", "none"])
@pytest.mark.parametrize("kappa", [0.0, 1.5])
def test_rollout_reward_is_mean_minus_kappa_std_for_both_algorithms(plan_stream, kappa):
    wm, actor, _, imagination, start = _rollout(plan_stream, kappa)
    with frozen(wm):
        traj = imagination(start)
    members = _members(wm.reward_head, traj["feature"])
    mean, std = sum(members) / HEADS, _hand_std(members)
    torch.testing.assert_close(traj["reward"], mean - kappa * std, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(traj["reward_std"], std, rtol=1e-5, atol=1e-6)
    assert "reward_std" in imagination.out_keys
    if kappa:  # the penalty is part of the reward: its gradient reaches the actor (through the imagined states)
        grads = torch.autograd.grad(traj["reward_std"][:, 1:].sum(), list(actor.parameters()), allow_unused=True)
        assert any(g is not None and g.abs().sum() > 0 for g in grads)


def test_one_head_rollout_has_no_std_and_the_old_reward():
    wm, _, _, imagination, start = _rollout(pessimism=0.0, heads=1)
    traj = imagination(start)
    assert "reward_std" not in traj.keys() and "reward_std" not in imagination.out_keys
    torch.testing.assert_close(traj["reward"], wm.reward_head(traj["feature"]))


def test_pessimism_errors_name_the_field_and_the_fix():
    with pytest.raises(ValueError, match=r"pessimism=1.0 .* 1 reward head; build it with .*reward_ensemble=N"):
        _rollout(pessimism=1.0, heads=1)
    with pytest.raises(ValueError, match=r"pessimism=-0.5; expected kappa >= 0"):
        _rollout(pessimism=-0.5)
    with pytest.raises(ValueError, match=r"pessimism=nan"):
        _rollout(pessimism=float("nan"))


@pytest.mark.parametrize("alignment", ["next", "current"])
@pytest.mark.parametrize("plan_stream", ["rerooted", "none"])
def test_actor_loss_reports_the_disagreement_and_uses_the_pessimistic_reward(alignment, plan_stream):
    wm, actor, critic, imagination, start = _rollout(plan_stream, 2.0)
    loss = ImaginationActorLoss(imagination, critic, omega=0.0, reward_alignment=alignment, entropy_coef=0.0)
    make_target_updater(loss)
    torch.manual_seed(7)
    out = loss(start)
    torch.manual_seed(7)
    with frozen(wm):
        traj = imagination(start)  # the same draws
    members = _members(wm.reward_head, traj["feature"])
    std = _hand_std(members)
    rows = slice(1, None) if alignment == "next" else slice(0, -1)
    torch.testing.assert_close(out["reward_disagreement"], std[:, rows].mean(), rtol=1e-5, atol=1e-6)
    pessimistic = (sum(members) / HEADS - 2.0 * std)[:, rows]
    torch.testing.assert_close(out["reward_task"], pessimistic.mean(), rtol=1e-5, atol=1e-6)
    _, _, one_critic, one_head, one_start = _rollout(plan_stream, 0.0, heads=1)
    plain = ImaginationActorLoss(one_head, one_critic, omega=0.0)
    make_target_updater(plain)
    assert "reward_disagreement" not in plain(one_start).keys()
