"""``ClipBuilder``: cuts the kept frames of one source into clips of at most ``max_length`` frames."""

from __future__ import annotations

import numpy as np

from veorl_torchrl.data.load_report import LoadReport
from veorl_torchrl.data.video.clip import VideoClip
from veorl_torchrl.data.video.options import ClipOptions

__all__ = ["ClipBuilder", "too_short_reason"]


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

    def feed(self, frame: np.ndarray) -> VideoClip | None:
        """Add one frame; returns a finished clip when this frame starts a new chunk, else ``None``."""
        clip = None
        if self._full is not None:  # more frames follow, so the source is chunked
            clip = self._emit(self._full, suffix=True)
            self._full = None
        self._frames.append(frame)
        if self.options.max_length is not None and len(self._frames) == self.options.max_length:
            self._full, self._frames = self._frames, []
        return clip

    def finish(self) -> VideoClip | None:
        """Emit the last clip of the source, or record why there is none; returns it or ``None``."""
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
