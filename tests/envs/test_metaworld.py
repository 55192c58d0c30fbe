"""Tests of the Meta-World pixel envs, scripted policies and source scenes, on the real simulators."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from veorl_torchrl.envs.behavior import BehaviorPolicy, RandomPolicy  # noqa: E402
from veorl_torchrl.envs.franka_kitchen import franka_kitchen_scene  # noqa: E402
from veorl_torchrl.envs.metaworld import (  # noqa: E402
    PAPER_TASKS,
    MetaWorldPixels,
    make_metaworld_env,
    make_metaworld_gym,
    resolve_task,
)
from veorl_torchrl.envs.metaworld_policies import (  # noqa: E402
    MEDIUM_OBS_OFFSET_STD,
    MetaWorldScriptedPolicy,
    make_metaworld_policy,
)
from veorl_torchrl.envs.metaworld_source import metaworld_source_scenes  # noqa: E402


def _wood_mask(pixels: np.ndarray) -> np.ndarray:
    """Pixels of the brown wooden table top (R > G > B, warm, not the saturated red arm)."""
    r, g, b = (pixels[i].astype(int) for i in range(3))
    return (r > g) & (g > b) & (r - b > 25) & (g > 50) & (r < 220)


def _red_arm_mask(pixels: np.ndarray) -> np.ndarray:
    r, g, b = (pixels[i].astype(int) for i in range(3))
    return (r > 90) & (r > 2 * g) & (r > 2 * b)


@pytest.fixture(scope="module")
def first_frames() -> dict[bool, np.ndarray]:
    """First frames of button-press seed 0 at 64x64, flipped (True) and raw (False)."""
    frames = {}
    for flip in (True, False):
        env = make_metaworld_gym("button-press", seed=0, flip=flip)
        frames[flip] = env.reset()[0]["pixels"]
        env.close()
    return frames


@pytest.mark.parametrize("size", [64, 48])
def test_pixels_are_uint8_channel_first(size):
    env = make_metaworld_gym("drawer-open-v3", seed=1, image_size=size)
    assert env.observation_space["pixels"].shape == (3, size, size)
    obs, _ = env.reset()
    obs2, reward, terminated, truncated, info = env.step(env.action_space.sample())
    env.close()
    for o in (obs, obs2):
        assert o["pixels"].dtype == np.uint8 and o["pixels"].shape == (3, size, size)
        assert o["state"].dtype == np.float32 and o["state"].shape == (39,)
        assert env.observation_space.contains(o)
    assert isinstance(reward, float) and terminated is False and truncated is False
    assert info["success"] in (0.0, 1.0) and {"near_object", "obj_to_target", "unscaled_reward"} <= set(info)


def test_flipped_corner_view_is_upright(first_frames):
    up, raw = first_frames[True], first_frames[False]
    height, width = up.shape[1:]
    wood = _wood_mask(up)
    assert wood.mean() > 0.1, "the wooden table top should cover a good part of the corner view"
    # upright: the table top lies in the lower part of the frame, the grey wall above it
    assert np.nonzero(wood)[0].mean() > 0.6 * height
    assert np.nonzero(_wood_mask(raw))[0].mean() < 0.4 * height
    # the arm comes in from the left in both (a vertical flip keeps left and right)
    assert np.nonzero(_red_arm_mask(up))[1].mean() < 0.5 * width
    # flip=False is exactly the vertical mirror of flip=True
    np.testing.assert_array_equal(raw, up[:, ::-1, :])


def test_seeds_fix_goals_and_frames(first_frames):
    env = make_metaworld_gym("button-press", seed=0)
    obs, _ = env.reset()
    np.testing.assert_array_equal(obs["pixels"], first_frames[True])
    second, _ = env.reset()
    assert not np.array_equal(second["state"][4:7], obs["state"][4:7]), "each reset should draw a new goal"
    reseeded, _ = env.reset(seed=0)  # reseeding restarts the goal sequence
    np.testing.assert_array_equal(reseeded["pixels"], first_frames[True])
    env.close()
    goals = []
    for seed in (0, 0, 1):
        state_env = MetaWorldPixels("button-press", seed=seed, render_pixels=False)
        goals.append(state_env.reset()[0]["state"][4:7])
        state_env.close()
    np.testing.assert_array_equal(goals[0], goals[1])
    np.testing.assert_array_equal(goals[0], obs["state"][4:7])
    assert not np.allclose(goals[0], goals[2])


def test_renders_once_per_step_and_close_releases_renderer():
    env = make_metaworld_gym("button-press", seed=0, image_size=32)
    raw = env.unwrapped_metaworld
    calls = []
    render = raw.render
    raw.render = lambda: calls.append(1) or render()
    env.reset()
    for _ in range(3):
        env.step(np.zeros(4, dtype=np.float32))
    assert len(calls) == 4
    assert env.render().shape == (32, 32, 3)
    context = raw.mujoco_renderer._viewers["rgb_array"].opengl_context
    assert context._context is not None
    env.close()
    assert context._context is None, "close() should free the OpenGL context"
    env.close()  # idempotent


def test_truncates_at_max_episode_steps_and_never_terminates():
    env = MetaWorldPixels("handle-press", seed=0, render_pixels=False, max_episode_steps=3)
    env.reset()
    flags = [env.step(np.zeros(4))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(4))
    env.close()
    assert make_metaworld_gym.__kwdefaults__["max_episode_steps"] == 500


def test_expert_succeeds_on_button_press():
    env = MetaWorldPixels("button-press", seed=0, render_pixels=False)
    policy = make_metaworld_policy("button-press", "expert")
    obs, info = env.reset()
    policy.reset(env, np.random.default_rng(0))
    success_step = None
    for t in range(500):
        obs, _, _, _, info = env.step(policy(obs, info))
        if info["success"] == 1.0:
            success_step = t
            break
    env.close()
    assert success_step is not None, "the scripted expert should press the button within 500 steps"
    assert success_step < 300


def test_rewards_are_shaped_in_zero_ten_and_favour_the_expert():
    """Meta-World v3 rewards lie in [0, 10]; the expert out-earns uniform random actions from the same start."""
    returns = {}
    for recipe in ("expert", "random"):
        env = MetaWorldPixels("button-press", seed=3, render_pixels=False)
        policy = make_metaworld_policy("button-press", recipe)
        obs, info = env.reset(seed=3)
        policy.reset(env, np.random.default_rng(0))
        rewards = []
        for _ in range(150):
            obs, reward, _, _, info = env.step(policy(obs, info))
            rewards.append(reward)
        env.close()
        assert 0.0 <= min(rewards) and max(rewards) <= 10.0
        returns[recipe] = sum(rewards)
    assert returns["expert"] > 2 * returns["random"]


def test_torchrl_env_rollout():
    env = make_metaworld_env("button-press", seed=0)
    td = env.rollout(5)
    env.close()
    assert td["pixels"].dtype == torch.uint8 and td["pixels"].shape == (5, 3, 64, 64)
    assert td["next", "pixels"].shape == (5, 3, 64, 64)
    assert td["observation"].shape == (5, 39)
    assert td["next", "success"].shape == (5, 1) and td["next", "success"].dtype == torch.float32
    assert td["action"].shape == (5, 4) and td["action"].abs().max() <= 1.0


def test_medium_policy_is_reproducible_from_the_rng():
    assert set(MEDIUM_OBS_OFFSET_STD) == set(PAPER_TASKS) and all(v > 0 for v in MEDIUM_OBS_OFFSET_STD.values())
    env = MetaWorldPixels("plate-slide", seed=0, render_pixels=False)
    obs, info = env.reset()

    def actions(seed: int) -> tuple[dict, np.ndarray]:
        policy = make_metaworld_policy("plate-slide", "medium")
        assert isinstance(policy, BehaviorPolicy)
        params = policy.reset(env, np.random.default_rng(seed))
        return params, np.stack([policy(obs, info) for _ in range(5)])

    params_a, actions_a = actions(7)
    params_b, actions_b = actions(7)
    params_c, actions_c = actions(8)
    env.close()
    assert params_a == params_b and params_a != params_c
    assert params_a["obs_offset_std"] == MEDIUM_OBS_OFFSET_STD["plate-slide"] and params_a["action_noise_std"] == 0.3
    np.testing.assert_array_equal(actions_a, actions_b)
    assert not np.array_equal(actions_a, actions_c)
    assert actions_a.dtype == np.float32 and np.abs(actions_a).max() <= 1.0
    assert not np.array_equal(actions_a[0], actions_a[1]), "action noise is drawn per step"
    assert isinstance(make_metaworld_policy("plate-slide", "random"), RandomPolicy)
    expert = MetaWorldScriptedPolicy("plate-slide")
    assert expert.reset(env, np.random.default_rng(0))["obs_offset"] == [0.0] * 17


def test_unknown_names_are_reported():
    with pytest.raises(ValueError, match="'button-pres'.*close matches: button-press-v3"):
        resolve_task("button-pres")
    with pytest.raises(ValueError, match="ALL_V3_ENVIRONMENTS"):
        make_metaworld_gym("no-such-task", seed=0)
    with pytest.raises(ValueError, match="'mediocre'.*expert"):
        make_metaworld_policy("button-press", "mediocre")
    with pytest.raises(ValueError, match="reach.*obs_offset_std"):
        make_metaworld_policy("reach", "medium")
    with pytest.raises(ValueError, match="'nowhere'.*corner2"):
        MetaWorldPixels("reach", seed=0, camera_name="nowhere")
    with pytest.raises(ValueError, match="exclude_tasks"):
        metaworld_source_scenes(tasks=["button-press"])


def _first_frame_change(make_env) -> float:
    """Mean absolute pixel difference between the first frames of seeds 0 and 1."""
    frames = []
    for seed in (0, 1):
        env = make_env(seed)
        frames.append(env.reset()[0]["pixels"].astype(int))
        env.close()
    return float(np.abs(frames[0] - frames[1]).mean())


def test_metaworld_source_scene_renders_tinted_frames():
    scenes = metaworld_source_scenes(image_size=48, kitchen=False)
    assert [s.name for s in metaworld_source_scenes(image_size=48)][0] == "franka-kitchen/play"
    names = [scene.name for scene in scenes]
    assert len(names) == 16 and not {name.split("/")[1] for name in names} & set(PAPER_TASKS)
    assert {name.split("/")[2] for name in names} == {"corner2", "corner3"}
    scene = next(s for s in scenes if s.name == "metaworld/reach/corner2")
    env, policy = scene.make_env(0), scene.make_policy()
    obs, info = env.reset()
    policy.reset(env, np.random.default_rng(0))
    for _ in range(3):
        obs, _, _, _, info = env.step(policy(obs, info))
        assert obs["pixels"].dtype == np.uint8 and obs["pixels"].shape == (3, 48, 48)
    env.close()
    assert _first_frame_change(scene.make_env) > 4, "the tint should change colours between seeds"
    untinted = _first_frame_change(
        lambda seed: MetaWorldPixels("reach", seed=seed, image_size=48, camera_name="corner2")
    )
    assert untinted < 1, "without a tint, seeds only move the small goal marker"


def test_franka_kitchen_scene_renders_and_tints():
    scene = franka_kitchen_scene(image_size=48, tint_strength=0.5)
    env, policy = scene.make_env(0), scene.make_policy()
    obs, info = env.reset()
    assert policy.reset(env, np.random.default_rng(0)) == {"decay": 0.9, "scale": 0.3}
    for _ in range(3):
        action = policy(obs, info)
        assert action.shape == (9,) and action.dtype == np.float32 and np.abs(action).max() <= 1.0
        obs, _, terminated, _, info = env.step(action)
        assert obs["pixels"].dtype == np.uint8 and obs["pixels"].shape == (3, 48, 48) and not terminated
    env.close()
    assert _first_frame_change(scene.make_env) > 4, "the tint should change colours between seeds"
