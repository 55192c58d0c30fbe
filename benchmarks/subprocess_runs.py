"""Shared by the update benchmarks: run one configuration per fresh interpreter and pool repeated rounds."""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from collections.abc import Sequence


def spawn(script: str, args, config: str, bf16: bool, forwarded: Sequence[str]) -> dict:
    """Run ``script --only config`` in a fresh interpreter (its peak RSS is its own); parse its ``RESULT`` line.

    ``forwarded`` names the attributes of ``args`` passed on as ``--name value`` options (a boolean one as the flag
    ``--name`` when true).
    """
    cmd = [sys.executable, script, "--only", config]
    for name in forwarded:
        value, flag = getattr(args, name), f"--{name.replace('_', '-')}"
        if isinstance(value, bool):
            cmd += [flag] if value else []
        else:
            cmd += [flag, str(value)]
    proc = subprocess.run(cmd + (["--bf16"] if bf16 else []), capture_output=True, text=True)
    lines = [line for line in proc.stdout.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        error = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return {"config": config, "precision": "bf16" if bf16 else "fp32", "error": error}
    return json.loads(lines[-1][len("RESULT ") :])


def merge(old: dict | None, new: dict, pooled: Sequence[str] = ("ms_all",)) -> dict:
    """Pool the ``pooled`` timing lists of several rounds; peak RSS is the largest of the rounds' own peaks."""
    if old is None or "error" in old or "error" in new:
        return new if old is None or "error" in new else old
    lists = {k: old[k] + new[k] for k in pooled}
    median, peak = statistics.median(lists["ms_all"]), max(old["peak_mb"], new["peak_mb"])
    return {**new, **lists, "ms": median, "gflops": new["gflop"] / (median / 1e3), "peak_mb": peak}
