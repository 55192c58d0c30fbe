"""A dataset directory: ``metadata.json`` plus ``episodes/ep_{i:06d}.npz``.

Directories written by the VeoRL authors' code (DreamerV2 style: ``*.npz`` files directly in the folder, no
metadata) are read as well. Only files with their final name count as episodes: the writer renames a
temporary ``*.tmp.npz`` into place when it is complete, so leftovers of an interrupted run are listed apart
and never read.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from veorl_torchrl.atomic_files import atomic_path
from veorl_torchrl.data.natural_sort import natural_sort_key

__all__ = [
    "EPISODES_DIR",
    "FORMAT_VERSION",
    "METADATA_FILE",
    "EpisodeFiles",
    "episode_index",
    "collected_env",
    "complete_episode_indices",
    "episode_path",
    "list_episode_files",
    "missing_listed_files",
    "read_metadata",
    "write_json_atomic",
    "write_metadata",
]

FORMAT_VERSION = 1
METADATA_FILE = "metadata.json"
EPISODES_DIR = "episodes"
_EPISODE_NAME = re.compile(r"^ep_(\d+)\.npz$")


@dataclass
class EpisodeFiles:
    """The episode files of a dataset directory: ``complete`` ones and leftover ``partial`` temporaries."""

    root: Path
    complete: list[Path] = field(default_factory=list)
    partial: list[Path] = field(default_factory=list)


def episode_path(root: str | os.PathLike, index: int) -> Path:
    """Where episode ``index`` of a dataset written by this package lives."""
    return Path(root) / EPISODES_DIR / f"ep_{index:06d}.npz"


def episode_index(path: str | os.PathLike) -> int | None:
    """The index in an ``ep_{i:06d}.npz`` name, None for other names (e.g. the authors' datasets)."""
    match = _EPISODE_NAME.match(Path(path).name)
    return int(match.group(1)) if match else None


def list_episode_files(root: str | os.PathLike) -> EpisodeFiles:
    """List a dataset directory's episodes in natural order.

    Raises:
        FileNotFoundError: ``root`` does not exist or is not a directory.
        ValueError: it holds no ``*.npz`` episode (neither in ``episodes/`` nor at the top level).
        PermissionError: the folder may not be listed (the message names it and the fix).
    """
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(
            f"dataset directory {root} does not exist or is not a directory; collect one first "
            "(examples/collect_dataset.py) or fix the path."
        )
    folder = root / EPISODES_DIR if (root / EPISODES_DIR).is_dir() else root
    try:
        found = [p for p in folder.iterdir() if p.suffix == ".npz" and p.is_file()]
    except PermissionError as err:
        raise PermissionError(
            f"dataset directory {folder}: permission denied listing it ({err.strerror or err}); make it readable "
            f"(chmod a+rx '{folder}', or run as its owner)."
        ) from err
    files = sorted(found, key=lambda p: natural_sort_key(p.name))
    partial = [p for p in files if p.name.endswith(".tmp.npz")]
    complete = [p for p in files if not p.name.endswith(".tmp.npz")]
    if not complete:
        extra = f" ({len(partial)} unfinished *.tmp.npz files from an interrupted run)" if partial else ""
        raise ValueError(
            f"dataset directory {root} holds no episode files: expected *.npz in {root / EPISODES_DIR} or "
            f"{root}{extra}. Collect a dataset first or point to the folder that holds the .npz files."
        )
    return EpisodeFiles(root=root, complete=complete, partial=partial)


def missing_listed_files(metadata: dict[str, Any] | None, listing: EpisodeFiles) -> list[str]:
    """The episode / clip files ``metadata.json`` lists (its ``episodes`` or ``clips`` entries' ``file``) that are
    not among the complete files of ``listing``, in the metadata's order (none without metadata)."""
    if not isinstance(metadata, dict):
        return []
    # lists of entries only: a hand-written metadata.json may hold a count there ("episodes": 30)
    entries = [e for name in ("episodes", "clips") if isinstance(metadata.get(name), list) for e in metadata[name]]
    present = {p.name for p in listing.complete}
    listed = [e["file"] for e in entries if isinstance(e, dict) and isinstance(e.get("file"), str)]
    return [name for name in listed if Path(name).name not in present]


def complete_episode_indices(root: str | os.PathLike) -> set[int]:
    """Indices ``i`` of the complete ``episodes/ep_{i:06d}.npz`` files (temporaries excluded)."""
    folder = Path(root) / EPISODES_DIR
    if not folder.is_dir():
        return set()
    return {i for i in (episode_index(p) for p in folder.iterdir()) if i is not None}


def write_json_atomic(path: str | os.PathLike, payload: Any) -> Path:
    """Write JSON to ``path`` through a temporary file and a rename (never half-written)."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(payload, f, indent=2, sort_keys=False, default=str)
        f.write("\n")
        f.flush()
        os.fsync(f.fileno())
    return Path(path)


def write_metadata(root: str | os.PathLike, metadata: dict[str, Any]) -> Path:
    """Write ``metadata.json`` atomically (``format_version`` is added)."""
    return write_json_atomic(Path(root) / METADATA_FILE, {"format_version": FORMAT_VERSION, **metadata})


def collected_env(metadata: dict[str, Any] | None) -> str | None:
    """The env a dataset was collected in, from its ``metadata.json`` (None when it does not say)."""
    if not isinstance(metadata, dict):
        return None
    config = metadata.get("config")
    return (config.get("env") if isinstance(config, dict) else None) or metadata.get("env")


def read_metadata(root: str | os.PathLike) -> dict[str, Any] | None:
    """``metadata.json`` of a dataset directory, or None when it has none (e.g. the authors' datasets)."""
    path = Path(root) / METADATA_FILE
    if not path.exists():
        return None
    try:
        with open(path) as f:
            metadata = json.load(f)
    except json.JSONDecodeError as err:
        raise ValueError(
            f"{path}: not valid JSON ({err}); restore it or delete it to read the episodes alone."
        ) from err
    if not isinstance(metadata, dict):
        raise ValueError(f"{path}: expected a JSON object, got {type(metadata).__name__}; restore or delete it.")
    version = metadata.get("format_version", FORMAT_VERSION)
    if not isinstance(version, int):
        raise ValueError(f"{path}: format_version={version!r}; expected an integer such as {FORMAT_VERSION}.")
    if version > FORMAT_VERSION:
        raise ValueError(
            f"{path}: format_version {version} is newer than this package reads ({FORMAT_VERSION}); "
            "upgrade veorl_torchrl."
        )
    return metadata
