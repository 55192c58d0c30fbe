"""Convert a dataset directory once into a memory-mapped TensorDict that replay buffers sample from.

The cache is a flat TensorDict over all kept frames, in the row layout of :mod:`veorl_torchrl.data.keys`:

* target: ``pixels`` uint8 ``[N, 3, H, W]``, ``action`` float32 ``[N, A]``, ``reward`` float32 ``[N]``,
  ``discount`` float32 ``[N]``, ``is_init`` bool ``[N]`` (episode starts), ``episode`` int64 ``[N]``;
* source: ``pixels``, ``is_init`` and ``episode`` only. There is no ``action`` and no ``reward`` key, ever:
  a source file that carries them gets a warning and they are dropped.

It is built in two passes that hold one episode in memory at a time, so datasets larger than RAM work:
the first reads and checks every file (a corrupt one is reported by name and left out, episodes shorter
than ``min_length`` are skipped and counted), the second writes into a preallocated memory map. The build
goes to a temporary folder renamed into place at the end; the cache is keyed by a fingerprint of the
files (name, size, mtime, inode, ctime) and the options, so a changed dataset is rebuilt and a finished one
reused. :attr:`DatasetCache.fingerprint` is the portable fingerprint (name, size, mtime) of the files the cache
holds (:func:`~veorl_torchrl.data.fingerprint.data_fingerprint`), for a checkpoint to compare on resume.

Nothing is dropped silently: skipped files are warned about and listed in :attr:`DatasetCache.report`
(:func:`describe_skips` counts them by reason), target rewards beyond :data:`REWARD_WARN_BOUND` are warned about
with the episode, and a cache folder that cannot be written is a :class:`CacheDirError` naming it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import warnings
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from veorl_torchrl.data import keys
from veorl_torchrl.data.dataset_dir import list_episode_files, missing_listed_files, read_metadata, write_json_atomic
from veorl_torchrl.data.episodes import EpisodeFileError, read_episode
from veorl_torchrl.data.fingerprint import data_fingerprint, file_entries, short_digest
from veorl_torchrl.data.load_report import LoadReport

__all__ = [
    "REWARD_WARN_BOUND",
    "ActionBounds",
    "CacheDirError",
    "DatasetCache",
    "describe_skips",
    "episode_rows",
    "load_cache",
]

Kind = Literal["target", "source"]
_CACHE_VERSION = 1
_DONE_FILE = "cache_info.json"
_LABELED_KEYS = ("action", "reward")
_UNFINISHED = "unfinished (*.tmp.npz)"
_MISSING = "listed in metadata.json but missing"
_INVALID, _UNREADABLE = "invalid", "corrupt or unreadable"
_SHOWN = 5

REWARD_WARN_BOUND = 1e4
"""Target rewards whose absolute value exceeds this are warned about (naming the episodes): almost surely a
unit or scaling mistake in the dataset. ``load_cache(reward_warn_bound=...)`` overrides it (None: no check)."""


class CacheDirError(PermissionError):
    """The cache folder cannot be created or written; the message names the folder and the fix."""


@dataclass(frozen=True)
class ActionBounds:
    """Elementwise bounds the stored actions must lie in (a small tolerance absorbs float round-off)."""

    low: np.ndarray
    high: np.ndarray
    tolerance: float = 1e-5
    one_hot: bool = False

    @classmethod
    def from_metadata(cls, metadata: dict | None) -> ActionBounds | None:
        """The bounds of ``metadata.json``'s ``action_space`` (None without ``low`` and ``high``).

        Raises:
            ValueError: ``action_space`` is not a mapping, or its bounds are not numbers (naming the field).
        """
        space = (metadata or {}).get("action_space") or {}
        fix = "restore metadata.json (as veorl collect writes it) or delete the field to skip the bounds check"
        if not isinstance(space, dict):
            raise ValueError(
                f"metadata.json: field 'action_space' is {space!r} ({type(space).__name__}); expected a mapping such "
                f"as {{'type': 'Box', 'shape': [2], 'low': [-1, -1], 'high': [1, 1]}}; {fix}."
            )
        if "low" not in space or "high" not in space:
            return None
        bounds = {}
        for name in ("low", "high"):
            try:
                bounds[name] = np.asarray(space[name], dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(
                    f"metadata.json: field 'action_space.{name}' is {space[name]!r}; expected a number or a list of "
                    f"numbers; {fix}."
                ) from None
        return cls(bounds["low"], bounds["high"], one_hot=space.get("encoding") == "one-hot")

    def check(self, action: np.ndarray, origin: str) -> None:
        # Row 0 is the "no previous action" zero of the DreamerV2 layout, not an action taken.
        taken = action[1:]
        for name, bound in (("low", self.low), ("high", self.high)):
            if bound.ndim > 1 or (bound.ndim == 1 and bound.shape[0] != taken.shape[-1]):
                raise EpisodeFileError(
                    origin,
                    f"field 'action' has dimension {taken.shape[-1]} but the action space's '{name}' bound has shape "
                    f"{bound.shape}. Fix action_space in metadata.json or pass action_bounds=None.",
                )
        if self.one_hot and len(taken):
            bad = ~(np.isin(taken, (0.0, 1.0)).all(axis=-1) & (taken.sum(axis=-1) == 1))
            if bad.any():
                row = int(np.argmax(bad))
                raise EpisodeFileError(
                    origin,
                    f"field 'action' row {row + 1} is {taken[row].tolist()}, not one-hot, but the action space is "
                    "discrete (stored one-hot). Store one-hot actions or fix action_space in metadata.json.",
                )
        low_bad = taken < self.low - self.tolerance
        high_bad = taken > self.high + self.tolerance
        if low_bad.any() or high_bad.any():
            row, col = np.argwhere(low_bad | high_bad)[0]
            raise EpisodeFileError(
                origin,
                f"field 'action' row {row + 1} dimension {col} is {taken[row, col]:.4g}, outside the action space "
                f"[{np.broadcast_to(self.low, taken.shape[1:])[col]:.4g}, "
                f"{np.broadcast_to(self.high, taken.shape[1:])[col]:.4g}]. Clip the actions when writing the "
                "dataset, fix action_space in metadata.json, or pass action_bounds=None to skip this check.",
            )


@dataclass
class DatasetCache:
    """A built cache: the memory-mapped ``data``, where it lives, which files it holds, what was left out."""

    data: TensorDict
    path: Path
    kind: Kind
    files: list[str]
    report: LoadReport
    metadata: dict | None = None
    episode_starts: list[int] = field(default_factory=list)
    fingerprint: dict = field(default_factory=dict)
    """:func:`~veorl_torchrl.data.fingerprint.data_fingerprint` of the files the cache holds (``files``, in the
    dataset folder): name, size, mtime of each, and a digest; skipped files are not part of it."""

    @property
    def num_episodes(self) -> int:
        return len(self.files)

    @property
    def image_shape(self) -> tuple[int, int, int]:
        return tuple(self.data[keys.PIXELS].shape[1:])

    @property
    def action_dim(self) -> int | None:
        return self.data[keys.ACTION].shape[-1] if keys.ACTION in self.data.keys() else None


def _fingerprint(files: list[Path], kind: Kind, min_length: int, bounds: ActionBounds | None) -> str:
    """The cache key: the options and every listed file's name, size, mtime, ctime and inode."""
    options = {"version": _CACHE_VERSION, "kind": kind, "min_length": min_length}
    if bounds is not None:
        options["bounds"] = [np.asarray(bounds.low).tolist(), np.asarray(bounds.high).tolist()]
    return short_digest({"options": options, "files": file_entries(files, identity=True)})


