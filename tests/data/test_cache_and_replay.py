"""The memory-mapped dataset cache and the target/source replay buffers."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import MemoryMappedTensor

from veorl_torchrl.data import keys
from veorl_torchrl.data.cache import ActionBounds, load_cache
from veorl_torchrl.data.dataset_dir import episode_path, write_metadata
from veorl_torchrl.data.episodes import write_episode
from veorl_torchrl.data.replay import VeoRLBatchSampler, make_sequence_buffer

SIZE = 8


def target_episode(rows: int, marker: int, action_dim: int = 2) -> dict[str, np.ndarray]:
    """Frames whose pixel (0, 0, 0) holds the episode marker and pixel (1, 0, 0) the row (mod 256)."""
    image = np.zeros((rows, SIZE, SIZE, 3), dtype=np.uint8)
    image[:, 0, 0, 0] = marker
    image[:, 0, 0, 1] = np.arange(rows) % 256
    action = np.tile(np.linspace(-1, 1, action_dim, dtype=np.float32), (rows, 1)) * 0.5
    action[0] = 0
    reward = np.arange(rows, dtype=np.float32) + 1000 * marker
    reward[0] = 0
    is_terminal = np.zeros(rows, dtype=bool)
    is_terminal[-1] = marker == 3
    return {"image": image, "action": action, "reward": reward, "is_terminal": is_terminal}


def write_target(root, lengths, **kw):
    for i, rows in enumerate(lengths):
        write_episode(episode_path(root, i), target_episode(rows, marker=i + 1, **kw))
    return root


def write_source(root, lengths, with_actions=False):
    for i, rows in enumerate(lengths):
        clip = {"image": target_episode(rows, marker=100 + i)["image"], "is_first": np.arange(rows) == 0}
        if with_actions:
            clip["action"] = np.zeros((rows, 2), np.float32)
            clip["reward"] = np.zeros(rows, np.float32)
        write_episode(episode_path(root, i), clip, source=True)
    return root


def test_target_cache_layout_and_values(tmp_path):
    root = write_target(tmp_path / "t", [12, 7, 20])
    with pytest.warns(UserWarning, match=r"too short \(<8 frames\): ep_000001.npz \(7\)"):
        cache = load_cache(root, min_length=8, progress=False)
    data = cache.data
    # The 7-frame episode is skipped and counted; the others are concatenated in order.
    assert cache.files == ["ep_000000.npz", "ep_000002.npz"]
    assert cache.report.skipped == {"too short (<8 frames)": ["ep_000001.npz (7)"]}
    assert data.batch_size == torch.Size([32])
    assert data[keys.PIXELS].shape == (32, 3, SIZE, SIZE) and data[keys.PIXELS].dtype == torch.uint8
    assert set(data.keys()) == {keys.PIXELS, keys.ACTION, keys.REWARD, keys.DISCOUNT, keys.IS_INIT, "episode"}
    assert data[keys.IS_INIT].nonzero().flatten().tolist() == [0, 12]
    assert data["episode"].tolist() == [0] * 12 + [1] * 20
    # HWC on disk -> CHW in the cache, values untouched.
    assert data[keys.PIXELS][12:, 0, 0, 0].unique().tolist() == [3]
    assert data[keys.PIXELS][12:, 1, 0, 0].tolist() == list(range(20))
    assert data[keys.REWARD][13].item() == 3001.0 and data[keys.ACTION][0].abs().sum() == 0
    # Only the episode with marker 3 ends terminal -> discount 0 on its last row.
    assert data[keys.DISCOUNT][:12].tolist() == [1.0] * 12
    assert data[keys.DISCOUNT][-1].item() == 0.0 and data[keys.DISCOUNT][12:-1].eq(1).all()


def test_cache_is_reused_then_rebuilt_when_files_change(tmp_path):
    root = write_target(tmp_path / "t", [10, 10])
    first = load_cache(root, progress=False)
    again = load_cache(root, progress=False)
    assert again.path == first.path and isinstance(again.data[keys.PIXELS], MemoryMappedTensor)
    write_episode(episode_path(root, 2), target_episode(10, marker=9))
    grown = load_cache(root, progress=False)
    assert grown.path != first.path and grown.data.shape[0] == 30
    # The stale cache of the old file set is deleted; the new one stays.
    assert not first.path.exists() and grown.path.exists()
    assert [p.name for p in (root / ".cache").iterdir()] == [grown.path.name]


def test_source_cache_has_no_action_or_reward_and_drops_them_with_a_warning(tmp_path):
    root = write_source(tmp_path / "s", [30, 30], with_actions=True)
    with pytest.warns(UserWarning, match="2 source file\\(s\\) carry action/reward keys"):
        cache = load_cache(root, kind="source", progress=False)
    assert set(cache.data.keys()) == {keys.PIXELS, keys.IS_INIT, "episode"}
    assert "dropped action/reward keys" in cache.report.summary()


def test_corrupt_file_is_reported_and_the_rest_still_load(tmp_path):
    root = write_target(tmp_path / "t", [10, 10, 10])
    path = episode_path(root, 1)
    raw = path.read_bytes()
    path.write_bytes(raw[: len(raw) // 2])
    cache = load_cache(root, progress=False)
    assert cache.files == ["ep_000000.npz", "ep_000002.npz"]
    ((reason, names),) = cache.report.skipped.items()
    assert reason == "corrupt or unreadable" and names[0].startswith("ep_000001.npz")


def test_nothing_usable_raises_with_summary(tmp_path):
    root = write_target(tmp_path / "t", [5, 6])
    with pytest.raises(ValueError, match=r"no usable target episodes.*too short \(<50 frames\).*lower min_length"):
        load_cache(root, min_length=50, progress=False)


def test_mixed_image_sizes_are_refused(tmp_path):
    root = write_target(tmp_path / "t", [10])
    big = target_episode(10, marker=2)
    big["image"] = np.zeros((10, 16, 16, 3), np.uint8)
    write_episode(episode_path(root, 1), big)
    with pytest.raises(ValueError, match=r"mixes episodes with different image shape.*\(16, 16, 3\): 1 file"):
        load_cache(root, progress=False)


def test_action_space_of_the_wrong_dimension_or_non_one_hot_actions(tmp_path):
    root = write_target(tmp_path / "t", [10])
    write_metadata(root, {"action_space": {"low": [-1.0] * 4, "high": [1.0] * 4}})
    with pytest.raises(ValueError, match=r"field 'action' has dimension 2 but the action space's 'low' bound"):
        load_cache(root, progress=False)
    write_metadata(root, {"action_space": {"type": "Discrete", "n": 2, "encoding": "one-hot", "low": 0.0, "high": 1.0}})
    with pytest.raises(ValueError, match=r"row 1 is \[-0.5, 0.5\], not one-hot"):
        load_cache(root, progress=False)
    onehot = target_episode(10, marker=1)
    onehot["action"] = np.eye(2, dtype=np.float32)[np.arange(10) % 2]
    onehot["action"][0] = 0
    write_episode(episode_path(root, 0), onehot)
    assert load_cache(root, progress=False).num_episodes == 1


def test_actions_outside_the_action_space_are_refused(tmp_path):
    root = write_target(tmp_path / "t", [10])
    write_metadata(root, {"action_space": {"low": [-0.1, -0.1], "high": [0.1, 0.1]}})
    with pytest.raises(ValueError, match=r"no usable target episodes.*outside the action space"):
        load_cache(root, progress=False)
    assert load_cache(root, action_bounds=None, progress=False).num_episodes == 1
    bounds = ActionBounds(np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    assert load_cache(root, action_bounds=bounds, progress=False).num_episodes == 1


def test_reused_cache_reports_current_unfinished_files(tmp_path):
    root = write_target(tmp_path / "t", [10])
    load_cache(root, progress=False)
    (root / "episodes" / "ep_000001.tmp.npz").write_bytes(b"half")
    with pytest.warns(UserWarning, match=r"unfinished \(\*.tmp.npz\): ep_000001.tmp.npz"):
        again = load_cache(root, progress=False)
    assert again.num_episodes == 1


def test_files_that_metadata_lists_but_the_folder_lacks_are_counted_and_warned_about(tmp_path):
    root = write_target(tmp_path / "t", [10, 11, 12])
    listed = [{"index": i, "file": f"ep_{i:06d}.npz"} for i in range(3)]
    write_metadata(root, {"kind": "target", "status": "complete", "episodes": listed})
    assert load_cache(root, progress=False).report.num_skipped == 0  # all present: nothing to say
    episode_path(root, 1).unlink()
    for _ in range(2):  # a fresh build, then the reused cache, both say it
        with pytest.warns(UserWarning, match=r"listed in metadata\.json but missing: ep_000001\.npz"):
            cache = load_cache(root, progress=False)
        assert cache.num_episodes == 2 and cache.report.skipped == {
            "listed in metadata.json but missing": ["ep_000001.npz"]
        }


def test_a_metadata_count_of_episodes_is_not_a_listing(tmp_path, recwarn):
    root = write_target(tmp_path / "t", [10, 11])  # a hand-written metadata.json: a count, not the entries
    write_metadata(root, {"kind": "target", "episodes": 2, "clips": None})
    cache = load_cache(root, progress=False)
    assert cache.num_episodes == 2 and cache.report.num_skipped == 0 and not recwarn.list


def test_interrupted_build_leaves_no_cache(tmp_path, monkeypatch):
    root = write_target(tmp_path / "t", [10, 10])
    import veorl_torchrl.data.cache as cache_module

    real = cache_module.episode_rows
    calls = []

    def failing(episode, kind):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(episode, kind)

    monkeypatch.setattr(cache_module, "episode_rows", failing)
    with pytest.raises(KeyboardInterrupt):
        load_cache(root, progress=False)
    assert not any((root / ".cache").iterdir())
    monkeypatch.setattr(cache_module, "episode_rows", real)
    assert load_cache(root, progress=False).data.shape[0] == 20


def test_buffer_samples_same_episode_slices_with_is_init_at_each_start(tmp_path):
    cache = load_cache(write_target(tmp_path / "t", [40, 9, 60]), min_length=10, progress=False)
    buffer = make_sequence_buffer(cache, num_slices=6, slice_len=10, generator=torch.Generator().manual_seed(0))
    for _ in range(5):
        batch = buffer.sample()
        assert batch.batch_size == torch.Size([6, 10])
        assert batch[keys.IS_INIT][:, 0].all() and not batch[keys.IS_INIT][:, 1:].any()
        # One episode per slice, consecutive rows.
        assert (batch["episode"] == batch["episode"][:, :1]).all()
        rows = batch[keys.PIXELS][:, :, 1, 0, 0].long()
        assert (rows.diff(dim=1) == 1).all()


def test_seeded_buffers_repeat(tmp_path):
    cache = load_cache(write_target(tmp_path / "t", [30, 30]), progress=False)

    def draw(seed):
        buffer = make_sequence_buffer(cache, num_slices=4, slice_len=5, generator=torch.Generator().manual_seed(seed))
        return buffer.sample()[keys.REWARD]

    assert torch.equal(draw(1), draw(1)) and not torch.equal(draw(1), draw(2))


def test_slice_longer_than_every_episode_is_an_error(tmp_path):
    cache = load_cache(write_target(tmp_path / "t", [10]), progress=False)
    with pytest.raises(ValueError, match="slice_len=11 is longer than every episode"):
        make_sequence_buffer(cache, num_slices=2, slice_len=11)


def test_veorl_sampler_nested_batch(tmp_path):
    target = write_target(tmp_path / "t", [60, 220, 210])
    source = write_source(tmp_path / "s", [30, 40, 12])
    with pytest.warns(UserWarning) as record:
        sampler = VeoRLBatchSampler.from_directories(
            target,
            source,
            num_slices=3,
            slice_len=50,
            source_num_slices=5,
            source_slice_len=25,
            window_len=200,
            seed=0,
            progress=False,
        )
    messages = [str(w.message) for w in record]
    assert any("1 of 3 episodes are shorter than slice_len=200" in m for m in messages)
    assert any("too short (<25 frames): ep_000002.npz (12)" in m for m in messages)
    batch = sampler.sample()
    assert batch.batch_size == torch.Size([])
    assert batch[keys.TARGET].batch_size == (3, 50)
    assert batch[keys.SOURCE].batch_size == (5, 25)
    assert batch[keys.TARGET_WINDOW].batch_size == (3, 200)
    assert keys.ACTION not in batch[keys.SOURCE].keys() and keys.REWARD not in batch[keys.SOURCE].keys()
    assert "index" not in batch[keys.TARGET].keys()
    # The window only comes from the two episodes that are long enough (markers 2 and 3).
    assert set(batch[keys.TARGET_WINDOW, keys.PIXELS][:, 0, 0, 0, 0].tolist()) <= {2, 3}
    # Source slices come from the two long clips (the 12-frame one is too short and skipped).
    assert set(batch[keys.SOURCE, keys.PIXELS][:, 0, 0, 0, 0].tolist()) <= {100, 101}
    for member in (keys.TARGET, keys.SOURCE, keys.TARGET_WINDOW):
        assert batch[member, keys.IS_INIT][:, 0].all()


def test_torchrl_load_dataset_opens_a_dataset_directory(tmp_path):
    from torchrl.data.datasets import load_dataset

    root = write_target(tmp_path / "t", [30, 30])
    buffer = load_dataset(f"veorl:{root}", num_slices=2, slice_len=10, progress=False)
    batch = buffer.sample()
    assert batch.batch_size == (2, 10) and keys.ACTION in batch.keys()
    with pytest.raises(ValueError, match="kind='both'"):
        load_dataset(f"veorl:{root}", kind="both")


def test_authors_dataset_layout_loads(tmp_path):
    """The reference code's CollectDataset files: <time>-<id>-<len>.npz in one folder, image/action/reward/discount."""
    for i, rows in enumerate([21, 31]):
        episode = target_episode(rows, marker=i + 1)
        del episode["is_terminal"]
        episode["discount"] = np.ones(rows, np.float32)
        write_episode(tmp_path / f"20230101T00000{i}-0123456789abcdef-{rows - 1}.npz", episode)
    cache = load_cache(tmp_path, min_length=20, progress=False)
    assert cache.num_episodes == 2 and cache.data.shape[0] == 52
    assert cache.data[keys.IS_INIT].nonzero().flatten().tolist() == [0, 21]
    assert cache.data[keys.DISCOUNT].eq(1).all()
