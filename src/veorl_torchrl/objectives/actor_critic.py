"""Stage-3 losses: the latent-conditioned actor and critic trained in two-stream imagination (paper Sec. 3.3).

``ImaginationActorLoss`` rolls :class:`~veorl_torchrl.modules.imagination.TwoStreamImagination` from detached
trunk posteriors, forms the rewards ``r_t = r_hat(s_{t+1}) + omega * r_bar_{t+1}`` (``reward_alignment="next"``,
our correction of Eq. 6's ``r_hat(s_t) + omega * r_bar_t``, which ``"current"`` gives) with the intrinsic reward
``r_bar = -|| feature(s) - feature(s_bar) ||_2`` pulling trunk rollouts towards the plan net's predictions (on the
sampled states, or on the priors' means with ``TwoStreamImagination(intrinsic_states="mean")``), the
lambda-returns ``V_lambda`` from the slow critic (TorchRL's target parameters of the critic, ``target_critic_params``,
moved by ``HardUpdate`` / ``SoftUpdate``: :func:`make_target_updater`), and the actor loss

    ``L_actor = -mean_t w_t [ (1 - rho) V_t + rho ln pi(a_t) sg(V_t - v(s_t)) + eta H[pi(. | s_t)] ]``

with cumulative discount weights ``w_t``. ``rho = 0`` (continuous control) backpropagates through the dynamics;
``rho = 1`` (discrete) is REINFORCE with the online critic as baseline. The world model's parameters are frozen
for the duration of the loss (its activations still carry gradients). ``ImaginationValueLoss`` regresses the
critic onto ``sg(V_t)``: ``1/2 mean_t w_t (v(s_t) - V_t)^2``. The actor loss returns the detached imagined
trajectory under ``"imagination"`` so that the value loss reuses it. The targets come from
:func:`~veorl_torchrl.objectives.functional.lambda_return` by default, or from TorchRL's TD0 / TD1 / TD(lambda)
estimator after ``ImaginationActorLoss.make_value_estimator(ValueEstimators.TDLambda, gamma=..., lmbda=...)``.

Two options against the actor exploiting the model (ours, off by default): ``return_norm="percentile"`` divides
the returns of the actor's objective by DreamerV3's return scale ``max(1, S)`` (:class:`ReturnScale`), and
``entropy_scale="return_scale"`` multiplies ``eta`` by it instead. The third, the reward ensemble's uncertainty
penalty, is in the rollout (:class:`~veorl_torchrl.modules.imagination.TwoStreamImagination`'s ``pessimism``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torchrl.objectives import HardUpdate, LossModule, SoftUpdate
from torchrl.objectives.utils import TargetNetUpdater, ValueEstimators, dispatch_value_estimator
from torchrl.objectives.value import TD0Estimator, TD1Estimator, TDLambdaEstimator

from veorl_torchrl.data import keys
from veorl_torchrl.modules.actor_critic import (
    LatentActor,
    LatentCritic,
    SlowCopy,
    _coded_forward,
    _latent_rows,
    _splittable,
)
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.functional import feature_distance, lambda_return
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.return_scale import ReturnScale, percentile_spread

__all__ = [
    "ImaginationActorLoss",
    "ImaginationValueLoss",
    "ReturnScale",
    "frozen",
    "imagination_latents",
    "make_target_updater",
    "start_states",
]

RETURN_NORMS = ("none", "percentile")
TARGET_UPDATES = ("hard", "soft")
INTRINSIC_NORMS = ("none", "task")
ENTROPY_SCALES = ("none", "return_scale")


class _ModuleLikeParams(TensorDictParams):
    """``TensorDictParams`` that equals itself, as a module does. torch's ``ModuleTracker`` (which
    ``FlopCounterMode`` runs) keys the modules it meets in a ``WeakKeyDictionary``, whose lookups compare a module
    with itself by ``==``; a TensorDict answers that elementwise and then refuses ``bool()`` (tensordict issue
    1487), so counting the FLOPs of a loss that holds TorchRL's functional parameters failed."""

    def __eq__(self, other):
        return True if other is self else super().__eq__(other)

    def __ne__(self, other):
        return False if other is self else super().__ne__(other)

    __hash__ = TensorDictParams.__hash__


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


