"""VeoRL's imagination as TorchRL model-based views: the one-step prior modules, the DreamerEnv subclass, and
TorchRL's stock Dreamer actor/value losses on VeoRL's trunk."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.data import OneHot
from torchrl.envs.utils import check_env_specs
from torchrl.modules import MLP, DreamerActor, ProbabilisticActor, TanhNormal
from torchrl.objectives.dreamer import DreamerActorLoss, DreamerValueLoss

from veorl_torchrl.modules import (
    PriorKeys,
    StateReward,
    TwoStreamImagination,
    VeoRLImaginedEnv,
    make_trunk_prior_module,
    make_two_stream_prior_module,
)
from veorl_torchrl.objectives.actor_critic import start_states
from veorl_torchrl.testing.synthetic import target_batch
from veorl_torchrl.testing.tiny_models import tiny_world_model

H = 4
A = 2


def _start(wm, n=6, seed=1):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        state=torch.randn(n, wm.trunk.stoch_size, generator=g),
        belief=torch.randn(n, wm.trunk.deter_dim, generator=g),
        batch_size=[n],
    )


def _features(td, state="state", belief="belief"):
    return torch.cat([td[state], td[belief]], -1)


def _stock_actor(env, latent=False):
    """A TorchRL actor on the trunk features (plus the latent behaviour), built from torchrl's own modules."""
    if latent:
        net = MLP(out_features=2 * A, depth=2, num_cells=16, activation_class=nn.ELU)
        net.append(NormalParamExtractor())
        keys = ["state", "belief", "latent"]
    else:
        net, keys = DreamerActor(A, depth=2, num_cells=16), ["state", "belief"]
    module = TensorDictModule(net, in_keys=keys, out_keys=["loc", "scale"])
    actor = ProbabilisticActor(
        module, in_keys=["loc", "scale"], out_keys=["action"], distribution_class=TanhNormal, spec=env.action_spec
    )
    actor(env.reset())  # torchrl's MLP is lazy: its first call draws the initial weights from the global RNG
    return actor


def _stock_value(env):
    net = MLP(out_features=1, depth=2, num_cells=16, activation_class=nn.ELU)
    value = TensorDictModule(net, in_keys=["state", "belief"], out_keys=["state_value"])
    value(env.reset())  # materialise the lazy layers
    return value


# ------------------------------------------------------------------------------------------ one-step modules
@pytest.mark.parametrize("stoch_type", ["gaussian", "categorical"])
def test_trunk_prior_module_equals_the_rssm_prior_step(stoch_type):
    wm = tiny_world_model(A, stoch_type=stoch_type, num_classes=3)
    module = make_trunk_prior_module(wm)
    td = _start(wm).set("action", torch.rand(6, A) * 2 - 1)
    if stoch_type == "categorical":  # a one-hot-like start state
        td["state"] = td["state"].softmax(-1)
    torch.manual_seed(5)
    out = module(td.clone())
    torch.manual_seed(5)
    stats, (stoch, deter) = wm.trunk.prior_step((td["state"], td["belief"]), td["action"])
    torch.testing.assert_close(out["state"], stoch, rtol=0, atol=0)
    torch.testing.assert_close(out["belief"], deter, rtol=0, atol=0)
    for name, value in zip(wm.trunk.stat_keys, stats, strict=True):
        torch.testing.assert_close(out[f"prior_{name}"], value, rtol=0, atol=0)
    reward = wm.reward_head(torch.cat([stoch, deter], -1))
    torch.testing.assert_close(out["reward"], reward.unsqueeze(-1), rtol=0, atol=0)
    assert out["reward"].shape == (6, 1)
    assert not torch.equal(out["state"], td["state"])  # the step moved the state


def test_trunk_prior_module_modes_and_keys():
    wm = tiny_world_model(A)
    keys = PriorKeys(state="stoch", belief="deter")
    module = make_trunk_prior_module(wm, keys=keys, sample=False)
    assert set(module.in_keys) == {"stoch", "deter", "action"}
    td = TensorDict(stoch=torch.randn(3, 4), deter=torch.randn(3, 16), action=torch.zeros(3, A), batch_size=[3])
    first, second = module(td.clone()), module(td.clone())
    torch.testing.assert_close(first["stoch"], first["prior_loc"], rtol=0, atol=0)  # the mode: no draw
    torch.testing.assert_close(first["stoch"], second["stoch"], rtol=0, atol=0)


