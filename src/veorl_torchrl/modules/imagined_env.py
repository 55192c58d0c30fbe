"""VeoRL's imagination as a TorchRL model-based env: a :class:`~torchrl.envs.model_based.dreamer.DreamerEnv`
over the trunk RSSM (and, optionally, the plan stream), rolled out with ``env.rollout``.

Why a ``DreamerEnv`` subclass and not ``WorldModelEnv``: ``WorldModelEnv`` copies its specs from a real env and
builds every step's output with its own fixed ``batch_size``, while imagination starts from a batch of trunk
posteriors whose size changes with the data; ``DreamerEnv`` is batch-unlocked (any start batch), never
terminates, and is what TorchRL's ``DreamerActorLoss`` expects. What the subclass adds: specs made from the
world model's sizes (``DreamerEnv`` only has ``set_specs_from_env``, which needs a real env whose observation
spec already holds ``state`` and ``belief``), a reset that starts from given states (or the RSSM's zero state)
and computes the latent behaviour of two-stream imagination, and the world model's own device
(``ModelBasedEnvBase`` calls ``world_model.to(device)`` with ``device="cpu"`` by default, which would move a CUDA
model's shared modules to the CPU in place).

Examples:
    >>> env = VeoRLImaginedEnv(world_model)  # trunk only; plan_stream="rerooted" for two streams
    >>> start = start_states(world_model, batch).rename_key_("stoch", "state").rename_key_("deter", "belief")
    >>> traj = env.rollout(max_steps=15, policy=actor, tensordict=start)  # [N, 15]
    >>> traj["next", "reward"].shape  # r_hat(s_{t+1}), [N, 15, 1]
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torchrl.data import Bounded, Categorical, Composite, TensorSpec, Unbounded
from torchrl.envs.model_based.dreamer import DreamerEnv

from veorl_torchrl.modules.prior_step import (
    DEFAULT_KEYS,
    PriorKeys,
    make_latent_module,
    make_trunk_prior_module,
    make_two_stream_prior_module,
)
from veorl_torchrl.modules.tensordict_modules import FeatureHead
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = ["VeoRLImaginedEnv"]

PlanStream = Literal["none", "rerooted", "persistent"]


class VeoRLImaginedEnv(DreamerEnv):
    """Imagined rollouts of VeoRL's world model through TorchRL's env API.

    Args:
        world_model: the :class:`~veorl_torchrl.modules.world_model.VeoRLWorldModel` (shared, not copied). The env
            registers the parts it steps (trunk, reward head; with two streams also the plan net, F_BC and the
            codebook) and the decoder as submodules, which ``DreamerActorLoss``'s ``hold_out_net(env)`` freezes for
            the rollout. Two traps of ``hold_out_net``: it reads only the env's *first* parameter (the trunk's
            ``input_stoch.weight``): if that one is frozen it freezes nothing and the actor loss backpropagates
            into the world model; and on exit it sets ``requires_grad=True`` on *every* env parameter, so a part
            frozen on purpose comes out trainable.
        plan_stream: ``"none"`` (the trunk alone, DreamerV2's imagination), ``"rerooted"`` or ``"persistent"``
            (two streams, :func:`~veorl_torchrl.modules.prior_step.make_two_stream_prior_module`).
        omega: intrinsic-reward weight of the two-stream reward (0: the task reward only).
        pessimism: ``kappa`` of a reward ensemble's ``mean - kappa * std`` (0).
        sample: draw the RSSM priors (True) or take their modes.
        action_spec: the action spec without batch dims; default ``Bounded(-1, 1, (action_dim,))`` (continuous
            control). Pass ``OneHot(n)`` for discrete actions.
        keys: the TensorDict keys (:class:`~veorl_torchrl.modules.prior_step.PriorKeys`).
        batch_size: the spec batch size (``[]``: the env takes any start batch, as ``DreamerEnv``).

    Observations (all carried from step to step): ``state`` ``[stoch_size]``, ``belief`` ``[deter_dim]`` and, with
    two streams, ``latent`` ``[code_dim]`` (``a_bar_t`` of the current state, an input of a latent-conditioned
    policy), ``latent_index`` and ``plan_state``/``plan_belief`` (``s_bar_t``; at reset ``s_bar_0 = s_0``). Reward
    ``[1]``: ``r_hat(s_{t+1})`` (``- omega * ||f(s_{t+1}) - f(s_bar_{t+1})||`` with two streams). Never done.

    Reset: ``env.reset(td)`` starts from ``td[keys.state]``, ``td[keys.belief]`` (batch = ``td.batch_size``) and,
    for ``"persistent"``, ``td[keys.plan_state]``/``td[keys.plan_belief]`` if present; ``env.reset()`` starts from
    the RSSM's zero state of the env's batch size. The latent behaviour of the start states is computed here, so
    a loss that keeps only ``state`` and ``belief`` (``DreamerActorLoss``) still drives the two-stream step.
    """

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        *,
        plan_stream: PlanStream = "none",
        omega: float = 0.0,
        pessimism: float = 0.0,
        sample: bool = True,
        action_spec: TensorSpec | None = None,
        keys: PriorKeys = DEFAULT_KEYS,
        batch_size: torch.Size | list[int] | None = None,
    ) -> None:
        if plan_stream not in ("none", "rerooted", "persistent"):
            raise ValueError(
                f"VeoRLImaginedEnv: plan_stream={plan_stream!r}; expected 'none', 'rerooted' or 'persistent'."
            )
        if plan_stream == "none" and omega:
            raise ValueError(
                f"VeoRLImaginedEnv: omega={omega} weights the intrinsic reward of the plan stream, but "
                "plan_stream='none' has none; set omega=0 or plan_stream='rerooted'."
            )
        trunk = world_model.trunk
        weight = trunk.input_action.weight
        if plan_stream == "none":
            step = make_trunk_prior_module(world_model, keys=keys, sample=sample, pessimism=pessimism)
        else:
            step = make_two_stream_prior_module(
                world_model, plan_stream=plan_stream, omega=omega, keys=keys, sample=sample, pessimism=pessimism
            )
        decoder = TensorDictModule(FeatureHead(world_model.decoder), [keys.state, keys.belief], ["reco_pixels"])
        # DreamerEnv moves the step module to its ``device`` (default "cpu"): pass the model's own device.
        super().__init__(
            step,
            prior_shape=(trunk.stoch_size,),
            belief_shape=(trunk.deter_dim,),
            obs_decoder=decoder,
            device=weight.device,
            batch_size=torch.Size([] if batch_size is None else batch_size),
        )
        self.keys, self.plan_stream, self.model_dtype = keys, plan_stream, weight.dtype
        self.initial_state = trunk.initial_state
        self.latent_module = make_latent_module(world_model, keys=keys) if plan_stream != "none" else None
        self._make_specs(world_model, action_spec)

    def _make_specs(self, world_model: VeoRLWorldModel, action_spec: TensorSpec | None) -> None:
        keys, dtype, device, batch = self.keys, self.model_dtype, self.device, tuple(self.batch_size)
        trunk = world_model.trunk
        specs: dict = {
            keys.state: Unbounded((*batch, trunk.stoch_size), dtype=dtype, device=device),
            keys.belief: Unbounded((*batch, trunk.deter_dim), dtype=dtype, device=device),
        }
        if self.plan_stream != "none":
            specs[keys.latent] = Unbounded((*batch, world_model.ban.code_dim), dtype=dtype, device=device)
            specs[keys.latent_index] = Categorical(
                world_model.ban.num_codes, shape=batch, dtype=torch.int64, device=device
            )
            specs[keys.plan_state] = specs[keys.state].clone()
            specs[keys.plan_belief] = specs[keys.belief].clone()
        if action_spec is None:
            action_spec = Bounded(-1.0, 1.0, (trunk.action_dim,), dtype=dtype, device=device)
        if action_spec.shape[-1:] != (trunk.action_dim,):
            raise ValueError(
                f"VeoRLImaginedEnv: action_spec has shape {tuple(action_spec.shape)}, but the trunk RSSM takes actions "
                f"of size {trunk.action_dim}; pass a spec of shape ({trunk.action_dim},) (one-hot for discrete)."
            )
        self.observation_spec = Composite(specs, shape=batch, device=device)
        self.state_spec = Composite({k: s.clone() for k, s in specs.items()}, shape=batch, device=device)
        self.action_spec = action_spec.to(device).expand(*batch, *action_spec.shape)
        self.reward_spec = Unbounded((*batch, 1), dtype=dtype, device=device)

    def _start(self, tensordict: TensorDictBase, key, size: int) -> torch.Tensor:
        if key not in tensordict.keys(include_nested=True):
            raise KeyError(
                f"VeoRLImaginedEnv.reset: the start TensorDict has no {key!r} entry (keys: "
                f"{sorted(map(str, tensordict.keys()))}). VeoRL's start_states writes 'stoch'/'deter': rename them "
                "with td.rename_key_('stoch', 'state').rename_key_('deter', 'belief') (the names the stock "
                "DreamerActorLoss reads), or build the env with keys=PriorKeys(state='stoch', belief='deter')."
            )
        value = tensordict.get(key)
        if value.shape[-1] != size or value.shape[:-1] != tensordict.batch_size:
            raise ValueError(
                f"VeoRLImaginedEnv.reset: {key!r} has shape {tuple(value.shape)}; expected "
                f"[*{list(tensordict.batch_size)}, {size}] (the TensorDict's batch size, then the RSSM's size)."
            )
        return value.to(device=self.device, dtype=self.model_dtype)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDict:
        keys = self.keys
        if tensordict is None:
            batch = self.batch_size
            stoch, deter = self.initial_state(tuple(batch), device=self.device, dtype=self.model_dtype)
        else:
            batch = tensordict.batch_size
            stoch = self._start(tensordict, keys.state, self.prior_shape[0])
            deter = self._start(tensordict, keys.belief, self.belief_shape[0])
        out = TensorDict({keys.state: stoch, keys.belief: deter}, batch_size=batch, device=self.device)
        if self.latent_module is None:
            return out
        carried = tensordict is not None and keys.plan_state in tensordict.keys(include_nested=True)
        if self.plan_stream == "persistent" and carried:
            out.set(keys.plan_state, self._start(tensordict, keys.plan_state, self.prior_shape[0]))
            out.set(keys.plan_belief, self._start(tensordict, keys.plan_belief, self.belief_shape[0]))
        else:  # s_bar_0 = s_0 (rerooted: the plan state is an output only)
            out.set(keys.plan_state, stoch)
            out.set(keys.plan_belief, deter)
        return self.latent_module(out)