_START_FIELDS = {"pixels": keys.PIXELS, "action": keys.ACTION, "is_init": keys.IS_INIT}


def _start_keys(in_keys) -> dict[str, NestedKey]:
    """The ``pixels`` / ``action`` / ``is_init`` keys of :func:`start_states` from its ``in_keys`` argument."""
    if in_keys is None:
        return dict(_START_FIELDS)
    if isinstance(in_keys, dict):
        unknown = set(in_keys) - set(_START_FIELDS)
        if unknown:
            raise ValueError(
                f"start_states: in_keys has unknown field(s) {sorted(unknown)}; expected some of "
                f"{list(_START_FIELDS)}, e.g. in_keys={{'pixels': ('target', 'obs')}}."
            )
        return {**_START_FIELDS, **in_keys}
    missing = [name for name in _START_FIELDS if not hasattr(in_keys, name)]
    if missing:
        raise TypeError(
            f"start_states: in_keys={in_keys!r} has no field(s) {missing}; pass a dict with some of "
            f"{list(_START_FIELDS)} or the tensor_keys of a loss that reads them (TrunkLoss, "
            "TwoStreamWorldModelLoss)."
        )
    return {name: getattr(in_keys, name) for name in _START_FIELDS}


@torch.no_grad()
def start_states(world_model: VeoRLWorldModel, target: TensorDictBase, in_keys=None) -> TensorDict:
    """Detached trunk posteriors of a target batch ``[B, T]`` (pixels, action, is_init), flattened to ``[B * T]``.

    ``in_keys`` says where the three inputs are: None (``pixels``, ``action``, ``is_init`` of ``target``, the
    row layout of :mod:`veorl_torchrl.data.keys`), a dict with some of ``"pixels"``, ``"action"``, ``"is_init"``
    (the others keep those names), or the ``tensor_keys`` of the world-model loss the batch trained (a
    :class:`~veorl_torchrl.objectives.trunk.TrunkLoss` or ``TwoStreamWorldModelLoss``: its keys are nested under
    ``("target", ...)``, so pass it the whole batch), so the start states read what the loss was configured to
    read. ``is_init`` is optional in the batch (absent: reset at ``t = 0`` only).
    """
    names = _start_keys(in_keys)
    for field in ("pixels", "action"):
        if target.get(names[field], None) is None:
            raise KeyError(
                f"start_states: the batch has no {names[field]!r} (the {field!r} input). Pass "
                f"in_keys={{'{field}': <key>}} or the world-model loss's tensor_keys. Keys present: "
                f"{sorted(map(str, target.keys(include_nested=True, leaves_only=True)))}."
            )
    embed = world_model.encoder(target.get(names["pixels"]))
    action = target.get(names["action"]).to(embed.dtype)
    post = world_model.trunk.observe(embed, action, target.get(names["is_init"], None))
    return TensorDict(
        stoch=post["stoch"].reshape(-1, post["stoch"].shape[-1]),
        deter=post["deter"].reshape(-1, post["deter"].shape[-1]),
        batch_size=[post.numel()],
    )


