"""``LeRobotLoader``: the camera videos of a local LeRobot dataset (v2.x or v3.0), one clip per episode.

Fields relied on (checked against LeRobot's ``datasets/utils.py`` constants and several datasets' files):

* ``meta/info.json``: ``codebase_version`` (``"v2.0"``, ``"v2.1"`` or ``"v3.0"``), ``fps``, ``features``
  (``{key: {"dtype": "video", ...}}`` marks the cameras), ``video_path`` (a ``str.format`` template),
  ``chunks_size`` (v2.x, default 1000) and ``total_episodes`` (v2.x, used only when
  ``meta/episodes.jsonl`` is missing). ``data_path`` and the parquet frame tables are not needed: clips
  carry no actions.
* v2.x: one mp4 per episode at ``video_path`` formatted with ``episode_chunk = episode_index //
  chunks_size``, ``episode_index`` and ``video_key`` (default
  ``videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4``); episodes listed in
  ``meta/episodes.jsonl`` (``episode_index``, ``length``).
* v3.0: ``meta/episodes/chunk-*/file-*.parquet`` rows with ``episode_index``, ``length`` (optional here)
  and ``videos/<video_key>/{chunk_index,file_index,from_timestamp,to_timestamp}``; the episodes of one
  ``video_path`` file (default ``videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4``)
  lie back to back, episode ``e`` in the time span ``[from_timestamp, to_timestamp)`` of that file.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import ModuleType
from typing import Any

from veorl_torchrl.data.natural_sort import natural_sort_key
from veorl_torchrl.data.video.clip import VideoClip
from veorl_torchrl.data.video.clip_builder import ClipBuilder
from veorl_torchrl.data.video.loader import ClipLoader
from veorl_torchrl.data.video.options import ImageSize, SizeChangePolicy
from veorl_torchrl.data.video.video_decoder import VideoDecodeError, VideoReader, frame_to_array

__all__ = ["LeRobotLoader"]

_V2_VIDEO_PATH = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
_V3_VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
#: Seek instead of decoding through when the next wanted episode starts this much later (seconds).
_SEEK_GAP_S = 5.0
_CORRUPT_FIX = "re-encode or re-download the listed video files"


def _import_pyarrow_parquet() -> ModuleType:
    try:
        import pyarrow.parquet as pq
    except ImportError as error:  # pragma: no cover - depends on the environment
        raise ImportError("reading LeRobot v3.0 episode tables needs pyarrow; fix: pip install pyarrow") from error
    return pq


@dataclass(frozen=True)
class _Episode:
    """Where one episode's frames are: a video file and, for v3.0, a time span inside it."""

    index: int
    video: Path
    start_s: float | None = None  # None: the whole file (v2.x)
    end_s: float | None = None
    length: int | None = None

    @property
    def name(self) -> str:
        return f"episode_{self.index:06d}"


