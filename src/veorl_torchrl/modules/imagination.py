"""Two-stream imagination: the trunk net acts, the plan net says where the latent behaviour would lead.

From start states ``s_0`` (detached trunk posteriors of a target batch), for ``t = 0 .. H-1``:

1. ``a_bar_t = quantize(F_BC(feature(s_t)))`` (straight-through, from the BAN codebook);
2. the plan net predicts ``s_bar_{t+1} = Plan(x_t, a_bar_t)`` where ``x_t`` is the trunk state ``s_t``
   (``plan_stream="rerooted"``, the reference code: one plan step from the current trunk state, every step) or
   the plan net's own previous prediction ``s_bar_t`` with ``s_bar_0 = s_0`` (``"persistent"``, the other
   reading of the paper's equation: an open-loop plan-net rollout driven by the trunk's behaviours);
3. the actor samples ``a_t ~ pi(s_t, a_bar_t)`` (reparameterised / straight-through);
4. the trunk net steps ``s_{t+1} = Trunk(s_t, a_t)``.

The task reward of every state is the reward head's prediction ``r_hat(s_t)``; with a reward ensemble
(:class:`~veorl_torchrl.modules.heads.RewardEnsemble`) and ``pessimism=kappa > 0`` it is the members' mean less
``kappa`` times their standard deviation, the uncertainty penalty of MOPO (Yu et al. 2020; MOReL, Kidambi et al.
2020, halts the rollout on the same disagreement instead).

Horizon ``H`` steps: ``H + 1`` states ``s_0 .. s_H``, ``H`` targets; the paper's ``L = H + 1`` (the default
``H = 14`` gives the paper's and the reference code's ``L = 15`` states).

The rollout keeps the graph through the world model's *activations*, so the actor gets gradients through the
dynamics, the reward head and the plan step; the world model's *parameters* must be frozen by the caller
(the loss modules do it) so that no world-model weight is trained here.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor, nn

from veorl_torchrl.modules.actor_critic import (
    LatentActor,
    _coded_forward,
    _feature_weight,
    _inputs,
    _latent_rows,
    _splittable,
)
from veorl_torchrl.modules.code_rows import code_rows
from veorl_torchrl.modules.heads import BehaviorCloningHead, reward_members
from veorl_torchrl.modules.rssm import RSSM
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = ["TwoStreamImagination", "check_plan_steps_from_trunk"]

PlanStream = Literal["rerooted", "persistent", "none"]
IntrinsicStates = Literal["sample", "mean"]
OUT_KEYS = ("stoch", "deter", "feature", "plan_feature", "latent", "latent_index", "action", "reward")
MEAN_KEYS = ("feature_mean", "plan_feature_mean")
TRUNK_KEYS = ("stoch", "deter", "feature", "action", "reward")


def check_plan_steps_from_trunk(world_model: VeoRLWorldModel, caller: str) -> None:
    """Raise unless the plan net can be stepped from trunk states: both RSSMs with the same state sizes."""
    trunk, plan = world_model.trunk, world_model.plan
    if (trunk.stoch_size, trunk.deter_dim) != (plan.stoch_size, plan.deter_dim):
        raise ValueError(
            f"{caller}: the plan net is stepped from trunk states, so both RSSMs need the same state sizes; got "
            f"trunk (stoch {trunk.stoch_size}, deter {trunk.deter_dim}) and plan (stoch {plan.stoch_size}, deter "
            f"{plan.deter_dim}): build both with the same stoch_dim and deter_dim."
        )


class TwoStreamImagination(TensorDictModuleBase):
    """Roll the trunk net under the actor and the plan net under the latent behaviours, ``horizon`` steps.

    Args:
        world_model: the trained :class:`~veorl_torchrl.modules.world_model.VeoRLWorldModel`.
        actor: the :class:`~veorl_torchrl.modules.actor_critic.LatentActor`.
        horizon: imagination horizon ``H`` in steps (14): ``H + 1`` states ``s_0 .. s_H`` and ``H`` transitions,
            so ``H`` lambda-targets; the paper's ``L = H + 1`` (``L = 15`` states, as the reference code's 15
            imagined states with 14 targets).
        plan_stream: ``"rerooted"`` (reference code), ``"persistent"``, or ``"none"``: the trunk net alone, no
            latent behaviour and no plan-net prediction (offline DreamerV2, the paper's baseline; the actor must be
            built with ``use_latent=False``, and the output has no ``plan_feature``, ``latent``, ``latent_index``).
        sample: sample the RSSM priors (True, as the reference code) or take their means.
        intrinsic_states: what the intrinsic reward compares. ``"sample"`` (the paper's ``-||s_t - s_bar_t||`` on the
            rollout's states, the reference code): two independently sampled states, whose distance is mostly
            sampling noise. ``"mean"``: the features of the two priors' means ``cat(E[z_t], h_t)``, deterministic
            given the previous state and action, so the reward depends on the action and not on the draws; the
            rollout itself still steps on the sampled states. The output then also has ``feature_mean`` and
            ``plan_feature_mean`` (row 0: ``feature(s_0)``, no prediction).

    A ``TensorDictModuleBase``: ``forward(start)`` takes a TensorDict ``[N]`` with ``stoch`` and ``deter`` (any
    batch shape is flattened) and returns a TensorDict ``[N, H + 1]``:

    * ``stoch``, ``deter``, ``feature``: trunk states ``s_0 .. s_H``;
    * ``plan_feature``: ``feature(s_bar_t)`` for ``t >= 1``; row 0 holds ``feature(s_0)`` (no prediction);
    * ``latent`` (``[N, H + 1, code_dim]``), ``latent_index``: ``a_bar_t`` for every state;
    * ``action``: ``a_t`` taken at ``s_t`` (row ``H`` is zero: no action is taken at the last state);
    * ``reward``: ``r_hat(s_t)`` from the reward head (row 0 is not a reward of this rollout); with
      ``pessimism``, ``mean_i r_i(s_t) - kappa * std_i r_i(s_t)`` over the ensemble's members;
    * ``reward_std`` (a reward ensemble only): ``std_i r_i(s_t)``, the members' disagreement (``correction=1``,
      the unbiased variance's root).

    ``pessimism``: ``kappa >= 0`` (0, the default: the ensemble's mean, or the one head's prediction). The
    penalty is part of the reward, so the actor's dynamics gradient also pushes it away from states where the
    heads disagree. Needs a world model with a :class:`~veorl_torchrl.modules.heads.RewardEnsemble` of ``N >= 2``
    heads (``make_world_model(reward_ensemble=N)``).
    """

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        actor: LatentActor,
        *,
        horizon: int = 14,
        plan_stream: PlanStream = "rerooted",
        sample: bool = True,
        intrinsic_states: IntrinsicStates = "sample",
        pessimism: float = 0.0,
    ) -> None:
        super().__init__()
        if horizon < 1:
            raise ValueError(f"TwoStreamImagination: horizon={horizon}; expected >= 1.")
        if plan_stream not in ("rerooted", "persistent", "none"):
            raise ValueError(
                f"TwoStreamImagination: plan_stream={plan_stream!r}; expected 'rerooted', 'persistent' or 'none'."
            )
        if plan_stream == "none" and getattr(actor, "use_latent", False):
            raise ValueError(
                "TwoStreamImagination: plan_stream='none' computes no latent behaviour, but the actor was built with "
                "use_latent=True; build it with use_latent=False."
            )
        if intrinsic_states not in ("sample", "mean"):
            raise ValueError(
                f"TwoStreamImagination: intrinsic_states={intrinsic_states!r}; expected 'sample' (the rollout's "
                "states) or 'mean' (the priors' means)."
            )
        if intrinsic_states == "mean" and plan_stream == "none":
            raise ValueError(
                "TwoStreamImagination: intrinsic_states='mean' compares the trunk with the plan net, but "
                "plan_stream='none' has no plan net; use intrinsic_states='sample' (it is unused there)."
            )
        members = getattr(world_model.reward_head, "num_heads", 1)
        if not pessimism >= 0.0:
            raise ValueError(
                f"TwoStreamImagination: pessimism={pessimism}; expected kappa >= 0 (0 turns the penalty off)."
            )
        if pessimism > 0.0 and members < 2:
            raise ValueError(
                f"TwoStreamImagination: pessimism={pessimism} penalises the reward heads' disagreement, but the world "
                f"model has {members} reward head; build it with make_world_model(reward_ensemble=N) with N >= 2 "
                "(model.reward_ensemble) or set pessimism=0."
            )
        check_plan_steps_from_trunk(world_model, "TwoStreamImagination")
        self.world_model, self.actor = world_model, actor
        self.pessimism, self.ensemble = float(pessimism), members >= 2
        self.horizon, self.plan_stream, self.sample = horizon, plan_stream, sample
        self.intrinsic_states = intrinsic_states
        self.in_keys = ["stoch", "deter"]
        self.out_keys = [k for k in OUT_KEYS if plan_stream != "none" or k in TRUNK_KEYS]
        if intrinsic_states == "mean":
            self.out_keys += list(MEAN_KEYS)
        if self.ensemble:
            self.out_keys.append("reward_std")

    def latent_behavior(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """``a_bar = quantize(F_BC(features))``: ``(vector, index)``."""
        wm = self.world_model
        return wm.behavior_head.latent_behavior(features, wm.ban.codebook)

    def forward(self, start: TensorDictBase) -> TensorDict:
        return self._rollout(start)[0]

    def rewards(self, features: Tensor) -> dict[str, Tensor]:
        """The rollout's task reward of ``features`` ``[*, F]``: ``{"reward": [*]}``, plus ``"reward_std"`` (the
        members' std) for a reward ensemble, whose ``"reward"`` is ``mean - pessimism * std``."""
        head = self.world_model.reward_head
        if not self.ensemble:
            return {"reward": head(features)}
        members = reward_members(head, features)
        mean, std = members.mean(0), members.std(0)
        return {"reward": mean - self.pessimism * std if self.pessimism else mean, "reward_std": std}

    def latent_vectors(self, weights: Tensor, dtype: torch.dtype) -> Tensor:
        """The latent behaviours ``w @ C`` of the straight-through weights :meth:`_rollout` returns in
        ``extras["weights"]`` (the trajectory's ``latent`` entry, with its gradient into F_BC)."""
        return self._vectors(weights, dtype)

    def _fused(self) -> bool:
        """Whether the rollout may use the codebook tables (see :meth:`_rollout`): a categorical F_BC head picks
        exact codebook rows, and the plan net is a plain :class:`RSSM` driven by codes of the codebook's size."""
        wm = self.world_model
        head, plan = wm.behavior_head, wm.plan
        return (
            type(self).latent_behavior is TwoStreamImagination.latent_behavior
            and type(head) is BehaviorCloningHead
            and head.mode == "categorical"
            and type(plan).prior_step is RSSM.prior_step
            and plan.action_dim == wm.ban.codebook.shape[-1]
        )

    def _latent(self, features: Tensor, fused: bool) -> tuple[Tensor | None, Tensor, Tensor | None]:
        """``latent_behavior(features)`` or, when ``fused``, ``(None, index, w)`` with ``w`` the straight-through
        one-hot weights of the code (``vector = w @ C``, computed for all states at once by :meth:`_vectors`)."""
        if not fused:
            return (*self.latent_behavior(features), None)
        head = self.world_model.behavior_head
        # BehaviorCloningHead.latent_behavior (categorical mode), keeping the weights and leaving out the vector.
        probs = head.net(features).float().softmax(-1)
        index = probs.argmax(-1)
        weights = nn.functional.one_hot(index, head.num_codes).to(probs.dtype) + (probs - probs.detach())
        return None, index, weights

    def _vectors(self, weights: Tensor, dtype: torch.dtype) -> Tensor:
        """The latent-behaviour vectors ``w @ C`` (as ``BehaviorCloningHead.latent_behavior``) of stacked weights."""
        with torch.autocast(weights.device.type, enabled=False):
            vectors = weights @ self.world_model.ban.codebook.float()
        return vectors.to(dtype)

    def _trunk_rollout(self, start: TensorDictBase) -> tuple[TensorDict, dict[str, Tensor | None]]:
        """``plan_stream="none"``: the actor drives the trunk net alone (no F_BC, no plan step)."""
        wm, actor = self.world_model, self.actor
        trunk_state = (
            start["stoch"].reshape(-1, start["stoch"].shape[-1]),
            start["deter"].reshape(-1, start["deter"].shape[-1]),
        )
        feature = wm.trunk.feature(trunk_state)
        keep_actor = isinstance(actor, LatentActor) and type(actor).forward is LatentActor.forward
        stochs, deters, features, actions, actor_outs = [trunk_state[0]], [trunk_state[1]], [feature], [], []
        for _ in range(self.horizon):
            if keep_actor:
                out = actor.net(feature.detach())
                actor_outs.append(out)
                dist = actor._distribution(out)
            else:
                dist = actor(feature, None)
            action = dist.rsample().to(feature.dtype)
            _, trunk_state = wm.trunk.prior_step(trunk_state, action, sample=self.sample)
            feature = wm.trunk.feature(trunk_state)
            actions.append(action)
            stochs.append(trunk_state[0])
            deters.append(trunk_state[1])
            features.append(feature)
        actions.append(torch.zeros_like(actions[-1]))
        feature_seq = torch.stack(features, 1)
        out = {
            "stoch": torch.stack(stochs, 1),
            "deter": torch.stack(deters, 1),
            "feature": feature_seq,
            "action": torch.stack(actions, 1),
            **self.rewards(feature_seq),
        }
        extras = {"actor_out": torch.stack(actor_outs, 1) if keep_actor else None, "weights": None}
        return TensorDict(out, batch_size=[feature.shape[0], self.horizon + 1]), extras

    def _rollout(
        self, start: TensorDictBase, latent_vectors: bool = True
    ) -> tuple[TensorDict, dict[str, Tensor | None]]:
        """``forward``'s rollout, and what the actor loss can reuse from it (not public API).

        With ``latent_vectors=False`` a fused rollout leaves ``latent`` out of the trajectory (``latent_index`` and
        ``extras["weights"]`` describe it; :meth:`latent_vectors` makes it when needed): with the paper's identity
        BAN projection it is a ``[N, H + 1, 2048]`` tensor that the fused losses never read.

        Returns ``(trajectory, extras)`` with ``extras["actor_out"]`` the actor network's outputs at
        ``s_0 .. s_{H-1}`` (``[N, H, *]``; the loss rebuilds the same distributions from them instead of
        re-evaluating the actor) and ``extras["weights"]`` the straight-through one-hot weights of ``a_bar`` at
        every state (``[N, H + 1, K]``), each None where not computed; a two-stream rollout also gives
        ``extras["next_feature"]`` and ``extras["next_plan_feature"]``: ``feature`` and ``plan_feature`` at
        ``t = 1 .. H`` (``[N, H, F]``, the same values as the trajectory's rows, contiguous and cheaper to
        differentiate than its slices).

        Speed: a latent behaviour is a codebook row ``a_bar = w @ C``, so every linear map of it is a map of the
        ``K`` codes: the plan net's input projection is ``w @ (C W^T)`` and the actor's (detached) latent input
        ``sg(w) @ (C W_l^T)``, one small table per rollout (rows gathered by code index,
        :func:`~veorl_torchrl.modules.code_rows.code_rows`) instead of a ``code_dim``-wide product per state and
        step (``code_dim`` is 2048 with the paper's identity BAN projection). Same values up to float rounding,
        same gradients (including the straight-through path into F_BC), same random draws.
        """
        if self.plan_stream == "none":
            return self._trunk_rollout(start)
        wm, actor, plan = self.world_model, self.actor, self.world_model.plan
        stoch = start["stoch"].reshape(-1, start["stoch"].shape[-1])
        deter = start["deter"].reshape(-1, start["deter"].shape[-1])
        trunk_state = (stoch, deter)
        plan_state = trunk_state
        feature = wm.trunk.feature(trunk_state)
        fused = self._fused()
        keep_actor = isinstance(actor, LatentActor) and type(actor).forward is LatentActor.forward
        split_actor = fused and keep_actor and _splittable(actor, feature.shape[-1], wm.ban.code_dim)
        if fused:
            codebook = wm.ban.codebook
            plan_table = nn.functional.linear(codebook, plan.input_action.weight)  # [K, hidden]
        if split_actor:
            actor_table = _latent_rows(actor, codebook.detach())  # the actor's input is detached
            actor_weight = _feature_weight(actor.net, feature.shape[-1])
        stochs, deters, features, plan_features = [stoch], [deter], [feature], [feature]
        latents, indices, actions, all_weights, actor_outs = [], [], [], [], []
        means: tuple[list[Tensor], list[Tensor]] | None = ([], []) if self.intrinsic_states == "mean" else None
        for _ in range(self.horizon):
            latent, index, weights = self._latent(feature, fused)
            source = trunk_state if self.plan_stream == "rerooted" else plan_state
            if fused:
                plan_input = _plan_input(weights, index, plan_table, plan)
                plan_stats, plan_state = _prior_step_projected(plan, source, plan_input, self.sample)
            else:
                plan_stats, plan_state = plan.prior_step(source, latent, sample=self.sample)
            if keep_actor:
                if split_actor:  # the actor's input is detached: a plain gather of its latent rows by code index
                    out = _coded_forward(actor.net, feature.detach(), index, actor_table, feature_weight=actor_weight)
                else:
                    out = actor.net(_inputs(feature, latent, actor.use_latent))
                actor_outs.append(out)
                dist = actor._distribution(out)
            else:
                dist = actor(feature, latent)
            action = dist.rsample()
            trunk_stats, trunk_state = wm.trunk.prior_step(trunk_state, action.to(feature.dtype), sample=self.sample)
            feature = wm.trunk.feature(trunk_state)
            latents.append(latent)
            indices.append(index)
            all_weights.append(weights)
            actions.append(action.to(feature.dtype))
            stochs.append(trunk_state[0])
            deters.append(trunk_state[1])
            features.append(feature)
            plan_features.append(plan.feature(plan_state))
            if means is not None:  # the priors' means, cat(E[z], h): what intrinsic_states="mean" compares
                means[0].append(wm.trunk.feature((wm.trunk.mean_stoch(trunk_stats), trunk_state[1])))
                means[1].append(plan.feature((plan.mean_stoch(plan_stats), plan_state[1])))
        last_latent, last_index, last_weights = self._latent(feature, fused)
        latents.append(last_latent)
        indices.append(last_index)
        all_weights.append(last_weights)
        actions.append(torch.zeros_like(actions[-1]))
        # s_1 .. s_H stacked on their own (what the loss reads: a slice of the whole stack would cost a zero-filled
        # [N, H + 1, F] gradient per use in the backward pass), and the whole trajectory concatenated from it
        next_feature = torch.stack(features[1:], 1)
        feature_seq = torch.cat([features[0].unsqueeze(1), next_feature], 1)
        next_plan_feature = torch.stack(plan_features[1:], 1)
        weight_seq = torch.stack(all_weights, 1) if fused else None
        out = {
            "stoch": torch.stack(stochs, 1),
            "deter": torch.stack(deters, 1),
            "feature": feature_seq,
            "plan_feature": torch.cat([features[0].unsqueeze(1), next_plan_feature], 1),
            "latent_index": torch.stack(indices, 1),
            "action": torch.stack(actions, 1),
            **self.rewards(feature_seq),
        }
        if not fused:
            out["latent"] = torch.stack(latents, 1)
        elif latent_vectors:
            out["latent"] = self._vectors(weight_seq, feature.dtype)
        extras = {
            "actor_out": torch.stack(actor_outs, 1) if keep_actor else None,
            "weights": weight_seq,
            "next_feature": next_feature,
            "next_plan_feature": next_plan_feature,
        }
        if means is not None:
            for key, seq in zip(MEAN_KEYS, means, strict=True):
                extras[f"next_{key}"] = torch.stack(seq, 1)
                out[key] = torch.cat([features[0].unsqueeze(1), extras[f"next_{key}"]], 1)
        return TensorDict(out, batch_size=[stoch.shape[0], self.horizon + 1]), extras


def _plan_input(weights: Tensor, index: Tensor, table: Tensor, plan: RSSM) -> Tensor:
    """``plan.input_action(weights @ C)`` from the table ``C W^T`` (the bias, if any, outside the weights)."""
    projected = code_rows(weights, index, table)
    bias = plan.input_action.bias
    return projected if bias is None else projected + bias


def _prior_step_projected(
    rssm: RSSM, state: tuple[Tensor, Tensor], action_proj: Tensor, sample: bool
) -> tuple[tuple[Tensor, ...], tuple[Tensor, Tensor]]:
    """``rssm.prior_step(state, action)`` given the input layer's action half ``input_action(action)``."""
    stoch, deter = state
    deter = rssm._recurrent(stoch, deter, action_proj)
    stats = rssm.prior_stats(deter)
    return stats, (rssm.sample(stats, sample=sample), deter)
