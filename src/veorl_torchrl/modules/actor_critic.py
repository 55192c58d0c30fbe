"""The latent-behaviour-conditioned actor ``pi(a_t | s_t, a_bar_t)`` and critic ``v(s_t, a_bar_t)`` (paper Sec. 3.3).

Both read ``cat(feature(s_t), a_bar_t)`` (the model features and the latent-behaviour vector) through ELU MLPs
(actor 4 x 400, critic 3 x 400 as the reference code), with their input detached (the reference code's
``behavior_stop_grad``): the actor learns through what its *actions* do to the imagined future, not by moving
its inputs. When the actor's objective evaluates the (slow) critic on imagined states, the critic's input may
stay attached (``detach_input=False``) so that ``V_lambda`` is differentiable through the dynamics.
``use_latent=False`` drops ``a_bar_t`` from the input (the paper's ablation).

Continuous actions use a Normal with ``mean = tanh(x)`` and ``std = 2 * sigmoid(x / 2) + min_std`` as the reference
code, but truncated to the action bounds (``distribution="truncated_normal"``, the default) so that an imagined
sample respects them; ``"normal"`` is the reference code's untruncated Normal (its imagined actions leave [-1, 1],
a known flaw kept only for reproduction). Discrete actions use a one-hot categorical with straight-through
samples. ``mode`` gives the evaluation action: the tanh mean, or the argmax one-hot.

TorchRL views (they share the raw modules' parameters, which the losses keep calling directly for speed):
:func:`make_latent_actor_policy` gives the actor as a ``ProbabilisticActor`` (a TensorDict with the latent state
and the latent behaviour in; ``action`` and its log-probability out; ``set_exploration_type(DETERMINISTIC)`` gives
``LatentActor.mode``'s action, ``RANDOM`` a sample) and :func:`make_latent_value_operator` the critic as a
``ValueOperator`` (``state_value`` ``[*, 1]``). The slow critic is TorchRL's target parameters of the actor loss
(:class:`~veorl_torchrl.objectives.ImaginationActorLoss`), moved by ``HardUpdate`` / ``SoftUpdate``;
:class:`SlowCopy` is deprecated.
"""

from __future__ import annotations

import copy
import warnings
from collections.abc import Sequence
from typing import Literal

import torch
from tensordict.nn import InteractionType, TensorDictModule
from tensordict.utils import NestedKey
from torch import Tensor, nn
from torch.distributions import Distribution, Independent, Normal
from torchrl.data import Bounded, OneHot, TensorSpec
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.modules.distributions import OneHotCategorical, ReparamGradientStrategy

from veorl_torchrl.modules.encoders import MLP
from veorl_torchrl.modules.truncated_normal import TruncatedNormal
from veorl_torchrl.sharding import active as sharding_active
from veorl_torchrl.sharding import shard_multinomial

__all__ = ["LatentActor", "LatentCritic", "SlowCopy", "make_latent_actor_policy", "make_latent_value_operator"]

ActorDistribution = Literal["truncated_normal", "normal", "onehot"]


def _inputs(features: Tensor, latent: Tensor | None, use_latent: bool, detach: bool = True) -> Tensor:
    if use_latent:
        if latent is None:
            raise ValueError("this module was built with use_latent=True; pass the latent-behaviour vector.")
        features = torch.cat([features, latent], -1)
    return features.detach() if detach else features


# The codebook-table helpers moved to :mod:`veorl_torchrl.modules.codebook_tables`; their former private names
# stay importable from here for now (tests/objectives/test_actor_critic.py imports them).
_MOVED = {"_coded_forward": "coded_forward", "_latent_rows": "latent_rows"}


