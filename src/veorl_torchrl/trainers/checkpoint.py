"""Atomic training checkpoints that load with ``torch.load(weights_only=True)``.

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts: module and optimizer state dicts,
the position in the schedule, the random-number states (torch, numpy, Python and each replay buffer's
generator) and the run history as JSON text. It is written to a temporary file in the same folder, flushed to
disk and renamed over the old one, so a crash never leaves a half-written checkpoint; with ``keep_previous`` the
one it replaces stays as ``<name>.prev.pt`` (a fallback if the newest is damaged later). Loading compares the
saved resolved config with the current one and refuses a mismatch, naming the fields; a file that cannot be read
(truncated, corrupt, not a checkpoint) is refused naming the file and the choices.
"""

from __future__ import annotations

import json
import os
import pickle
import random
import shutil
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from veorl_torchrl.atomic_files import atomic_path
from veorl_torchrl.config_resume import RESUMABLE_FIELDS, config_diff, schema_defaults

__all__ = [
    "CheckpointCorrupt",
    "CheckpointMismatch",
    "load_checkpoint",
    "previous_checkpoint",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
]

FORMAT = 1


class CheckpointMismatch(ValueError):
    """The checkpoint was written by a run with another config (or format)."""


class CheckpointCorrupt(CheckpointMismatch):
    """The checkpoint file cannot be read: truncated, corrupt, or not a checkpoint."""


def previous_checkpoint(path: str | os.PathLike) -> Path:
    """Where ``save_checkpoint(..., keep_previous=True)`` keeps the checkpoint it replaced: ``<stem>.prev.pt``."""
    path = Path(path)
    return path.with_name(f"{path.stem}.prev{path.suffix}")


def rng_state() -> dict[str, Any]:
    """The global torch (CPU and, when present, every CUDA device), numpy and Python random states, as
    weights-only-loadable values."""
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    version, internal, gauss_py = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "kind": str(kind),
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "gauss": float(gauss),
        },
        "python": {"version": int(version), "internal": list(internal), "gauss": gauss_py},
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` returned."""
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    p = state["python"]
    random.setstate((p["version"], tuple(p["internal"]), p["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save_checkpoint(
    path: str | os.PathLike, state: dict[str, Any], config: dict, *, keep_previous: bool = False
) -> Path:
    """Write ``state`` plus the resolved ``config`` to ``path`` atomically; returns the path.

    ``keep_previous``: once the new file is complete, the one at ``path`` (if any) becomes
    :func:`previous_checkpoint` (atomically, a hard link where the file system allows, else a copy) before the
    new one replaces it; ``path`` itself is never missing.
    """
    path = Path(path)
    payload = {"format": FORMAT, "config": json.dumps(config, sort_keys=True), **state}
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            torch.save(payload, f)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous and path.is_file():
            with atomic_path(previous_checkpoint(path)) as prev_tmp:
                try:
                    os.link(path, prev_tmp)
                except OSError:
                    shutil.copy2(path, prev_tmp)
    return path


def _read(path: Path) -> Any:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        if "weights only" not in str(err).lower() or not zipfile.is_zipfile(path):  # garbage, not a refusal
            raise _unreadable(path, err) from err
        raise CheckpointCorrupt(
            f"checkpoint {path} holds objects other than tensors and plain values, which a VeoRL checkpoint never "
            "does (another program's file, or one from an untrusted source); refused. Delete it or choose "
            "another run_dir."
        ) from err
    except Exception as err:  # truncated zip, not a torch file: all "cannot be read"
        raise _unreadable(path, err) from err


def _unreadable(path: Path, err: BaseException) -> CheckpointCorrupt:
    """A :class:`CheckpointCorrupt` naming the file, the reason and the choices (the previous one if kept)."""
    reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
    previous = previous_checkpoint(path)
    choices = [f"start over: delete {path} (or choose another run_dir)"]
    if previous.is_file() and previous != path:
        choices.insert(0, f"resume from the previous checkpoint: mv {previous} {path}")
    return CheckpointCorrupt(
        f"checkpoint {path} cannot be read ({type(err).__name__}: {reason[:200]}); it is truncated or corrupt. "
        "Choices: " + "; or ".join(choices) + "."
    )


def load_checkpoint(
    path: str | os.PathLike,
    config: dict | None = None,
    *,
    ignore: tuple[str, ...] = RESUMABLE_FIELDS,
    fix: str = "Resume with the same settings, or start a new run in another run_dir.",
) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; if ``config`` is given, refuse one written with another
    (fields under ``ignore`` may differ).

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointMismatch: another format, or config fields that differ (listed with both values).
        CheckpointCorrupt: the file cannot be read (the message names the previous checkpoint if one is kept).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist.")
    state = _read(path)
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointMismatch(f"checkpoint {path} has format {found!r}; this version reads {FORMAT}.")
    saved = json.loads(state["config"])
    state["config"] = saved
    if config is not None:
        diff = config_diff(saved, config, ignore=ignore, defaults=schema_defaults())
        if diff:
            lines = "\n".join(f"  {k}: checkpoint {a!r}, now {b!r}" for k, (a, b) in diff.items())
            raise CheckpointMismatch(
                f"checkpoint {path} was written with another config; these fields differ:\n{lines}\n{fix}"
            )
    return state
