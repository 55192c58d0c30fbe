"""Shared by the update benchmarks: run one configuration per fresh interpreter and pool repeated rounds; the
device, timer, peak-memory and JSON helpers both scripts use."""

from __future__ import annotations

import contextlib
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Sequence

import torch


def mode_label(bf16: bool, compiled: bool) -> str:
    """A result row's mode: its precision (``fp32`` / ``bf16``), ``+c`` when its hot modules are compiled."""
    return ("bf16" if bf16 else "fp32") + ("+c" if compiled else "")


def modes(args) -> list[tuple[bool, bool]]:
    """The ``(bf16, compiled)`` runs of a full table: fp32, then bf16 with ``--bf16``; then both compiled with
    ``--compile``."""
    precisions = [False, True] if args.bf16 else [False]
    return [(bf16, compiled) for compiled in ([False, True] if args.compile else [False]) for bf16 in precisions]


def spawn(script: str, args, config: str, bf16: bool, forwarded: Sequence[str], compiled: bool = False) -> dict:
    """Run ``script --only config`` in a fresh interpreter (its peak RSS is its own); parse its ``RESULT`` line.

    ``forwarded`` names the attributes of ``args`` passed on as ``--name value`` options (a boolean one as the flag
    ``--name`` when true). ``bf16`` and ``compiled`` add ``--bf16`` and ``--compile`` (with ``--only``: that mode
    only).
    """
    cmd = [sys.executable, script, "--only", config]
    for name in forwarded:
        value, flag = getattr(args, name), f"--{name.replace('_', '-')}"
        if isinstance(value, bool):
            cmd += [flag] if value else []
        else:
            cmd += [flag, str(value)]
    cmd += (["--bf16"] if bf16 else []) + (["--compile"] if compiled else [])
    proc = subprocess.run(cmd, capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        error = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        mode = {"precision": "bf16" if bf16 else "fp32", "compiled": compiled, "mode": mode_label(bf16, compiled)}
        return {"config": config, **mode, "error": error}
    return json.loads(lines[-1][len("RESULT ") :])


def merge(old: dict | None, new: dict, pooled: Sequence[str] = ("ms_all",)) -> dict:
    """Pool the ``pooled`` timing lists of several rounds; peak memory is the largest of the rounds' own peaks, the
    first-update time (``first_ms``) the median of the pooled ``first_ms_all`` where that is pooled."""
    if old is None or "error" in old or "error" in new:
        return new if old is None or "error" in new else old
    lists = {k: old[k] + new[k] for k in pooled}
    median, peak = statistics.median(lists["ms_all"]), max(old["peak_mb"], new["peak_mb"])
    merged = {**new, **lists, "ms": median, "gflops": new["gflop"] / (median / 1e3), "peak_mb": peak}
    if "first_ms_all" in lists:
        merged["first_ms"] = statistics.median(lists["first_ms_all"])
    return merged


def check_device(name: str) -> torch.device:
    """``--device``'s device; exits with an error naming the flag when CUDA is asked for and there is none."""
    if name == "cuda" and not torch.cuda.is_available():
        sys.exit(
            f"--device cuda: CUDA is not available (torch {torch.__version__}, CUDA build: "
            f"{torch.version.cuda or 'none'}); run with --device cpu, or on a machine with a GPU"
        )
    return torch.device(name)


def clock(device: torch.device) -> float:
    """``time.perf_counter()`` in seconds, after ``torch.cuda.synchronize()`` on a CUDA device."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter()


def reset_peak(device: torch.device) -> None:
    """Start the peak-memory count here (CUDA only: a process's peak RSS cannot be reset)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)


def peak_mb(device: torch.device) -> tuple[float, str]:
    """Peak memory in MiB and what it is: the process's peak RSS on the CPU, the tensors' peak
    ``torch.cuda.max_memory_allocated()`` (since :func:`reset_peak`) on CUDA."""
    if device.type == "cuda":
        return torch.cuda.max_memory_allocated(device) / 2**20, "cuda_allocated"
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "rss"


def peak_text(device: torch.device) -> str:
    """What the ``peak MB`` column holds, for a table's header line."""
    if device.type == "cuda":
        return "peak MB = torch.cuda.max_memory_allocated over the timed updates"
    return "peak MB = peak RSS of the configuration's process"


def device_name(device: torch.device) -> str:
    """The GPU's name on CUDA; the CPU's model name (``/proc/cpuinfo``) or ``platform.processor()`` otherwise."""
    if device.type == "cuda":
        return torch.cuda.get_device_name(device)
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def write_json(path: str, script: str, args, device: torch.device, rows: Sequence[dict]) -> None:
    """Write the result rows and the run's header (script, device, torch, flags) to ``path`` atomically: to
    ``path.tmp`` first, then ``os.replace``."""
    payload = {
        "script": os.path.basename(script),
        "device": device.type,
        "device_name": device_name(device),
        "torch": torch.__version__,
        "flags": vars(args),
        "results": list(rows),
    }
    tmp = f"{path}.tmp"
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=1)
    os.replace(tmp, path)


def add_run_options(parser, configs: Sequence[str]) -> None:
    """The options both update benchmarks take after their sizes: the modes, the device, the JSON file, one
    configuration, threads, rounds and the seed."""
    parser.add_argument("--bf16", action="store_true", help="also run under bf16 autocast (with --only: bf16 only)")
    parser.add_argument(
        "--compile", action="store_true", help="also run with the hot modules compiled (with --only: compiled only)"
    )
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu", help="where everything runs (cpu)")
    parser.add_argument("--json", metavar="PATH", help="also write the result rows and the run's header to PATH")
    parser.add_argument("--only", choices=configs, help="run one configuration in this process")
    parser.add_argument("--threads", type=int, default=2, help="torch intra-op threads (2)")
    parser.add_argument("--rounds", type=int, default=1, help="repeat all configurations, interleaved (1)")
    parser.add_argument("--seed", type=int, default=0)


def parse_run_args(parser, argv=None):
    """``parser.parse_args(argv)``; with ``--compile`` every mode, eager too, warms up as long as a compiled one (the
    same updates are timed)."""
    args = parser.parse_args(argv)
    if args.compile:
        args.warmup = max(args.warmup, 3)
    return args


def result_record(args, device: torch.device, times: Sequence[float], flops: int, warmup: int, first: float,
                  compiled_modules: Sequence[str]) -> dict:  # fmt: skip
    """The fields of one configuration's result that both update benchmarks report (each adds its own)."""
    median = statistics.median(times)
    peak, peak_kind = peak_mb(device)
    return {
        "config": args.only,
        "precision": "bf16" if args.bf16 else "fp32",
        "ms": median,
        "ms_all": [round(x, 1) for x in times],
        "gflop": flops / 1e9,
        "gflops": flops / 1e9 / (median / 1e3),
        "peak_mb": peak,
        "compiled": args.compile,
        "mode": mode_label(args.bf16, args.compile),
        "device": device.type,
        "peak_kind": peak_kind,
        "warmup": warmup,
        "first_ms": first,
        "first_ms_all": [round(first, 1)],
        "compiled_modules": list(compiled_modules),
    }


def warmup_count(args, compiled: bool) -> int:
    """Untimed updates before timing: ``--warmup``, at least 1 (the first update, timed on its own), with a compiled
    model at least 3 (its first calls compile, and a change of shape or grad mode may compile again)."""
    return max(args.warmup, 3 if compiled else 1)


def warm_up(update, device: torch.device, count: int) -> float:
    """Run ``count`` warm-up updates; returns the first one's time in ms (with a compiled model: its compile)."""
    start = clock(device)
    update()
    first = (clock(device) - start) * 1e3
    for _ in range(count - 1):
        update()
    return first


def count_flops(update, compiled: bool) -> int:
    """FLOPs of one update under the benchmarks' counter; a compiled model runs it eagerly
    (``torch.compiler.set_stance("force_eager")``: the same maths, ops the counter sees)."""
    from flop_counting import flop_counter

    stance = torch.compiler.set_stance("force_eager") if compiled else contextlib.nullcontext()
    with stance, flop_counter() as counter:
        update()
    return counter.get_total_flops()
