"""``ClipBuilder``: cuts the kept frames of one source into clips of at most ``max_length`` frames."""

from __future__ import annotations

import numpy as np

from veorl_torchrl.data.load_report import LoadReport
from veorl_torchrl.data.video.clip import VideoClip
from veorl_torchrl.data.video.options import ClipOptions

__all__ = ["MIXED_SIZES", "ClipBuilder", "format_size", "too_short_reason"]

#: Report reason of a source skipped because its frames change size part-way (``on_size_change="skip"``).
MIXED_SIZES = "mixed frame sizes"
_MIXED_SIZES_FIX = (
    "re-export those sources at one frame size, or set on_size_change (import.options.on_size_change) to "
    "'split' (cut each source where the size changes) or 'resize' (resize every frame anyway; the jump then "
    "looks like camera motion)"
)
_RESIZED = "frames of mixed sizes resized (on_size_change='resize')"
_SPLIT = "split where the frame size changes (on_size_change='split')"
_SIZES_SHOWN = 4


def format_size(size: tuple[int, int]) -> str:
    """``(width, height)`` as ``"80x60"`` (width x height, as image tools print it)."""
    return f"{size[0]}x{size[1]}"


def too_short_reason(min_length: int) -> str:
    """The report reason for clips shorter than ``min_length`` frames."""
    return f"too short (<{min_length} frames)"


def _too_short_fix(options: ClipOptions) -> str:
    return f"lower min_length (now {options.min_length}) or frame_stride (now {options.frame_stride})"


