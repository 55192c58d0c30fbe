"""``TwoStreamImagination(fused=...)``: the codebook-table fast path against the plain computation, and its rule for
modules it cannot serve (the plain computation, the reason recorded once)."""

from __future__ import annotations

import warnings

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.codebook_tables import FastPath, supports
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.objectives.actor_critic import (
    ImaginationActorLoss,
    ImaginationValueLoss,
    imagination_latents,
    make_target_updater,
)
from veorl_torchrl.testing.tiny_models import tiny_world_model

H, N = 4, 6

SETTINGS = {
    "dynamics": dict(),
    "reinforce_discrete": dict(rho=1.0, discrete=True),
    "mixed_persistent_discount": dict(rho=0.4, plan_stream="persistent", use_discount_head=True),
    "prior_means_current": dict(intrinsic_states="mean", reward_alignment="current", rho=0.3),
    "trunk_only": dict(plan_stream="none", omega=0.0),
    "value_stop_grad": dict(value_stop_grad=True, rho=0.5),
}


def _models(setting: dict, seed: int = 0):
    setting = dict(setting)
    discrete = setting.pop("discrete", False)
    plan_stream = setting.pop("plan_stream", "rerooted")
    intrinsic_states = setting.pop("intrinsic_states", "sample")
    torch.manual_seed(seed)
    wm = tiny_world_model(3, discount_head=setting.get("use_discount_head", False))
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    use_latent = plan_stream != "none"
    distribution = "onehot" if discrete else "truncated_normal"
    actor = LatentActor(features, code, 3, distribution=distribution, units=16, layers=2, use_latent=use_latent)
    critic = LatentCritic(features, code, units=16, layers=2, use_latent=use_latent)
    kw = dict(horizon=H, plan_stream=plan_stream, intrinsic_states=intrinsic_states)
    return wm, actor, critic, kw, {"omega": 0.5, "entropy_coef": 0.3, **setting}


def _start(wm, seed: int = 3) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        stoch=torch.randn(N, wm.trunk.stoch_size, generator=gen),
        deter=torch.randn(N, wm.trunk.deter_dim, generator=gen),
        batch_size=[N],
    )


def _update(loss: ImaginationActorLoss, critic: nn.Module, actor: nn.Module, start: TensorDict):
    """One behaviour update's losses and gradients (the actor's from loss_actor, the critic's from loss_value)."""
    torch.manual_seed(7)
    out = loss(start)
    actor_grads = torch.autograd.grad(out["loss_actor"], list(actor.parameters()))
    value = ImaginationValueLoss(critic)(out)["loss_value"]
    critic_grads = torch.autograd.grad(value, list(critic.parameters()))
    return out, value, actor_grads, critic_grads


