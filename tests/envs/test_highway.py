"""highway-env CARLA stand-in: pixels, orientation, CARLA-form reward, action repeat, TorchRL, policies, sources."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from veorl_torchrl.envs.behavior import BehaviorPolicy
from veorl_torchrl.envs.highway import CRASH_COEF, STEER_COEF, VEHICLE_MASS, make_highway_env, make_highway_gym
from veorl_torchrl.envs.highway_policies import make_highway_policy
from veorl_torchrl.envs.highway_source import highway_source_scenes

GREEN = np.array([50, 200, 0])
WHITE = np.array([255, 255, 255])


def _mask(pixels: np.ndarray, colour: np.ndarray) -> np.ndarray:
    return np.all(pixels.transpose(1, 2, 0) == colour, axis=-1)


@pytest.fixture(scope="module")
def env():
    env = make_highway_gym(seed=0, duration_steps=50)
    yield env
    env.close()


def test_pixels_are_uint8_channel_first_and_not_black(env):
    obs, info = env.reset(seed=0)
    pixels = obs["pixels"]
    assert pixels.dtype == np.uint8 and pixels.shape == (3, 64, 64)
    assert env.observation_space["pixels"].shape == (3, 64, 64)
    assert pixels.mean() > 40 and pixels.std() > 10, "all-black frame: is SDL_VIDEODRIVER=dummy?"
    assert set(info) >= {"crashed", "speed", "distance"} and "success" not in info


def test_ego_is_green_at_the_centering_position_and_the_road_runs_horizontally(env):
    obs, _ = env.reset(seed=0)
    ys, xs = np.nonzero(_mask(obs["pixels"], GREEN))
    assert len(xs) > 5, "no green ego vehicle in the frame"
    assert abs(xs.mean() - 0.3 * 64) < 4 and abs(ys.mean() - 0.5 * 64) < 4
    white = _mask(obs["pixels"], WHITE)
    assert white.sum(axis=1).max() > 0.9 * 64, "no solid horizontal road edge"
    assert white.sum(axis=0).max() < 0.5 * 64, "white lines should not run vertically"


def test_reward_has_the_carla_form(env):
    env.reset(seed=0)
    action = np.array([0.3, -0.05], dtype=np.float32)
    _, reward, terminated, _, info = env.step(action)
    assert not terminated and info["crashed"] == 0.0 and info["collision_intensity"] == 0.0
    expected = info["speed"] * np.cos(info["heading"]) * 0.2 - STEER_COEF * abs(-0.05)
    assert reward == pytest.approx(expected, rel=1e-6)


def test_crash_is_terminal_and_penalised_by_the_impulse(env):
    from highway_env.vehicle.kinematics import Vehicle

    env.reset(seed=0)
    road, ego = env.highway.road, env.highway.vehicle
    road.vehicles.append(Vehicle(road, ego.position + np.array([7.0, 0.0]), heading=ego.heading, speed=0.0))
    _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0], dtype=np.float32))
    assert terminated and not truncated and info["crashed"] == 1.0
    # The ego (25 m/s) hit a car at rest: impulse = mass * 25.
    assert info["collision_intensity"] == pytest.approx(VEHICLE_MASS * 25.0, rel=0.05)
    progress = info["speed"] * np.cos(info["heading"]) * 0.2
    assert reward == pytest.approx(progress - CRASH_COEF * info["collision_intensity"], rel=1e-6)
    assert reward < progress - 1.0


def test_action_repeat_four_drives_four_times_further_per_step():
    distances = {}
    for repeat in (1, 4):
        env = make_highway_gym(seed=0, action_repeat=repeat, duration_steps=10)
        env.reset()
        for _ in range(5):
            *_, info = env.step(np.zeros(2, dtype=np.float32))
        distances[repeat] = info["distance"]
        env.close()
    assert distances[4] / distances[1] == pytest.approx(4.0, rel=0.05)


def test_steer_accel_order_swaps_the_action_entries():
    env = make_highway_gym(seed=0, action_order="steer_accel", duration_steps=10)
    env.reset()
    _, reward, _, _, info = env.step(np.array([0.0, 1.0], dtype=np.float32))  # no steering, full throttle
    assert info["speed"] > 25.5 and info["steer"] == 0.0 and abs(info["heading"]) < 1e-6
    env.close()


def test_time_limit_truncates():
    env = make_highway_gym(seed=0, duration_steps=3)
    env.reset()
    flags = [env.step(np.zeros(2, dtype=np.float32))[3] for _ in range(3)]
    assert flags == [False, False, True]
    env.close()


def test_same_seed_gives_the_same_frames():
    frames = []
    for _ in range(2):
        env = make_highway_gym(seed=3, duration_steps=10)
        obs, _ = env.reset()
        for _ in range(3):
            obs, *_ = env.step(np.array([0.1, 0.0], dtype=np.float32))
        frames.append(obs["pixels"])
        env.close()
    np.testing.assert_array_equal(frames[0], frames[1])


def test_torchrl_rollout_has_pixels_and_bounded_actions():
    env = make_highway_env(seed=0, duration_steps=20)
    spec = env.action_spec
    assert spec.shape == (2,)
    assert torch.equal(spec.space.low, -torch.ones(2)) and torch.equal(spec.space.high, torch.ones(2))
    td = env.rollout(5, policy=lambda td: td.set("action", torch.zeros(2)))
    assert td["pixels"].shape == (5, 3, 64, 64) and td["pixels"].dtype == torch.uint8
    assert td["next", "crashed"].shape == (5, 1)
    env.close()


def test_expert_medium_and_random_policies(env):
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=1)
    expert = make_highway_policy("expert")
    assert isinstance(expert, BehaviorPolicy)
    expert.reset(env, rng)
    rewards = []
    for _ in range(25):
        obs, reward, terminated, _, info = env.step(expert(obs, info))
        rewards.append(reward)
        assert not terminated
    assert np.mean(rewards) > 3.0  # > 15 m/s of progress at 5 Hz
    for recipe in ("medium", "random"):
        obs, info = env.reset(seed=2)
        policy = make_highway_policy(recipe)
        meta = policy.reset(env, rng)
        action = policy(obs, info)
        assert action.shape == (2,) and action.dtype == np.float32 and np.all(np.abs(action) <= 1)
        if recipe == "medium":
            assert 0.05 <= meta["steer_noise"] <= 0.2


@pytest.mark.filterwarnings("ignore:.*is out of date:DeprecationWarning")
def test_source_scenes_render_other_layouts_with_other_colours():
    scenes = highway_source_scenes()
    assert len(scenes) >= 5
    assert all(scene.info["scenario"] not in ("highway-v0", "highway-fast-v0") for scene in scenes)
    rng = np.random.default_rng(0)
    for scene in scenes:
        env = scene.make_env(0)
        obs, info = env.reset()
        policy = scene.make_policy()
        policy.reset(env, rng)
        obs, *_ = env.step(policy(obs, info))
        pixels = obs["pixels"]
        assert pixels.dtype == np.uint8 and pixels.shape == (3, 64, 64) and pixels.std() > 5, scene.name
        if scene.frame_transform is not None:
            shifted = scene.frame_transform(pixels, rng)
            assert shifted.shape == pixels.shape and shifted.dtype == np.uint8
            assert np.abs(shifted.astype(int) - pixels).mean() > 10, scene.name
        env.close()


@pytest.mark.parametrize(
    ("make", "bad", "allowed"),
    [
        (lambda: make_highway_gym(seed=0, scenario="merge-v0"), "'merge-v0'", "highway-fast-v0"),
        (lambda: make_highway_gym(seed=0, action_order="throttle_first"), "'throttle_first'", "steer_accel"),
        (lambda: make_highway_gym(seed=0, action_repeat=3), "3", "action_repeat"),
        (lambda: make_highway_policy("careful"), "'careful'", "medium"),
    ],
)
def test_bad_names_are_reported_with_the_allowed_values(make, bad, allowed):
    with pytest.raises(ValueError) as excinfo:
        make()
    assert bad in str(excinfo.value) and allowed in str(excinfo.value)