def __getattr__(name: str):
    if name in _MOVED:  # imported lazily: codebook_tables imports this module
        from veorl_torchrl.modules import codebook_tables

        return getattr(codebook_tables, _MOVED[name])
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class LatentActor(nn.Module):
    """``pi(a_t | s_t, a_bar_t)``.

    Args:
        feature_dim: size of the model features ``cat(stoch, deter)``.
        code_dim: size of a latent-behaviour vector (ignored when ``use_latent=False``).
        action_dim: action size (number of discrete actions for ``"onehot"``).
        distribution: ``"truncated_normal"`` (default, continuous, samples inside the bounds), ``"normal"``
            (the reference code's untruncated Normal) or ``"onehot"`` (discrete).
        low, high: continuous action bounds (the tanh mean is mapped affinely from [-1, 1] onto them).
        layers, units: MLP depth and width (4 x 400).
        min_std: std floor of continuous actions (0.1).
        use_latent: condition on the latent behaviour (True).

    The distributions are built in float32 from a float32 or bfloat16 network (and under autocast), in float64 from
    a float64 one: :class:`~veorl_torchrl.modules.truncated_normal.TruncatedNormal` needs at least float32 (in
    bfloat16 its ``1 - 1e-6`` clamp rounds to 1 and a sample can be infinite). So a bf16 actor's actions, log
    probabilities and entropies are float32 (the rollout casts the actions to the model's dtype). The bounds
    ``low``/``high`` are buffers: ``.to(dtype)`` casts them too (bf16 rounds bounds other than ``+-1``, ``0``, ...).
    """

    def __init__(
        self,
        feature_dim: int,
        code_dim: int,
        action_dim: int,
        *,
        distribution: ActorDistribution = "truncated_normal",
        low: float | Tensor = -1.0,
        high: float | Tensor = 1.0,
        layers: int = 4,
        units: int = 400,
        min_std: float = 0.1,
        use_latent: bool = True,
    ) -> None:
        super().__init__()
        if distribution not in ("truncated_normal", "normal", "onehot"):
            raise ValueError(
                f"LatentActor: distribution={distribution!r}; expected 'truncated_normal', 'normal' or 'onehot'."
            )
        self.distribution, self.action_dim, self.use_latent, self.min_std = (
            distribution,
            action_dim,
            use_latent,
            min_std,
        )
        self.discrete = distribution == "onehot"
        out = action_dim if self.discrete else 2 * action_dim
        self.net = MLP(feature_dim + (code_dim if use_latent else 0), out, hidden=units, num_layers=layers)
        self.register_buffer("low", torch.as_tensor(low, dtype=torch.float32).expand(action_dim).clone())
        self.register_buffer("high", torch.as_tensor(high, dtype=torch.float32).expand(action_dim).clone())
        if not bool((self.high > self.low).all()):
            raise ValueError(f"LatentActor: need low < high, got low={self.low.tolist()}, high={self.high.tolist()}.")

    def forward(self, features: Tensor, latent: Tensor | None = None) -> Distribution:
        """The action distribution; its ``rsample`` is differentiable (straight-through for one-hot).
        ``forward(features, latent)`` is ``dist_from_params(dist_params(features, latent))``."""
        return self.dist_from_params(self.dist_params(features, latent))

    def dist_params(self, features: Tensor, latent: Tensor | None = None) -> Tensor:
        """The network's output on the (detached) input ``cat(features, latent)``: ``[*, 2 * action_dim]`` (the
        mean's and the std's pre-activations) or ``[*, action_dim]`` logits for ``"onehot"``. A caller that keeps
        it (the rollout) rebuilds the same distribution later with :meth:`dist_from_params`."""
        return self.net(_inputs(features, latent, self.use_latent))

    def dist_from_params(self, out: Tensor) -> Distribution:
        """The action distribution from the network's output ``out`` (:meth:`dist_params`), in float32 (float64
        kept)."""
        out = out if out.dtype == torch.float64 else out.float()  # float32 distributions, float64 ones kept
        if self.discrete:
            return _ShardedOneHotCategorical(logits=out, grad_method=ReparamGradientStrategy.PassThrough)
        mean_raw, std_raw = out.chunk(2, -1)
        low, high = self.low.to(out.dtype), self.high.to(out.dtype)
        half = (high - low) / 2
        mean = low + half * (torch.tanh(mean_raw) + 1)
        std = half * (2 * torch.sigmoid(std_raw / 2) + self.min_std)
        if self.distribution == "normal":
            return Independent(Normal(mean, std), 1)
        return TruncatedNormal(mean, std, low=low, high=high)

    def mode(self, dist: Distribution) -> Tensor:
        """The deterministic (evaluation) action: the tanh mean, or the most likely one-hot action."""
        if self.discrete:
            logits = dist.logits
            return nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)
        if isinstance(dist, Independent):
            return dist.base_dist.loc
        return dist.loc


