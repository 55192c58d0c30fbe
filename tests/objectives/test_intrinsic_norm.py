"""``ImaginationActorLoss(intrinsic_norm="task")``: the intrinsic reward moved to zero mean and the task reward's
std over the batch's imagined steps, with detached statistics (ours; ``"none"`` is the paper's raw form)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives.actor_critic import ImaginationActorLoss, make_target_updater, start_states
from veorl_torchrl.testing.synthetic import target_batch
from veorl_torchrl.testing.tiny_models import tiny_world_model

HORIZON, OMEGA = 4, 0.5


def build(plan_stream="rerooted", **loss_kw):
    wm = tiny_world_model(2)
    features, code, latent = wm.trunk.feature_dim, wm.ban.code_dim, plan_stream != "none"
    actor = LatentActor(features, code, 2, units=16, layers=2, use_latent=latent)
    critic = LatentCritic(features, code, units=16, layers=2, use_latent=latent)
    imagination = TwoStreamImagination(wm, actor, horizon=HORIZON, plan_stream=plan_stream)
    loss = ImaginationActorLoss(imagination, critic, **loss_kw)
    make_target_updater(loss, "hard", interval=100)
    return wm, loss


def trajectory(requires_grad=False, seed=0):
    """A hand-made ``[3, H + 1]`` trajectory: task rewards of ~0.01, intrinsic rewards of ~-5."""
    gen = torch.Generator().manual_seed(seed)
    feature = torch.randn(3, HORIZON + 1, 8, generator=gen)
    plan = feature + 2.0 * torch.randn(3, HORIZON + 1, 8, generator=gen)
    reward = 0.01 * torch.randn(3, HORIZON + 1, generator=gen)
    for t in (feature, plan, reward):
        t.requires_grad_(requires_grad)
    return TensorDict(feature=feature, plan_feature=plan, reward=reward, batch_size=[3, HORIZON + 1])


def by_hand(traj, alignment):
    """``(reward, raw r_bar before the shift, r_bar_n before the shift)`` from the raw tensors."""
    task = traj["reward"][:, 1:] if alignment == "next" else traj["reward"][:, :-1]
    raw = -(traj["feature"][:, 1:] - traj["plan_feature"][:, 1:]).pow(2).sum(-1).sqrt()  # r_bar(s_1) .. r_bar(s_H)
    mean = raw.detach().mean()
    std = ((raw.detach() - mean) ** 2).mean().sqrt()
    normalised = (raw - mean) / (std + 1e-8) * task.detach().std(correction=0)
    shifted = normalised
    if alignment == "current":  # r_bar_n(s_t), none at the start state
        shifted = torch.cat([torch.zeros_like(normalised[:, :1]), normalised[:, :-1]], 1)
    return task + OMEGA * shifted, raw, normalised


@pytest.mark.parametrize("alignment", ["next", "current"])
def test_task_norm_reward_matches_a_hand_computation(alignment):
    _, loss = build(omega=OMEGA, reward_alignment=alignment, intrinsic_norm="task")
    traj = trajectory()
    stats = {}
    reward, task, intrinsic = loss._rewards(traj, None, stats)
    want, raw, normalised = by_hand(traj, alignment)
    torch.testing.assert_close(reward, want)
    # the returned intrinsic reward is the raw one, shifted as in the paper's form
    _, none_loss = build(omega=OMEGA, reward_alignment=alignment)
    torch.testing.assert_close(intrinsic, none_loss._rewards(traj)[2], rtol=0, atol=0)
    assert raw.mean() < -2.0 and task.abs().mean() < 0.05  # the scales this option is for
    # the normalised part has zero mean and the task reward's std over the steps in the statistics
    std, mean = torch.std_mean(normalised, correction=0)
    torch.testing.assert_close(mean, torch.tensor(0.0), atol=1e-7, rtol=0)
    torch.testing.assert_close(std, task.std(correction=0))
    torch.testing.assert_close(stats["intrinsic_scale"], task.std(correction=0) / (raw.std(correction=0) + 1e-8))
    if alignment == "current":
        assert (reward[:, 0] == task[:, 0]).all()  # the start state's zero pad stays 0, out of the statistics


def test_statistics_are_detached():
    """With detached statistics the gradient of ``reward.sum()`` is ``omega * scale`` times that of ``r_bar.sum()``;
    differentiating the mean would make it 0 (``sum(x - mean(x)) = 0``), and the sum of squares of the standardised
    ``r_bar_n / scale`` would be the constant ``N H`` (gradient 0) if the stds were differentiated."""
    _, loss = build(omega=OMEGA, intrinsic_norm="task")
    traj = trajectory(requires_grad=True)
    stats = {}
    reward, task, intrinsic = loss._rewards(traj, None, stats)
    leaves = [traj["feature"], traj["plan_feature"], traj["reward"]]
    got = torch.autograd.grad(reward.sum(), leaves, retain_graph=True)
    want = torch.autograd.grad(task.sum() + OMEGA * stats["intrinsic_scale"] * intrinsic.sum(), leaves)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w)
    assert got[0].abs().max() > 1e-3  # not the 0 of a differentiated mean
    reward, task, _ = loss._rewards(traj)
    scale = stats["intrinsic_scale"]
    standardised = (reward - task) / (OMEGA * scale)  # sum of squares: N H if the stds were differentiated
    got = torch.autograd.grad(standardised.pow(2).sum(), leaves[:2])
    want = torch.autograd.grad((by_hand(traj, "next")[2] / scale).pow(2).sum(), leaves[:2])
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w)
        assert g.abs().max() > 1e-3  # not the 0 of differentiated stds


def test_none_is_todays_loss_bit_for_bit_and_task_logs_its_scale():
    torch.manual_seed(1)
    wm, default = build(omega=OMEGA)
    torch.manual_seed(1)
    _, none = build(omega=OMEGA, intrinsic_norm="none")
    torch.manual_seed(1)
    _, task = build(omega=OMEGA, intrinsic_norm="task")
    start = start_states(wm, target_batch(2, 3, image_size=32, seed=0))
    outs = []
    for loss in (default, none, task):
        torch.manual_seed(2)
        outs.append(loss(start))
    a, b, c = outs
    assert torch.equal(a["loss_actor"], b["loss_actor"])
    assert torch.equal(a["imagination", "target"], b["imagination", "target"])
    assert "intrinsic_scale" not in a.keys() and "intrinsic_scale" in c.keys()
    assert torch.equal(a["reward_intrinsic"], c["reward_intrinsic"])  # logged raw, the same rollout
    assert not torch.equal(a["imagination", "target"], c["imagination", "target"])
    assert c["intrinsic_scale"] > 0 and not c["intrinsic_scale"].requires_grad
    c["loss_actor"].backward()


def test_invalid_values_are_refused():
    with pytest.raises(ValueError, match=r"intrinsic_norm='batch'.*\['none', 'task'\]"):
        build(intrinsic_norm="batch")
    with pytest.raises(ValueError, match=r"intrinsic_norm='task'.*plan_stream='none'.*intrinsic_norm='none'"):
        build(plan_stream="none", omega=0.0, intrinsic_norm="task")
    build(plan_stream="none", omega=0.0)  # the default still builds the trunk-only rollout