@pytest.mark.parametrize("plan_stream", ["rerooted", "persistent"])
def test_two_stream_module_equals_the_hand_step(plan_stream):
    wm = tiny_world_model(A)
    omega = 0.3
    module = make_two_stream_prior_module(wm, plan_stream=plan_stream, omega=omega)
    td = _start(wm).set("action", torch.rand(6, A) * 2 - 1)
    latent, _ = wm.behavior_head.latent_behavior(_features(td), wm.ban.codebook)
    td["latent"] = latent
    td["plan_state"], td["plan_belief"] = torch.randn(6, 4), torch.randn(6, 16)
    torch.manual_seed(7)
    out = module(td.clone())
    torch.manual_seed(7)
    source = (td["state"], td["belief"]) if plan_stream == "rerooted" else (td["plan_state"], td["plan_belief"])
    _, plan_state = wm.plan.prior_step(source, latent)  # the plan net draws first
    _, trunk_state = wm.trunk.prior_step((td["state"], td["belief"]), td["action"])
    torch.testing.assert_close(out["plan_state"], plan_state[0], rtol=0, atol=0)
    torch.testing.assert_close(out["plan_belief"], plan_state[1], rtol=0, atol=0)
    torch.testing.assert_close(out["state"], trunk_state[0], rtol=0, atol=0)
    feature, plan_feature = torch.cat(trunk_state, -1), torch.cat(plan_state, -1)
    next_latent, next_index = wm.behavior_head.latent_behavior(feature, wm.ban.codebook)
    torch.testing.assert_close(out["latent"], next_latent, rtol=0, atol=0)
    assert torch.equal(out["latent_index"], next_index)
    reward = wm.reward_head(feature) - omega * (feature - plan_feature).norm(dim=-1)
    torch.testing.assert_close(out["reward"], reward.unsqueeze(-1))


def test_state_reward_pessimism_is_mean_less_kappa_std():
    wm = tiny_world_model(A, reward_ensemble=3)
    feature = torch.randn(5, wm.trunk.feature_dim)
    members = wm.reward_head.members(feature)
    out = StateReward(wm.reward_head, pessimism=0.5)(feature[:, :4], feature[:, 4:])
    torch.testing.assert_close(out.squeeze(-1), members.mean(0) - 0.5 * members.std(0))
    with pytest.raises(ValueError, match="reward_ensemble"):
        StateReward(tiny_world_model(A).reward_head, pessimism=0.5)


# ------------------------------------------------------------------------------------------ the env
@pytest.mark.parametrize("plan_stream", ["none", "rerooted", "persistent"])
@pytest.mark.parametrize("batch_size", [[], [3]])
def test_env_specs_check(plan_stream, batch_size):
    wm = tiny_world_model(A)
    env = VeoRLImaginedEnv(
        wm, plan_stream=plan_stream, omega=0.0 if plan_stream == "none" else 0.1, batch_size=batch_size
    )
    check_env_specs(env)
    reset = env.reset()
    assert reset.batch_size == torch.Size(batch_size)
    assert (reset["state"] == 0).all() and (reset["belief"] == 0).all()  # the RSSM's zero state
    assert ("latent" in reset.keys()) == (plan_stream != "none")


