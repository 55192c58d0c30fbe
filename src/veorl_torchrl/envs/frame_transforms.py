"""Colour transforms of ``uint8 (3, H, W)`` frames for source-clip "looks" (night, dusk, hue shifts).

Each has the ``frame_transform`` signature of :class:`~veorl_torchrl.envs.behavior.SourceScene`:
``(frame, rng) -> frame``; randomness (sensor noise) comes from ``rng`` so clips are reproducible.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["dusk", "hue_rotation", "night"]


def hue_rotation(frame: np.ndarray, rng: np.random.Generator, *, degrees: float = 120.0) -> np.ndarray:
    """Rotate the hue of a ``uint8 (3, H, W)`` frame by ``degrees`` around the grey axis (``rng`` is unused)."""
    angle = np.deg2rad(degrees)
    cos, sin = np.cos(angle), np.sin(angle)
    third, root = 1.0 / 3.0, np.sqrt(1.0 / 3.0)
    matrix = np.array(
        [
            [cos + (1 - cos) * third, third * (1 - cos) - root * sin, third * (1 - cos) + root * sin],
            [third * (1 - cos) + root * sin, cos + third * (1 - cos), third * (1 - cos) - root * sin],
            [third * (1 - cos) - root * sin, third * (1 - cos) + root * sin, cos + third * (1 - cos)],
        ]
    )
    out = np.einsum("ij,jhw->ihw", matrix, frame.astype(np.float32))
    return np.clip(out, 0, 255).astype(np.uint8)


def night(
    frame: np.ndarray,
    rng: np.random.Generator,
    *,
    gamma: float = 2.0,
    brightness: float = 0.6,
    tint: Sequence[float] = (0.8, 0.9, 1.25),
    noise_std: float = 6.0,
) -> np.ndarray:
    """A "night" look for a ``uint8 (3, H, W)`` frame: gamma darkening, a blue tint and sensor noise from ``rng``."""
    x = (frame.astype(np.float32) / 255.0) ** gamma * brightness
    x = x * np.asarray(tint, dtype=np.float32)[:, None, None] * 255.0
    x = x + rng.normal(0.0, noise_std, size=x.shape).astype(np.float32)
    return np.clip(x, 0, 255).astype(np.uint8)


def dusk(
    frame: np.ndarray,
    rng: np.random.Generator,
    *,
    degrees: float = 150.0,
    tint: Sequence[float] = (1.15, 0.9, 0.65),
    gamma: float = 1.2,
) -> np.ndarray:
    """Hue rotation plus a warm colour cast and gamma: unlike a pure hue rotation it also recolours the grey road."""
    x = hue_rotation(frame, rng, degrees=degrees).astype(np.float32) / 255.0
    x = np.clip(x * np.asarray(tint, dtype=np.float32)[:, None, None], 0.0, 1.0) ** gamma
    return np.clip(x * 255.0, 0, 255).astype(np.uint8)
