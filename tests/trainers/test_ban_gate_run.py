"""The BAN gate in a training run: a failing gate stops after stage 1; the same command again goes on."""

from __future__ import annotations

import json

import torch

# the `train_debug` fixture (a debug run on real tiny Meta-World data) is in conftest.py


def test_a_failing_gate_stops_after_the_ban_stage_and_a_second_run_goes_on(train_debug, tmp_path, capsys):
    run_dir = tmp_path / "gated"
    gate = ("algorithm.ban_gate.enabled=true", "algorithm.ban_gate.min_perplexity=1000")
    assert train_debug(run_dir, *gate) == 0
    out = capsys.readouterr()
    assert "BAN gate failed (perplexity" in out.out + out.err
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert state["position"] == {"phase_index": 1, "phase_update": 0, "update": 4}  # after the 4 BAN updates
    gated = json.loads((run_dir / "metrics.json").read_text())  # a deliberate end: a benchmark won't rerun it
    assert gated["status"] == "gated" and gated["stage_updates"] == {"ban": 4, "world_model": 0, "policy": 0}
    assert gated["gate"]["passed"] is False and gated["gate"]["verdict"].startswith("BAN gate failed")
    assert "stopped at the BAN gate after 4 updates: BAN gate failed" in out.out
    report = json.loads((run_dir / "ban_gate.json").read_text())
    assert report["passed"] is False and report["bounds"]["min_perplexity"] == 1000
    assert report["transitions"] > 0 and 0.0 <= report["action_nmi"] <= 1.0

    assert train_debug(run_dir, *gate) == 0  # the same command again: past the gate, to the end
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["status"] == "finished" and metrics["stage_updates"] == {"ban": 4, "world_model": 4, "policy": 4}
    assert any(line.startswith("ban_gate") and "failed" in line for line in metrics["handovers"])
