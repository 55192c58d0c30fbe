"""What a run does when something goes wrong around the training loop: a run folder it cannot write (found
before any cache is built), a checkpoint holding the weights the divergence guard refused (set aside), a
signal during the final evaluation (turned into an exception the run reports)."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Iterator
from pathlib import Path

from veorl_torchrl.trainers.checkpoint import load_checkpoint, previous_checkpoint

__all__ = ["Interrupted", "check_run_folder_writable", "demote_wrecked_checkpoint", "signals_interrupt"]


def check_run_folder_writable(run_dir: str | os.PathLike) -> Path:
    """Create ``run_dir`` if needed and check that a file can be written there; a :class:`PermissionError` (or
    other OSError) naming ``run_dir`` and the fix otherwise."""
    folder = Path(run_dir)
    probe = folder / f".write_check.{os.getpid()}"
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as err:
        raise type(err)(
            err.errno,
            f"run_dir={str(folder)!r} is not writable ({err.strerror}); fix the folder's permissions or choose "
            "another run_dir",
            err.filename,
        ) from err
    return folder


def demote_wrecked_checkpoint(path: Path, saved: int | None, diverged: int) -> str:
    """Keep a resume off weights the guard refused: the checkpoint of the update just before the diverged one
    holds the weights that gave the refused loss, so it becomes ``checkpoint.diverged.pt`` and the kept previous
    one (``checkpoint.keep_previous``) takes its place. Returns where a resume starts, in words."""
    if saved is None:
        return "no checkpoint was written yet: the same command starts over"
    if saved < diverged - 1:
        return f"a resume starts from the checkpoint of update {saved} ({path})"
    previous = previous_checkpoint(path)
    if not previous.is_file():
        return (
            f"the checkpoint of update {saved} ({path}) holds the weights that gave this loss and no earlier one was "
            "kept (checkpoint.keep_previous=false): resume from it with a much lower learning rate, or start over"
        )
    os.replace(path, path.with_name(f"{path.stem}.diverged{path.suffix}"))
    os.replace(previous, path)
    update = load_checkpoint(path)["position"]["update"]
    return (
        f"the checkpoint of update {saved}, which holds the weights that gave this loss, is now "
        f"{path.stem}.diverged{path.suffix}; a resume starts from the one before it (update {update}, {path})"
    )


class Interrupted(Exception):
    """A SIGINT/SIGTERM during the final evaluation."""


@contextlib.contextmanager
def signals_interrupt() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` inside the block (the final evaluation, which is not
    checkpointed mid-way), so that the run can say so in ``metrics.json`` instead of dying silently."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def on_signal(signum, frame):
        raise Interrupted(f"signal {signum}")

    previous = {signum: signal.signal(signum, on_signal) for signum in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
