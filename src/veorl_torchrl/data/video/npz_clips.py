"""``NpzClipLoader``: ``*.npz`` episodes (DreamerV2 / V-D4RL / this project's own) read as action-free clips."""

from __future__ import annotations

import warnings
import zipfile
import zlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from veorl_torchrl.data.hidden_side_files import is_hidden_side_file
from veorl_torchrl.data.natural_sort import natural_sort_key
from veorl_torchrl.data.video.clip import VideoClip
from veorl_torchrl.data.video.frames import resize_frames, uint8_fix, validate_frames
from veorl_torchrl.data.video.loader import ClipLoader
from veorl_torchrl.data.video.options import ImageSize, SizeChangePolicy

__all__ = ["IMAGE_KEYS", "LABEL_KEYS", "NpzClipLoader"]

#: Keys searched, in this order, for the frames when ``image_key`` is not given.
IMAGE_KEYS: tuple[str, ...] = ("image", "pixels", "observation")
#: Keys that would give a source clip actions or rewards; they are never read.
LABEL_KEYS: frozenset[str] = frozenset({"action", "actions", "reward", "rewards"})

DROPPED_LABELS = "dropped action/reward keys"
_NO_IMAGE = "no uint8 image key"
_CORRUPT = "corrupt"
_NOT_NPZ = "not an npz archive"
_NOT_NPZ_FIX = "delete, rename or re-save the listed files (np.savez_compressed(path, image=frames))"
_NOT_UINT8 = "frames not uint8"
_NOT_UINT8_FIX = "store the frames as uint8 (T, H, W, 3) as each listed file's hint says"
_OBJECT_ARRAY = "frames stored as an object array"
_OBJECT_ARRAY_FIX = (
    "store each clip as one uint8 (T, H, W, 3) array: frames of different sizes must be resized to one size "
    "before saving, or saved as separate npz files (one per size)"
)
#: How a file starts: zip archives (what np.savez writes) and single .npy arrays.
_ZIP_MAGIC = (b"PK\x03\x04", b"PK\x05\x06")
_NPY_MAGIC = b"\x93NUMPY"


def _not_npz(path: Path) -> str | None:
    """Why ``path`` is not a zip archive (an npz), from its first bytes; ``None`` when it is one."""
    with open(path, "rb") as handle:
        head = handle.read(8)
    if head[:4] in _ZIP_MAGIC:
        return None
    if not head:
        return "empty file"
    if head.startswith(_NPY_MAGIC):
        return "a single .npy array, not an npz archive of named arrays"
    if all(32 <= byte < 127 or byte in b"\t\r\n" for byte in head):
        return f"a text file starting with {head.decode('ascii')!r}, not a zip archive"
    return f"starts with {head!r}, not with a zip archive's PK\\x03\\x04"


def _describe(archive: np.lib.npyio.NpzFile, key: str) -> str:
    try:
        array = archive[key]
    except ValueError:  # an object array, which allow_pickle=False refuses to load
        return f"{key} (object array)"
    return f"{key} {array.dtype} {array.shape}"


def _is_image_shaped(array: np.ndarray) -> bool:
    return array.ndim == 4 and 3 in (array.shape[-1], array.shape[1])


def _is_image_like(array: np.ndarray) -> bool:
    return array.dtype == np.uint8 and _is_image_shaped(array)


def _frames_under(archive: np.lib.npyio.NpzFile, key: str) -> tuple[np.ndarray | None, tuple[str, str, str] | None]:
    """``(frames, None)`` when ``key`` holds uint8 frames, else ``(None, why)``: ``(reason, detail, fix)`` for an
    object array (never unpickled) or frames that are not uint8, ``None`` for any other array."""
    try:
        array = archive[key]
    except ValueError as error:
        if "allow_pickle" not in str(error):
            raise
        detail = f"key {key!r} is an object array, e.g. frames of different sizes; it is never unpickled"
        return None, (_OBJECT_ARRAY, detail, _OBJECT_ARRAY_FIX)
    if _is_image_like(array):
        return array, None
    if _is_image_shaped(array):
        return None, (_NOT_UINT8, f"key {key!r} {array.dtype} {array.shape}: {uint8_fix(array)}", _NOT_UINT8_FIX)
    return None, None


