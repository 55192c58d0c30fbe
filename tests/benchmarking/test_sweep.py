"""``veorl train -m``: the sweep's runs are the cartesian product of its values, each in <run_dir>/<k> with its
overrides; a failed run is reported and tried again, finished ones are skipped; another sweep in the folder, a
sweep without run_dir and a bad override are refused before anything runs."""

from __future__ import annotations

import json
import sys
import textwrap

import pytest

from veorl_torchrl.benchmarking.sweep import expand_sweep, run_sweep

FAKE = textwrap.dedent(
    """
    import json, pathlib, sys
    options = dict(a.split("=", 1) for a in sys.argv[2:] if "=" in a)
    run_dir = pathlib.Path(options["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "calls", "a") as f:
        f.write(" ".join(sys.argv[1:]) + "\\n")
    print("fake", *sys.argv[1:])
    if options.get("seed") == "1" and options.get("fail") == "yes":
        sys.exit(2)
    (run_dir / "metrics.json").write_text(json.dumps({"status": "finished"}))
    """
)


def test_the_runs_are_the_cartesian_product_in_the_order_given():
    assert expand_sweep(["seed=0,1", "preset=debug", "+x=a,b"]) == [
        ["seed=0", "preset=debug", "+x=a"], ["seed=0", "preset=debug", "+x=b"],
        ["seed=1", "preset=debug", "+x=a"], ["seed=1", "preset=debug", "+x=b"],
    ]  # fmt: skip
    assert expand_sweep(["model.units=range(1,3)"]) == [["model.units=1"], ["model.units=2"]]
    with pytest.raises(ValueError, match=r"'seed=\[': hydra cannot parse"):
        expand_sweep(["seed=["])


def test_a_sweep_runs_each_combination_skips_finished_and_retries_failed(tmp_path, capsys):
    script = tmp_path / "fake.py"
    script.write_text(FAKE)
    command = (sys.executable, str(script))
    root = tmp_path / "sweep"
    seen = []
    overrides = ["seed=0,1", "fail=yes", f"run_dir={root}"]
    records = run_sweep(overrides, workers=2, command=command, validate=seen.append)
    assert [(r["index"], r["status"], r["overrides"]) for r in records] == [
        (0, "finished", ["seed=0", "fail=yes"]), (1, "failed", ["seed=1", "fail=yes"])
    ]  # fmt: skip
    assert len(seen) == 2 and all(job[-1] == f"run_dir={root / '0'}" for job in seen)  # every run validated first
    assert (root / "0" / "calls").read_text() == f"train seed=0 fail=yes run_dir={root / '0'}\n"
    assert "fake train seed=1" in (root / "1" / "train.log").read_text()
    saved = json.loads((root / "sweep.json").read_text())
    assert [r["status"] for r in saved["runs"]] == ["finished", "failed"]
    again = run_sweep(overrides, command=command)
    assert [(r["skipped"], r["status"]) for r in again] == [(True, "finished"), (False, "failed")]
    assert len((root / "0" / "calls").read_text().splitlines()) == 1  # not run again
    assert len((root / "1" / "calls").read_text().splitlines()) == 2  # tried again
    with pytest.raises(ValueError, match=r"holds another sweep"):
        run_sweep(["seed=0,1,2", f"run_dir={root}"], command=command)
    with pytest.raises(ValueError, match=r"needs run_dir="):
        run_sweep(["seed=0,1"], command=command)


def test_the_cli_refuses_a_bad_sweep_before_running(tmp_path, capsys):
    from veorl_torchrl.cli import main

    root = tmp_path / "sweep"
    assert main(["train", "-m", "preset=debug", "seed=0,1", "schedule.ban_updatez=3", f"run_dir={root}"]) == 1
    assert "schedule.ban_updatez: no such key" in capsys.readouterr().err
    assert not root.exists()
    assert main(["train", "-m", "seed=0,1", f"run_dir={root}", "--workers", "0"]) == 1
    assert "--workers '0': expected an integer >= 1." in capsys.readouterr().err


def test_the_sweep_options_are_taken_out_of_the_command_line_in_either_form():
    from veorl_torchrl.benchmarking.sweep import SweepOptions, split_sweep_options
    from veorl_torchrl.config import ConfigError

    args = ["seed=0,1", "--workers", "2", "--launcher=submitit-local", "--launcher-opt", "a=1", "run_dir=r",
            "--launcher-opt=b=x"]  # fmt: skip
    options, kept = split_sweep_options(args)
    assert options == SweepOptions(2, "submitit-local", ("a=1", "b=x")) and kept == ["seed=0,1", "run_dir=r"]
    assert split_sweep_options(["seed=0"]) == (SweepOptions(), ["seed=0"])
    with pytest.raises(ConfigError, match="--launcher-opt needs a value"):
        split_sweep_options(["seed=0", "--launcher-opt"])
    with pytest.raises(ConfigError, match=r"--launcher 'slurm': choose one of local, "):
        split_sweep_options(["--launcher", "slurm"])
