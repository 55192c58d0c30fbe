"""The data fingerprint (name, size, mtime of each file, a digest) and the readable list of what changed; the
fingerprint of the files a dataset cache holds, equal whether the cache was just built or reused."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from veorl_torchrl.data.cache import load_cache
from veorl_torchrl.data.dataset_dir import episode_path, list_episode_files
from veorl_torchrl.data.episodes import write_episode
from veorl_torchrl.data.fingerprint import MAX_CHANGE_LINES, data_fingerprint, fingerprint_changes

SIZE = 8


def episode(rows: int, marker: int = 1) -> dict[str, np.ndarray]:
    image = np.full((rows, SIZE, SIZE, 3), marker, dtype=np.uint8)
    action = np.zeros((rows, 2), np.float32)
    return {"image": image, "action": action, "reward": np.zeros(rows, np.float32)}


def write_set(root, lengths, *, source: bool = False):
    for i, rows in enumerate(lengths):
        data = {"image": episode(rows, i + 1)["image"]} if source else episode(rows, i + 1)
        write_episode(episode_path(root, i), data, source=source)
    return root


def test_identical_data_gives_equal_json_able_fingerprints_and_no_changes(tmp_path):
    root = write_set(tmp_path / "t", [5, 6, 7])
    first = data_fingerprint(root)
    assert first == data_fingerprint(list_episode_files(root).complete)  # a folder or its files: the same
    assert json.loads(json.dumps(first)) == first
    assert first["num_files"] == 3 and len(first["digest"]) == 16
    assert [e["name"] for e in first["files"]] == ["ep_000000.npz", "ep_000001.npz", "ep_000002.npz"]
    assert set(first["files"][0]) == {"name", "size", "mtime_ns"}
    assert fingerprint_changes(first, data_fingerprint(root)) == []


def test_added_touched_resized_and_removed_files_each_show_up(tmp_path):
    root = write_set(tmp_path / "t", [5, 6, 7])
    saved = data_fingerprint(root)
    write_episode(episode_path(root, 3), episode(8))
    (added,) = fingerprint_changes(saved, data_fingerprint(root))
    assert added.startswith("added ep_000003.npz (") and "bytes" in added

    saved = data_fingerprint(root)
    stat = episode_path(root, 1).stat()
    os.utime(episode_path(root, 1), ns=(stat.st_atime_ns, stat.st_mtime_ns + 5_000_000_000))  # touched, same bytes
    touched = data_fingerprint(root)
    (line,) = fingerprint_changes(saved, touched)
    assert line.startswith("changed ep_000001.npz: modified") and "size" not in line
    assert touched["digest"] != saved["digest"]

    saved = touched
    write_episode(episode_path(root, 2), episode(30))  # rewritten with other content: another size
    (line,) = fingerprint_changes(saved, data_fingerprint(root))
    assert line.startswith("changed ep_000002.npz: size ") and " bytes" in line

    saved = data_fingerprint(root)
    episode_path(root, 0).unlink()
    assert fingerprint_changes(saved, data_fingerprint(root)) == ["removed ep_000000.npz"]


def test_changes_are_capped_with_a_count_of_the_rest(tmp_path):
    root = write_set(tmp_path / "t", [3])
    saved = data_fingerprint(root)
    for i in range(1, 16):
        write_episode(episode_path(root, i), episode(3))
    lines = fingerprint_changes(saved, data_fingerprint(root))
    assert len(lines) == MAX_CHANGE_LINES + 1
    assert all(line.startswith("added ") for line in lines[:-1])
    assert lines[-1] == "... and 5 more files added, removed or changed"


def test_a_malformed_saved_fingerprint_is_refused_by_name():
    with pytest.raises(ValueError, match="saved data fingerprint has no 'files' list"):
        fingerprint_changes({"digest": "abc"}, {"files": []})


@pytest.mark.parametrize("kind", ["target", "source"])
def test_cache_fingerprint_is_that_of_the_files_used_whether_built_or_reused(tmp_path, kind):
    root = write_set(tmp_path / "d", [12, 4, 15], source=kind == "source")
    with pytest.warns(UserWarning, match="too short"):
        built = load_cache(root, kind=kind, min_length=10, progress=False)
    with pytest.warns(UserWarning, match="too short"):
        reused = load_cache(root, kind=kind, min_length=10, progress=False)
    assert reused.path == built.path  # from the on-disk cache, not rebuilt
    assert reused.fingerprint == built.fingerprint
    # Only the files the cache holds: the 4-frame episode is skipped and not part of it.
    assert [e["name"] for e in built.fingerprint["files"]] == built.files == ["ep_000000.npz", "ep_000002.npz"]
    used = [episode_path(root, 0), episode_path(root, 2)]
    assert built.fingerprint == data_fingerprint(used)
    with pytest.warns(UserWarning, match="too short"):
        rebuilt = load_cache(root, kind=kind, min_length=10, rebuild=True, progress=False)
    assert rebuilt.fingerprint == built.fingerprint


def test_touching_a_file_changes_the_cache_and_its_fingerprint(tmp_path):
    root = write_set(tmp_path / "t", [10, 10])
    before = load_cache(root, progress=False)
    stat = episode_path(root, 1).stat()
    os.utime(episode_path(root, 1), ns=(stat.st_atime_ns, stat.st_mtime_ns + 1_000_000_000))
    after = load_cache(root, progress=False)
    assert after.path != before.path
    (line,) = fingerprint_changes(before.fingerprint, after.fingerprint)
    assert line.startswith("changed ep_000001.npz: modified")