class LatentCritic(nn.Module):
    """``v(s_t, a_bar_t)``: a scalar value per state (3 x 400 ELU MLP)."""

    def __init__(
        self, feature_dim: int, code_dim: int, *, layers: int = 3, units: int = 400, use_latent: bool = True
    ) -> None:
        super().__init__()
        self.use_latent = use_latent
        self.net = MLP(feature_dim + (code_dim if use_latent else 0), 1, hidden=units, num_layers=layers)

    def forward(self, features: Tensor, latent: Tensor | None = None, *, detach_input: bool = True) -> Tensor:
        """Values ``[*]``. ``detach_input=False`` lets gradients flow into the inputs (not into the critic when
        it is frozen): the actor's dynamics-backpropagation objective differentiates ``V_lambda`` through them."""
        return self.net(_inputs(features, latent, self.use_latent, detach_input)).squeeze(-1)


class SlowCopy(nn.Module):
    """A frozen copy of a module, hard-updated every ``interval`` calls of :meth:`step` (the slow critic).

    .. deprecated::
        Kept for one release. The slow critic is now TorchRL's target parameters of the actor loss:
        ``ImaginationActorLoss(imagination, critic)`` (no third argument) holds them, and
        ``HardUpdate(loss, value_network_update_interval=100)`` (or
        :func:`~veorl_torchrl.objectives.actor_critic.make_target_updater`) updates them with the same numerics: a
        copy at construction and after every ``interval``-th ``step()``.

    The copy is taken at construction (update 0, as the reference code) and then after every ``interval``-th
    call to :meth:`step`; in between it does not change.
    """

    def __init__(self, module: nn.Module, interval: int = 100) -> None:
        super().__init__()
        warnings.warn(
            "SlowCopy is deprecated and will be removed in the next release: build ImaginationActorLoss(imagination, "
            f"critic) without a slow critic and step HardUpdate(loss, value_network_update_interval={interval}) "
            "(torchrl.objectives) after each update; it keeps the slow critic as TorchRL target parameters.",
            DeprecationWarning,
            stacklevel=2,
        )
        if interval < 1:
            raise ValueError(f"SlowCopy: interval={interval}; expected >= 1.")
        self.interval = interval
        self.source = [module]  # a list, so the online module is not registered (and saved) twice
        self.copy = copy.deepcopy(module).requires_grad_(False)
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    def forward(self, *args, **kwargs):
        return self.copy(*args, **kwargs)

    @torch.no_grad()
    def step(self) -> bool:
        """Count one update; copy the online weights when the count reaches a multiple of ``interval``."""
        self.updates += 1
        if int(self.updates) % self.interval == 0:
            for target, online in zip(self.copy.parameters(), self.source[0].parameters(), strict=True):
                target.copy_(online)
            return True
        return False


# ------------------------------------------------------------------------------------------ TorchRL views
class _EvalTruncatedNormal(TruncatedNormal):
    """:class:`TruncatedNormal` whose ``deterministic_sample`` is ``loc``, :meth:`LatentActor.mode`'s evaluation
    action (the plain class gives the truncated mean there)."""

    @property
    def deterministic_sample(self) -> Tensor:
        return self.loc


