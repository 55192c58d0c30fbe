"""Every error of ``veorl <command>`` ends in one line on stderr, ``veorl <command>: <message>``, and exit status 1:
wrong types, unknown keys, options, envs and image sizes fail in the config checks (no env or dataset is built);
other errors name their type; ``--debug`` or ``HYDRA_FULL_ERROR=1`` add the traceback."""

from __future__ import annotations

import errno
import os

import pytest

from veorl_torchrl import commands
from veorl_torchrl.cli import USAGE, main
from veorl_torchrl.trainers.checkpoint import CheckpointMismatch


@pytest.fixture(autouse=True)
def no_envs(monkeypatch):
    """Building an env fails the test: every error here must come from the config checks."""
    import veorl_torchrl.collection.collect as collect
    import veorl_torchrl.envs.registry as registry
    import veorl_torchrl.trainers.run as run

    def refuse(*args, **kwargs):
        raise AssertionError("an env was built")

    for module, name in [(registry, "make_gym_env"), (registry, "make_torchrl_env"), (collect, "make_gym_env")]:
        monkeypatch.setattr(module, name, refuse)
    monkeypatch.setattr(run, "make_torchrl_env", refuse, raising=False)
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)


def _fails(capsys, *args: str) -> str:
    """Run ``veorl *args``; assert exit status 1, one ``veorl <command>: `` message and no traceback; the message."""
    assert main(list(args)) == 1
    out = capsys.readouterr()
    prefix = f"veorl {args[0]}: "
    assert out.err.startswith(prefix) and out.err.count(prefix) == 1, out.err
    assert "Traceback" not in out.err
    return out.err[len(prefix) :].rstrip("\n")


def _raise_in_train(monkeypatch, err: BaseException) -> None:
    def train_run(cfg):
        raise err

    monkeypatch.setattr(commands, "train_run", train_run)


@pytest.mark.parametrize(
    ("override", "line"),
    [
        ("data.batch_size=abc", "data.batch_size='abc': expected an int."),
        ("algorithm.behavior.gamma=fast", "algorithm.behavior.gamma='fast': expected a number."),
        ("model.discount_head=maybe", "model.discount_head='maybe': expected a bool (true or false)."),
        ("model.decoder_kernels=5", "model.decoder_kernels=5: expected a list of ints or null."),
    ],
)
def test_a_wrong_type_override_names_the_key_the_value_and_the_type(capsys, tmp_path, override, line):
    assert _fails(capsys, "train", override, f"run_dir={tmp_path}") == line


def test_an_unknown_key_suggests_the_close_ones(capsys, tmp_path):
    message = _fails(capsys, "train", "data.batch_sise=8", f"run_dir={tmp_path}")
    assert message.startswith("data.batch_sise: no such key; did you mean data.batch_size")


def test_an_unknown_config_group_option_lists_the_options(capsys):
    message = _fails(capsys, "train", "env=metaworld_button")
    assert message.startswith("env=metaworld_button: no such option in the config group 'env'")
    assert "did you mean metaworld_button_press" in message and "synthetic_reach_sparse" in message
    assert "\n" not in message and "search path" not in message


@pytest.mark.parametrize(
    ("args", "parts"),
    [
        (["train", "env.name=metaworld/nope-v3"], ["env.name='metaworld/nope-v3'", "close matches"]),
        (["train", "env.name=crafter/harvest_wood"], ["env.name='crafter/harvest_wood'", "harvest_log"]),
        (["train", "env.name=carla"], ["unknown benchmark 'carla'", "'metaworld/<task>'"]),
        (["collect", "env=metaworld/nope"], ["env='metaworld/nope'", "unknown Meta-World task"]),
        (["collect", "env=synthetic/push"], ["env='synthetic/push'", "reach-sparse"]),
        (["collect", "env=nope"], ["env='nope': unknown benchmark"]),
    ],
)
def test_an_unknown_env_or_task_fails_before_any_env_is_built(capsys, tmp_path, args, parts):
    where = "run_dir" if args[0] == "train" else "out_dir"
    message = _fails(capsys, *args, f"{where}={tmp_path / 'out'}")
    assert all(part in message for part in parts), message
    assert not (tmp_path / "out").exists()


