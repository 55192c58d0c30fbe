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

Two computations of the same rollout, one switch: ``fused=True`` (the default) runs the codebook-table fast path
of :mod:`~veorl_torchrl.modules.codebook_tables` (the first layers that read ``a_bar_t`` as per-code tables, the
actor's outputs kept for the loss); ``fused=False`` runs the plain computation written out above, the reference.
"""

from __future__ import annotations

import warnings
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor
from torch.distributions import Distribution

from veorl_torchrl.modules.actor_critic import LatentActor
from veorl_torchrl.modules.codebook_tables import CodebookSteps, FastPath, code_vectors, supports
from veorl_torchrl.modules.heads import ensemble_reward
from veorl_torchrl.modules.imagined_rollout import ImaginedRollout
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = ["ImaginedRollout", "TwoStreamImagination", "check_plan_steps_from_trunk"]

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
        actor: the :class:`~veorl_torchrl.modules.actor_critic.LatentActor` (or any module called as
            ``actor(feature, latent) -> distribution``).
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
        pessimism: ``kappa >= 0`` (0, the default: the ensemble's mean, or the one head's prediction). The
            penalty is part of the reward, so the actor's dynamics gradient also pushes it away from states where
            the heads disagree. Needs a world model with a :class:`~veorl_torchrl.modules.heads.RewardEnsemble` of
            ``N >= 2`` heads (``make_world_model(reward_ensemble=N)``).
        fused: the codebook-table fast path (True, the default; :mod:`~veorl_torchrl.modules.codebook_tables`):
            the first layers that read a latent behaviour (the plan net's input, the actor's) run as per-code
            tables, and the rollout keeps the actor's outputs for the loss; the same values up to float rounding,
            the same gradients and draws. ``False``: the plain computation, the reference. With ``True``, a part the
            fast path cannot serve (an actor other than a plain ``LatentActor``, a regression F_BC head, ...) runs
            the plain computation; the reasons are recorded once, in :attr:`fused_fallback` and a ``UserWarning``
            at construction. :attr:`fast_path` says what runs fused. The stage-3 losses read the same switch.

    A ``TensorDictModuleBase``: ``forward(start)`` takes a TensorDict ``[N]`` with ``stoch`` and ``deter`` (any
    batch shape is flattened) and returns a TensorDict ``[N, H + 1]``, :meth:`rollout`'s ``trajectory``:

    * ``stoch``, ``deter``, ``feature``: trunk states ``s_0 .. s_H``;
    * ``plan_feature``: ``feature(s_bar_t)`` for ``t >= 1``; row 0 holds ``feature(s_0)`` (no prediction);
    * ``latent`` (``[N, H + 1, code_dim]``), ``latent_index``: ``a_bar_t`` for every state;
    * ``action``: ``a_t`` taken at ``s_t`` (row ``H`` is zero: no action is taken at the last state);
    * ``reward``: ``r_hat(s_t)`` from the reward head (row 0 is not a reward of this rollout); with
      ``pessimism``, ``mean_i r_i(s_t) - kappa * std_i r_i(s_t)`` over the ensemble's members;
    * ``reward_std`` (a reward ensemble only): ``std_i r_i(s_t)``, the members' disagreement (``correction=1``,
      the unbiased variance's root).

    :meth:`rollout` returns the typed record :class:`~veorl_torchrl.modules.imagined_rollout.ImaginedRollout`:
    that trajectory and what the losses reuse (the actor's outputs, the code weights, contiguous next-state
    stacks). Override :meth:`rollout` (``forward`` is ``rollout(start).trajectory``), not ``forward``.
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
        fused: bool = True,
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
        if not isinstance(fused, bool):
            raise TypeError(
                f"TwoStreamImagination: fused={fused!r}; expected True (the codebook-table fast path) or False (the "
                "plain computation)."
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
        self.fused = fused
        self.fast_path: FastPath = supports(self) if fused else FastPath()
        self.fused_fallback: tuple[str, ...] = self.fast_path.reasons
        if self.fused_fallback:
            warnings.warn(
                f"TwoStreamImagination(fused=True): {'; '.join(self.fused_fallback)}. These parts run the plain "
                "computation (fused=False runs it everywhere and says nothing).",
                UserWarning,
                stacklevel=2,
            )

    def latent_behavior(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """``a_bar = quantize(F_BC(features))``: ``(vector, index)``."""
        wm = self.world_model
        return wm.behavior_head.latent_behavior(features, wm.ban.codebook)

    def forward(self, start: TensorDictBase) -> TensorDict:
        return self.rollout(start).trajectory

    def rewards(self, features: Tensor) -> dict[str, Tensor]:
        """The rollout's task reward of ``features`` ``[*, F]``: ``{"reward": [*]}``, plus ``"reward_std"`` (the
        members' std) for a reward ensemble, whose ``"reward"`` is ``mean - pessimism * std``."""
        head = self.world_model.reward_head
        if not self.ensemble:
            return {"reward": head(features)}
        reward, std = ensemble_reward(head, features, self.pessimism)
        return {"reward": reward, "reward_std": std}

    def latent_vectors(self, weights: Tensor, dtype: torch.dtype) -> Tensor:
        """The latent behaviours ``w @ C`` of the straight-through weights a fused rollout gives
        (:attr:`ImaginedRollout.code_weights`): the trajectory's ``latent`` entry, with its gradient into F_BC."""
        return code_vectors(weights, self.world_model.ban.codebook, dtype)

    def _fused(self) -> bool:
        """Whether the rollout runs the codebook tables (``fast_path.code_tables``); kept for the tests that ask."""
        return self.fast_path.code_tables

    def _act(self, feature: Tensor, latent: Tensor | None) -> tuple[Distribution, Tensor | None]:
        """``(distribution, actor network output or None)`` at ``feature``, without the codebook tables."""
        actor = self.actor
        if not self.fast_path.actor_outputs:
            return actor(feature, latent), None
        out = actor.dist_params(feature, latent)
        return actor.dist_from_params(out), out

    def _trunk_rollout(self, start: TensorDictBase) -> ImaginedRollout:
        """``plan_stream="none"``: the actor drives the trunk net alone (no F_BC, no plan step)."""
        wm = self.world_model
        trunk_state = (
            start["stoch"].reshape(-1, start["stoch"].shape[-1]),
            start["deter"].reshape(-1, start["deter"].shape[-1]),
        )
        feature = wm.trunk.feature(trunk_state)
        stochs, deters, features, actions, actor_outs = [trunk_state[0]], [trunk_state[1]], [feature], [], []
        for _ in range(self.horizon):
            dist, actor_out = self._act(feature, None)
            if actor_out is not None:
                actor_outs.append(actor_out)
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
        n = feature.shape[0]
        return ImaginedRollout(
            trajectory=TensorDict(out, batch_size=[n, self.horizon + 1]),
            actor_out=torch.stack(actor_outs, 1) if actor_outs else None,
            batch_size=[n],
        )

    def rollout(self, start: TensorDictBase, *, latent_vectors: bool = True) -> ImaginedRollout:
        """The rollout from ``start`` (``stoch``, ``deter``, any batch shape, flattened to ``N``), as a typed record.

        Returns an :class:`~veorl_torchrl.modules.imagined_rollout.ImaginedRollout`: ``trajectory`` (what
        ``forward`` returns), ``actor_out`` (the actor's outputs at ``s_0 .. s_{H-1}``, fused only),
        ``code_weights`` (the straight-through weights of ``a_bar`` at every state, with the codebook tables) and
        ``next_feature`` / ``next_plan_feature`` (/ ``next_feature_mean``, ``next_plan_feature_mean``): rows
        ``1 .. H`` as contiguous stacks (a two-stream rollout).

        ``latent_vectors=False``: a rollout with the codebook tables leaves ``latent`` out of the trajectory
        (``latent_index`` and ``code_weights`` describe it; :meth:`latent_vectors` makes it): with the paper's
        identity BAN projection it is a ``[N, H + 1, 2048]`` tensor the fused losses never read.
        """
        if self.plan_stream == "none":
            return self._trunk_rollout(start)
        wm, plan = self.world_model, self.world_model.plan
        stoch = start["stoch"].reshape(-1, start["stoch"].shape[-1])
        deter = start["deter"].reshape(-1, start["deter"].shape[-1])
        trunk_state = (stoch, deter)
        plan_state = trunk_state
        feature = wm.trunk.feature(trunk_state)
        tables = CodebookSteps(self, feature.shape[-1]) if self.fast_path.code_tables else None
        stochs, deters, features, plan_features = [stoch], [deter], [feature], [feature]
        latents, indices, actions, all_weights, actor_outs = [], [], [], [], []
        means: tuple[list[Tensor], list[Tensor]] | None = ([], []) if self.intrinsic_states == "mean" else None
        for _ in range(self.horizon):
            if tables is None:
                (latent, index), weights = self.latent_behavior(feature), None
            else:
                latent, (index, weights) = None, tables.behavior(feature)
            source = trunk_state if self.plan_stream == "rerooted" else plan_state
            if tables is None:
                plan_stats, plan_state = plan.prior_step(source, latent, sample=self.sample)
                dist, actor_out = self._act(feature, latent)
            else:
                plan_stats, plan_state = tables.plan_step(source, index, weights, self.sample)
                dist, actor_out = tables.act(feature, index)
            if actor_out is not None:
                actor_outs.append(actor_out)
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
        if tables is None:
            (last_latent, last_index), last_weights = self.latent_behavior(feature), None
        else:
            last_latent, (last_index, last_weights) = None, tables.behavior(feature)
        latents.append(last_latent)
        indices.append(last_index)
        all_weights.append(last_weights)
        actions.append(torch.zeros_like(actions[-1]))
        # s_1 .. s_H stacked on their own (what the loss reads: a slice of the whole stack would cost a zero-filled
        # [N, H + 1, F] gradient per use in the backward pass), and the whole trajectory concatenated from it
        next_feature = torch.stack(features[1:], 1)
        feature_seq = torch.cat([features[0].unsqueeze(1), next_feature], 1)
        next_plan_feature = torch.stack(plan_features[1:], 1)
        weight_seq = torch.stack(all_weights, 1) if tables is not None else None
        out = {
            "stoch": torch.stack(stochs, 1),
            "deter": torch.stack(deters, 1),
            "feature": feature_seq,
            "plan_feature": torch.cat([features[0].unsqueeze(1), next_plan_feature], 1),
            "latent_index": torch.stack(indices, 1),
            "action": torch.stack(actions, 1),
            **self.rewards(feature_seq),
        }
        if tables is None:
            out["latent"] = torch.stack(latents, 1)
        elif latent_vectors:
            out["latent"] = self.latent_vectors(weight_seq, feature.dtype)
        fields = {
            "actor_out": torch.stack(actor_outs, 1) if actor_outs else None,
            "code_weights": weight_seq,
            "next_feature": next_feature,
            "next_plan_feature": next_plan_feature,
        }
        if means is not None:
            for key, seq in zip(MEAN_KEYS, means, strict=True):
                fields[f"next_{key}"] = torch.stack(seq, 1)
                out[key] = torch.cat([features[0].unsqueeze(1), fields[f"next_{key}"]], 1)
        n = stoch.shape[0]
        return ImaginedRollout(trajectory=TensorDict(out, batch_size=[n, self.horizon + 1]), **fields, batch_size=[n])

    def _rollout(
        self, start: TensorDictBase, latent_vectors: bool = True
    ) -> tuple[TensorDict, dict[str, Tensor | None]]:
        """:meth:`rollout` in its former form ``(trajectory, extras)``, ``extras`` its other fields by name; kept
        for the tests that still call it."""
        record = self.rollout(start, latent_vectors=latent_vectors)
        names = ("actor_out", "code_weights", "next_feature", "next_plan_feature")
        extras = {name: getattr(record, name) for name in names}
        extras["weights"] = extras.pop("code_weights")
        for key in MEAN_KEYS:
            if getattr(record, f"next_{key}") is not None:
                extras[f"next_{key}"] = getattr(record, f"next_{key}")
        return record.trajectory, extras
