"""The on-disk episode format: one compressed ``.npz`` per episode, DreamerV2 layout.

A target episode of ``T`` environment steps is stored as ``T + 1`` rows:

==============  ==========================  ====================================================
key             dtype, shape                row ``t``
==============  ==========================  ====================================================
``image``       uint8 ``(T+1, H, W, 3)``    frame ``o_t``
``action``      float32 ``(T+1, A)``        the action ``a_{t-1}`` that led to ``o_t``; row 0 is 0
``reward``      float32 ``(T+1,)``          the reward received on arriving at ``o_t``; row 0 is 0
``discount``    float32 ``(T+1,)``          0 where ``o_t`` is terminal, else 1
``is_first``    bool ``(T+1,)``             true in row 0 only
``is_last``     bool ``(T+1,)``             true in the last row only
``is_terminal`` bool ``(T+1,)``             true where the episode terminated (not truncated)
``success``     float32 ``(T+1,)``          optional: the task's per-step success flag
==============  ==========================  ====================================================

These are the keys and the alignment the VeoRL authors' ``CollectDataset`` writes (``image``, ``action`` with
``action[0] = 0``, ``reward`` with ``reward[0] = 0``, ``discount``), so their datasets load unchanged.
Discrete actions are stored one-hot, as theirs are. Source clips use the same file with ``image`` and
``is_first`` only: no action, no reward.

Writes are atomic (a temporary file renamed into place), so a file with the final name is always complete.
"""

from __future__ import annotations

import os
import zipfile
from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = [
    "NOT_NPZ",
    "EpisodeFileError",
    "SOURCE_KEYS",
    "TARGET_KEYS",
    "episode_length",
    "peek_episode",
    "read_episode",
    "validate_episode",
    "write_episode",
]

TARGET_KEYS = ("image", "action", "reward", "discount", "is_first", "is_last", "is_terminal")
SOURCE_KEYS = ("image", "is_first")
_TMP_SUFFIX = ".tmp.npz"


class EpisodeFileError(ValueError):
    """An episode file that cannot be read or does not follow the format; names the file and the field.

    ``reason`` is a short category for a load report (for example ``"not an npz archive"``), None for the
    default ones (a dataset cache counts those as corrupt or invalid).
    """

    def __init__(self, path: str | os.PathLike, message: str, *, reason: str | None = None) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {message}")


NOT_NPZ = "not an npz archive"
"""The :attr:`EpisodeFileError.reason` of a file with an ``.npz`` name that is no zip archive at all."""

_ZIP_MAGIC = b"PK"
_NPY_MAGIC = b"\x93NUMPY"


def _image_dtype_hint(image: np.ndarray) -> str:
    """How to turn a non-uint8 image into uint8, from the range of its values (or the range that rules a cast out)."""
    if image.dtype == np.bool_ or not np.issubdtype(image.dtype, np.number) or np.iscomplexobj(image):
        return "Store RGB frames as uint8 (0-255)."
    if image.size == 0:
        return "Cast it with x.astype(np.uint8)."
    finite = np.isfinite(image)
    if not finite.all():
        shown = f", finite values in [{image[finite].min():.4g}, {image[finite].max():.4g}]" if finite.any() else ""
        return (
            f"It holds {int((~finite).sum())} NaN or inf value(s){shown}: no cast makes that an image; check how the "
            "frames were produced."
        )
    low, high = float(image.min()), float(image.max())
    found = f"Its values lie in [{low:.4g}, {high:.4g}]"
    floating = np.issubdtype(image.dtype, np.floating)
    if floating and low >= 0 and high <= 1:
        return f"{found}, within [0, 1]: multiply by 255 and cast to uint8, (x * 255).round().astype(np.uint8)."
    if low >= 0 and high <= 255:
        cast = "x.round().astype(np.uint8)" if floating else "x.astype(np.uint8)"
        return f"{found}, within [0, 255]: cast to uint8, {cast}."
    return (
        f"{found}, outside both [0, 1] and [0, 255]: no cast makes that an image; map normalized or standardized "
        "pixels back to 0-255 first, or check how the frames were produced."
    )


