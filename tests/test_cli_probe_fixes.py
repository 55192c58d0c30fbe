"""Fixes of a CLI probe: every error of ``veorl <command>`` is one line naming the key (or the option), the value
and the fix, with exit status 1, and a refused command loses nothing and writes nothing.

Covered: unknown keys of collect / make-source / demo list their own keys; wrong-type values of those commands;
fewer episodes (clips) than the folder holds; hydra syntax errors, unknown options and an override without a key;
``policy_kwargs`` / ``env_kwargs`` checked against the factories before anything is written, and a folder left
with a metadata.json but no episode by a failed start; a file where a folder is expected (``data.cache_dir``,
``out_dir``, ``analyze --out``); analyze's option names; argparse errors as one line; a hand-edited
``action_space``."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

from veorl_torchrl.cli import main
from veorl_torchrl.collection.collect import CollectConfig, collect_dataset
from veorl_torchrl.config import ConfigError, TrainConfig
from veorl_torchrl.data.cache import ActionBounds, CacheDirError, load_cache
from veorl_torchrl.data.dataset_dir import episode_path, read_metadata, write_metadata
from veorl_torchrl.data.episodes import write_episode
from veorl_torchrl.trainers.build import check_inputs

COLLECT = ["collect", "env=synthetic/reach", "recipe=random", "image_size=32", "max_steps=5"]
SOURCE = ["make-source", "benchmark=synthetic", "image_size=32", "clip_length=6", "min_length=3"]


@pytest.fixture(autouse=True)
def _no_full_error(monkeypatch):
    monkeypatch.delenv("HYDRA_FULL_ERROR", raising=False)


def _fails(capsys, *args: str) -> str:
    """Run ``veorl *args``; assert exit status 1 and one line ``veorl <command>: ...`` (no traceback); the message."""
    assert main(list(args)) == 1
    err = capsys.readouterr().err
    prefix = f"veorl {args[0]}: "
    lines = err.rstrip("\n").splitlines()
    assert lines[-1].startswith(prefix) and err.count(prefix) == 1, err
    assert "Traceback" not in err
    return lines[-1][len(prefix) :]


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# ------------------------------------------------------------------ 1. unknown keys of the command configs


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (COLLECT + ["episode=3"], "episode: no such key; did you mean episodes?"),
        (COLLECT + ["+episode=3"], "episode: no such key; did you mean episodes?"),
        (
            COLLECT + ["episodes=2", "env_kwargs.success_radius=1"],
            "env_kwargs.success_radius: no such key (env_kwargs is empty); add it with "
            "+env_kwargs.success_radius=<value>.",
        ),
        (SOURCE + ["clip=3"], "clip: no such key; did you mean clips?"),
    ],
)
def test_an_unknown_key_of_collect_or_make_source_names_its_own_keys(capsys, tmp_path, args, expected):
    out = tmp_path / "out"
    message = _fails(capsys, *args, f"out_dir={out}")
    assert message == expected
    assert not out.exists()


def test_an_unknown_key_without_close_match_lists_the_commands_keys(capsys, tmp_path):
    message = _fails(capsys, *COLLECT, "bogus=1", f"out_dir={tmp_path / 'o'}")
    assert message.startswith("bogus: no such key; the keys of the config are env, recipe, episodes, out_dir")
    assert "policy_kwargs" in message and "model" not in message and "stop_after" not in message
    message = _fails(capsys, *SOURCE, "bogus=1", f"out_dir={tmp_path / 'o'}")
    assert message.startswith("bogus: no such key; the keys of the config are benchmark, clips, clip_length")
    assert "model" not in message
    message = _fails(capsys, "demo", "collect.episode=3")
    assert message == "collect.episode: no such key; did you mean collect.episodes?"


# ------------------------------------------------------------------ 2. wrong types


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (COLLECT + ["episodes=abc"], "episodes='abc': expected an int."),
        (COLLECT + ["episodes=2.5"], "episodes=2.5: expected an int."),
        (COLLECT + ["episodes="], "episodes='': expected an int."),
        (COLLECT + ["episodes=2", "image_size=abc"], "image_size='abc': expected an int."),
        (COLLECT + ["episodes=2", "workers=abc"], "workers='abc': expected an int."),
        (COLLECT + ["episodes=2", "max_steps=abc"], "max_steps='abc': expected an int or null."),
        (COLLECT + ["episodes=2", "seed=true"], "seed=True: expected an int."),
        (SOURCE + ["clips=abc"], "clips='abc': expected an int."),
        (SOURCE + ["clips=2", "clip_length=abc"], "clip_length='abc': expected an int."),
        (SOURCE + ["clips=2", "image_size=abc"], "image_size='abc': expected an int."),
    ],
)
def test_a_wrong_type_names_the_key_and_the_type_and_writes_nothing(capsys, tmp_path, args, expected):
    out = tmp_path / "out"
    assert _fails(capsys, *args, f"out_dir={out}") == expected
    assert not out.exists()


def test_a_wrong_type_in_the_python_api_is_refused_before_the_metadata(tmp_path):
    cfg = CollectConfig(env="synthetic/reach", recipe="random", episodes=2.5, out_dir=str(tmp_path / "o"))
    with pytest.raises(ConfigError, match=r"^episodes=2\.5: expected an int\.$"):
        collect_dataset(cfg, progress=False)
    assert not (tmp_path / "o").exists()


def test_a_number_for_a_string_key_says_how_to_quote_it(capsys, tmp_path):
    message = _fails(capsys, *COLLECT, "episodes=1", "out_dir=123")
    assert message == "out_dir=123: expected a string. Quote it to pass it as a string: \"out_dir='123'\"."


def test_demo_names_its_keys_with_their_group(capsys, tmp_path):
    message = _fails(capsys, "demo", f"root={tmp_path}", "collect.episodes=abc")
    assert message == "collect.episodes='abc': expected an int."
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("override", "expected"),
    [
        (
            "train.schedule.ban_updatez=3",
            "train.schedule.ban_updatez: no such key; did you mean train.schedule.ban_updates?",
        ),
        ("train.schedule.ban_updates=abc", "train.schedule.ban_updates='abc': expected an int."),
        ("train.schedule.ban_updates=-1", "train.schedule.ban_updates=-1 must be >= 0."),
        ("train.seedz=1", "train.seedz: no such key; did you mean train.seed?"),  # a top-level key too
        (  # values and file names keep their spelling
            "train.init.from_run=checkpoint.pt train.init.ban_from=eval.json",
            "train.init.from_run='checkpoint.pt' loads every module, the BAN included, and train.init.ban_from="
            "'eval.json' loads the BAN again; set one of them (train.init.ban_from=null).",
        ),
    ],
)
def test_demo_names_the_training_keys_with_the_train_prefix_before_collecting(capsys, tmp_path, override, expected):
    assert _fails(capsys, "demo", f"root={tmp_path}", *override.split()) == expected
    assert not any(tmp_path.iterdir())  # refused before the datasets


@pytest.mark.parametrize(
    ("message", "expected"),
    [
        ("init.from_run=checkpoint.pt: no such file", "train.init.from_run=checkpoint.pt: no such file"),
        ("a folder without checkpoint.pt (it holds checkpoint.prev.pt)", None),
        ("eval.out='eval.json' and model.pt in data/target", "train.eval.out='eval.json' and model.pt in data/target"),
        ("env=metaworld_soccer: no such option in the config group 'env'", "train.env=metaworld_soccer: no such "
         "option in the config group 'env'"),
        ("online.buffer_start=offline needs online.workers<=2", "train.online.buffer_start=offline needs "
         "train.online.workers<=2"),
        ("seedz: no such key; did you mean seed, stop_after?", "train.seedz: no such key; did you mean train.seed, "
         "train.stop_after?"),
        ("use +env.kwargs.foo=1 in runs/demo/online.yaml", "use +train.env.kwargs.foo=1 in runs/demo/online.yaml"),
    ],
)  # fmt: skip
def test_train_prefix_names_keys_but_not_values_or_file_names(message, expected):
    from veorl_torchrl.cli import _train_prefixed

    assert _train_prefixed(message) == (message if expected is None else expected)


def test_demo_passes_added_training_keys_to_the_training_config(capsys, tmp_path):
    # hydra's own hint for a key of a free mapping is +train.env.kwargs.<key>=...: it reaches the training config
    assert main(["demo", f"root={tmp_path}", "+train.env.kwargs.camera_name=corner", "--print-config"]) == 0
    demo, train = capsys.readouterr().out.split("---\n")
    assert "camera_name" not in demo and OmegaConf.create(train).env.kwargs == {"camera_name": "corner"}
    assert not any(tmp_path.iterdir())


# ------------------------------------------------------------------ 3. fewer episodes than the folder holds


def test_collecting_fewer_episodes_into_a_dataset_is_refused_and_changes_nothing(capsys, tmp_path):
    out = tmp_path / "t"
    assert main([*COLLECT, "episodes=3", f"out_dir={out}", "progress=false"]) == 0
    capsys.readouterr()
    before = _snapshot(out)
    message = _fails(capsys, *COLLECT, "episodes=2", f"out_dir={out}", "progress=false")
    assert message.startswith(f"out_dir={str(out)!r} holds 3 episodes but episodes=2")
    assert "episodes=3 (or more) to resume or extend" in message and "another out_dir" in message
    assert _snapshot(out) == before
    assert main([*COLLECT, "episodes=4", f"out_dir={out}", "progress=false"]) == 0  # the fix: extend
    assert read_metadata(out)["statistics"]["episodes"] == 4


def test_building_fewer_source_clips_into_a_set_is_refused_and_changes_nothing(capsys, tmp_path):
    out = tmp_path / "s"
    assert main([*SOURCE, "clips=3", f"out_dir={out}", "progress=false"]) == 0
    capsys.readouterr()
    before = _snapshot(out)
    message = _fails(capsys, *SOURCE, "clips=2", f"out_dir={out}", "progress=false")
    assert message.startswith(f"out_dir={str(out)!r} holds 3 clips but clips=2")
    assert "clips=3 (or more)" in message and "another out_dir" in message
    assert _snapshot(out) == before


# ------------------------------------------------------------------ 4. hydra syntax, options, no key


def test_a_tilde_path_names_the_key_and_suggests_home(capsys):
    message = _fails(capsys, "train", "data.target_dir=~/data/t")
    assert message.startswith("data.target_dir='~/data/t': ")
    assert "absolute path" in message and "data.target_dir=$HOME/data/t" in message


def test_a_value_hydra_cannot_parse_names_the_key_and_suggests_quoting(capsys):
    message = _fails(capsys, "train", "seed=1", "data.target_dir=data/t(1)")
    assert message.startswith("data.target_dir='data/t(1)': hydra cannot parse this value (mismatched input '('")
    assert "quote it: \"data.target_dir='data/t(1)'\"" in message


def test_an_unknown_option_lists_the_options(capsys):
    message = _fails(capsys, "train", "--bogus")
    assert message.startswith("--bogus: unknown option; the options are ")
    for option in ("--debug", "--print-config", "--config-dir", "--help"):
        assert option in message


def test_an_override_without_a_key_says_so(capsys):
    assert _fails(capsys, "train", "=5") == "'=5': the override has no key; write key=value, e.g. seed=5."


# ------------------------------------------------------------------ 5. factory kwargs, a failed start


def test_an_unknown_policy_kwarg_is_refused_before_anything_is_written(capsys, tmp_path):
    out = tmp_path / "k"
    message = _fails(capsys, *COLLECT, "episodes=2", "+policy_kwargs.bogus=1", f"out_dir={out}")
    assert message.startswith("policy_kwargs ['bogus'] are not arguments of make_synthetic_policy; it accepts [")
    assert "action_noise_std" in message and not out.exists()
    assert main([*COLLECT, "episodes=2", f"out_dir={out}", "progress=false"]) == 0  # the corrected command


def test_a_wrong_type_env_kwarg_names_the_key_and_the_type(capsys, tmp_path):
    out = tmp_path / "k"
    message = _fails(capsys, *COLLECT, "episodes=2", "+env_kwargs.success_radius=abc", f"out_dir={out}")
    assert message == "env_kwargs.success_radius='abc': expected a number (an argument of make_synthetic_gym)."
    assert not out.exists()


def test_a_folder_with_metadata_but_no_episode_starts_afresh(capsys, tmp_path):
    out = tmp_path / "k"
    write_metadata(out, {"kind": "target", "status": "incomplete", "config": {"policy_kwargs": {"bogus": 1}}})
    assert main([*COLLECT, "episodes=2", f"out_dir={out}", "progress=false"]) == 0
    metadata = read_metadata(out)
    assert metadata["status"] == "complete" and metadata["config"]["policy_kwargs"] == {}
    assert metadata["statistics"]["episodes"] == 2


# ------------------------------------------------------------------ 6. a file where a folder is expected


def test_out_dir_a_file_is_refused_naming_it(capsys, tmp_path):
    file = tmp_path / "afile"
    file.write_text("x")
    message = _fails(capsys, *COLLECT, "episodes=2", f"out_dir={file}")
    assert message.startswith(f"out_dir={str(file)!r} is a file, but out_dir must be a folder")
    message = _fails(capsys, *COLLECT, "episodes=2", f"out_dir={file / 'sub'}")
    assert f"lies under the file {file}" in message
    message = _fails(capsys, *SOURCE, "clips=2", f"out_dir={file}")
    assert message.startswith(f"out_dir={str(file)!r} is a file")
    assert file.read_text() == "x"


def _target_set(root: Path, rows: int = 12, size: int = 8) -> Path:
    for i in range(2):
        data = {
            "image": np.zeros((rows, size, size, 3), np.uint8),
            "action": np.zeros((rows, 2), np.float32),
            "reward": np.zeros(rows, np.float32),
        }
        write_episode(episode_path(root, i), data)
    return root


def _train_config(target: Path, cache_dir: Path):
    cfg = OmegaConf.structured(TrainConfig)
    cfg.env.image_size = 8
    cfg.data.target_dir, cfg.data.source_dir, cfg.data.cache_dir = str(target), None, str(cache_dir)
    cfg.data.batch_length, cfg.data.window_length = 10, None
    cfg.algorithm.world_model.use_source = False
    cfg.algorithm.ban.mmd_weight = 0.0
    return cfg


@pytest.mark.parametrize("under", [False, True])
def test_a_cache_dir_that_is_a_file_names_the_key_the_value_and_the_fix(tmp_path, under):
    target = _target_set(tmp_path / "t")
    file = tmp_path / "afile"
    file.write_text("x")
    cache_dir = file / "sub" if under else file
    with pytest.raises(CacheDirError, match=f"{file} is a file"):
        load_cache(target, cache_dir=cache_dir, progress=False)
    with pytest.raises(ConfigError) as err:
        check_inputs(_train_config(target, cache_dir), progress=False)
    message = str(err.value)
    assert message.startswith(f"data.cache_dir={str(cache_dir)!r}: ") and "\n" not in message
    assert f"({file} is a file)" in message and "to a folder" in message and ".tmp-" not in message
    assert file.read_text() == "x"


def test_analyze_out_a_file_fails_before_any_work(capsys, monkeypatch, tmp_path):
    import veorl_torchrl.analysis.latent_behaviors as latent_behaviors

    def refuse(*args, **kwargs):
        raise AssertionError("the analysis started")

    monkeypatch.setattr(latent_behaviors, "analyze_run", refuse)
    file = tmp_path / "afile"
    file.write_text("x")
    message = _fails(capsys, "analyze", str(tmp_path / "run"), "--out", str(file))
    assert message == f"--out {str(file)!r} is a file; --out must be a folder (created if missing)."
    # ------------------------------------------------------------------ 7. analyze's option names
    message = _fails(capsys, "analyze", str(tmp_path / "run"), "--chunk-length", "0")
    assert message == "--chunk-length 0: expected an int >= 1 (the paper uses 4)."


def test_analyze_run_checks_its_arguments_before_the_checkpoint(tmp_path):
    from veorl_torchrl.analysis.latent_behaviors import analyze_run

    with pytest.raises(ValueError, match=r"chunk_length=0; expected an int >= 1 \(--chunk-length of veorl analyze"):
        analyze_run(tmp_path / "no_run", chunk_length=0)
    (tmp_path / "afile").write_text("x")
    with pytest.raises(ConfigError, match=r"out_dir='.*afile' \(--out of veorl analyze\) is a file"):
        analyze_run(tmp_path / "no_run", out_dir=tmp_path / "afile")


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["analyze"], "veorl analyze: the following arguments are required: run_dir; see veorl analyze --help"),
        (
            ["analyze", "r", "--seed", "abc"],
            "veorl analyze: argument --seed: invalid int value: 'abc'; see veorl analyze --help",
        ),
        (["benchmark"], "veorl benchmark: the following arguments are required: protocol; see veorl benchmark --help"),
    ],
)
def test_an_argparse_error_is_one_line_with_exit_status_2(capsys, args, expected):
    with pytest.raises(SystemExit) as exit_:
        main(args)
    assert exit_.value.code == 2
    assert capsys.readouterr().err == expected + "\n"


# ------------------------------------------------------------------ 8. a hand-edited action_space


@pytest.mark.parametrize(
    ("space", "field"), [("box", "'action_space'"), ({"low": "abc", "high": [1.0, 1.0]}, "'action_space.low'")]
)
def test_a_malformed_action_space_names_the_file_and_the_field(tmp_path, space, field):
    with pytest.raises(ValueError, match=f"metadata.json: field {field} is"):
        ActionBounds.from_metadata({"action_space": space})
    target = _target_set(tmp_path / "t")
    write_metadata(target, {"kind": "target", "action_space": space})
    before = (target / "metadata.json").read_text()
    with pytest.raises(ConfigError) as err:
        check_inputs(_train_config(target, tmp_path / "cache"), progress=False)
    message = str(err.value)
    assert message.startswith(f"data.target_dir={str(target)!r}: metadata.json: field {field}")
    assert "restore metadata.json" in message and "\n" not in message
    assert (target / "metadata.json").read_text() == before


def test_the_cli_reports_a_malformed_action_space_in_one_line(capsys, tmp_path):
    target = _target_set(tmp_path / "t", rows=60, size=32)
    metadata = {"kind": "target", "action_space": "box"}
    (target / "metadata.json").write_text(json.dumps(metadata))
    source = tmp_path / "s"
    shutil.copytree(target, source)
    (source / "metadata.json").unlink()
    message = _fails(
        capsys,
        "train",
        "env=synthetic_reach",
        "preset=debug",
        "env.image_size=32",
        f"data.target_dir={target}",
        f"data.source_dir={source}",
        f"run_dir={tmp_path / 'run'}",
        f"data.cache_dir={tmp_path / 'cache'}",
    )
    assert message.startswith(f"data.target_dir={str(target)!r}: metadata.json: field 'action_space' is 'box'")


def test_a_file_in_the_way_of_a_data_folder_names_its_key(tmp_path):
    from veorl_torchrl.trainers.build import _data_errors

    file = tmp_path / "afile"
    file.write_text("x")
    for cache_dir, key in ((str(file), "data.cache_dir"), (None, "data.target_dir")):
        with pytest.raises(ConfigError) as err, _data_errors("data.target_dir", tmp_path / "t", cache_dir):
            raise NotADirectoryError(20, "Not a directory", str(file / "x"))
        assert str(err.value).startswith(f"{key}=") and f"{file} is a file where a folder is needed" in str(err.value)


def test_analyze_names_its_dataset_options(capsys, tmp_path):
    from veorl_torchrl.analysis.latent_behaviors import analyze_run
    from veorl_torchrl.config import as_dict, to_train_config
    from veorl_torchrl.trainers.checkpoint import save_checkpoint

    data = {"target_dir": str(tmp_path / "moved_t"), "source_dir": str(tmp_path / "moved_s")}
    cfg = to_train_config({"data": data, "run_dir": str(tmp_path / "run")})
    save_checkpoint(tmp_path / "run" / "checkpoint.pt", {"modules": {"world_model": {}}}, as_dict(cfg))
    with pytest.raises(FileNotFoundError) as err:
        analyze_run(tmp_path / "run", progress=False)
    message = str(err.value)
    assert f"the run's target dataset (data.target_dir={data['target_dir']!r}) is not a folder here" in message
    assert "--target-dir DIR (veorl analyze) or target_dir=DIR (analyze_run)" in message
    message = _fails(capsys, "analyze", str(tmp_path / "run"), "--target-dir", "nope")
    assert message.startswith("analyze_run: --target-dir 'nope' (target_dir= in Python): no such directory")
    assert "data.target_dir=<folder>" not in message


# ------------------------------------------------------------------ warnings as one line


@pytest.mark.parametrize(("flag", "one_line"), [((), True), (("--debug",), False)])
def test_a_warning_is_one_line_naming_the_command_unless_debugging(flag, one_line):
    import subprocess
    import sys

    script = (
        "import warnings, veorl_torchrl.cli as cli\n"
        "cli._run = lambda command, rest: (warnings.warn('target dataset d: skipped 1 of 3'), 0)[1]\n"
        f"raise SystemExit(cli.main(['train', *{list(flag)!r}]))\n"
    )
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 0, proc.stderr
    if one_line:
        assert proc.stderr == "veorl train: warning: target dataset d: skipped 1 of 3\n"
    else:  # Python's own form: the file, the line and the category
        assert "UserWarning: target dataset d: skipped 1 of 3" in proc.stderr