def describe_skips(report: LoadReport) -> str:
    """``"2 of 50 episode files skipped (1 too short (<50 frames), 1 corrupt or unreadable)"``; "" if none were."""
    if not report.num_skipped:
        return ""
    counts = ", ".join(f"{len(names)} {reason}" for reason, names in report.skipped.items())
    total = report.read + report.num_skipped
    return f"{report.num_skipped} of {total} {report.unit} files skipped ({counts})"


def _used_fingerprint(listing_complete: list[Path], names: list[str]) -> dict:
    """The data fingerprint of the files a cache holds, found by name among the listed ones."""
    by_name = {path.name: path for path in listing_complete}
    return data_fingerprint([by_name[name] for name in names])


def _root_id(root: Path) -> str:
    return hashlib.sha1(str(root.resolve()).encode()).hexdigest()[:8]


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _prune(base: Path, prefix: str, keep: Path) -> None:
    """Delete this dataset's stale caches (other file fingerprints) and temporaries of dead builds."""
    if not base.is_dir():
        return
    for path in base.iterdir():
        if path == keep:
            continue
        if path.name.startswith(prefix + "-") and (path / _DONE_FILE).exists():
            shutil.rmtree(path, ignore_errors=True)
        elif path.name.startswith(f".{prefix}-") and ".tmp-" in path.name:
            pid = path.name.rsplit(".tmp-", 1)[-1]
            if pid.isdigit() and not _pid_alive(int(pid)):
                shutil.rmtree(path, ignore_errors=True)


