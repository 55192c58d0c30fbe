"""The harness with the real command line: a tiny protocol (debug preset, real Meta-World data, VeoRL and the
DreamerV2 baseline, one seed) builds its datasets, trains both runs in parallel processes and aggregates them."""

from __future__ import annotations

import csv
import json

import pytest

from veorl_torchrl.benchmarking import Protocol, run_protocol, write_results

pytest.importorskip("metaworld")
pytest.importorskip("av")


def test_tiny_protocol_end_to_end(tmp_path):
    protocol = Protocol.from_dict(
        {
            "name": "tiny_real",
            "algorithms": {"veorl": ["algorithm=veorl"], "dreamerv2": ["algorithm=dreamerv2"]},
            "tasks": {
                "button-press": {
                    "env": "metaworld_button_press",
                    "target": ["env=metaworld/button-press", "episodes=2", "max_steps=30", "image_size=32"],
                    "source": [
                        "benchmark=metaworld",
                        "clips=2",
                        "clip_length=20",
                        "min_length=10",
                        "image_size=32",
                        "scenes=[metaworld/reach/corner2]",
                    ],
                }
            },
            "seeds": [0],
            "common": ["preset=debug", "eval.imagined_video=false"],
        }  # fmt: skip
    )
    records = run_protocol(protocol, tmp_path, workers=2, progress=False)
    assert [r["status"] for r in records] == ["finished", "finished"], [r.get("log") for r in records]
    files = write_results(tmp_path, tmp_path / "results", n_boot=100)
    rows = list(csv.DictReader(open(files["results.csv"])))
    assert sorted(r["algorithm"] for r in rows) == ["dreamerv2", "veorl"]
    episodes = list(csv.DictReader(open(files["episodes.csv"])))
    assert len(episodes) == 4  # 2 runs x 2 evaluation episodes (debug preset)
    metrics = json.loads((tmp_path / "runs" / "dreamerv2" / "button-press" / "seed0" / "metrics.json").read_text())
    assert metrics["stage_updates"]["ban"] == 0
    again = run_protocol(protocol, tmp_path, workers=2, progress=False)  # finished runs are not redone
    assert all(r["skipped"] for r in again)
