"""Tests of the video helpers (veorl_torchrl.trainers.video): frame checks, mp4 writing, tiling and stacking."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch

from veorl_torchrl.trainers.video import as_video_array, stack_rows, tile_frames, write_video

av = pytest.importorskip("av")


def _levels(steps: int, height: int, width: int) -> np.ndarray:
    """``[T, H, W, 3]`` frames of one flat grey level each (so a lossy codec keeps their means)."""
    levels = np.linspace(30, 220, steps).astype(np.uint8)
    return np.broadcast_to(levels[:, None, None, None], (steps, height, width, 3)).copy()


def _decode(path) -> np.ndarray:
    with av.open(str(path)) as container:
        return np.stack([frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)])


def _random_video(steps: int, height: int, width: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (steps, height, width, 3), dtype=np.uint8)


def test_write_video_round_trip_pads_to_even(tmp_path):
    frames = _levels(6, 31, 33)
    path = write_video(frames, tmp_path / "clip.mp4", fps=10)
    assert path == tmp_path / "clip.mp4"
    decoded = _decode(path)
    assert decoded.shape == (6, 32, 34, 3)
    means = decoded[:, :31, :33].reshape(6, -1).mean(1)
    np.testing.assert_allclose(means, frames.reshape(6, -1).mean(1), atol=6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]  # no temporary file left


def test_write_video_takes_channels_first_tensors_and_replaces_the_file(tmp_path):
    path = tmp_path / "sub" / "clip.mp4"
    write_video(_levels(4, 16, 16), path)
    channels_first = torch.from_numpy(_levels(7, 16, 20)).permute(0, 3, 1, 2)
    write_video(channels_first, path)
    assert _decode(path).shape == (7, 16, 20, 3)
    assert [p.name for p in path.parent.iterdir()] == ["clip.mp4"]


def test_failed_write_leaves_no_file(tmp_path, monkeypatch):
    def broken(*args, **kwargs):
        raise RuntimeError("encoder failed")

    monkeypatch.setattr(av.VideoFrame, "from_ndarray", broken)
    with pytest.raises(RuntimeError, match="encoder failed"):
        write_video(_levels(3, 8, 8), tmp_path / "clip.mp4")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("frames", "message"),
    [
        (np.zeros((3, 8, 8, 3), np.float32), r"frames has dtype float32; expected uint8.*Fix"),
        (np.zeros((8, 8, 3), np.uint8), r"frames has shape \(8, 8, 3\) \(3-d\); expected 4-d.*Fix"),
        (np.zeros((3, 8, 8, 4), np.uint8), r"frames has shape \(3, 8, 8, 4\); expected 3 RGB channels.*Fix"),
        (np.zeros((0, 8, 8, 3), np.uint8), r"frames has shape \(0, 8, 8, 3\); expected at least one frame"),
    ],
)
def test_bad_frames_name_the_argument(tmp_path, frames, message):
    with pytest.raises(ValueError, match=message):
        write_video(frames, tmp_path / "clip.mp4")
    assert list(tmp_path.iterdir()) == []


def test_bad_fps_and_missing_av(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match=r"fps=0; expected a positive integer"):
        write_video(_levels(2, 8, 8), tmp_path / "clip.mp4", fps=0)
    monkeypatch.setitem(sys.modules, "av", None)
    with pytest.raises(ModuleNotFoundError, match=r"pip install 'veorl-torchrl\[video\]'"):
        write_video(_levels(2, 8, 8), tmp_path / "clip.mp4")


def test_as_video_array_layouts():
    frames = _random_video(2, 5, 7)
    assert np.array_equal(as_video_array(frames), frames) and as_video_array(frames).flags.c_contiguous
    assert np.array_equal(as_video_array(torch.from_numpy(frames).permute(0, 3, 1, 2)), frames)
    with pytest.raises(ValueError, match=r"videos\[1\] has dtype int64"):
        tile_frames([frames, frames.astype(np.int64)])


def test_tile_frames_places_panels_side_by_side():
    videos = [_random_video(3, 8, w, seed=w) for w in (10, 7, 5)]
    out = tile_frames(videos, gap=2)
    assert out.shape == (3, 8, 10 + 7 + 5 + 2 * 2, 3) and out.dtype == np.uint8
    assert np.array_equal(out[:, :, 0:10], videos[0])
    assert np.array_equal(out[:, :, 12:19], videos[1])
    assert np.array_equal(out[:, :, 21:26], videos[2])
    assert (out[:, :, 10:12] == 255).all() and (out[:, :, 19:21] == 255).all()
    assert np.array_equal(tile_frames(videos[:1]), videos[0])


def test_tile_frames_labels_and_heights():
    videos = [_random_video(2, 12, 40, seed=1), _random_video(2, 9, 40, seed=2)]
    out = tile_frames(videos, labels=["ground truth", "model"], gap=3)
    band = out.shape[1] - 12
    assert band > 0 and out.shape == (2, band + 12, 83, 3)
    assert np.array_equal(out[:, band:, :40], videos[0])
    assert np.array_equal(out[:, band : band + 9, 43:], videos[1])
    assert (out[:, band + 9 :, 43:] == 255).all()  # the shorter panel is padded white
    header = out[0, :band]
    assert (header[:, :40] < 128).any() and (header[:, 43:] < 128).any()  # each label drew dark text
    assert (header == out[1, :band]).all()  # the same header on every frame


def test_tile_frames_errors():
    with pytest.raises(ValueError, match=r"different lengths \[3, 4\]"):
        tile_frames([_random_video(3, 4, 4), _random_video(4, 4, 4)])
    with pytest.raises(ValueError, match="1 labels for 2 videos"):
        tile_frames([_random_video(3, 4, 4)] * 2, labels=["a"])
    with pytest.raises(ValueError, match="non-empty sequence"):
        tile_frames([])
    with pytest.raises(ValueError, match="gap=-1"):
        tile_frames([_random_video(3, 4, 4)], gap=-1)


def test_stack_rows():
    rows = [_random_video(2, 5, 9, seed=1), _random_video(2, 4, 6, seed=2)]
    out = stack_rows(rows, gap=1)
    assert out.shape == (2, 5 + 4 + 1, 9, 3)
    assert np.array_equal(out[:, :5], rows[0])
    assert np.array_equal(out[:, 6:, :6], rows[1])
    assert (out[:, 5] == 255).all() and (out[:, 6:, 6:] == 255).all()
    with pytest.raises(ValueError, match=r"rows have different lengths \[2, 3\]"):
        stack_rows([rows[0], _random_video(3, 5, 9)])
