"""benchmarks/gpu_check.sh: without CUDA it falls back to the CPU at CI size with a notice, runs its four steps and
writes one results file; a failing step is recorded, the next ones still run, and the exit status says so; a
relative --out is the caller's."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "gpu_check.sh"
STEPS = ("gpu tests", "world-model update", "behaviour update", "compiled world_model stage1", "paper-size training")


def _run(*args: str, cwd: Path | None = None, **env: str) -> subprocess.CompletedProcess:
    environ = {**os.environ, "OMP_NUM_THREADS": "1", **env}
    return subprocess.run(
        ["bash", str(SCRIPT), *args], capture_output=True, text=True, env=environ, timeout=600, cwd=cwd
    )


@pytest.mark.skipif(torch.cuda.is_available(), reason="with CUDA the script runs its full GPU size (minutes)")
def test_without_cuda_it_runs_every_step_on_the_cpu_at_ci_size_and_writes_one_results_file(tmp_path):
    out = tmp_path / "results" / "gpu_check.txt"
    proc = _run("--out", str(out))
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-2000:]
    assert "NOTICE: no CUDA device here" in proc.stderr
    assert out.is_file() and not Path(f"{out}.partial").exists()
    text = out.read_text()
    assert "device=cpu, size: CI" in text
    summary = text.split("## summary", 1)[1]
    for step in STEPS:
        assert f"## {step} (limit" in text
        assert any(line.startswith(step) and line.endswith("ok") for line in summary.splitlines()), summary
    assert "stage2" in text and "veorl" in text and "fp32+c" in text  # the update benchmarks' rows, one compiled
    assert "protocol paper: 36 runs" in text  # the projection of the paper protocol from the measured updates


def test_a_failing_step_is_recorded_and_the_others_still_run(tmp_path):
    out = tmp_path / "gpu_check.txt"
    proc = _run("--ci", "--out", str(out), PYTHON="false")
    assert proc.returncode == 1
    summary = out.read_text().split("## summary", 1)[1]
    assert [line.split("  ")[0].strip() for line in summary.strip().splitlines()[1:]] == list(STEPS)
    assert summary.count("FAILED (exit 1)") == len(STEPS)


def test_an_unknown_option_or_a_missing_value_is_refused_by_name():
    proc = _run("--gpu")
    assert proc.returncode == 2 and "unknown option '--gpu'" in proc.stderr and "--ci" in proc.stderr
    proc = _run("--out")
    assert proc.returncode == 2 and "--out needs a file name" in proc.stderr


def test_a_relative_out_is_taken_from_where_the_script_is_called(tmp_path):
    proc = _run("--ci", "--out", "rel/check.txt", cwd=tmp_path, PYTHON="false")
    assert proc.returncode == 1 and (tmp_path / "rel" / "check.txt").is_file()