@pytest.mark.parametrize("plan_stream", ["none", "rerooted", "persistent"])
def test_rollout_from_start_states_equals_a_hand_loop(plan_stream):
    wm = tiny_world_model(A)
    omega = 0.0 if plan_stream == "none" else 0.2
    env = VeoRLImaginedEnv(wm, plan_stream=plan_stream, omega=omega)
    actor = _stock_actor(env, latent=plan_stream != "none")
    start = _start(wm)
    torch.manual_seed(3)
    traj = env.rollout(max_steps=H, policy=actor, tensordict=start.clone())
    assert traj.batch_size == (6, H)
    assert traj["next", "reward"].shape == (6, H, 1)
    torch.manual_seed(3)
    module = (
        make_trunk_prior_module(wm)
        if plan_stream == "none"
        else make_two_stream_prior_module(wm, plan_stream=plan_stream, omega=omega)
    )
    td = start.clone()
    if plan_stream != "none":
        td["plan_state"], td["plan_belief"] = td["state"], td["belief"]
        td["latent"], td["latent_index"] = wm.behavior_head.latent_behavior(_features(td), wm.ban.codebook)
    for t in range(H):
        td = actor(td)
        nxt = module(td.clone())
        torch.testing.assert_close(traj[:, t]["action"], td["action"], rtol=0, atol=0)
        for key in env.observation_spec.keys():
            torch.testing.assert_close(traj[:, t]["next", key], nxt[key], rtol=0, atol=0)
        torch.testing.assert_close(traj[:, t]["next", "reward"], nxt["reward"], rtol=0, atol=0)
        td = nxt.select(*env.observation_spec.keys())
    assert not traj["next", "done"].any()
    torch.testing.assert_close(traj[:, 1:]["state"], traj[:, :-1]["next", "state"], rtol=0, atol=0)


class _GaussianLatentActor(nn.Module):
    """A stand-in actor with the ``LatentActor`` call ``actor(feature, latent) -> dist``."""

    use_latent = True

    def __init__(self, features, code):
        super().__init__()
        self.net = nn.Linear(features + code, A)

    def forward(self, feature, latent):
        return torch.distributions.Normal(torch.tanh(self.net(torch.cat([feature, latent], -1))), 0.3)


class _PolicyStep(nn.Module):
    def __init__(self, actor):
        super().__init__()
        self.actor = actor

    def forward(self, state, belief, latent):
        return self.actor(torch.cat([state, belief], -1), latent).rsample()


class _UnfusedImagination(TwoStreamImagination):
    """The same rollout without the codebook-table path, which passes ``latent=None`` to an actor that is not a
    ``LatentActor`` (imagination.py's ``_fused`` does not check the actor)."""

    def latent_behavior(self, features):
        return super().latent_behavior(features)


@pytest.mark.parametrize(("plan_stream", "mode"), [("rerooted", "categorical"), ("persistent", "regression")])
def test_two_stream_env_reproduces_veorl_two_stream_imagination(plan_stream, mode):
    """With the priors' modes (no RSSM draws), the env's rollout is TwoStreamImagination's, step for step."""
    wm = tiny_world_model(A, behavior_head_mode=mode)
    omega = 0.25
    actor = _GaussianLatentActor(wm.trunk.feature_dim, wm.ban.code_dim)
    imagination = _UnfusedImagination(wm, actor, horizon=H, plan_stream=plan_stream, sample=False)
    env = VeoRLImaginedEnv(wm, plan_stream=plan_stream, omega=omega, sample=False)
    policy = TensorDictModule(_PolicyStep(actor), in_keys=["state", "belief", "latent"], out_keys=["action"])
    start = _start(wm)
    torch.manual_seed(11)
    ours = imagination(TensorDict(stoch=start["state"], deter=start["belief"], batch_size=[6]))
    torch.manual_seed(11)
    traj = env.rollout(max_steps=H, policy=policy, tensordict=start)
    close = dict(rtol=1e-6, atol=1e-6)
    torch.testing.assert_close(traj["action"], ours["action"][:, :H], **close)
    torch.testing.assert_close(_features(traj["next"]), ours["feature"][:, 1:], **close)
    torch.testing.assert_close(
        _features(traj["next"], "plan_state", "plan_belief"), ours["plan_feature"][:, 1:], **close
    )
    torch.testing.assert_close(traj["latent"], ours["latent"][:, :H], **close)
    assert torch.equal(traj["latent_index"], ours["latent_index"][:, :H])
    distance = (ours["feature"][:, 1:] - ours["plan_feature"][:, 1:]).norm(dim=-1)
    torch.testing.assert_close(traj["next", "reward"].squeeze(-1), ours["reward"][:, 1:] - omega * distance, **close)