class _ShardedOneHotCategorical(OneHotCategorical):
    """TorchRL's one-hot categorical whose draw, inside a data-parallel update (:mod:`veorl_torchrl.sharding`), is
    this rank's rows of the global batch's draw; elsewhere it is TorchRL's own."""

    def sample(self, sample_shape=None):
        sample_shape = torch.Size(sample_shape) if sample_shape is not None else torch.Size()
        if sharding_active() is None or len(sample_shape) > 0:
            return super().sample(sample_shape)
        probs = self.probs
        index = shard_multinomial(probs.reshape(-1, probs.shape[-1]), replacement=True).reshape(probs.shape[:-1])
        return torch.nn.functional.one_hot(index, probs.shape[-1]).to(probs)


class _EvalOneHotCategorical(OneHotCategorical):
    """One-hot categorical whose ``deterministic_sample`` is :meth:`LatentActor.mode`'s float argmax one-hot, and
    whose ``RANDOM`` draw is ``rsample`` (the float straight-through one-hot the rollout takes; TorchRL's class
    says ``has_rsample=False``, so a module would draw ``sample()``'s integer one-hot)."""

    has_rsample = True

    @property
    def deterministic_sample(self) -> Tensor:
        logits = self.logits
        return nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).to(logits.dtype)


class LatentActionDistribution:
    """The ``distribution_class`` of :func:`make_latent_actor_policy`: ``actor``'s action distribution from the
    parameters the policy writes (``loc`` and ``scale``, or ``logits`` for ``"onehot"``), the same distribution
    ``actor(features, latent)`` returns; its ``deterministic_sample`` is ``actor.mode``'s action."""

    def __init__(self, actor: LatentActor) -> None:
        self.actor = actor

    def __call__(self, loc: Tensor | None = None, scale: Tensor | None = None, logits: Tensor | None = None):
        actor = self.actor
        if actor.discrete:
            return _EvalOneHotCategorical(logits=logits, grad_method=ReparamGradientStrategy.PassThrough)
        if actor.distribution == "normal":
            return Independent(Normal(loc, scale), 1)
        return _EvalTruncatedNormal(loc, scale, low=actor.low.to(loc.dtype), high=actor.high.to(loc.dtype))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.actor.distribution})"


def _split_inputs(inputs: tuple[Tensor, ...], num_state: int, use_latent: bool) -> tuple[Tensor, Tensor | None]:
    """``(cat(state parts), latent or None)`` from a TensorDictModule's positional inputs."""
    parts = inputs[:num_state]
    features = parts[0] if num_state == 1 else torch.cat(parts, -1)
    return features, (inputs[num_state] if use_latent else None)


class _LatentActorParams(nn.Module):
    """``(loc, scale)`` (or ``logits``) of ``actor(cat(state), latent)``'s distribution, from its own forward."""

    def __init__(self, actor: LatentActor, num_state: int) -> None:
        super().__init__()
        self.actor, self.num_state = actor, num_state

    def forward(self, *inputs: Tensor) -> Tensor | tuple[Tensor, Tensor]:
        dist = self.actor(*_split_inputs(inputs, self.num_state, self.actor.use_latent))
        if self.actor.discrete:
            return dist.logits
        base = dist.base_dist if isinstance(dist, Independent) else dist
        return base.loc, base.scale


class _LatentCriticValue(nn.Module):
    """``critic(cat(state), latent)`` as a ``[*, 1]`` value (TorchRL's ``state_value`` layout)."""

    def __init__(self, critic: LatentCritic, num_state: int) -> None:
        super().__init__()
        self.critic, self.num_state = critic, num_state

    def forward(self, *inputs: Tensor) -> Tensor:
        return self.critic(*_split_inputs(inputs, self.num_state, self.critic.use_latent)).unsqueeze(-1)