def _image_check(image: np.ndarray, origin: str) -> None:
    if image.dtype != np.uint8:
        raise EpisodeFileError(
            origin, f"field 'image' has dtype {image.dtype}; expected uint8 (0-255). {_image_dtype_hint(image)}"
        )
    if image.ndim != 4 or image.shape[-1] != 3:
        hint = " It looks channel-first: transpose to (T, H, W, 3)." if image.ndim == 4 and image.shape[1] == 3 else ""
        raise EpisodeFileError(origin, f"field 'image' has shape {image.shape}; expected (T, H, W, 3).{hint}")


def validate_episode(episode: Mapping[str, np.ndarray], origin: str, *, source: bool = False) -> int:
    """Check an episode dict against the format; return its number of rows.

    Args:
        episode: the arrays (as written or read).
        origin: the file or episode name used in error messages.
        source: check a source clip (``image`` required; ``action``/``reward`` are the caller's business).

    Raises:
        EpisodeFileError: naming ``origin``, the field and the expected dtype/shape.
    """
    required = SOURCE_KEYS[:1] if source else ("image", "action", "reward")
    missing = [k for k in required if k not in episode]
    if missing:
        raise EpisodeFileError(
            origin, f"missing field(s) {missing}; found {sorted(episode)}. Required: {list(required)}."
        )
    image = episode["image"]
    _image_check(image, origin)
    rows = image.shape[0]
    if rows < 1:
        raise EpisodeFileError(origin, "field 'image' has no frames.")
    for key, value in episode.items():
        if key == "image" or not isinstance(value, np.ndarray) or value.ndim == 0:
            continue
        if value.shape[0] != rows:
            raise EpisodeFileError(
                origin,
                f"field {key!r} has {value.shape[0]} rows but 'image' has {rows}; every field needs one row per frame.",
            )
    if not source:
        action = episode["action"]
        if action.ndim != 2:
            raise EpisodeFileError(origin, f"field 'action' has shape {action.shape}; expected (T+1, action_dim).")
        if not np.issubdtype(action.dtype, np.number) or not np.isfinite(action).all():
            raise EpisodeFileError(origin, "field 'action' holds non-finite or non-numeric values.")
    _check_row_fields(episode, origin)
    return rows


# Per-row scalar fields: one value per frame, shape (T+1,), finite.
_ROW_FIELDS = ("reward", "discount", "is_first", "is_last", "is_terminal", "success")


def _check_row_fields(episode: Mapping[str, np.ndarray], origin: str) -> None:
    for key in _ROW_FIELDS:
        if key not in episode:
            continue
        value = np.asarray(episode[key])
        if value.ndim != 1:
            raise EpisodeFileError(
                origin, f"field {key!r} has shape {value.shape}; expected one value per frame, shape (T+1,)."
            )
        if value.dtype != np.bool_ and (not np.issubdtype(value.dtype, np.number) or not np.isfinite(value).all()):
            raise EpisodeFileError(origin, f"field {key!r} holds non-finite or non-numeric values.")


def _check_rows_agree(episode: Mapping[str, np.ndarray], origin: str) -> None:
    rows = {k: v.shape[0] for k, v in episode.items() if isinstance(v, np.ndarray) and v.ndim > 0}
    if len(set(rows.values())) > 1:
        raise EpisodeFileError(
            origin, f"fields have different numbers of rows {rows}; every field needs one row per frame."
        )


def write_episode(path: str | os.PathLike, episode: Mapping[str, np.ndarray], *, source: bool = False) -> Path:
    """Validate and write one episode as a compressed npz, atomically.

    The arrays go to ``<path>.tmp.npz`` first, which is renamed to ``path`` once complete, so a reader never
    sees a half-written file under the final name.
    """
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"episode path {path} must end in .npz")
    validate_episode(episode, str(path), source=source)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name[: -len(".npz")] + _TMP_SUFFIX)
    with open(tmp, "wb") as f:
        np.savez_compressed(f, **{k: np.asarray(v) for k, v in episode.items()})
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    return path


