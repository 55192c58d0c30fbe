"""``ClipOptions``: the resize, subsampling and length options that every source-video loader shares."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

__all__ = ["SIZE_CHANGE_POLICIES", "ClipOptions", "ImageSize", "SizeChangePolicy", "normalize_image_size"]

ImageSize = int | tuple[int, int]
#: What a loader does when the frames of one source change size part-way (see :class:`ClipOptions`).
SizeChangePolicy = Literal["skip", "resize", "split"]
SIZE_CHANGE_POLICIES: tuple[str, ...] = get_args(SizeChangePolicy)


def normalize_image_size(image_size: ImageSize) -> tuple[int, int]:
    """Turn ``64`` or ``(height, width)`` into a ``(height, width)`` tuple of positive ints.

    Raises:
        ValueError: If ``image_size`` is not a positive int or a pair of positive ints.
    """
    if isinstance(image_size, int) and not isinstance(image_size, bool):
        size = (image_size, image_size)
    elif (
        isinstance(image_size, tuple | list)
        and len(image_size) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) for v in image_size)
    ):
        size = (int(image_size[0]), int(image_size[1]))
    else:
        raise ValueError(
            f"image_size must be an int or a (height, width) pair of ints, got {image_size!r}; "
            "fix: pass e.g. image_size=64 or image_size=(64, 96)"
        )
    if min(size) < 1:
        raise ValueError(f"image_size must be positive, got {image_size!r}; fix: pass e.g. image_size=64")
    return size


@dataclass(frozen=True)
class ClipOptions:
    """How raw frames become clips; checked on construction.

    Attributes:
        image_size: Output ``(height, width)``; an int means square. Frames are center-cropped to this aspect
            ratio and then resized.
        frame_stride: Keep every ``frame_stride``-th frame of each source (temporal subsampling), starting
            with its first frame.
        min_length: Clips with fewer frames (after subsampling) are skipped and counted in the report.
        max_length: Longer sources are cut into consecutive clips of this many (subsampled) frames; a final
            piece shorter than ``min_length`` is dropped and counted. ``None`` keeps every source whole.
        on_size_change: What to do when the raw frames of one source (an image folder, a video stream) change
            size part-way; resizing both sizes to ``image_size`` would turn the change into fake motion.
            ``"skip"`` (default): skip the source as ``"mixed frame sizes"`` in the report, naming the sizes and
            the first frame that differs (clips a video already yielded before the change stay, and the report
            says so). ``"resize"``: resize every frame anyway, listed in ``report.notes``. ``"split"``: cut the
            source at each change; the pieces after the first get ``#part001``, ``#part002``, ... appended to
            their origin, each piece is one source for ``min_length``/``max_length``, listed in ``report.notes``.
    """

    image_size: tuple[int, int] = (64, 64)
    frame_stride: int = 1
    min_length: int = 1
    max_length: int | None = None
    on_size_change: SizeChangePolicy = "skip"

    def __post_init__(self) -> None:
        object.__setattr__(self, "image_size", normalize_image_size(self.image_size))
        for name in ("frame_stride", "min_length"):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ValueError(f"{name} must be an int >= 1, got {value!r}; fix: pass e.g. {name}=1")
        max_length = self.max_length
        if max_length is not None:
            if not isinstance(max_length, int) or isinstance(max_length, bool) or max_length < 1:
                raise ValueError(
                    f"max_length must be None or an int >= 1, got {max_length!r}; fix: pass e.g. max_length=500"
                )
            if max_length < self.min_length:
                raise ValueError(
                    f"max_length={max_length} is smaller than min_length={self.min_length}, so every chunk would "
                    "be dropped; fix: make max_length >= min_length"
                )
        if self.on_size_change not in SIZE_CHANGE_POLICIES:
            raise ValueError(
                f"on_size_change must be one of {', '.join(map(repr, SIZE_CHANGE_POLICIES))}, got "
                f"{self.on_size_change!r}; fix: pass e.g. on_size_change='skip'"
            )

    def keeps(self, index: int) -> bool:
        """Whether the ``index``-th raw frame of a source survives the frame stride."""
        return index % self.frame_stride == 0

    def output_fps(self, source_fps: float | None) -> float | None:
        """The frame rate of the clips given the frame rate of their source."""
        return None if source_fps is None else float(source_fps) / self.frame_stride