class NpzClipLoader(ClipLoader):
    """Clips from every ``*.npz`` file under ``root`` (recursively, natural order); one file is one clip.

    Hidden side files of simulated source sets (``*.hidden.npz``, :mod:`veorl_torchrl.data.hidden_side_files`) are
    not clips: they are neither read nor counted.

    The frames are the first of ``image``, ``pixels``, ``observation`` that holds a ``uint8`` array of
    shape ``(T, H, W, 3)`` (``(T, 3, H, W)`` is transposed), or the key named by ``image_key``. A file
    without such a key is skipped, and the report lists the keys it has; a float or integer array of that
    shape is skipped as ``"frames not uint8"`` with a hint chosen by its value range. A file that is not a zip
    archive (text, a single ``.npy`` array, an empty file) is skipped as ``"not an npz archive"``; one whose
    frames are an object array (what numpy makes of frames of different sizes) as ``"frames stored as an object
    array"``; nothing is ever unpickled. Frames are resized when their size differs from ``image_size``; one
    array has one frame size, so ``on_size_change`` never applies here.

    Source clips must never carry actions: keys named ``action``/``actions``/``reward``/``rewards`` are not
    even read. The first file that has them raises a ``UserWarning`` per pass, and every such file is
    counted in ``report.notes["dropped action/reward keys"]``. Other keys (``is_first``, ``discount``, ...)
    are ignored.

    Args:
        root: Folder searched recursively for ``*.npz`` files.
        image_key: Key holding the frames; ``None`` tries ``image``, ``pixels``, ``observation`` in turn.
        fps: Frame rate of the episodes, if known (npz files do not say).
        image_size: See :class:`ClipLoader`.
        frame_stride: See :class:`ClipLoader`.
        min_length: See :class:`ClipLoader`.
        max_length: See :class:`ClipLoader`.
        on_size_change: See :class:`ClipLoader`.
    """

    kind = "npz"
    expected_layout = "a folder of *.npz episodes with an 'image' key of uint8 frames (T, H, W, 3)"

    def __init__(
        self,
        root: str | Path,
        *,
        image_key: str | None = None,
        fps: float | None = None,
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
        self.image_keys: Sequence[str] = IMAGE_KEYS if image_key is None else (image_key,)
        self.fps = fps
        # A simulated source set's hidden side files (hidden/*.hidden.npz) are not clips: never listed or counted.
        listing = self._walk(wanted=lambda name: name.endswith(".npz"))
        self.files = sorted(
            listing.files(lambda p: not is_hidden_side_file(p)),
            key=lambda p: natural_sort_key(p.relative_to(self.root)),
        )
        if not self.files:
            raise self._no_sources("*.npz files")

    def _iter_clips(self) -> Iterator[VideoClip]:
        warned = False
        for path in self.files:
            name = self._name(path)
            read = self._read(path, name)
            if read is None:
                continue
            frames, had_labels = read
            if had_labels:
                self.report.note(DROPPED_LABELS, name)
                if not warned:
                    warnings.warn(
                        f"NpzClipLoader: {path} holds action/reward keys; source clips never carry actions, so "
                        f"they are dropped (warned once per pass; report.notes[{DROPPED_LABELS!r}] lists every "
                        "such file)",
                        UserWarning,
                        stacklevel=3,
                    )
                    warned = True
            frames = resize_frames(frames[:: self.options.frame_stride], self.options.image_size, origin=str(path))
            builder = self._builder(origin=str(path), name=name, source_fps=self.fps)
            yield from builder.build(frames)

    def _read(self, path: Path, name: str) -> tuple[np.ndarray, bool] | None:
        """The frames of one file and whether it had label keys, or ``None`` after recording why not."""
        try:
            problem = _not_npz(path)
            if problem is not None:
                self.report.skip(_NOT_NPZ, f"{name} ({problem})", fix=_NOT_NPZ_FIX)
                return None
            # Open the file ourselves: np.load leaks its handle when the zip is broken.
            with open(path, "rb") as handle, np.load(handle, allow_pickle=False) as archive:
                had_labels = bool(LABEL_KEYS.intersection(archive.files))
                why = None  # why the first image key that holds no uint8 frames is unusable
                for key in self.image_keys:
                    if key in archive.files:
                        frames, problem_of_key = _frames_under(archive, key)
                        if frames is not None:
                            return validate_frames(frames, f"{path} key {key!r}"), had_labels
                        why = why or problem_of_key
                detail = ", ".join(_describe(archive, key) for key in archive.files if key not in LABEL_KEYS)
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as error:
            fix = "re-save the corrupt files with np.savez_compressed"
            self.report.skip(_CORRUPT, f"{name} ({type(error).__name__}: {error})", fix=fix)
            return None
        if why is not None:
            reason, detail, fix = why
            self.report.skip(reason, f"{name} ({detail})", fix=fix)
            return None
        wanted = "/".join(self.image_keys)
        self.report.skip(
            _NO_IMAGE,
            f"{name} (keys: {detail or 'none'}; need uint8 (T, H, W, 3) under {wanted})",
            fix=f"store the frames as uint8 (T, H, W, 3) under {wanted} (np.savez(path, image=frames))",
        )
        return None
