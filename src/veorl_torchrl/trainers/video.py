"""Videos of evaluation episodes and model predictions: checked frame arrays, side-by-side tiles, mp4 files.

Frames are uint8 RGB arrays ``[T, H, W, 3]`` (channels last, as video files and image viewers expect). The
functions here also take the channels-first ``[T, 3, H, W]`` layout of TorchRL envs and torch tensors, and
convert them with :func:`as_video_array`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import torch

from veorl_torchrl.atomic_files import atomic_path

__all__ = ["as_video_array", "log_video", "logger_video", "stack_rows", "tile_frames", "write_video"]

_WHITE = 255
_LABEL_PAD = 2  # pixels around each label line in a header band


def as_video_array(frames: Any, *, name: str = "frames") -> np.ndarray:
    """``frames`` as a C-contiguous uint8 numpy array ``[T, H, W, 3]``.

    Args:
        frames: uint8 numpy array or torch tensor, ``[T, H, W, 3]`` or ``[T, 3, H, W]`` (when both the second
            and the last dims are 3, the array is taken to be channels-last).
        name: the argument name used in error messages.

    Raises:
        ValueError: not uint8, not 4-d, no 3-channel axis, or no frames.
    """
    if isinstance(frames, torch.Tensor):
        frames = frames.detach().cpu().numpy()
    frames = np.asarray(frames)
    if frames.dtype != np.uint8:
        raise ValueError(
            f"{name} has dtype {frames.dtype}; expected uint8 RGB frames in [0, 255]. Fix: convert first, e.g. "
            "(x * 255).clip(0, 255).astype(np.uint8) for images in [0, 1]."
        )
    if frames.ndim != 4:
        raise ValueError(
            f"{name} has shape {frames.shape} ({frames.ndim}-d); expected 4-d frames [T, H, W, 3] or [T, 3, H, W]. "
            "Fix: add the time axis for a single image (x[None]) or pass one video at a time."
        )
    if frames.shape[-1] != 3:
        if frames.shape[1] != 3:
            raise ValueError(
                f"{name} has shape {frames.shape}; expected 3 RGB channels, as [T, H, W, 3] or [T, 3, H, W]. "
                "Fix: repeat grayscale frames to 3 channels or drop an alpha channel."
            )
        frames = frames.transpose(0, 2, 3, 1)
    if frames.shape[0] == 0 or frames.shape[1] == 0 or frames.shape[2] == 0:
        raise ValueError(f"{name} has shape {frames.shape}; expected at least one frame of at least 1x1 pixels.")
    return np.ascontiguousarray(frames)


def _import_av() -> ModuleType:
    try:
        import av
    except ImportError as error:
        raise ModuleNotFoundError(
            "writing videos needs PyAV (the av package); fix: pip install 'veorl-torchrl[video]'"
        ) from error
    return av


def _pad_even(frames: np.ndarray) -> np.ndarray:
    """Pad height and width up to even sizes (yuv420p subsamples colour 2x2) by repeating the last row/column."""
    pad_h, pad_w = frames.shape[1] % 2, frames.shape[2] % 2
    if not (pad_h or pad_w):
        return frames
    return np.pad(frames, ((0, 0), (0, pad_h), (0, pad_w), (0, 0)), mode="edge")


def write_video(frames: Any, path: str | os.PathLike, *, fps: int = 20) -> Path:
    """Write ``frames`` to an mp4 file, atomically.

    H.264 (``libx264``, ``yuv420p``) when PyAV's FFmpeg has it, else MPEG-4 part 2 (``mpeg4``). Odd heights or
    widths are padded to even sizes by repeating the last row/column. The file is written to a temporary file
    in the same folder and renamed onto ``path``, so ``path`` is never half-written.

    Args:
        frames: uint8 ``[T, H, W, 3]`` or ``[T, 3, H, W]`` (numpy or torch).
        path: the mp4 file to write; missing parent folders are created.
        fps: frames per second (>= 1).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ValueError: bad ``frames`` or ``fps``.
        ModuleNotFoundError: PyAV is not installed.
    """
    video = _pad_even(as_video_array(frames))
    if isinstance(fps, bool) or not isinstance(fps, (int, np.integer)) or fps < 1:
        raise ValueError(f"fps={fps!r}; expected a positive integer number of frames per second, e.g. fps=20.")
    av = _import_av()
    path = Path(path)
    codec = "libx264" if "libx264" in av.codecs_available else "mpeg4"
    with atomic_path(path) as tmp:
        with av.open(str(tmp), mode="w", format="mp4") as container:
            stream = container.add_stream(codec, rate=int(fps))
            stream.height, stream.width = video.shape[1], video.shape[2]
            stream.pix_fmt = "yuv420p"
            for image in video:
                frame = av.VideoFrame.from_ndarray(image, format="rgb24")
                container.mux(stream.encode(frame))
            container.mux(stream.encode(None))
    return path


def logger_video(frames: Any, *, name: str = "frames") -> torch.Tensor:
    """``frames`` as the video tensor of TorchRL's loggers: uint8 ``[1, T, 3, H, W]`` (``Logger.log_video`` takes
    ``[N, T, C, H, W]``; the CSV logger saves it as a ``.pt`` file, TensorBoard and W&B encode it).

    Args:
        frames: uint8 ``[T, H, W, 3]`` or ``[T, 3, H, W]`` (numpy or torch).
        name: the argument name used in error messages.

    Raises:
        ValueError: bad ``frames`` (see :func:`as_video_array`).
    """
    video = as_video_array(frames, name=name)
    return torch.from_numpy(video).permute(0, 3, 1, 2).unsqueeze(0).contiguous()


def log_video(logger: Any, tag: str, frames: Any, *, step: int, fps: int = 20) -> None:
    """Send ``frames`` to a TorchRL logger as video ``tag`` at ``step`` (nothing when ``logger`` is None).

    Raises:
        ValueError: bad ``frames`` (see :func:`as_video_array`).
    """
    if logger is None:
        return
    logger.log_video(tag, logger_video(frames, name=tag), step=step, fps=fps)


def _check_gap(gap: int) -> None:
    if isinstance(gap, bool) or not isinstance(gap, (int, np.integer)) or gap < 0:
        raise ValueError(f"gap={gap!r}; expected a non-negative integer number of pixels, e.g. gap=2.")


def _videos(items: Sequence[Any], name: str) -> list[np.ndarray]:
    """Check a non-empty sequence of equal-length videos and return them as ``[T, H, W, 3]`` uint8 arrays."""
    if isinstance(items, (np.ndarray, torch.Tensor)) or len(items) == 0:
        raise ValueError(f"{name} must be a non-empty sequence (list or tuple) of [T, H, W, 3] videos.")
    videos = [as_video_array(v, name=f"{name}[{i}]") for i, v in enumerate(items)]
    lengths = [len(v) for v in videos]
    if len(set(lengths)) > 1:
        raise ValueError(
            f"{name} have different lengths {lengths} (frames per video); expected videos of equal length. "
            "Fix: trim or pad them to the same number of frames."
        )
    return videos


def _wrap(text: str, font: Any, draw: Any, width: int) -> list[str]:
    """Greedy word wrap of ``text`` to lines at most ``width`` pixels wide (a longer word keeps its own line)."""
    lines: list[str] = []
    for paragraph in text.splitlines() or [""]:
        line = ""
        for word in paragraph.split():
            candidate = f"{line} {word}" if line else word
            if line and draw.textlength(candidate, font=font) > width:
                lines.append(line)
                line = word
            else:
                line = candidate
        lines.append(line)
    return lines


def _label_bands(labels: Sequence[str], widths: Sequence[int]) -> list[np.ndarray]:
    """White header bands ``[h, width_i, 3]`` of one common height with each label word-wrapped and centred.

    Text wider than its panel is clipped at the panel's edges, so a label never covers its neighbour.
    """
    from PIL import Image, ImageDraw, ImageFont

    font = ImageFont.load_default()
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    _, top, _, bottom = probe.textbbox((0, 0), "Ag(y)", font=font)
    line_height = bottom - top + 1
    wrapped = [
        _wrap(str(label), font, probe, max(width - 2 * _LABEL_PAD, 1))
        for label, width in zip(labels, widths, strict=True)
    ]
    height = max(len(lines) for lines in wrapped) * line_height + 2 * _LABEL_PAD
    bands = []
    for lines, width in zip(wrapped, widths, strict=True):
        image = Image.new("RGB", (width, height), (_WHITE,) * 3)
        draw = ImageDraw.Draw(image)
        for i, line in enumerate(lines):
            x = (width - draw.textlength(line, font=font)) / 2
            draw.text((x, _LABEL_PAD + i * line_height - top), line, fill=(0, 0, 0), font=font)
        bands.append(np.asarray(image, dtype=np.uint8))
    return bands


def tile_frames(videos: Sequence[Any], *, labels: Sequence[str] | None = None, gap: int = 2) -> np.ndarray:
    """Place equal-length videos side by side, ``gap`` white columns apart, optionally under labels.

    Args:
        videos: videos of the same length ``T``, each uint8 ``[T, H_i, W_i, 3]`` (or ``[T, 3, H_i, W_i]``);
            panels shorter than the tallest are padded with white at the bottom.
        labels: one caption per video, drawn (word-wrapped, centred, clipped to the panel) in a white header
            band above its panel with PIL's default font; None draws no band.
        gap: white pixels between panels.

    Returns:
        uint8 ``[T, band + max(H_i), sum(W_i) + gap * (len(videos) - 1), 3]``; panel ``i`` starts at column
        ``sum(W_j for j < i) + gap * i`` and row ``band`` (0 without labels), and holds its video unchanged.

    Raises:
        ValueError: empty ``videos``, a bad video, different lengths, ``labels`` of the wrong count, bad ``gap``.
    """
    _check_gap(gap)
    clips = _videos(videos, "videos")
    if labels is not None and (isinstance(labels, str) or len(labels) != len(clips)):
        count = "a string" if isinstance(labels, str) else f"{len(labels)} labels"
        raise ValueError(f"labels is {count} for {len(clips)} videos; pass one label per video (or labels=None).")
    steps, height = clips[0].shape[0], max(v.shape[1] for v in clips)
    widths = [v.shape[2] for v in clips]
    bands = _label_bands(labels, widths) if labels is not None else None
    band = bands[0].shape[0] if bands is not None else 0
    out = np.full((steps, band + height, sum(widths) + gap * (len(clips) - 1), 3), _WHITE, dtype=np.uint8)
    x = 0
    for i, clip in enumerate(clips):
        width = clip.shape[2]
        if bands is not None:
            out[:, :band, x : x + width] = bands[i]
        out[:, band : band + clip.shape[1], x : x + width] = clip
        x += width + gap
    return out


def stack_rows(rows: Sequence[Any], gap: int = 2) -> np.ndarray:
    """Stack equal-length videos vertically, ``gap`` white rows apart (narrower rows padded white on the right).

    Returns:
        uint8 ``[T, sum(H_i) + gap * (len(rows) - 1), max(W_i), 3]``.

    Raises:
        ValueError: empty ``rows``, a bad video, different lengths, bad ``gap``.
    """
    _check_gap(gap)
    clips = _videos(rows, "rows")
    heights = [v.shape[1] for v in clips]
    out = np.full(
        (clips[0].shape[0], sum(heights) + gap * (len(clips) - 1), max(v.shape[2] for v in clips), 3),
        _WHITE,
        dtype=np.uint8,
    )
    y = 0
    for clip in clips:
        out[:, y : y + clip.shape[1], : clip.shape[2]] = clip
        y += clip.shape[1] + gap
    return out
