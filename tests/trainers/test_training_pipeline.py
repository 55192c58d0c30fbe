"""End to end: real tiny Meta-World data, the ``debug`` preset, the ``veorl`` command line, resume, determinism."""

from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest
import torch

from veorl_torchrl.cli import main

pytest.importorskip("metaworld")
pytest.importorskip("av")
# the `data` fixture (real tiny Meta-World target data and source clips) is in conftest.py

EVAL_KEYS = ("returns", "successes", "lengths", "return_mean", "success_rate", "episodes")


def _train(data, run_dir: Path, *extra: str) -> int:
    return main(
        [
            "train",
            "preset=debug",
            f"data.target_dir={data['target']}",
            f"data.source_dir={data['source']}",
            f"run_dir={run_dir}",
            *extra,
        ]
    )


def _metrics(run_dir: Path) -> dict:
    return json.loads((run_dir / "metrics.json").read_text())


def _comparable(metrics: dict) -> dict:
    """The metrics without wall times and the resume marker."""
    drop = ("train_time_s", "wall_time_s", "resumed_at_update")
    out = {k: v for k, v in metrics.items() if k not in drop}
    out["last_losses"] = {
        s: {k: v for k, v in row.items() if k != "train_time_s"} for s, row in out["last_losses"].items()
    }
    return out


def _parameters(run_dir: Path) -> dict[str, torch.Tensor]:
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    return {f"{m}.{k}": v for m, sd in state["modules"].items() for k, v in sd.items()}


@pytest.fixture(scope="module")
def straight(data) -> Path:
    run_dir = data["root"] / "straight"
    assert _train(data, run_dir) == 0
    return run_dir


def test_debug_run_writes_the_report(straight):
    for name in (
        "config.yaml",
        "checkpoint.pt",
        "history.csv",
        "losses.png",
        "eval.png",
        "imagined.mp4",
        "metrics.json",
    ):
        assert (straight / name).is_file() and (straight / name).stat().st_size > 0, name
    assert sorted(p.name for p in (straight / "videos").glob("*.mp4")) == ["eval_0000002.mp4", "eval_0000004.mp4"]
    assert any((straight / "logs").rglob("*.csv")), "the TorchRL CSV logger wrote nothing"
    metrics = _metrics(straight)
    assert metrics["status"] == "finished"
    assert metrics["updates"] == 12
    assert metrics["stage_updates"] == {"ban": 4, "world_model": 4, "policy": 4}
    final = metrics["final_eval"]
    assert final["episodes"] == 2 and final["policy_updates"] == 4
    assert 0.0 <= final["success_rate"] <= 1.0
    assert len(metrics["final_eval_episodes"]["lengths"]) == 2
    assert all(length == 20 for length in metrics["final_eval_episodes"]["lengths"])  # eval.max_steps
    assert [e["policy_updates"] for e in metrics["evaluations"]] == [2, 4]
    for stage, key in (("ban", "ban/loss_vq_codebook"), ("world_model", "world_model/loss_trunk_image"),
                       ("policy", "actor/loss_actor")):  # fmt: skip
        assert key in metrics["last_losses"][stage]
    assert len(metrics["handovers"]) == 2 and all("shared" in line for line in metrics["handovers"])


def test_same_seed_same_metrics(data, straight):
    again = data["root"] / "again"
    assert _train(data, again) == 0
    assert _comparable(_metrics(again)) == _comparable(_metrics(straight))
    a, b = _parameters(again), _parameters(straight)
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_other_seed_other_parameters(data, straight):
    other = data["root"] / "other_seed"
    assert _train(data, other, "seed=1") == 0
    a, b = _parameters(other), _parameters(straight)
    assert any(not torch.equal(a[k], b[k]) for k in a if a[k].is_floating_point())