def _warn_skipped(report: LoadReport, root: Path, kind: Kind) -> None:
    if report.num_skipped:
        warnings.warn(f"{kind} dataset {root}: {report.summary()}", stacklevel=3)


def _skip_unread(report: LoadReport, listing, metadata: dict | None) -> None:
    """Count the files that are not read: leftover temporaries, and those metadata.json lists but the folder lacks
    (deleted or moved episodes: the data is not what was collected)."""
    for path in listing.partial:
        report.skip(_UNFINISHED, path.name)
    for name in missing_listed_files(metadata, listing):
        report.skip(
            _MISSING,
            name,
            fix="restore the missing files, or collect the dataset again (its metadata.json lists every file)",
        )


def _make_build_folder(base: Path, tmp: Path) -> None:
    """Create the (empty) temporary build folder; a folder this process may not write is a CacheDirError."""
    try:
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
    except (NotADirectoryError, FileExistsError) as err:
        file = next((p for p in tmp.parents if p.exists() and not p.is_dir()), None)
        what = f"{file} is a file" if file is not None else f"{err.strerror or err}: {err.filename or base}"
        raise CacheDirError(
            f"cannot create the dataset cache folder {base} ({what}); point cache_dir (data.cache_dir in a training "
            "config) to a folder (a new one is created), or move the file away."
        ) from err
    except PermissionError as err:
        raise CacheDirError(
            f"cannot write the dataset cache folder {base} ({err.strerror or err}: {err.filename or base}); make it "
            "writable, or point cache_dir (data.cache_dir in a training config) to a writable folder, for example "
            "a local scratch disk."
        ) from err


def _warn_large_rewards(cache: DatasetCache, bound: float | None, root: Path) -> None:
    """Warn, naming the episodes (worst first), when target rewards exceed ``bound`` in absolute value."""
    if bound is None or cache.kind != "target" or not cache.num_episodes:
        return
    reward, episode = cache.data[keys.REWARD].abs(), cache.data["episode"]
    peak = torch.zeros(cache.num_episodes).scatter_reduce_(0, episode, reward, "amax", include_self=False)
    order = torch.argsort(peak, descending=True)
    over = order[peak[order] > bound].tolist()
    if not over:
        return
    shown = ", ".join(f"{cache.files[i]} (max |reward| {peak[i].item():.4g})" for i in over[:_SHOWN])
    more = f", ... and {len(over) - _SHOWN} more" if len(over) > _SHOWN else ""
    warnings.warn(
        f"target dataset {root}: {len(over)} of {cache.num_episodes} episodes have rewards beyond the sanity bound "
        f"|reward| <= {bound:g}: {shown}{more}. Check the dataset's reward scale (a unit or scaling mistake?); "
        "the rewards are used as they are.",
        stacklevel=3,
    )


def episode_rows(episode: dict[str, np.ndarray], kind: Kind) -> dict[str, np.ndarray]:
    """The cache fields of one episode (numpy, cache layout)."""
    image = episode["image"]
    rows = image.shape[0]
    is_init = np.zeros(rows, dtype=bool)
    is_init[0] = True
    out = {keys.PIXELS: image.transpose(0, 3, 1, 2), keys.IS_INIT: is_init}
    if kind == "target":
        out[keys.ACTION] = episode["action"].astype(np.float32, copy=False)
        out[keys.REWARD] = episode["reward"].astype(np.float32, copy=False)
        if "discount" in episode:
            discount = episode["discount"].astype(np.float32, copy=False)
        elif "is_terminal" in episode:
            discount = 1.0 - episode["is_terminal"].astype(np.float32)
        else:
            discount = np.ones(rows, dtype=np.float32)
        out[keys.DISCOUNT] = discount
    return out


