"""Count the points where code reads a tensor's value on the host: the operations that stall a GPU's stream.

On a GPU, ``float(t)``, ``t.item()``, ``if t:``, ``t.tolist()``, ``t.nonzero()``, boolean-mask indexing and the like
wait for every queued kernel to finish (a ``cudaStreamSynchronize``), so an update that does one per loss term runs
the host and the device in lock-step. :class:`HostReads` counts those calls on any device, the CPU included, by
intercepting them as a :class:`~torch.overrides.TorchFunctionMode`: a test on a CPU-only machine pins how many an
update does, and where. On CUDA, :func:`cuda_syncs` counts the synchronizations torch itself reports
(``torch.cuda.set_sync_debug_mode``), which also sees the ones made inside C++ ops.

    with HostReads() as reads:
        trainer_update()
    assert reads.total <= 1, reads.report()
"""

from __future__ import annotations

import contextlib
import traceback
import warnings
from collections import Counter
from collections.abc import Iterator

import torch
from torch.overrides import TorchFunctionMode

# Tensor methods / torch functions whose result needs the tensor's values on the host (or, for the data-dependent
# shapes, the count of selected elements).
_READS = frozenset(
    {
        "__bool__",
        "__float__",
        "__int__",
        "__index__",
        "__complex__",
        "__format__",
        "__repr__",
        "__array__",
        "item",
        "tolist",
        "numpy",
        "cpu",
        "nonzero",
        "argwhere",
        "masked_select",
        "unique",
        "unique_consecutive",
        "bincount",  # its output length is read from the data (the index's max; on CUDA also its min)
        "histc",
        "equal",  # a Python bool
        "allclose",
    }
)
# read only in some forms: one-argument where (nonzero); repeat_interleave without output_size; mask assignment of a
# tensor (index_put with a boolean index)


def _is_mask(index) -> bool:
    items = index if isinstance(index, tuple) else (index,)
    return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in items)


def _reads_host(name: str, args, kwargs) -> bool:
    if name in _READS:
        return True
    kwargs = kwargs or {}
    if name == "__getitem__" and len(args) > 1:  # boolean-mask indexing: a data-dependent shape
        return _is_mask(args[1])
    if name == "__setitem__" and len(args) > 2:  # x[mask] = tensor: index_put with the mask's true positions
        return _is_mask(args[1]) and isinstance(args[2], torch.Tensor) and args[2].numel() > 1
    if name == "where":
        return len(args) + len(kwargs) == 1
    if name == "repeat_interleave":  # tensor repeats (or the one-argument form) without output_size
        repeats = args[1] if len(args) > 1 else kwargs.get("repeats", args[0] if len(args) == 1 else None)
        return isinstance(repeats, torch.Tensor) and kwargs.get("output_size") is None
    return False


def _caller(package: str) -> str:
    """``file:line function`` of the innermost frame inside ``package`` (where the read was written)."""
    for frame in reversed(traceback.extract_stack()):
        if f"/{package}/" in frame.filename and not frame.filename.endswith("host_syncs.py"):
            return f"{frame.filename.split(f'/{package}/', 1)[1]}:{frame.lineno} {frame.name}"
    return "<outside the package>"


class HostReads(TorchFunctionMode):
    """Counts host reads of tensor values while active; ``counts`` by operation, ``sites`` by calling line.

    ``package``: the calls are attributed to the innermost frame whose file lies in this package's folder.
    """

    def __init__(self, package: str = "veorl_torchrl") -> None:
        super().__init__()
        self.package = package
        self.counts: Counter[str] = Counter()
        self.sites: Counter[str] = Counter()
        self._paused = False

    @contextlib.contextmanager
    def paused(self) -> Iterator[None]:
        """Reads inside this block are not counted (e.g. host-side work such as sampling from a CPU buffer)."""
        previous, self._paused = self._paused, True
        try:
            yield
        finally:
            self._paused = previous

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", "")
        if not self._paused and _reads_host(name, args, kwargs):
            self.counts[name] += 1
            self.sites[_caller(self.package)] += 1
        return func(*args, **(kwargs or {}))

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def report(self) -> str:
        """One line per calling site, the most frequent first."""
        return "\n".join(f"{n:>5}  {site}" for site, n in self.sites.most_common()) or "no host reads"


@contextlib.contextmanager
def cuda_syncs() -> Iterator[list[str]]:
    """On CUDA: collect one message per synchronizing CUDA call made inside the block (torch's sync debug mode,
    ``warn``); the list is filled when the block exits. Raises RuntimeError when CUDA is not available."""
    if not torch.cuda.is_available():
        raise RuntimeError("cuda_syncs() needs a CUDA device; on a CPU use HostReads, which counts the host reads")
    found: list[str] = []
    previous = torch.cuda.get_sync_debug_mode()
    torch.cuda.synchronize()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        torch.cuda.set_sync_debug_mode("warn")
        try:
            yield found
        finally:
            torch.cuda.set_sync_debug_mode(previous)
    found.extend(str(w.message) for w in caught if "synchroniz" in str(w.message).lower())