def test_interrupted_and_resumed_equals_straight_through(data, straight):
    run_dir = data["root"] / "resumed"
    assert _train(data, run_dir, "stop_after=6") == 0  # mid world-model stage
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert state["position"] == {"phase_index": 1, "phase_update": 2, "update": 6}
    assert not (run_dir / "metrics.json").exists()
    assert _train(data, run_dir) == 0
    resumed = _metrics(run_dir)
    assert resumed["resumed_at_update"] == 6
    assert _comparable(resumed) == _comparable(_metrics(straight))
    a, b = _parameters(run_dir), _parameters(straight)
    assert all(torch.allclose(a[k].float(), b[k].float(), atol=1e-6) for k in a)


def test_resume_in_the_policy_stage(data, straight):
    run_dir = data["root"] / "resumed_policy"
    assert _train(data, run_dir, "stop_after=11") == 0  # after the first evaluation
    assert _train(data, run_dir) == 0
    assert _comparable(_metrics(run_dir)) == _comparable(_metrics(straight))


def test_resume_with_another_config_is_refused(data, straight, capsys):
    run_dir = data["root"] / "mismatch"
    shutil.copytree(straight, run_dir)
    assert _train(data, run_dir, "optim.grad_clip=0.5") == 1
    err = capsys.readouterr().err
    assert "optim.grad_clip" in err and "0.5" in err and "another config" in err


def test_existing_run_without_resume_is_refused(data, straight, capsys):
    assert _train(data, straight, "checkpoint.resume=false") == 1
    assert "checkpoint.resume=false" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        ("data.target_dir=/no/such/folder", "data.target_dir='/no/such/folder': no such directory"),
        ("data.source_dir=/no/such/clips", "data.source_dir='/no/such/clips': no such directory"),
        ("schedule.kind=zigzag", "schedule.kind='zigzag' is not allowed"),
        ("env.image_size=64", "holds 32x32 frames but env.image_size=64"),
        ("env=highway", "has 2-d actions but the target dataset has 4-d actions"),
        pytest.param(
            "device=cuda",
            "torch sees no CUDA device here; set device=cpu",
            marks=pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present"),
        ),
        pytest.param(
            "logger=tensorboard",
            "needs the package 'tensorboard': pip install tensorboard",
            marks=pytest.mark.skipif(importlib.util.find_spec("tensorboard") is not None, reason="installed"),
        ),
    ],
)
def test_bad_inputs_fail_before_training(data, tmp_path, capsys, override, expected):
    run_dir = tmp_path / "bad"
    assert _train(data, run_dir, override) == 1
    assert expected in capsys.readouterr().err
    assert not (run_dir / "checkpoint.pt").exists()


def test_evaluate_command_reproduces_the_final_evaluation(data, straight, tmp_path):
    out = tmp_path / "eval.json"
    code = main(
        [
            "evaluate",
            "preset=debug",
            f"data.target_dir={data['target']}",
            f"data.source_dir={data['source']}",
            f"run_dir={straight}",
            f"out={out}",
        ]
    )
    assert code == 0
    summary = json.loads(out.read_text())
    final = _metrics(straight)["final_eval_episodes"]
    assert summary["returns"] == final["returns"] and summary["lengths"] == final["lengths"]
    more = tmp_path / "eval3.json"  # other eval settings are allowed; the first two episodes are the same
    assert main(["evaluate", "preset=debug", f"data.target_dir={data['target']}", f"data.source_dir={data['source']}",
                 f"run_dir={straight}", f"out={more}", "eval.episodes=3"]) == 0  # fmt: skip
    three = json.loads(more.read_text())
    assert three["lengths"] == [20, 20, 20] and three["returns"][:2] == final["returns"]