class LeRobotLoader(ClipLoader):
    """Clips of one camera of a local LeRobot v2.x / v3.0 dataset; nothing is downloaded.

    Episodes are decoded with PyAV (AV1, LeRobot's default codec, included). For v3.0, the episodes of one
    video file are decoded in a single pass (seeking across gaps when only some episodes are wanted); a
    frame with presentation time ``t`` (``pts * time_base``) belongs to the episode with
    ``from_timestamp <= t < to_timestamp``, compared on the frame grid: both bounds are shifted down by half
    a frame period (``0.5 / fps``) so that float rounding of either side cannot move a boundary frame into
    the neighbouring episode. The frame stride restarts at each episode's first frame. When ``length`` is
    known, a decoded frame count that differs from it is listed in ``report.notes``. An episode whose frames
    change resolution part-way is handled by ``on_size_change`` (see :class:`ClipOptions`). Missing or
    undecodable video files skip their episodes, named in the report. Clip origins are
    ``<video file>#episode_<index:06d>``. See the module docstring for the fields read.

    Args:
        root: The dataset folder (holding ``meta/info.json``).
        video_key: The camera feature, e.g. ``"observation.images.top"``; ``None`` takes the first feature
            with dtype ``"video"`` in ``info.json``.
        episodes: Episode indices to read (``None``: all).
        prescale: Let FFmpeg's swscale shrink large frames (area averaging) to about twice the output size
            before the PIL crop-and-resize: 1.5-3x faster end to end on 360p-720p. ``False`` resizes full-resolution
            RGB frames with PIL only.
        image_size: See :class:`ClipLoader`.
        frame_stride: See :class:`ClipLoader`.
        min_length: See :class:`ClipLoader`.
        max_length: See :class:`ClipLoader`.
        on_size_change: See :class:`ClipLoader`.
    """

    kind = "lerobot"
    expected_layout = "a local LeRobot v2.x/v3.0 dataset: meta/info.json plus videos/"

    def __init__(
        self,
        root: str | Path,
        *,
        video_key: str | None = None,
        episodes: Iterable[int] | None = None,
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
        info_path = self.root / "meta" / "info.json"
        if not info_path.is_file():
            raise FileNotFoundError(f"LeRobotLoader: {info_path} not found; expected {self.expected_layout}")
        try:
            info = json.loads(info_path.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ValueError(f"LeRobotLoader: {info_path} is not valid JSON ({error})") from error
        self.info: dict[str, Any] = info
        self.version = str(info.get("codebase_version", ""))
        if not self.version.startswith(("v2.", "v3.")):
            raise ValueError(
                f"LeRobotLoader: {info_path} has codebase_version={info.get('codebase_version')!r}; supported are "
                "v2.0, v2.1 and v3.0; fix: convert the dataset with LeRobot's conversion scripts"
            )
        fps = info.get("fps")
        if not isinstance(fps, int | float) or isinstance(fps, bool) or fps <= 0:
            raise ValueError(f"LeRobotLoader: {info_path} field 'fps' must be a positive number, got {fps!r}")
        self.fps = float(fps)
        self.video_key = self._pick_video_key(info_path, info.get("features"), video_key)
        default_template = _V3_VIDEO_PATH if self.version.startswith("v3.") else _V2_VIDEO_PATH
        self.video_path_template = str(info.get("video_path") or default_template)
        found = self._v3_episodes() if self.version.startswith("v3.") else self._v2_episodes()
        if episodes is not None:
            wanted = set(episodes)
            missing = sorted(wanted - {ep.index for ep in found})
            if missing:
                have = sorted(ep.index for ep in found)
                have_text = f"{have[0]}..{have[-1]} ({len(have)} episodes)" if have else "none"
                raise ValueError(f"LeRobotLoader: episodes {missing[:10]} are not in {self.root} (it has {have_text})")
            found = [ep for ep in found if ep.index in wanted]
        if not found:
            raise self._no_sources("episodes")
        self.episodes: list[_Episode] = sorted(found, key=lambda ep: ep.index)

    # ---------------------------------------------------------------- listing
    @staticmethod
    def _pick_video_key(info_path: Path, features: object, video_key: str | None) -> str:
        if not isinstance(features, dict):
            raise ValueError(f"LeRobotLoader: {info_path} has no 'features' mapping")
        videos = [key for key, spec in features.items() if isinstance(spec, dict) and spec.get("dtype") == "video"]
        if not videos:
            dtypes = ", ".join(
                f"{key} ({spec.get('dtype')})" for key, spec in features.items() if isinstance(spec, dict)
            )
            raise ValueError(
                f"LeRobotLoader: {info_path} has no feature with dtype 'video' (features: {dtypes}); "
                "datasets that store frames as 'image' inside the parquet tables are not supported"
            )
        if video_key is None:
            return videos[0]
        if video_key not in videos:
            raise ValueError(
                f"LeRobotLoader: video_key={video_key!r} is not a video feature of {info_path}; "
                f"available: {', '.join(videos)}"
            )
        return video_key

    def _video_path(self, **fields: int) -> Path:
        try:
            relative = self.video_path_template.format(video_key=self.video_key, **fields)
        except (KeyError, IndexError, ValueError) as error:
            raise ValueError(
                f"LeRobotLoader: meta/info.json field video_path={self.video_path_template!r} cannot be "
                f"formatted with video_key and {', '.join(fields)} ({type(error).__name__}: {error})"
            ) from error
        return self.root / relative

    def _v2_episodes(self) -> list[_Episode]:
        chunks_size = int(self.info.get("chunks_size") or 1000)
        listing = self.root / "meta" / "episodes.jsonl"
        rows: list[tuple[int, int | None]] = []
        if listing.is_file():
            for number, line in enumerate(listing.read_text().splitlines(), start=1):
                if not line.strip():
                    continue
                try:
                    row = json.loads(line)
                    rows.append((int(row["episode_index"]), int(row["length"]) if "length" in row else None))
                except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
                    raise ValueError(
                        f"LeRobotLoader: {listing} line {number} is not a JSON object with an integer "
                        f"'episode_index' ({type(error).__name__}: {error})"
                    ) from error
        else:
            total = self.info.get("total_episodes")
            if not isinstance(total, int):
                raise ValueError(
                    f"LeRobotLoader: neither {listing} nor an integer 'total_episodes' in meta/info.json "
                    f"(got {total!r}) says which episodes exist"
                )
            rows = [(index, None) for index in range(total)]
        return [
            _Episode(
                index=index,
                video=self._video_path(episode_chunk=index // chunks_size, episode_index=index),
                length=length,
            )
            for index, length in rows
        ]

    def _v3_episodes(self) -> list[_Episode]:
        pq = _import_pyarrow_parquet()
        tables = sorted(
            (self.root / "meta" / "episodes").glob("chunk-*/file-*.parquet"),
            key=lambda p: natural_sort_key(p.relative_to(self.root)),
        )
        if not tables:
            raise FileNotFoundError(
                f"LeRobotLoader: no episode tables meta/episodes/chunk-*/file-*.parquet in {self.root} "
                f"(codebase_version {self.version})"
            )
        prefix = f"videos/{self.video_key}/"
        columns = [f"{prefix}{field}" for field in ("chunk_index", "file_index", "from_timestamp", "to_timestamp")]
        episodes = []
        for table_path in tables:
            names = pq.read_schema(table_path).names
            missing = [c for c in ["episode_index", *columns] if c not in names]
            if missing:
                cameras = sorted({c.split("/")[1] for c in names if c.startswith("videos/") and c.count("/") >= 2})
                raise ValueError(
                    f"LeRobotLoader: {table_path} lacks columns {missing}; video keys with columns there: "
                    f"{', '.join(cameras) or 'none'}"
                )
            wanted = ["episode_index", *columns] + (["length"] if "length" in names else [])
            table = pq.read_table(table_path, columns=wanted).to_pydict()
            for row in range(len(table["episode_index"])):
                length = table["length"][row] if "length" in table else None
                episodes.append(
                    _Episode(
                        index=int(table["episode_index"][row]),
                        video=self._video_path(
                            chunk_index=int(table[columns[0]][row]), file_index=int(table[columns[1]][row])
                        ),
                        start_s=float(table[columns[2]][row]),
                        end_s=float(table[columns[3]][row]),
                        length=None if length is None else int(length),
                    )
                )
        return episodes

    # ---------------------------------------------------------------- decoding
    def _iter_clips(self) -> Iterator[VideoClip]:
        groups: dict[Path, list[_Episode]] = {}
        for episode in self.episodes:
            groups.setdefault(episode.video, []).append(episode)
        for video, group in groups.items():
            group.sort(key=lambda ep: (ep.start_s or 0.0, ep.index))
            name = self._name(video)
            if not video.is_file():
                for episode in group:
                    self.report.skip(
                        "missing video",
                        f"{episode.name} ({name})",
                        fix="download the dataset's videos/ folder (or pick another video_key)",
                    )
                continue
            try:
                reader = VideoReader(video)
            except VideoDecodeError as error:
                for episode in group:
                    self.report.skip("corrupt", f"{episode.name} ({name}: {error})", fix=_CORRUPT_FIX)
                continue
            with reader:
                yield from self._split(reader, video, group)

    def _split(self, reader: VideoReader, video: Path, group: list[_Episode]) -> Iterator[VideoClip]:
        """Decode ``group`` (episodes of one file, sorted by start) in as few passes as possible."""
        half = 0.5 / self.fps
        position = 0  # index into group of the episode being filled
        builder: ClipBuilder | None = None
        count = 0  # raw frames of the current episode
        may_seek = True
        seek_to = group[0].start_s or 0.0
        while position < len(group):
            restart: float | None = None
            after_seek = seek_to > half and may_seek
            try:
                frames = reader.frames(start_s=seek_to - half if after_seek else None)
                for index, (time_s, frame) in enumerate(frames):
                    t = time_s if time_s is not None else index / self.fps
                    if after_seek and index == 0 and t > (group[position].start_s or 0.0) + half:
                        restart, may_seek = 0.0, False  # the seek overshot: decode from the start instead
                        break
                    while position < len(group) and t >= _end(group[position]) - half:
                        yield from self._finish(builder, group[position], count)
                        builder, count, position = None, 0, position + 1
                        upcoming = group[position].start_s if position < len(group) else None
                        if may_seek and upcoming is not None and upcoming - t > _SEEK_GAP_S:
                            restart = upcoming
                            break
                    if restart is not None or position == len(group):
                        break
                    episode = group[position]
                    if t < (episode.start_s or 0.0) - half:
                        continue
                    if builder is None:
                        builder = self._builder(
                            origin=f"{video}#{episode.name}", name=episode.name, source_fps=self.fps
                        )
                    if self.options.keeps(count):
                        array = frame_to_array(frame, self.options.image_size, prescale=self.prescale)
                        clip = builder.feed(array, size=(frame.width, frame.height), index=count)
                        if clip is not None:
                            yield clip
                    count += 1
            except VideoDecodeError as error:
                detail = f"{self._name(video)}: {error}"
                if builder is not None:
                    builder.abandon("corrupt", f"{detail} after {count} frames", fix=_CORRUPT_FIX)
                    position += 1
                for episode in group[position:]:
                    self.report.skip("corrupt", f"{episode.name} ({detail})", fix=_CORRUPT_FIX)
                return
            if restart is None:  # end of file: close the episode being filled and report the rest
                for episode in group[position:]:
                    yield from self._finish(builder, episode, count)
                    builder, count = None, 0
                return
            seek_to = restart

    def _finish(self, builder: ClipBuilder | None, episode: _Episode, count: int) -> Iterator[VideoClip]:
        if builder is None:
            span = "" if episode.start_s is None else f" in [{episode.start_s:.3f}, {episode.end_s:.3f}) s"
            self.report.skip(
                "no frames",
                f"{episode.name} ({self._name(episode.video)}{span})",
                fix="check the from/to timestamps in meta/episodes against the video",
            )
            return
        if episode.length is not None and count != episode.length:
            self.report.note(
                "decoded frame count differs from metadata length", f"{episode.name} ({count} vs {episode.length})"
            )
        clip = builder.finish()
        if clip is not None:
            yield clip


def _end(episode: _Episode) -> float:
    return math.inf if episode.end_s is None else episode.end_s
