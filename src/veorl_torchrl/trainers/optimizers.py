"""The optimizer every VeoRL stage uses: Adam, fused into one kernel per step where torch has one for the device."""

from __future__ import annotations

from collections.abc import Iterable

import torch
from torch import nn

__all__ = ["FUSED_ADAM_DEVICES", "adam"]

FUSED_ADAM_DEVICES = frozenset({"cpu", "cuda", "mps", "xpu"})
"""Device types with a fused Adam kernel in torch (``torch.optim.Adam(fused=True)``)."""


def adam(params: Iterable[nn.Parameter], lr: float, eps: float = 1e-8) -> torch.optim.Adam:
    """``torch.optim.Adam(params, lr=lr, eps=eps)``, fused when every parameter is a floating-point tensor on a
    device in :data:`FUSED_ADAM_DEVICES` (else the default implementation).

    The fused step updates all parameters in one pass instead of about ten elementwise kernels per tensor: on the
    2-core CPU it takes a few ms where the default takes tens for VeoRL's actor and critic (their first layers read
    2048-wide latent behaviours). Same update rule; the results differ only by float rounding.
    """
    params = list(params)
    fused = bool(params) and all(p.is_floating_point() and p.device.type in FUSED_ADAM_DEVICES for p in params)
    return torch.optim.Adam(params, lr=lr, eps=eps, fused=fused or None)