@pytest.mark.parametrize("name", sorted(SETTINGS))
def test_switch_on_and_off_give_the_same_losses_and_gradients(name):
    wm, actor, critic, kw, loss_kw = _models(SETTINGS[name])
    losses = {}
    for fused in (True, False):
        loss = ImaginationActorLoss(TwoStreamImagination(wm, actor, fused=fused, **kw), critic, **loss_kw)
        make_target_updater(loss)
        losses[fused] = loss
        assert loss.fused is fused
    start = _start(wm)
    fast, plain = (_update(losses[fused], critic, actor, start) for fused in (True, False))
    two_stream = kw["plan_stream"] != "none"
    # the switch changes the computation: tables and kept actor outputs on, nothing of it off
    assert losses[True].imagination.fast_path == FastPath(actor_outputs=True, code_tables=two_stream)
    assert losses[False].imagination.fast_path == FastPath()
    assert ("latent_codebook" in fast[0].keys()) is two_stream and "latent_codebook" not in plain[0].keys()
    torch.testing.assert_close(fast[0]["imagination", "target"], plain[0]["imagination", "target"])
    torch.testing.assert_close(fast[0]["loss_actor"], plain[0]["loss_actor"])
    torch.testing.assert_close(fast[1], plain[1])
    if two_stream:
        torch.testing.assert_close(imagination_latents(fast[0]), imagination_latents(plain[0]))
    for a, b in zip(fast[2] + fast[3], plain[2] + plain[3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)
    assert any(g.abs().sum() > 0 for g in fast[2]) and any(g.abs().sum() > 0 for g in fast[3])


def test_switch_off_rollout_keeps_nothing_for_the_loss_and_gives_the_vectors():
    wm, actor, _, kw, _ = _models({})
    imagination = TwoStreamImagination(wm, actor, fused=False, **kw)
    record = imagination.rollout(_start(wm), latent_vectors=False)
    assert record.actor_out is None and record.code_weights is None
    assert "latent" in record.trajectory.keys()  # the plain rollout has the vectors anyway
    assert not imagination._fused() and imagination.fused_fallback == ()


class _ShiftedActor(LatentActor):
    """A LatentActor whose forward is its own: the fast path cannot reuse its network outputs."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.latents_seen: list[torch.Tensor | None] = []

    def forward(self, features, latent=None):
        self.latents_seen.append(latent)
        return super().forward(features, latent)


class _StandInActor(nn.Module):
    """Not a LatentActor at all: ``actor(feature, latent) -> Normal``, which needs the latent vector."""

    use_latent = True

    def __init__(self, features: int, code: int, actions: int):
        super().__init__()
        self.net = nn.Linear(features + code, actions)

    def forward(self, feature, latent):
        return torch.distributions.Normal(torch.tanh(self.net(torch.cat([feature.detach(), latent], -1))), 0.3)


def _built_quietly(*args, **kwargs) -> tuple[TwoStreamImagination, list[warnings.WarningMessage]]:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        imagination = TwoStreamImagination(*args, **kwargs)
    return imagination, [w for w in caught if issubclass(w.category, UserWarning)]


@pytest.mark.parametrize("kind", ["latent_actor_subclass", "stand_in_module"])
def test_an_actor_the_fast_path_cannot_serve_runs_plain_with_the_reason_recorded_once(kind):
    wm, _, _, kw, _ = _models({})
    features, code = wm.trunk.feature_dim, wm.ban.code_dim
    torch.manual_seed(1)
    if kind == "stand_in_module":
        actor = _StandInActor(features, code, 3)
    else:
        actor = _ShiftedActor(features, code, 3, units=16, layers=2)
    imagination, caught = _built_quietly(wm, actor, fused=True, **kw)
    message = str(caught[0].message)
    assert len(caught) == 1 and "fused=True" in message and type(actor).__name__ in message
    assert imagination.fast_path == FastPath(reasons=imagination.fused_fallback)
    assert len(imagination.fused_fallback) == 1 and type(actor).__name__ in imagination.fused_fallback[0]
    plain, none = _built_quietly(wm, actor, fused=False, **kw)
    assert none == []  # the plain computation, asked for, says nothing
    start = _start(wm)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # recorded once: rolling out warns no more
        torch.manual_seed(5)
        traj = imagination(start)  # before the fix: actor(feature, None) and a TypeError here
        torch.manual_seed(5)
        reference = plain(start)
    # the plain rollout, draw for draw, with the latent vectors handed to the actor
    for key in reference.keys():
        assert torch.equal(traj[key], reference[key]), key
    if isinstance(actor, _ShiftedActor):
        seen = actor.latents_seen[:H]
        assert all(latent is not None for latent in seen)
        assert torch.equal(torch.stack(seen, 1), traj["latent"][:, :H])


def test_the_loss_runs_a_custom_actor_and_its_gradients_reach_it():
    wm, _, critic, kw, loss_kw = _models(dict(rho=0.5))
    torch.manual_seed(1)
    actor = _ShiftedActor(wm.trunk.feature_dim, wm.ban.code_dim, 3, units=16, layers=2)
    imagination, _ = _built_quietly(wm, actor, **kw)  # fused=True, the default
    loss = ImaginationActorLoss(imagination, critic, **loss_kw)
    make_target_updater(loss)
    out = loss(_start(wm))
    assert "latent" in out["imagination"].keys() and "latent_codebook" not in out.keys()
    out["loss_actor"].backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())


def test_a_regression_head_keeps_the_actor_outputs_without_tables():
    wm = tiny_world_model(3, behavior_head_mode="regression")
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 3, units=16, layers=2)
    path = supports(TwoStreamImagination(wm, actor, fused=False, horizon=H))
    assert path.actor_outputs and not path.code_tables
    assert len(path.reasons) == 1 and "'regression'" in path.reasons[0]
    imagination, caught = _built_quietly(wm, actor, horizon=H)
    assert imagination.fast_path == path and len(caught) == 1
    record = imagination.rollout(_start(wm))
    assert record.actor_out is not None and record.code_weights is None


class _ShiftedCritic(LatentCritic):
    def forward(self, features, latent=None, *, detach_input=True):
        return super().forward(features, latent, detach_input=detach_input) + 1.0


def test_a_critic_the_table_cannot_serve_gets_the_vectors_and_the_reason_is_recorded():
    wm, actor, _, kw, loss_kw = _models(dict(rho=0.5))
    torch.manual_seed(2)
    critic = _ShiftedCritic(wm.trunk.feature_dim, wm.ban.code_dim, units=16, layers=2)
    losses = {}
    for fused in (True, False):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            losses[fused] = ImaginationActorLoss(TwoStreamImagination(wm, actor, fused=fused, **kw), critic, **loss_kw)
        messages = [str(w.message) for w in caught if issubclass(w.category, UserWarning)]
        if fused:
            assert len(messages) == 1 and "_ShiftedCritic" in messages[0]
            assert len(losses[fused].fused_fallback) == 1 and "_ShiftedCritic" in losses[fused].fused_fallback[0]
        else:
            assert messages == [] and losses[fused].fused_fallback == ()
        make_target_updater(losses[fused])
    start = _start(wm)
    fast, plain = (_update(losses[fused], critic, actor, start) for fused in (True, False))
    torch.testing.assert_close(fast[0]["loss_actor"], plain[0]["loss_actor"])
    torch.testing.assert_close(fast[1], plain[1])
    for a, b in zip(fast[2] + fast[3], plain[2] + plain[3], strict=True):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_the_switch_must_be_a_bool():
    wm, actor, _, kw, _ = _models({})
    with pytest.raises(TypeError, match=r"fused='yes'.*True .*or False"):
        TwoStreamImagination(wm, actor, fused="yes", **kw)
