"""Franka Kitchen (gymnasium-robotics ``FrankaKitchen-v1``) as an action-free source-video scene.

A different robot (a white Franka Panda) in a toy-kitchen-like scene, the closest simulated stand-in for
BridgeData-V2's kitchens. :class:`FrankaKitchenPixels` follows the package's pixel convention (``Dict`` obs
with ``"pixels"`` uint8 ``(3, H, W)`` and ``"state"``), renders with
:func:`~veorl_torchrl.envs.rendering.fast_render` (its default 2560x1920 offscreen buffer with MSAA and
shadows renders about 1 frame/s under llvmpipe, the fast settings about 34) and can tint its materials per
episode. Its free camera already gives upright frames (checked by eye), so unlike Meta-World's ``corner``
views they are not flipped. :class:`SmoothRandomPolicy` is the "play" behaviour: AR(1) joint velocities.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import contextlib  # noqa: E402
import io  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import numpy as np  # noqa: E402

from veorl_torchrl.envs import rendering  # noqa: E402
from veorl_torchrl.envs.behavior import SourceScene  # noqa: E402

__all__ = ["FrankaKitchenPixels", "SmoothRandomPolicy", "franka_kitchen_scene"]

KITCHEN_MAX_EPISODE_STEPS = 280
"""``FrankaKitchen-v1``'s registered episode length."""


def _kitchen_env_class() -> type:
    # gymnasium_robotics prints a release notice about Adroit rewards to stderr when first imported.
    with contextlib.redirect_stderr(io.StringIO()):
        from gymnasium_robotics.envs.franka_kitchen import KitchenEnv
    return KitchenEnv