def test_env_reset_errors_name_the_key_and_the_fix():
    wm = tiny_world_model(A)
    env = VeoRLImaginedEnv(wm)
    veorl_names = TensorDict(stoch=torch.randn(2, 4), deter=torch.randn(2, 16), batch_size=[2])
    with pytest.raises(KeyError, match="rename_key_"):
        env.reset(veorl_names)
    assert VeoRLImaginedEnv(wm, keys=PriorKeys(state="stoch", belief="deter")).reset(veorl_names).batch_size == (2,)
    with pytest.raises(ValueError, match="'belief' has shape"):
        env.reset(TensorDict(state=torch.randn(2, 4), belief=torch.randn(2, 3), batch_size=[2]))
    with pytest.raises(ValueError, match="action_spec"):
        VeoRLImaginedEnv(wm, action_spec=OneHot(5))
    with pytest.raises(ValueError, match="omega"):
        VeoRLImaginedEnv(wm, omega=0.1)
    assert VeoRLImaginedEnv(wm, action_spec=OneHot(A)).action_spec.shape == (A,)


def test_env_decodes_and_stays_on_the_model_dtype():
    wm = tiny_world_model(A).double()
    env = VeoRLImaginedEnv(wm)
    assert env.observation_spec["state"].dtype == env.action_spec.dtype == torch.float64
    traj = env.rollout(max_steps=2, tensordict=_start(wm, n=3))  # random actions, float32 starts cast
    assert traj["next", "state"].dtype == torch.float64
    assert env.decode_obs(traj[:, -1]["next"])["reco_pixels"].shape == (3, 3, 32, 32)


# ------------------------------------------------------------------------------------------ stock Dreamer losses
@pytest.mark.parametrize("plan_stream", ["none", "rerooted"])
def test_stock_dreamer_losses_train_the_actor_and_critic_on_the_frozen_trunk(plan_stream):
    wm = tiny_world_model(A)
    env = VeoRLImaginedEnv(wm, plan_stream=plan_stream, omega=0.0 if plan_stream == "none" else 0.1)
    actor, value = _stock_actor(env, latent=plan_stream != "none"), _stock_value(env)
    start = start_states(wm, target_batch(2, 3, image_size=32, seed=0))
    start.rename_key_("stoch", "state").rename_key_("deter", "belief")
    actor_loss = DreamerActorLoss(actor, value, env, imagination_horizon=H)
    actor_loss.make_value_estimator(gamma=0.99, lmbda=0.95)
    value_loss = DreamerValueLoss(value)
    actor_opt = torch.optim.Adam(actor.parameters(), lr=1e-2)
    value_opt = torch.optim.Adam(value.parameters(), lr=1e-2)
    actor_before = [p.detach().clone() for p in actor.parameters()]
    value_before = [p.detach().clone() for p in value.parameters()]
    wm_before = [p.detach().clone() for p in wm.parameters()]

    losses, fake = actor_loss(start)
    assert fake.batch_size == (6, H)
    assert torch.isfinite(losses["loss_actor"])
    losses["loss_actor"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())
    assert all(p.grad is None for p in wm.parameters())  # hold_out_net(env) froze the world model
    assert all(p.grad is None for p in value.parameters())  # and the value net that bootstraps
    assert all(p.requires_grad for p in wm.parameters())  # ... only for the rollout
    actor_opt.step()
    assert any(not torch.equal(p, q) for p, q in zip(actor.parameters(), actor_before, strict=True))

    actor_opt.zero_grad()
    vlosses, _ = value_loss(fake)
    assert torch.isfinite(vlosses["loss_value"])
    vlosses["loss_value"].backward()
    assert all(p.grad is not None for p in value.parameters())
    assert all(p.grad is None for p in actor.parameters()) and all(p.grad is None for p in wm.parameters())
    value_opt.step()
    assert any(not torch.equal(p, q) for p, q in zip(value.parameters(), value_before, strict=True))
    assert all(torch.equal(p, q) for p, q in zip(wm.parameters(), wm_before, strict=True))


def test_without_the_losses_freeze_the_rollout_reaches_the_world_model():
    """The control for the freeze above: the same rollout outside the loss sends gradients into the trunk."""
    wm = tiny_world_model(A)
    env = VeoRLImaginedEnv(wm)
    traj = env.rollout(max_steps=H, policy=_stock_actor(env), tensordict=_start(wm))
    traj["next", "reward"].sum().backward()
    assert wm.trunk.input_action.weight.grad is not None and wm.reward_head.net[0].weight.grad is not None
