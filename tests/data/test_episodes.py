"""The episode file format: atomic writes, validation errors naming the field, header peeking."""

from __future__ import annotations

import re

import numpy as np
import pytest

from veorl_torchrl.data.dataset_dir import (
    episode_index,
    episode_path,
    list_episode_files,
    read_metadata,
    write_metadata,
)
from veorl_torchrl.data.episodes import EpisodeFileError, episode_length, peek_episode, read_episode, write_episode


def make_episode(rows: int = 6, size: int = 8, action_dim: int = 2, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    action = rng.uniform(-1, 1, (rows, action_dim)).astype(np.float32)
    action[0] = 0
    reward = rng.normal(size=rows).astype(np.float32)
    reward[0] = 0
    return {
        "image": rng.integers(0, 256, (rows, size, size, 3), dtype=np.uint8),
        "action": action,
        "reward": reward,
        "is_first": np.arange(rows) == 0,
    }


def test_round_trip_is_exact_and_atomic(tmp_path):
    episode = make_episode()
    path = write_episode(tmp_path / "ep_000003.npz", episode)
    assert [p.name for p in tmp_path.iterdir()] == ["ep_000003.npz"]  # no temporary file left behind
    back = read_episode(path)
    assert set(back) == set(episode)
    for key in episode:
        np.testing.assert_array_equal(back[key], episode[key])
    assert episode_length(path) == 6
    assert peek_episode(path)["image"] == ((6, 8, 8, 3), np.dtype(np.uint8))
    assert episode_index(path) == 3 and episode_index(tmp_path / "20220101-abc-501.npz") is None


def test_read_only_some_keys(tmp_path):
    path = write_episode(tmp_path / "a.npz", make_episode())
    assert set(read_episode(path, keys=("image",))) == {"image"}
    assert set(read_episode(path, keys=("reward", "action"))) == {"reward", "action"}
    with pytest.raises(EpisodeFileError, match=r"a.npz: missing field\(s\) \['nope'\]"):
        read_episode(path, keys=("reward", "nope"))


def test_every_kind_of_corruption_is_an_episode_file_error(tmp_path):
    """Flipping bytes of a compressed npz raises zlib, tokenizer or header errors; all must name the file."""
    raw = write_episode(tmp_path / "good.npz", make_episode(rows=30, size=16)).read_bytes()
    failures = 0
    for position in range(20, min(len(raw), 4000), 37):
        damaged = bytearray(raw)
        damaged[position] ^= 0x5A
        path = tmp_path / f"bad_{position}.npz"
        path.write_bytes(bytes(damaged))
        try:
            read_episode(path)
        except EpisodeFileError as err:
            assert path.name in str(err)
            failures += 1
    assert failures > 10
    np.save(tmp_path / "single.npy", np.zeros(3))
    (tmp_path / "single.npy").rename(tmp_path / "single.npz")
    with pytest.raises(EpisodeFileError, match="single .npy array"):
        read_episode(tmp_path / "single.npz")


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("image", np.zeros((6, 8, 8, 3), np.float32), "field 'image' has dtype float32"),
        ("image", np.zeros((6, 3, 8, 8), np.uint8), "channel-first"),
        ("action", np.zeros((5, 2), np.float32), "field 'action' has 5 rows but 'image' has 6"),
        ("action", np.full((6, 2), np.nan, np.float32), "non-finite"),
        ("reward", np.zeros((6, 1), np.float32), "field 'reward'"),
        ("discount", np.ones((6, 1), np.float32), r"field 'discount' has shape \(6, 1\)"),
        ("discount", np.full(6, np.nan, np.float32), "field 'discount' holds non-finite"),
    ],
)
def test_bad_fields_name_file_and_field(tmp_path, field, value, match):
    episode = make_episode()
    episode[field] = value
    with pytest.raises(EpisodeFileError, match=match) as info:
        write_episode(tmp_path / "bad.npz", episode)
    assert "bad.npz" in str(info.value)
    assert not list(tmp_path.iterdir())  # nothing written


