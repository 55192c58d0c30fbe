"""A pixel-resizing TorchRL transform that needs no torchvision.

TorchRL's :class:`torchrl.envs.transforms.Resize` calls ``torchvision.transforms.functional.resize`` and refuses
to build without torchvision. Where torchvision is not installed (or, as with some CPU builds of torch, cannot be
installed beside it), :class:`InterpolateResize` takes its place in a ``Compose(ToTensorImage(), ...)`` chain: the
same constructor (``w``, ``h``, ``interpolation``, ``in_keys``, ``out_keys``), the same observation-spec update,
the same resets, computed with ``torch.nn.functional.interpolate`` (``antialias=True`` for the bilinear and
bicubic modes, as TorchRL's Resize asks torchvision for).

Frames are ``[..., C, H, W]`` (what ``ToTensorImage`` gives). Float frames stay float; ``uint8`` frames are
resized in float32 and rounded back to ``uint8``. Every mode but ``bicubic`` weighs input pixels with non-negative
weights, so its output is clamped to the input's range (float rounding gave 1 + 2e-7 from frames in [0, 1], which
a model taking ``pixel_range="unit"`` would refuse); ``bicubic`` can overshoot, as in torchvision.
"""

from __future__ import annotations

from collections.abc import Sequence
from copy import copy

import torch
import torch.nn.functional as F
from tensordict import NestedKey, TensorDictBase
from torchrl.data.tensor_specs import Composite, ContinuousBox, TensorSpec
from torchrl.envs.transforms import ObservationTransform

__all__ = ["InterpolateResize"]

_MODES = ("nearest", "bilinear", "bicubic", "area", "nearest-exact")
_ANTIALIASED = ("bilinear", "bicubic")


class InterpolateResize(ObservationTransform):
    """Resize pixel observations ``[..., C, H, W]`` to ``h x w`` with ``torch.nn.functional.interpolate``.

    Args:
        w: width of the result.
        h: height of the result (default ``w``).
        interpolation: one of ``nearest``, ``bilinear`` (default), ``bicubic``, ``area``, ``nearest-exact``.
        in_keys: the image entries (default ``["pixels"]``).
        out_keys: where the resized images go (default ``in_keys``).

    Example:
        >>> from torchrl.envs import GymEnv, TransformedEnv, Compose, ToTensorImage
        >>> pixels = GymEnv("Pendulum-v1", from_pixels=True)
        >>> env = TransformedEnv(pixels, Compose(ToTensorImage(), InterpolateResize(64)))
    """

    def __init__(
        self,
        w: int,
        h: int | None = None,
        interpolation: str = "bilinear",
        in_keys: Sequence[NestedKey] | None = None,
        out_keys: Sequence[NestedKey] | None = None,
    ) -> None:
        if isinstance(w, list | tuple):
            w, h = w
        h = w if h is None else h
        if int(w) < 1 or int(h) < 1:
            raise ValueError(f"InterpolateResize: w={w}, h={h}; both must be >= 1 pixels.")
        if interpolation not in _MODES:
            raise ValueError(f"InterpolateResize: interpolation={interpolation!r}; expected one of {list(_MODES)}.")
        in_keys = ["pixels"] if in_keys is None else in_keys
        super().__init__(in_keys=in_keys, out_keys=copy(in_keys) if out_keys is None else out_keys)
        self.w, self.h, self.interpolation = int(w), int(h), interpolation

    def _apply_transform(self, observation: torch.Tensor) -> torch.Tensor:
        if observation.ndim < 3:
            raise ValueError(
                f"InterpolateResize: an observation of shape {tuple(observation.shape)}; expected [..., C, H, W] "
                "frames (put ToTensorImage() before it to turn [H, W, C] frames into [C, H, W])."
            )
        if observation.shape[-2:] == (self.h, self.w):
            return observation
        batch, frames = observation.shape[:-3], observation.reshape(-1, *observation.shape[-3:])
        as_uint8 = frames.dtype == torch.uint8
        work = frames.float() if as_uint8 or not frames.is_floating_point() else frames
        kwargs = {"antialias": True, "align_corners": False} if self.interpolation in _ANTIALIASED else {}
        out = F.interpolate(work, size=(self.h, self.w), mode=self.interpolation, **kwargs)
        if self.interpolation != "bicubic":  # convex weights: keep float rounding from leaving the input's range
            out = out.clamp(work.min(), work.max())
        if as_uint8:
            out = out.round().clamp(0, 255).to(torch.uint8)
        return out.reshape(*batch, *out.shape[-3:])

    def transform_observation_spec(self, observation_spec: TensorSpec) -> TensorSpec:
        if not isinstance(observation_spec, Composite):
            return self._resized_spec(observation_spec)
        for in_key, out_key in zip(self.in_keys, self.out_keys, strict=True):
            if in_key in observation_spec.keys(True, True):
                observation_spec[out_key] = self._resized_spec(observation_spec[in_key].clone())
        return observation_spec

    def _resized_spec(self, spec: TensorSpec) -> TensorSpec:
        space = spec.space
        if isinstance(space, ContinuousBox):
            space.low = self._apply_transform(space.low)
            space.high = self._apply_transform(space.high)
            spec.shape = space.low.shape
        else:
            spec.shape = torch.Size([*spec.shape[:-2], self.h, self.w])
        return spec

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def __repr__(self) -> str:
        name, mode = type(self).__name__, self.interpolation
        return f"{name}(w={self.w}, h={self.h}, interpolation={mode!r}, keys={self.in_keys})"
