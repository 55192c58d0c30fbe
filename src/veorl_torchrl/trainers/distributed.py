"""Data-parallel training over ``torch.distributed`` ranks (``torchrun``): the rank context, gradient averaging,
and the reductions that keep batch-coupled statistics global.

Each rank trains on its own share of every batch; after each loss step's backward the gradients of the step's
parameters are averaged across ranks (:class:`GradientAverager`), so every rank applies the same update and the
parameters stay identical. Statistics that couple the samples of a batch (an MMD between two sets of embeddings,
a percentile of the returns, a mean over a variable number of valid steps) must see the whole batch, not one
rank's share: :func:`gather_batch` (differentiable) and :func:`global_sum` give them that.

Nothing here does anything with one process: every function returns its input unchanged when the world size is 1,
so the single-process path is the reference and runs no collective.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import Tensor
from torch._utils import _flatten_dense_tensors, _unflatten_dense_tensors

from veorl_torchrl.sharding import all_gather_rows, comm_device

__all__ = [
    "DistContext",
    "GradientAverager",
    "RanksOutOfSync",
    "any_rank",
    "barrier",
    "broadcast_modules",
    "broadcast_tensors",
    "check_in_sync",
    "context_from_env",
    "gather_batch",
    "gather_objects",
    "global_sum",
    "read_scalars",
    "rank0_state",
    "shard_rows",
    "world_size",
]


@dataclass(frozen=True)
class DistContext:
    """Where this process stands among the ranks of a run (one process: rank 0 of 1)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    backend: str | None = None

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        """Rank 0 alone writes checkpoints, logs, evaluations and videos."""
        return self.rank == 0


