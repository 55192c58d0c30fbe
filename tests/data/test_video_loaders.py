"""Tests of the source-video loaders (veorl_torchrl.data.video) on tiny real media written with real codecs."""

from __future__ import annotations

import json
import os
import warnings
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its banner at info level otherwise

av = pytest.importorskip("av")

from veorl_torchrl.data.video import (  # noqa: E402 - after the importorskip
    LOADERS,
    BridgeRawLoader,
    ClipOptions,
    ImageFolderLoader,
    LeRobotLoader,
    LoadReport,
    NpzClipLoader,
    NuScenesLoader,
    VideoClip,
    VideoFolderLoader,
    natural_sort_key,
    open_video_source,
    resize_frames,
    validate_frames,
)
from veorl_torchrl.data.video import lerobot as lerobot_module  # noqa: E402

WIDTH, HEIGHT, FPS = 96, 72, 10
RED, GREEN, BLUE = (230, 30, 30), (30, 220, 30), (40, 40, 230)
BACKGROUND = (20, 20, 20)


def _has(codec: str) -> bool:
    """Whether this PyAV build can encode with ``codec``."""
    try:
        av.codec.Codec(codec, "w")
        return True
    except Exception:  # any failure means "not available in this build"
        return False


def _encoder(preferred: str) -> str:
    for name in (preferred, "libx264", "mpeg4"):
        if _has(name):
            return name
    pytest.skip("this PyAV build has none of libx264 / mpeg4 encoders", allow_module_level=True)


H264 = _encoder("libx264")
AV1 = _encoder("libsvtav1")


def moving_square(n: int, colour: tuple[int, int, int] = RED, start: int = 14) -> np.ndarray:
    """``n`` frames 72x96 of a 16-px square moving right one pixel per frame on a dark background."""
    frames = np.empty((n, HEIGHT, WIDTH, 3), dtype=np.uint8)
    frames[:] = BACKGROUND
    for t in range(n):
        frames[t, 28:44, start + t : start + t + 16] = colour
    return frames


