"""DreamerV3's return scale for stage 3: the batch's P95 - P5 spread of the lambda-returns and its moving average
(``algorithm.behavior.return_norm=percentile`` / ``entropy_scale=return_scale``)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from veorl_torchrl.sharding import gather_rows

__all__ = ["ReturnScale", "percentile_spread"]


def percentile_spread(returns: Tensor, low: float = 0.05, high: float = 0.95) -> Tensor:
    """``Per(R, 95) - Per(R, 5)`` of all the (detached) entries of ``returns``, in float32: a 0-d tensor.

    Linear interpolation between order statistics (numpy's default ``percentile``), from one sort, so without
    ``torch.quantile``'s 16M-element limit. In a sharded update (several ranks, :mod:`veorl_torchrl.sharding`) the
    percentiles are those of every rank's returns (gathered; the ranks' shares have the same shape).
    """
    flat = gather_rows(returns.detach().float().reshape(-1))
    if flat.numel() == 0:
        raise ValueError("percentile_spread: no returns (an empty tensor).")
    ordered = flat.sort().values

    def at(q: float) -> Tensor:
        pos = q * (ordered.numel() - 1)
        below = int(pos)
        above = min(below + 1, ordered.numel() - 1)
        return ordered[below] + (pos - below) * (ordered[above] - ordered[below])

    return at(high) - at(low)


class ReturnScale(nn.Module):
    """DreamerV3's return scale (Hafner et al. 2023, Sec. "Robust predictions", the actor's return normalisation):
    ``S = EMA(Per(R, 95) - Per(R, 5), decay)`` of the imagined lambda-returns, and the divisor ``max(1, S)``.

    The divisor is at least 1, so returns that are already small (sparse or rare rewards) are not blown up: only
    large return ranges are scaled down. The first update sets ``S`` to that batch's spread (DreamerV3's code starts
    its averages at 0, which leaves the returns nearly unscaled for the first ~100 updates, the very window in which
    our actors collapse; the later updates are the same EMA). ``S`` and the update count are buffers, so they are in
    the state dict and a checkpoint restores them; :meth:`update` is called by the loss in training mode only.

    ``S`` is a float buffer, so ``.to(torch.bfloat16)`` of the loss casts it too, and in bf16 (8 mantissa bits) a 1%
    EMA step smaller than about a fifth of ``S`` rounds away: ``S`` stalls. After casting a loss to bf16, keep it in
    float32 with ``loss.return_scale.float()`` (updates and the divisor then run in float32).

    Args:
        decay: the EMA's decay per update (0.99, DreamerV3's).
    """

    scale: Tensor
    count: Tensor

    def __init__(self, decay: float = 0.99) -> None:
        super().__init__()
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"ReturnScale: decay={decay}; expected a value in [0, 1) (0.99 is DreamerV3's).")
        self.decay = float(decay)
        self.register_buffer("scale", torch.zeros(()))
        self.register_buffer("count", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def update(self, spread: Tensor) -> None:
        """Fold one batch's ``Per(R, 95) - Per(R, 5)`` (:func:`percentile_spread`) into ``S``."""
        spread = spread.detach().to(self.scale.device, self.scale.dtype)
        if int(self.count) == 0:
            self.scale.copy_(spread)
        else:
            self.scale.mul_(self.decay).add_((1.0 - self.decay) * spread)
        self.count.add_(1)

    def divisor(self, device: torch.device | None = None) -> Tensor:
        """``max(1, S)``, a detached 0-d tensor (on ``device`` if given)."""
        value = self.scale.detach().clamp_min(1.0)
        return value if device is None else value.to(device)

    def extra_repr(self) -> str:
        return f"decay={self.decay}"
