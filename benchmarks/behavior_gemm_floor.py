"""How fast could the behaviour update be? Its matrix multiplies alone, replayed, against whole updates.

``benchmarks/behavior_update.py`` compares one VeoRL stage-3 update (two-stream imagination, second stream
included) with TorchRL's stock Dreamer update at the same sizes. This script asks what that ratio can reach at
best on this machine. It records every matrix multiply (``aten.mm``, ``aten.addmm``, ``aten.addmm_``,
``aten.bmm``: forward and backward) of one update of each configuration, with its shapes, strides and scalars,
then, in one process and taking turns, times:

* ``update``: the whole update, as ``behavior_update.py`` builds it;
* ``gemm``: the recorded multiplies alone, replayed on tensors of the same shapes and layouts, nothing else.

A replay is close to a lower bound on the matmul share of an update: no other op runs between two multiplies
(each call gets its own random operands, as in the update, so the caches see about the same traffic). It checks
that the replay counts the same FLOPs as the update's matmuls, then prints both times for each configuration,
what is left when the multiplies are taken away (elementwise ops, normalisation, sampling, copies, Python), and
the bound the target faces: ``VeoRL gemm / TorchRL update`` is the ratio VeoRL would reach if everything but its
matmuls took no time.

Run from the repository root: ``python benchmarks/behavior_gemm_floor.py [--reps 6] [--threads 2]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from behavior_update import build_torchrl, build_veorl, make_update, parse_args
from flop_counting import flop_counter
from torch.utils._python_dispatch import TorchDispatchMode

_GEMMS = {
    torch.ops.aten.mm.default,
    torch.ops.aten.addmm.default,
    torch.ops.aten.addmm_.default,
    torch.ops.aten.bmm.default,
}


class GemmRecorder(TorchDispatchMode):
    """Records ``(op, [(shape, stride, dtype) of each tensor argument, or the argument], kwargs)`` of every GEMM."""

    def __init__(self) -> None:
        super().__init__()
        self.calls: list[tuple] = []

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in _GEMMS:
            layout = [(tuple(a.shape), tuple(a.stride()), a.dtype) if isinstance(a, torch.Tensor) else a for a in args]
            self.calls.append((func, layout, dict(kwargs)))
        return func(*args, **kwargs)


def _fresh(item):
    """A random tensor of a recorded ``(shape, stride, dtype)``, or the recorded non-tensor argument as is."""
    if not isinstance(item, tuple):
        return item
    shape, stride, dtype = item
    storage = torch.empty_strided(shape, stride, dtype=dtype).untyped_storage().nbytes() // dtype.itemsize
    return torch.randn(storage, dtype=dtype).as_strided(shape, stride)


def replayer(calls: list[tuple]):
    """A function that runs the recorded GEMMs on fresh tensors of the same shapes and strides."""
    prepared = [(func, [_fresh(item) for item in layout], kwargs) for func, layout, kwargs in calls]

    def replay() -> None:
        for func, args, kwargs in prepared:
            func(*args, **kwargs)

    return replay


def print_shapes(calls: list[tuple]) -> None:
    """The recorded matmuls grouped by op and operand shapes (``A x B``), largest GFLOP first."""
    groups: dict[tuple, list[float]] = {}
    for func, layout, _ in calls:
        a, b = _operands(layout)
        batch = a[0] if len(a) == 3 else 1
        entry = groups.setdefault((func.__name__.split(".")[0], a, b), [0, 0.0])
        entry[0] += 1
        entry[1] += 2.0 * batch * a[-2] * a[-1] * b[-1] / 1e9
    for (op, a, b), (count, total) in sorted(groups.items(), key=lambda kv: -kv[1][1]):
        print(f"  {op:<7} {str(a):>16} x {str(b):<16} {count:>4} calls {total:7.2f} GFLOP")


def _operands(layout: list) -> tuple[tuple, tuple]:
    """The shapes of a recorded matmul's two multiplied operands (the last two tensor arguments)."""
    shapes = [item[0] for item in layout if isinstance(item, tuple)]
    return shapes[-2], shapes[-1]


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return (time.perf_counter() - start) * 1e3


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--reps", type=int, default=6, help="timed turns of each configuration and replay (6)")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (2)")
    parser.add_argument("--shapes", action="store_true", help="also print each configuration's matmuls by shape")
    parser.add_argument("--batch", type=int, default=16, help="sequences per batch (16)")
    parser.add_argument("--length", type=int, default=50, help="sequence length (50): batch x length start states")
    own = parser.parse_args(argv)
    torch.set_num_threads(own.threads)
    args = parse_args(["--batch", str(own.batch), "--length", str(own.length)])
    torch.manual_seed(0)
    updates = {
        "veorl": make_update(build_veorl(args, torch.Generator().manual_seed(0), "rerooted"), False),
        "torchrl": make_update(build_torchrl(args, torch.Generator().manual_seed(0)), False),
    }
    replays, gflop = {}, {}
    for name, update in updates.items():
        update()
        recorder = GemmRecorder()
        with flop_counter() as counter, recorder:
            update()
        replays[name], gflop[name] = replayer(recorder.calls), counter.get_total_flops() / 1e9
        with flop_counter() as replayed:
            replays[name]()
        matmul_flops = sum(v for op, v in counter.get_flop_counts()["Global"].items() if "conv" not in str(op))
        if replayed.get_total_flops() != matmul_flops:
            raise RuntimeError(
                f"{name}: the replay counts {replayed.get_total_flops()} FLOPs, the update's matmuls {matmul_flops}; "
                "a matmul op is not recorded (add it to _GEMMS)."
            )
        print(f"{name}: {len(recorder.calls)} matrix multiplies per update, {gflop[name]:.1f} GFLOP")
        if own.shapes:
            print_shapes(recorder.calls)
    runs = {(name, part): [] for name in updates for part in ("update", "gemm")}
    jobs = [(name, "update", updates[name]) for name in updates] + [(name, "gemm", replays[name]) for name in updates]
    for _, _, fn in jobs:  # warm-up
        fn()
    for rep in range(own.reps):
        for name, part, fn in jobs if rep % 2 == 0 else jobs[::-1]:
            runs[(name, part)].append(timed(fn))
    med = {key: statistics.median(values) for key, values in runs.items()}
    print(f"\n{own.reps} turns each, interleaved; median ms (min)")
    print("config      update ms   gemm ms  GFLOP/s in gemm   rest ms   rest share")
    for name in updates:
        update_ms, gemm_ms = med[(name, "update")], med[(name, "gemm")]
        print(
            f"{name:<10} {update_ms:>9.0f} {gemm_ms:>9.0f} {gflop[name] / gemm_ms * 1e3:>16.1f} "
            f"{update_ms - gemm_ms:>9.0f} {(update_ms - gemm_ms) / update_ms:>11.0%}"
            f"   (min {min(runs[(name, 'update')]):.0f} / {min(runs[(name, 'gemm')]):.0f})"
        )
    ours, base = med[("veorl", "update")], med[("torchrl", "update")]
    print(f"\nveorl/torchrl update: {ours / base:.2f}x")
    print(f"veorl/torchrl gemm replay: {med[('veorl', 'gemm')] / med[('torchrl', 'gemm')]:.2f}x")
    floor = med[("veorl", "gemm")] / base
    print(f"bound: veorl gemm replay / torchrl update = {floor:.2f}x (VeoRL if nothing but its matmuls took time)")
    rest_budget = base - med[("veorl", "gemm")]
    print(
        f"to reach 1.0x, everything else in VeoRL's update would have to fit in {rest_budget:.0f} ms: "
        f"{rest_budget / (base - med[('torchrl', 'gemm')]):.2f}x of what it takes in TorchRL's "
        f"({base - med[('torchrl', 'gemm')]:.0f} ms), with a second RSSM step and F_BC at every imagined step"
    )


if __name__ == "__main__":
    main()
