"""``ClipLoader``: the iterator-plus-report contract that every source-video loader follows."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import ClassVar

from veorl_torchrl.data.load_report import LoadReport
from veorl_torchrl.data.video.clip import VideoClip
from veorl_torchrl.data.video.clip_builder import ClipBuilder
from veorl_torchrl.data.video.options import ClipOptions, ImageSize, SizeChangePolicy
from veorl_torchrl.data.video.tree_walk import TreeListing, walk_tree

__all__ = ["ClipLoader"]


class ClipLoader(ABC):
    """Base class of the source-video loaders: iterate to stream clips, then read :attr:`report`.

    Sources (files, trajectories, episodes) are listed when the loader is built, so a missing or empty root
    fails at once; frames are decoded lazily while iterating, one source at a time. Each pass
    (``for clip in loader`` or :meth:`load_all`) starts a fresh :attr:`report`. A source that cannot be used
    is skipped and named in the report, never dropped silently. When a pass ends without a single usable
    clip, it raises ``ValueError`` with the report's summary and the fix. Loaders that search their root
    recursively follow symlinked folders once (:func:`~veorl_torchrl.data.video.tree_walk.walk_tree`) and list
    what they did not read (symlink loops, dangling links) in ``report.ignored``.

    Example::

        loader = VideoFolderLoader("videos/", image_size=64, frame_stride=2, min_length=20, max_length=500)
        for clip in loader:
            ...  # clip.frames: uint8 (T, 64, 64, 3)
        print(loader.report.summary())

    Args:
        root: The folder to read.
        image_size: Output size, an int (square) or ``(height, width)``; frames are center-cropped to this
            aspect ratio, then resized with PIL (antialiased).
        frame_stride: Keep every ``frame_stride``-th frame of each source, starting with the first.
        min_length: Skip (and count) clips with fewer frames after subsampling.
        max_length: Cut longer sources into consecutive clips of this many frames (after subsampling); a
            final piece shorter than ``min_length`` is dropped and counted. ``None`` keeps sources whole.
        on_size_change: What to do when the raw frames of one source change size part-way: ``"skip"`` the
            source (default), ``"resize"`` every frame anyway, or ``"split"`` the source at each change (see
            :class:`ClipOptions`).
    """

    #: Registry name of the loader, as used by :func:`open_video_source`.
    kind: ClassVar[str]
    #: What the root folder must contain, for error messages.
    expected_layout: ClassVar[str]

    def __init__(
        self,
        root: str | Path,
        *,
        image_size: ImageSize = 64,
        frame_stride: int = 1,
        min_length: int = 1,
        max_length: int | None = None,
        on_size_change: SizeChangePolicy = "skip",
    ) -> None:
        self.root = Path(root)
        self.options = ClipOptions(
            image_size=image_size,
            frame_stride=frame_stride,
            min_length=min_length,
            max_length=max_length,
            on_size_change=on_size_change,
        )
        self.report = LoadReport()
        #: ``(reason, name, fix)`` of the paths found while listing the root but not read (symlink loops, ...);
        #: recorded in ``report.ignored`` at the start of every pass.
        self._ignored: list[tuple[str, str, str]] = []
        if not self.root.exists():
            raise FileNotFoundError(
                f"{type(self).__name__}: {self.root} does not exist; expected {self.expected_layout}"
            )
        if not self.root.is_dir():
            raise NotADirectoryError(
                f"{type(self).__name__}: {self.root} is not a folder; expected {self.expected_layout}"
            )

    def __iter__(self) -> Iterator[VideoClip]:
        """Stream the clips of all sources, refreshing :attr:`report`.

        Raises:
            ValueError: At the end of the pass, if no usable clip was found.
        """
        self.report = LoadReport()
        for reason, name, fix in self._ignored:
            self.report.ignore(reason, name, fix=fix)
        yield from self._iter_clips()
        if self.report.read == 0:
            fix = self.report.fix_hint() or "check the files listed above"
            raise ValueError(
                f"{type(self).__name__}: no usable clips in {self.root}: {self.report.summary()}. Fix: {fix}"
            )

    def load_all(self) -> list[VideoClip]:
        """All clips in a list (fine for small sets; iterate for big ones). :attr:`report` describes the pass."""
        return list(self)

    @abstractmethod
    def _iter_clips(self) -> Iterator[VideoClip]:
        """Yield the clips of every source, recording every skip in ``self.report``."""

    def _builder(self, *, origin: str, name: str, source_fps: float | None) -> ClipBuilder:
        return ClipBuilder(
            origin=origin,
            name=name,
            options=self.options,
            report=self.report,
            fps=self.options.output_fps(source_fps),
        )

    def _name(self, path: Path) -> str:
        """``path`` relative to the root, for the report."""
        try:
            return path.relative_to(self.root).as_posix() or "."
        except ValueError:
            return str(path)

    def _walk(
        self, wanted: Callable[[str], bool] = lambda name: True, files_in: Callable[[Path], bool] = lambda folder: True
    ) -> TreeListing:
        """List the tree under the root (see :func:`walk_tree`), keeping what was not read for the report."""
        listing = walk_tree(self.root, wanted=wanted, files_in=files_in)
        self._ignored.extend(listing.problems)
        return listing

    def _no_sources(self, what: str) -> ValueError:
        ignored = "".join(f"; not read ({reason}): {name}" for reason, name, _ in self._ignored[:5])
        return ValueError(
            f"{type(self).__name__}: found no {what} in {self.root}; expected {self.expected_layout}{ignored}"
        )
