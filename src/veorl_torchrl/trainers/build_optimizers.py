"""The optimizers of a run, from ``cfg.optim``: one Adam per group of weights, named as the stages' loss steps
name them (``"model"``: the world model, ``"actor"``, ``"value"``: the critic)."""

from __future__ import annotations

import torch
from omegaconf import DictConfig

from veorl_torchrl.trainers.build_models import Models
from veorl_torchrl.trainers.optimizers import adam

__all__ = ["LEARNING_RATES", "build_optimizers", "resume_learning_rates"]

LEARNING_RATES = {"model_lr": "model", "actor_lr": "actor", "value_lr": "value"}
"""``optim.<key>`` -> the optimizer it sets (a resume may change these; see :func:`resume_learning_rates`)."""


def build_optimizers(optim: DictConfig, models: Models) -> dict[str, torch.optim.Optimizer]:
    """``{"model", "actor", "value"}`` Adam optimizers: ``optim.model_lr`` / ``model_eps`` on the world model,
    ``actor_lr`` / ``value_lr`` with ``eps`` on the actor and the critic."""
    return {
        "model": adam(models.world_model.parameters(), optim.model_lr, optim.model_eps),
        "actor": adam(models.actor.parameters(), optim.actor_lr, optim.eps),
        "value": adam(models.critic.parameters(), optim.value_lr, optim.eps),
    }


def resume_learning_rates(
    optimizers: dict[str, torch.optim.Optimizer], saved: dict, optim: DictConfig, *, update: int
) -> list[str]:
    """After a resume, set the learning rates that ``optim`` changed against the checkpoint's ``saved``
    ``optim`` section (the loaded optimizer states carry the old ones); returns a note per change.

    Rates that did not change are left as loaded, so an LR schedule's state survives the resume.
    """
    notes = []
    for key, name in LEARNING_RATES.items():
        old, new = saved.get(key), optim[key]
        if old == new or name not in optimizers:
            continue
        for group in optimizers[name].param_groups:
            group["lr"] = new
            if "initial_lr" in group:  # a torch LR scheduler's base
                group["initial_lr"] = new
        notes.append(f"optim.{key} changed on resume at update {update}: {old} -> {new}")
    return notes
