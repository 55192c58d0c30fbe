"""Source clip sets: importing a user's videos and simulating out-of-domain scenes; both action-free."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from veorl_torchrl.collection.source_set import SourceSetConfig, build_source_set, import_videos
from veorl_torchrl.data import keys
from veorl_torchrl.data.cache import load_cache
from veorl_torchrl.data.dataset_dir import episode_path
from veorl_torchrl.data.episodes import read_episode


def write_trajectory(folder, frames: int, colour: int) -> None:
    folder.mkdir(parents=True)
    for t in range(frames):
        image = np.zeros((48, 64, 3), dtype=np.uint8)
        image[:, :, 0] = colour
        image[10:20, 8 + t : 18 + t, 1] = 255
        Image.fromarray(image).save(folder / f"frame_{t}.png")


def test_import_image_folders_into_a_source_set(tmp_path):
    write_trajectory(tmp_path / "videos" / "a", 30, colour=40)
    write_trajectory(tmp_path / "videos" / "b", 12, colour=80)  # too short: skipped and counted
    write_trajectory(tmp_path / "videos" / "c", 28, colour=120)
    metadata, report = import_videos(
        "image_folders", tmp_path / "videos", tmp_path / "clips", image_size=32, min_length=20, progress=False
    )
    assert report.read == 2 and report.num_skipped == 1
    assert metadata["statistics"] == {"clips": 2, "frames": 58}
    assert "skipped 1" in metadata["report"]
    assert (tmp_path / "clips" / "preview.png").read_bytes()[:4] == b"\x89PNG"
    clip = read_episode(episode_path(tmp_path / "clips", 0), source=True)
    assert set(clip) == {"image", "is_first"}
    assert clip["image"].shape == (30, 32, 32, 3) and clip["image"].dtype == np.uint8
    cache = load_cache(tmp_path / "clips", kind="source", min_length=20, progress=False)
    assert set(cache.data.keys()) == {keys.PIXELS, keys.IS_INIT, "episode"}
    assert cache.data.shape[0] == 58


def test_import_refuses_a_non_empty_out_dir(tmp_path):
    write_trajectory(tmp_path / "videos" / "a", 5, colour=40)
    (tmp_path / "clips").mkdir()
    (tmp_path / "clips" / "other.txt").write_text("x")
    with pytest.raises(FileExistsError, match="is not empty"):
        import_videos("image_folders", tmp_path / "videos", tmp_path / "clips", progress=False)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("benchmark", "atari", "benchmark='atari'; expected one of"),
        ("clips", 0, "clips=0; expected >= 1"),
        ("min_length", 50, "min_length=50 exceeds clip_length"),
    ],
)
def test_bad_source_config(tmp_path, field, value, match):
    options = {"benchmark": "metaworld", "clips": 2, "out_dir": str(tmp_path / "s"), "clip_length": 10}
    options[field] = value
    with pytest.raises(ValueError, match=match):
        build_source_set(SourceSetConfig(**options), progress=False)


def test_leftover_temporaries_are_not_counted_as_clips(tmp_path):
    pytest.importorskip("metaworld")
    options = {
        "benchmark": "metaworld",
        "clips": 2,
        "out_dir": str(tmp_path / "s"),
        "clip_length": 4,
        "min_length": 3,
        "image_size": 32,
        "scenes": ["metaworld/reach/corner2"],
    }
    build_source_set(SourceSetConfig(**options), progress=False)
    episodes = tmp_path / "s" / "episodes"
    (episodes / "ep_000001.npz").rename(episodes / "ep_000001.tmp.npz")
    metadata = build_source_set(SourceSetConfig(**options), progress=False)
    assert metadata["status"] == "complete" and metadata["statistics"]["clips"] == 2
    assert (episodes / "ep_000001.npz").exists()
    with pytest.raises(ValueError, match="min_length: 3 on disk vs 4 now"):
        build_source_set(SourceSetConfig(**{**options, "min_length": 4}), progress=False)
