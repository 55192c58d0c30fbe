"""Hidden side files of target sets: ``veorl collect`` writes one per episode (positions), the episodes are unchanged.

A tiny synthetic target set is collected the way ``veorl collect`` does it. Its side files must hold one position
per frame, equal to the env's own at every step (replayed in a fresh env, and by the known dynamics), while the
episode files keep exactly the arrays an episode had before side files existed and the loaders never see them.
That training never opens a target side file is checked by the audit-hook test in ``test_hidden_side_files.py``.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from veorl_torchrl.analysis.hidden_truth import hidden_target_positions  # noqa: E402
from veorl_torchrl.collection.collect import CollectConfig, collect_dataset  # noqa: E402
from veorl_torchrl.collection.rollout import episode_seeds, run_episode  # noqa: E402
from veorl_torchrl.data.cache import load_cache  # noqa: E402
from veorl_torchrl.data.dataset_dir import complete_episode_indices, episode_path, list_episode_files  # noqa: E402
from veorl_torchrl.data.episodes import read_episode  # noqa: E402
from veorl_torchrl.data.hidden_side_files import HIDDEN_DIR, hidden_path, read_hidden  # noqa: E402
from veorl_torchrl.envs.hidden_position import with_target_position  # noqa: E402
from veorl_torchrl.envs.registry import benchmark_of, make_behavior_policy, make_gym_env  # noqa: E402
from veorl_torchrl.testing.synthetic import TARGET_STYLE  # noqa: E402

EPISODES, STEPS, SIZE = 3, 8, 32
EPISODE_KEYS = {"image", "is_first", "action", "reward", "discount", "is_last", "is_terminal", "success"}


def _collect(out, env: str = "synthetic/reach", recipe: str = "random", steps: int = STEPS) -> dict:
    cfg = CollectConfig(env=env, recipe=recipe, episodes=EPISODES, out_dir=str(out), image_size=SIZE, max_steps=steps)
    return collect_dataset(cfg, progress=False)


@pytest.fixture(scope="module")
def target_set(tmp_path_factory):
    out = tmp_path_factory.mktemp("target_side") / "reach"
    return out, _collect(out)


def _replay_positions(env_name: str, env_seed: int, actions: np.ndarray) -> np.ndarray:
    """``hidden_position()`` of a fresh env reset with ``env_seed`` and stepped with ``actions[1:]``."""
    env = make_gym_env(env_name, seed=0, image_size=SIZE)
    env.reset(seed=env_seed)
    positions = [env.hidden_position()]
    for action in actions[1:]:
        env.step(action)
        positions.append(env.hidden_position())
    env.close()
    return np.stack(positions)


@pytest.mark.parametrize("env_name", ["synthetic/reach", "synthetic/reach-sparse"])
def test_each_target_episode_gets_a_side_file_with_the_env_positions(target_set, tmp_path, env_name):
    root, metadata = target_set if env_name == "synthetic/reach" else (tmp_path, _collect(tmp_path, env=env_name))
    assert metadata["hidden"]["files"] == "hidden/ep_{index:06d}.hidden.npz"
    assert sorted(p.name for p in (root / HIDDEN_DIR).iterdir()) == [f"ep_{i:06d}.hidden.npz" for i in range(EPISODES)]
    step = TARGET_STYLE.speed * SIZE  # pixels per step at |a| = 1
    low, high = TARGET_STYLE.half_extent(SIZE), SIZE - TARGET_STYLE.half_extent(SIZE)
    for stats in metadata["episodes"]:
        episode = read_episode(episode_path(root, stats["index"]))
        hidden = read_hidden(hidden_path(root, stats["index"]))
        rows = episode["image"].shape[0]
        assert rows == STEPS + 1 and set(hidden) == {"success", "position", "scene", "position_name"}
        assert hidden["scene"] == env_name and hidden["position_name"] == "object centre (x, y) in pixels"
        assert hidden["position"].shape == (rows, 2) and hidden["position"].dtype == np.float32
        np.testing.assert_array_equal(hidden["success"], episode["success"])
        # Row t is the env's position at frame t: a fresh env replaying the episode's actions is there too ...
        replayed = _replay_positions(env_name, stats["env_seed"], episode["action"])
        np.testing.assert_array_equal(hidden["position"], replayed)
        # ... and so are the dynamics: p_t = clip(p_{t-1} + speed * size * a_t) (no clipping away from the walls).
        moved = hidden["position"][:-1] + step * episode["action"][1:]
        inside = np.all((moved > low) & (moved < high), axis=-1)
        assert inside.any()
        np.testing.assert_allclose(hidden["position"][1:][inside], moved[inside], atol=1e-4)


def test_episode_files_are_what_they_were_without_side_files(target_set):
    root, metadata = target_set
    policy = make_behavior_policy("synthetic/reach", "random")
    env = make_gym_env("synthetic/reach", seed=0, image_size=SIZE)
    for stats in metadata["episodes"]:
        episode = read_episode(episode_path(root, stats["index"]))
        assert set(episode) == EPISODE_KEYS
        with np.load(episode_path(root, stats["index"])) as raw:
            assert set(raw.files) == EPISODE_KEYS  # no position (or any other side-file key) in the episode
        # The plain rollout, as collection made it before side files existed, gives the same arrays.
        env_seed, rng = episode_seeds(0, stats["index"])
        plain, _ = run_episode(env, policy, env_seed=env_seed, rng=rng, max_steps=STEPS)
        assert set(plain) == EPISODE_KEYS
        for key in EPISODE_KEYS:
            assert episode[key].dtype == plain[key].dtype
            np.testing.assert_array_equal(episode[key], plain[key])
    env.close()


def test_loaders_neither_list_nor_count_target_side_files(target_set, tmp_path):
    root, _ = target_set
    listing = list_episode_files(root)
    assert [p.name for p in listing.complete] == [f"ep_{i:06d}.npz" for i in range(EPISODES)] and not listing.partial
    assert complete_episode_indices(root) == set(range(EPISODES))
    cache = load_cache(root, kind="target", min_length=5, cache_dir=tmp_path / "cache", progress=False)
    assert cache.num_episodes == EPISODES and len(cache.data) == EPISODES * (STEPS + 1)
    assert cache.report.num_skipped == 0 and not cache.report.notes and "hidden" not in cache.report.summary()
    # veorl analyze matches them to the cache's rows: the positions of every episode, none missing
    positions, missing = hidden_target_positions(root, cache.files, cache.episode_starts, len(cache.data))
    assert missing == 0 and positions.shape == (EPISODES * (STEPS + 1), 2) and not positions.isnan().any()
    first = read_hidden(hidden_path(root, 0))["position"]
    np.testing.assert_array_equal(positions[: STEPS + 1].numpy(), first)


def test_resume_keeps_side_files_and_old_sets_count_as_missing(tmp_path):
    _collect(tmp_path)
    stamp = hidden_path(tmp_path, 0).stat().st_mtime_ns
    episode_path(tmp_path, 1).unlink()  # an interrupted episode is collected again, with its side file
    hidden_path(tmp_path, 1).unlink()
    _collect(tmp_path)
    assert hidden_path(tmp_path, 0).stat().st_mtime_ns == stamp and hidden_path(tmp_path, 1).is_file()
    # a set collected before side files existed: the loaders do not mind, the analysis counts them all missing
    for index in range(EPISODES):
        hidden_path(tmp_path, index).unlink()
    cache = load_cache(tmp_path, kind="target", min_length=5, cache_dir=tmp_path / "cache", progress=False)
    assert cache.num_episodes == EPISODES
    assert hidden_target_positions(tmp_path, cache.files, cache.episode_starts, len(cache.data)) == (None, EPISODES)


@pytest.mark.parametrize(
    ("env_name", "module", "width", "name"),
    [
        ("metaworld/button-press", "metaworld", 3, "end effector xyz (m)"),
        ("highway", "highway_env", 2, "ego vehicle (x, y) (m)"),
        ("crafter/harvest_log", "crafter", 2, "player grid cell (x, y)"),
    ],
)
def test_simulator_target_sets_record_the_source_probe_position(tmp_path, env_name, module, width, name):
    pytest.importorskip(module)
    metadata = _collect(tmp_path, env=env_name, recipe="medium", steps=4)
    for stats in metadata["episodes"]:
        episode = read_episode(episode_path(tmp_path, stats["index"]))
        hidden = read_hidden(hidden_path(tmp_path, stats["index"]))
        assert hidden["scene"] == env_name and hidden["position_name"] == name
        assert hidden["position"].shape == (episode["image"].shape[0], width)
        assert np.isfinite(hidden["position"]).all()
        # row 0 is where the env's own probe puts it after the episode's reset
        env = with_target_position(make_gym_env(env_name, seed=0, image_size=SIZE), benchmark_of(env_name))
        env.reset(seed=stats["env_seed"])
        np.testing.assert_allclose(hidden["position"][0], env.get_wrapper_attr("hidden_position")(), rtol=1e-6)
        env.close()
