"""The optimizers of a run, from ``cfg.optim``: one Adam per group of weights, named as the stages' loss steps
name them (``"model"``: the world model, ``"actor"``, ``"value"``: the critic)."""

from __future__ import annotations

import torch
from omegaconf import DictConfig

from veorl_torchrl.trainers.build_models import Models
from veorl_torchrl.trainers.optimizers import adam

__all__ = ["build_optimizers"]


def build_optimizers(optim: DictConfig, models: Models) -> dict[str, torch.optim.Optimizer]:
    """``{"model", "actor", "value"}`` Adam optimizers: ``optim.model_lr`` / ``model_eps`` on the world model,
    ``actor_lr`` / ``value_lr`` with ``eps`` on the actor and the critic."""
    return {
        "model": adam(models.world_model.parameters(), optim.model_lr, optim.model_eps),
        "actor": adam(models.actor.parameters(), optim.actor_lr, optim.eps),
        "value": adam(models.critic.parameters(), optim.value_lr, optim.eps),
    }
