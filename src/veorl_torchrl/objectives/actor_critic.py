"""Stage-3 losses: the latent-conditioned actor and critic trained in two-stream imagination (paper Sec. 3.3).

``ImaginationActorLoss`` rolls :class:`~veorl_torchrl.modules.imagination.TwoStreamImagination` from detached
trunk posteriors, forms the rewards ``r_t = r_hat(s_{t+1}) + omega * r_bar_{t+1}`` with the intrinsic reward
``r_bar = -|| feature(s) - feature(s_bar) ||_2`` pulling trunk rollouts towards the plan net's predictions, the
lambda-returns ``V_lambda`` from the slow critic, and the actor loss

    ``L_actor = -mean_t w_t [ (1 - rho) V_t + rho ln pi(a_t) sg(V_t - v(s_t)) + eta H[pi(. | s_t)] ]``

with cumulative discount weights ``w_t``. ``rho = 0`` (continuous control) backpropagates through the dynamics;
``rho = 1`` (discrete) is REINFORCE with the online critic as baseline. The world model's parameters are frozen
for the duration of the loss (its activations still carry gradients). ``ImaginationValueLoss`` regresses the
critic onto ``sg(V_t)``: ``1/2 mean_t w_t (v(s_t) - V_t)^2``. The actor loss returns the detached imagined
trajectory under ``"imagination"`` so that the value loss reuses it.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from veorl_torchrl.data import keys
from veorl_torchrl.modules.actor_critic import LatentCritic, SlowCopy
from veorl_torchrl.modules.imagination import TwoStreamImagination
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.functional import lambda_return
from veorl_torchrl.objectives.keyed_loss import KeyedLoss

__all__ = ["ImaginationActorLoss", "ImaginationValueLoss", "OMEGA_DEFAULTS", "frozen", "start_states"]

# The paper's intrinsic-reward weights per benchmark (the reference code has no omega: weight 1).
OMEGA_DEFAULTS = {"metaworld": 0.05, "carla": 0.1, "highway": 0.1, "minedojo": 1e-5, "crafter": 1e-5}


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


@torch.no_grad()
def start_states(world_model: VeoRLWorldModel, target: TensorDictBase) -> TensorDict:
    """Detached trunk posteriors of a target batch ``[B, T]`` (pixels, action, is_init), flattened to ``[B * T]``."""
    embed = world_model.encoder(target[keys.PIXELS])
    post = world_model.trunk.observe(embed, target[keys.ACTION].to(embed.dtype), target.get(keys.IS_INIT, None))
    return TensorDict(
        stoch=post["stoch"].reshape(-1, post["stoch"].shape[-1]),
        deter=post["deter"].reshape(-1, post["deter"].shape[-1]),
        batch_size=[post.numel()],
    )


class ImaginationActorLoss(KeyedLoss):
    """The actor loss of VeoRL's behaviour learning (and the lambda-return targets the critic regresses on).

    Args:
        imagination: the two-stream rollout (holds the world model and the actor).
        critic: the online critic (REINFORCE baseline).
        slow_critic: its slow copy (:class:`~veorl_torchrl.modules.actor_critic.SlowCopy`): targets and bootstrap.
        omega: intrinsic-reward weight (paper: 0.05 Meta-World, 0.1 CARLA, 1e-5 MineDojo; 0 turns it off).
        gamma, lmbda: discount (0.99) and lambda (0.95).
        rho: 0 dynamics backpropagation (continuous), 1 REINFORCE (discrete), or a mix.
        entropy_coef: ``eta`` (1e-4; the reference code's MineDojo setting is 3e-4).
        use_discount_head: multiply ``gamma`` by the world model's predicted continuation (MineDojo setting).
        reward_alignment: ``"next"`` (default: the reward of ``s_t -> s_{t+1}`` is ``r_hat(s_{t+1})``, the DreamerV2
            data layout the reward head is trained on) or ``"current"`` (the reference code: ``r_hat(s_t)`` for
            ``t = 0 .. H-1``, so the start state's reward counts and the last state's does not).
        reverse_lambda_bug: reproduce the reference code's time-reversed lambda-returns (off; a bug, see README).
        value_stop_grad: detach the imagined states before the slow critic values them (the reference code's
            ``behavior_stop_grad`` also covers the critic input), so the dynamics gradient reaches the actor only
            through the rewards. Off (the paper's DreamerV2-style objective differentiates ``V_lambda`` whole).

    Keys: ``stoch`` and ``deter`` of the start states (``set_keys`` to read them elsewhere).
    """

    @dataclass
    class _AcceptedKeys:
        stoch: NestedKey = "stoch"
        deter: NestedKey = "deter"

    default_keys = _AcceptedKeys

    def __init__(
        self,
        imagination: TwoStreamImagination,
        critic: LatentCritic,
        slow_critic: SlowCopy,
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
    ) -> None:
        super().__init__()
        if not 0.0 <= rho <= 1.0:
            raise ValueError(f"ImaginationActorLoss: rho={rho}; expected a value in [0, 1].")
        if omega < 0:
            raise ValueError(f"ImaginationActorLoss: omega={omega}; expected >= 0 (0 turns the intrinsic reward off).")
        if reward_alignment not in ("next", "current"):
            raise ValueError(
                f"ImaginationActorLoss: reward_alignment={reward_alignment!r}; expected 'next' or 'current'."
            )
        if use_discount_head and imagination.world_model.discount_head is None:
            raise ValueError("ImaginationActorLoss: use_discount_head=True but the world model has no discount head.")
        self.imagination, self.critic, self.slow_critic = imagination, critic, slow_critic
        self.omega, self.gamma, self.lmbda, self.rho, self.entropy_coef = omega, gamma, lmbda, rho, entropy_coef
        self.use_discount_head, self.reward_alignment = use_discount_head, reward_alignment
        self.reverse_lambda_bug, self.value_stop_grad = reverse_lambda_bug, value_stop_grad

    @property
    def world_model(self) -> VeoRLWorldModel:
        return self.imagination.world_model

    def _rewards(self, traj: TensorDict) -> tuple[Tensor, Tensor, Tensor]:
        """``(reward [N, H], task reward [N, H], intrinsic reward [N, H])`` of the transitions."""
        intrinsic = -(traj["feature"] - traj["plan_feature"]).norm(dim=-1)
        intrinsic = torch.cat([torch.zeros_like(intrinsic[:, :1]), intrinsic[:, 1:]], 1)  # row 0: no prediction
        rows = slice(1, None) if self.reward_alignment == "next" else slice(None, -1)
        task, intrinsic = traj["reward"][:, rows], intrinsic[:, rows]
        reward = task + self.omega * intrinsic if self.omega else task
        return reward, task, intrinsic

    def _discounts(self, traj: TensorDict) -> Tensor:
        """``gamma_t`` after each of the states ``s_0 .. s_{H-1}``: ``[N, H]``."""
        features = traj["feature"][:, 1:]
        if self.use_discount_head:
            return self.gamma * torch.sigmoid(self.world_model.discount_head(features))
        return torch.full(features.shape[:-1], self.gamma, device=features.device, dtype=features.dtype)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        start = TensorDict(
            stoch=self._read(tensordict, "stoch").detach(),
            deter=self._read(tensordict, "deter").detach(),
            batch_size=[],
        )
        with frozen(self.world_model), frozen(self.critic):
            traj = self.imagination(start)
            reward, task, intrinsic = self._rewards(traj)
            discount = self._discounts(traj)
            value = self.slow_critic(traj["feature"], traj["latent"], detach_input=self.value_stop_grad)  # [N, H+1]
            targets = lambda_return(reward, value, discount, self.lmbda)  # [N, H]
            if self.reverse_lambda_bug:
                targets = targets.flip(-1)
            weights = torch.cumprod(torch.cat([torch.ones_like(discount[:, :1]), discount[:, :-1]], 1), 1).detach()
            actor = self.imagination.actor
            dist = actor(traj["feature"][:, :-1], traj["latent"][:, :-1])
            entropy = dist.entropy()
            objective = torch.zeros_like(targets)
            if self.rho < 1.0:
                objective = objective + (1.0 - self.rho) * targets
            log_prob = None
            if self.rho > 0.0:
                baseline = self.critic(traj["feature"][:, :-1], traj["latent"][:, :-1])
                log_prob = dist.log_prob(traj["action"][:, :-1].detach())
                objective = objective + self.rho * log_prob * (targets - baseline).detach()
            loss = -(weights * (objective + self.entropy_coef * entropy)).mean()
        imagination = TensorDict(
            feature=traj["feature"][:, :-1].detach(),
            latent=traj["latent"][:, :-1].detach(),
            latent_index=traj["latent_index"][:, :-1],
            action=traj["action"][:, :-1].detach(),
            target=targets.detach(),
            weight=weights,
            batch_size=[traj.shape[0], self.imagination.horizon],
        )
        out = {
            "loss_actor": loss,
            "imagination": imagination,
            "return_mean": targets.detach().mean(),
            "reward_task": task.detach().mean(),
            "reward_intrinsic": intrinsic.detach().mean(),
            "entropy": entropy.detach().mean(),
            "action_abs_max": traj["action"].detach().abs().max(),
        }
        if log_prob is not None:
            out["log_prob"] = log_prob.detach().mean()
        return TensorDict(out, batch_size=[])


class ImaginationValueLoss(KeyedLoss):
    """``1/2 mean_t w_t (v(s_t, a_bar_t) - sg V_t)^2`` on the trajectory :class:`ImaginationActorLoss` returned.

    Keys: ``("imagination", "feature" | "latent" | "target" | "weight")``.
    """

    @dataclass
    class _AcceptedKeys:
        feature: NestedKey = ("imagination", "feature")
        latent: NestedKey = ("imagination", "latent")
        target: NestedKey = ("imagination", "target")
        weight: NestedKey = ("imagination", "weight")

    default_keys = _AcceptedKeys

    def __init__(self, critic: LatentCritic) -> None:
        super().__init__()
        self.critic = critic

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        value = self.critic(self._read(tensordict, "feature"), self._read(tensordict, "latent"))
        target = self._read(tensordict, "target").detach()
        weight = self._read(tensordict, "weight").detach()
        loss = 0.5 * (weight * (value - target) ** 2).mean()
        return TensorDict({"loss_value": loss, "value_mean": value.detach().mean()}, batch_size=[])
