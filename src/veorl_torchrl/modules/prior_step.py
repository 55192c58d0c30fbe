"""One imagination step of VeoRL's world model as TorchRL modules: the trunk prior, and the two-stream step.

TorchRL's imagination stack (:class:`torchrl.envs.model_based.dreamer.DreamerEnv`, the Dreamer actor losses)
drives a *transition* TensorDictModule that reads ``(state, belief, action)`` and overwrites ``state`` and
``belief`` with the next prior state, followed by a *reward* module (the two halves of
:class:`torchrl.modules.WorldModelWrapper`). The ``nn.Module`` s here give VeoRL's parts the signatures of
TorchRL's own (:class:`RSSMPriorStep` is ``torchrl.modules.RSSMPrior``'s ``forward(state, belief, action)``), so
the step modules below are plain ``TensorDictModule`` s over them, with the keys of :class:`PriorKeys`.

In TorchRL's names ``state`` is VeoRL's ``stoch`` (``z_t``) and ``belief`` its ``deter`` (``h_t``); the model
feature is ``cat(state, belief)``.

Trunk step (:func:`make_trunk_prior_module`), from ``s_t`` and ``a_t``:
``s_{t+1} ~ p(. | Trunk(s_t, a_t))``, ``reward = r_hat(s_{t+1})`` (the DreamerV2 layout: the reward of a
transition is predicted from the state it arrives at).

Two-stream step (:func:`make_two_stream_prior_module`), the step of
:class:`~veorl_torchrl.modules.imagination.TwoStreamImagination` given ``a_bar_t`` (``latent``, written for
``s_t`` by the previous step or the env's reset): the plan net predicts ``s_bar_{t+1} = Plan(x_t, a_bar_t)``
with ``x_t = s_t`` (``"rerooted"``) or ``s_bar_t`` (``"persistent"``), the trunk steps ``s_{t+1} = Trunk(s_t,
a_t)``, F_BC gives ``a_bar_{t+1}`` of the new state, and ``reward = r_hat(s_{t+1}) - omega * ||f(s_{t+1}) -
f(s_bar_{t+1})||`` (VeoRL's intrinsic reward, paper Eq. 6, with the ``"next"`` reward alignment).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.modules import WorldModelWrapper

from veorl_torchrl.modules.heads import BehaviorCloningHead, ensemble_reward
from veorl_torchrl.modules.imagination import check_plan_steps_from_trunk
from veorl_torchrl.modules.quantizer import VectorQuantizer
from veorl_torchrl.modules.rssm import RSSM
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = [
    "DEFAULT_KEYS",
    "LatentBehaviorStep",
    "PriorKeys",
    "RSSMPriorStep",
    "StateReward",
    "TwoStreamReward",
    "make_latent_module",
    "make_trunk_prior_module",
    "make_two_stream_prior_module",
]

PlanSource = Literal["rerooted", "persistent"]


@dataclass(frozen=True)
class PriorKeys:
    """TensorDict keys of the imagination step; the defaults are TorchRL's (``DreamerActorLoss`` reads the
    literal key ``"state"``, so keep ``state="state"`` for the stock Dreamer losses)."""

    state: NestedKey = "state"
    belief: NestedKey = "belief"
    action: NestedKey = "action"
    reward: NestedKey = "reward"
    latent: NestedKey = "latent"
    latent_index: NestedKey = "latent_index"
    plan_state: NestedKey = "plan_state"
    plan_belief: NestedKey = "plan_belief"
    prior_prefix: str = "prior"
    plan_prior_prefix: str = "plan_prior"


DEFAULT_KEYS = PriorKeys()
"""TorchRL's names: ``state``, ``belief``, ``action``, ``reward``, ...."""


def _stat_keys(rssm: RSSM, prefix: str) -> list[str]:
    return [f"{prefix}_{name}" for name in rssm.stat_keys]


