"""Atomic training checkpoints that load with ``torch.load(weights_only=True)``.

A checkpoint is a plain dict of tensors, numbers, strings, lists and dicts: module and optimizer state dicts,
the position in the schedule, the random-number states (torch, numpy, Python and each replay buffer's
generator) and the run history as JSON text. It is written to a temporary file in the same folder, flushed to
disk and renamed over the old one, so a crash never leaves a half-written checkpoint. Loading compares the saved
resolved config with the current one and refuses a mismatch, naming the fields.
"""

from __future__ import annotations

import json
import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from veorl_torchrl.atomic_files import atomic_path
from veorl_torchrl.config import RESUMABLE_FIELDS, config_diff

__all__ = ["CheckpointMismatch", "load_checkpoint", "rng_state", "save_checkpoint", "set_rng_state"]

FORMAT = 1


class CheckpointMismatch(ValueError):
    """The checkpoint was written by a run with another config (or format)."""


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


def save_checkpoint(path: str | os.PathLike, state: dict[str, Any], config: dict) -> Path:
    """Write ``state`` plus the resolved ``config`` to ``path`` atomically; returns the path."""
    payload = {"format": FORMAT, "config": json.dumps(config, sort_keys=True), **state}
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    return Path(path)


def load_checkpoint(
    path: str | os.PathLike, config: dict | None = None, *, ignore: tuple[str, ...] = RESUMABLE_FIELDS
) -> dict[str, Any]:
    """Load a checkpoint with ``weights_only=True``; if ``config`` is given, refuse one written with another
    (fields under ``ignore`` may differ).

    Raises:
        FileNotFoundError: no file at ``path``.
        CheckpointMismatch: another format, or config fields that differ (listed with both values).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist.")
    state = torch.load(path, map_location="cpu", weights_only=True)
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        found = state.get("format") if isinstance(state, dict) else type(state).__name__
        raise CheckpointMismatch(f"checkpoint {path} has format {found!r}; this version reads {FORMAT}.")
    saved = json.loads(state["config"])
    state["config"] = saved
    if config is not None:
        diff = config_diff(saved, config, ignore=ignore)
        if diff:
            lines = "\n".join(f"  {k}: checkpoint {a!r}, now {b!r}" for k, (a, b) in diff.items())
            raise CheckpointMismatch(
                f"checkpoint {path} was written with another config; these fields differ:\n{lines}\n"
                "Resume with the same settings, or start a new run in another run_dir."
            )
    return state