def context_from_env(device: str | torch.device = "cpu") -> DistContext:
    """The rank context ``torchrun`` sets up (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR/PORT``), with
    the process group initialised if it is not yet (gloo on CPU, NCCL on CUDA, each rank on GPU ``LOCAL_RANK``,
    untested here: no GPU); one process without them."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1 and not dist.is_initialized():
        return DistContext()
    cuda = torch.device(device).type == "cuda"
    local = int(os.environ.get("LOCAL_RANK", os.environ.get("RANK", "0")))
    if cuda:  # "cuda" is then this rank's GPU (set before NCCL starts)
        torch.cuda.set_device(local)
    if not dist.is_initialized():
        dist.init_process_group(backend="nccl" if cuda else "gloo")
    rank, world = dist.get_rank(), dist.get_world_size()
    return DistContext(rank=rank, world_size=world, local_rank=local, backend=str(dist.get_backend()))


def world_size() -> int:
    """The number of ranks of the initialised process group (1 without one)."""
    return dist.get_world_size() if dist.is_available() and dist.is_initialized() else 1


class GradientAverager:
    """Averages the gradients of parameters across the ranks: one flat all-reduce per call, so the cost is one
    collective per loss step whatever the number of tensors.

    A parameter that has a gradient on some ranks and none on others (a term that one rank's share did not reach)
    takes the others' sum over the world size, as the mean over the whole batch would; one that has none anywhere
    keeps ``grad=None`` (the optimizer then leaves it alone, as in one process).

    Attributes:
        bytes_reduced: the bytes all-reduced so far (the gradients and the presence flags), for the scaling
            figure of ``benchmarks``.
        calls: the all-reduces so far.
    """

    def __init__(self) -> None:
        self.bytes_reduced = 0
        self.calls = 0

    def __call__(self, params: list[torch.nn.Parameter]) -> None:
        world = world_size()
        if world == 1 or not params:
            return
        present = torch.tensor([p.grad is not None for p in params], dtype=torch.float32, device=params[0].device)
        grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
        flat = _flatten_dense_tensors([g.float() if g.dtype != torch.float32 else g for g in grads])
        flat = torch.cat([flat, present])
        dist.all_reduce(flat)
        self.bytes_reduced += flat.numel() * flat.element_size()
        self.calls += 1
        summed, anywhere = flat[: -len(params)], flat[-len(params) :].tolist()  # one host sync for the flags
        for p, g, reduced, seen in zip(params, grads, _unflatten_dense_tensors(summed, grads), anywhere, strict=True):
            if seen == 0:
                p.grad = None
                continue
            reduced = reduced.to(g.dtype) / world
            if p.grad is None:
                p.grad = reduced
            else:
                p.grad.copy_(reduced)


def gather_batch(x: Tensor) -> Tensor:
    """``x`` of every rank concatenated along dim 0, in rank order, with gradients flowing back to each rank's own
    rows (``torch.distributed.nn.functional.all_gather``); ``x`` itself with one process. The ranks' shares must
    have the same shape."""
    return x if world_size() == 1 else all_gather_rows(x)


def global_sum(x: Tensor) -> Tensor:
    """The sum of ``x`` over the ranks (no gradient: for counts and normalisers); ``x`` with one process."""
    if world_size() == 1:
        return x
    out = x.detach().clone()
    dist.all_reduce(out)
    return out


def read_scalars(averaged: Sequence[Tensor], local: Sequence[Tensor] = ()) -> tuple[list[float], list[float]]:
    """The values of one-element tensors, read to the host together (one sync on a GPU): ``averaged`` as their
    means over the ranks (one all-reduce of a float64 vector), ``local`` as this rank's own."""
    tensors = [*averaged, *local]
    if not tensors:
        return [], []
    device = tensors[0].device  # a diagnostic kept on another device (a host counter) joins the first's
    flat = torch.cat([t.detach().reshape(1).to(device=device, dtype=torch.float64, non_blocking=True) for t in tensors])
    n = len(averaged)
    if world_size() > 1 and n:
        head = flat[:n].to(comm_device())
        dist.all_reduce(head)
        flat = torch.cat([(head / world_size()).to(flat.device), flat[n:]])
    values = flat.tolist()
    return values[:n], values[n:]


def any_rank(flag: bool) -> bool:
    """True when ``flag`` is true on some rank (a stop that one rank's signal asked for reaches them all)."""
    if world_size() == 1:
        return flag
    out = torch.tensor([1 if flag else 0], dtype=torch.int32, device=comm_device())
    dist.all_reduce(out, op=dist.ReduceOp.MAX)
    return bool(out.item())


def gather_objects(obj) -> list:
    """``obj`` of every rank, in rank order (``all_gather_object``); ``[obj]`` with one process."""
    if world_size() == 1:
        return [obj]
    out = [None] * world_size()
    dist.all_gather_object(out, obj)
    return out


def barrier() -> None:
    """Wait for every rank (nothing with one process)."""
    if world_size() > 1:
        dist.barrier()


def broadcast_modules(modules: dict[str, object]) -> None:
    """Give every rank rank 0's parameters and buffers (in place)."""
    broadcast_tensors(_tensors(modules))


def _tensors(modules: dict[str, object]) -> list[Tensor]:
    """The parameters and buffers of the ``nn.Module`` entries (other stateful entries, such as a counter, hold no
    tensors that training changes differently per rank)."""
    return [t for m in modules.values() if isinstance(m, torch.nn.Module) for t in [*m.parameters(), *m.buffers()]]


def rank0_state(modules: dict[str, object]) -> list[Tensor]:
    """The tensors an update may change from one rank's share of the batch, outside the averaged gradient step: every
    buffer (running statistics, usage counters) and the codebook of every vector quantizer (dead-code restarts
    rewrite its rows from the rank's own inputs). :func:`broadcast_tensors` gives every rank rank 0's."""
    from veorl_torchrl.modules.quantizer import VectorQuantizer

    out: list[Tensor] = []
    for m in modules.values():
        if isinstance(m, torch.nn.Module):
            out += list(m.buffers())
            out += [q.codebook for q in m.modules() if isinstance(q, VectorQuantizer)]
    return out


def broadcast_tensors(tensors: list[Tensor]) -> int:
    """Overwrite ``tensors`` in place with rank 0's (one broadcast per dtype and device, coalesced); the bytes
    sent (0 with one process)."""
    if world_size() == 1 or not tensors:
        return 0
    groups: dict[tuple, list[Tensor]] = {}
    for t in tensors:
        groups.setdefault((t.dtype, t.device), []).append(t)
    sent = 0
    with torch.no_grad():
        for group in groups.values():
            flat = _flatten_dense_tensors([t.data for t in group])
            dist.broadcast(flat, src=0)
            sent += flat.numel() * flat.element_size()
            for t, value in zip(group, _unflatten_dense_tensors(flat, [t.data for t in group]), strict=True):
                t.data.copy_(value)
    return sent


class RanksOutOfSync(RuntimeError):
    """The ranks' parameters differ: a rank updated with something the others did not see."""


def check_in_sync(modules: dict[str, object], *, where: str) -> None:
    """Raise :class:`RanksOutOfSync` naming the modules whose parameters differ between ranks (a float64 checksum
    per module, compared exactly); nothing with one process."""
    if world_size() == 1:
        return
    sums = {
        name: float(sum(t.detach().double().sum() for t in _tensors({name: m}) if t.is_floating_point()))
        for name, m in modules.items()
        if isinstance(m, torch.nn.Module)
    }
    ranks = gather_objects(sums)
    differ = sorted(name for name in sums if len({r[name] for r in ranks}) > 1)
    if differ:
        raise RanksOutOfSync(
            f"{where}: the parameters of {', '.join(differ)} differ between the {len(ranks)} ranks (checksums "
            + "; ".join(f"{n}: {[r[n] for r in ranks]}" for n in differ)
            + "); a batch-coupled update ran on one rank's share alone. This is a bug: please report it."
        )


def shard_rows(batch, ctx: DistContext):
    """This rank's contiguous block of the leading (batch) dimension of ``batch``: rows ``[r B/N, (r + 1) B/N)``
    (every rank samples the same full batch); ``batch`` with one process."""
    if not ctx.enabled:
        return batch
    rows = batch.shape[0]
    if rows % ctx.world_size:
        raise ValueError(f"a batch of {rows} rows cannot be split over {ctx.world_size} ranks; use a multiple.")
    share = rows // ctx.world_size
    return batch[ctx.rank * share : (ctx.rank + 1) * share]
