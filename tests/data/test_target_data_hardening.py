"""The training data path refuses, names or notes every problem of the data: skipped files become notes of the run,
no usable episodes and sequences longer than every episode are one-line ConfigErrors naming the config key, the
value and the fix (before any cache is allocated), huge rewards warn with the episode, a text file named .npz is a
named skip, and permission problems name the file or folder and the key."""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
from omegaconf import OmegaConf

import veorl_torchrl.data.episodes as episodes_module
from veorl_torchrl.config import ConfigError, TrainConfig
from veorl_torchrl.data.cache import REWARD_WARN_BOUND, CacheDirError, load_cache
from veorl_torchrl.data.dataset_dir import episode_path
from veorl_torchrl.data.episodes import NOT_NPZ, EpisodeFileError, peek_episode, read_episode, write_episode
from veorl_torchrl.trainers.build import check_inputs, data_notes

SIZE = 8


def _permissions_enforced() -> bool:
    """False as root (``os.geteuid() == 0`` with its capabilities), which reads and writes whatever the modes say."""
    with tempfile.TemporaryDirectory() as folder:
        probe = Path(folder) / "probe"
        probe.write_text("x")
        probe.chmod(0)
        try:
            probe.read_text()
        except PermissionError:
            return True
        finally:
            probe.chmod(0o600)
    return False


needs_permissions = pytest.mark.skipif(not _permissions_enforced(), reason="permissions not enforced (running as root)")


def episode(rows: int, reward: float = 1.0) -> dict[str, np.ndarray]:
    rewards = np.full(rows, reward, np.float32)
    rewards[0] = 0
    return {
        "image": np.zeros((rows, SIZE, SIZE, 3), np.uint8),
        "action": np.zeros((rows, 2), np.float32),
        "reward": rewards,
    }


def write_set(root, lengths, *, source: bool = False):
    for i, rows in enumerate(lengths):
        data = {"image": episode(rows)["image"]} if source else episode(rows)
        write_episode(episode_path(root, i), data, source=source)
    return root


def config(tmp_path, target, source=None, **data):
    """A training config on these folders (batch_length 10, no stage-2 window, the cache under tmp_path)."""
    cfg = OmegaConf.structured(TrainConfig)
    cfg.env.image_size = SIZE
    cfg.data.target_dir = str(target)
    cfg.data.source_dir = None if source is None else str(source)
    cfg.data.cache_dir = str(tmp_path / "cache")
    cfg.data.batch_length, cfg.data.window_length, cfg.data.source_length = 10, None, 6
    if source is None:
        cfg.algorithm.world_model.use_source = False
        cfg.algorithm.ban.mmd_weight = 0.0
    for key, value in data.items():
        cfg.data[key] = value
    return cfg


def one_line(err: pytest.ExceptionInfo) -> str:
    message = str(err.value)
    assert "\n" not in message  # the command line prints it as one line
    return message


# -- skipped files become notes of the run ---------------------------------------------------------------


def test_skipped_files_become_notes_with_counts_by_reason(tmp_path):
    target = write_set(tmp_path / "t", [12, 5, 14])
    episode_path(target, 3).write_text("hello")
    source = write_set(tmp_path / "s", [8, 3, 9], source=True)
    with pytest.warns(UserWarning, match="skipped"):
        caches = check_inputs(config(tmp_path, target, source), progress=False)
    notes = data_notes(caches)
    assert len(notes) == 2
    target_note, source_note = notes
    assert target_note.startswith(
        f"target data: 2 of 4 episode files skipped (1 too short (<10 frames), 1 {NOT_NPZ}), e.g. ep_000001.npz (5)"
    )
    assert "ep_000003.npz" in target_note and "cache_info.json" in target_note
    assert source_note.startswith("source data: 1 of 3 clip files skipped (1 too short (<6 frames))")


def test_clean_data_gives_no_note(tmp_path):
    caches = check_inputs(config(tmp_path, write_set(tmp_path / "t", [12, 14])), progress=False)
    assert data_notes(caches) == []


# -- no usable episodes ----------------------------------------------------------------------------------


def test_a_folder_of_only_too_short_episodes_names_folder_key_counts_and_fix(tmp_path):
    target = write_set(tmp_path / "t", [4, 7, 6])
    with pytest.raises(ConfigError) as err:
        check_inputs(config(tmp_path, target), progress=False)
    message = one_line(err)
    assert f"data.target_dir={str(target)!r}" in message
    assert "data.batch_length=10" in message and "all 3 readable episode files are shorter than 10 frames" in message
    assert "Fix: set data.batch_length<=7" in message
    # the library's own error when it is asked directly: the counts by reason and the fix
    expected = r"no usable target episodes in .*: 3 of 3 episode files skipped \(3 too short"
    with pytest.raises(ValueError, match=expected):
        load_cache(target, min_length=10, progress=False)


