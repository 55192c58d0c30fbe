"""The stage-3 actor loss: the latent-conditioned actor trained in two-stream imagination (paper Sec. 3.3).

See :mod:`veorl_torchrl.objectives.actor_critic` for the objective. Its parts live next to it: the slow critic in
:mod:`~veorl_torchrl.objectives.target_critic`, the TorchRL value estimators in
:mod:`~veorl_torchrl.objectives.value_estimators`, the critic's loss in :mod:`~veorl_torchrl.objectives.value_loss`
and the codebook-table fast path in :mod:`veorl_torchrl.modules.codebook_tables`.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.utils import NestedKey
from torch import Tensor, nn

from veorl_torchrl.modules.actor_critic import LatentCritic, SlowCopy
from veorl_torchrl.modules.codebook_tables import critic_values, supports_critic
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.modules.imagined_rollout import ImaginedRollout
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.functional import feature_distance, lambda_return
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.loss_terms import scaled_terms
from veorl_torchrl.objectives.return_scale import ReturnScale, percentile_spread
from veorl_torchrl.objectives.target_critic import TargetCritic
from veorl_torchrl.objectives.value_estimators import ImaginationValueEstimators
from veorl_torchrl.sharding import gather_rows

__all__ = ["ImaginationActorLoss", "frozen"]

RETURN_NORMS = ("none", "percentile")
INTRINSIC_NORMS = ("none", "task")
ENTROPY_SCALES = ("none", "return_scale")


@contextlib.contextmanager
def frozen(module: nn.Module) -> Iterator[None]:
    """Turn off ``requires_grad`` of ``module``'s parameters inside the block and restore it afterwards."""
    params = [p for p in module.parameters() if p.requires_grad]
    for p in params:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in params:
            p.requires_grad_(True)


