"""MuJoCo rendering helpers shared by the Meta-World and Franka Kitchen pixel envs.

* :func:`fast_render` turns off the costly offscreen passes (a big buffer, MSAA, shadow maps, reflections).
  Under a software OpenGL (llvmpipe through EGL) this makes a 64x64 frame about 15x cheaper and looks almost
  the same at that size. It edits the model's visual options, which MuJoCo reads when it creates the
  offscreen context, so it must run **before the first render**.
* Mesa's software rasterizer (llvmpipe) splits each frame over worker threads; for 64x64 frames the hand-offs
  cost more than they save, so ``LP_NUM_THREADS=0`` (render in the calling thread) is the default here:
  measured 148-161 against 88-124 steps/s on this package's 2-core CI machine, and it keeps a collection
  worker on one core. Set ``LP_NUM_THREADS`` yourself to override (Mesa reads it when the context is made).
* :class:`MaterialTint` recolours materials and plain-coloured geoms for appearance-shifted source videos,
  and can put the original colours back.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

from typing import TYPE_CHECKING  # noqa: E402

import numpy as np  # noqa: E402

if TYPE_CHECKING:
    import mujoco

__all__ = ["MaterialTint", "fast_render"]

# MuJoCo's compiled default geom colour: a geom with a material and this rgba is drawn in the material's colour.
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)


def fast_render(model: mujoco.MjModel, width: int, height: int) -> None:
    """Make offscreen rendering of ``model`` cheap: buffer = image size, no MSAA, no shadows, no reflections.

    Must be called before the first render: the offscreen buffer size and sample count are read when the
    OpenGL context is created (lazily, on the first ``render()``).

    Args:
        model: The ``mujoco.MjModel`` to edit in place.
        width: Image width in pixels (the offscreen buffer is shrunk to it).
        height: Image height in pixels.

    Raises:
        ValueError: If ``width`` or ``height`` is not a positive integer.
    """
    for name, value in (("width", width), ("height", height)):
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value <= 0:
            raise ValueError(f"fast_render: {name} must be a positive integer, got {value!r}")
    model.vis.global_.offwidth = int(width)
    model.vis.global_.offheight = int(height)
    model.vis.quality.offsamples = 0
    model.light_castshadow[:] = 0
    model.mat_reflectance[:] = 0


class MaterialTint:
    """Random recolouring of a MuJoCo model's materials and plain-coloured geoms, undoable.

    Each material (``model.mat_rgba``) and each geom whose own ``rgba`` is what gets drawn (no material, or a
    non-default ``rgba``, which MuJoCo lets override the material) is mixed towards its own random colour:
    ``rgb <- (1 - s * u) * rgb + s * u * c`` with ``c ~ U[0, 1]^3`` and ``u ~ U[0, 1]`` per item, where ``s`` is
    the tint strength. Material colours multiply their textures, so textured surfaces (table, floor) change
    colour too. Alpha is kept. Colours are read every frame, so a tint applies from the next render on.

    Args:
        model: The ``mujoco.MjModel`` to recolour in place; its current colours are the originals.
    """

    def __init__(self, model: mujoco.MjModel) -> None:
        self.model = model
        self._mat_rgba = np.array(model.mat_rgba, copy=True)
        geom_rgba = np.array(model.geom_rgba, copy=True)
        own_colour = (np.asarray(model.geom_matid) < 0) | np.any(geom_rgba != _DEFAULT_GEOM_RGBA, axis=1)
        self._geom_ids = np.flatnonzero(own_colour)
        self._geom_rgba = geom_rgba

    def apply(self, rng: np.random.Generator, strength: float) -> None:
        """Recolour the model from the originals with a fresh random tint.

        Args:
            rng: Source of the random colours.
            strength: Tint strength ``s`` in ``[0, 1]``: 0 keeps the original colours, 1 can replace them.

        Raises:
            ValueError: If ``strength`` is outside ``[0, 1]``.
        """
        if not 0.0 <= strength <= 1.0:
            raise ValueError(f"MaterialTint.apply: strength must be in [0, 1], got {strength!r}")
        self.model.mat_rgba[:, :3] = self._mix(self._mat_rgba[:, :3], rng, strength)
        ids = self._geom_ids
        self.model.geom_rgba[ids, :3] = self._mix(self._geom_rgba[ids, :3], rng, strength)

    def restore(self) -> None:
        """Put the original colours back."""
        self.model.mat_rgba[:] = self._mat_rgba
        self.model.geom_rgba[:] = self._geom_rgba

    @staticmethod
    def _mix(rgb: np.ndarray, rng: np.random.Generator, strength: float) -> np.ndarray:
        colour = rng.uniform(0.0, 1.0, size=rgb.shape)
        weight = strength * rng.uniform(0.0, 1.0, size=(rgb.shape[0], 1))
        return ((1.0 - weight) * rgb + weight * colour).astype(rgb.dtype)
