"""Loaders for frames stored as image files: generic per-trajectory folders, BridgeData-V2 raw, nuScenes.

All three read a trajectory's frames with PIL and treat a trajectory as all-or-nothing: if one kept frame
cannot be read, the whole trajectory is skipped and named in the report. Dropping just the bad frame would
leave a hole, and a hole looks like a sudden jump, i.e. fake motion, to a video model. For the same reason, a
trajectory whose images change size part-way is skipped as ``"mixed frame sizes"`` unless ``on_size_change``
says ``"resize"`` or ``"split"`` (see :class:`~veorl_torchrl.data.video.options.ClipOptions`).
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from fnmatch import fnmatchcase
from pathlib import Path

import numpy as np
from PIL import Image

from veorl_torchrl.data.natural_sort import natural_sort_key
from veorl_torchrl.data.video.clip import VideoClip
from veorl_torchrl.data.video.frames import read_image_and_size
from veorl_torchrl.data.video.loader import ClipLoader
from veorl_torchrl.data.video.options import ImageSize, SizeChangePolicy

__all__ = ["IMAGE_EXTENSIONS", "BridgeRawLoader", "ImageFolderLoader", "NuScenesLoader"]

IMAGE_EXTENSIONS: tuple[str, ...] = (".jpg", ".jpeg", ".png")

_UNREADABLE = "unreadable image"
_UNREADABLE_FIX = "replace or delete the unreadable images (the trajectory is skipped as a whole)"
_IMAGE_ERRORS = (OSError, SyntaxError, ValueError, Image.DecompressionBombError)


@dataclass(frozen=True)
class _Sequence:
    """The frame files of one trajectory, in time order."""

    name: str
    origin: str
    paths: tuple[Path, ...]
    fps: float | None


class _ImageSequenceLoader(ClipLoader):
    """Shared reading of :class:`_Sequence` lists; subclasses fill ``self.sequences`` in ``__init__``.

    Problems found while listing (before any pass) go to ``self._listing_skips`` as ``(reason, name, fix)``;
    they are recorded at the start of every pass, so each pass's report is complete.
    """

    sequences: list[_Sequence]
    _listing_skips: list[tuple[str, str, str | None]]

    def _iter_clips(self) -> Iterator[VideoClip]:
        for reason, name, fix in getattr(self, "_listing_skips", ()):
            self.report.skip(reason, name, fix=fix)
        for sequence in self.sequences:
            builder = self._builder(origin=sequence.origin, name=sequence.name, source_fps=sequence.fps)
            kept = sequence.paths[:: self.options.frame_stride]
            if len(kept) < self.options.min_length:  # cheap: decided before any image is read
                builder.skip_too_short(len(kept))
                continue
            frames = self._read(sequence, kept)
            if frames is None:
                continue
            for i, (frame, size) in enumerate(frames):
                clip = builder.feed(frame, size=size, index=i * self.options.frame_stride, label=kept[i].name)
                if clip is not None:
                    yield clip
            last = builder.finish()
            if last is not None:
                yield last

    def _read(self, sequence: _Sequence, paths: Sequence[Path]) -> list[tuple[np.ndarray, tuple[int, int]]] | None:
        """The resized frames of ``paths`` with their own sizes, or ``None`` after recording an unreadable one.

        With ``on_size_change="skip"``, reading stops after the first frame of another size (the trajectory
        will be skipped anyway).
        """
        frames = []
        for path in paths:
            try:
                frames.append(read_image_and_size(path, self.options.image_size))
            except _IMAGE_ERRORS as error:
                self.report.skip(_UNREADABLE, f"{sequence.name} ({path.name}: {error})", fix=_UNREADABLE_FIX)
                return None
            if self.options.on_size_change == "skip" and frames[-1][1] != frames[0][1]:
                break
        return frames


def _is_image(name: str, suffixes: set[str]) -> bool:
    return not name.startswith(".") and os.path.splitext(name)[1].lower() in suffixes


class ImageFolderLoader(_ImageSequenceLoader):
    """Clips from image sequences: every folder under ``root`` that directly holds images is one trajectory.

    Frames of a trajectory are its image files in natural sort order (``f2.png`` before ``f10.png``); hidden
    files (names starting with ``.``) are ignored. Folders are visited in natural order of their paths, and
    ``root`` itself counts when it holds images. See the module docstring for unreadable images.

    Args:
        root: Folder searched recursively for folders of images.
        fps: Frame rate of the sequences, if known (the images do not say).
        extensions: Image suffixes to read (case-insensitive).
        image_size: See :class:`ClipLoader`.
        frame_stride: See :class:`ClipLoader`.
        min_length: See :class:`ClipLoader`.
        max_length: See :class:`ClipLoader`.
        on_size_change: See :class:`ClipLoader`.
    """

    kind = "image_folders"
    expected_layout = (
        f"one sub-folder of image files ({', '.join(IMAGE_EXTENSIONS)}) per trajectory, e.g. root/traj_0/0001.jpg"
    )

    def __init__(
        self,
        root: str | Path,
        *,
        fps: float | None = None,
        extensions: Sequence[str] = IMAGE_EXTENSIONS,
        image_size: ImageSize = 64,
        frame_stride: int = 1,
        min_length: int = 1,
        max_length: int | None = None,
        on_size_change: SizeChangePolicy = "skip",
    ) -> None:
        super().__init__(
            root,
            image_size=image_size,
            frame_stride=frame_stride,
            min_length=min_length,
            max_length=max_length,
            on_size_change=on_size_change,
        )
        suffixes = {ext.lower() if ext.startswith(".") else f".{ext.lower()}" for ext in extensions}
        sequences = []
        for folder, files in self._walk(wanted=lambda name: _is_image(name, suffixes)).folders:
            images = sorted((name for name in files if _is_image(name, suffixes)), key=natural_sort_key)
            if images:
                folder_path = Path(folder)
                paths = tuple(folder_path / name for name in images)
                sequences.append(_Sequence(self._name(folder_path), str(folder_path), paths, fps))
        if not sequences:
            raise self._no_sources(f"folders of images ({', '.join(sorted(suffixes))})")
        self.sequences = sorted(sequences, key=lambda s: natural_sort_key(s.name))


_BRIDGE_FRAME = re.compile(r"^im_(\d+)\.(?:jpe?g|png)$", re.IGNORECASE)


class BridgeRawLoader(_ImageSequenceLoader):
    """Clips from a BridgeData-V2 raw download (one camera), without its pickles or language files.

    Trajectories are found at ``<root>/**/traj_group*/traj*/<camera>/im_{t}.jpg`` (the raw layout is
    ``<lab>/<env>/<task>/<nn>/<date>/raw/traj_group*/traj*/images0/``; ``root`` may be any folder above
    ``traj_group*``). Frames are sorted by the integer ``t``. A trajectory whose ``t`` values skip a number
    is skipped as ``"missing frames"`` (a hole would fake motion). The paper keeps trajectories with more
    than 20 steps, hence the default ``min_length=20``; data collected before 2021-07-23 has a one-frame
    latency shift between images and actions, which does not matter for action-free clips.

    Args:
        root: Folder at or above the ``traj_group*`` folders.
        camera: Camera folder: ``"images0"`` (default, the fixed over-the-shoulder view) or ``"images1"`` ..
            ``"images4"``.
        fps: Frame rate; BridgeData V2 records at 5 Hz.
        image_size: See :class:`ClipLoader`.
        frame_stride: See :class:`ClipLoader`.
        min_length: See :class:`ClipLoader` (default 20 here).
        max_length: See :class:`ClipLoader`.
        on_size_change: See :class:`ClipLoader`.
    """

    kind = "bridge"
    expected_layout = "BridgeData-V2 raw trajectories: <root>/**/traj_group*/traj*/images0/im_{t}.jpg"

    def __init__(
        self,
        root: str | Path,
        *,
        camera: str = "images0",
        fps: float | None = 5.0,
        image_size: ImageSize = 64,
        frame_stride: int = 1,
        min_length: int = 20,
        max_length: int | None = None,
        on_size_change: SizeChangePolicy = "skip",
    ) -> None:
        super().__init__(
            root,
            image_size=image_size,
            frame_stride=frame_stride,
            min_length=min_length,
            max_length=max_length,
            on_size_change=on_size_change,
        )
        self.camera = camera
        listing = self._walk(
            wanted=lambda name: _BRIDGE_FRAME.match(name) is not None,
            files_in=lambda folder: self._is_camera_folder(folder, camera),
        ).folders
        folders = sorted(
            ((folder, files) for folder, files in listing if self._is_camera_folder(folder, camera)),
            key=lambda item: natural_sort_key(item[0].relative_to(self.root)),
        )
        if not folders:
            cameras = sorted({folder.name for folder, _ in listing if self._is_camera_folder(folder, "images*")})
            found = f"; cameras present: {', '.join(cameras)}" if cameras else ""
            raise self._no_sources(f"trajectory folders for camera {camera!r}{found}")
        self.sequences = []
        self._listing_skips = []
        for folder, files in folders:
            sequence = self._sequence(folder, files, fps)
            if sequence is not None:
                self.sequences.append(sequence)

    def _is_camera_folder(self, folder: Path, camera: str) -> bool:
        """Whether ``folder`` is ``<root>/**/traj_group*/traj*/<camera>`` (``camera`` may be a pattern)."""
        parts = folder.relative_to(self.root).parts
        return (
            len(parts) >= 3
            and fnmatchcase(parts[-1], camera)
            and fnmatchcase(parts[-2], "traj*")
            and fnmatchcase(parts[-3], "traj_group*")
        )

    def _sequence(self, folder: Path, files: list[str], fps: float | None) -> _Sequence | None:
        name = self._name(folder.parent)
        steps = []
        for file_name in files:
            match = _BRIDGE_FRAME.match(file_name)
            if match:
                steps.append((int(match.group(1)), folder / file_name))
        steps.sort()
        numbers = [t for t, _ in steps]
        if numbers and numbers != list(range(numbers[0], numbers[0] + len(numbers))):
            missing = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
            if missing:
                shown = ", ".join(f"im_{t}" for t in missing[:5]) + (", ..." if len(missing) > 5 else "")
                fix = "restore the missing im_{t} files (a hole in a trajectory would fake motion)"
                self._listing_skips.append(("missing frames", f"{name} ({shown})", fix))
            else:
                doubled = sorted({t for t in numbers if numbers.count(t) > 1})
                fix = "keep one file per step t"
                self._listing_skips.append(("duplicate frames", f"{name} (im_{doubled[0]}, ...)", fix))
            return None
        return _Sequence(name, str(folder), tuple(path for _, path in steps), fps)


_NUSCENES_SPLITS = ("samples", "sweeps")


class NuScenesLoader(_ImageSequenceLoader):
    """Clips from one nuScenes camera, rebuilt from file names alone (no metadata tables needed).

    The key frames in ``samples/<camera>/`` (2 Hz) and the other frames in ``sweeps/<camera>/`` (about
    12 Hz) together form each log's full camera stream. Files are named
    ``<log>__<camera>__<timestamp_us>.jpg``; they are pooled, grouped by log, sorted by timestamp, and cut
    into scenes wherever two consecutive frames are more than ``max_gap_s`` apart. Back-to-back scenes
    of one log may merge into one clip, which is harmless for action-free video. Each clip's fps is
    estimated from the median frame gap of its scene. File names that do not follow the pattern are
    skipped and named in the report. A scene with an unreadable image is skipped as a whole.
    Clip origins read ``<root>/{samples,sweeps}/<camera>/<log>@<first timestamp_us>``.

    Args:
        root: The nuScenes data root, holding ``samples/`` and/or ``sweeps/``.
        camera: Camera folder, ``"CAM_FRONT"`` by default.
        max_gap_s: Start a new scene where the time between two frames exceeds this (seconds).
        image_size: See :class:`ClipLoader`.
        frame_stride: See :class:`ClipLoader`.
        min_length: See :class:`ClipLoader`.
        max_length: See :class:`ClipLoader`.
        on_size_change: See :class:`ClipLoader`.
    """

    kind = "nuscenes"
    expected_layout = (
        "a nuScenes data root with samples/CAM_FRONT/*.jpg and/or sweeps/CAM_FRONT/*.jpg named "
        "<log>__CAM_FRONT__<timestamp_us>.jpg"
    )

    def __init__(
        self,
        root: str | Path,
        *,
        camera: str = "CAM_FRONT",
        max_gap_s: float = 0.5,
        image_size: ImageSize = 64,
        frame_stride: int = 1,
        min_length: int = 1,
        max_length: int | None = None,
        on_size_change: SizeChangePolicy = "skip",
    ) -> None:
        super().__init__(
            root,
            image_size=image_size,
            frame_stride=frame_stride,
            min_length=min_length,
            max_length=max_length,
            on_size_change=on_size_change,
        )
        if not max_gap_s > 0:
            raise ValueError(f"NuScenesLoader: max_gap_s must be > 0 seconds, got {max_gap_s!r}")
        self.camera = camera
        self._listing_skips = []
        folders = [self.root / split / camera for split in _NUSCENES_SPLITS if (self.root / split / camera).is_dir()]
        if not folders:
            raise FileNotFoundError(
                f"NuScenesLoader: neither {self.root / 'samples' / camera} nor {self.root / 'sweeps' / camera} "
                f"exists; expected {self.expected_layout.replace('CAM_FRONT', camera)}"
            )
        by_log: dict[str, dict[int, Path]] = {}
        for folder in folders:
            for path in folder.iterdir():
                if not _is_image(path.name, set(IMAGE_EXTENSIONS)):
                    continue
                parts = path.stem.split("__")
                if len(parts) != 3 or parts[1] != camera or not parts[2].isdigit():
                    fix = f"nuScenes camera files are named <log>__{camera}__<timestamp_us>.jpg"
                    self._listing_skips.append(("unrecognised file name", self._name(path), fix))
                    continue
                by_log.setdefault(parts[0], {})[int(parts[2])] = path
        if not by_log:
            raise self._no_sources(f"{camera} images named <log>__{camera}__<timestamp_us>.jpg")
        self.sequences = []
        max_gap_us = max_gap_s * 1e6
        for log in sorted(by_log, key=natural_sort_key):
            frames = sorted(by_log[log].items())
            start = 0
            for i in range(1, len(frames) + 1):
                if i == len(frames) or frames[i][0] - frames[i - 1][0] > max_gap_us:
                    self.sequences.append(self._scene(log, frames[start:i]))
                    start = i

    def _scene(self, log: str, frames: list[tuple[int, Path]]) -> _Sequence:
        stamps = np.array([t for t, _ in frames], dtype=np.int64)
        fps = float(1e6 / np.median(np.diff(stamps))) if len(stamps) > 1 else None
        name = f"{log}@{stamps[0]}"
        origin = f"{self.root}/{{samples,sweeps}}/{self.camera}/{name}"
        return _Sequence(name, origin, tuple(path for _, path in frames), fps)