def test_a_folder_of_only_unusable_files_names_key_counts_by_reason_and_fix(tmp_path):
    target = tmp_path / "t"
    write_set(target, [12])
    bad = episode(12)
    bad["reward"][3] = np.nan
    np.savez(episode_path(target, 0), **bad)  # written past write_episode's check
    episode_path(target, 1).write_text("hello")
    with pytest.raises(ConfigError) as err:
        check_inputs(config(tmp_path, target), progress=False)
    message = one_line(err)
    assert message.startswith(f"data.target_dir={str(target)!r}: no usable target episodes in {target}")
    assert f"2 of 2 episode files skipped (1 invalid, 1 {NOT_NPZ})" in message
    assert "field 'reward' holds non-finite" in message and "Fix: re-collect or delete the files named" in message


@pytest.mark.parametrize("member", ["target", "source"])
def test_an_empty_folder_names_its_key(tmp_path, member):
    target = tmp_path / "t"
    source = tmp_path / "s"
    (target if member == "target" else write_set(target, [12])).mkdir(exist_ok=True)
    source.mkdir()
    with pytest.raises(ConfigError) as err:
        check_inputs(config(tmp_path, target, source), progress=False)
    folder = target if member == "target" else source
    message = one_line(err)
    assert message.startswith(f"data.{member}_dir={str(folder)!r}: dataset directory {folder} holds no episode files")
    assert "Collect a dataset first" in message


# -- sequences longer than every episode, refused before any allocation ----------------------------------


@pytest.mark.parametrize(
    ("overrides", "key", "value", "longest"),
    [
        ({"batch_length": 30}, "data.batch_length", 30, 20),
        ({"window_length": 25}, "data.window_length", 25, 20),
        ({"source_length": 40}, "data.source_length", 40, 16),
    ],
)
def test_a_sequence_longer_than_every_episode_is_refused_before_any_cache(tmp_path, overrides, key, value, longest):
    target = write_set(tmp_path / "t", [12, 20])
    source = write_set(tmp_path / "s", [16, 9], source=True)
    with pytest.raises(ConfigError) as err:
        check_inputs(config(tmp_path, target, source, **overrides), progress=False)
    message = one_line(err)
    assert message.startswith(f"{key}={value} is longer than every")
    assert f"has {longest} frames" in message and f"Fix: set {key}<={longest}" in message
    assert "data.batch_length=" not in message or key == "data.batch_length"
    assert not (tmp_path / "cache").exists()  # nothing built, nothing allocated


def test_more_slices_than_episodes_is_fine(tmp_path):
    """TorchRL's SliceSampler draws slices with replacement: a batch may ask for more slices than episodes."""
    caches = check_inputs(config(tmp_path, write_set(tmp_path / "t", [10]), batch_size=64), progress=False)
    from veorl_torchrl.trainers.build_buffers import sequence_buffer

    buffer, _ = sequence_buffer(caches["target"], 64, 10, seed=0)
    assert buffer.sample().batch_size == (64, 10)


# -- rewards ---------------------------------------------------------------------------------------------


def test_rewards_beyond_the_bound_warn_with_the_episode_on_build_and_on_reuse(tmp_path):
    root = tmp_path / "t"
    write_episode(episode_path(root, 0), episode(10))
    write_episode(episode_path(root, 1), episode(10, reward=-5e4))
    write_episode(episode_path(root, 2), episode(10, reward=2e5))
    pattern = (
        rf"2 of 3 episodes have rewards beyond the sanity bound \|reward\| <= {REWARD_WARN_BOUND:g}: "
        r"ep_000002.npz \(max \|reward\| 2e\+05\), ep_000001.npz \(max \|reward\| 5e\+04\)"
    )
    with pytest.warns(UserWarning, match=pattern):
        load_cache(root, progress=False)
    with pytest.warns(UserWarning, match=pattern):
        load_cache(root, progress=False)  # reused: still said
    with pytest.warns(UserWarning, match=rf"1 of 3 episodes .* <= {1e5:g}: ep_000002.npz"):
        load_cache(root, progress=False, reward_warn_bound=1e5)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_cache(root, progress=False, reward_warn_bound=None)
        load_cache(write_set(tmp_path / "ok", [10]), progress=False)


