"""MMD loss aligning source and target image embeddings (paper Section 3.1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from veorl_torchrl.data import keys
from veorl_torchrl.objectives.functional import mmd_kernel, mmd_linear
from veorl_torchrl.objectives.keyed_loss import KeyedLoss

__all__ = ["MMDLoss", "mmd"]

_KINDS = ("linear", "kernel")


def mmd(source: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """Dispatch to :func:`mmd_linear` (``kind="linear"``) or :func:`mmd_kernel` (``kind="kernel"``)."""
    if kind == "linear":
        return mmd_linear(source, target)
    if kind == "kernel":
        return mmd_kernel(source, target)
    raise ValueError(f"mmd: kind={kind!r}; expected one of {sorted(_KINDS)}.")


class MMDLoss(KeyedLoss):
    """``weight * MMD(E(o_src), E(o_tar))`` on the image encoder's embeddings of both domains.

    Args:
        encoder: the image encoder to align.
        weight: loss weight (5.0, the reference code's; the paper gives none).
        kind: ``"linear"`` (the paper: squared distance of the mean embeddings) or ``"kernel"`` (Gaussian
            kernel MMD^2).

    Reads ``source_pixels`` (``("source", "pixels")``) and ``target_pixels`` (``("target", "pixels")``), any
    ``[*, C, H, W]``. Returns ``loss_mmd`` and the unweighted ``mmd``.
    """

    @dataclass
    class _AcceptedKeys:
        source_pixels: NestedKey = (keys.SOURCE, keys.PIXELS)
        target_pixels: NestedKey = (keys.TARGET, keys.PIXELS)

    default_keys = _AcceptedKeys

    def __init__(self, encoder: nn.Module, *, weight: float = 5.0, kind: Literal["linear", "kernel"] = "linear"):
        if kind not in _KINDS:
            raise ValueError(f"MMDLoss: kind={kind!r}; expected one of {sorted(_KINDS)}.")
        super().__init__()
        self.encoder, self.weight, self.kind = encoder, weight, kind

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        source = self.encoder(self._read(tensordict, "source_pixels"))
        target = self.encoder(self._read(tensordict, "target_pixels"))
        value = mmd(source, target, self.kind)
        return TensorDict(loss_mmd=self.weight * value, mmd=value.detach())