class FrankaKitchenPixels(gym.Env):
    """Franka Kitchen as a pixel env: ``Dict`` obs with ``"pixels"`` (uint8 ``(3, H, W)``) and ``"state"``.

    The action is the kitchen's 9-d joint-velocity command in ``[-1, 1]``. Episodes never terminate (the
    kitchen's task-completion termination is off) and are truncated after ``max_episode_steps``.

    Args:
        seed: Seed of the kitchen's RNG (robot / object noise) and of the tint RNG; ``reset(seed=k)`` reseeds.
        image_size: Side of the square frames.
        fast_render: Cheap rendering (offscreen buffer = image size, no MSAA, shadows or reflections).
        max_episode_steps: Episode length.
        tint_strength: In ``[0, 1]``; above 0, every reset recolours materials and geoms at random.
        flip: Flip frames vertically (not needed: the kitchen camera is upright).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 12}

    def __init__(
        self,
        *,
        seed: int,
        image_size: int = 64,
        fast_render: bool = True,
        max_episode_steps: int = KITCHEN_MAX_EPISODE_STEPS,
        tint_strength: float = 0.0,
        flip: bool = False,
    ) -> None:
        if not isinstance(image_size, (int, np.integer)) or isinstance(image_size, bool) or image_size <= 0:
            raise ValueError(f"image_size must be a positive integer (the side of square frames), got {image_size!r}")
        if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if not isinstance(max_episode_steps, (int, np.integer)) or max_episode_steps <= 0:
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        if not 0.0 <= tint_strength <= 1.0:
            raise ValueError(f"tint_strength must be in [0, 1] (0 = original colours), got {tint_strength!r}")
        self.image_size = int(image_size)
        self.max_episode_steps = int(max_episode_steps)
        self.tint_strength = float(tint_strength)
        self.flip = bool(flip)
        self.render_mode = "rgb_array"
        kitchen_cls = _kitchen_env_class()
        self._env = kitchen_cls(
            render_mode="rgb_array", width=self.image_size, height=self.image_size, terminate_on_tasks_completed=False
        )
        model = self._env.robot_env.model
        if fast_render:
            rendering.fast_render(model, self.image_size, self.image_size)
        self._tint = rendering.MaterialTint(model) if self.tint_strength > 0 else None
        self._pending_seed: int | None = int(seed)
        self._tint_rng = np.random.default_rng([int(seed), 1])
        dim = self._env.action_space.shape[0]
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)
        state_dim = self._env.observation_space["observation"].shape[0]
        self.observation_space = gym.spaces.Dict(
            {
                "pixels": gym.spaces.Box(0, 255, shape=(3, self.image_size, self.image_size), dtype=np.uint8),
                "state": gym.spaces.Box(-np.inf, np.inf, shape=(state_dim,), dtype=np.float32),
            }
        )
        self._steps = 0
        self._needs_reset = True
        self._frame: np.ndarray | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Start an episode (the first one, or one with ``seed``, reseeds the kitchen and the tint RNG)."""
        super().reset(seed=seed)
        if seed is not None:
            self._pending_seed = int(seed)
            self._tint_rng = np.random.default_rng([int(seed), 1])
        if self._tint is not None:
            self._tint.apply(self._tint_rng, self.tint_strength)
        obs, info = self._env.reset(seed=self._pending_seed)
        self._pending_seed = None
        self._steps = 0
        self._needs_reset = False
        return self._observation(obs), dict(info)

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Apply a joint-velocity action (clipped to ``[-1, 1]``) and render once."""
        if self._needs_reset:
            raise RuntimeError("FrankaKitchenPixels.step() called after the episode ended (or before reset()); reset()")
        action = np.clip(np.asarray(action, dtype=np.float64).reshape(-1), -1.0, 1.0)
        if action.shape != self.action_space.shape:
            raise ValueError(f"action must have shape {self.action_space.shape}, got {action.shape}")
        obs, reward, _, _, info = self._env.step(action)
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        self._needs_reset = truncated
        return self._observation(obs), float(reward), False, truncated, dict(info)

    def render(self) -> np.ndarray | None:
        """The last observed frame as ``(H, W, 3)`` uint8, without re-rendering."""
        return None if self._frame is None else self._frame.transpose(1, 2, 0).copy()

    def close(self) -> None:
        """Release the renderer and the simulator."""
        env = getattr(self, "_env", None)
        if env is not None:
            env.close()
            self._env = None

    def _observation(self, obs: dict[str, Any]) -> dict[str, np.ndarray]:
        frame = self._env.render()
        if self.flip:
            frame = frame[::-1]
        self._frame = np.ascontiguousarray(frame.transpose(2, 0, 1))
        return {"pixels": self._frame, "state": np.asarray(obs["observation"], dtype=np.float32)}


class SmoothRandomPolicy:
    """Smooth random "play" actions: ``a <- clip(decay * a + scale * eps, low, high)``, ``eps ~ N(0, I)``.

    Implements :class:`~veorl_torchrl.envs.behavior.BehaviorPolicy` for any ``Box`` action space; the
    action starts at 0 each episode and the noise comes from the collection RNG.

    Args:
        decay: AR(1) coefficient in ``[0, 1)``.
        scale: Std of the per-step innovation.
    """

    def __init__(self, *, decay: float = 0.9, scale: float = 0.3) -> None:
        if not 0.0 <= decay < 1.0:
            raise ValueError(f"SmoothRandomPolicy: decay must be in [0, 1), got {decay!r}")
        if not scale >= 0:
            raise ValueError(f"SmoothRandomPolicy: scale must be >= 0, got {scale!r}")
        self.decay = float(decay)
        self.scale = float(scale)
        self._space: gym.spaces.Box | None = None
        self._rng: np.random.Generator | None = None
        self._action: np.ndarray | None = None

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        """Start from a zero action; returns ``{"decay": ..., "scale": ...}``."""
        space = env.action_space
        if not isinstance(space, gym.spaces.Box):
            raise TypeError(f"SmoothRandomPolicy needs a Box action space, got {type(space).__name__}")
        self._space = space
        self._rng = rng
        self._action = np.zeros(space.shape, dtype=np.float64)
        return {"decay": self.decay, "scale": self.scale}

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        """The next AR(1) action as float32."""
        if self._space is None or self._rng is None or self._action is None:
            raise RuntimeError("SmoothRandomPolicy.reset(env, rng) must be called before the first action")
        step = self.decay * self._action + self.scale * self._rng.standard_normal(self._action.shape)
        self._action = np.clip(step, self._space.low, self._space.high)
        return self._action.astype(np.float32)


def franka_kitchen_scene(
    *,
    image_size: int = 64,
    tint_strength: float = 0.0,
    max_episode_steps: int = KITCHEN_MAX_EPISODE_STEPS,
    decay: float = 0.9,
    scale: float = 0.3,
) -> SourceScene:
    """The Franka Kitchen "play" source scene: :class:`FrankaKitchenPixels` driven by :class:`SmoothRandomPolicy`.

    Args:
        image_size: Side of the square frames.
        tint_strength: Per-episode random material tint in ``[0, 1]`` (0: original colours).
        max_episode_steps: Episode length.
        decay: AR(1) coefficient of the play policy.
        scale: Innovation std of the play policy.

    Returns:
        The :class:`~veorl_torchrl.envs.behavior.SourceScene`; ``make_env(seed)`` builds a fresh env and
        ``make_policy()`` a fresh policy.
    """

    def make_env(seed: int) -> gym.Env:
        return FrankaKitchenPixels(
            seed=seed, image_size=image_size, tint_strength=tint_strength, max_episode_steps=max_episode_steps
        )

    def make_policy() -> SmoothRandomPolicy:
        return SmoothRandomPolicy(decay=decay, scale=scale)

    info = {
        "env": "FrankaKitchen-v1",
        "camera": "free (default kitchen view)",
        "policy": f"AR(1) play: a <- clip({decay} a + {scale} eps, -1, 1)",
        "tint_strength": tint_strength,
        "image_size": image_size,
    }
    return SourceScene(name="franka-kitchen/play", make_env=make_env, make_policy=make_policy, info=info)
