"""Mixed precision of the update (``optim.precision``): ``fp32`` (nothing), ``bf16`` (each loss step's forward
under ``torch.autocast`` in bfloat16) or ``fp16`` (autocast in float16 and a ``torch.amp.GradScaler``).

The trainer's loss step is ``autocast() -> loss``, ``backward(loss)``, (the ranks' gradient average),
``unscale(optimizer)``, the clip and the guard on the true gradients, ``step(optimizer)``. With fp16 a step whose
scaled gradients overflow is skipped by the scaler, which lowers its scale (``overflowed(optimizer)`` tells the
guard not to judge that norm); its scale is checkpointed with the trainer's TorchRL state. The losses compute their
likelihoods and KLs in float32 whatever the autocast dtype (``objectives/functional.py`` casts).
"""

from __future__ import annotations

import contextlib

import torch

__all__ = ["PRECISIONS", "MixedPrecision"]

PRECISIONS = ("fp32", "bf16", "fp16")


class MixedPrecision:
    """The autocast context, backward, unscale and step of one precision on ``device``."""

    def __init__(self, precision: str = "fp32", device: torch.device | str = "cpu") -> None:
        if precision not in PRECISIONS:
            raise ValueError(f"optim.precision={precision!r}; choose one of {', '.join(PRECISIONS)}.")
        self.precision, self.device = precision, torch.device(device)
        dtype = {"bf16": torch.bfloat16, "fp16": torch.float16}.get(precision)
        self.dtype = dtype
        self.scaler = torch.amp.GradScaler(self.device.type) if precision == "fp16" else None

    def autocast(self):
        if self.dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(self.device.type, dtype=self.dtype)

    def backward(self, loss: torch.Tensor) -> None:
        (self.scaler.scale(loss) if self.scaler is not None else loss).backward()

    def unscale(self, optimizer: torch.optim.Optimizer) -> None:
        if self.scaler is not None:
            self.scaler.unscale_(optimizer)

    def overflowed(self, optimizer: torch.optim.Optimizer) -> bool:
        """fp16: some (unscaled) gradient of ``optimizer`` is not finite, so the scaler skips this step; never with
        fp32 / bf16 (one host sync)."""
        if self.scaler is None:
            return False
        grads = [p.grad for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
        return bool(grads) and not bool(torch.stack([g.isfinite().all() for g in grads]).all())

    def step(self, optimizer: torch.optim.Optimizer) -> None:
        if self.scaler is None:
            optimizer.step()
            return
        self.scaler.step(optimizer)
        self.scaler.update()

    def state_dict(self) -> dict:
        return self.scaler.state_dict() if self.scaler is not None else {}

    def load_state_dict(self, state: dict) -> None:
        if self.scaler is not None and state:
            self.scaler.load_state_dict(state)