class ClipBuilder:
    """Collects the already resized, already subsampled frames of one source and emits clips.

    Frames go in one at a time with :meth:`feed`; a clip comes out each time ``max_length`` frames have
    gathered, and :meth:`finish` emits what is left. Only the current chunk is held in memory. A source that
    was cut into several chunks gets ``#seg000``, ``#seg001``, ... appended to its origin; a source that fits
    in one clip keeps its origin unchanged. Everything that is not emitted is recorded in ``report``.

    Loaders that know the raw size of each frame pass it to :meth:`feed` (``size``), and the builder applies
    ``options.on_size_change`` when it changes part-way (see :class:`ClipOptions`): with ``"skip"`` it drops the
    unfinished chunk, records ``"mixed frame sizes"`` and sets :attr:`stopped` (later frames are ignored, so a
    loader may stop decoding); with ``"split"`` it finishes the current piece and starts the next one
    (``#part001``, ...); with ``"resize"`` it goes on. Both of the latter are listed in ``report.notes``.

    Args:
        origin: The origin of the clips (a path, optionally with a ``#...`` suffix).
        name: How the source is named in the report (usually a path relative to the loader's root).
        options: The shared clip options.
        report: The report to record clips and skips in.
        fps: Frame rate of the clips (already divided by the stride), or ``None``.
    """

    def __init__(self, *, origin: str, name: str, options: ClipOptions, report: LoadReport, fps: float | None) -> None:
        self.origin = origin
        self.name = name
        self.options = options
        self.report = report
        self.fps = fps
        self._frames: list[np.ndarray] = []
        self._full: list[np.ndarray] | None = None  # a full chunk waiting to learn whether more frames follow
        self._segment = 0
        self._emitted = 0
        self._base = (origin, name)
        self._part = 0
        self._sizes: list[tuple[int, int]] = []  # distinct raw sizes in order of appearance
        self._current: tuple[int, int] | None = None  # raw size of the previous frame
        self._first_change: str | None = None  # "frame 3 (f3.png)": where the size first changed
        #: ``True`` once the source was skipped for mixed frame sizes; later frames are ignored.
        self.stopped = False

    def feed(
        self, frame: np.ndarray, *, size: tuple[int, int] | None = None, index: int | None = None, label: str = ""
    ) -> VideoClip | None:
        """Add one frame; returns a finished clip when this frame starts a new chunk (or piece), else ``None``.

        Args:
            frame: The resized frame.
            size: The frame's raw ``(width, height)`` before resizing, if known; a change applies
                ``options.on_size_change``.
            index: The frame's index in its source (before the frame stride), for the report.
            label: How the frame is named in the report besides its index (e.g. its file name).
        """
        if self.stopped:
            return None
        clip = None
        if size is not None and self._size_changed(size, index, label):
            if self.options.on_size_change == "skip":
                self._skip_mixed_sizes()
                return None
            if self.options.on_size_change == "split":
                clip = self._next_part()
        if self._full is not None:  # more frames follow, so the source is chunked
            clip = self._emit(self._full, suffix=True)
            self._full = None
        self._frames.append(frame)
        if self.options.max_length is not None and len(self._frames) == self.options.max_length:
            self._full, self._frames = self._frames, []
        return clip

    def _size_changed(self, size: tuple[int, int], index: int | None, label: str) -> bool:
        """Track the raw frame sizes; whether ``size`` differs from the previous frame's."""
        size = (int(size[0]), int(size[1]))
        if self._current is None:
            self._sizes.append(size)
            self._current = size
            return False
        if size == self._current:
            return False
        self._current = size
        if size not in self._sizes:
            self._sizes.append(size)
        if self._first_change is None:
            where = "" if index is None else f"frame {index}"
            self._first_change = " ".join(part for part in (where, f"({label})" if label else "") if part) or "?"
        return True

    def _sizes_text(self) -> str:
        shown = [format_size(size) for size in self._sizes[:_SIZES_SHOWN]]
        more = f" and {len(self._sizes) - _SIZES_SHOWN} more" if len(self._sizes) > _SIZES_SHOWN else ""
        return f"frame sizes (width x height) {' then '.join(shown)}{more}; first change at {self._first_change}"

    def _skip_mixed_sizes(self) -> None:
        self.abandon(MIXED_SIZES, self._sizes_text(), fix=_MIXED_SIZES_FIX)
        self.stopped = True

    def _next_part(self) -> VideoClip | None:
        """Finish the current piece of a source being split at a size change and start the next one."""
        clip = self._finish_piece()
        self._part += 1
        self._segment = 0
        origin, name = self._base
        self.origin, self.name = f"{origin}#part{self._part:03d}", f"{name}#part{self._part:03d}"
        return clip

    def _note_sizes(self) -> None:
        if len(self._sizes) < 2 or self.stopped:
            return
        name = self._base[1]
        if self.options.on_size_change == "resize":
            self.report.note(_RESIZED, f"{name} ({self._sizes_text()})")
        elif self.options.on_size_change == "split":
            self.report.note(_SPLIT, f"{name} ({self._part + 1} pieces; {self._sizes_text()})")

    def finish(self) -> VideoClip | None:
        """Emit the last clip of the source, or record why there is none; returns it or ``None``."""
        if self.stopped:
            return None
        self._note_sizes()
        return self._finish_piece()

    def _finish_piece(self) -> VideoClip | None:
        """Emit the last clip of the current piece (the whole source unless it is split), or record why not."""
        if self._full is not None:
            full, self._full = self._full, None
            return self._emit(full, suffix=self._segment > 0)
        frames, self._frames = self._frames, []
        if len(frames) >= self.options.min_length:
            return self._emit(frames, suffix=self._segment > 0)
        if self._segment > 0:
            self.report.skip(
                f"chunk tail too short (<{self.options.min_length} frames)",
                f"{self.name}#seg{self._segment:03d} ({len(frames)} frames)",
            )
        else:
            self.skip_too_short(len(frames))
        return None

    def skip_too_short(self, num_frames: int) -> None:
        """Record that the whole source has only ``num_frames`` (subsampled) frames, too few for a clip."""
        if num_frames == 0:
            self.report.skip("no frames", self.name, fix="check that the listed sources hold frames")
        else:
            self.report.skip(
                too_short_reason(self.options.min_length),
                f"{self.name} ({num_frames} frames)",
                fix=_too_short_fix(self.options),
            )

    def abandon(self, reason: str, detail: str, *, fix: str | None = None) -> None:
        """Drop the frames gathered so far after an error and record ``reason`` with ``detail``."""
        kept = f"; {self._emitted} earlier clip(s) kept" if self._emitted else ""
        self.report.skip(reason, f"{self.name} ({detail}{kept})", fix=fix)
        self._frames, self._full = [], None

    def _emit(self, frames: list[np.ndarray], *, suffix: bool) -> VideoClip:
        origin = f"{self.origin}#seg{self._segment:03d}" if suffix else self.origin
        self._segment += 1
        self._emitted += 1
        clip = VideoClip(frames=np.stack(frames), origin=origin, fps=self.fps)
        self.report.add_clip(len(clip))
        return clip

    def build(self, frames: list[np.ndarray] | np.ndarray) -> list[VideoClip]:
        """Feed all ``frames`` of a source at once and finish it; returns the clips."""
        clips = [clip for frame in frames if (clip := self.feed(frame)) is not None]
        last = self.finish()
        return clips if last is None else [*clips, last]
