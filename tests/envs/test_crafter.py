"""Crafter MineDojo stand-in: pixels, layout, task success and termination, seeding, TorchRL, policies, sources.

World generation costs about 1.5 s per reset at Crafter's 64x64 area, so tests that do not look at the full world
use a 32x32 area.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from crafter import constants, engine

from veorl_torchrl.envs.behavior import BehaviorPolicy
from veorl_torchrl.envs.crafter import CRAFTER_TASKS, make_crafter_env, make_crafter_gym
from veorl_torchrl.envs.crafter_policies import CrafterPlanner, CrafterScriptedAgent, make_crafter_policy
from veorl_torchrl.envs.crafter_source import SOURCE_SEED_OFFSET, crafter_source_scenes

SMALL = (32, 32)


@pytest.fixture(scope="module")
def first_frame():
    env = make_crafter_gym("harvest_log", seed=0)
    obs, info = env.reset()
    return env, obs, info


def test_pixels_spaces_and_task_mapping(first_frame):
    env, obs, info = first_frame
    assert obs["pixels"].dtype == np.uint8 and obs["pixels"].shape == (3, 64, 64)
    assert env.observation_space["pixels"].shape == (3, 64, 64) and env.action_space.n == 17
    assert info["success"] == 0.0
    assert {CRAFTER_TASKS[t].achievement for t in ("harvest_log", "harvest_water", "cobblestone")} == {
        "collect_wood",
        "collect_drink",
        "collect_stone",
    }
    assert CRAFTER_TASKS["harvest_sand"].achievement == "collect_sapling"


def test_player_sprite_is_at_the_centre_and_the_inventory_strip_at_the_bottom(first_frame):
    _, obs, _ = first_frame
    frame = obs["pixels"].transpose(1, 2, 0).astype(float)
    unit = 64 // 9  # 9x7 local view of 7-pixel cells, then a 9x2 inventory strip
    texture = engine.Textures(constants.root / "assets").get("player-down", (unit, unit)).transpose(1, 0, 2)
    opaque = texture[..., 3] > 0
    distance = np.array(
        [
            [np.abs(frame[y * unit : (y + 1) * unit, x * unit : (x + 1) * unit] - texture[..., :3])[opaque].mean()]
            for y in range(7)
            for x in range(9)
        ]
    ).reshape(7, 9)
    assert np.unravel_index(distance.argmin(), distance.shape) == (3, 4)
    black = frame.sum(-1) == 0
    assert black[7 * unit :].mean() > 0.7, "the inventory strip (black background) should be at the bottom"
    assert not black[7 * unit :, : 4 * unit].all(), "health/food/drink/energy icons missing from the strip"
    assert black[: 7 * unit, : 9 * unit].mean() < 0.05


def test_scripted_agent_collects_wood_quickly_then_the_episode_terminates():
    env = make_crafter_gym("harvest_log", seed=0, count=1)
    obs, info = env.reset()
    agent = CrafterScriptedAgent(epsilon=0.0)
    assert isinstance(agent, BehaviorPolicy)
    agent.reset(env, np.random.default_rng(0))
    rewards = []
    while len(rewards) < 60:
        obs, reward, terminated, truncated, info = env.step(agent(obs, info))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert terminated and not truncated and info["success"] == 1.0 and len(rewards) < 40
    assert rewards[-1] == 1.0 and sum(rewards) == 1.0
    assert info["achievements"]["collect_wood"] >= 1


def test_success_without_termination_and_count_targets():
    env = make_crafter_gym("harvest_log", seed=1, count=2, terminate_on_success=False, area=SMALL)
    obs, info = env.reset()
    agent = CrafterScriptedAgent(epsilon=0.0)
    agent.reset(env, np.random.default_rng(0))
    successes, rewards = [], []
    for _ in range(120):
        obs, reward, terminated, truncated, info = env.step(agent(obs, info))
        successes.append(info["success"])
        rewards.append(reward)
        if successes[-1] and len(successes) > successes.index(1.0) + 3:
            break
    first = successes.index(1.0)
    assert not terminated and all(successes[first:]) and not any(successes[:first])
    assert info["task_progress"] >= 2 and sum(rewards) == 1.0


def test_same_seed_gives_the_same_frames():
    frames = []
    for seed in (5, 5, 6):
        env = make_crafter_gym("harvest_log", seed=seed, area=SMALL)
        obs, _ = env.reset()
        for action in (1, 3, 5, 2):
            obs, *_ = env.step(action)
        frames.append(obs["pixels"])
    np.testing.assert_array_equal(frames[0], frames[1])
    assert not np.array_equal(frames[0], frames[2])


def test_torchrl_env_has_one_hot_actions_and_a_success_entry():
    env = make_crafter_env("harvest_log", seed=0, area=SMALL)
    assert env.action_spec.shape == (17,) and env.action_spec.space.n == 17
    td = env.rollout(5)
    assert td["pixels"].shape == (5, 3, 64, 64) and td["pixels"].dtype == torch.uint8
    assert torch.all(td["action"].sum(-1) == 1)
    assert td["next", "success"].shape == (5, 1)


def test_recipes_give_valid_actions():
    env = make_crafter_gym("cobblestone", seed=2, area=SMALL)
    obs, info = env.reset()
    rng = np.random.default_rng(0)
    for recipe in ("expert", "medium", "random"):
        policy = make_crafter_policy("cobblestone", recipe)
        policy.reset(env, rng)
        for _ in range(5):
            action = policy(obs, info)
            assert isinstance(action, int) and 0 <= action < 17
            obs, _, terminated, _, info = env.step(action)
            assert not terminated


def test_source_scenes_use_other_seeds_views_and_colours():
    scenes = {scene.name: scene for scene in crafter_source_scenes()}
    assert len(scenes) >= 4 and all(scene.info["seed_offset"] == SOURCE_SEED_OFFSET for scene in scenes.values())
    rng = np.random.default_rng(0)
    for name in ("crafter_explorer_zoom_in", "crafter_hunter_zoom_out_night"):
        scene = scenes[name]
        env = scene.make_env(0)
        obs, info = env.reset()
        assert env.world_seed == SOURCE_SEED_OFFSET
        policy = scene.make_policy()
        policy.reset(env, rng)
        for _ in range(3):
            obs, *_ = env.step(policy(obs, info))
        pixels = obs["pixels"]
        assert pixels.dtype == np.uint8 and pixels.shape == (3, 64, 64) and pixels.std() > 10
        if scene.info["view"] == (13, 13):
            assert (pixels[:, :, :5] == 0).all(), "a 13x13 view leaves a black border at 64 px"
        if scene.frame_transform is not None:
            dark = scene.frame_transform(pixels, rng)
            assert dark.shape == pixels.shape and dark.dtype == np.uint8 and dark.mean() < 0.7 * pixels.mean()


def test_unknown_names_are_reported_with_the_allowed_values():
    with pytest.raises(ValueError, match=r"'harvest_diamond'.*harvest_log"):
        make_crafter_gym("harvest_diamond", seed=0)
    with pytest.raises(ValueError, match=r"'expertish'.*medium"):
        make_crafter_policy("harvest_log", "expertish")
    with pytest.raises(ValueError, match=r"'harvest_diamond'.*harvest_log"):
        make_crafter_policy("harvest_diamond", "expert")
    env = make_crafter_gym("harvest_log", seed=0, area=SMALL)
    env.reset()
    with pytest.raises(ValueError, match=r"'eat_diamond'.*collect_wood"):
        CrafterPlanner(env, np.random.default_rng(0)).act("eat_diamond")