def _unreadable(path: Path, err: BaseException) -> EpisodeFileError:
    return EpisodeFileError(path, f"not a readable npz file ({type(err).__name__}: {err}); delete or re-collect it.")


def _permission_denied(path: Path, err: PermissionError) -> PermissionError:
    """The error of an episode file this process may not read: names the file and the fix."""
    return PermissionError(
        f"{path}: permission denied reading this episode file ({err.strerror or err}); make it readable "
        f"(chmod a+r '{path}', or run as its owner) or move it out of the dataset folder."
    )


def _check_magic(path: Path) -> None:
    """Refuse a file that is no zip archive before numpy guesses at it (and suggests ``allow_pickle``)."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(_NPY_MAGIC))
    except PermissionError as err:
        raise _permission_denied(path, err) from err
    if head.startswith(_ZIP_MAGIC):
        return
    if head.startswith(_NPY_MAGIC):
        raise EpisodeFileError(path, "holds a single .npy array, not an npz archive of named arrays.")
    shown = f"starts with {head!r}" if head else "is empty"
    raise EpisodeFileError(
        path,
        f"{NOT_NPZ}: the file {shown}, not the zip signature b'PK' of an .npz. It is some other file with an "
        ".npz name: delete it, move it out of the dataset folder, or re-collect the episode.",
        reason=NOT_NPZ,
    )


def _open(path: Path) -> np.lib.npyio.NpzFile:
    _check_magic(path)
    try:
        data = np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise
    except PermissionError as err:
        raise _permission_denied(path, err) from err
    except Exception as err:  # a corrupt file can raise almost anything (zlib.error, TokenError, ...)
        raise _unreadable(path, err) from err
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise EpisodeFileError(path, "holds a single .npy array, not an npz archive of named arrays.")
    return data


def read_episode(
    path: str | os.PathLike, *, keys: tuple[str, ...] | None = None, source: bool = False
) -> dict[str, np.ndarray]:
    """Read (and validate) an episode file; ``keys`` restricts which arrays are decompressed.

    Raises:
        EpisodeFileError: the file is corrupt or truncated, or breaks the format (names the field).
    """
    path = Path(path)
    with _open(path) as data:
        if keys is not None:
            missing = [k for k in keys if k not in data.files]
            if missing:
                raise EpisodeFileError(path, f"missing field(s) {missing}; found {sorted(data.files)}.")
        names = data.files if keys is None else list(keys)
        try:
            episode = {k: data[k] for k in names}
        except Exception as err:  # zlib.error, CRC errors, truncated members, ...
            raise EpisodeFileError(path, f"corrupt or truncated npz ({type(err).__name__}: {err}).") from err
    if keys is None:
        validate_episode(episode, str(path), source=source)
    else:
        if "image" in episode:
            _image_check(episode["image"], str(path))
        _check_row_fields(episode, str(path))
        _check_rows_agree(episode, str(path))
    return episode


def peek_episode(path: str | os.PathLike) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shapes and dtypes of every array in an npz without decompressing them (reads the .npy headers only)."""
    path = Path(path)
    _check_magic(path)
    out: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with zf.open(info) as f:
                    version = np.lib.format.read_magic(f)
                    read_header = (
                        np.lib.format.read_array_header_1_0
                        if version == (1, 0)
                        else np.lib.format.read_array_header_2_0
                    )
                    shape, _, dtype = read_header(f)
                out[info.filename[:-4]] = (tuple(shape), np.dtype(dtype))
    except FileNotFoundError:
        raise
    except PermissionError as err:
        raise _permission_denied(path, err) from err
    except Exception as err:
        raise _unreadable(path, err) from err
    return out


def episode_length(path: str | os.PathLike) -> int:
    """Number of rows (frames) of an episode file, from its header."""
    info = peek_episode(path)
    if "image" not in info:
        raise EpisodeFileError(path, f"no 'image' field; found {sorted(info)}.")
    return info["image"][0][0]