class RSSMPriorStep(nn.Module):
    """``forward(state, belief, action) -> (*prior_stats, next_state, next_belief)`` of a VeoRL :class:`RSSM`.

    The signature of ``torchrl.modules.RSSMPrior`` (whose outputs are ``prior_mean, prior_std, state, belief``):
    the statistics are ``(loc, scale)`` for Gaussian latents and ``(logits,)`` for categorical ones
    (``rssm.stat_keys``). The values are those of :meth:`RSSM.prior_step`; the driving input is cast to the RSSM's
    parameter dtype. ``sample=False`` takes the prior's mode instead of a draw.
    """

    def __init__(self, rssm: RSSM, *, sample: bool = True) -> None:
        super().__init__()
        self.rssm, self.sample = rssm, sample

    def forward(self, state: Tensor, belief: Tensor, action: Tensor) -> tuple[Tensor, ...]:
        action = action.to(self.rssm.input_action.weight.dtype)
        stats, (stoch, deter) = self.rssm.prior_step((state, belief), action, sample=self.sample)
        return (*stats, stoch, deter)


class LatentBehaviorStep(nn.Module):
    """``forward(state, belief) -> (latent, latent_index)``: ``a_bar = quantize(F_BC(cat(state, belief)))``.

    :meth:`BehaviorCloningHead.latent_behavior` against the BAN's codebook (straight-through vectors, int64
    indices), as the two-stream rollout computes it.
    """

    def __init__(self, behavior_head: BehaviorCloningHead, quantizer: VectorQuantizer) -> None:
        super().__init__()
        self.behavior_head, self.quantizer = behavior_head, quantizer

    def forward(self, state: Tensor, belief: Tensor) -> tuple[Tensor, Tensor]:
        return self.behavior_head.latent_behavior(torch.cat([state, belief], -1), self.quantizer.codebook)


class StateReward(nn.Module):
    """``forward(state, belief) -> reward [*, 1]``: VeoRL's reward head on ``cat(state, belief)``.

    TorchRL's reward spec has a trailing dim of 1; VeoRL's heads return ``[*]``. With a reward ensemble the
    prediction is the members' mean less ``pessimism`` times their std (the rollout's MOPO penalty).
    """

    def __init__(self, reward_head: nn.Module, *, pessimism: float = 0.0) -> None:
        super().__init__()
        members = getattr(reward_head, "num_heads", 1)
        if not pessimism >= 0.0:
            raise ValueError(f"StateReward: pessimism={pessimism}; expected kappa >= 0 (0 turns the penalty off).")
        if pessimism > 0.0 and members < 2:
            raise ValueError(
                f"StateReward: pessimism={pessimism} penalises the reward heads' disagreement, but the head has "
                f"{members} member; build the world model with make_world_model(reward_ensemble=N), N >= 2, or "
                "set pessimism=0."
            )
        self.reward_head, self.pessimism = reward_head, float(pessimism)

    def task_reward(self, feature: Tensor) -> Tensor:
        """The head's (pessimistic) prediction ``[*]`` for features ``[*, F]``."""
        if not self.pessimism:
            return self.reward_head(feature)
        return ensemble_reward(self.reward_head, feature, self.pessimism)[0]

    def forward(self, state: Tensor, belief: Tensor) -> Tensor:
        return self.task_reward(torch.cat([state, belief], -1)).unsqueeze(-1)


class TwoStreamReward(StateReward):
    """``forward(state, belief, plan_state, plan_belief) -> reward [*, 1]``:
    ``r_hat(s) - omega * ||cat(state, belief) - cat(plan_state, plan_belief)||_2``."""

    def __init__(self, reward_head: nn.Module, *, omega: float, pessimism: float = 0.0) -> None:
        super().__init__(reward_head, pessimism=pessimism)
        if not omega >= 0.0:
            raise ValueError(f"TwoStreamReward: omega={omega}; expected >= 0 (0 turns the intrinsic reward off).")
        self.omega = float(omega)

    def forward(self, state: Tensor, belief: Tensor, plan_state: Tensor, plan_belief: Tensor) -> Tensor:
        feature = torch.cat([state, belief], -1)
        reward = self.task_reward(feature)
        if self.omega:
            plan_feature = torch.cat([plan_state, plan_belief], -1)
            reward = reward - self.omega * torch.linalg.vector_norm(feature - plan_feature, dim=-1)
        return reward.unsqueeze(-1)


