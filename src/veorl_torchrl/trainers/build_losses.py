"""The losses of a run, from ``cfg.algorithm`` and the built models: the BAN loss (stage 1), the world-model loss
(stage 2: the two-stream loss, or the trunk alone for the offline DreamerV2 baseline), the actor and value losses
(stage 3) and the slow critic (the actor loss's TorchRL target parameters and their updater)."""

from __future__ import annotations

import inspect
from dataclasses import dataclass

import torch
from omegaconf import DictConfig
from torchrl.objectives.utils import TargetNetUpdater

from veorl_torchrl.config import ConfigError
from veorl_torchrl.data import keys
from veorl_torchrl.envs.registry import paper_omega
from veorl_torchrl.modules import TwoStreamImagination
from veorl_torchrl.objectives import (
    BehaviorAbstractionLoss,
    ImaginationActorLoss,
    ImaginationValueLoss,
    PlanNetLoss,
    TrunkLoss,
    TwoStreamWorldModelLoss,
)
from veorl_torchrl.objectives.actor_critic import make_target_updater
from veorl_torchrl.trainers.build_models import ActionSpace, Models

__all__ = [
    "BASELINE",
    "Losses",
    "SlowCriticState",
    "build_losses",
    "check_loss_options",
    "entropy_default",
    "is_baseline",
    "omega_default",
]


BASELINE = "dreamerv2"
"""``algorithm.name`` of the offline DreamerV2 baseline (trunk net, actor and critic only)."""


def is_baseline(cfg: DictConfig) -> bool:
    """The offline DreamerV2 baseline (trunk net, actor and critic only)."""
    return cfg.algorithm.name == BASELINE


def omega_default(cfg: DictConfig) -> float:
    """``algorithm.behavior.omega``, or the paper's value for ``env.benchmark`` when it is null."""
    omega = cfg.algorithm.behavior.omega
    return paper_omega(cfg.env.benchmark) if omega is None else float(omega)


def entropy_default(cfg: DictConfig) -> float:
    return float(cfg.algorithm.behavior.entropy_coef)


def check_loss_options(cfg: DictConfig) -> None:
    """Refuse keys of ``algorithm.world_model.trunk`` / ``.plan`` that the loss modules do not take."""
    for name, cls in (("trunk", TrunkLoss), ("plan", PlanNetLoss)):
        accepted = [k for k, p in inspect.signature(cls).parameters.items() if p.kind is p.KEYWORD_ONLY]
        unknown = sorted(set(cfg.algorithm.world_model[name]) - set(accepted) - {"use_source"})
        if unknown:
            raise ConfigError(
                f"algorithm.world_model.{name} has {unknown}, which {cls.__name__} does not take; "
                f"it accepts {accepted}."
            )


class SlowCriticState:
    """The slow critic's part of a checkpoint (``Run.modules()["slow"]``): the actor loss's TorchRL target
    parameters (``target_critic_params.<name>``) and its updater's progress (``updater.counter`` of
    ``HardUpdate``, ``updater.initialized``), as a flat dict of tensors through ``state_dict`` /
    ``load_state_dict`` (the trainer's ``register_module`` contract), so a run resumed mid-stage copies at the
    same updates as one that ran straight through."""

    PARAMS, UPDATER = "target_critic_params.", "updater."

    def __init__(self, loss: ImaginationActorLoss, updater: TargetNetUpdater) -> None:
        self.loss, self.updater = loss, updater

    def state_dict(self) -> dict[str, torch.Tensor]:
        params = self.loss.target_critic_params.flatten_keys(".")
        state = {self.PARAMS + name: value.detach() for name, value in params.items()}
        state.update({self.UPDATER + k: torch.as_tensor(v) for k, v in self.updater.state_dict().items()})
        return state

    @torch.no_grad()
    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        saved = {k[len(self.PARAMS) :]: v for k, v in state.items() if k.startswith(self.PARAMS)}
        if not saved:
            raise KeyError(
                f"the checkpoint's slow critic holds {sorted(state)[:4]}..., no target_critic_params: it was written "
                "by the SlowCopy of an older version, which this version does not resume; start a new run_dir."
            )
        params = self.loss.target_critic_params
        own = set(params.flatten_keys(".").keys())
        if set(saved) != own:
            raise KeyError(
                f"the checkpoint's slow critic has {sorted(set(saved) - own)} that this critic lacks and lacks "
                f"{sorted(own - set(saved))}; build the critic with the checkpoint's model.units, model.critic_layers "
                "and algorithm.behavior.use_latent."
            )
        for name, value in saved.items():
            params.get(tuple(name.split("."))).copy_(value)
        progress = {k[len(self.UPDATER) :]: v.item() for k, v in state.items() if k.startswith(self.UPDATER)}
        self.updater.load_state_dict(progress)


