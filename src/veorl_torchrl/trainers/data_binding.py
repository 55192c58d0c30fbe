"""The data a run was trained on, tied to its checkpoint: a resume on changed target or source files is refused.

A fresh run records each cache's :attr:`~veorl_torchrl.data.cache.DatasetCache.fingerprint` (the file list with
sizes and modification times) in the trainer's checkpointed ``records["data"]``. A resume compares them with the
files now in ``data.target_dir`` / ``data.source_dir``: any file added, removed or changed is a
:class:`~veorl_torchrl.config.ConfigError` listing the changes, unless ``checkpoint.allow_data_change=true``, in
which case the resume goes on, the changes are noted in ``metrics.json`` and the new fingerprint is recorded.
"""

from __future__ import annotations

import json
from typing import Any

from veorl_torchrl.config import ConfigError
from veorl_torchrl.data.cache import DatasetCache
from veorl_torchrl.data.fingerprint import fingerprint_changes

__all__ = ["DATA_RECORD", "data_changes", "data_record", "saved_data_record"]

DATA_RECORD = "data"
"""The key of the fingerprints in the trainer's ``records``."""


def data_record(caches: dict[str, DatasetCache]) -> dict[str, dict]:
    """``{member: fingerprint}`` of a run's caches (what a fresh run records)."""
    return {member: cache.fingerprint for member, cache in caches.items()}


def saved_data_record(resume_state: dict[str, Any]) -> dict[str, dict] | None:
    """The fingerprints a checkpoint recorded (None for a checkpoint written before they were)."""
    return json.loads(resume_state.get("records", "{}")).get(DATA_RECORD)


def data_changes(
    saved: dict[str, dict] | None, caches: dict[str, DatasetCache], *, allow: bool, checkpoint: str
) -> list[str]:
    """Compare the fingerprints ``saved`` in ``checkpoint`` with ``caches``; returns the notes of an allowed
    change (empty when nothing changed, or nothing was saved).

    Raises:
        ConfigError: files were added, removed or changed and ``allow`` is False; the message lists them, with
            the config key of each data set and the two ways on.
    """
    if saved is None:
        return []
    lines = []
    for member in sorted(set(saved) | set(caches)):
        key = f"data.{member}_dir"
        if member not in caches or member not in saved:
            lines.append(f"{key}: used {'by the checkpoint' if member in saved else 'now'} only")
            continue
        lines += [f"{key}: {line}" for line in fingerprint_changes(saved[member], caches[member].fingerprint)]
    if not lines:
        return []
    if not allow:
        listed = "\n".join(f"  {line}" for line in lines)
        raise ConfigError(
            f"the data changed since {checkpoint} was written:\n{listed}\nRestore the files the run was trained on, "
            "start a new run in another run_dir, or set checkpoint.allow_data_change=true to resume on the new "
            "data (noted in metrics.json)."
        )
    return [f"resumed on changed data (checkpoint.allow_data_change=true): {line}" for line in lines]