def _module_in_keys(
    module: nn.Module, state_keys: str | Sequence[NestedKey], latent_key: NestedKey | None, caller: str
) -> tuple[list[NestedKey], int]:
    """``(in_keys, number of state keys)``: the state keys, then the latent key for a ``use_latent`` module."""
    state_keys = [state_keys] if isinstance(state_keys, str) else list(state_keys)
    if not state_keys:
        raise ValueError(f"{caller}: state_keys=[]; give the keys whose concatenation is the model features.")
    if not module.use_latent:
        return state_keys, len(state_keys)
    if latent_key is None:
        raise ValueError(
            f"{caller}: latent_key=None but the module was built with use_latent=True; pass the key of the latent "
            "behaviour (e.g. 'latent_behavior')."
        )
    return [*state_keys, latent_key], len(state_keys)


def make_latent_actor_policy(
    actor: LatentActor,
    *,
    state_keys: Sequence[NestedKey] = ("stoch", "deter"),
    latent_key: NestedKey | None = "latent_behavior",
    action_key: NestedKey = "action",
    spec: TensorSpec | None = None,
    return_log_prob: bool = True,
    default_interaction_type: InteractionType = InteractionType.RANDOM,
) -> ProbabilisticActor:
    """``actor`` as a TorchRL ``ProbabilisticActor`` on latent states (it shares ``actor``'s parameters).

    It reads the model features as the concatenation of the entries ``state_keys`` names (``("stoch", "deter")``;
    ``"feature"`` reads them whole; a nested key goes in a list: ``[("trunk", "feature")]``) and, for an actor
    with ``use_latent=True``, the latent behaviour under ``latent_key``; it writes the distribution's parameters
    (``loc`` and ``scale``, or ``logits`` for ``"onehot"``), the action under
    ``action_key`` and, with ``return_log_prob``, its log-probability (``policy.log_prob_key``,
    ``"action_log_prob"``). ``get_dist`` gives the distribution ``actor(features, latent)`` gives.

    The action follows TorchRL's exploration type: under ``set_exploration_type(ExplorationType.DETERMINISTIC)``
    it is :meth:`LatentActor.mode`'s action (the tanh mean mapped onto the bounds, or the argmax one-hot; for the
    truncated Normal not its truncated mean, which ``MEAN`` gives), under ``RANDOM`` a reparameterised sample
    (straight-through for one-hot), ``MODE`` / ``MEAN`` the distribution's own. Without a set type,
    ``default_interaction_type`` (``RANDOM``, as a collector's) decides.

    ``spec``: the action spec (default: ``Bounded(actor.low, actor.high)`` or ``OneHot(action_dim)``).
    """
    in_keys, num_state = _module_in_keys(actor, state_keys, latent_key, "make_latent_actor_policy")
    params = ["logits"] if actor.discrete else ["loc", "scale"]
    if spec is None:
        shape = (actor.action_dim,)
        spec = OneHot(actor.action_dim) if actor.discrete else Bounded(actor.low, actor.high, shape=shape)
    module = TensorDictModule(_LatentActorParams(actor, num_state), in_keys, params)
    return ProbabilisticActor(
        module,
        in_keys=params,
        out_keys=[action_key],
        spec=spec,
        distribution_class=LatentActionDistribution(actor),
        return_log_prob=return_log_prob,
        default_interaction_type=default_interaction_type,
    )


def make_latent_value_operator(
    critic: LatentCritic,
    *,
    state_keys: Sequence[NestedKey] = ("stoch", "deter"),
    latent_key: NestedKey | None = "latent_behavior",
    out_key: NestedKey = "state_value",
) -> ValueOperator:
    """``critic`` as a TorchRL ``ValueOperator`` (it shares ``critic``'s parameters): reads ``state_keys``
    (concatenated into the features) and ``latent_key`` (for ``use_latent=True``) and writes ``out_key``
    ``[*, 1]``, ``critic(features, latent)`` with a trailing singleton dim as TorchRL's value modules."""
    in_keys, num_state = _module_in_keys(critic, state_keys, latent_key, "make_latent_value_operator")
    value = _LatentCriticValue(critic, num_state)
    return ValueOperator(value, in_keys=in_keys, out_keys=[out_key])