def test_an_image_size_the_decoder_cannot_make_fails_the_config_check(capsys, tmp_path):
    message = _fails(capsys, "train", "env.image_size=48", f"run_dir={tmp_path / 'run'}")
    assert message.startswith("env.image_size=48: ") and "32, 36, 61, 62, 64" in message
    assert "model.decoder_kernels=[4,4,4,6]" in message and not (tmp_path / "run").exists()


def test_a_multi_line_message_is_shown_whole(capsys, monkeypatch, tmp_path):
    text = (
        "checkpoint run/checkpoint.pt was written with another config; these fields differ:\n"
        "  optim.model_lr: checkpoint 0.0003, now 0.5\n  seed: checkpoint 0, now 1\n"
        "Resume with the same settings, or start a new run in another run_dir."
    )
    _raise_in_train(monkeypatch, CheckpointMismatch(text))
    assert _fails(capsys, "train", f"run_dir={tmp_path}") == text


def test_a_user_error_is_its_message_and_another_error_names_its_type(capsys, monkeypatch, tmp_path):
    _raise_in_train(monkeypatch, ValueError("data.batch_size=9 does not fit"))
    assert _fails(capsys, "train", f"run_dir={tmp_path}") == "data.batch_size=9 does not fit"
    _raise_in_train(monkeypatch, KeyError("stoch"))
    assert _fails(capsys, "train", f"run_dir={tmp_path}") == "KeyError: 'stoch' (run with --debug for the traceback)"


@pytest.mark.parametrize("how", ["flag", "env"])
def test_debug_prints_the_traceback_before_the_line(capsys, monkeypatch, tmp_path, how):
    _raise_in_train(monkeypatch, KeyError("stoch"))
    if how == "env":
        monkeypatch.setenv("HYDRA_FULL_ERROR", "1")
    args = ["train", f"run_dir={tmp_path}"] + (["--debug"] if how == "flag" else [])
    assert main(args) == 1
    err = capsys.readouterr().err
    assert err.startswith("Traceback") and "in train_run" in err
    assert err.rstrip("\n").splitlines()[-1] == "veorl train: KeyError: 'stoch' (run with --debug for the traceback)"


def test_an_interrupt_exits_130_with_a_short_line(capsys, monkeypatch, tmp_path):
    _raise_in_train(monkeypatch, KeyboardInterrupt())
    assert main(["train", f"run_dir={tmp_path}"]) == 130
    assert capsys.readouterr().err == "veorl train: interrupted\n"


def test_a_permission_error_names_its_path(capsys, monkeypatch, tmp_path):
    path = tmp_path / "run" / "checkpoint.pt"
    _raise_in_train(monkeypatch, PermissionError(errno.EACCES, os.strerror(errno.EACCES), str(path)))
    message = _fails(capsys, "train", f"run_dir={tmp_path / 'run'}")
    assert message.startswith(f"permission denied: {path} (check the folder's permissions") and "Errno" not in message


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_a_read_only_run_dir_is_one_line_naming_it(capsys, tmp_path):
    folder = tmp_path / "read_only"
    folder.mkdir()
    folder.chmod(0o500)
    try:
        message = _fails(capsys, "train", "preset=debug", "env=synthetic_reach", f"run_dir={folder / 'run'}")
    finally:
        folder.chmod(0o700)
    assert str(folder / "run") in message and not (folder / "run").exists()


def test_analyze_and_the_options_report_errors_the_same_way(capsys, tmp_path):
    assert "no checkpoint.pt" in _fails(capsys, "analyze", str(tmp_path / "no_run"))
    assert "no train.yaml there" in _fails(capsys, "train", f"--config-dir={tmp_path}")


def test_debug_is_documented():
    assert "--debug" in USAGE and "HYDRA_FULL_ERROR=1" in USAGE


def test_debug_is_in_the_command_help(capsys):
    assert main(["train", "--help"]) == 0
    assert "  --debug " in capsys.readouterr().out
