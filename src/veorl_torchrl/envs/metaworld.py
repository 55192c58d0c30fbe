"""Meta-World v3 pixel envs in the APV / DreamerV2 style: seeded random goals, ``corner`` camera, flipped frames.

The env is built on the raw ``metaworld.env_dict.ALL_V3_ENVIRONMENTS[task]`` class rather than the official
``Meta-World/MT1`` gymnasium route (which cycles through 50 fixed goals):

* a fresh object / goal pose at every reset, drawn from the env's own seeded RNG
  (``_freeze_rand_vec=False``, ``seeded_rand_vec=True``), so one seed gives one reproducible goal sequence;
* the goal-observable 39-d state (``_partially_observable=False``), which the scripted experts need;
* the ``corner`` camera and a vertical flip ``img[::-1]``: gymnasium's renderer returns the ``corner`` views
  upside down (the camera was tuned for mujoco-py, which returned the raw bottom-up buffer), and the flip
  gives exactly the upright, arm-on-the-left frames of mujoco-py-era datasets (APV, DreamerV2, VeoRL);
* fast rendering (:func:`~veorl_torchrl.envs.rendering.fast_render`): about 15x faster at 64x64.

Observations follow the package's pixel convention (see :mod:`veorl_torchrl.envs.behavior`): a ``Dict`` with
``"pixels"`` (``uint8``, ``(3, H, W)``) and ``"state"`` (``float32``, ``(39,)``). ``info["success"]`` is a
float 0/1 per step; episode success is "success at any step". Episodes are truncated at
``max_episode_steps`` (500) and never terminate. Rewards are Meta-World v3's shaped reward (0 to 10 per step),
which is not comparable with the paper's v2 / mujoco-py returns.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import difflib  # noqa: E402
import zlib  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
from metaworld.env_dict import ALL_V3_ENVIRONMENTS  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

from veorl_torchrl.envs import rendering  # noqa: E402
from veorl_torchrl.envs.torchrl_env import to_torchrl_env  # noqa: E402

__all__ = [
    "CAMERAS",
    "PAPER_TASKS",
    "MetaWorldPixels",
    "make_metaworld_env",
    "make_metaworld_gym",
    "make_raw_metaworld",
    "resolve_task",
]

PAPER_TASKS = ("button-press", "drawer-open", "handle-pull", "handle-press", "plate-slide", "coffee-push")
"""The six Meta-World tasks of the VeoRL paper (v3 names without the ``-v3`` suffix).

