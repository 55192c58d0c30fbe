"""One training per run folder: a second training on a folder in use fails at once, naming the process, and
touches nothing; the lock goes with its process however that process ends."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from veorl_torchrl.trainers.run_lock import LOCK_FILE, OWNER_FILE, RunFolderBusy, hold_run_folder

_HOLDER = """
import sys, time
from pathlib import Path
from veorl_torchrl.trainers.run_lock import hold_run_folder
with hold_run_folder(sys.argv[1]):
    Path(sys.argv[2]).write_text("held")
    time.sleep(120)
"""


def _holder(run_dir: Path, tmp_path: Path) -> subprocess.Popen:
    ready = tmp_path / "ready"
    proc = subprocess.Popen([sys.executable, "-c", _HOLDER, str(run_dir), str(ready)])
    deadline = time.time() + 60
    while not ready.exists():
        assert proc.poll() is None and time.time() < deadline, "the holder process did not take the lock"
        time.sleep(0.05)
    return proc


def test_a_second_holder_is_refused_with_the_owner_named_and_the_lock_dies_with_its_process(tmp_path):
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    proc = _holder(run_dir, tmp_path)
    try:
        with pytest.raises(RunFolderBusy, match=rf"run_dir=.*run' is being trained by process {proc.pid} on "):
            with hold_run_folder(run_dir):
                pass
    finally:
        os.kill(proc.pid, signal.SIGKILL)  # no clean-up runs: the OS releases the lock
        proc.wait()
    with hold_run_folder(run_dir):  # free again, and the stale owner file is replaced by ours
        assert f'"pid": {os.getpid()}' in (run_dir / OWNER_FILE).read_text()
    assert not (run_dir / OWNER_FILE).exists() and (run_dir / LOCK_FILE).exists()


@pytest.mark.parametrize("entry", ["train", "cli"])
def test_train_on_a_folder_in_use_fails_before_touching_it(entry, tmp_path, capsys):
    import hydra

    from veorl_torchrl.cli import main
    from veorl_torchrl.config import config_dir, register_configs, to_train_config
    from veorl_torchrl.trainers.run import train

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    (run_dir / "checkpoint.pt").write_bytes(b"the running training's checkpoint")
    proc = _holder(run_dir, tmp_path)
    try:
        if entry == "train":
            register_configs()
            with hydra.initialize_config_dir(config_dir=str(config_dir()), version_base=None):
                cfg = to_train_config(hydra.compose("train", overrides=["preset=debug", f"run_dir={run_dir}"]))
            with pytest.raises(RunFolderBusy, match=f"process {proc.pid}"):
                train(cfg)
        else:
            assert main(["train", "preset=debug", f"run_dir={run_dir}"]) == 1
            err = capsys.readouterr().err
            assert f"is being trained by process {proc.pid}" in err and "Traceback" not in err
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert sorted(p.name for p in run_dir.iterdir()) == [LOCK_FILE, OWNER_FILE, "checkpoint.pt"]
    assert (run_dir / "checkpoint.pt").read_bytes() == b"the running training's checkpoint"