def test_non_finite_rewards_are_an_error_naming_the_file(tmp_path):
    bad = episode(10)
    bad["reward"][4] = np.inf
    with pytest.raises(EpisodeFileError, match=r"bad.npz: field 'reward' holds non-finite"):
        write_episode(tmp_path / "bad.npz", bad)
    np.savez(tmp_path / "bad.npz", **bad)
    with pytest.raises(EpisodeFileError, match=r"bad.npz: field 'reward' holds non-finite"):
        read_episode(tmp_path / "bad.npz")


# -- a text file named .npz ------------------------------------------------------------------------------


def test_a_text_file_named_npz_is_a_named_skip_without_pickle_advice(tmp_path):
    root = write_set(tmp_path / "t", [10, 10])
    text = episode_path(root, 2)
    with open(text, "w") as f:
        f.write("hello")
    with pytest.warns(UserWarning, match=NOT_NPZ):
        cache = load_cache(root, progress=False)
    assert cache.num_episodes == 2
    ((name,),) = [names for reason, names in cache.report.skipped.items() if reason == NOT_NPZ]
    assert name.startswith("ep_000002.npz (") and "b'hello'" in name
    assert "pickle" not in cache.report.summary()
    for read in (read_episode, peek_episode):
        with pytest.raises(EpisodeFileError) as err:
            read(text)
        assert err.value.reason == NOT_NPZ and str(text) in str(err.value) and "pickle" not in str(err.value)


# -- permissions -----------------------------------------------------------------------------------------


def _cache_dir_not_writable(monkeypatch, folder):
    real = type(folder).mkdir

    def mkdir(self, *args, **kwargs):
        if str(self).startswith(str(folder)):
            raise PermissionError(13, "Permission denied", str(self))
        return real(self, *args, **kwargs)

    monkeypatch.setattr(type(folder), "mkdir", mkdir)


def _file_not_readable(monkeypatch, path):
    real = open

    def fake_open(file, *args, **kwargs):
        if str(file) == str(path):
            raise PermissionError(13, "Permission denied", str(file))
        return real(file, *args, **kwargs)

    monkeypatch.setattr(episodes_module, "open", fake_open, raising=False)


def test_an_unwritable_cache_dir_names_the_folder_and_the_key(tmp_path, monkeypatch):
    target = write_set(tmp_path / "t", [12])
    cfg = config(tmp_path, target)
    _cache_dir_not_writable(monkeypatch, tmp_path / "cache")
    with pytest.raises(CacheDirError, match=rf"cannot write the dataset cache folder {tmp_path / 'cache'}"):
        load_cache(target, cache_dir=tmp_path / "cache", progress=False)
    with pytest.raises(ConfigError) as err:
        check_inputs(cfg, progress=False)
    message = one_line(err)
    assert message.startswith(f"data.cache_dir={str(tmp_path / 'cache')!r}: cannot write the dataset cache folder")
    assert "make it writable" in message


def test_an_unreadable_episode_file_names_the_file_and_the_key(tmp_path, monkeypatch):
    target = write_set(tmp_path / "t", [12, 12])
    _file_not_readable(monkeypatch, episode_path(target, 1))
    with pytest.raises(PermissionError, match=rf"{episode_path(target, 1)}: permission denied .*chmod a\+r"):
        load_cache(target, progress=False)
    with pytest.raises(ConfigError) as err:
        check_inputs(config(tmp_path, target), progress=False)
    message = one_line(err)
    assert message.startswith(f"data.target_dir={str(target)!r}: {episode_path(target, 1)}: permission denied")


@needs_permissions
def test_chmod_unwritable_cache_dir(tmp_path):
    target = write_set(tmp_path / "t", [12])
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    try:
        with pytest.raises(ConfigError, match=rf"data.cache_dir='{locked}/c': cannot write .* {locked}/c"):
            check_inputs(config(tmp_path, target, cache_dir=str(locked / "c")), progress=False)
    finally:
        locked.chmod(0o755)


@needs_permissions
def test_chmod_unreadable_episode_file(tmp_path):
    target = write_set(tmp_path / "t", [12, 12])
    episode_path(target, 0).chmod(0o000)
    try:
        with pytest.raises(ConfigError, match=rf"data.target_dir=.*{episode_path(target, 0)}: permission denied"):
            check_inputs(config(tmp_path, target), progress=False)
    finally:
        episode_path(target, 0).chmod(0o644)