The paper's offline-to-online finetuning target, ``soccer`` (``metaworld/soccer``, unseen in the offline data), is
built the same way, camera and rendering included (:mod:`veorl_torchrl.envs.finetune_pairs`)."""

CAMERAS = ("topview", "corner", "corner2", "corner3", "corner4", "behindGripper", "gripperPOV")
"""The cameras every Meta-World v3 scene defines."""

STATE_DIM = 39
MAX_PATH_LENGTH = 500


def resolve_task(task: str) -> str:
    """Return the ``ALL_V3_ENVIRONMENTS`` key of a Meta-World task given with or without its ``-v3`` suffix.

    Args:
        task: A task name such as ``"button-press"`` or ``"button-press-v3"``.

    Returns:
        The v3 name, for example ``"button-press-v3"``.

    Raises:
        ValueError: If no v3 task has that name; the message lists close matches.
    """
    if not isinstance(task, str):
        raise ValueError(f"task must be a Meta-World task name (str), got {task!r}")
    name = task.strip()
    name = name if name.endswith("-v3") else f"{name}-v3"
    if name in ALL_V3_ENVIRONMENTS:
        return name
    close = difflib.get_close_matches(name, list(ALL_V3_ENVIRONMENTS), n=5, cutoff=0.5)
    hint = f"close matches: {', '.join(close)}" if close else "no close match"
    raise ValueError(
        f"unknown Meta-World task {task!r} ({hint}); list all {len(ALL_V3_ENVIRONMENTS)} tasks with "
        "`sorted(metaworld.env_dict.ALL_V3_ENVIRONMENTS)` (names may omit the '-v3' suffix)"
    )


def make_raw_metaworld(
    task: str,
    *,
    seed: int,
    render: bool = False,
    camera_name: str = "corner",
    image_size: int = 64,
    fast_render: bool = True,
) -> gym.Env:
    """Build the raw Meta-World v3 env with seeded random goals and the goal-observable 39-d state.

    This is the un-wrapped simulator (float64 state observations, its own 500-step limit, no pixels in the
    observation); :class:`MetaWorldPixels` wraps it. Use it directly for fast state-only rollouts.

    Args:
        task: Task name, with or without ``-v3``.
        seed: Seed of the goal / object-pose RNG (``env.seed(seed)``).
        render: Create it with ``render_mode="rgb_array"`` (``env.render()`` then returns ``(H, W, 3)`` uint8
            frames, upside down for the ``corner`` cameras).
        camera_name: Camera to render from, one of :data:`CAMERAS`.
        image_size: Side of the square frames.
        fast_render: Apply :func:`~veorl_torchrl.envs.rendering.fast_render` (only with ``render``).

    Returns:
        The configured ``SawyerXYZEnv``.

    Raises:
        ValueError: For an unknown task or camera, a bad seed or a bad image size.
    """
    name = resolve_task(task)
    _check_seed(seed)
    _check_image_size(image_size)
    kwargs: dict[str, Any] = {}
    if render:
        kwargs = {"render_mode": "rgb_array", "camera_name": camera_name, "width": image_size, "height": image_size}
    env = ALL_V3_ENVIRONMENTS[name](**kwargs)
    if render and mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name) < 0:
        cameras = [env.model.camera(i).name for i in range(env.model.ncam)]
        env.close()
        raise ValueError(f"camera_name {camera_name!r} is not a camera of {name}; choose one of {cameras}")
    env._partially_observable = False
    if "sawyer_observation_space" in env.__dict__:  # a cached_property: drop it so it is rebuilt with the goal
        del env.sawyer_observation_space
    env._freeze_rand_vec = False
    env.seeded_rand_vec = True
    env._set_task_called = True
    env.seed(int(seed))
    if render and fast_render:
        rendering.fast_render(env.model, image_size, image_size)
    return env


class MetaWorldPixels(gym.Env):
    """A Meta-World v3 task as a seeded, random-goal pixel env (``Dict`` obs with ``pixels`` and ``state``).

    Args:
        task: Task name, with or without ``-v3`` (see :data:`PAPER_TASKS`).
        seed: Seed of the goal sequence (and of the tint RNG). ``reset(seed=k)`` reseeds both.
        image_size: Side of the square frames.
        camera_name: Camera to render from, one of :data:`CAMERAS` (default ``"corner"``).
        flip: Flip frames vertically (``img[::-1]``), which makes the ``corner`` views upright as in
            mujoco-py-era datasets. ``False`` gives gymnasium's raw (upside-down) frames.
        fast_render: Turn off MSAA, shadows and reflections and shrink the offscreen buffer.
        max_episode_steps: Truncate episodes after this many steps (Meta-World's horizon is 500).
        tint_strength: In ``[0, 1]``; above 0, every reset recolours materials and geoms at random
            (:class:`~veorl_torchrl.envs.rendering.MaterialTint`), for appearance-shifted source videos.
        render_pixels: ``False`` gives a state-only env (no renderer, no ``"pixels"`` entry) with the same
            dynamics and goal sequence, for fast calibration rollouts and tests.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 80}

    def __init__(
        self,
        task: str,
        *,
        seed: int,
        image_size: int = 64,
        camera_name: str = "corner",
        flip: bool = True,
        fast_render: bool = True,
        max_episode_steps: int = MAX_PATH_LENGTH,
        tint_strength: float = 0.0,
        render_pixels: bool = True,
    ) -> None:
        if not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps <= 0:
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        if not 0.0 <= tint_strength <= 1.0:
            raise ValueError(f"tint_strength must be in [0, 1] (0 = original colours), got {tint_strength!r}")
        _check_image_size(image_size)
        self.task = resolve_task(task)
        self.image_size = int(image_size)
        self.camera_name = camera_name
        self.flip = bool(flip)
        self.max_episode_steps = int(max_episode_steps)
        self.tint_strength = float(tint_strength)
        self.render_pixels = bool(render_pixels)
        self.render_mode = "rgb_array" if render_pixels else None
        self._env = make_raw_metaworld(
            self.task,
            seed=seed,
            render=self.render_pixels,
            camera_name=camera_name,
            image_size=self.image_size,
            fast_render=fast_render,
        )
        self._env.max_path_length = self.max_episode_steps
        self._tint = rendering.MaterialTint(self._env.model) if self.tint_strength > 0 and self.render_pixels else None
        self._tint_rng = self._make_tint_rng(int(seed))
        self.seed_value = int(seed)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        spaces: dict[str, gym.Space] = {}
        if self.render_pixels:
            size = self.image_size
            spaces["pixels"] = gym.spaces.Box(0, 255, shape=(3, size, size), dtype=np.uint8)
        spaces["state"] = gym.spaces.Box(-np.inf, np.inf, shape=(STATE_DIM,), dtype=np.float32)
        self.observation_space = gym.spaces.Dict(spaces)
        self._steps = 0
        self._needs_reset = True
        self._frame: np.ndarray | None = None

    def _make_tint_rng(self, seed: int) -> np.random.Generator:
        # keyed by task and camera too, so scenes sharing a seed do not share a colour scheme
        return np.random.default_rng([seed, 1, zlib.crc32(f"{self.task}/{self.camera_name}".encode())])

    @property
    def unwrapped_metaworld(self) -> gym.Env:
        """The raw ``SawyerXYZEnv`` inside (simulator state, model, goal)."""
        return self._env

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode with a new random goal; ``seed`` (optional) reseeds the goal and tint RNGs."""
        super().reset(seed=seed)
        if seed is not None:
            _check_seed(seed)
            self._env.seed(int(seed))
            self._tint_rng = self._make_tint_rng(int(seed))
            self.seed_value = int(seed)
        if self._tint is not None:
            self._tint.apply(self._tint_rng, self.tint_strength)
        state, info = self._env.reset()
        self._steps = 0
        self._needs_reset = False
        return self._observation(state), dict(info)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply a 4-d action (xyz end-effector delta + gripper, clipped to ``[-1, 1]``) and render once."""
        if self._needs_reset:
            raise RuntimeError(
                f"MetaWorldPixels({self.task}).step() called after the episode ended (or before reset()); "
                "call reset() first"
            )
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (4,):
            raise ValueError(f"action must have 4 entries (dx, dy, dz, gripper), got shape {action.shape}")
        state, reward, _, _, info = self._env.step(np.clip(action, -1.0, 1.0))
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        self._needs_reset = truncated
        info = dict(info)
        info["success"] = float(info.get("success", 0.0))
        return self._observation(state), float(reward), False, truncated, info

    def render(self) -> np.ndarray | None:
        """The last observed frame as ``(H, W, 3)`` uint8 (already flipped if ``flip``), without re-rendering."""
        if self._frame is None:
            return None
        return self._frame.transpose(1, 2, 0).copy()

    def close(self) -> None:
        """Release the renderer (OpenGL context) and the simulator."""
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
            self._env = None

    def _observation(self, state: np.ndarray) -> dict[str, np.ndarray]:
        obs = {"state": np.asarray(state, dtype=np.float32)}
        if self.render_pixels:
            frame = self._env.render()
            if self.flip:
                frame = frame[::-1]
            self._frame = np.ascontiguousarray(frame.transpose(2, 0, 1))
            obs = {"pixels": self._frame, **obs}
        return obs


