"""benchmarks/world_model_update.py and benchmarks/behavior_update.py at tiny sizes: a compiled run's JSON rows,
``--device cuda`` without CUDA refused, the flags forwarded to the subprocesses, the report of every mode."""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCH))

import behavior_update  # noqa: E402
import subprocess_runs  # noqa: E402
import world_model_update  # noqa: E402

TINY = {
    "world_model_update.py": ["--only", "stage2", "--batch", "2", "--length", "4", "--window", "8"],
    "behavior_update.py": ["--only", "veorl", "--batch", "2", "--length", "4", "--horizon", "3"],
}
COMPILED = {
    "world_model_update.py": ["world_model.trunk.cell", "world_model.plan.cell"],
    "behavior_update.py": ["world_model.trunk.cell", "world_model.plan.cell", "actor.net", "critic.net"],
}


def run_script(script: str, *extra: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, str(BENCH / script), *extra]
    return subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)


def check_payload(path: Path, script: str, device: str, mode: str) -> dict:
    assert path.is_file() and not Path(f"{path}.tmp").exists()
    payload = json.loads(path.read_text())
    assert payload["script"] == script and payload["device"] == device and payload["torch"] == torch.__version__
    assert isinstance(payload["device_name"], str) and payload["device_name"]
    (r,) = payload["results"]
    assert r["mode"] == mode and r["device"] == device and r["config"] == TINY[script][1]
    assert all(math.isfinite(x) and x > 0 for x in (r["ms"], r["first_ms"], r["gflop"], r["peak_mb"], *r["ms_all"]))
    assert r["peak_kind"] == ("cuda_allocated" if device == "cuda" else "rss")
    return r


def compiled_run(script: str, tmp_path: Path) -> None:
    out = tmp_path / "out.json"
    proc = run_script(
        script, *TINY[script], "--iters", "1", "--warmup", "1", "--threads", "1", "--compile", "--json", str(out)
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "fp32+c" in proc.stdout and "RESULT " in proc.stdout
    r = check_payload(out, script, "cpu", "fp32+c")
    assert r["compiled"] is True and r["precision"] == "fp32" and r["warmup"] == 3
    assert r["compiled_modules"] == COMPILED[script]
    flags = json.loads(out.read_text())["flags"]
    assert flags["compile"] is True and flags["device"] == "cpu" and flags["batch"] == 2


def test_world_model_update_compiled_run_writes_its_json_row(tmp_path):
    compiled_run("world_model_update.py", tmp_path)  # 15-30 s on 2 cores, compiling included


@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get("VEORL_BENCH_TESTS"), reason="compiles four modules (~30 s on 2 cores); VEORL_BENCH_TESTS=1"
)
def test_behavior_update_compiled_run_writes_its_json_row(tmp_path):
    compiled_run("behavior_update.py", tmp_path)


def test_behavior_update_bf16_run_writes_its_json_row(tmp_path):
    out = tmp_path / "out.json"
    script = "behavior_update.py"
    proc = run_script(
        script, *TINY[script], "--iters", "2", "--warmup", "1", "--threads", "1", "--bf16", "--json", str(out)
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = check_payload(out, script, "cpu", "bf16")
    assert r["compiled"] is False and r["compiled_modules"] == [] and r["warmup"] == 1 and len(r["ms_all"]) == 2


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is available here")
@pytest.mark.parametrize("script", sorted(TINY))
def test_device_cuda_without_cuda_exits_naming_the_flag(script, tmp_path):
    proc = run_script(script, "--device", "cuda", "--json", str(tmp_path / "out.json"), timeout=120)
    assert proc.returncode != 0
    assert "--device cuda: CUDA is not available" in proc.stderr
    assert not (tmp_path / "out.json").exists()


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
@pytest.mark.parametrize("script", sorted(TINY))
def test_cuda_compiled_bf16_run(script, tmp_path):
    out = tmp_path / "out.json"
    proc = run_script(
        script,
        *TINY[script],
        "--iters",
        "2",
        "--warmup",
        "1",
        "--threads",
        "1",
        "--device",
        "cuda",
        "--bf16",
        "--compile",
        "--json",
        str(out),
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    r = check_payload(out, script, "cuda", "bf16+c")
    assert r["compiled_modules"] == COMPILED[script]
    assert json.loads(out.read_text())["device_name"] == torch.cuda.get_device_name()


def test_spawn_forwards_the_mode_and_the_device(monkeypatch):
    calls = []

    def fake_run(cmd, **kwargs):
        calls.append(cmd)
        return subprocess.CompletedProcess(cmd, 1, stdout="", stderr="boom\nlast line")

    monkeypatch.setattr(subprocess_runs.subprocess, "run", fake_run)
    args = argparse.Namespace(iters=3, device="cuda", default_adam=True, bf16=True, compile=True)
    r = subprocess_runs.spawn("s.py", args, "veorl", True, ("iters", "device", "default_adam"), compiled=True)
    assert calls[0][1:] == [
        "s.py",
        "--only",
        "veorl",
        "--iters",
        "3",
        "--device",
        "cuda",
        "--default-adam",
        "--bf16",
        "--compile",
    ]
    assert r == {"config": "veorl", "precision": "bf16", "compiled": True, "mode": "bf16+c", "error": "last line"}
    subprocess_runs.spawn("s.py", args, "veorl", False, ("iters",))
    assert calls[1][1:] == ["s.py", "--only", "veorl", "--iters", "3"]
    assert subprocess_runs.modes(args) == [(False, False), (True, False), (False, True), (True, True)]


def _row(config: str, bf16: bool, compiled: bool, ms: float) -> dict:
    return {
        "config": config,
        "precision": "bf16" if bf16 else "fp32",
        "compiled": compiled,
        "mode": subprocess_runs.mode_label(bf16, compiled),
        "ms": ms,
        "ms_all": [ms, ms + 1],
        "gflop": 2.0,
        "gflops": 2.0 / ms,
        "peak_mb": 100.0,
        "peak_kind": "rss",
        "first_ms": 10 * ms,
        "first_ms_all": [10 * ms],
        "extras": {},
        "round_ms": [ms],
        "actor_ms_all": [ms / 2],
        "value_ms_all": [ms / 2],
    }


@pytest.mark.parametrize("module", [world_model_update, behavior_update], ids=lambda m: m.__name__)
def test_report_prints_every_mode(module, capsys):
    args = argparse.Namespace(bf16=True, compile=True)
    results = {}
    for bf16, compiled in subprocess_runs.modes(args):
        for config in module.CONFIGS:
            r = _row(config, bf16, compiled, 100.0 / (1 + bf16 + compiled))
            results[(config, r["mode"])] = r
    results[("torchrl", "bf16+c")] = {**results[("torchrl", "bf16+c")], "gflop": 1.0}
    merged = subprocess_runs.merge(
        results[("torchrl", "fp32")], _row("torchrl", False, False, 50.0), world_model_update._POOLED
    )
    assert merged["first_ms_all"] == [1000.0, 500.0] and merged["first_ms"] == 750.0
    module.report(args, results)
    text = capsys.readouterr().out
    for mode in ("fp32", "bf16", "fp32+c", "bf16+c"):
        assert f"\n{module.CONFIGS[0]:<13} {mode:<6}" in text or f"\n{module.CONFIGS[0]:<16} {mode:<6}" in text
        assert f"{mode} {module.CONFIGS[1]}/torchrl time:" in text
    assert "compile speed-up fp32" in text and "compile speed-up bf16" in text and "bf16 speed-up" in text