def test_evaluate_takes_a_run_folder_as_checkpoint_and_names_a_folder_without_one(data, straight, tmp_path, capsys):
    common = ["evaluate", "preset=debug", f"data.target_dir={data['target']}", f"data.source_dir={data['source']}"]
    out = tmp_path / "folder.json"
    assert main([*common, f"run_dir={tmp_path / 'elsewhere'}", f"checkpoint={straight}", f"out={out}"]) == 0
    assert json.loads(out.read_text())["returns"] == _metrics(straight)["final_eval_episodes"]["returns"]
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "checkpoint.prev.pt").write_bytes(b"")
    assert main([*common, f"run_dir={tmp_path / 'elsewhere'}", f"checkpoint={empty}"]) == 1
    err = capsys.readouterr().err
    assert f"checkpoint='{empty}' is a folder without checkpoint.pt (it holds checkpoint.prev.pt)" in err


def test_print_config_and_unknown_command(capsys):
    assert main(["train", "preset=debug", "--print-config"]) == 0
    assert "image_size: 32" in capsys.readouterr().out
    assert main(["fly"]) == 2
    assert "unknown command 'fly'" in capsys.readouterr().err


def test_alternating_schedule_runs_the_paper_rounds(data, tmp_path):
    run_dir = tmp_path / "alternating"
    assert _train(data, run_dir, "schedule.kind=alternating", "eval.interval=0", "eval.imagined_video=false") == 0
    metrics = _metrics(run_dir)
    assert metrics["stage_updates"] == {"ban": 4, "world_model": 4, "policy": 4}
    history = [line.split(",")[1] for line in (run_dir / "history.csv").read_text().splitlines()[1:]]
    # 2 rounds of (2 BAN, 2 world-model updates), then the policy; rows every 2 updates
    assert history == ["ban", "world_model", "ban", "world_model", "policy", "policy"]
    assert len(metrics["evaluations"]) == 1  # eval.interval=0: only the final evaluation
    assert not (run_dir / "imagined.mp4").exists()


def test_module_entry_point_prints_the_commands():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "veorl_torchrl", "--help"], capture_output=True, text=True, check=True)
    assert all(command in out.stdout for command in ("collect", "make-source", "train", "evaluate", "demo"))


def test_collect_and_make_source_commands(tmp_path):
    target, source = tmp_path / "target", tmp_path / "source"
    assert main(["collect", "env=metaworld/button-press", "episodes=1", "max_steps=5", "image_size=32",
                 f"out_dir={target}", "progress=false"]) == 0  # fmt: skip
    assert len(list((target / "episodes").glob("*.npz"))) == 1
    assert main(["make-source", "benchmark=metaworld", "clips=1", "clip_length=5", "min_length=3", "image_size=32",
                 "scenes=[metaworld/reach/corner2]", f"out_dir={source}", "progress=false"]) == 0  # fmt: skip
    assert json.loads((source / "metadata.json").read_text())["statistics"]["clips"] == 1


def test_eval_at_start_evaluates_the_untrained_actor(data, tmp_path):
    run_dir = tmp_path / "at_start"
    assert _train(data, run_dir, "eval.at_start=true", "eval.record=0", "eval.imagined_video=false") == 0
    evaluations = _metrics(run_dir)["evaluations"]
    assert [e["policy_updates"] for e in evaluations] == [0, 2, 4]
    assert evaluations[0]["update"] == 8  # after the 4 BAN and 4 world-model updates, before any policy update


def test_eval_at_start_survives_a_stop_at_the_stage_boundary(data, tmp_path):
    run_dir = tmp_path / "at_start_resumed"
    extra = ("eval.at_start=true", "eval.record=0", "eval.imagined_video=false")
    assert _train(data, run_dir, *extra, "stop_after=8") == 0  # stopped before the first policy update
    assert _train(data, run_dir, *extra) == 0
    metrics = _metrics(run_dir)
    assert [e["policy_updates"] for e in metrics["evaluations"]] == [0, 2, 4]
    assert "predicted_returns" in metrics["final_eval_episodes"] and metrics["final_eval"]["predicted_return_mean"]
    assert all("predicted_returns" not in e and "returns" not in e for e in metrics["evaluations"])
