"""Dataset collection with a real simulator: layout, statistics, resume, determinism, refusal to mix."""

from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("metaworld")

from veorl_torchrl.collection.collect import CollectConfig, collect_dataset  # noqa: E402
from veorl_torchrl.data.dataset_dir import episode_path  # noqa: E402
from veorl_torchrl.data.episodes import read_episode  # noqa: E402

ENV = "metaworld/button-press"


def config(out_dir, **kw) -> CollectConfig:
    options = {"env": ENV, "recipe": "medium", "episodes": 2, "out_dir": str(out_dir), "max_steps": 6, "image_size": 32}
    options.update(kw)
    return CollectConfig(**options)


def test_collect_writes_dreamer_layout_and_metadata(tmp_path):
    metadata = collect_dataset(config(tmp_path), progress=False)
    assert metadata["status"] == "complete" and metadata["kind"] == "target"
    assert metadata["statistics"]["episodes"] == 2 and metadata["statistics"]["steps"] == 12
    assert metadata["action_space"]["low"] == [-1.0] * 4
    env_config = metadata["env_config"]
    assert env_config["camera"] == "corner" and env_config["flip"] and env_config["fast_render"]
    assert env_config["image_size"] == 32 and env_config["max_episode_steps"] == 500
    assert {"metaworld", "mujoco", "torch", "torchrl"} <= set(metadata["packages"])
    episode = read_episode(episode_path(tmp_path, 0))
    assert episode["image"].shape == (7, 32, 32, 3) and episode["image"].dtype == np.uint8
    assert episode["action"].shape == (7, 4) and not episode["action"][0].any()
    assert np.abs(episode["action"]).max() <= 1.0
    assert episode["reward"][0] == 0 and episode["is_first"].tolist() == [True] + [False] * 6
    assert episode["is_last"][-1] and not episode["is_terminal"].any() and episode["discount"].min() == 1.0
    stats = metadata["episodes"][0]
    assert stats["return"] == pytest.approx(float(episode["reward"].sum()), rel=1e-5)
    assert stats["success"] == bool(episode["success"].max() > 0)
    assert set(stats["policy"]) >= {"obs_offset_std", "action_noise_std"}
    assert (tmp_path / "preview.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resume_keeps_complete_episodes_and_redoes_partial_ones(tmp_path):
    collect_dataset(config(tmp_path, episodes=2), progress=False)
    first = read_episode(episode_path(tmp_path, 0))
    redo = read_episode(episode_path(tmp_path, 1))
    stamp = episode_path(tmp_path, 0).stat().st_mtime_ns
    # Simulate an interruption while episode 1 was being written.
    episode_path(tmp_path, 1).unlink()
    (tmp_path / "episodes" / "ep_000001.tmp.npz").write_bytes(b"half-written")
    metadata = collect_dataset(config(tmp_path, episodes=3), progress=False)
    assert metadata["statistics"]["episodes"] == 3
    assert episode_path(tmp_path, 0).stat().st_mtime_ns == stamp  # not collected again
    np.testing.assert_array_equal(read_episode(episode_path(tmp_path, 0))["image"], first["image"])
    # The re-collected episode is the same episode: seeds depend on (seed, index) only.
    again = read_episode(episode_path(tmp_path, 1))
    for key in ("image", "action", "reward"):
        np.testing.assert_array_equal(again[key], redo[key])
    assert not (tmp_path / "episodes" / "ep_000001.tmp.npz").exists()


def test_other_settings_are_refused_naming_the_fields(tmp_path):
    collect_dataset(config(tmp_path), progress=False)
    with pytest.raises(ValueError, match=r"recipe: 'medium' on disk vs 'random' now.*seed: 0 on disk vs 1 now"):
        collect_dataset(config(tmp_path, recipe="random", seed=1), progress=False)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("recipe", "great", "recipe='great'; expected one of"),
        ("env", "atari/pong", "unknown benchmark 'atari'"),
        ("episodes", 0, "episodes=0; expected >= 1"),
        ("image_size", 8, "image_size=8"),
        ("env_kwargs", {"zoom": 2}, r"env_kwargs \['zoom'\] are not arguments of make_metaworld_gym"),
    ],
)
def test_bad_config_fails_before_collecting(tmp_path, field, value, match):
    with pytest.raises((ValueError, TypeError), match=match):
        collect_dataset(config(tmp_path / "d", **{field: value}), progress=False)
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_two_workers_collect_the_same_episodes_as_one(tmp_path):
    collect_dataset(config(tmp_path / "one", episodes=2, max_steps=3), progress=False)
    collect_dataset(config(tmp_path / "two", episodes=2, max_steps=3, workers=2), progress=False)
    for i in range(2):
        a = read_episode(episode_path(tmp_path / "one", i))
        b = read_episode(episode_path(tmp_path / "two", i))
        np.testing.assert_array_equal(a["image"], b["image"])
        np.testing.assert_array_equal(a["action"], b["action"])
    with open(tmp_path / "two" / "metadata.json") as f:
        assert json.load(f)["status"] == "complete"


def test_in_process_collection_leaves_the_callers_warning_filters_alone(tmp_path):
    import warnings

    def blanket():
        return [f for f in warnings.filters if f[0] == "ignore" and f[1] is None and f[2] is Warning]

    before = blanket()
    collect_dataset(config(tmp_path, episodes=1, max_steps=2), progress=False)
    assert blanket() == before
    with pytest.warns(UserWarning, match="still shown"):
        warnings.warn("still shown", UserWarning, stacklevel=1)


def test_episodes_without_metadata_are_refused(tmp_path):
    collect_dataset(config(tmp_path, episodes=1, max_steps=2), progress=False)
    (tmp_path / "metadata.json").unlink()
    with pytest.raises(ValueError, match="holds episode files but no metadata.json"):
        collect_dataset(config(tmp_path, episodes=2, max_steps=2), progress=False)


def test_resume_compares_settings_as_stored(tmp_path):
    """Tuples come back from JSON as lists; the same settings must still resume."""
    options = {"camera": "corner2"}
    collect_dataset(config(tmp_path, episodes=1, max_steps=2, policy_kwargs={"obs_offset_std": 0.01}), progress=False)
    metadata = collect_dataset(
        config(tmp_path, episodes=2, max_steps=2, policy_kwargs={"obs_offset_std": 0.01}, env_kwargs={}),
        progress=False,
    )
    assert metadata["statistics"]["episodes"] == 2
    with pytest.raises(ValueError, match="env_kwargs"):
        collect_dataset(config(tmp_path, episodes=2, max_steps=2, env_kwargs=options), progress=False)
