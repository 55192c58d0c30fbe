"""Stage 3: lambda-returns, the two-stream imagination, actor/critic losses and the slow critic."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch.utils._python_dispatch import TorchDispatchMode

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives.actor_critic import (
    ImaginationActorLoss,
    ImaginationValueLoss,
    imagination_latents,
    make_target_updater,
    start_states,
)
from veorl_torchrl.objectives.functional import lambda_return
from veorl_torchrl.testing.autograd_graph import graph_node_names
from veorl_torchrl.testing.synthetic import target_batch
from veorl_torchrl.testing.tiny_models import tiny_world_model

SIZE = 32
HORIZON = 4


def world_model(action_dim=2, **kw):
    return tiny_world_model(action_dim, **kw)


def build(action_dim=2, distribution="truncated_normal", use_latent=True, plan_stream="rerooted", **loss_kw):
    wm = world_model(action_dim)
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    actor = LatentActor(
        features, code, action_dim, distribution=distribution, units=16, layers=2, use_latent=use_latent
    )
    critic = LatentCritic(features, code, units=16, layers=2, use_latent=use_latent)
    imagination = TwoStreamImagination(wm, actor, horizon=HORIZON, plan_stream=plan_stream)
    loss = ImaginationActorLoss(imagination, critic, **loss_kw)
    make_target_updater(loss, "hard", interval=100)  # the slow critic: the loss's target params
    return wm, actor, critic, loss


def starts(wm, seed=0):
    batch = target_batch(2, 3, image_size=SIZE, seed=seed)
    if wm.action_dim != 2:
        batch["action"] = torch.zeros(2, 3, wm.action_dim)
    return start_states(wm, batch)


# ------------------------------------------------------------------------------------------ lambda-returns
def test_lambda_return_matches_a_hand_computation():
    reward = torch.tensor([[1.0, 0.0, 0.0]])
    value = torch.tensor([[0.5, 0.2, 0.1, 0.4]])
    discount = torch.full((1, 3), 0.9)
    lmbda = 0.5
    # Backwards by hand: V_3 = v_3 = 0.4
    v2 = 0.0 + 0.9 * ((1 - lmbda) * 0.4 + lmbda * 0.4)  # 0.36
    v1 = 0.0 + 0.9 * ((1 - lmbda) * 0.1 + lmbda * v2)  # 0.207
    v0 = 1.0 + 0.9 * ((1 - lmbda) * 0.2 + lmbda * v1)  # 1.18315
    torch.testing.assert_close(lambda_return(reward, value, discount, lmbda), torch.tensor([[v0, v1, v2]]))


def test_a_reward_at_the_first_step_raises_the_first_target_most():
    reward = torch.zeros(1, 5)
    reward[0, 0] = 1.0
    value = torch.zeros(1, 6)
    base = lambda_return(torch.zeros(1, 5), value, torch.full((1, 5), 0.99))
    raised = lambda_return(reward, value, torch.full((1, 5), 0.99)) - base
    assert raised[0, 0] == raised.max() and raised[0, 0] == pytest.approx(1.0)
    assert (raised[0, 1:] == 0).all()  # later targets do not see an earlier reward


def test_lambda_return_limits_and_torchrl_equivalence():
    from torchrl.objectives.value.functional import td_lambda_return_estimate

    reward, value, discount = torch.randn(3, 7), torch.randn(3, 8), torch.rand(3, 7)
    one_step = lambda_return(reward, value, discount, 0.0)
    torch.testing.assert_close(one_step, reward + discount * value[:, 1:])
    done = torch.zeros(3, 7, 1, dtype=torch.bool)
    theirs = td_lambda_return_estimate(
        discount.unsqueeze(-1), 0.95, value[:, 1:].unsqueeze(-1), reward.unsqueeze(-1), done=done, terminated=done
    ).squeeze(-1)
    torch.testing.assert_close(lambda_return(reward, value, discount, 0.95), theirs)
    with pytest.raises(ValueError, match=r"value \[\*, T \+ 1\]"):
        lambda_return(reward, value[:, :-1], discount)
    with pytest.raises(ValueError, match="lmbda=1.5"):
        lambda_return(reward, value, discount, 1.5)


# ------------------------------------------------------------------------------------------ imagination
def test_imagination_shapes_and_bounded_actions():
    wm, actor, _, loss = build()
    traj = loss.imagination(starts(wm))
    assert traj.batch_size == (6, HORIZON + 1)
    assert traj["latent"].shape == (6, HORIZON + 1, wm.ban.code_dim)
    assert traj["action"].shape == (6, HORIZON + 1, 2) and not traj["action"][:, -1].any()
    # Truncated-Normal samples stay in the bounds even with a wide policy.
    with torch.no_grad():
        actor.net.net[-1].bias[2:].fill_(20.0)  # std_raw -> std about 2.1
    for _ in range(5):
        action = loss.imagination(starts(wm))["action"]
        assert action.abs().max() <= 1.0


def test_reference_normal_leaves_the_bounds_and_custom_bounds_hold():
    wm = world_model(2)
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 2, distribution="normal", units=16, layers=2)
    with torch.no_grad():
        actor.net.net[-1].bias[2:].fill_(20.0)
    traj = TwoStreamImagination(wm, actor, horizon=HORIZON)(starts(wm))
    assert traj["action"].abs().max() > 1.0  # the reference code's unclipped samples
    bounded = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 2, low=0.0, high=0.5, units=16, layers=2)
    action = TwoStreamImagination(wm, bounded, horizon=HORIZON)(starts(wm))["action"][:, :-1]
    assert action.min() >= 0.0 and action.max() <= 0.5


def test_plan_streams_differ_and_rerooted_starts_from_the_trunk_state():
    wm, actor, _, _ = build()
    start = starts(wm)
    torch.manual_seed(0)
    rerooted = TwoStreamImagination(wm, actor, horizon=HORIZON, plan_stream="rerooted", sample=False)(start)
    persistent = TwoStreamImagination(wm, actor, horizon=HORIZON, plan_stream="persistent", sample=False)(start)
    # Step 1 is the same plan step from s_0 in both modes; later steps differ.
    torch.testing.assert_close(rerooted["plan_feature"][:, 1], persistent["plan_feature"][:, 1])
    assert not torch.allclose(rerooted["plan_feature"][:, 3], persistent["plan_feature"][:, 3])
    with pytest.raises(ValueError, match="plan_stream='ahead'"):
        TwoStreamImagination(wm, actor, plan_stream="ahead")


# ------------------------------------------------------------------------------------------ losses
def test_dynamics_gradient_reaches_the_actor_and_no_world_model_parameter():
    wm, actor, critic, loss = build(rho=0.0, entropy_coef=0.0)
    out = loss(starts(wm))
    out["loss_actor"].backward()
    assert all(p.grad is None for p in wm.parameters())
    assert all(p.grad is None for p in critic.parameters())
    # With eta = 0 and rho = 0 the only path to the actor is its actions through the dynamics.
    assert sum(float(p.grad.abs().sum()) for p in actor.parameters() if p.grad is not None) > 0
    assert all(p.requires_grad for p in wm.parameters())  # unfrozen again afterwards


def test_reinforce_gradient_comes_through_log_probabilities():
    wm, actor, critic, loss = build(rho=1.0, entropy_coef=0.0)
    out = loss(starts(wm))
    imag = out["imagination"]
    latent = imagination_latents(out)
    dist = actor(imag["feature"], latent)
    advantage = (imag["target"] - critic(imag["feature"], latent)).detach()
    expected = -(imag["weight"] * dist.log_prob(imag["action"]) * advantage).mean()
    torch.testing.assert_close(out["loss_actor"], expected)
    got = torch.autograd.grad(out["loss_actor"], list(actor.parameters()), allow_unused=True)
    want = torch.autograd.grad(expected, list(actor.parameters()), allow_unused=True)
    for g, w in zip(got, want, strict=True):
        torch.testing.assert_close(g, w)


def test_intrinsic_reward_is_zero_when_streams_agree_and_omega_zero_removes_it():
    wm, _, _, loss = build(omega=0.5)
    features = torch.randn(3, HORIZON + 1, wm.trunk.feature_dim)
    traj = TensorDict(
        feature=features, plan_feature=features.clone(), reward=torch.randn(3, HORIZON + 1), batch_size=[3, HORIZON + 1]
    )
    reward, task, intrinsic = loss._rewards(traj)
    assert intrinsic.abs().max() == 0 and torch.equal(reward, task)
    traj["plan_feature"] = features + 1.0
    reward, task, intrinsic = loss._rewards(traj)
    torch.testing.assert_close(intrinsic, torch.full_like(intrinsic, -(wm.trunk.feature_dim**0.5)))
    torch.testing.assert_close(reward, task + 0.5 * intrinsic)
    loss.omega = 0.0
    reward, task, _ = loss._rewards(traj)
    assert torch.equal(reward, task)


def test_intrinsic_rows_follow_the_reward_alignment_and_the_rollouts_next_stacks():
    wm, _, _, loss = build(omega=1.0)
    features = torch.zeros(2, HORIZON + 1, 3)
    predicted = features.clone()
    predicted[..., 0] = torch.arange(HORIZON + 1.0)  # ||s_t - s_bar_t|| = t
    traj = TensorDict(
        feature=features, plan_feature=predicted, reward=torch.zeros(2, HORIZON + 1), batch_size=[2, HORIZON + 1]
    )
    assert loss._rewards(traj)[2][0].tolist() == [-1.0, -2.0, -3.0, -4.0]  # r_bar(s_{t+1})
    loss.reward_alignment = "current"
    assert loss._rewards(traj)[2][0].tolist() == [0.0, -1.0, -2.0, -3.0]  # r_bar(s_t), none at the start state
    # The rollout's contiguous stacks of s_1 .. s_H are the trajectory's rows, and the loss prefers them.
    traj, extras = loss.imagination._rollout(starts(wm), latent_vectors=False)
    assert torch.equal(extras["next_feature"], traj["feature"][:, 1:])
    assert torch.equal(extras["next_plan_feature"], traj["plan_feature"][:, 1:])
    swapped = {"next_feature": extras["next_plan_feature"], "next_plan_feature": extras["next_plan_feature"]}
    assert loss._rewards(traj, swapped)[2].abs().max() == 0  # read from extras, not from the trajectory


def test_reward_alignment_and_reversed_lambda_flag():
    wm, _, _, loss = build()
    rewards = torch.arange(HORIZON + 1.0).expand(2, -1)
    traj = TensorDict(
        feature=torch.zeros(2, HORIZON + 1, 3),
        plan_feature=torch.zeros(2, HORIZON + 1, 3),
        reward=rewards,
        batch_size=[2, HORIZON + 1],
    )
    assert loss._rewards(traj)[1][0].tolist() == [1.0, 2.0, 3.0, 4.0]  # r_hat(s_{t+1})
    loss.reward_alignment = "current"
    assert loss._rewards(traj)[1][0].tolist() == [0.0, 1.0, 2.0, 3.0]  # the reference code's r_hat(s_t)
    torch.manual_seed(3)
    forward = build(reverse_lambda_bug=False)
    torch.manual_seed(3)
    backward = build(reverse_lambda_bug=True)
    start = starts(forward[0])
    torch.manual_seed(4)
    a = forward[3](start)["imagination", "target"]
    torch.manual_seed(4)
    b = backward[3](start)["imagination", "target"]
    torch.testing.assert_close(b, a.flip(-1))


def test_value_loss_regresses_on_detached_targets():
    wm, _, critic, loss = build()
    out = loss(starts(wm))
    value_loss = ImaginationValueLoss(critic)
    result = value_loss(out)
    imag = out["imagination"]
    expected = 0.5 * (imag["weight"] * (critic(imag["feature"], imagination_latents(out)) - imag["target"]) ** 2).mean()
    torch.testing.assert_close(result["loss_value"], expected)
    result["loss_value"].backward()
    assert all(p.grad is not None for p in critic.parameters())
    with pytest.raises(KeyError, match="set_keys"):
        value_loss(TensorDict({}, batch_size=[]))


class _UnfusedImagination(TwoStreamImagination):
    """Overrides ``latent_behavior``, which turns the codebook-table shortcuts of the rollout and losses off."""

    def latent_behavior(self, features):
        return super().latent_behavior(features)


def test_fused_rollout_and_losses_match_the_plain_computation():
    wm, actor, critic, loss = build(rho=0.5)
    assert loss.imagination._fused()
    plain_imagination = _UnfusedImagination(wm, actor, horizon=HORIZON)
    assert not plain_imagination._fused()
    plain = ImaginationActorLoss(plain_imagination, critic, rho=0.5)  # its target params: the same copy
    make_target_updater(plain, "hard", interval=100)
    start = starts(wm)
    results = []
    for module in (loss, plain):
        torch.manual_seed(3)
        out = module(start)
        grads = torch.autograd.grad(out["loss_actor"], list(actor.parameters()))
        value = ImaginationValueLoss(critic)(out)["loss_value"]
        results.append((out, grads, value, torch.autograd.grad(value, list(critic.parameters()))))
    (fused, fused_grads, fused_value, fused_vgrads), (ref, ref_grads, ref_value, ref_vgrads) = results
    # The fused output names its latents by index into the codebook; the plain one carries the vectors.
    assert "latent" not in fused["imagination"].keys() and "latent_codebook" in fused.keys()
    assert "latent" in ref["imagination"].keys() and "latent_codebook" not in ref.keys()
    torch.testing.assert_close(imagination_latents(fused), ref["imagination", "latent"])
    torch.testing.assert_close(fused["loss_actor"], ref["loss_actor"])
    torch.testing.assert_close(fused_value, ref_value)
    for a, b in zip(fused_grads + fused_vgrads, ref_grads + ref_vgrads, strict=True):
        torch.testing.assert_close(a, b)


class _CountBatchedGemms(TorchDispatchMode):
    def __init__(self):
        super().__init__()
        self.bmm = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.bmm += func is torch.ops.aten.bmm.default
        return func(*args, **(kwargs or {}))


def test_fused_losses_run_one_gemm_per_layer_on_sliced_trajectories():
    # The value heads read [N, H] slices of the trajectory (non-contiguous, with gradient): unflattened, torch's
    # matmul would run N small GEMMs against an expanded weight (a batched GEMM) in forward and backward.
    wm, actor, critic, loss = build()
    start = starts(wm)
    with _CountBatchedGemms() as mode:
        out = loss(start)
        (out["loss_actor"] + ImaginationValueLoss(critic)(out)["loss_value"]).backward()
    assert mode.bmm == 0
    assert all(p.grad is not None for p in actor.parameters())


def test_value_loss_refuses_latent_indices_of_the_wrong_form():
    wm, _, critic, loss = build()
    out = loss(starts(wm))
    out["imagination", "latent_index"] = out["imagination", "latent_index"].float()
    with pytest.raises(ValueError, match="latent_index is torch.float32"):
        ImaginationValueLoss(critic)(out)


def test_slow_critic_changes_only_every_interval_updates():
    """The loss's target params under a trained critic: a copy of the critic after every 100th updater step,
    unchanged in between, never a gradient into them."""
    wm, _, critic, loss = build()
    updater = make_target_updater(loss, "hard", interval=100)  # stepped here (build's own one is not)
    optimizer = torch.optim.SGD(critic.parameters(), lr=0.1)
    x, z = torch.randn(4, wm.trunk.feature_dim), torch.randn(4, wm.ban.code_dim)

    def targets():
        return [t.clone() for t in loss.target_critic_params.values(True, True)]

    snapshot = targets()
    for update in range(1, 201):
        optimizer.zero_grad()
        critic(x, z).pow(2).mean().backward()
        optimizer.step()
        updater.step()
        same = all(torch.equal(a, b) for a, b in zip(snapshot, targets(), strict=True))
        if update % 100 == 0:
            assert not same
            assert all(torch.equal(a, b) for a, b in zip(targets(), critic.parameters(), strict=True))
            snapshot = targets()
        else:
            assert same
    assert not any(t.requires_grad for t in loss.target_critic_params.values(True, True))


def test_value_stop_grad_cuts_the_bootstrap_path():
    wm, actor, _, loss = build(rho=0.0, entropy_coef=0.0, omega=0.0, value_stop_grad=True)
    with torch.no_grad():
        for p in wm.reward_head.parameters():
            p.zero_()  # no reward signal: only the value bootstrap could carry gradient
    out = loss(starts(wm))
    grads = torch.autograd.grad(out["loss_actor"], list(actor.parameters()), allow_unused=True)
    assert all(g is None or g.abs().max() == 0 for g in grads)
    loss.value_stop_grad = False
    out = loss(starts(wm))
    grads = torch.autograd.grad(out["loss_actor"], list(actor.parameters()), allow_unused=True)
    assert any(g is not None and g.abs().max() > 0 for g in grads)


def test_discrete_actions_end_to_end():
    wm, actor, critic, loss = build(action_dim=5, distribution="onehot", rho=1.0, entropy_coef=3e-4, omega=1e-5)
    out = loss(starts(wm))
    actions = out["imagination", "action"]
    # Straight-through one-hot samples: exact 0/1 up to float rounding, one 1 per row.
    assert (actions - actions.round()).abs().max() < 1e-6 and (actions.round().sum(-1) == 1).all()
    out["loss_actor"].backward()
    ImaginationValueLoss(critic)(out)["loss_value"].backward()
    assert any(p.grad is not None for p in actor.parameters()) and all(p.grad is None for p in wm.parameters())
    mode = actor.mode(actor(out["imagination", "feature"], imagination_latents(out)))
    assert (mode.sum(-1) == 1).all()


def test_ablation_without_latent_input_ignores_the_latent():
    wm, actor, critic, _ = build(use_latent=False)
    features = torch.randn(3, wm.trunk.feature_dim)
    a = critic(features, torch.randn(3, wm.ban.code_dim))
    b = critic(features, None)
    torch.testing.assert_close(a, b)
    assert actor.net.in_features == wm.trunk.feature_dim


def test_bad_arguments():
    wm, actor, critic, _ = build()
    with pytest.raises(ValueError, match="rho=2"):
        ImaginationActorLoss(TwoStreamImagination(wm, actor), critic, rho=2)
    with pytest.raises(ValueError, match="use_discount_head=True but the world model has no discount head"):
        ImaginationActorLoss(TwoStreamImagination(wm, actor), critic, use_discount_head=True)
    with pytest.raises(ValueError, match="distribution='beta'"):
        LatentActor(4, 2, 2, distribution="beta")
    with pytest.raises(ValueError, match="pass the latent-behaviour vector"):
        critic(torch.randn(2, wm.trunk.feature_dim))


def test_start_state_keys_can_be_moved_with_set_keys():
    wm, _, _, loss = build()
    start = starts(wm)
    loss.set_keys(stoch=("start", "stoch"), deter=("start", "deter"))
    out = loss(TensorDict({"start": start}, batch_size=[]))
    assert out["imagination"].batch_size == (6, HORIZON)
    with pytest.raises(KeyError, match=r"no \('start', 'stoch'\).*set_keys\(stoch=\.\.\.\)"):
        loss(start)


def test_value_loss_on_no_states_returns_no_values():
    critic = LatentCritic(6, 4, units=8, layers=2)
    values = ImaginationValueLoss(critic)._coded_values(
        torch.randn(0, 5, 6), torch.randn(3, 4), torch.zeros(0, 5, dtype=torch.long)
    )
    assert values.shape == (0, 5)


def test_fused_losses_clone_nothing_in_the_backward():
    # An in-place op on a view (the first layer's addmm_ or an in-place ELU on reshaped rows) records CopySlices,
    # which clones the whole base tensor in the backward pass.
    wm, _, critic, loss = build()
    out = loss(starts(wm))
    total = out["loss_actor"] + ImaginationValueLoss(critic)(out)["loss_value"]
    names = graph_node_names(total)
    assert "CopySlices" not in names and "AddmmBackward0" in names


def _coded_setup(rows_shape, code_dim=4, codes=3):
    from veorl_torchrl.modules.actor_critic import _latent_rows

    torch.manual_seed(0)
    critic = LatentCritic(6, code_dim, units=8, layers=2)
    codebook = torch.randn(codes, code_dim)
    index = torch.randint(0, codes, rows_shape)
    features = torch.randn(*rows_shape, 6)
    weights = torch.nn.functional.one_hot(index, codes).float().requires_grad_(True)
    return critic, codebook, _latent_rows(critic, codebook), features, index, weights


def test_coded_forward_on_zero_rows_with_weights():
    from veorl_torchrl.modules.actor_critic import _coded_forward

    critic, _, table, features, index, weights = _coded_setup((0, 3))
    assert _coded_forward(critic.net, features, index, table, weights).shape == (0, 3, 1)


@pytest.mark.parametrize("autocast", [False, True])
def test_coded_forward_matches_the_plain_net_and_follows_autocast(autocast):
    from veorl_torchrl.modules.actor_critic import _coded_forward, _latent_rows

    critic, codebook, _, features, index, weights = _coded_setup((5, 3))
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        plain = critic.net(torch.cat([features, codebook[index]], -1))
        coded = _coded_forward(critic.net, features, index, _latent_rows(critic, codebook), weights)
    assert coded.dtype == plain.dtype == (torch.bfloat16 if autocast else torch.float32)
    tolerance = {"atol": 0.05, "rtol": 0.05} if autocast else {}
    torch.testing.assert_close(coded.float(), plain.float(), **tolerance)
