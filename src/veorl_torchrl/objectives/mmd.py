"""MMD loss aligning source and target image embeddings (paper Section 3.1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from veorl_torchrl.data import keys
from veorl_torchrl.objectives.functional import mmd_kernel, mmd_linear, pooled_scale_normalize
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.loss_terms import scaled_terms

__all__ = ["MMDKind", "MMDLoss", "mmd"]

MMDKind = Literal["linear", "kernel", "linear_normalized", "kernel_normalized"]

_KINDS = ("linear", "kernel", "linear_normalized", "kernel_normalized")


def mmd(source: torch.Tensor, target: torch.Tensor, kind: str) -> torch.Tensor:
    """MMD of two domains' embeddings by ``kind``.

    ``"linear"`` (:func:`mmd_linear`, the paper's) and ``"kernel"`` (:func:`mmd_kernel`) on the raw embeddings;
    ``"linear_normalized"`` and ``"kernel_normalized"`` the same on the embeddings divided by their pooled spread
    (:func:`pooled_scale_normalize`, ours), which shrinking every embedding cannot satisfy.
    """
    base, _, normalized = kind.partition("_")
    if kind not in _KINDS:
        raise ValueError(f"mmd: kind={kind!r}; expected one of {sorted(_KINDS)}.")
    if normalized:
        source, target = pooled_scale_normalize(source, target)
    return mmd_linear(source, target) if base == "linear" else mmd_kernel(source, target)


class MMDLoss(KeyedLoss):
    """``weight * MMD(E(o_src), E(o_tar))`` on the image encoder's embeddings of both domains.

    Args:
        encoder: the image encoder to align.
        weight: loss weight (5.0, the reference code's; the paper gives none).
        kind: ``"linear"`` (the paper: squared distance of the mean embeddings), ``"kernel"`` (Gaussian
            kernel MMD^2), or either on scale-normalised embeddings (``"linear_normalized"``,
            ``"kernel_normalized"``; see :func:`mmd`).

    Reads ``source_pixels`` (``("source", "pixels")``) and ``target_pixels`` (``("target", "pixels")``), any
    ``[*, C, H, W]``. Returns ``loss_mmd`` and the unweighted ``mmd``.
    """

    @dataclass
    class _AcceptedKeys:
        source_pixels: NestedKey = (keys.SOURCE, keys.PIXELS)
        target_pixels: NestedKey = (keys.TARGET, keys.PIXELS)

    default_keys = _AcceptedKeys

    def __init__(self, encoder: nn.Module, *, weight: float = 5.0, kind: MMDKind = "linear"):
        if kind not in _KINDS:
            raise ValueError(f"MMDLoss: kind={kind!r}; expected one of {sorted(_KINDS)}.")
        super().__init__()
        self.encoder, self.weight, self.kind = encoder, weight, kind
        self.out_keys = self._declared_out_keys()

    def _declared_out_keys(self) -> list[str]:
        return ["loss_mmd", "mmd"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        source = self.encoder(self._read(tensordict, "source_pixels"))
        target = self.encoder(self._read(tensordict, "target_pixels"))
        value = mmd(source, target, self.kind)
        scaled = scaled_terms({"mmd": value}, {"mmd": self.weight}, owner=type(self).__name__)
        return TensorDict({**scaled, "mmd": value.detach()})
