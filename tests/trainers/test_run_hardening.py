"""A run's faults end early and clearly and lose nothing: divergence (and a resume with a lower learning rate), a
damaged checkpoint, an unwritable run folder, a signal during the final evaluation."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest
import torch

from veorl_torchrl.trainers import hooks
from veorl_torchrl.trainers.checkpoint import previous_checkpoint
from veorl_torchrl.trainers.divergence import TrainingDiverged

HIGH_LR = ("optim.value_lr=1e4", "optim.actor_lr=1e4")  # the critic blows up within two policy updates


@pytest.fixture
def config(compose, data):
    def make(run_dir: Path, *extra: str):
        return compose(
            "preset=debug",
            f"data.target_dir={data['target']}",
            f"data.source_dir={data['source']}",
            f"run_dir={run_dir}",
            "eval.record=0",
            "eval.imagined_video=false",
            *extra,
        )

    return make


def _position(path: Path) -> int:
    return torch.load(path, weights_only=True)["position"]["update"]


def test_a_diverging_run_stops_naming_the_term_and_resumes_with_a_lower_learning_rate(config, tmp_path):
    from veorl_torchrl.trainers.run import train

    run_dir = tmp_path / "run"
    with pytest.raises(TrainingDiverged) as info:
        train(config(run_dir, *HIGH_LR))
    err = info.value
    assert err.step == "value" and err.term.startswith("loss") and err.bound == 1e6
    message = str(err)
    assert f"update {err.update}" in message and "optim.value_lr=10000" in message
    record = json.loads((run_dir / "diverged.json").read_text())
    assert record["update"] == err.update and record["step"] == "value"
    assert not (run_dir / "metrics.json").exists()  # not reported as finished
    assert (run_dir / "history.csv").is_file() and (run_dir / "losses.png").is_file()
    # the checkpoint a resume picks holds no weights the guard refused: it is older than the update before
    assert _position(run_dir / "checkpoint.pt") < err.update - 1
    if record["last_checkpoint_update"] == err.update - 1:
        assert (run_dir / "checkpoint.diverged.pt").is_file() and "checkpoint.diverged.pt" in message

    # the same run, resumed with a sane learning rate: allowed, noted, and applied to the resumed optimizers
    metrics = train(config(run_dir))
    assert metrics["status"] == "finished" and metrics["resumed_at_update"] is not None
    assert any("optim.value_lr changed on resume" in note and "10000.0 -> 8e-05" in note for note in metrics["notes"])
    state = torch.load(run_dir / "checkpoint.pt", weights_only=True)
    assert {g["lr"] for g in state["optimizers"]["value"]["param_groups"]} == {8e-5}
    assert {g["lr"] for g in state["optimizers"]["model"]["param_groups"]} == {3e-4}


def test_a_non_resumable_change_is_still_refused(config, tmp_path):
    from veorl_torchrl.trainers.checkpoint import CheckpointMismatch
    from veorl_torchrl.trainers.run import train

    run_dir = tmp_path / "run"
    assert train(config(run_dir, "stop_after=3"))["status"] == "stopped"
    with pytest.raises(CheckpointMismatch, match=r"optim\.grad_clip: checkpoint 100\.0, now 5\.0"):
        train(config(run_dir, "optim.grad_clip=5.0", "optim.model_lr=1e-4"))


def test_a_damaged_checkpoint_is_one_line_naming_the_kept_previous_one(train_debug, tmp_path, capsys):
    run_dir = tmp_path / "run"
    assert train_debug(run_dir, "stop_after=7") == 0  # checkpoints at 3, 6 and the stop (7)
    checkpoint = run_dir / "checkpoint.pt"
    assert _position(previous_checkpoint(checkpoint)) == 6
    checkpoint.write_bytes(checkpoint.read_bytes()[:1000])  # truncated
    capsys.readouterr()
    assert train_debug(run_dir) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert f"checkpoint {checkpoint} cannot be read" in err and "truncated or corrupt" in err
    assert f"mv {previous_checkpoint(checkpoint)} {checkpoint}" in err and f"delete {checkpoint}" in err
    os.replace(previous_checkpoint(checkpoint), checkpoint)  # the first choice it names works
    assert train_debug(run_dir, "eval.record=0", "eval.imagined_video=false") == 0
    assert json.loads((run_dir / "metrics.json").read_text())["resumed_at_update"] == 6


def test_an_unwritable_run_folder_fails_before_any_cache_is_built(config, tmp_path):
    from veorl_torchrl.trainers.run import train

    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the run folder's parent should be")
    cache_dir = tmp_path / "cache"
    with pytest.raises(OSError, match=r"run_dir=.*not_a_folder/run' is not writable.*choose another run_dir"):
        train(config(blocker / "run", f"data.cache_dir={cache_dir}"))
    assert not cache_dir.exists()


def test_sigterm_during_the_final_evaluation_writes_what_was_done(config, tmp_path, monkeypatch):
    from veorl_torchrl.trainers.run import train

    calls = []
    evaluate_policy = hooks.evaluate_policy

    def terminated_at_the_end(*args, **kwargs):
        calls.append(kwargs["desc"])
        if len(calls) == 2:  # the final evaluation (the first is the one at policy update 3)
            os.kill(os.getpid(), signal.SIGTERM)
        return evaluate_policy(*args, **kwargs)

    monkeypatch.setattr(hooks, "evaluate_policy", terminated_at_the_end)
    run_dir = tmp_path / "run"
    metrics = train(config(run_dir, "eval.interval=3"))
    assert metrics["status"] == "interrupted" and "during the final evaluation" in metrics["reason"]
    assert calls == ["eval @ 3 policy updates", "eval @ 4 policy updates"]
    written = json.loads((run_dir / "metrics.json").read_text())
    assert written["status"] == "interrupted"
    assert [e["policy_updates"] for e in written["evaluations"]] == [3]  # the evaluations done, not the cut one
    assert signal.getsignal(signal.SIGTERM) is not None  # the handler was given back

    monkeypatch.setattr(hooks, "evaluate_policy", evaluate_policy)
    again = train(config(run_dir, "eval.interval=3"))  # the same command again: evaluates, nothing retrained
    assert again["status"] == "finished" and again["updates"] == metrics["update"]
    assert [e["policy_updates"] for e in again["evaluations"]] == [3, 4]


def test_a_resume_on_changed_data_is_refused_unless_allowed(compose, data, tmp_path):
    import shutil

    from veorl_torchrl.config import ConfigError
    from veorl_torchrl.data.dataset_dir import episode_path
    from veorl_torchrl.trainers.run import train

    target, source = tmp_path / "target", tmp_path / "source"
    shutil.copytree(data["target"], target)
    shutil.copytree(data["source"], source)

    def cfg(*extra):
        return compose(
            "preset=debug",
            f"data.target_dir={target}",
            f"data.source_dir={source}",
            f"run_dir={tmp_path / 'run'}",
            f"data.cache_dir={tmp_path / 'cache'}",
            "eval.record=0",
            "eval.imagined_video=false",
            *extra,
        )

    assert train(cfg("stop_after=3"))["status"] == "stopped"
    assert train(cfg("stop_after=4"))["status"] == "stopped"  # unchanged data resumes
    episodes = sorted((target / "episodes").glob("*.npz"))
    shutil.copy(episodes[0], episode_path(target, 99))  # one file added
    os.utime(episodes[1], ns=(1, 1))  # one file touched
    with pytest.raises(ConfigError) as info:
        train(cfg())
    message = str(info.value)
    assert "the data changed since" in message and "checkpoint.allow_data_change=true" in message
    assert f"data.target_dir: changed {episodes[1].name}: modified" in message
    assert "data.target_dir: added " in message and "data.source_dir" not in message

    metrics = train(cfg("checkpoint.allow_data_change=true"))
    assert metrics["status"] == "finished" and metrics["resumed_at_update"] == 4
    assert sum("resumed on changed data" in note for note in metrics["notes"]) == 2
    assert train(cfg("stop_after=100"))["status"] == "finished"  # the new data is now the recorded one


def test_divergence_reaches_the_command_line_as_one_line(train_debug, tmp_path, capsys):
    assert train_debug(tmp_path / "run", *HIGH_LR, "eval.record=0", "eval.imagined_video=false") == 1
    err = capsys.readouterr().err.strip()
    assert "\nveorl train: training diverged at update " in f"\n{err}" and "Traceback" not in err
    assert "loss step 'value'" in err and "optim.value_lr=10000" in err and "diverged.json" in err


def test_a_moved_data_folder_resumes_when_its_files_are_the_same(compose, data, tmp_path):
    import shutil

    from veorl_torchrl.trainers.run import train

    target = tmp_path / "target"
    shutil.copytree(data["target"], target)  # copy2: same names, sizes and modification times

    def cfg(target_dir, *extra):
        return compose(
            "preset=debug",
            f"data.target_dir={target_dir}",
            f"data.source_dir={data['source']}",
            f"run_dir={tmp_path / 'run'}",
            "eval.record=0",
            "eval.imagined_video=false",
            *extra,
        )

    assert train(cfg(data["target"], "stop_after=3"))["status"] == "stopped"
    metrics = train(cfg(target))  # another path, the same files: the fingerprint says so
    assert metrics["status"] == "finished" and metrics["resumed_at_update"] == 3


def test_a_lone_previous_checkpoint_is_not_overwritten_by_starting_over(config, tmp_path):
    from veorl_torchrl.config import ConfigError
    from veorl_torchrl.trainers.run import train

    run_dir = tmp_path / "run"
    assert train(config(run_dir, "stop_after=7"))["status"] == "stopped"
    os.remove(run_dir / "checkpoint.pt")
    kept = previous_checkpoint(run_dir / "checkpoint.pt").read_bytes()
    with pytest.raises(ConfigError, match=r"holds checkpoint\.prev\.pt but no checkpoint\.pt: to resume from it, mv "):
        train(config(run_dir))
    assert previous_checkpoint(run_dir / "checkpoint.pt").read_bytes() == kept


def test_data_of_another_env_is_noted(compose, data, tmp_path):
    from veorl_torchrl.trainers.run import train

    cfg = compose(
        "preset=debug",
        "env=metaworld_drawer_open",  # the data was collected in button-press: the same 4-d actions
        "env.image_size=32",
        f"data.target_dir={data['target']}",
        f"data.source_dir={data['source']}",
        f"run_dir={tmp_path / 'run'}",
        "eval.record=0",
        "eval.imagined_video=false",
        "stop_after=0",
    )
    with pytest.warns(UserWarning, match=r"collected in 'metaworld/button-press', but the run evaluates in"):
        train(cfg)
