"""``VideoFolderLoader``: a folder (searched recursively) of video files, decoded with PyAV."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

from veorl_torchrl.data.natural_sort import natural_sort_key
from veorl_torchrl.data.video.clip import VideoClip
from veorl_torchrl.data.video.loader import ClipLoader
from veorl_torchrl.data.video.options import ImageSize, SizeChangePolicy
from veorl_torchrl.data.video.video_decoder import VideoDecodeError, VideoReader, frame_to_array

__all__ = ["VIDEO_EXTENSIONS", "VideoFolderLoader"]

VIDEO_EXTENSIONS: tuple[str, ...] = (".mp4", ".webm", ".mkv", ".avi", ".mov")

_CORRUPT = "corrupt"
_CORRUPT_FIX = "re-encode or remove the corrupt files (ffmpeg -i in.mp4 out.mp4 shows FFmpeg's own error)"


class VideoFolderLoader(ClipLoader):
    """Clips from every video file under ``root`` (recursively, natural sort order of the paths).

    Each file is decoded with PyAV (FFmpeg; H.264, HEVC, VP9, AV1, MPEG-4, MJPEG, ...) and converted to RGB.
    Frames are subsampled and resized while decoding, so only the current chunk is held in memory, at the
    output size. Long videos are cut into consecutive ``max_length`` clips (MineRL-Navigate style
    500-frame clips: ``max_length=500``), named ``<file>#seg000``, ``<file>#seg001``, ...

    A file that cannot be opened or decoded is skipped and named in :attr:`report` under ``"corrupt"`` with
    FFmpeg's reason. If decoding fails part-way, the clips already yielded from that file stay, and the
    unfinished chunk is dropped (the report says how many frames were lost). FFmpeg conceals some damage
    without reporting it, so a damaged file can still load with glitched frames. A stream whose resolution
    changes part-way is handled by ``on_size_change`` (see :class:`ClipOptions`).

    Args:
        root: Folder searched recursively for video files.
        extensions: File suffixes to read (case-insensitive).
        prescale: Let FFmpeg's swscale shrink large frames (area averaging) to about twice the output size
            before the PIL crop-and-resize: 1.5-3x faster end to end on 360p-720p. ``False`` resizes full-resolution
            RGB frames with PIL only.
        image_size: See :class:`ClipLoader`.
        frame_stride: See :class:`ClipLoader`.
        min_length: See :class:`ClipLoader`.
        max_length: See :class:`ClipLoader`.
        on_size_change: See :class:`ClipLoader`.
    """

    kind = "video_folder"
    expected_layout = f"a folder holding video files ({', '.join(VIDEO_EXTENSIONS)}), searched recursively"

    def __init__(
        self,
        root: str | Path,
        *,
        extensions: Sequence[str] = VIDEO_EXTENSIONS,
        prescale: bool = True,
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
        self.prescale = prescale
        suffixes = {ext.lower() if ext.startswith(".") else f".{ext.lower()}" for ext in extensions}
        listing = self._walk(wanted=lambda name: Path(name).suffix.lower() in suffixes)
        self.files = sorted(
            listing.files(lambda p: p.suffix.lower() in suffixes),
            key=lambda p: natural_sort_key(p.relative_to(self.root)),
        )
        if not self.files:
            raise self._no_sources(f"video files ({', '.join(sorted(suffixes))})")

    def _iter_clips(self) -> Iterator[VideoClip]:
        for path in self.files:
            yield from self._iter_file(path)

    def _iter_file(self, path: Path) -> Iterator[VideoClip]:
        name = self._name(path)
        try:
            reader = VideoReader(path)
        except VideoDecodeError as error:
            self.report.skip(_CORRUPT, f"{name} ({error})", fix=_CORRUPT_FIX)
            return
        with reader:
            builder = self._builder(origin=str(path), name=name, source_fps=reader.fps)
            index = -1
            try:
                for index, (_, frame) in enumerate(reader.frames()):
                    if self.options.keeps(index):
                        array = frame_to_array(frame, self.options.image_size, prescale=self.prescale)
                        clip = builder.feed(array, size=(frame.width, frame.height), index=index)
                        if clip is not None:
                            yield clip
                        if builder.stopped:  # skipped for mixed frame sizes: no need to decode the rest
                            return
            except VideoDecodeError as error:
                builder.abandon(_CORRUPT, f"{error} after {index + 1} frames", fix=_CORRUPT_FIX)
                return
            clip = builder.finish()
            if clip is not None:
                yield clip
