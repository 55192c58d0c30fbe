"""Row-blocked evaluation of wide layer stacks on CPU.

An MLP on many rows (the critic and the reward head on all ``N x H`` imagined states: 12,000 rows of 400 units)
runs each GEMM and activation over tensors of tens of MB, which fall out of the CPU's caches between layers. The
same stack applied to blocks of about a thousand rows, one block through every layer before the next, keeps
each block's activations in cache. With 2 threads, a 3 x 400 ELU MLP forward + backward on 12,000 rows takes
about 22% less time with frozen weights (the slow critic and the reward head in the actor loss) and about 10%
less when its weights train (``benchmarks/behavior_kernels.py``; ``benchmarks/behavior_update.py`` times the
whole update). The result is the same up to float rounding (each row is computed alone either way; only the
weight gradients sum over blocks in another order). GPUs prefer one large kernel, so only CPU tensors are
blocked.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

__all__ = ["CPU_ROW_BLOCK", "row_blocked"]

# Rows per block. Inputs with fewer than 2 * CPU_ROW_BLOCK rows (e.g. one imagination step of 800 states) run
# unblocked.
CPU_ROW_BLOCK = 1024


def row_blocked(fn: Callable[..., Tensor], *inputs: Tensor, block: int | None = None) -> Tensor:
    """``fn(*inputs)`` for a row-wise ``fn`` (each output row depends only on the same row of every input).

    ``inputs`` share their leading (batch) dims; the last dim is the features. On CPU, with at least ``2 * block``
    rows (``block`` defaults to :data:`CPU_ROW_BLOCK`), the rows are flattened, split into blocks of ``block`` and
    ``fn`` runs block by block; otherwise ``fn`` runs once on the inputs as given. Returns ``[*batch, out]``.
    """
    block = CPU_ROW_BLOCK if block is None else block
    first = inputs[0]
    batch = first.shape[:-1]
    rows = batch.numel()
    if (
        block < 1
        or first.device.type != "cpu"
        or rows < 2 * block
        or any(x.shape[:-1] != batch or x.device != first.device for x in inputs[1:])
    ):
        return fn(*inputs)
    flat = [x.reshape(rows, x.shape[-1]) for x in inputs]
    out = torch.cat([fn(*parts) for parts in zip(*(x.split(block) for x in flat), strict=True)])
    return out.view(*batch, *out.shape[1:])
