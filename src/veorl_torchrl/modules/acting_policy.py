"""The VeoRL acting policy for real environments (paper Section 3.3): trunk filter, F_BC, latent actor.

At every env step ``t`` the policy

1. resets its recurrent state ``(z_{t-1}, h_{t-1})`` and previous action ``a_{t-1}`` to zero where ``is_init`` is
   true (episode starts);
2. steps the trunk net's GRU, ``h_t = GRU(z_{t-1}, h_{t-1}, a_{t-1})`` (:meth:`RSSM.prior_step`), and draws
   the posterior ``z_t ~ q(z_t | h_t, e_t)`` from the encoder's embedding ``e_t`` of the current frame
   (:meth:`RSSM.posterior_step`; a sample as the reference code's ``obs_step``, or its mode);
3. picks the latent behaviour ``a_bar_t = quantize(F_BC(feature_t))`` with ``feature_t = cat(z_t, h_t)``;
4. acts with ``a_t = mode(pi(. | feature_t, a_bar_t))`` or a sample of it, and keeps ``a_t`` as the next
   previous action.

How the recurrent state travels between steps (TorchRL's recurrent-policy pattern, as ``LSTMModule``): the
state lives in the TensorDict under ``state_key`` (``("veorl_state", "stoch")``, ``("veorl_state", "deter")``,
``("veorl_state", "prev_action")``). The policy reads it at the root (the state *before* step ``t``) and
writes the updated state to ``("next", "veorl_state", ...)``; the env keeps policy-written ``"next"`` entries
and ``step_mdp`` moves them to the root of the following step. A :class:`~torchrl.envs.TensorDictPrimer`
declares the keys in the env's observation spec, which is what makes ``Collector`` (whose step-MDP only keeps
spec'd keys) carry them, and fills them with zeros at every (partial) reset; :class:`~torchrl.envs.InitTracker`
writes ``is_init``. Both transforms come from :func:`make_policy_env_transforms` (or
:meth:`VeoRLActingPolicy.env_transforms`). Recorded rollouts therefore hold, per row, the input state at the
root and the output state under ``"next"``, as any TorchRL recurrent policy's.

Exploration: under ``torchrl.envs.utils.set_exploration_type(ExplorationType.RANDOM)`` (the default of
``Collector``) the action is sampled; under ``DETERMINISTIC``, ``MODE``, ``MEAN`` or ``MEDIAN`` (the default of
``Evaluator``) it is the actor's mode (the tanh mean / the most likely one-hot action); with no exploration type
set (a plain ``env.rollout``) the constructor's ``deterministic`` flag decides. The posterior sampling is
controlled by ``sample_posterior`` alone: the reference code samples it even when evaluating, so a
``deterministic`` policy is only fully reproducible with ``sample_posterior=False`` (or a fixed torch seed).

Examples:
    >>> wm = make_world_model(action_dim=4, image_size=32)
    >>> actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 4)
    >>> env = make_torchrl_env("metaworld/button-press", seed=0, image_size=32)
    >>> policy = VeoRLActingPolicy(wm, actor, action_spec=env.action_spec)
    >>> env = TransformedEnv(env, policy.env_transforms())
    >>> with torch.no_grad():
    ...     rollout = env.rollout(100, policy)
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, OneHot, TensorSpec, Unbounded
from torchrl.envs import Compose, InitTracker, TensorDictPrimer
from torchrl.envs.utils import ExplorationType, exploration_type

from veorl_torchrl.modules.actor_critic import LatentActor
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = ["STATE_KEY", "VeoRLActingPolicy", "make_policy_env_transforms", "make_policy_primer"]

STATE_KEY = "veorl_state"
_STATE_NAMES = ("stoch", "deter", "prev_action")


def _prefix(key: NestedKey) -> tuple[str, ...]:
    return key if isinstance(key, tuple) else (key,)


def _state_sizes(world_model: VeoRLWorldModel) -> dict[str, int]:
    trunk = world_model.trunk
    return {"stoch": trunk.stoch_size, "deter": trunk.deter_dim, "prev_action": trunk.action_dim}


def _state_specs(world_model: VeoRLWorldModel, dtype: torch.dtype) -> dict[str, Unbounded]:
    sizes = _state_sizes(world_model)
    return {name: Unbounded((sizes[name],), dtype=dtype) for name in _STATE_NAMES}


def make_policy_primer(
    world_model: VeoRLWorldModel, *, state_key: NestedKey = STATE_KEY, dtype: torch.dtype = torch.float32
) -> TensorDictPrimer:
    """The :class:`~torchrl.envs.TensorDictPrimer` declaring the acting policy's recurrent state.

    It adds ``(*state_key, "stoch")`` ``[stoch_size]``, ``(*state_key, "deter")`` ``[deter_dim]`` and
    ``(*state_key, "prev_action")`` ``[action_dim]`` to the env's observation spec (expanded to the env's batch
    size) and fills them with zeros at every reset, partial resets of batched envs included.
    """
    prefix = _prefix(state_key)
    specs = {(*prefix, name): spec for name, spec in _state_specs(world_model, dtype).items()}
    return TensorDictPrimer(specs, default_value=0.0, expand_specs=True)


def make_policy_env_transforms(
    world_model: VeoRLWorldModel,
    *,
    state_key: NestedKey = STATE_KEY,
    is_init_key: str = "is_init",
    dtype: torch.dtype = torch.float32,
) -> Compose:
    """``Compose(InitTracker(is_init_key), make_policy_primer(...))``: the env transforms the policy needs.

    Use as ``TransformedEnv(env, make_policy_env_transforms(world_model))`` (or append the two transforms to an
    existing ``Compose``). The action size of the ``prev_action`` entry is the world model's ``action_dim``.
    """
    return Compose(InitTracker(init_key=is_init_key), make_policy_primer(world_model, state_key=state_key, dtype=dtype))


class VeoRLActingPolicy(TensorDictModuleBase):
    """Acting policy ``o_t -> a_t`` of VeoRL for ``env.rollout`` and ``torchrl.collectors.Collector``.

    Args:
        world_model: the trained world model (its encoder, trunk net, F_BC head and BAN codebook are used).
        actor: the :class:`~veorl_torchrl.modules.actor_critic.LatentActor` (``distribution="onehot"`` for
            discrete actions).
        deterministic: act with the actor's mode (True) or a sample (False) when no TorchRL exploration type
            is set; see the module docstring.
        sample_posterior: sample the trunk posterior ``z_t`` (True, as the reference code) or take its mode.
        pixels_key: observation key (uint8 ``[*, C, H, W]`` images for a conv encoder, float ``[*, obs_dim]``
            vectors for an MLP encoder).
        is_init_key: key of the episode-start flag written by :class:`~torchrl.envs.InitTracker`.
        action_key: key the action is written to.
        state_key: key (prefix) of the recurrent state entries ``stoch``, ``deter`` and ``prev_action``.
        action_spec: the env's action spec (``env.action_spec``). When given, the written action is converted
            to it: clamped to a bounded spec's box and cast to its dtype (continuous), cast to the spec dtype
            (``OneHot``, int64 for TorchRL's ``GymWrapper``), or turned into an index (``Categorical``). Without
            it the action is the actor's float32 output (a float one-hot row for discrete actors). The recurrent
            ``prev_action`` entry is always the float (one-hot) action.
        noise: exploration noise added to the chosen action (mode or sample): for a continuous actor Gaussian
            noise of this std (then clamped to the spec), for a discrete one the probability of replacing the
            action by a uniformly random one. 0 (the default): none. The recurrent ``prev_action`` is the noisy
            action, the one the env executes.

    The forward pass runs under ``torch.no_grad()``: acting never needs gradients, and graph-carrying tensors
    stored in a long rollout would keep every step's graph alive.

    in_keys: ``pixels_key``, ``is_init_key`` and the three state keys. out_keys: ``action_key`` and
    ``("next", *state_key, name)`` for the three state entries.
    """

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        actor: LatentActor,
        *,
        deterministic: bool = True,
        sample_posterior: bool = True,
        pixels_key: NestedKey = "pixels",
        is_init_key: str = "is_init",
        action_key: NestedKey = "action",
        state_key: NestedKey = STATE_KEY,
        action_spec: TensorSpec | None = None,
        noise: float = 0.0,
    ) -> None:
        super().__init__()
        if not noise >= 0 or (actor.discrete and noise > 1):
            raise ValueError(
                f"VeoRLActingPolicy: noise={noise!r}; expected a std >= 0 (continuous) or a probability in [0, 1] "
                "(discrete)."
            )
        self.noise = float(noise)
        _check_compatible(world_model, actor)
        self.world_model, self.actor = world_model, actor
        self.deterministic, self.sample_posterior = bool(deterministic), bool(sample_posterior)
        self.pixels_key, self.is_init_key, self.action_key = pixels_key, is_init_key, action_key
        self.state_key = state_key
        prefix = _prefix(state_key)
        self.state_keys: list[tuple[str, ...]] = [(*prefix, name) for name in _STATE_NAMES]
        self.in_keys = [pixels_key, is_init_key, *self.state_keys]
        self.out_keys = [action_key, *[("next", *key) for key in self.state_keys]]
        if action_spec is not None:
            _check_action_spec(action_spec, actor)
        self.action_spec = action_spec
        self._state_sizes = _state_sizes(world_model)  # read at every step (building specs there costs ~0.3 ms)
        encoder = world_model.encoder
        self._image_shape: tuple[int, ...] | None = getattr(encoder, "image_shape", None)
        self._obs_dim: int | None = None if self._image_shape is not None else getattr(encoder, "in_features", None)

    # ------------------------------------------------------------------ env set-up helpers
    def primer(self) -> TensorDictPrimer:
        """The :class:`~torchrl.envs.TensorDictPrimer` of this policy's state (add ``InitTracker()`` too)."""
        return make_policy_primer(self.world_model, state_key=self.state_key, dtype=self._dtype)

    def env_transforms(self) -> Compose:
        """``Compose(InitTracker(is_init_key), self.primer())``, for ``TransformedEnv(env, ...)``."""
        return make_policy_env_transforms(
            self.world_model, state_key=self.state_key, is_init_key=self.is_init_key, dtype=self._dtype
        )

    def initial_state(self, batch_size: Sequence[int] = (), *, device: torch.device | str | None = None) -> TensorDict:
        """Zero recurrent state ``{state_key: {stoch, deter, prev_action}}`` of batch size ``batch_size``."""
        device = self._device if device is None else device
        batch_size = tuple(batch_size)
        state = {
            name: torch.zeros(*batch_size, *spec.shape, dtype=self._dtype, device=device)
            for name, spec in _state_specs(self.world_model, self._dtype).items()
        }
        out = TensorDict(batch_size=batch_size, device=device)
        out.set(self.state_key, TensorDict(state, batch_size=batch_size, device=device))
        return out

    def model_reward(self, rollout: TensorDictBase) -> Tensor:
        """The world model's reward along a rollout this policy acted in, ``[*batch, T]``, on this policy's device.

        Row ``t`` holds ``r_hat(s_t)`` on the posterior the policy wrote to ``("next", *state_key)``, the state
        filtered from ``o_t`` that ``a_t`` was chosen on; the trunk trains ``r_hat(s_t)`` toward the reward of
        arriving at ``o_t``, so row ``t`` is the model's value of the env reward of row ``t - 1`` (row 0: the
        reset, trained toward 0). Summed over an episode it misses the last step's reward and nothing else: set
        beside the real return, it shows how far the model's belief about the policy's real episodes is off
        (model exploitation in offline RL).
        """
        prefix = ("next", *_prefix(self.state_key))
        stoch, deter = rollout.get((*prefix, "stoch"), None), rollout.get((*prefix, "deter"), None)
        if stoch is None or deter is None:
            raise KeyError(
                f"model_reward: the rollout lacks {prefix + ('stoch',)} / {prefix + ('deter',)}; pass a rollout "
                "collected with this policy (its env_transforms() on the env)."
            )
        with torch.no_grad():  # the env's tensors may sit on another device (a CPU env, a CUDA model)
            return self.world_model.reward_head(torch.cat([stoch, deter], -1).to(self._device, self._dtype))

    # ------------------------------------------------------------------ acting
    def use_mode(self) -> bool:
        """Whether the next action is the actor's mode: the TorchRL exploration type, else ``deterministic``."""
        kind = exploration_type()
        if kind is None:
            return self.deterministic
        return kind != ExplorationType.RANDOM

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with torch.no_grad():
            return self._act(tensordict)

    def _act(self, tensordict: TensorDictBase) -> TensorDictBase:
        wm, trunk = self.world_model, self.world_model.trunk
        device, dtype = self._device, self._dtype
        obs = self._read_obs(tensordict).to(device)
        lead = obs.shape[: obs.dim() - (3 if self._image_shape is not None else 1)]
        is_init = self._read_is_init(tensordict, lead).to(device)
        stoch, deter, prev_action = (self._read_state(tensordict, key, lead, device, dtype) for key in self.state_keys)
        stoch, deter, prev_action = (torch.where(is_init, torch.zeros_like(x), x) for x in (stoch, deter, prev_action))
        _, (_, deter) = trunk.prior_step((stoch, deter), prev_action, sample=False)
        embed = wm.encoder(obs)
        _, stoch = trunk.posterior_step(deter, embed.to(dtype), sample=self.sample_posterior)
        feature = trunk.feature((stoch, deter))
        latent = wm.behavior_head.latent_behavior(feature, wm.ban.codebook)[0] if self.actor.use_latent else None
        dist = self.actor(feature, latent)
        action = (self.actor.mode(dist) if self.use_mode() else dist.sample()).to(dtype)
        if self.noise > 0:
            action = self._add_noise(action)
        action = self._clamp(action)
        tensordict.set(self.action_key, self._to_env(action))
        for key, value in zip(self.state_keys, (stoch, deter, action), strict=True):
            tensordict.set(("next", *key), value)
        return tensordict

    # ------------------------------------------------------------------ input checks and conversions
    @property
    def _device(self) -> torch.device:
        return next(self.world_model.parameters()).device

    @property
    def _dtype(self) -> torch.dtype:
        return next(self.world_model.parameters()).dtype

    def _read_obs(self, tensordict: TensorDictBase) -> Tensor:
        obs = tensordict.get(self.pixels_key, None)
        if obs is None:
            raise KeyError(
                f"VeoRLActingPolicy: the input has no {self.pixels_key!r} entry (root keys: "
                f"{sorted(tensordict.keys())}); pass pixels_key= the env's observation key."
            )
        if self._image_shape is not None:
            expected = f"[*batch, {', '.join(map(str, self._image_shape))}]"
            if obs.dim() < 3 or tuple(obs.shape[-3:]) != self._image_shape:
                raise ValueError(
                    f"VeoRLActingPolicy: {self.pixels_key!r} has shape {tuple(obs.shape)}; expected uint8 images "
                    f"of shape {expected} (channels first, as the world model's encoder was built). Render the "
                    "env at the encoder's image_size or build the world model with the env's image size."
                )
            if obs.dtype != torch.uint8:
                raise TypeError(
                    f"VeoRLActingPolicy: {self.pixels_key!r} has dtype {obs.dtype}; expected uint8 images of shape "
                    f"{expected} as the env renders them (drop ToTensorImage-like transforms before the policy)."
                )
            return obs
        if (
            obs.dim() < 1
            or not obs.is_floating_point()
            or (self._obs_dim is not None and obs.shape[-1] != self._obs_dim)
        ):
            raise ValueError(
                f"VeoRLActingPolicy: {self.pixels_key!r} has shape {tuple(obs.shape)} and dtype {obs.dtype}; "
                f"expected floating vectors of shape [*batch, {self._obs_dim}] for the world model's MLP encoder."
            )
        return obs

    def _read_is_init(self, tensordict: TensorDictBase, lead: torch.Size) -> Tensor:
        is_init = tensordict.get(self.is_init_key, None)
        if is_init is None:
            raise KeyError(
                f"VeoRLActingPolicy: the input has no {self.is_init_key!r} entry; add InitTracker(init_key="
                f"{self.is_init_key!r}) to the env, e.g. TransformedEnv(env, policy.env_transforms())."
            )
        if is_init.numel() != lead.numel():
            raise ValueError(
                f"VeoRLActingPolicy: {self.is_init_key!r} has shape {tuple(is_init.shape)}; expected one flag per "
                f"observation, shape {[*lead, 1]} for {self.pixels_key!r} batch dims {list(lead)}."
            )
        return is_init.reshape(*lead, 1).to(torch.bool)

    def _read_state(
        self, tensordict: TensorDictBase, key: tuple[str, ...], lead: torch.Size, device: torch.device, dtype
    ) -> Tensor:
        value = tensordict.get(key, None)
        size = self._state_sizes[key[-1]]
        if value is None:
            raise KeyError(
                f"VeoRLActingPolicy: the input has no recurrent state entry {key!r}; add the policy's primer and "
                "InitTracker to the env: TransformedEnv(env, policy.env_transforms()) (or, for a hand-made "
                "TensorDict, td.update(policy.initial_state(td.batch_size)))."
            )
        if tuple(value.shape) != (*lead, size):
            raise ValueError(
                f"VeoRLActingPolicy: state entry {key!r} has shape {tuple(value.shape)}; expected {[*lead, size]} "
                f"(the batch dims of {self.pixels_key!r} and the world model's size). Build the primer from the "
                "same world model (policy.env_transforms())."
            )
        return value.to(device=device, dtype=dtype)

    def _add_noise(self, action: Tensor) -> Tensor:
        if not self.actor.discrete:
            return action + self.noise * torch.randn_like(action)
        swap = torch.rand(action.shape[:-1], device=action.device) < self.noise
        random = torch.randint(action.shape[-1], action.shape[:-1], device=action.device)
        one_hot = torch.nn.functional.one_hot(random, action.shape[-1]).to(action.dtype)
        return torch.where(swap.unsqueeze(-1), one_hot, action)

    def _clamp(self, action: Tensor) -> Tensor:
        spec = self.action_spec
        if isinstance(spec, Bounded) and not self.actor.discrete:
            low = spec.space.low.to(device=action.device, dtype=action.dtype)
            high = spec.space.high.to(device=action.device, dtype=action.dtype)
            action = torch.maximum(torch.minimum(action, high), low)
        return action

    def _to_env(self, action: Tensor) -> Tensor:
        spec = self.action_spec
        if spec is None:
            return action
        if isinstance(spec, Categorical) and self.actor.discrete:
            return action.argmax(-1).to(spec.dtype)
        return action.to(spec.dtype)


def _check_compatible(world_model: VeoRLWorldModel, actor: LatentActor) -> None:
    if actor.action_dim != world_model.action_dim:
        raise ValueError(
            f"VeoRLActingPolicy: actor.action_dim={actor.action_dim} but the world model's trunk takes actions of "
            f"size {world_model.action_dim}; build both with the env's action size."
        )
    expected = world_model.trunk.feature_dim + (world_model.ban.code_dim if actor.use_latent else 0)
    got = getattr(actor.net, "in_features", expected)
    if got != expected:
        raise ValueError(
            f"VeoRLActingPolicy: the actor's input size is {got}; expected {expected} (trunk feature_dim "
            f"{world_model.trunk.feature_dim}"
            + (f" + code_dim {world_model.ban.code_dim}" if actor.use_latent else "")
            + "). Build it as LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, action_dim)."
        )


def _check_action_spec(spec: TensorSpec, actor: LatentActor) -> None:
    if isinstance(spec, Composite):
        raise TypeError(
            "VeoRLActingPolicy: action_spec is a Composite; pass the action leaf spec (env.action_spec), not "
            "env.full_action_spec."
        )
    if actor.discrete:
        if isinstance(spec, OneHot):
            size = spec.shape[-1]
        elif isinstance(spec, Categorical):
            size = spec.space.n
        else:
            raise TypeError(
                f"VeoRLActingPolicy: a discrete (onehot) actor needs a OneHot or Categorical action_spec, got "
                f"{type(spec).__name__}; build the actor with a continuous distribution for this env."
            )
    else:
        if isinstance(spec, (OneHot, Categorical)) or not spec.dtype.is_floating_point:
            raise TypeError(
                f"VeoRLActingPolicy: a continuous actor ({actor.distribution!r}) needs a floating action_spec, got "
                f"{type(spec).__name__} of dtype {spec.dtype}; build the actor with distribution='onehot'."
            )
        size = spec.shape[-1]
    if size != actor.action_dim:
        raise ValueError(
            f"VeoRLActingPolicy: action_spec has {size} actions but actor.action_dim={actor.action_dim}; build the "
            "world model and actor with the env's action size."
        )
