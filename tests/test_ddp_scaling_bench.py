"""benchmarks/ddp_scaling.py at tiny size: three configurations, positive rates, the bytes all-reduced per update
only for the ranks' run."""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))


@pytest.mark.slow
@pytest.mark.skipif(
    not os.environ.get("VEORL_BENCH_TESTS"), reason="three tiny trainings (~1 min); VEORL_BENCH_TESTS=1"
)
def test_tiny_scaling_run(tmp_path):
    import ddp_scaling

    rows = ddp_scaling.main(["--tiny", "--out", str(tmp_path / "ddp.txt")])
    assert [r["ranks"] for r in rows] == [1, 1, 2] and [r["threads"] for r in rows] == [1, 2, 1]
    assert all(r["rate"] > 0 and r["updates"] == 6 for r in rows)
    assert rows[0]["bytes_per_update"] == rows[1]["bytes_per_update"] == 0.0 and rows[2]["bytes_per_update"] > 0
    assert "MB all-reduced / update" in (tmp_path / "ddp.txt").read_text()