def _scan(
    files: list[Path], kind: Kind, min_length: int, bounds: ActionBounds | None, report: LoadReport, progress: bool
) -> list[tuple[Path, int, tuple[int, ...], int | None]]:
    """First pass: read and check every file; returns (path, rows, image shape, action dim) of the kept ones."""
    kept = []
    dropped_labels = []
    for path in tqdm(files, desc=f"checking {kind} episodes", unit="file", disable=not progress, leave=False):
        try:
            episode = read_episode(path, source=kind == "source")
            if kind == "target" and bounds is not None:
                bounds.check(episode["action"], str(path))
        except EpisodeFileError as err:
            reason = err.reason or (_UNREADABLE if err.__cause__ is not None else _INVALID)
            report.skip(
                reason, f"{path.name} ({str(err).split(': ', 1)[-1]})", fix="re-collect or delete the files named"
            )
            continue
        if kind == "source" and any(k in episode for k in _LABELED_KEYS):
            dropped_labels.append(path.name)
        rows = episode["image"].shape[0]
        if rows < min_length:
            report.skip(
                f"too short (<{min_length} frames)",
                f"{path.name} ({rows})",
                fix="lower min_length (the slice length) or use longer episodes",
            )
            continue
        action_dim = episode["action"].shape[-1] if kind == "target" else None
        kept.append((path, rows, episode["image"].shape[1:], action_dim))
    if dropped_labels:
        warnings.warn(
            f"{len(dropped_labels)} source file(s) carry action/reward keys (e.g. {dropped_labels[0]}); source clips "
            "are action-free, so those keys are dropped.",
            stacklevel=3,
        )
        for name in dropped_labels:
            report.note("dropped action/reward keys", name)
    return kept


def _check_consistent(kept: list[tuple[Path, int, tuple[int, ...], int | None]], root: Path) -> None:
    for index, what in ((2, "image shape (H, W, 3)"), (3, "action dimension")):
        counts = Counter(item[index] for item in kept)
        if len(counts) > 1:
            examples = {value: next(p.name for p, *rest in kept if (p, *rest)[index] == value) for value in counts}
            listing = "; ".join(f"{value}: {n} file(s), e.g. {examples[value]}" for value, n in counts.most_common())
            raise ValueError(
                f"dataset {root} mixes episodes with different {what}: {listing}. Every episode of a dataset must "
                "share it; re-collect or resize (the video loaders take image_size) into one dataset per size."
            )


def _allocate(kept, kind: Kind, tmp: Path) -> TensorDict:
    total = sum(rows for _, rows, _, _ in kept)
    height, width, channels = kept[0][2]
    spec = {
        keys.PIXELS: torch.zeros((), dtype=torch.uint8).expand(total, channels, height, width),
        keys.IS_INIT: torch.zeros((), dtype=torch.bool).expand(total),
        "episode": torch.zeros((), dtype=torch.int64).expand(total),
    }
    if kind == "target":
        spec[keys.ACTION] = torch.zeros(()).expand(total, kept[0][3])
        spec[keys.REWARD] = torch.zeros(()).expand(total)
        spec[keys.DISCOUNT] = torch.zeros(()).expand(total)
    return TensorDict(spec, batch_size=[total]).memmap_like(tmp)


