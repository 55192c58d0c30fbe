"""One training per run folder: an exclusive lock held for the whole ``veorl train`` run.

Two trainings writing one run folder would overwrite each other's checkpoints, history and report. The lock is an
OS file lock (``filelock``) on ``<run_dir>/.train.lock``, released by the OS when the process ends however it ends
(a ``kill -9`` included), so a crashed run never leaves the folder locked. Next to it, ``.train.owner.json`` names
the process holding it (pid, host, start time); a second training on the folder fails at once with that name.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import time
from collections.abc import Iterator
from pathlib import Path

from filelock import FileLock, Timeout

__all__ = ["LOCK_FILE", "OWNER_FILE", "RunFolderBusy", "hold_run_folder"]

LOCK_FILE, OWNER_FILE = ".train.lock", ".train.owner.json"


class RunFolderBusy(RuntimeError):
    """Another process is training in this run folder."""


def _owner(run_dir: Path) -> str:
    try:
        owner = json.loads((run_dir / OWNER_FILE).read_text())
        return f"process {owner['pid']} on {owner['host']} (started {owner['started']})"
    except (OSError, ValueError, KeyError):
        return "another process (its owner file is not readable yet)"


@contextlib.contextmanager
def hold_run_folder(run_dir: str | Path) -> Iterator[None]:
    """Hold ``run_dir``'s training lock inside the block.

    Raises:
        RunFolderBusy: another training holds it (naming the folder and that process).
    """
    run_dir = Path(run_dir)
    lock = FileLock(str(run_dir / LOCK_FILE), timeout=0)
    try:
        lock.acquire()
    except Timeout:
        raise RunFolderBusy(
            f"run_dir={str(run_dir)!r} is being trained by {_owner(run_dir)}; wait for it to finish, stop it, or "
            "train into another run_dir (run_dir=...)."
        ) from None
    try:
        owner = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%d %H:%M:%S")}
        (run_dir / OWNER_FILE).write_text(json.dumps(owner))
        yield
    finally:
        with contextlib.suppress(OSError):
            (run_dir / OWNER_FILE).unlink()
        lock.release()