@pytest.mark.parametrize(
    ("low", "high", "hint", "not_hint"),
    [
        (0.0, 1.0, r"in \[0, 1\], within \[0, 1\]: multiply by 255 and cast to uint8", "no cast"),
        (0.0, 255.0, r"in \[0, 255\], within \[0, 255\]: cast to uint8, x.round\(\).astype", "multiply by 255"),
        (-1.0, 1.0, r"in \[-1, 1\], outside both \[0, 1\] and \[0, 255\]: no cast", "cast to uint8"),
        (0.0, 300.0, r"in \[0, 300\], outside both \[0, 1\] and \[0, 255\]", "cast to uint8"),
        (0.0, np.nan, r"1 NaN or inf value\(s\), finite values in \[0, 0\]", "cast to uint8"),
    ],
)
def test_float_image_hint_follows_the_value_range(tmp_path, low, high, hint, not_hint):
    episode = make_episode()
    image = np.zeros((6, 8, 8, 3), np.float32)
    image[0, 0, 0] = low
    image[-1, -1, -1, -1] = high
    episode["image"] = image
    with pytest.raises(EpisodeFileError, match=r"bad.npz: field 'image' has dtype float32; expected uint8") as info:
        write_episode(tmp_path / "bad.npz", episode)
    assert re.search(hint, str(info.value)) and not_hint not in str(info.value)


def test_integer_image_in_byte_range_gets_a_plain_cast_hint(tmp_path):
    episode = make_episode()
    episode["image"] = episode["image"].astype(np.int64)
    with pytest.raises(EpisodeFileError, match=r"dtype int64.*within \[0, 255\]: cast to uint8, x.astype\(np.uint8\)"):
        write_episode(tmp_path / "bad.npz", episode)


def test_missing_fields_and_source_clips(tmp_path):
    with pytest.raises(EpisodeFileError, match=r"missing field\(s\) \['action', 'reward'\]"):
        write_episode(tmp_path / "x.npz", {"image": np.zeros((3, 8, 8, 3), np.uint8)})
    path = write_episode(tmp_path / "clip.npz", {"image": np.zeros((3, 8, 8, 3), np.uint8)}, source=True)
    assert set(read_episode(path, source=True)) == {"image"}


def test_truncated_file_is_reported_by_name(tmp_path):
    path = write_episode(tmp_path / "ep.npz", make_episode(rows=40, size=16))
    data = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(EpisodeFileError, match="cut.npz"):
        read_episode(tmp_path / "cut.npz")
    with pytest.raises(EpisodeFileError, match="cut.npz"):
        peek_episode(tmp_path / "cut.npz")


def test_directory_listing_separates_unfinished_files(tmp_path):
    for i in (0, 2, 10):
        write_episode(episode_path(tmp_path, i), make_episode())
    (tmp_path / "episodes" / "ep_000011.tmp.npz").write_bytes(b"half")
    files = list_episode_files(tmp_path)
    assert [p.name for p in files.complete] == ["ep_000000.npz", "ep_000002.npz", "ep_000010.npz"]
    assert [p.name for p in files.partial] == ["ep_000011.tmp.npz"]


def test_authors_layout_npz_in_root(tmp_path):
    write_episode(tmp_path / "20220101T000000-abc-6.npz", make_episode())
    assert [p.name for p in list_episode_files(tmp_path).complete] == ["20220101T000000-abc-6.npz"]
    assert read_metadata(tmp_path) is None


def test_missing_and_empty_directories(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        list_episode_files(tmp_path / "nope")
    (tmp_path / "episodes").mkdir()
    (tmp_path / "episodes" / "ep_000000.tmp.npz").write_bytes(b"x")
    with pytest.raises(ValueError, match=r"holds no episode files.*1 unfinished"):
        list_episode_files(tmp_path)


def test_metadata_round_trip_and_version_guard(tmp_path):
    write_metadata(tmp_path, {"kind": "target", "seed": 3})
    assert read_metadata(tmp_path) == {"format_version": 1, "kind": "target", "seed": 3}
    write_metadata(tmp_path, {"format_version": 99})
    with pytest.raises(ValueError, match="format_version 99 is newer"):
        read_metadata(tmp_path)
    (tmp_path / "metadata.json").write_text("{broken")
    with pytest.raises(ValueError, match="not valid JSON"):
        read_metadata(tmp_path)
    (tmp_path / "metadata.json").write_text('{"format_version": "1"}')
    with pytest.raises(ValueError, match="format_version='1'; expected an integer"):
        read_metadata(tmp_path)
    (tmp_path / "metadata.json").write_text("[1, 2]")
    with pytest.raises(ValueError, match="expected a JSON object, got list"):
        read_metadata(tmp_path)