@dataclass
class Losses:
    """The losses of the three stages and the slow critic (``slow_critic.updater`` steps after each policy
    update)."""

    ban: BehaviorAbstractionLoss
    world_model: TwoStreamWorldModelLoss | TrunkLoss
    actor: ImaginationActorLoss
    value: ImaginationValueLoss
    slow_critic: SlowCriticState


def build_losses(
    algorithm: DictConfig,
    models: Models,
    space: ActionSpace,
    *,
    omega: float,
    batch_length: int,
    window_length: int | None,
    device: torch.device | str = "cpu",
) -> Losses:
    """The losses of ``cfg.algorithm`` on ``models``.

    Args:
        algorithm: ``cfg.algorithm`` (``name``, ``ban``, ``world_model``, ``behavior``).
        space: the actions (``behavior.rho`` null: 1 for discrete actions, 0 for a box).
        omega: the intrinsic reward's weight (:func:`omega_default` of the run's config).
        batch_length: ``cfg.data.batch_length``, the plan net's ``target_max_length`` unless
            ``algorithm.world_model.plan`` sets it.
        window_length: ``cfg.data.window_length``; null: the plan net refines the shortcut sequences from the
            target batch itself (no ``target_window`` member).
        device: where the actor loss's return scale lives (with the models).
    """
    world_model, actor, critic = models.world_model, models.actor, models.critic
    behavior = algorithm.behavior
    ban = algorithm.ban
    ban_loss = BehaviorAbstractionLoss(
        world_model,
        alpha=ban.alpha,
        beta=ban.beta,
        vq_distance=ban.vq_distance,
        mmd_weight=ban.mmd_weight,
        mmd_kind=ban.mmd_kind,
        mmd_on=ban.mmd_on,
        behavior_cloning=ban.behavior_cloning,
        prior_image_weight=ban.prior_image_weight,
        free_nats=ban.free_nats,
        kl_balance=ban.kl_balance,
    )
    wml = algorithm.world_model
    plan_kwargs = dict(wml.plan)
    plan_kwargs.setdefault("target_max_length", batch_length)
    wm_loss = TwoStreamWorldModelLoss(
        world_model,
        mmd_weight=wml.mmd_weight,
        mmd_kind=wml.mmd_kind,
        mmd_form=wml.mmd_form,
        use_source=wml.use_source,
        trunk_kwargs=dict(wml.trunk),
        plan_kwargs=plan_kwargs,
    )
    if window_length is None:  # refine the shortcut sequences from the batch sequences themselves
        wm_loss.set_keys(
            target_pixels=(keys.TARGET, keys.PIXELS),
            target_is_init=(keys.TARGET, keys.IS_INIT),
            target_labels=(keys.TARGET, keys.BAN_LABEL),
        )
    if algorithm.name == BASELINE:  # offline DreamerV2: the trunk net alone
        wm_loss = TrunkLoss(world_model, **dict(wml.trunk))
    imagination = TwoStreamImagination(
        world_model,
        actor,
        horizon=behavior.horizon,
        plan_stream=behavior.plan_stream,
        intrinsic_states=behavior.intrinsic_states,
        pessimism=behavior.pessimism,
        fused=behavior.fused,
    )
    rho = behavior.rho if behavior.rho is not None else (1.0 if space.discrete else 0.0)
    actor_loss = ImaginationActorLoss(
        imagination,
        critic,
        omega=omega,
        gamma=behavior.gamma,
        lmbda=behavior.lmbda,
        rho=rho,
        entropy_coef=float(behavior.entropy_coef),
        use_discount_head=behavior.use_discount_head,
        reward_alignment=behavior.reward_alignment,
        reverse_lambda_bug=behavior.reverse_lambda_bug,
        value_stop_grad=behavior.value_stop_grad,
        return_norm=behavior.return_norm,
        entropy_scale=behavior.entropy_scale,
        intrinsic_norm=behavior.intrinsic_norm,
    )
    if actor_loss.return_scale is not None:  # the return scale's buffers, with the models
        actor_loss.return_scale.to(torch.device(device))
    value_loss = ImaginationValueLoss(critic)
    # the slow critic: the loss's target params, copied from the critic now (update 0) and then by TorchRL's updater
    # after each policy update (a trainer-wide post_steps hook would count the BAN and world-model updates too)
    updater = make_target_updater(
        actor_loss, behavior.target_update, interval=behavior.slow_interval, tau=behavior.target_tau
    )
    return Losses(ban_loss, wm_loss, actor_loss, value_loss, SlowCriticState(actor_loss, updater))
