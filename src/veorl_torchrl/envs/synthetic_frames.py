"""One frame at a time of the synthetic world, in numpy: the same pixels as ``testing.synthetic.render_frames``.

:func:`veorl_torchrl.testing.synthetic.render_frames` draws whole batches of sequences with torch. An env draws one
frame per step, and there a few dozen tiny torch calls per frame cost more than the drawing, and far more when
torch's intra-op thread pool competes for busy cores (measured: 1,200 frames/s with one torch thread, 64 with two
on a loaded 2-core machine). These functions do the same float32 arithmetic in numpy (background and goal drawn
once per episode by :func:`base_frame`, the anti-aliased object composited in a small patch by
:func:`draw_object`), and the dynamics step of ``testing.synthetic.rollout`` (:func:`move`); the tests check them
pixel for pixel against the torch originals.
"""

from __future__ import annotations

import math

import numpy as np

from veorl_torchrl.testing.synthetic import WorldStyle

__all__ = ["base_frame", "draw_object", "move"]


def _coverage(center: float, half: float, edges: np.ndarray) -> np.ndarray:
    """Fraction of each pixel ``[e, e + 1)`` covered by ``[center - half, center + half]`` (float32)."""
    c = np.float32(center)
    lo = np.maximum(c - np.float32(half), edges)
    hi = np.minimum(c + np.float32(half), edges + np.float32(1.0))
    return np.clip(hi - lo, np.float32(0.0), np.float32(1.0))


def _mask(center: np.ndarray, half: float, shape: str, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Anti-aliased coverage ``(len(ys), len(xs))`` of a shape centred at ``center`` ``(x, y)``."""
    x, y = np.float32(center[0]), np.float32(center[1])
    if shape == "square":
        return _coverage(y, half, ys)[:, None] * _coverage(x, half, xs)[None, :]
    if shape == "circle":
        dy2 = np.square(ys + np.float32(0.5) - y)
        dx2 = np.square(xs + np.float32(0.5) - x)
        dist = np.sqrt(dy2[:, None] + dx2[None, :])
        return np.clip(np.float32(half + 0.5) - dist, np.float32(0.0), np.float32(1.0))
    raise ValueError(f"WorldStyle.shape={shape!r}; expected 'square' or 'circle'.")


def _color(rgb: tuple[int, int, int]) -> np.ndarray:
    return np.asarray(rgb, dtype=np.float32)[:, None, None]


def base_frame(goal: np.ndarray, *, image_size: int, style: WorldStyle) -> np.ndarray:
    """The background with the goal marker, uint8 ``(3, S, S)``, for a goal centre ``(x, y)`` in pixels."""
    grid = np.arange(image_size, dtype=np.float32)
    goal_half = max(0.5 * style.goal_size * image_size, 1.0)
    mask = _mask(np.asarray(goal, np.float32), goal_half, "square", grid, grid)[None]
    background = _color(style.background)
    base = background + (_color(style.goal_color) - background) * mask
    return np.round(base).astype(np.uint8)


def draw_object(base: np.ndarray, position: np.ndarray, *, style: WorldStyle) -> np.ndarray:
    """A new frame: ``base`` (from :func:`base_frame`) with the object composited at ``position`` ``(x, y)``."""
    size = base.shape[-1]
    frame = base.copy()
    half = style.half_extent(size)
    extent = half + 0.5  # anti-aliased edges reach half a pixel beyond the shape
    patch = min(math.ceil(2.0 * extent) + 1, size)
    centre = np.asarray(position, dtype=np.float32)
    origin = np.clip(np.floor(centre - np.float32(extent)), 0, size - patch).astype(np.float32)
    offsets = np.arange(patch, dtype=np.float32)
    xs, ys = origin[0] + offsets, origin[1] + offsets
    mask = _mask(centre, half, style.shape, xs, ys)[None]
    rows, cols = int(origin[1]), int(origin[0])
    under = frame[:, rows : rows + patch, cols : cols + patch].astype(np.float32)
    over = under + (_color(style.object_color) - under) * mask
    frame[:, rows : rows + patch, cols : cols + patch] = np.round(over).astype(np.uint8)
    return frame


def move(position: np.ndarray, action: np.ndarray, *, image_size: int, style: WorldStyle) -> np.ndarray:
    """One step of ``rollout``: ``clip(p + speed * image_size * a, h, image_size - h)`` in float32."""
    half = style.half_extent(image_size)
    step = np.asarray(action, np.float32) * np.float32(style.speed * image_size)
    return np.clip(np.asarray(position, np.float32) + step, np.float32(half), np.float32(image_size - half))
