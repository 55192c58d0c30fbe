"""Tiny model sizes for tests and smoke runs: fast on a CPU, every code path of the paper-size models."""

from __future__ import annotations

from typing import Any

from veorl_torchrl.modules.world_model import VeoRLWorldModel, make_world_model

__all__ = ["TINY_WORLD_MODEL", "tiny_world_model"]

TINY_WORLD_MODEL: dict[str, Any] = dict(
    image_size=32, cnn_depth=4, deter_dim=16, hidden_dim=16, stoch_dim=4, num_codes=5, units=16
)
"""``make_world_model`` arguments of a world model with a 32 px encoder, 16-unit RSSMs and K = 5 codes."""


def tiny_world_model(action_dim: int, **overrides: Any) -> VeoRLWorldModel:
    """``make_world_model(action_dim, **TINY_WORLD_MODEL)`` with ``overrides`` applied."""
    return make_world_model(action_dim=action_dim, **{**TINY_WORLD_MODEL, **overrides})