def load_cache(
    root: str | os.PathLike,
    *,
    kind: Kind = "target",
    min_length: int = 1,
    cache_dir: str | os.PathLike | None = None,
    action_bounds: ActionBounds | None | Literal["metadata"] = "metadata",
    rebuild: bool = False,
    progress: bool = True,
    reward_warn_bound: float | None = REWARD_WARN_BOUND,
) -> DatasetCache:
    """Build (or reuse) the memory-mapped cache of a target dataset or a source clip set.

    Args:
        root: the dataset directory (``metadata.json`` + ``episodes/*.npz``, or a folder of ``*.npz``).
        kind: ``"target"`` (needs ``image``, ``action``, ``reward``) or ``"source"`` (``image`` only).
        min_length: episodes with fewer frames are skipped and counted (use the sampler's slice length).
        cache_dir: where the cache goes (default ``<root>/.cache``).
        action_bounds: actions outside these bounds are an error naming the file; ``"metadata"`` reads
            ``action_space`` from ``metadata.json`` when present; None skips the check.
        rebuild: rebuild even if a matching cache exists.
        progress: show progress bars.
        reward_warn_bound: warn (naming the episodes) about target rewards whose absolute value exceeds it;
            None skips the check. Non-finite rewards make an episode invalid (skipped and reported).

    Raises:
        FileNotFoundError / ValueError: missing or empty directory, mixed image sizes, nothing usable left
            (the message carries the skip counts by reason, the names and the fix).
        CacheDirError: the cache folder cannot be written (a PermissionError naming it).
        PermissionError: an episode file may not be read (naming it).
    """
    if kind not in ("target", "source"):
        raise ValueError(f"kind={kind!r}; expected 'target' or 'source'.")
    if min_length < 1:
        raise ValueError(f"min_length={min_length}; expected >= 1.")
    root = Path(root)
    listing = list_episode_files(root)
    metadata = read_metadata(root)
    bounds = ActionBounds.from_metadata(metadata) if action_bounds == "metadata" else action_bounds
    if kind == "source":
        bounds = None
    fingerprint = _fingerprint(listing.complete, kind, min_length, bounds)
    base = Path(cache_dir) if cache_dir is not None else root / ".cache"
    # One cache per (dataset, kind, min_length); a new fingerprint of the same one replaces it.
    prefix = f"{kind}-{_root_id(root)}-L{min_length}"
    final = base / f"{prefix}-{fingerprint}"
    report = LoadReport(unit="episode" if kind == "target" else "clip")
    if final.is_dir() and (final / _DONE_FILE).exists() and not rebuild:
        with open(final / _DONE_FILE) as f:
            info = json.load(f)
        report = LoadReport(**info["report"])
        report.skipped.pop(_UNFINISHED, None)
        report.skipped.pop(_MISSING, None)
        _skip_unread(report, listing, metadata)
        _warn_skipped(report, root, kind)
        data = TensorDict.load_memmap(final / "data")
        used = _used_fingerprint(listing.complete, info["files"])
        cache = DatasetCache(data, final, kind, info["files"], report, metadata, info["episode_starts"], used)
        _warn_large_rewards(cache, reward_warn_bound, root)
        return cache
    _skip_unread(report, listing, metadata)

    tmp = base / f".{prefix}-{fingerprint}.tmp-{os.getpid()}"
    _make_build_folder(base, tmp)  # before the long first pass: an unwritable cache folder fails at once
    try:
        kept = _scan(listing.complete, kind, min_length, bounds, report, progress)
        if not kept:
            raise ValueError(
                f"no usable {kind} {report.unit}s in {root}: {describe_skips(report)}; {report.summary()}. "
                f"Fix: {report.fix_hint() or 'see the reasons'}."
            )
        _check_consistent(kept, root)
        data = _allocate(kept, kind, tmp / "data")
        start = 0
        starts = []
        for index, (path, rows, _, _) in enumerate(
            tqdm(kept, desc=f"caching {kind} episodes", unit="ep", disable=not progress, leave=False)
        ):
            arrays = episode_rows(read_episode(path, source=kind == "source"), kind)
            rows_slice = slice(start, start + rows)
            for key, value in arrays.items():
                data[key][rows_slice] = torch.from_numpy(np.ascontiguousarray(value))
            data["episode"][rows_slice] = index
            starts.append(start)
            start += rows
        report.read = len(kept)
        report.frames = start
        info = {
            "version": _CACHE_VERSION,
            "kind": kind,
            "root": str(root.resolve()),
            "files": [p.name for p, *_ in kept],
            "episode_starts": starts,
            "report": dataclasses.asdict(report),
        }
        write_json_atomic(tmp / _DONE_FILE, info)
        if (final / _DONE_FILE).exists():
            shutil.rmtree(tmp)  # another process finished the same cache first: keep (and share) theirs
        else:
            shutil.rmtree(final, ignore_errors=True)  # a leftover without its done file
            os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _prune(base, prefix, keep=final)
    _warn_skipped(report, root, kind)
    data = TensorDict.load_memmap(final / "data")
    used = data_fingerprint(path for path, *_ in kept)
    cache = DatasetCache(data, final, kind, info["files"], report, metadata, starts, used)
    _warn_large_rewards(cache, reward_warn_bound, root)
    return cache
