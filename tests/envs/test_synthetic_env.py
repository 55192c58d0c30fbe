"""Tests of the ``synthetic/reach`` pixel env, its scripted policies and source scenes (no simulator needed)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.envs.utils import check_env_specs

from veorl_torchrl.envs.behavior import BehaviorPolicy, RandomPolicy
from veorl_torchrl.envs.registry import make_behavior_policy, make_gym_env, make_torchrl_env, source_scenes
from veorl_torchrl.envs.synthetic import SUCCESS_RADIUS, SyntheticReach, make_synthetic_gym
from veorl_torchrl.envs.synthetic_frames import base_frame, draw_object, move
from veorl_torchrl.envs.synthetic_policies import SyntheticReachPolicy, evaluate_policy, make_synthetic_policy
from veorl_torchrl.testing.synthetic import SOURCE_STYLE, TARGET_STYLE, render_frames, rollout


def _roll(env: SyntheticReach, policy: BehaviorPolicy, seed: int, steps: int | None = None):
    """Positions, goal, actions, rewards, successes and frames of one episode (rows aligned with the frames)."""
    obs, info = env.reset(seed=seed)
    policy.reset(env, np.random.default_rng(seed))
    positions, frames, actions, rewards, success = [env.position], [obs["pixels"]], [], [], []
    truncated = False
    while not truncated and (steps is None or len(actions) < steps):
        action = policy(obs, info)
        obs, reward, terminated, truncated, info = env.step(action)
        assert terminated is False
        positions.append(env.position)
        frames.append(obs["pixels"])
        actions.append(np.clip(action, -1, 1))
        rewards.append(reward)
        success.append(info["success"])
    return np.stack(positions), env.goal, np.stack(actions), np.array(rewards), np.array(success), np.stack(frames)


@pytest.mark.parametrize("size", [64, 32])
def test_reset_and_step_shapes_and_dtypes(size):
    env = make_gym_env("synthetic/reach", seed=0, image_size=size)
    assert env.observation_space["pixels"].shape == (3, size, size)
    assert env.action_space.shape == (2,) and float(env.action_space.low[0]) == -1.0
    obs, info = env.reset()
    assert set(obs) == {"pixels"} and info["success"] == 0.0
    obs2, reward, terminated, truncated, info = env.step(env.action_space.sample())
    for o in (obs, obs2):
        assert o["pixels"].dtype == np.uint8 and o["pixels"].shape == (3, size, size)
        assert env.observation_space.contains(o)
    assert isinstance(reward, float) and reward <= 0.0
    assert (terminated, truncated) == (False, False)
    assert info["success"] in (0.0, 1.0)


def test_episode_limit_is_configurable_and_truncates():
    env = make_synthetic_gym("reach", seed=0, max_episode_steps=7)
    *_, actions, _, _, _ = _roll(env, RandomPolicy(), seed=3)
    assert len(actions) == 7
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(2, np.float32))
    assert make_synthetic_gym("reach", seed=0).max_episode_steps == 50


def test_same_seed_same_episode_other_seed_other_goal():
    def episode(seed):
        env = make_synthetic_gym("reach", seed=0, image_size=32)
        return _roll(env, RandomPolicy(), seed=seed, steps=10)

    a, b, c = episode(5), episode(5), episode(6)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[1], c[1])  # another goal
    # The constructor seed fixes the goal sequence of reset() without a seed.
    goals = [make_synthetic_gym("reach", seed=s).reset()[0]["pixels"] for s in (11, 11, 12)]
    assert np.array_equal(goals[0], goals[1]) and not np.array_equal(goals[0], goals[2])


def test_goal_and_start_are_drawn_apart_inside_the_frame():
    env = make_synthetic_gym("reach", seed=1, image_size=64)
    half = TARGET_STYLE.half_extent(64)
    for _ in range(200):
        env.reset()
        for point in (env.position, env.goal):
            assert half <= point.min() and point.max() <= 64 - half
        assert np.linalg.norm(env.position - env.goal) >= 0.25 * 64


def test_dynamics_reward_and_frames_match_the_synthetic_world():
    env = make_synthetic_gym("reach", seed=0, image_size=48)
    positions, goal, actions, rewards, success, frames = _roll(env, RandomPolicy(), seed=2, steps=20)
    padded = torch.from_numpy(np.concatenate([np.zeros((1, 2), np.float32), actions]))[None]
    expected = rollout(padded, torch.from_numpy(positions[:1]), image_size=48, style=TARGET_STYLE)[0].numpy()
    np.testing.assert_allclose(positions, expected, atol=1e-5)
    # Hand-computed reward: minus the distance to the goal over the image size, on arriving at each frame.
    hand = -np.sqrt(((positions[1:].astype(np.float64) - goal) ** 2).sum(-1)) / 48
    np.testing.assert_allclose(rewards, hand, rtol=1e-6)
    drawn = render_frames(torch.from_numpy(positions)[None], torch.from_numpy(goal)[None], image_size=48)
    np.testing.assert_array_equal(frames, drawn[0].numpy())
    # A step moves by speed * image_size * a (3 pixels at 48 with speed 1/16) unless clipped at the border.
    inside = (expected[1:] > 7) & (expected[1:] < 41) & (expected[:-1] > 7) & (expected[:-1] < 41)
    np.testing.assert_allclose((positions[1:] - positions[:-1])[inside], 3.0 * actions[inside], atol=1e-4)


@pytest.mark.parametrize("style", [TARGET_STYLE, SOURCE_STYLE], ids=["target", "source"])
@pytest.mark.parametrize("size", [16, 33, 64])
def test_numpy_frames_and_moves_equal_the_torch_world(style, size):
    rng = np.random.default_rng(size)
    half = style.half_extent(size)
    for _ in range(50):
        position, goal = rng.uniform(half, size - half, (2, 2)).astype(np.float32)
        action = rng.uniform(-1, 1, 2).astype(np.float32)
        drawn = render_frames(
            torch.from_numpy(position)[None, None], torch.from_numpy(goal)[None], image_size=size, style=style
        )
        mine = draw_object(base_frame(goal, image_size=size, style=style), position, style=style)
        np.testing.assert_array_equal(mine, drawn[0, 0].numpy())
        actions = torch.zeros(1, 2, 2)
        actions[0, 1] = torch.from_numpy(action * 1.5).clamp(-1, 1)  # some steps push against the border
        stepped = rollout(actions, torch.from_numpy(position)[None], image_size=size, style=style)[0, 1].numpy()
        np.testing.assert_array_equal(move(position, actions[0, 1].numpy(), image_size=size, style=style), stepped)


def test_success_is_within_the_radius_of_the_goal():
    env = make_synthetic_gym("reach", seed=0, image_size=64)
    env.reset(seed=4)
    goal = env.goal
    # Walk exactly onto the goal with the expert's deterministic form, then step away along x.
    policy = SyntheticReachPolicy(action_noise_std=0.0)
    policy.reset(env, np.random.default_rng(0))
    info = {"success": 0.0}
    for _ in range(20):
        _, reward, _, _, info = env.step(policy({}, info))
    assert info["success"] == 1.0 and reward > -1e-6
    np.testing.assert_allclose(env.position, goal, atol=1e-4)
    radius_px = SUCCESS_RADIUS * 64  # 3.2 pixels
    direction = 1.0 if goal[0] < 32 else -1.0
    _, reward, _, _, info = env.step(np.array([direction * 0.75, 0.0], np.float32))  # 3 px: inside
    assert info["success"] == 1.0 and -reward * 64 == pytest.approx(3.0, abs=1e-4)
    _, reward, _, _, info = env.step(np.array([direction * 0.25, 0.0], np.float32))  # 4 px: outside
    assert info["success"] == 0.0 and -reward * 64 == pytest.approx(4.0, abs=1e-4) and 4.0 > radius_px
    tight = make_synthetic_gym("reach", seed=0, success_radius=0.01)
    assert tight.success_radius == 0.01


def test_sparse_task_pays_one_exactly_at_success_steps():
    dense, sparse = (
        make_synthetic_gym("reach", seed=3, image_size=32),
        make_synthetic_gym("reach-sparse", seed=3, image_size=32),
    )
    for env in (dense, sparse):
        env.reset(seed=5)
    policy = SyntheticReachPolicy(action_noise_std=0.0)
    policy.reset(dense, np.random.default_rng(0))
    successes = 0
    for _ in range(20):
        action = policy({}, {})
        _, dense_reward, _, _, dense_info = dense.step(action)
        _, sparse_reward, _, _, sparse_info = sparse.step(action)
        assert sparse_info == dense_info  # same world, same success
        assert sparse_reward == sparse_info["success"] and dense_reward == -dense_info["distance"]
        successes += int(sparse_info["success"])
    assert successes > 0  # the walk reached the goal, so both reward kinds were seen
    assert make_torchrl_env("synthetic/reach-sparse", seed=0, image_size=32).rollout(3)["next", "reward"].shape == (
        3,
        1,
    )


def test_expert_succeeds_far_more_often_than_random():
    expert, _ = evaluate_policy(make_synthetic_policy("reach", "expert"), episodes=20, seed=7, image_size=32)
    medium, _ = evaluate_policy(make_synthetic_policy("reach", "medium"), episodes=40, seed=7, image_size=32)
    random, _ = evaluate_policy(RandomPolicy(), episodes=20, seed=7, image_size=32)
    assert expert.mean() >= 0.95
    assert random.mean() <= 0.25
    assert 0.15 <= medium.mean() <= 0.7
    assert expert.mean() > medium.mean() > random.mean()


def test_recipes_and_errors():
    assert isinstance(make_behavior_policy("synthetic/reach", "random"), RandomPolicy)
    expert = make_behavior_policy("synthetic/reach", "expert")
    medium = make_behavior_policy("synthetic/reach", "medium")
    assert isinstance(expert, SyntheticReachPolicy) and expert.goal_offset_std == 0.0
    assert medium.goal_offset_std > 0 and medium.action_noise_std > expert.action_noise_std
    with pytest.raises(ValueError, match="unknown synthetic behaviour recipe 'great'"):
        make_synthetic_policy("reach", "great")
    with pytest.raises(ValueError, match="unknown synthetic task 'push'"):
        make_gym_env("synthetic/push", seed=0)
    with pytest.raises(ValueError, match="style='night' is not a look"):
        make_synthetic_gym("reach", seed=0, style="night")
    with pytest.raises(ValueError, match="success_radius=1.5"):
        make_synthetic_gym("reach", seed=0, success_radius=1.5)
    with pytest.raises(ValueError, match="min_start_distance=0.9"):
        make_synthetic_gym("reach", seed=0, min_start_distance=0.9)
    with pytest.raises(ValueError, match="action must have 2 entries"):
        env = make_synthetic_gym("reach", seed=0)
        env.reset()
        env.step(np.zeros(3))
    with pytest.raises(RuntimeError, match=r"reset\(env, rng\) must be called"):
        SyntheticReachPolicy()({}, {})
    gym_env = make_synthetic_gym("reach", seed=0)
    with pytest.raises(TypeError, match="needs a SyntheticReach env"):
        SyntheticReachPolicy().reset(NotSyntheticEnv(gym_env), np.random.default_rng(0))


class NotSyntheticEnv:
    """Something that is not a SyntheticReach (``unwrapped`` is itself)."""

    def __init__(self, env) -> None:
        self.action_space = env.action_space

    @property
    def unwrapped(self):
        return self


def test_torchrl_env_passes_check_env_specs():
    env = make_torchrl_env("synthetic/reach", seed=0, image_size=32)
    check_env_specs(env, seed=0)
    td = env.rollout(60)
    assert td.shape[0] == 50 and bool(td["next", "truncated"][-1])
    assert td["pixels"].dtype == torch.uint8 and td["pixels"].shape[-3:] == (3, 32, 32)
    assert td["action"].shape[-1] == 2 and td["next", "success"].shape[-1] == 1
    assert "observation" not in td.keys()  # no privileged state in the observation


def test_source_style_differs_in_pixels():
    target = make_synthetic_gym("reach", seed=0, image_size=32)
    source = make_synthetic_gym("reach", seed=0, image_size=32, style="source")
    a, b = target.reset(seed=3)[0]["pixels"], source.reset(seed=3)[0]["pixels"]
    np.testing.assert_array_equal(a[:, 0, 0], TARGET_STYLE.background)  # corners show the background
    np.testing.assert_array_equal(b[:, 0, 0], SOURCE_STYLE.background)
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 20
    # Same RNG, so the same goal; the larger source disc keeps a wider border, so starts may differ slightly.
    assert np.allclose(target.goal, source.goal, atol=6)


def test_source_scenes_expert_and_control():
    scenes = {scene.name: scene for scene in source_scenes("synthetic", image_size=32)}
    assert set(scenes) == {"synthetic/source/expert", "synthetic/source/random"}
    assert scenes["synthetic/source/random"].info["scene_set"] == "control"
    assert "scene_set" not in scenes["synthetic/source/expert"].info
    rates = {}
    for name, scene in scenes.items():
        env = scene.make_env(0)
        assert env.style == SOURCE_STYLE
        wins = []
        for episode in range(10):
            _, _, _, _, success, frames = _roll(env, scene.make_policy(), seed=episode)
            wins.append(success.any())
            np.testing.assert_array_equal(frames[0][:, 0, 0], SOURCE_STYLE.background)
        rates[name] = np.mean(wins)
    assert rates["synthetic/source/expert"] == 1.0 and rates["synthetic/source/random"] <= 0.3
