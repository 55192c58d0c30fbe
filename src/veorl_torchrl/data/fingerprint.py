"""Fingerprints of the files a dataset is made of, and what changed between two of them.

:func:`data_fingerprint` describes a set of episode files by name, size and modification time (``mtime_ns``),
plus a short digest over them: a JSON-able dict a checkpoint can store and compare on resume with
:func:`fingerprint_changes`, which lists the files added, removed and changed in a few readable lines. The same
code (:func:`file_entries`, :func:`short_digest`) keys the dataset caches of :mod:`veorl_torchrl.data.cache`,
which also hash each file's inode and ``ctime`` so that a file replaced on this machine is noticed even when its
size and mtime are kept (those two change on any copy, so a fingerprint meant to travel leaves them out).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Iterable
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from veorl_torchrl.data.dataset_dir import list_episode_files

__all__ = ["MAX_CHANGE_LINES", "data_fingerprint", "file_entries", "fingerprint_changes", "short_digest"]

MAX_CHANGE_LINES = 10
""":func:`fingerprint_changes` lists at most this many files, then a count of the rest."""


def file_entries(files: Iterable[str | os.PathLike], *, identity: bool = False) -> list[dict[str, Any]]:
    """``{"name", "size", "mtime_ns"}`` of each file, sorted by name (then by path, for equal names).

    Args:
        files: the files (they must exist).
        identity: add ``ctime_ns`` and ``inode``, which change whenever a file is rewritten or replaced on this
            machine (the cache key uses them; they do not survive a copy to another machine).
    """
    entries = []
    for path in sorted((Path(p) for p in files), key=lambda p: (p.name, str(p))):
        stat = path.stat()
        entry = {"name": path.name, "size": stat.st_size, "mtime_ns": stat.st_mtime_ns}
        if identity:
            entry.update(ctime_ns=stat.st_ctime_ns, inode=stat.st_ino)
        entries.append(entry)
    return entries


def short_digest(payload: Any) -> str:
    """16 hex digits of the SHA-1 of ``payload`` as canonical JSON (sorted keys)."""
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha1(text.encode()).hexdigest()[:16]


def _listed_files(files_or_root: str | os.PathLike | Iterable[str | os.PathLike]) -> list[Path]:
    """The complete episode files of a dataset directory, or the given files as paths."""
    if isinstance(files_or_root, (str, os.PathLike)):
        return list_episode_files(files_or_root).complete
    return [Path(p) for p in files_or_root]


def data_fingerprint(files_or_root: str | os.PathLike | Iterable[str | os.PathLike]) -> dict[str, Any]:
    """The fingerprint of a dataset: ``{"num_files", "digest", "files": [{"name", "size", "mtime_ns"}, ...]}``.

    Args:
        files_or_root: the episode files, or a dataset directory (its complete ``*.npz`` episodes are used,
            unfinished ``*.tmp.npz`` left out).

    The result is JSON-able; equal data gives an equal dict. Compare two with :func:`fingerprint_changes`.
    """
    entries = file_entries(_listed_files(files_or_root))
    return {"num_files": len(entries), "digest": short_digest(entries), "files": entries}


def _entries_by_name(fingerprint: dict[str, Any], which: str) -> dict[str, dict[str, Any]]:
    files = fingerprint.get("files") if isinstance(fingerprint, dict) else None
    if not isinstance(files, list) or not all(isinstance(e, dict) and "name" in e for e in files):
        raise ValueError(
            f"the {which} data fingerprint has no 'files' list of {{'name', 'size', 'mtime_ns'}} entries "
            f"(got {type(fingerprint).__name__}); make it with veorl_torchrl.data.fingerprint.data_fingerprint."
        )
    return {entry["name"]: entry for entry in files}


def _time(ns: int | None) -> str:
    if ns is None:
        return "?"
    return datetime.fromtimestamp(ns / 1e9, tz=timezone.utc).isoformat(timespec="milliseconds")


def _change(name: str, before: dict[str, Any], after: dict[str, Any]) -> str | None:
    """One line for a file present in both fingerprints, or None when its size and mtime are the same."""
    parts = []
    if before.get("size") != after.get("size"):
        parts.append(f"size {before.get('size')} -> {after.get('size')} bytes")
    if before.get("mtime_ns") != after.get("mtime_ns"):
        parts.append(f"modified {_time(before.get('mtime_ns'))} -> {_time(after.get('mtime_ns'))}")
    return f"changed {name}: {', '.join(parts)}" if parts else None


def fingerprint_changes(saved: dict[str, Any], now: dict[str, Any], *, max_lines: int = MAX_CHANGE_LINES) -> list[str]:
    """Readable lines on what differs from ``saved`` to ``now`` (two :func:`data_fingerprint` results).

    One line per file added, removed or changed (size or mtime), in name order, at most ``max_lines`` of them
    and then ``"... and N more files added, removed or changed"``; an empty list when the files are the same.

    Raises:
        ValueError: either argument is not a fingerprint (no ``files`` list).
    """
    before, after = _entries_by_name(saved, "saved"), _entries_by_name(now, "current")
    lines = []
    for name in sorted(before.keys() | after.keys()):
        if name not in before:
            lines.append(f"added {name} ({after[name].get('size')} bytes)")
        elif name not in after:
            lines.append(f"removed {name}")
        else:
            line = _change(name, before[name], after[name])
            if line is not None:
                lines.append(line)
    if len(lines) > max_lines:
        rest = len(lines) - max_lines
        lines = [*lines[:max_lines], f"... and {rest} more file{'s' if rest > 1 else ''} added, removed or changed"]
    return lines
