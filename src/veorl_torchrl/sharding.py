"""Batch sharding inside a data-parallel update: random draws and batch statistics that see the whole batch.

While :func:`sharded` is active (the trainer turns it on for each update when several ranks train), each rank
holds a contiguous block of rows of the global batch (rank ``r`` of ``N``: rows ``[r b, (r + 1) b)``, where ``b``
is its share). Then:

* :func:`shard_randn_like`, :func:`shard_uniform` and :func:`shard_multinomial` draw the noise of the *global*
  batch from the rank's generator (every rank's generator is in the same state) and keep the rank's rows, so each
  row gets the number it gets in one process with the whole batch;
* :func:`global_mean` gives the mean over the global batch as its value on every rank, with a gradient that,
  averaged over the ranks (what the trainer does), is the gradient of the global mean: a mean over a mask whose
  count differs between shards, and any non-linear function of a mean (a clamp, a squared distance), come out as
  in one process;
* :func:`global_max` and :func:`gather_rows` give the maximum and the rows of the whole batch.

Outside :func:`sharded`, or with one rank, every function is the one-process operation itself (``randn_like``,
``sum / count``, ...), so the one-process path is unchanged bit for bit.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from contextvars import ContextVar

import torch
import torch.distributed as dist
from torch import Tensor

__all__ = [
    "active",
    "all_gather_rows",
    "comm_device",
    "gather_rows",
    "global_max",
    "global_mean",
    "shard_multinomial",
    "shard_randn_like",
    "shard_uniform",
    "sharded",
]

_SHARD: ContextVar[tuple[int, int] | None] = ContextVar("veorl_shard", default=None)


@contextlib.contextmanager
def sharded(rank: int, world_size: int) -> Iterator[None]:
    """Within the block, the leading dim of the batch tensors is rank ``rank``'s block of ``world_size``."""
    token = _SHARD.set((rank, world_size) if world_size > 1 else None)
    try:
        yield
    finally:
        _SHARD.reset(token)


def active() -> tuple[int, int] | None:
    """``(rank, world_size)`` inside :func:`sharded` with several ranks, else None."""
    return _SHARD.get()


def _own_rows(full: Tensor, rank: int, rows: int) -> Tensor:
    return full[rank * rows : (rank + 1) * rows]


def comm_device() -> torch.device:
    """Where a collective's own small tensors live: this rank's GPU under NCCL (which reduces GPU tensors only),
    else the CPU."""
    if dist.get_backend() == "nccl":
        return torch.device("cuda", torch.cuda.current_device())
    return torch.device("cpu")


def all_gather_rows(x: Tensor) -> Tensor:
    """Every rank's ``x`` concatenated along dim 0 in rank order, differentiable (the backward sums over the ranks,
    so after the trainer's gradient average each rank's rows get the full batch's gradient); a collective."""
    from torch.distributed.nn.functional import all_gather

    return torch.cat(all_gather(x.contiguous()), dim=0)


def shard_randn_like(x: Tensor) -> Tensor:
    """``torch.randn_like(x)``; sharded: rows of a draw for the global batch (leading dim ``x.shape[0] * N``)."""
    shard = active()
    if shard is None:
        return torch.randn_like(x)
    rank, world = shard
    rows = x.shape[0]
    return _own_rows(torch.randn((rows * world, *x.shape[1:]), dtype=x.dtype, device=x.device), rank, rows)


def shard_uniform(like: Tensor, shape: torch.Size, low: float, high: float) -> Tensor:
    """``like.new_empty(shape).uniform_(low, high)``; sharded: rows of a draw for the global batch."""
    shard = active()
    if shard is None:
        return like.new_empty(shape).uniform_(low, high)
    rank, world = shard
    rows = shape[0]
    return _own_rows(like.new_empty((rows * world, *shape[1:])).uniform_(low, high), rank, rows)


def shard_multinomial(probs: Tensor, *, replacement: bool = False) -> Tensor:
    """``torch.multinomial(probs, 1, replacement)`` of ``probs [rows, C]``; sharded: the draw for the global batch
    with this rank's rows in its block (the others uniform), sliced: the draws depend only on the shape, so each row
    gets what it gets in one process."""
    shard = active()
    if shard is None:
        return torch.multinomial(probs, 1, replacement)
    rank, world = shard
    rows, classes = probs.shape
    full = probs.new_full((rows * world, classes), 1.0 / classes)
    _own_rows(full, rank, rows).copy_(probs.detach())
    return _own_rows(torch.multinomial(full, 1, replacement), rank, rows)


def global_mean(total: Tensor, count: Tensor | float, *, min_count: float = 0.0) -> Tensor:
    """``total / max(count, min_count)``; sharded: the global ``sum(total) / max(sum(count), min_count)`` over the
    ranks as the value, with ``N * d total / sum(count)`` as the gradient (so that the ranks' average is the global
    mean's gradient). ``total`` may have any shape (e.g. a sum of embeddings); ``count`` is a number of samples (no
    gradient). Every rank must call it (it is a collective when sharded)."""
    shard = active()
    if shard is None:
        if min_count:
            count = torch.as_tensor(count, dtype=total.dtype, device=total.device).clamp_min(min_count)
        return total / count
    _, world = shard
    count = torch.as_tensor(count, dtype=torch.float64, device=total.device).reshape(1)
    packed = torch.cat([total.detach().reshape(-1).double(), count.detach().double()])
    dist.all_reduce(packed)
    summed, counted = packed[:-1].reshape(total.shape).to(total.dtype), packed[-1].to(total.dtype)
    counted = counted.clamp_min(min_count) if min_count else counted
    local = total * world / counted
    return local + (summed / counted - local).detach()


def global_max(value: int) -> int:
    """``value``; sharded: its maximum over the ranks."""
    if active() is None:
        return value
    out = torch.tensor([value], dtype=torch.int64, device=comm_device())
    dist.all_reduce(out, op=dist.ReduceOp.MAX)
    return int(out.item())


def gather_rows(x: Tensor) -> Tensor:
    """``x``; sharded: every rank's rows in rank order (differentiable; the shares must have the same shape)."""
    return x if active() is None else all_gather_rows(x)
