"""benchmarks/collection_throughput.py runs at tiny size and prints its table (rows, positive rates, verdicts).

The script runs in a subprocess: the parallel variants spawn workers that unpickle its env factory, which needs
the script to be the main module (as when it is run by hand).
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "collection_throughput.py"
ROW = re.compile(
    r"^\s*(?P<size>\d+)\s+(?P<variant>1 process|(?:ParallelEnv|ParallelEnv-pipe|MultiSync|Online)\(\d\))\s+"
    r"(?P<policy>random|veorl-\w+)\s+(?P<rate>[\d.]+)\s+(?P<ms>[\d.]+)\s+(?P<ratio>[\d.]+)\s*(?P<rest>.*)$"
)


def _run(tmp_path: Path, *extra: str) -> tuple[str, dict[tuple[str, str], dict[str, str]]]:
    out = tmp_path / "collection_throughput.txt"
    args = ["--tiny", "--env", "synthetic/reach", "--sizes", "32", "--no-progress", "--out", str(out), *extra]
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), *args], cwd=ROOT, capture_output=True, text=True, timeout=240, check=False
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    rows = {}
    for line in proc.stdout.splitlines():
        match = ROW.match(line)
        if match:
            rows[(match["variant"], match["policy"])] = match.groupdict()
    assert out.read_text().count("x random") >= 1  # the table went to the results file too
    return out.read_text(), rows


def _check_rows(rows: dict, variants: list[str], online: list[str] = ()) -> None:
    expected = {(v, p) for v in variants for p in ("random", "veorl-small")} | {(v, "veorl-small") for v in online}
    assert set(rows) == expected, sorted(rows)
    for (_, policy), row in rows.items():
        assert row["size"] == "32"
        assert float(row["rate"]) > 0 and float(row["ms"]) > 0, row
        ratio = float(row["ratio"])
        if policy == "random":
            assert ratio == pytest.approx(1.0), row  # its own reference
        else:
            assert ratio > 0
            per_round, verdict = row["rest"].split()[:2], row["rest"].split()[2]
            assert len(per_round) == 2 and all(float(r) > 0 for r in per_round), row  # --repeats 2
            assert verdict == ("yes" if ratio >= 0.7 else "NO"), row


def test_tiny_run_prints_single_process_and_multisync_rows(tmp_path):
    # one MultiSync worker: each worker process imports torch and torchrl (seconds); the slow test runs two
    text, rows = _run(tmp_path, "--parallel", "msync", "--workers", "1")
    _check_rows(rows, ["1 process", "MultiSync(1)"], online=["Online(1)"])
    for key in ("command :", "date    :", "versions: torch", "torchrl 0.15", "cpu     :"):
        assert key in text, key
    assert "--tiny" in text and "failed" not in text
    assert re.search(r"^\s*32\s+veorl-small\s+[\d.]+\s+[\d.]+", text, re.M), text  # the profile row


@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get("VEORL_BENCH_TESTS"), reason="about a minute of worker start-ups; set VEORL_BENCH_TESTS=1"
)
def test_tiny_run_with_two_workers_in_every_parallel_variant(tmp_path):
    text, rows = _run(tmp_path, "--parallel", "penv", "penv-pipe", "msync", "--profile-steps", "0")
    _check_rows(
        rows, ["1 process", "ParallelEnv(2)", "ParallelEnv-pipe(2)", "MultiSync(2)"], ["Online(1)", "Online(2)"]
    )
    assert "profile:" not in text