class ImaginationActorLoss(KeyedLoss):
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
    The latent behaviours are there either as ``("imagination", "latent")`` or, when they are codebook rows (the
    default rollout), as ``latent_codebook`` ``[K, code_dim]`` at the root, with ``latent =
    latent_codebook[latent_index]``: with the paper's 2048-wide codes that saves two ``[N, H, 2048]`` tensors per
    update.
    """

    @dataclass
    class _AcceptedKeys:
        stoch: NestedKey = "stoch"
        deter: NestedKey = "deter"

    default_keys = _AcceptedKeys
    SUPPORTED_VALUE_ESTIMATORS = (ValueEstimators.TD0, ValueEstimators.TD1, ValueEstimators.TDLambda)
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
        if slow_critic is None:  # TorchRL's target parameters; the critic itself is not registered twice
            self.convert_to_functional(critic, "critic", create_target_params=True)
            for name in ("critic_params", "target_critic_params"):  # the same objects, FLOP-countable
                self._modules[name].__class__ = _ModuleLikeParams
            self.slow_critic = None
        else:  # the deprecated SlowCopy path
            self.critic, self.slow_critic = critic, slow_critic
        self.omega, self.gamma, self.lmbda, self.rho, self.entropy_coef = omega, gamma, lmbda, rho, entropy_coef
        self.use_discount_head, self.reward_alignment = use_discount_head, reward_alignment
        self.reverse_lambda_bug, self.value_stop_grad = reverse_lambda_bug, value_stop_grad
        self.return_norm, self.entropy_scale, self.intrinsic_norm = return_norm, entropy_scale, intrinsic_norm
        kept = return_norm != "none" or entropy_scale != "none"
        self.return_scale = ReturnScale(return_decay) if kept else None
        self.out_keys = self._declared_out_keys()

    @property
    def world_model(self) -> VeoRLWorldModel:
        return self.imagination.world_model

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        super()._forward_value_estimator_keys(**kwargs)
        self.out_keys = self._declared_out_keys()  # KeyedLoss resets them with the in_keys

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
        a fused rollout whose latents no module here needs as vectors, ``latent_index`` and ``latent_codebook``."""
        imagination = self.imagination
        if type(imagination).forward is not TwoStreamImagination.forward:  # what the rollout declares it writes
            produced = getattr(imagination, "out_keys", ())
            return [("imagination", k) for k in ("latent", "latent_index") if k in produced]
        if imagination.plan_stream == "none":
            return []
        wm, slow, actor = self.world_model, self.slow_critic, imagination.actor
        dims = (wm.trunk.feature_dim, wm.ban.codebook.shape[-1])
        # the critics that value imagined states (None: one without the codebook-table path)
        critics = [self.critic if slow is None else (slow.copy if type(slow) is SlowCopy else None)]
        critics += [self.critic] if self.rho > 0.0 else []  # the REINFORCE baseline
        plain = [c is not None and type(c).forward is LatentCritic.forward and _splittable(c, *dims) for c in critics]
        tables = all(plain)
        plain_actor = isinstance(actor, LatentActor) and type(actor).forward is LatentActor.forward
        if imagination._fused() and tables and plain_actor:  # nothing here needs the latents as vectors
            return [("imagination", "latent_index"), "latent_codebook"]
        return [("imagination", "latent"), ("imagination", "latent_index")]

    def _rewards(
        self, traj: TensorDict, extras: dict | None = None, stats: dict | None = None
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``(reward [N, H], task reward [N, H], intrinsic reward [N, H])`` of the transitions; the intrinsic reward
        is the raw ``r_bar`` (``intrinsic_norm`` scales only the part in ``reward``). With ``intrinsic_norm="task"``
        a ``stats`` dict given receives ``intrinsic_scale``."""
        rows = slice(1, None) if self.reward_alignment == "next" else slice(None, -1)
        task = traj["reward"][:, rows]
        scaled = None  # the normalised r_bar_n, when intrinsic_norm="task"
        if "plan_feature" in traj.keys():  # r_bar_t for t >= 1; row 0 holds no prediction, its r_bar is 0
            extras = extras or {}
            # a rollout with intrinsic_states="mean" gives the priors' means to compare, else the sampled states
            means = "plan_feature_mean" in traj.keys()
            trunk_key, plan_key = ("feature_mean", "plan_feature_mean") if means else ("feature", "plan_feature")
            predicted = _next(traj, extras, plan_key)
            intrinsic = -feature_distance(_next(traj, extras, trunk_key), predicted)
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

    def _imagine(self, start: TensorDict) -> tuple[TensorDict, dict]:
        """The rollout, plus what it computed that the loss reuses (for an unmodified TwoStreamImagination)."""
        imagination = self.imagination
        if type(imagination).forward is TwoStreamImagination.forward:
            traj, extras = imagination._rollout(start, latent_vectors=False)
            if extras["actor_out"] is not None and not isinstance(imagination.actor, LatentActor):
                extras["actor_out"] = None
            return traj, extras
        return imagination(start), {}

    def _slow_values(self, traj: TensorDict, extras: dict) -> Tensor:
        """``slow_critic(feature, latent, detach_input=value_stop_grad)`` on every imagined state ``[N, H + 1]``.

        ``lambda_return`` reads only ``v(s_1) .. v(s_H)``, so on the fused path the start states are not valued
        (their entry is 0).
        """
        detach, weights = self.value_stop_grad, extras.get("weights")
        with self._slow_critic() as (slow, table_path):
            if weights is not None and table_path:
                rows, codebook = slice(1, None), self.world_model.ban.codebook
                value = _fused_values(slow, traj, weights, codebook, rows, detach, _next(traj, extras, "feature"))
                if value is not None:
                    return nn.functional.pad(value, (1, 0))
            return slow(traj["feature"], self._latents(traj, weights), detach_input=detach)

    @contextlib.contextmanager
    def _slow_critic(self) -> Iterator[tuple[nn.Module, bool]]:
        """``(slow critic, whether the codebook-table path may be tried on it)`` inside the block: the online
        critic's module with ``target_critic_params`` in place of its parameters (TorchRL's
        ``to_module``), or the deprecated slow-critic module (a :class:`SlowCopy`'s copy)."""
        slow = self.slow_critic
        if slow is not None:
            yield (slow.copy, True) if type(slow) is SlowCopy else (slow, False)
            return
        with self.target_critic_params.to_module(self.critic, preserve_module_state=False):
            yield self.critic, True

    def _latents(self, traj: TensorDict, weights: Tensor | None) -> Tensor | None:
        """``traj["latent"]``; a fused rollout leaves it out, and it is made here (once, with its gradient) for a
        critic or actor that needs the vectors. None for a trunk-only rollout."""
        if "latent" not in traj.keys() and weights is not None:
            traj["latent"] = self.imagination.latent_vectors(weights, traj["feature"].dtype)
        return traj.get("latent", None)

    def _online_values(self, traj: TensorDict, weights: Tensor | None) -> Tensor:
        """The online critic's (detached-input) values at ``s_0 .. s_{H-1}``: the REINFORCE baseline."""
        rows = slice(None, -1)
        if weights is not None:
            value = _fused_values(self.critic, traj, weights, self.world_model.ban.codebook, rows, True)
            if value is not None:
                return value
        latent = self._latents(traj, weights)
        return self.critic(traj["feature"][:, rows], None if latent is None else latent[:, rows])

    def _divisor(self, spread: Tensor, device: torch.device) -> Tensor | None:
        """``max(1, S)`` after folding this batch's spread into ``S`` (in training mode); None without ``S``."""
        if self.return_scale is None:
            return None
        if self.training:
            self.return_scale.update(spread)
        return self.return_scale.divisor(device)

    def make_value_estimator(self, value_type: ValueEstimators | str | None = None, **hyperparams):
        """Choose how the targets ``V_t`` are computed; returns the loss.

        ``None`` (the default, also without a call): :func:`~veorl_torchrl.objectives.functional.lambda_return` with
        the loss's ``gamma_t`` and ``lmbda``; it takes no hyperparameters. ``ValueEstimators.TDLambda`` (or
        ``"tdlambda"``), ``TD1`` (lambda 1) and ``TD0`` (lambda 0): TorchRL's estimator of that kind
        (``torchrl.objectives.value``) on the imagined trajectory, with ``gamma`` (and, for TD(lambda), ``lmbda``)
        defaulting to the loss's own and the other keyword arguments passed to the estimator (``vectorized``, ...);
        an instance of one of those three estimators is taken as it is. The estimator's ``gamma`` then also gives
        the weights ``w_t``. With ``gamma`` and ``lmbda`` equal to the loss's, the targets are those of the default
        (to float rounding).

        Refused (``ValueError``): ``use_discount_head=True`` (TorchRL's estimators take one scalar gamma, and a
        continuation probability is no exact done flag), ``reverse_lambda_bug=True`` (a reproduction of the
        reference code's own lambda-returns) and a ``value_network`` (the slow critic values the imagined states).
        GAE, MAGAE, VTrace and other estimators raise ``NotImplementedError``: they are advantage estimators for
        on-policy data and have no meaning as imagination targets.
        """
        if value_type is None:
            _no_hyperparams(self, hyperparams)
            self._value_estimator, self.value_type = None, None
            return self
        self._check_estimator_options()
        if "value_network" in hyperparams:
            raise ValueError(
                f"{type(self).__name__}.make_value_estimator: no value_network; the loss values the imagined states "
                "with its slow critic and hands those values to the estimator."
            )
        estimators = (TD0Estimator, TD1Estimator, TDLambdaEstimator)
        if isinstance(value_type, estimators):
            if hyperparams:
                raise ValueError(
                    f"{type(self).__name__}.make_value_estimator: an estimator instance takes no hyperparameters "
                    f"(got {sorted(hyperparams)}); set them on the instance."
                )
            return LossModule.make_value_estimator(self, value_type)
        if isinstance(value_type, str):
            value_type = next((v for v in ValueEstimators if v.name.lower() == value_type.lower()), value_type)
        if value_type not in self.SUPPORTED_VALUE_ESTIMATORS:
            raise NotImplementedError(
                f"{type(self).__name__}.make_value_estimator: {value_type!r} is not supported; supported are None "
                "(the default lambda_return), ValueEstimators.TDLambda, TD1 and TD0, or an instance of TorchRL's "
                "TDLambdaEstimator, TD1Estimator or TD0Estimator."
            )
        if value_type is ValueEstimators.TDLambda:
            hyperparams.setdefault("lmbda", self.lmbda)
        elif "lmbda" in hyperparams:
            raise ValueError(
                f"{type(self).__name__}.make_value_estimator: lmbda is for ValueEstimators.TDLambda; {value_type.name} "
                "has a fixed lambda (TD0: 0, TD1: 1)."
            )
        hyperparams.setdefault("gamma", self.gamma)
        device = self._default_device
        if device is not None:
            hyperparams.setdefault("device", device)
        supported = self.SUPPORTED_VALUE_ESTIMATORS
        dispatch_value_estimator(self, value_type, supported=supported, value_network=None, **hyperparams)
        return self

    def _check_estimator_options(self) -> None:
        """Raise for the options that TorchRL's value estimators cannot reproduce."""
        if self.use_discount_head:
            raise ValueError(
                f"{type(self).__name__}: use_discount_head=True does not work with a TorchRL value estimator: it "
                "takes one scalar gamma, while the discount head gives gamma times a continuation probability per "
                "step, which is no exact done flag. Use the default lambda_return (make_value_estimator(None))."
            )
        if self.reverse_lambda_bug:
            raise ValueError(
                f"{type(self).__name__}: reverse_lambda_bug=True reproduces the reference code's time-reversed "
                "lambda-returns and has no TorchRL value estimator; use the default lambda_return "
                "(make_value_estimator(None))."
            )

    def _estimated_targets(self, reward: Tensor, value: Tensor) -> tuple[Tensor, Tensor]:
        """``(targets [N, H], discount [N, H])`` from the TorchRL estimator of :meth:`make_value_estimator`: the
        rewards of ``s_t -> s_{t+1}`` and the slow critic's ``v(s_{t+1})`` in TorchRL's ``("next", ...)`` layout,
        never done (imagination has no episode end), and its ``gamma`` at every step."""
        self._check_estimator_options()
        estimator = self._value_estimator
        names = estimator.tensor_keys
        next_value = value[:, 1:].unsqueeze(-1)
        never = torch.zeros(next_value.shape, dtype=torch.bool, device=next_value.device)
        data = TensorDict(
            {
                ("next", names.reward): reward.unsqueeze(-1),
                ("next", names.value): next_value,
                ("next", names.done): never,
                ("next", names.terminated): never,
            },
            batch_size=reward.shape,
        )
        targets = estimator.value_estimate(data, next_value=next_value).squeeze(-1)
        dtype = torch.promote_types(reward.dtype, torch.float32)  # as _discounts: no bf16 gamma
        return targets, estimator.gamma.to(reward.device, dtype).expand(reward.shape)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        start = TensorDict(
            stoch=self._read(tensordict, "stoch").detach(),
            deter=self._read(tensordict, "deter").detach(),
            batch_size=[],
        )
        with frozen(self.world_model), frozen(self.critic):
            traj, extras = self._imagine(start)
            reward_stats: dict = {}
            reward, task, intrinsic = self._rewards(traj, extras, reward_stats)
            discount = self._discounts(traj)
            value = self._slow_values(traj, extras)  # [N, H + 1]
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
            if extras.get("actor_out") is not None:  # the rollout's own distributions at s_0 .. s_{H-1}
                dist = actor._distribution(extras["actor_out"])
            else:
                latent = self._latents(traj, extras.get("weights"))
                dist = actor(traj["feature"][:, :-1], None if latent is None else latent[:, :-1])
            entropy = dist.entropy()
            objective = torch.zeros_like(targets)
            if self.rho < 1.0:
                objective = objective + (1.0 - self.rho) * targets
            log_prob = None
            if self.rho > 0.0:
                baseline = self._online_values(traj, extras.get("weights"))
                if self.return_norm == "percentile":
                    baseline = baseline / divisor
                log_prob = dist.log_prob(traj["action"][:, :-1].detach())
                objective = objective + self.rho * log_prob * (targets - baseline).detach()
            loss = -(weights * (objective + entropy_coef * entropy)).mean()
        imagination = TensorDict(
            feature=traj["feature"][:, :-1].detach(),
            action=traj["action"][:, :-1].detach(),
            target=returns.detach(),
            weight=weights,
            batch_size=[traj.shape[0], self.imagination.horizon],
        )
        for key in ("latent", "latent_index"):  # absent from a trunk-only rollout; latent from a fused one
            if key in traj.keys():
                imagination[key] = traj[key][:, :-1].detach()
        out = {
            "loss_actor": loss,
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
        if "latent_index" in imagination.keys() and "latent" not in imagination.keys():
            out["latent_codebook"] = self.world_model.ban.codebook.detach()  # latent = latent_codebook[latent_index]
        return TensorDict(out, batch_size=[])


def make_target_updater(
    loss: ImaginationActorLoss, update: Literal["hard", "soft"] = "hard", *, interval: int = 100, tau: float = 0.005
) -> TargetNetUpdater:
    """TorchRL's updater of ``loss``'s slow critic (its ``target_critic_params``); step it after every update.

    ``"hard"``: ``HardUpdate(loss, value_network_update_interval=interval)``, the paper's and the reference code's
    slow critic (``interval=100``): a copy of the online critic now (update 0) and after every ``interval``-th
    ``step()``, nothing in between. ``"soft"``: ``SoftUpdate(loss, tau=tau)``, ``target += tau * (online -
    target)`` at every step (ours, an option).
    """
    if update not in TARGET_UPDATES:
        raise ValueError(f"make_target_updater: update={update!r}; expected one of {list(TARGET_UPDATES)}.")
    if "target_critic_params" not in dict(loss.named_children()):
        raise ValueError(
            f"make_target_updater: {type(loss).__name__} holds no target_critic_params (it was built with a "
            "deprecated slow_critic module, which updates itself); build it without slow_critic."
        )
    if update == "hard":
        if interval < 1:
            raise ValueError(f"make_target_updater: interval={interval}; expected >= 1 (updates between copies).")
        return HardUpdate(loss, value_network_update_interval=interval)
    if not 0.0 < tau <= 1.0:
        raise ValueError(f"make_target_updater: tau={tau}; expected 0 < tau <= 1 (the share of the online weights).")
    return SoftUpdate(loss, tau=tau)


def imagination_latents(out: TensorDictBase) -> Tensor | None:
    """The latent behaviours ``[N, H, code_dim]`` of an :class:`ImaginationActorLoss` output, whichever form it gives
    them in (``("imagination", "latent")`` or ``latent_codebook[("imagination", "latent_index")]``); None for a
    rollout without latent behaviours (offline DreamerV2)."""
    latent = out.get(("imagination", "latent"), None)
    if latent is None and "latent_codebook" in out.keys():
        latent = out["latent_codebook"][out["imagination", "latent_index"]]
    return latent


class ImaginationValueLoss(KeyedLoss):
    """``1/2 mean_t w_t (v(s_t, a_bar_t) - sg V_t)^2`` on the trajectory :class:`ImaginationActorLoss` returned.

    Keys: ``("imagination", "feature" | "latent" | "target" | "weight")`` (``latent`` only for a critic with
    ``use_latent=True``), and optionally ``("imagination", "latent_index")``: when present and every latent equals
    the other latents of its index, the critic's first layer is applied once per distinct latent instead of once
    per state; the result is the same up to float rounding. In place of ``latent``, the actor loss's output may
    give ``latent_codebook`` (``[K, code_dim]``, at the root) with ``latent_index``: the latents are then
    ``latent_codebook[latent_index]`` and need no check.
    """

    @dataclass
    class _AcceptedKeys:
        feature: NestedKey = ("imagination", "feature")
        latent: NestedKey = ("imagination", "latent")
        target: NestedKey = ("imagination", "target")
        weight: NestedKey = ("imagination", "weight")
        latent_index: NestedKey = ("imagination", "latent_index")
        latent_codebook: NestedKey = "latent_codebook"

    default_keys = _AcceptedKeys
    _optional_keys = frozenset({"latent_index", "latent_codebook"})
    OUT_KEYS = ("loss_value", "value_mean")

    def __init__(self, critic: LatentCritic) -> None:
        if not getattr(critic, "use_latent", True):
            self._optional_keys = frozenset({"latent_index", "latent", "latent_codebook"})
        super().__init__()
        self.critic = critic
        self.out_keys = list(self.OUT_KEYS)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        super()._forward_value_estimator_keys(**kwargs)
        self.out_keys = list(self.OUT_KEYS)  # KeyedLoss resets them with the in_keys

    def make_value_estimator(self, value_type: ValueEstimators | str | None = None, **hyperparams):
        """The value loss computes no targets: it regresses on ``("imagination", "target")``, which
        :class:`ImaginationActorLoss` computes, so its estimator is chosen there
        (:meth:`ImaginationActorLoss.make_value_estimator`). ``None`` (the default) is accepted and changes nothing."""
        if value_type is not None:
            raise NotImplementedError(
                f"{type(self).__name__}.make_value_estimator({value_type!r}): the value loss takes its targets from "
                "ImaginationActorLoss's output; call make_value_estimator on the ImaginationActorLoss."
            )
        _no_hyperparams(self, hyperparams)
        return self

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        feature = self._read(tensordict, "feature")
        if "latent" in self._optional_keys:  # a critic without the latent input
            value = self.critic(feature)
        elif tensordict.get(self.tensor_keys.latent, None) is None and (
            tensordict.get(self.tensor_keys.latent_codebook, None) is not None
        ):
            index = self._read(tensordict, "latent_index")
            value = self._coded_values(feature, self._read(tensordict, "latent_codebook").detach(), index)
        else:
            latent = self._read(tensordict, "latent")
            value = self._values(feature, latent, tensordict.get(self.tensor_keys.latent_index, None))
        target = self._read(tensordict, "target").detach()
        weight = self._read(tensordict, "weight").detach()
        loss = 0.5 * (weight * (value - target) ** 2).mean()
        return TensorDict({"loss_value": loss, "value_mean": value.detach().mean()}, batch_size=[])

    def _coded_values(self, feature: Tensor, codebook: Tensor, index: Tensor) -> Tensor:
        """``critic(feature, codebook[index])``, with the latent half of the first layer once per code if possible."""
        critic = self.critic
        if index.is_floating_point() or index.shape != feature.shape[:-1]:
            raise ValueError(
                f"{type(self).__name__}: latent_index is {index.dtype} of shape {tuple(index.shape)}; expected integer "
                f"codebook indices of the features' batch shape {tuple(feature.shape[:-1])}."
            )
        if type(critic).forward is LatentCritic.forward and _splittable(critic, feature.shape[-1], codebook.shape[-1]):
            return _coded_forward(critic.net, feature.detach(), index, _latent_rows(critic, codebook)).squeeze(-1)
        return critic(feature, codebook[index])

    def _values(self, feature: Tensor, latent: Tensor, index: Tensor | None) -> Tensor:
        """``critic(feature, latent)``, with the latent half of the first layer per distinct latent if possible."""
        critic = self.critic
        if (
            index is not None
            and latent.dim() >= 2
            and index.shape == latent.shape[:-1]
            and index.numel() > 0
            and not index.is_floating_point()
            and type(critic).forward is LatentCritic.forward
            and _splittable(critic, feature.shape[-1], latent.shape[-1])
        ):
            distinct = _distinct_rows(latent.detach(), index)
            if distinct is not None:
                rows, inverse = distinct
                table = _latent_rows(critic, rows)
                return _coded_forward(critic.net, feature.detach(), inverse, table).squeeze(-1)
        return critic(feature, latent)


def _no_hyperparams(loss: LossModule, hyperparams: dict) -> None:
    """Raise if ``make_value_estimator(None, **hyperparams)`` got more than TorchRL's own ``device``."""
    if set(hyperparams) - {"device"}:
        raise ValueError(
            f"{type(loss).__name__}.make_value_estimator(None, ...): the default targets take no hyperparameters "
            f"(got {sorted(hyperparams)}); they use the actor loss's gamma and lmbda. Pass "
            "value_type=ValueEstimators.TDLambda to set gamma and lmbda."
        )


def _task_scaled(intrinsic: Tensor, task: Tensor, eps: float = 1e-8) -> tuple[Tensor, Tensor]:
    """``((intrinsic - mean) * scale, scale)`` with ``scale = std(task) / (std(intrinsic) + eps)``: ``intrinsic``
    moved to zero mean and ``task``'s std. The statistics are over all entries (population std), in float32, and
    detached, so the gradient reaches ``intrinsic`` multiplied by ``scale``; ``scale`` is a detached 0-d tensor."""
    std, mean = torch.std_mean(intrinsic.detach().float(), correction=0)
    scale = task.detach().float().std(correction=0) / (std + eps)
    return (intrinsic - mean.to(intrinsic.dtype)) * scale.to(intrinsic.dtype), scale


def _next(traj: TensorDict, extras: dict, key: str) -> Tensor:
    """``traj[key][:, 1:]``, or the rollout's own contiguous copy of it (``extras["next_<key>"]``) if it gave one."""
    given = extras.get(f"next_{key}")
    return traj[key][:, 1:] if given is None else given


def _fused_values(
    critic: nn.Module,
    traj: TensorDict,
    weights: Tensor,
    codebook: Tensor,
    rows: slice,
    detach_input: bool,
    feature: Tensor | None = None,
) -> Tensor | None:
    """``critic(traj["feature"][:, rows], traj["latent"][:, rows], detach_input=...)`` for a trajectory whose
    latents are codebook rows ``weights @ codebook`` (a fused rollout), via the codebook table of the critic's
    first layer, gathered by ``traj["latent_index"]``; None if ``critic`` is not a plain :class:`LatentCritic`.
    ``feature``: ``traj["feature"][:, rows]`` if the caller has it at hand."""
    feature = traj["feature"][:, rows] if feature is None else feature
    plain = type(critic).forward is LatentCritic.forward
    if not plain or not _splittable(critic, feature.shape[-1], codebook.shape[-1]):
        return None
    if detach_input:  # a plain gather: no gradient into the states, the weights or the codebook
        feature, codebook, weights = feature.detach(), codebook.detach(), None
    else:
        weights = weights[:, rows]
    table = _latent_rows(critic, codebook)
    return _coded_forward(critic.net, feature, traj["latent_index"][:, rows], table, weights=weights).squeeze(-1)


def _distinct_rows(latent: Tensor, index: Tensor) -> tuple[Tensor, Tensor] | None:
    """``(rows, inverse)`` with ``rows[inverse] == latent`` exactly, one row per distinct ``index``; None if some
    latents of the same index differ (then the index says nothing about the latents)."""
    unique, inverse = torch.unique(index.reshape(-1), return_inverse=True)
    where = torch.empty(unique.numel(), dtype=torch.long, device=index.device)
    where.scatter_(0, inverse, torch.arange(inverse.numel(), device=index.device))
    rows = latent[torch.unravel_index(where, index.shape)]
    inverse = inverse.reshape(index.shape)
    # Exact check in cache-sized slices: a - b is 0 only where a == b (NaN and inf give NaN), and a fresh
    # ~100 MB tensor or torch.equal on it would cost more than the comparison itself.
    step = max(1, (1 << 19) // max(1, latent[:1].numel()))
    for begin in range(0, latent.shape[0], step):
        diff = rows[inverse[begin : begin + step]].sub_(latent[begin : begin + step])
        low, high = torch.aminmax(diff)
        if not (bool(low == 0) and bool(high == 0)):
            return None
    return rows, inverse