def encode(path: Path, frames: np.ndarray, codec: str = H264, fps: int = FPS, gop: int | None = None) -> Path:
    """Write ``frames`` as a real video file with ``codec`` (a key frame every ``gop`` frames if given)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=fps)
        stream.width, stream.height, stream.pix_fmt = frames.shape[2], frames.shape[1], "yuv420p"
        stream.options = {"libx264": {"crf": "12"}, "libsvtav1": {"crf": "20", "preset": "12"}}.get(codec, {})
        if codec == "mpeg4":
            stream.bit_rate = 4_000_000
        if gop is not None:
            stream.codec_context.gop_size = gop
        for frame in frames:
            for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


def square_x(frames: np.ndarray, colour: tuple[int, int, int]) -> np.ndarray:
    """Horizontal centroid of the pixels close to ``colour`` in each frame (NaN when none)."""
    close = np.abs(frames.astype(np.int16) - np.array(colour, dtype=np.int16)).max(-1) < 70
    xs = np.arange(frames.shape[2])
    counts = close.sum((1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return (close.sum(1) * xs).sum(-1) / counts


def assert_content(frames: np.ndarray, expected_full_res: np.ndarray, colour: tuple[int, int, int]) -> None:
    """Decoded frames match the known synthetic ones after the same resize, within codec loss."""
    expected = resize_frames(expected_full_res, 64)
    assert frames.shape == expected.shape and frames.dtype == np.uint8
    assert np.abs(frames.astype(np.int16) - expected).mean() < 6
    got, want = square_x(frames, colour), square_x(expected, colour)
    np.testing.assert_allclose(got, want, atol=1.0)
    if len(frames) > 1:
        assert got[-1] > got[0]  # the square moves right


# ----------------------------------------------------------------------------- shared pieces
def test_resize_center_crops_to_the_target_aspect():
    frame = np.zeros((1, 72, 96, 3), dtype=np.uint8)
    frame[:, :, :12] = 255  # the 12-px margins left and right fall outside the centred 72x72 crop
    frame[:, :, -12:] = 255
    out = resize_frames(frame, 64)
    assert out.shape == (1, 64, 64, 3) and out.dtype == np.uint8
    assert out.max() <= 2
    wide = resize_frames(frame, (32, 96))  # wider than the source: rows are cropped instead
    assert wide.shape == (1, 32, 96, 3) and wide[0, :, 0].min() == 255
    chw = validate_frames(np.zeros((2, 3, 8, 8), dtype=np.uint8), "x")
    assert chw.shape == (2, 8, 8, 3)


def test_frame_validation_names_the_origin():
    with pytest.raises(ValueError, match=r"ep\.npz.*uint8"):
        validate_frames(np.zeros((2, 8, 8, 3), dtype=np.float32), "ep.npz")
    with pytest.raises(ValueError, match=r"ep\.npz.*\(T, H, W, 3\).*\(2, 8, 8\)"):
        validate_frames(np.zeros((2, 8, 8), dtype=np.uint8), "ep.npz")
    with pytest.raises(ValueError, match="VideoClip from 'o'"):
        VideoClip(np.zeros((2, 8, 8), dtype=np.uint8), "o")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"frame_stride": 0}, "frame_stride must be an int >= 1"),
        ({"image_size": (64,)}, "image_size"),
        ({"min_length": 10, "max_length": 5}, "max_length=5 is smaller than min_length=10"),
    ],
)
def test_clip_options_reject_bad_values(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ClipOptions(**kwargs)


def test_report_summary_lists_reasons_and_names():
    report = LoadReport()
    report.add_clip(3000)
    report.add_clip(410)
    report.skip("too short (<20 frames)", "a.mp4 (5 frames)")
    report.skip("too short (<20 frames)", "b.mp4 (7 frames)")
    report.skip("corrupt", "c.mp4 (invalid data found when processing input)")
    assert report.summary() == (
        "read 2 clips (3,410 frames); skipped 3: too short (<20 frames): a.mp4 (5 frames), b.mp4 (7 frames); "
        "corrupt: c.mp4 (invalid data found when processing input)"
    )
    for i in range(8):
        report.note("dropped action/reward keys", f"{i}.npz")
    assert "dropped action/reward keys (8): 0.npz, 1.npz, 2.npz, 3.npz, 4.npz, ... and 3 more" in report.summary()


def test_natural_sort_orders_numbers_by_value():
    names = ["im_10.jpg", "im_2.jpg", "im_1.jpg", "b/x", "a10/x", "a2/x"]
    assert sorted(names, key=natural_sort_key) == ["a2/x", "a10/x", "b/x", "im_1.jpg", "im_2.jpg", "im_10.jpg"]


def test_registry_names_every_kind():
    assert set(LOADERS) == {"video_folder", "image_folders", "bridge", "nuscenes", "npz", "lerobot"}
    with pytest.raises(ValueError, match="unknown kind 'youtube'; choose one of bridge, image_folders"):
        open_video_source("youtube", ".")


@pytest.mark.parametrize("kind", sorted(LOADERS))
def test_missing_and_empty_roots_fail_clearly(kind, tmp_path):
    missing = tmp_path / "nope"
    with pytest.raises(FileNotFoundError, match=f"{missing}.*does not exist; expected"):
        open_video_source(kind, missing)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("not media")
    with pytest.raises((ValueError, FileNotFoundError), match=r"expected|not found") as info:
        open_video_source(kind, empty)
    assert str(empty) in str(info.value)


# ----------------------------------------------------------------------------- video folders
@pytest.fixture(scope="module")
def video_dir(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("videos")
    encode(root / "a" / "v10.mp4", moving_square(32, GREEN))  # found recursively, sorted after v2.mp4
    encode(root / "a" / "v2.mp4", moving_square(40, RED))
    return root


def test_video_folder_reads_frames_with_stride(video_dir):
    loader = VideoFolderLoader(video_dir, frame_stride=2)
    clips = loader.load_all()
    assert [Path(c.origin).name for c in clips] == ["v2.mp4", "v10.mp4"]  # natural order of relative paths
    assert [len(c) for c in clips] == [20, 16]
    assert all(c.frames.shape[1:] == (64, 64, 3) and c.frames.dtype == np.uint8 for c in clips)
    assert all(c.fps == pytest.approx(FPS / 2) for c in clips)
    assert_content(clips[0].frames, moving_square(40, RED)[::2], RED)
    assert_content(clips[1].frames, moving_square(32, GREEN)[::2], GREEN)
    assert loader.report.read == 2 and loader.report.frames == 36 and not loader.report.skipped


def test_video_folder_chunks_long_videos_and_counts_dropped_tails(video_dir):
    loader = VideoFolderLoader(video_dir, min_length=8, max_length=15)
    clips = loader.load_all()
    assert [(Path(c.origin).name, len(c)) for c in clips] == [
        ("v2.mp4#seg000", 15),
        ("v2.mp4#seg001", 15),
        ("v2.mp4#seg002", 10),
        ("v10.mp4#seg000", 15),
        ("v10.mp4#seg001", 15),
    ]
    assert loader.report.skipped == {"chunk tail too short (<8 frames)": ["a/v10.mp4#seg002 (2 frames)"]}
    assert_content(clips[1].frames, moving_square(40, RED)[15:30], RED)


def test_video_folder_reports_corrupt_and_short_files_and_loads_the_rest(video_dir, tmp_path):
    for name in ("a/v10.mp4", "a/v2.mp4"):
        (tmp_path / name).parent.mkdir(exist_ok=True)
        (tmp_path / name).write_bytes((video_dir / name).read_bytes())
    (tmp_path / "garbage.mp4").write_bytes(os.urandom(2000))
    whole = (video_dir / "a" / "v10.mp4").read_bytes()
    (tmp_path / "truncated.mp4").write_bytes(whole[: len(whole) // 2])
    encode(tmp_path / "short.webm", moving_square(5), codec="libvpx-vp9" if _has("libvpx-vp9") else H264)
    loader = VideoFolderLoader(tmp_path, min_length=10)
    clips = list(loader)
    assert [Path(c.origin).name for c in clips] == ["v2.mp4", "v10.mp4"]
    skipped = loader.report.skipped
    assert skipped["too short (<10 frames)"] == ["short.webm (5 frames)"]
    corrupt = skipped["corrupt"]
    assert [entry.split(" ")[0] for entry in corrupt] == ["garbage.mp4", "truncated.mp4"]
    assert all("(" in entry and len(entry) > len("truncated.mp4 ()") for entry in corrupt)
    summary = loader.report.summary()
    assert summary.startswith("read 2 clips (72 frames); skipped 3: ") and "garbage.mp4" in summary


def test_nothing_usable_raises_with_summary_and_fix(video_dir):
    loader = VideoFolderLoader(video_dir, min_length=100)
    with pytest.raises(ValueError, match=r"no usable clips .*too short \(<100 frames\).*lower min_length \(now 100\)"):
        loader.load_all()


# ----------------------------------------------------------------------------- image folders
def _write_frames(folder: Path, frames: np.ndarray, pattern: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for t, frame in enumerate(frames):
        Image.fromarray(frame).save(folder / pattern.format(t=t), quality=95)


def test_image_folders_sort_frames_naturally_and_skip_unreadable_trajectories(tmp_path):
    _write_frames(tmp_path / "traj_a", moving_square(12, RED), "f{t}.png")  # f2.png < f10.png
    _write_frames(tmp_path / "traj_b", moving_square(14, GREEN), "{t}.jpg")
    _write_frames(tmp_path / "traj_c", moving_square(12, BLUE), "{t}.jpg")
    (tmp_path / "traj_c" / "5.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    loader = ImageFolderLoader(tmp_path, fps=10.0)
    clips = loader.load_all()
    assert [Path(c.origin).name for c in clips] == ["traj_a", "traj_b"]
    assert [len(c) for c in clips] == [12, 14] and clips[0].fps == 10.0
    assert_content(clips[0].frames, moving_square(12, RED), RED)
    assert_content(clips[1].frames, moving_square(14, GREEN), GREEN)
    (entry,) = loader.report.skipped["unreadable image"]
    assert entry.startswith("traj_c (5.jpg: ")


def test_bridge_raw_layout_filters_short_and_holed_trajectories(tmp_path):
    raw = tmp_path / "toykitchen1" / "put_cup" / "00" / "2022-01-01" / "raw" / "traj_group0"
    _write_frames(raw / "traj0" / "images0", moving_square(25, RED), "im_{t}.jpg")
    _write_frames(raw / "traj0" / "images1", moving_square(25, BLUE), "im_{t}.jpg")
    _write_frames(raw / "traj1" / "images0", moving_square(12, GREEN), "im_{t}.jpg")  # < 20 steps
    _write_frames(raw / "traj2" / "images0", moving_square(24, GREEN), "im_{t}.jpg")
    (raw / "traj2" / "images0" / "im_7.jpg").unlink()
    (raw / "traj0" / "obs_dict.pkl").write_bytes(b"ignored")
    loader = BridgeRawLoader(tmp_path)
    (clip,) = loader.load_all()
    assert len(clip) == 25 and clip.fps == 5.0 and clip.origin.endswith("traj0/images0")
    assert_content(clip.frames, moving_square(25, RED), RED)  # im_10 sorted after im_9
    skipped = loader.report.skipped
    assert skipped["too short (<20 frames)"] == [str(Path(*raw.relative_to(tmp_path).parts, "traj1")) + " (12 frames)"]
    assert len(skipped["missing frames"]) == 1 and skipped["missing frames"][0].endswith("traj2 (im_7)")
    (other,) = BridgeRawLoader(tmp_path, camera="images1").load_all()
    assert_content(other.frames, moving_square(25, BLUE), BLUE)
    with pytest.raises(ValueError, match=r"camera 'images7'; cameras present: images0, images1"):
        BridgeRawLoader(tmp_path, camera="images7")


def test_nuscenes_union_sorted_by_time_grouped_by_log_and_split_at_gaps(tmp_path):
    frames = moving_square(30, RED)
    period_us = 83_333  # about 12 Hz
    stamps = [1_500_000_000_000_000 + t * period_us + (2_000_000 if t >= 18 else 0) for t in range(30)]
    for t, stamp in enumerate(stamps):  # every 6th frame is a 2 Hz key frame in samples/, the rest in sweeps/
        split = "samples" if t % 6 == 0 else "sweeps"
        folder = tmp_path / split / "CAM_FRONT"
        folder.mkdir(parents=True, exist_ok=True)
        Image.fromarray(frames[t]).save(folder / f"n008-2018-08-01-15-16-36-0400__CAM_FRONT__{stamp}.jpg", quality=95)
    for t in range(10):
        name = f"n015-2018-07-18-11-07-57+0800__CAM_FRONT__{1_600_000_000_000_000 + t * period_us}.jpg"
        Image.fromarray(moving_square(10, GREEN)[t]).save(tmp_path / "sweeps" / "CAM_FRONT" / name, quality=95)
    (tmp_path / "sweeps" / "CAM_FRONT" / "stray.jpg").write_bytes(b"")
    loader = NuScenesLoader(tmp_path, min_length=2)
    clips = loader.load_all()
    assert [len(c) for c in clips] == [18, 12, 10]
    assert clips[0].origin.endswith(f"CAM_FRONT/n008-2018-08-01-15-16-36-0400@{stamps[0]}")
    assert clips[0].fps == pytest.approx(12.0, rel=1e-3)
    assert_content(clips[0].frames, frames[:18], RED)
    assert_content(clips[1].frames, frames[18:], RED)
    assert_content(clips[2].frames, moving_square(10, GREEN), GREEN)
    assert loader.report.skipped["unrecognised file name"] == ["sweeps/CAM_FRONT/stray.jpg"]
    merged = NuScenesLoader(tmp_path, max_gap_s=3.0, frame_stride=3).load_all()
    assert [len(c) for c in merged] == [10, 4]


# ----------------------------------------------------------------------------- npz
def test_npz_drops_actions_with_one_warning_and_reports_files_without_images(tmp_path):
    frames = moving_square(20, RED)
    np.savez_compressed(tmp_path / "ep_0.npz", image=frames, action=np.ones((20, 4)), reward=np.ones(20))
    np.savez_compressed(tmp_path / "ep_1.npz", pixels=frames[:12].transpose(0, 3, 1, 2), action=np.ones((12, 4)))
    np.savez_compressed(tmp_path / "ep_2.npz", image=resize_frames(frames, 64))
    np.savez_compressed(tmp_path / "ep_3.npz", state=np.zeros((20, 3)), image=frames.astype(np.float32))
    (tmp_path / "ep_4.npz").write_bytes(b"PK\x03\x04 truncated")
    loader = NpzClipLoader(tmp_path, frame_stride=2)
    with pytest.warns(UserWarning, match="ep_0.npz holds action/reward keys") as caught:
        clips = loader.load_all()
    assert len([w for w in caught if "action/reward" in str(w.message)]) == 1
    assert [len(c) for c in clips] == [10, 6, 10]
    assert all(isinstance(c, VideoClip) and c.frames.shape[1:] == (64, 64, 3) for c in clips)
    assert set(vars(clips[0])) == {"frames", "origin", "fps"}  # no action or reward travels with a clip
    assert_content(clips[0].frames, frames[::2], RED)
    assert_content(clips[1].frames, frames[:12:2], RED)
    report = loader.report
    assert report.notes == {"dropped action/reward keys": ["ep_0.npz", "ep_1.npz"]}
    (not_uint8,) = report.skipped["frames not uint8"]  # float frames in [0, 255]: cast, do not scale
    assert not_uint8.startswith("ep_3.npz (key 'image' float32 (20, 72, 96, 3): values in [20, 230], already in")
    assert "x.round().astype(np.uint8)" in not_uint8 and "* 255" not in not_uint8
    assert report.skipped["corrupt"][0].startswith("ep_4.npz (")
    assert "dropped action/reward keys (2): ep_0.npz, ep_1.npz" in report.summary()


def test_npz_with_nothing_usable_raises_naming_the_keys(tmp_path):
    np.savez(tmp_path / "ep.npz", obs=np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"ep\.npz \(keys: obs float64 \(5, 3\).*np\.savez\(path, image=frames\)"):
        NpzClipLoader(tmp_path).load_all()


# ----------------------------------------------------------------------------- LeRobot
VIDEO_KEY = "observation.images.top"


def _info(version: str, video_path: str, **extra) -> dict:
    return {
        "codebase_version": version,
        "fps": FPS,
        "chunks_size": 1000,
        "video_path": video_path,
        "features": {
            "action": {"dtype": "float32", "shape": [6]},
            VIDEO_KEY: {"dtype": "video", "shape": [HEIGHT, WIDTH, 3], "info": {"video.fps": FPS}},
            "observation.images.wrist": {"dtype": "video", "shape": [HEIGHT, WIDTH, 3]},
        },
        **extra,
    }


def test_lerobot_v21_one_video_per_episode(tmp_path):
    template = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
    (tmp_path / "meta").mkdir()
    (tmp_path / "meta" / "info.json").write_text(json.dumps(_info("v2.1", template, total_episodes=2)))
    rows = [{"episode_index": i, "tasks": ["push"], "length": n} for i, n in enumerate([18, 24])]
    (tmp_path / "meta" / "episodes.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
    colours = [RED, GREEN]
    for row, colour in zip(rows, colours, strict=True):
        path = tmp_path / template.format(episode_chunk=0, video_key=VIDEO_KEY, episode_index=row["episode_index"])
        encode(path, moving_square(row["length"], colour), codec=AV1)
    loader = LeRobotLoader(tmp_path)
    assert loader.video_key == VIDEO_KEY  # the first video feature
    clips = loader.load_all()
    assert [len(c) for c in clips] == [18, 24] and all(c.fps == FPS for c in clips)
    assert clips[1].origin.endswith("episode_000001.mp4#episode_000001")
    for clip, row, colour in zip(clips, rows, colours, strict=True):
        assert_content(clip.frames, moving_square(row["length"], colour), colour)
    assert not loader.report.skipped and not loader.report.notes
    wrist = LeRobotLoader(tmp_path, video_key="observation.images.wrist")
    with pytest.raises(ValueError, match="no usable clips.*missing video: episode_000000"):
        wrist.load_all()
    with pytest.raises(ValueError, match=r"video_key='cam'.*available: observation\.images\.top, observation\.images"):
        LeRobotLoader(tmp_path, video_key="cam")


def _write_v3(
    root: Path, lengths: list[int], colours: list[tuple[int, int, int]], codec: str = AV1, gop: int | None = None
) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    template = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps(_info("v3.0", template, total_episodes=len(lengths))))
    frames = np.concatenate([moving_square(n, c) for n, c in zip(lengths, colours, strict=True)])
    encode(root / template.format(video_key=VIDEO_KEY, chunk_index=0, file_index=0), frames, codec=codec, gop=gop)
    bounds = np.concatenate([[0], np.cumsum(lengths)]) / FPS
    prefix = f"videos/{VIDEO_KEY}/"
    table = pa.table(
        {
            "episode_index": list(range(len(lengths))),
            "length": lengths,
            "data/chunk_index": [0] * len(lengths),
            "data/file_index": [0] * len(lengths),
            f"{prefix}chunk_index": [0] * len(lengths),
            f"{prefix}file_index": [0] * len(lengths),
            f"{prefix}from_timestamp": bounds[:-1].tolist(),
            f"{prefix}to_timestamp": bounds[1:].tolist(),
        }
    )
    pq.write_table(table, root / "meta" / "episodes" / "chunk-000" / "file-000.parquet")


def test_lerobot_v30_splits_back_to_back_episodes_by_timestamps(tmp_path, monkeypatch):
    pytest.importorskip("pyarrow")
    lengths, colours = [12, 15, 11], [RED, GREEN, BLUE]
    _write_v3(tmp_path, lengths, colours)
    loader = LeRobotLoader(tmp_path)
    clips = loader.load_all()
    assert [len(c) for c in clips] == lengths
    assert [c.origin.rsplit("#", 1)[1] for c in clips] == ["episode_000000", "episode_000001", "episode_000002"]
    for clip, n, colour in zip(clips, lengths, colours, strict=True):
        assert_content(clip.frames, moving_square(n, colour), colour)  # boundary frames in the right episode
    assert not loader.report.skipped and not loader.report.notes
    strided = LeRobotLoader(tmp_path, frame_stride=2, max_length=4, min_length=2).load_all()
    assert [len(c) for c in strided] == [4, 2, 4, 4, 4, 2]  # 6, 8 and 6 frames, chunked per episode
    assert strided[2].origin.endswith("#episode_000001#seg000") and strided[2].fps == FPS / 2
    monkeypatch.setattr(lerobot_module, "_SEEK_GAP_S", 0.1)  # force a seek between the wanted episodes
    (only_last,) = LeRobotLoader(tmp_path, episodes=[2]).load_all()
    assert_content(only_last.frames, moving_square(11, BLUE), BLUE)
    first, last = LeRobotLoader(tmp_path, episodes=[0, 2]).load_all()
    assert (len(first), len(last)) == (12, 11)
    assert_content(last.frames, moving_square(11, BLUE), BLUE)
    with pytest.raises(ValueError, match=r"episodes \[7\] are not in"):
        LeRobotLoader(tmp_path, episodes=[7])


def test_lerobot_v30_reports_length_mismatch_and_bad_columns(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    _write_v3(tmp_path, [10, 10], [RED, GREEN], codec=H264)
    table_path = tmp_path / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(table_path)
    pq.write_table(table.set_column(1, "length", [[10, 12]]), table_path)
    loader = LeRobotLoader(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert [len(c) for c in loader.load_all()] == [10, 10]
    assert loader.report.notes == {"decoded frame count differs from metadata length": ["episode_000001 (10 vs 12)"]}
    pq.write_table(table.drop_columns([f"videos/{VIDEO_KEY}/to_timestamp"]), table_path)
    with pytest.raises(ValueError, match=r"lacks columns \['videos/observation\.images\.top/to_timestamp'\]"):
        LeRobotLoader(tmp_path)


def test_lerobot_v30_seeks_to_distant_episodes_and_recovers_from_overshooting_seeks(tmp_path, monkeypatch):
    pytest.importorskip("pyarrow")
    lengths, colours = [20, 20, 20], [RED, GREEN, BLUE]
    _write_v3(tmp_path, lengths, colours, codec=H264, gop=7)  # key frames at 0, 0.7, ..., 3.5, 4.2 s
    monkeypatch.setattr(lerobot_module, "_SEEK_GAP_S", 0.5)
    starts: list[float | None] = []
    decode = lerobot_module.VideoReader.frames

    def recording(self, start_s=None):
        starts.append(start_s)
        return decode(self, start_s)

    monkeypatch.setattr(lerobot_module.VideoReader, "frames", recording)
    first, last = LeRobotLoader(tmp_path, episodes=[0, 2]).load_all()
    assert starts == [None, pytest.approx(4.0 - 0.05)]  # decoded from the start, then one seek before 4.0 s
    assert (len(first), len(last)) == (20, 20)
    assert_content(first.frames, moving_square(20, RED), RED)
    assert_content(last.frames, moving_square(20, BLUE), BLUE)

    def overshooting(self, start_s=None):  # a container whose seek lands after the requested time
        for time_s, frame in decode(self, start_s):
            if start_s is None or time_s > start_s + 0.3:
                yield time_s, frame

    monkeypatch.setattr(lerobot_module.VideoReader, "frames", overshooting)
    first, last = LeRobotLoader(tmp_path, episodes=[0, 2]).load_all()
    assert (len(first), len(last)) == (20, 20)  # fell back to decoding from the start
    assert_content(last.frames, moving_square(20, BLUE), BLUE)


def test_prescaled_decoding_matches_pil_only_decoding(tmp_path):
    big = np.repeat(np.repeat(moving_square(6, RED), 4, axis=1), 4, axis=2)  # 288 x 384
    encode(tmp_path / "big.mp4", big)
    (fast,) = VideoFolderLoader(tmp_path).load_all()
    (exact,) = VideoFolderLoader(tmp_path, prescale=False).load_all()
    assert np.abs(fast.frames.astype(np.int16) - exact.frames).mean() < 2
    assert_content(fast.frames, big, RED)
