"""``VideoReader``: a thin PyAV (FFmpeg) reader that yields frames with their timestamps."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from types import ModuleType, TracebackType
from typing import Any

import numpy as np
from PIL import Image

from veorl_torchrl.data.video.frames import center_crop_box, resize_image

__all__ = ["VideoDecodeError", "VideoReader", "frame_to_array", "frame_to_image", "import_av"]

#: Let FFmpeg pre-shrink a frame only when that at least halves both sides.
_PRESCALE_BELOW = 0.5


def frame_to_image(frame: Any, size: tuple[int, int] | None = None) -> Image.Image:
    """Convert a decoded ``av.VideoFrame`` to an RGB PIL image, optionally pre-shrunk for ``size``.

    Args:
        frame: The decoded frame (any pixel format).
        size: The final ``(height, width)`` the caller will center-crop and resize to. When given and the
            frame is more than four times larger, FFmpeg's swscale first shrinks it with area averaging to
            about twice that size (keeping its aspect ratio), inside the same call that converts it to RGB.
            The caller's PIL crop-and-resize then does the rest. Loading is 1.5-3x faster on 360p-720p and
            stays antialiased. ``None`` converts at full resolution.
    """
    if size is not None:
        height, width = size
        left, top, right, bottom = center_crop_box(frame.width, frame.height, size)
        scale = 2 * max(height / (bottom - top), width / (right - left))
        if scale < _PRESCALE_BELOW:
            return frame.reformat(
                width=max(1, round(frame.width * scale)),
                height=max(1, round(frame.height * scale)),
                format="rgb24",
                interpolation="AREA",
            ).to_image()
    return frame.to_image()


def frame_to_array(frame: Any, size: tuple[int, int], *, prescale: bool = True) -> np.ndarray:
    """A decoded ``av.VideoFrame`` as a center-cropped, resized ``uint8`` ``(height, width, 3)`` RGB array.

    Args:
        frame: The decoded frame.
        size: Output ``(height, width)``.
        prescale: Let FFmpeg pre-shrink large frames first (see :func:`frame_to_image`); ``False`` resizes
            the full-resolution RGB frame with PIL only, exactly like :func:`resize_frames`.
    """
    return resize_image(frame_to_image(frame, size if prescale else None), size)


def import_av() -> ModuleType:
    """Import PyAV, or explain how to install it."""
    try:
        import av
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError(
            "decoding source videos needs PyAV (FFmpeg bundled, AV1 included); fix: pip install av "
            "(or pip install 'veorl-torchrl[video]')"
        ) from error
    return av


class VideoDecodeError(Exception):
    """A video file could not be opened or decoded; the message says why in FFmpeg's words."""


def _reason(error: BaseException) -> str:
    text = getattr(error, "strerror", None) or str(error) or type(error).__name__
    return text[:1].lower() + text[1:]


class VideoReader:
    """Open a video file with PyAV and iterate its frames (frame threading on).

    Args:
        path: The video file.

    Raises:
        VideoDecodeError: If the file cannot be opened or holds no video stream.

    Attributes:
        fps: The stream's average frame rate (``None`` when the container does not say).
    """

    def __init__(self, path: str | Path) -> None:
        av = import_av()
        self.path = Path(path)
        self._av = av
        try:
            self._container: Any = av.open(str(self.path))
        except (av.error.FFmpegError, OSError) as error:
            raise VideoDecodeError(_reason(error)) from error
        if not self._container.streams.video:
            self._container.close()
            raise VideoDecodeError("no video stream")
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        rate = self._stream.average_rate or self._stream.guessed_rate
        self.fps: float | None = float(rate) if rate else None
        self._decoded = False

    def frames(self, start_s: float | None = None) -> Iterator[tuple[float | None, Any]]:
        """Yield ``(time_in_seconds, av.VideoFrame)`` in presentation order.

        Args:
            start_s: Seek to the key frame at or before this time first (frames before ``start_s`` may still
                come out: the caller filters by time). ``None`` or ``0`` decodes from the start.

        Raises:
            VideoDecodeError: If decoding fails part-way (truncated or corrupt data).
        """
        av = self._av
        stream = self._stream
        try:
            if start_s:
                self._container.seek(int(start_s / stream.time_base), stream=stream, backward=True)
            elif self._decoded:
                self._container.seek(0)
            self._decoded = True
            for frame in self._container.decode(stream):
                yield (None if frame.pts is None else float(frame.pts * stream.time_base)), frame
        except (av.error.FFmpegError, OSError) as error:
            raise VideoDecodeError(_reason(error)) from error

    def close(self) -> None:
        """Close the file."""
        self._container.close()

    def __enter__(self) -> VideoReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, traceback: TracebackType | None
    ) -> None:
        self.close()