class ImaginationActorLoss(ImaginationValueEstimators, TargetCritic, KeyedLoss):
    """The actor loss of VeoRL's behaviour learning (and the lambda-return targets the critic regresses on).

    Args:
        imagination: the two-stream rollout (holds the world model and the actor).
        critic: the online critic (REINFORCE baseline). The loss keeps TorchRL target parameters of it
            (``convert_to_functional(critic, "critic", create_target_params=True)``: ``critic_params`` are the
            critic's own parameters, ``target_critic_params`` detached copies, taken now): the slow critic that
            values the imagined states for the targets and the bootstrap. ``HardUpdate(loss,
            value_network_update_interval=100)`` (the paper's hard copy every 100 updates) or ``SoftUpdate(loss,
            tau=...)`` moves them, stepped after each update (:func:`make_target_updater`; VeoRL's trainer runs it
            through TorchRL's ``TargetNetUpdaterHook``). Move the loss with the critic (``loss.to(device)``).
        slow_critic: deprecated (one release): a :class:`~veorl_torchrl.modules.actor_critic.SlowCopy` (or any
            module called as the critic) values the imagined states instead of the target parameters, and the
            loss then holds none. Leave it None.
        omega: intrinsic-reward weight (paper: 0.05 Meta-World, 0.1 CARLA, 1e-5 MineDojo; 0 turns it off).
        gamma, lmbda: discount (0.99) and lambda (0.95).
        rho: 0 dynamics backpropagation (continuous), 1 REINFORCE (discrete), or a mix.
        entropy_coef: ``eta`` (1e-4; the reference code's MineDojo setting is 3e-4).
        use_discount_head: multiply ``gamma`` by the world model's predicted continuation (MineDojo setting).
        reward_alignment: ``"next"`` (default, our correction: the reward of ``s_t -> s_{t+1}`` is ``r_hat(s_{t+1})``,
            the DreamerV2 data layout the reward head is trained on, where row ``t`` holds the reward of arriving
            at ``o_t``) or ``"current"`` (the paper's Eq. 6 as written, ``r_hat(s_t) + omega * r_bar_t``, and the
            reference code: ``r_hat(s_t)`` for ``t = 0 .. H-1``, so the start state's reward counts and the last
            state's does not).
        reverse_lambda_bug: reproduce the reference code's time-reversed lambda-returns (off; a bug, see README).
        value_stop_grad: detach the imagined states before the slow critic values them (the reference code's
            ``behavior_stop_grad`` also covers the critic input), so the dynamics gradient reaches the actor only
            through the rewards. Off (the paper's DreamerV2-style objective differentiates ``V_lambda`` whole).
        return_norm: ``"none"`` (the paper, DreamerV2) or ``"percentile"`` (DreamerV3's normalisation, ours here):
            the actor's objective uses ``V_t / max(1, S)`` in its dynamics part and ``sg((V_t - v(s_t)) / max(1,
            S))`` as the REINFORCE advantage, with ``S`` the :class:`ReturnScale` (the EMA of the returns'
            ``P95 - P5``, updated in training mode only); the entropy term keeps ``eta``, as in DreamerV3, and the
            critic still regresses the unscaled ``V_t``.
        entropy_scale: ``"none"`` or ``"return_scale"``: the entropy coefficient is ``eta * max(1, S)`` with the same
            ``S``, the returns left unscaled. Why this form: ``eta = 1e-4`` is DreamerV2's value for rewards in
            ``[0, 1]``; the entropy bonus competes with the return term, whose size grows with the reward scale
            (Meta-World pays up to 10 per step) and with the model's over-estimation, and ``S`` measures that size
            on the very returns the actor maximises, without knowing the benchmark's reward range. It is the
            return normalisation's balance of return against entropy, reached by raising ``eta`` instead of
            shrinking the returns (the same gradient direction; its size, and so the gradient clipping and Adam's
            first steps, differ). For the same reason it does not combine with ``return_norm="percentile"``,
            which would count ``S`` twice.
        return_decay: decay of ``S``'s EMA (0.99, DreamerV3's).
        intrinsic_norm: ``"none"`` (the paper's Eq. 6: ``omega * r_bar``) or ``"task"`` (ours): the intrinsic reward
            is rescaled to the task reward's spread, ``r_bar_n = (r_bar - mean(r_bar)) / (std(r_bar) + 1e-8) *
            std(r_hat)``, and the reward is ``r_hat + omega * r_bar_n``. ``r_bar = -||.||`` is about -5 per step
            against task rewards of about 0.01, so raw, its constant offset swamps the task reward in the targets.
            The statistics are over the batch's ``N x H`` steps (population std) and detached: the gradient flows
            through ``r_bar`` itself, multiplied by ``omega * std(r_hat) / (std(r_bar) + 1e-8)``. ``mean`` and
            ``std(r_bar)`` are taken over ``r_bar(s_1) .. r_bar(s_H)``, before ``reward_alignment="current"``
            shifts them one step (so its zero pad at ``s_0`` is not in the statistics, and the statistics are the
            same for both alignments); the pad stays 0, which is now the batch's mean, a neutral value. ``std(r_hat)``
            is over the ``N x H`` task rewards of the alignment in use. The returned and logged intrinsic reward
            stays the raw ``r_bar``; ``intrinsic_scale`` logs ``std(r_hat) / (std(r_bar) + 1e-8)``. A batch of
            constant task rewards (``std(r_hat) = 0``) gets no intrinsic reward.

    Keys: ``stoch`` and ``deter`` of the start states (``set_keys`` to read them elsewhere). ``out_keys``: the
    entries ``forward`` returns with these options (the nested ``imagination`` ones as nested keys).

    Targets: :func:`~veorl_torchrl.objectives.functional.lambda_return` with ``gamma_t`` and ``lmbda`` (the default),
    or TorchRL's value estimator chosen with :meth:`make_value_estimator` (TD0, TD1 or TD(lambda)).

    Output: ``loss_actor``, diagnostics (``return_mean``: the mean imagined lambda-return, unscaled;
    ``return_spread``: this batch's ``P95 - P5`` of it; ``return_scale``: ``S``, when kept; ``entropy_coef``: the
    effective ``eta``, when scaled; ``reward_task``, ``reward_intrinsic``, ``entropy``; ``reward_disagreement``: the
    mean std of a reward ensemble's members over the rewarded states, when there is one; ``intrinsic_scale``, with
    ``intrinsic_norm="task"``; ...) and ``imagination``
    ``[N, H]`` (``feature``, ``action``, ``target``, ``weight``, ``latent_index``) for :class:`ImaginationValueLoss`.
    The latent behaviours are there either as ``("imagination", "latent")`` or, when they are codebook rows (a
    fused rollout with the codebook tables, the default), as ``latent_codebook`` ``[K, code_dim]`` at the root, with
    ``latent = latent_codebook[latent_index]``: with the paper's 2048-wide codes that saves two ``[N, H, 2048]``
    tensors per update. The total ``loss_actor`` is the term ``actor`` times its scale 1
    (:meth:`scales`, :func:`~veorl_torchrl.objectives.loss_terms.scaled_terms`).

    Fast path: the loss reads the rollout's switch (:attr:`fused`, ``TwoStreamImagination(fused=...)``). With it
    on, it rebuilds the actor's distributions from the rollout's own outputs and values the imagined states
    through the codebook table of the critic's first layer
    (:mod:`~veorl_torchrl.modules.codebook_tables`); a critic the table cannot serve gets the latent vectors, the
    reason recorded once in :attr:`fused_fallback` (and a ``UserWarning``). The loss reads
    ``TwoStreamImagination.rollout`` (its typed record), and any other rollout module's ``forward`` (a trajectory
    TensorDict ``[N, H + 1]``).
    """

    @dataclass
    class _AcceptedKeys:
        stoch: NestedKey = "stoch"
        deter: NestedKey = "deter"

    default_keys = _AcceptedKeys
    # convert_to_functional's names (TorchRL warns about undeclared ones)
    critic: LatentCritic
    critic_params: TensorDictParams
    target_critic_params: TensorDictParams

    def __init__(
        self,
        imagination: TwoStreamImagination,
        critic: LatentCritic,
        slow_critic: SlowCopy | None = None,
        *,
        omega: float = 0.05,
        gamma: float = 0.99,
        lmbda: float = 0.95,
        rho: float = 0.0,
        entropy_coef: float = 1e-4,
        use_discount_head: bool = False,
        reward_alignment: Literal["next", "current"] = "next",
        reverse_lambda_bug: bool = False,
        value_stop_grad: bool = False,
        return_norm: Literal["none", "percentile"] = "none",
        entropy_scale: Literal["none", "return_scale"] = "none",
        return_decay: float = 0.99,
        intrinsic_norm: Literal["none", "task"] = "none",
    ) -> None:
        super().__init__()
        if intrinsic_norm not in INTRINSIC_NORMS:
            raise ValueError(
                f"ImaginationActorLoss: intrinsic_norm={intrinsic_norm!r}; expected one of {list(INTRINSIC_NORMS)}."
            )
        if return_norm not in RETURN_NORMS:
            raise ValueError(
                f"ImaginationActorLoss: return_norm={return_norm!r}; expected one of {list(RETURN_NORMS)}."
            )
        if entropy_scale not in ENTROPY_SCALES:
            raise ValueError(
                f"ImaginationActorLoss: entropy_scale={entropy_scale!r}; expected one of {list(ENTROPY_SCALES)}."
            )
        if return_norm == "percentile" and entropy_scale == "return_scale":
            raise ValueError(
                "ImaginationActorLoss: return_norm='percentile' with entropy_scale='return_scale' counts the return "
                "scale twice (the returns divided by max(1, S) and eta multiplied by it); use one of them and set "
                "the other to 'none'."
            )
        if not 0.0 <= rho <= 1.0:
            raise ValueError(f"ImaginationActorLoss: rho={rho}; expected a value in [0, 1].")
        if omega < 0:
            raise ValueError(f"ImaginationActorLoss: omega={omega}; expected >= 0 (0 turns the intrinsic reward off).")
        if reward_alignment not in ("next", "current"):
            raise ValueError(
                f"ImaginationActorLoss: reward_alignment={reward_alignment!r}; expected 'next' or 'current'."
            )
        if omega > 0 and getattr(imagination, "plan_stream", None) == "none":
            raise ValueError(
                f"ImaginationActorLoss: omega={omega} but the rollout has no plan stream (plan_stream='none'), so "
                "there is no intrinsic reward; set omega=0."
            )
        if intrinsic_norm != "none" and getattr(imagination, "plan_stream", None) == "none":
            raise ValueError(
                f"ImaginationActorLoss: intrinsic_norm={intrinsic_norm!r} but the rollout has no plan stream "
                "(plan_stream='none'), so there is no intrinsic reward to normalise; set intrinsic_norm='none'."
            )
        if use_discount_head and imagination.world_model.discount_head is None:
            raise ValueError("ImaginationActorLoss: use_discount_head=True but the world model has no discount head.")
        self.imagination = imagination
        self._init_critics(critic, slow_critic)
        self.omega, self.gamma, self.lmbda, self.rho, self.entropy_coef = omega, gamma, lmbda, rho, entropy_coef
        self.use_discount_head, self.reward_alignment = use_discount_head, reward_alignment
        self.reverse_lambda_bug, self.value_stop_grad = reverse_lambda_bug, value_stop_grad
        self.return_norm, self.entropy_scale, self.intrinsic_norm = return_norm, entropy_scale, intrinsic_norm
        kept = return_norm != "none" or entropy_scale != "none"
        self.return_scale = ReturnScale(return_decay) if kept else None
        self._slow_table, self._online_table, self.fused_fallback = self._critic_tables()
        if self.fused_fallback:
            warnings.warn(
                f"ImaginationActorLoss (fused rollout): {'; '.join(self.fused_fallback)}. These critics get the latent "
                "vectors (the plain computation).",
                UserWarning,
                stacklevel=2,
            )
        self.out_keys = self._declared_out_keys()

    @property
    def world_model(self) -> VeoRLWorldModel:
        return self.imagination.world_model

    @property
    def fused(self) -> bool:
        """The rollout's fast-path switch (``TwoStreamImagination(fused=...)``; False for other rollout modules)."""
        return bool(getattr(self.imagination, "fused", False))

    def _code_tables(self) -> bool:
        """Whether the rollout runs the codebook tables (its latents are codebook rows, given by code weights)."""
        imagination = self.imagination
        return isinstance(imagination, TwoStreamImagination) and imagination.fast_path.code_tables

    def _critic_tables(self) -> tuple[bool, bool, tuple[str, ...]]:
        """``(slow critic, online critic, reasons)``: whether each critic's first layer takes its latent from the
        codebook table (:func:`~veorl_torchrl.modules.codebook_tables.supports_critic`), decided once, and why not
        where it could apply. No tables without a codebook-table rollout; a critic without the latent input
        needs none."""
        if not self._code_tables():
            return False, False, ()
        wm, slow, online = self.world_model, self._slow_module(), self.critic
        dims = (wm.trunk.feature_dim, wm.ban.codebook.shape[-1])

        def latent_input(module: nn.Module) -> bool:
            return bool(getattr(module, "use_latent", True))

        def served(module: nn.Module) -> bool:
            return latent_input(module) and supports_critic(module, *dims) is None

        checked = [("critic" if slow is online else "slow critic", slow)]
        if slow is not online and self.rho > 0.0:  # the online critic values states only as the REINFORCE baseline
            checked.append(("critic (the REINFORCE baseline)", online))
        reasons = tuple(
            f"{label}: {supports_critic(module, *dims)}"
            for label, module in checked
            if latent_input(module) and not served(module)
        )
        return served(slow), served(online), reasons

    def scales(self) -> dict[str, float]:
        """The scale of each term of the total: the one term ``actor`` (its entropy bonus and return weights are
        inside it), scale 1."""
        return {"actor": 1.0}

    def _declared_out_keys(self) -> list[NestedKey]:
        """What :meth:`forward` returns with these options, in its order."""
        rollout_keys = getattr(self.imagination, "out_keys", ())
        out: list[NestedKey] = ["loss_actor"]
        out += [("imagination", k) for k in ("feature", "action", "target", "weight")]
        latent = self._latent_out_keys()
        out += [k for k in latent if k != "latent_codebook"]
        out += ["return_mean", "return_spread", "reward_task", "reward_intrinsic", "entropy", "action_abs_max"]
        out += ["log_prob"] if self.rho > 0.0 else []
        out += ["return_scale"] if self.return_scale is not None else []
        out += ["intrinsic_scale"] if self.intrinsic_norm == "task" else []
        out += ["entropy_coef"] if self.entropy_scale != "none" else []
        out += ["reward_disagreement"] if "reward_std" in rollout_keys else []
        return out + [k for k in latent if k == "latent_codebook"]

    def _latent_out_keys(self) -> list[NestedKey]:
        """How the output gives the latent behaviours: ``("imagination", "latent")`` and ``latent_index``, or, for
        a rollout with the codebook tables, ``latent_index`` and ``latent_codebook``."""
        imagination = self.imagination
        if not isinstance(imagination, TwoStreamImagination):  # what the rollout declares it writes
            produced = getattr(imagination, "out_keys", ())
            return [("imagination", k) for k in ("latent", "latent_index") if k in produced]
        if imagination.plan_stream == "none":
            return []
        if self._code_tables():
            return [("imagination", "latent_index"), "latent_codebook"]
        return [("imagination", "latent"), ("imagination", "latent_index")]

    def _rewards(
        self,
        traj: ImaginedRollout | TensorDictBase,
        extras: Mapping[str, Tensor | None] | None = None,
        stats: dict | None = None,
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``(reward [N, H], task reward [N, H], intrinsic reward [N, H])`` of the transitions; the intrinsic reward
        is the raw ``r_bar`` (``intrinsic_norm`` scales only the part in ``reward``). With ``intrinsic_norm="task"``
        a ``stats`` dict given receives ``intrinsic_scale``. ``traj``: the rollout's record, or a bare trajectory
        with ``extras`` the record's other fields by name (``next_feature``, ...)."""
        rollout = traj if isinstance(traj, ImaginedRollout) else ImaginedRollout.of(traj, extras)
        traj = rollout.trajectory
        rows = slice(1, None) if self.reward_alignment == "next" else slice(None, -1)
        task = traj["reward"][:, rows]
        scaled = None  # the normalised r_bar_n, when intrinsic_norm="task"
        if "plan_feature" in traj.keys():  # r_bar_t for t >= 1; row 0 holds no prediction, its r_bar is 0
            # a rollout with intrinsic_states="mean" gives the priors' means to compare, else the sampled states
            means = "plan_feature_mean" in traj.keys()
            trunk_key, plan_key = ("feature_mean", "plan_feature_mean") if means else ("feature", "plan_feature")
            predicted = rollout.next_of(plan_key)
            intrinsic = -feature_distance(rollout.next_of(trunk_key), predicted)
            if self.intrinsic_norm == "task":  # before the shift: r_bar(s_1) .. r_bar(s_H), no zero pad
                scaled, scale = _task_scaled(intrinsic, task)
                if stats is not None:
                    stats["intrinsic_scale"] = scale
            if self.reward_alignment == "current":
                intrinsic = torch.cat([torch.zeros_like(intrinsic[:, :1]), intrinsic[:, :-1]], 1)
                if scaled is not None:
                    scaled = torch.cat([torch.zeros_like(scaled[:, :1]), scaled[:, :-1]], 1)
        else:  # a trunk-only rollout (plan_stream="none"): no plan-net prediction, no intrinsic reward
            intrinsic = torch.zeros_like(task)
        scaled = intrinsic if scaled is None else scaled
        reward = task + self.omega * scaled if self.omega else task
        return reward, task, intrinsic

    def _discounts(self, traj: TensorDict) -> Tensor:
        """``gamma_t`` after each of the states ``s_0 .. s_{H-1}``: ``[N, H]``, in the features' dtype, or float32 for
        bf16 features (bf16 would round ``gamma = 0.99`` to 0.988; the lambda-returns then run in float32 too). Under
        autocast the features are float32 and the discount head's output is taken in the dtype it comes in."""
        features = traj["feature"][:, 1:]
        dtype = torch.promote_types(features.dtype, torch.float32)
        if self.use_discount_head:
            logits = self.world_model.discount_head(features)
            return self.gamma * torch.sigmoid(logits if features.dtype == dtype else logits.to(dtype))
        return torch.full(features.shape[:-1], self.gamma, device=features.device, dtype=dtype)

    def _imagine(self, start: TensorDict) -> ImaginedRollout:
        """The rollout's record: ``TwoStreamImagination.rollout`` (without the latent vectors, made here only if
        needed), or any other rollout module's trajectory."""
        imagination = self.imagination
        if isinstance(imagination, TwoStreamImagination):
            return imagination.rollout(start, latent_vectors=False)
        return ImaginedRollout.of(imagination(start))

    def _slow_values(self, rollout: ImaginedRollout) -> Tensor:
        """``slow_critic(feature, latent, detach_input=value_stop_grad)`` on every imagined state ``[N, H + 1]``.

        ``lambda_return`` reads only ``v(s_1) .. v(s_H)``, so on the codebook-table path the start states are not
        valued (their entry is 0).
        """
        traj, detach, weights = rollout.trajectory, self.value_stop_grad, rollout.code_weights
        with self._slow_critic() as slow:
            if weights is not None and self._slow_table:
                rows, codebook = slice(1, None), self.world_model.ban.codebook
                index, feature = traj["latent_index"], rollout.next_of("feature")
                value = critic_values(slow, index, weights, codebook, rows, detach, feature)
                return nn.functional.pad(value, (1, 0))
            return slow(traj["feature"], self._latents(rollout, slow), detach_input=detach)

    def _latents(self, rollout: ImaginedRollout, module: nn.Module | None = None) -> Tensor | None:
        """The trajectory's ``latent`` for ``module`` (None for one without the latent input, or a trunk-only
        rollout). A codebook-table rollout leaves it out; it is made here once, with its gradient."""
        if module is not None and not getattr(module, "use_latent", True):
            return None
        traj = rollout.trajectory
        if "latent" not in traj.keys() and rollout.code_weights is not None:
            traj["latent"] = self.imagination.latent_vectors(rollout.code_weights, traj["feature"].dtype)
        return traj.get("latent", None)

    def _online_values(self, rollout: ImaginedRollout) -> Tensor:
        """The online critic's (detached-input) values at ``s_0 .. s_{H-1}``: the REINFORCE baseline."""
        traj, weights = rollout.trajectory, rollout.code_weights
        rows = slice(None, -1)
        if weights is not None and self._online_table:
            codebook = self.world_model.ban.codebook
            index, feature = traj["latent_index"], traj["feature"][:, rows]
            return critic_values(self.critic, index, weights, codebook, rows, True, feature)
        latent = self._latents(rollout, self.critic)
        return self.critic(traj["feature"][:, rows], None if latent is None else latent[:, rows])

    def _divisor(self, spread: Tensor, device: torch.device) -> Tensor | None:
        """``max(1, S)`` after folding this batch's spread into ``S`` (in training mode); None without ``S``."""
        if self.return_scale is None:
            return None
        if self.training:
            self.return_scale.update(spread)
        return self.return_scale.divisor(device)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        start = TensorDict(
            stoch=self._read(tensordict, "stoch").detach(),
            deter=self._read(tensordict, "deter").detach(),
            batch_size=[],
        )
        with frozen(self.world_model), frozen(self.critic):
            rollout = self._imagine(start)
            traj = rollout.trajectory
            reward_stats: dict = {}
            reward, task, intrinsic = self._rewards(rollout, None, reward_stats)
            discount = self._discounts(traj)
            value = self._slow_values(rollout)  # [N, H + 1]
            if self._value_estimator is not None:  # TorchRL's estimator, from make_value_estimator
                targets, discount = self._estimated_targets(reward, value)
            else:
                targets = lambda_return(reward, value, discount, self.lmbda)  # [N, H]
            if self.reverse_lambda_bug:
                targets = targets.flip(-1)
            weights = torch.cumprod(torch.cat([torch.ones_like(discount[:, :1]), discount[:, :-1]], 1), 1).detach()
            returns, spread = targets, percentile_spread(targets)  # unscaled: the critic's targets
            divisor = self._divisor(spread, targets.device)
            if self.return_norm == "percentile":
                targets = targets / divisor
            entropy_coef = self.entropy_coef
            if self.entropy_scale == "return_scale":
                entropy_coef = self.entropy_coef * divisor
            actor = self.imagination.actor
            if rollout.actor_out is not None:  # the rollout's own distributions at s_0 .. s_{H-1}
                dist = actor.dist_from_params(rollout.actor_out)
            else:
                latent = self._latents(rollout, actor)
                dist = actor(traj["feature"][:, :-1], None if latent is None else latent[:, :-1])
            entropy = dist.entropy()
            objective = torch.zeros_like(targets)
            if self.rho < 1.0:
                objective = objective + (1.0 - self.rho) * targets
            log_prob = None
            if self.rho > 0.0:
                baseline = self._online_values(rollout)
                if self.return_norm == "percentile":
                    baseline = baseline / divisor
                log_prob = dist.log_prob(traj["action"][:, :-1].detach())
                objective = objective + self.rho * log_prob * (targets - baseline).detach()
            terms = {"actor": -(weights * (objective + entropy_coef * entropy)).mean()}
        imagination = TensorDict(
            feature=traj["feature"][:, :-1].detach(),
            action=traj["action"][:, :-1].detach(),
            target=returns.detach(),
            weight=weights,
            batch_size=[traj.shape[0], self.imagination.horizon],
        )
        codebook_form = rollout.code_weights is not None  # latent = latent_codebook[latent_index]
        for key in ("latent", "latent_index"):  # absent from a trunk-only rollout; latent from a codebook-table one
            if key in traj.keys() and not (codebook_form and key == "latent"):
                imagination[key] = traj[key][:, :-1].detach()
        out = {
            **scaled_terms(terms, self.scales(), owner=type(self).__name__),
            "imagination": imagination,
            "return_mean": returns.detach().mean(),
            "return_spread": spread,
            "reward_task": task.detach().mean(),
            "reward_intrinsic": intrinsic.detach().mean(),
            "entropy": entropy.detach().mean(),
            "action_abs_max": traj["action"].detach().abs().max(),
        }
        if log_prob is not None:
            out["log_prob"] = log_prob.detach().mean()
        if self.return_scale is not None:
            out["return_scale"] = self.return_scale.scale.detach().clone()
        if "intrinsic_scale" in reward_stats:
            out["intrinsic_scale"] = reward_stats["intrinsic_scale"]
        if self.entropy_scale != "none":
            out["entropy_coef"] = torch.as_tensor(entropy_coef).detach().clone()
        if "reward_std" in traj.keys():  # the rewarded states' (as _rewards: s_1 .. s_H, or s_0 .. s_{H-1})
            std = traj["reward_std"].detach()
            out["reward_disagreement"] = (std[:, 1:] if self.reward_alignment == "next" else std[:, :-1]).mean()
        if codebook_form:
            out["latent_codebook"] = self.world_model.ban.codebook.detach()
        return TensorDict(out, batch_size=[])


def _task_scaled(intrinsic: Tensor, task: Tensor, eps: float = 1e-8) -> tuple[Tensor, Tensor]:
    """``((intrinsic - mean) * scale, scale)`` with ``scale = std(task) / (std(intrinsic) + eps)``: ``intrinsic``
    moved to zero mean and ``task``'s std. The statistics are over all entries (population std), in float32, and
    detached, so the gradient reaches ``intrinsic`` multiplied by ``scale``; ``scale`` is a detached 0-d tensor. In a
    sharded update (several ranks) the statistics are over every rank's entries (gathered)."""
    std, mean = torch.std_mean(gather_rows(intrinsic.detach().float().reshape(-1)), correction=0)
    scale = gather_rows(task.detach().float().reshape(-1)).std(correction=0) / (std + eps)
    return (intrinsic - mean.to(intrinsic.dtype)) * scale.to(intrinsic.dtype), scale