def make_metaworld_gym(
    task: str,
    *,
    seed: int,
    image_size: int = 64,
    camera: str = "corner",
    flip: bool = True,
    fast_render: bool = True,
    max_episode_steps: int = MAX_PATH_LENGTH,
) -> gym.Env:
    """Build a Meta-World v3 pixel env (:class:`MetaWorldPixels`) with the recommended defaults.

    Args:
        task: Task name, with or without ``-v3``.
        seed: Seed of the goal sequence.
        image_size: Side of the square frames.
        camera: Camera name (default ``"corner"``, as in APV / DreamerV2 / VeoRL).
        flip: Vertical flip to the upright mujoco-py-era view.
        fast_render: Cheap rendering (no MSAA, shadows or reflections).
        max_episode_steps: Episode length (truncation).

    Returns:
        The gymnasium env.
    """
    return MetaWorldPixels(
        task,
        seed=seed,
        image_size=image_size,
        camera_name=camera,
        flip=flip,
        fast_render=fast_render,
        max_episode_steps=max_episode_steps,
    )


def make_metaworld_env(
    task: str,
    *,
    seed: int,
    image_size: int = 64,
    camera: str = "corner",
    flip: bool = True,
    fast_render: bool = True,
    max_episode_steps: int = MAX_PATH_LENGTH,
    device: str | torch.device = "cpu",
) -> EnvBase:
    """Build a Meta-World v3 pixel env as a TorchRL env.

    Its tensordicts hold ``"pixels"`` (uint8 ``[3, H, W]``), ``"observation"`` (the float32 39-d state, which
    agents should ignore) and ``"success"`` (float32 ``[1]``, per step); the action is float32 ``[4]`` in
    ``[-1, 1]``. Arguments are those of :func:`make_metaworld_gym`, plus the TorchRL ``device``.
    """
    env = make_metaworld_gym(
        task,
        seed=seed,
        image_size=image_size,
        camera=camera,
        flip=flip,
        fast_render=fast_render,
        max_episode_steps=max_episode_steps,
    )
    return to_torchrl_env(env, info_keys=("success",), device=device)


def _check_seed(seed: Any) -> None:
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")


def _check_image_size(image_size: Any) -> None:
    if not isinstance(image_size, (int, np.integer)) or isinstance(image_size, bool) or image_size <= 0:
        raise ValueError(f"image_size must be a positive integer (the side of square frames), got {image_size!r}")
