"""Two-stream imagination: the trunk net acts, the plan net says where the latent behaviour would lead.

From start states ``s_0`` (detached trunk posteriors of a target batch), for ``t = 0 .. H-1``:

1. ``a_bar_t = quantize(F_BC(feature(s_t)))`` (straight-through, from the BAN codebook);
2. the plan net predicts ``s_bar_{t+1} = Plan(x_t, a_bar_t)`` where ``x_t`` is the trunk state ``s_t``
   (``plan_stream="rerooted"``, the reference code: one plan step from the current trunk state, every step) or
   the plan net's own previous prediction ``s_bar_t`` with ``s_bar_0 = s_0`` (``"persistent"``, the other
   reading of the paper's equation: an open-loop plan-net rollout driven by the trunk's behaviours);
3. the actor samples ``a_t ~ pi(s_t, a_bar_t)`` (reparameterised / straight-through);
4. the trunk net steps ``s_{t+1} = Trunk(s_t, a_t)``.

The rollout keeps the graph through the world model's *activations*, so the actor gets gradients through the
dynamics, the reward head and the plan step; the world model's *parameters* must be frozen by the caller
(the loss modules do it) so that no world-model weight is trained here.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import Tensor

from veorl_torchrl.modules.actor_critic import LatentActor
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = ["TwoStreamImagination"]

PlanStream = Literal["rerooted", "persistent"]
OUT_KEYS = ("stoch", "deter", "feature", "plan_feature", "latent", "latent_index", "action", "reward")


class TwoStreamImagination(TensorDictModuleBase):
    """Roll the trunk net under the actor and the plan net under the latent behaviours, ``horizon`` steps.

    Args:
        world_model: the trained :class:`~veorl_torchrl.modules.world_model.VeoRLWorldModel`.
        actor: the :class:`~veorl_torchrl.modules.actor_critic.LatentActor`.
        horizon: imagination horizon ``H`` (15).
        plan_stream: ``"rerooted"`` (reference code) or ``"persistent"``.
        sample: sample the RSSM priors (True, as the reference code) or take their means.

    A ``TensorDictModuleBase``: ``forward(start)`` takes a TensorDict ``[N]`` with ``stoch`` and ``deter`` (any
    batch shape is flattened) and returns a TensorDict ``[N, H + 1]``:

    * ``stoch``, ``deter``, ``feature``: trunk states ``s_0 .. s_H``;
    * ``plan_feature``: ``feature(s_bar_t)`` for ``t >= 1``; row 0 holds ``feature(s_0)`` (no prediction);
    * ``latent`` (``[N, H + 1, code_dim]``), ``latent_index``: ``a_bar_t`` for every state;
    * ``action``: ``a_t`` taken at ``s_t`` (row ``H`` is zero: no action is taken at the last state);
    * ``reward``: ``r_hat(s_t)`` from the reward head (row 0 is not a reward of this rollout).
    """

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        actor: LatentActor,
        *,
        horizon: int = 15,
        plan_stream: PlanStream = "rerooted",
        sample: bool = True,
    ) -> None:
        super().__init__()
        if horizon < 1:
            raise ValueError(f"TwoStreamImagination: horizon={horizon}; expected >= 1.")
        if plan_stream not in ("rerooted", "persistent"):
            raise ValueError(f"TwoStreamImagination: plan_stream={plan_stream!r}; expected 'rerooted' or 'persistent'.")
        trunk, plan = world_model.trunk, world_model.plan
        if (trunk.stoch_size, trunk.deter_dim) != (plan.stoch_size, plan.deter_dim):
            raise ValueError(
                "TwoStreamImagination: the plan net is stepped from trunk states, so both RSSMs need the same "
                f"state sizes; got trunk (stoch {trunk.stoch_size}, deter {trunk.deter_dim}) and plan "
                f"(stoch {plan.stoch_size}, deter {plan.deter_dim})."
            )
        self.world_model, self.actor = world_model, actor
        self.horizon, self.plan_stream, self.sample = horizon, plan_stream, sample
        self.in_keys = ["stoch", "deter"]
        self.out_keys = list(OUT_KEYS)

    def latent_behavior(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """``a_bar = quantize(F_BC(features))``: ``(vector, index)``."""
        wm = self.world_model
        return wm.behavior_head.latent_behavior(features, wm.ban.codebook)

    def forward(self, start: TensorDictBase) -> TensorDict:
        wm = self.world_model
        stoch = start["stoch"].reshape(-1, start["stoch"].shape[-1])
        deter = start["deter"].reshape(-1, start["deter"].shape[-1])
        trunk_state = (stoch, deter)
        plan_state = trunk_state
        feature = wm.trunk.feature(trunk_state)
        stochs, deters, features, plan_features = [stoch], [deter], [feature], [feature]
        latents, indices, actions = [], [], []
        for _ in range(self.horizon):
            latent, index = self.latent_behavior(feature)
            source = trunk_state if self.plan_stream == "rerooted" else plan_state
            _, plan_state = wm.plan.prior_step(source, latent, sample=self.sample)
            action = self.actor(feature, latent).rsample()
            _, trunk_state = wm.trunk.prior_step(trunk_state, action.to(feature.dtype), sample=self.sample)
            feature = wm.trunk.feature(trunk_state)
            latents.append(latent)
            indices.append(index)
            actions.append(action.to(feature.dtype))
            stochs.append(trunk_state[0])
            deters.append(trunk_state[1])
            features.append(feature)
            plan_features.append(wm.plan.feature(plan_state))
        last_latent, last_index = self.latent_behavior(feature)
        latents.append(last_latent)
        indices.append(last_index)
        actions.append(torch.zeros_like(actions[-1]))
        feature_seq = torch.stack(features, 1)
        out = {
            "stoch": torch.stack(stochs, 1),
            "deter": torch.stack(deters, 1),
            "feature": feature_seq,
            "plan_feature": torch.stack(plan_features, 1),
            "latent": torch.stack(latents, 1),
            "latent_index": torch.stack(indices, 1),
            "action": torch.stack(actions, 1),
            "reward": wm.reward_head(feature_seq),
        }
        return TensorDict(out, batch_size=[stoch.shape[0], self.horizon + 1])