def make_trunk_prior_module(
    world_model: VeoRLWorldModel, *, keys: PriorKeys = DEFAULT_KEYS, sample: bool = True, pessimism: float = 0.0
) -> WorldModelWrapper:
    """The trunk's one-step prior and reward as a ``WorldModelWrapper(transition, reward)``.

    Reads ``keys.state``, ``keys.belief``, ``keys.action``; overwrites ``state`` and ``belief`` with ``s_{t+1}``
    (a draw, or the mode with ``sample=False``), writes the prior's statistics under ``prior_loc``/``prior_scale``
    (or ``prior_logits``) and ``keys.reward`` ``[*, 1]`` = ``r_hat(s_{t+1})``. Shares the world model's parameters.
    """
    state = [keys.state, keys.belief]
    transition = TensorDictModule(
        RSSMPriorStep(world_model.trunk, sample=sample),
        in_keys=[*state, keys.action],
        out_keys=[*_stat_keys(world_model.trunk, keys.prior_prefix), *state],
    )
    reward = TensorDictModule(StateReward(world_model.reward_head, pessimism=pessimism), state, [keys.reward])
    return WorldModelWrapper(transition, reward)


def make_latent_module(world_model: VeoRLWorldModel, *, keys: PriorKeys = DEFAULT_KEYS) -> TensorDictModule:
    """``(state, belief) -> (latent, latent_index)``: F_BC's latent behaviour of a trunk state."""
    return TensorDictModule(
        LatentBehaviorStep(world_model.behavior_head, world_model.ban.quantizer),
        in_keys=[keys.state, keys.belief],
        out_keys=[keys.latent, keys.latent_index],
    )


def make_two_stream_prior_module(
    world_model: VeoRLWorldModel,
    *,
    plan_stream: PlanSource = "rerooted",
    omega: float = 0.0,
    keys: PriorKeys = DEFAULT_KEYS,
    sample: bool = True,
    pessimism: float = 0.0,
) -> WorldModelWrapper:
    """The two-stream imagination step as a ``WorldModelWrapper(transition, reward)``.

    Reads ``state``, ``belief``, ``action`` (``a_t``), ``latent`` (``a_bar_t`` of ``s_t``) and, for
    ``plan_stream="persistent"``, ``plan_state``/``plan_belief`` (``s_bar_t``). In order: the plan net writes
    ``plan_state``/``plan_belief`` = ``s_bar_{t+1}`` (and ``plan_prior_<stat>``); the trunk overwrites
    ``state``/``belief`` with ``s_{t+1}`` (and writes ``prior_<stat>``); F_BC overwrites ``latent`` and
    ``latent_index`` with ``a_bar_{t+1}``; the reward module writes ``reward`` ``[*, 1]`` =
    ``r_hat(s_{t+1}) - omega * ||f(s_{t+1}) - f(s_bar_{t+1})||``. The noise is drawn plan first, then trunk.
    """
    if plan_stream not in ("rerooted", "persistent"):
        raise ValueError(
            f"make_two_stream_prior_module: plan_stream={plan_stream!r}; expected 'rerooted' or 'persistent' (a "
            "trunk-only step is make_trunk_prior_module)."
        )
    check_plan_steps_from_trunk(world_model, "make_two_stream_prior_module")
    state, plan_state = [keys.state, keys.belief], [keys.plan_state, keys.plan_belief]
    plan = TensorDictModule(
        RSSMPriorStep(world_model.plan, sample=sample),
        in_keys=[*(state if plan_stream == "rerooted" else plan_state), keys.latent],
        out_keys=[*_stat_keys(world_model.plan, keys.plan_prior_prefix), *plan_state],
    )
    trunk = TensorDictModule(
        RSSMPriorStep(world_model.trunk, sample=sample),
        in_keys=[*state, keys.action],
        out_keys=[*_stat_keys(world_model.trunk, keys.prior_prefix), *state],
    )
    reward = TensorDictModule(
        TwoStreamReward(world_model.reward_head, omega=omega, pessimism=pessimism),
        in_keys=[*state, *plan_state],
        out_keys=[keys.reward],
    )
    transition = TensorDictSequential(plan, trunk, make_latent_module(world_model, keys=keys))
    return WorldModelWrapper(transition, reward)
