"""``synthetic/reach``: the procedural video world of :mod:`veorl_torchrl.testing.synthetic` as a pixel env.

A cheap benchmark where source videos can show their worth without a simulator: an object moves by 2-D
velocity actions toward a goal marker drawn in the frame. Dynamics, reward and look are those of
:mod:`veorl_torchrl.testing.synthetic` (its styles; its ``rollout`` step and ``render_frames`` pixels, redone one
frame at a time in numpy by :mod:`veorl_torchrl.envs.synthetic_frames` and checked equal to them by the tests):

* ``p_t = clip(p_{t-1} + speed * image_size * a_t)`` to ``[h, image_size - h]`` (``h`` the object's half extent),
  ``a_t = (dx, dy)`` in ``[-1, 1]^2``, x along the columns, y along the rows (downward);
* reward on arriving at ``p_t``: ``-||p_t - goal|| / image_size`` (0 at the goal, about -1 at worst) in
  ``synthetic/reach``; in ``synthetic/reach-sparse`` 1.0 at a success step and 0 elsewhere (a reward that random
  data rarely shows, where videos of competent behaviour have something to add);
* ``info["success"]`` is 1.0 at a step where ``||p_t - goal|| / image_size < success_radius`` (default
  :data:`SUCCESS_RADIUS`, 0.05: within 3.2 pixels at 64x64); episode success is "success at any step".

At every reset the goal and the start are drawn uniformly in ``[h, image_size - h]^2`` from the env's seeded RNG,
the start at least ``min_start_distance * image_size`` from the goal (default 0.25), so no episode starts solved.
Episodes are truncated after ``max_episode_steps`` (default :data:`MAX_EPISODE_STEPS`, 50) and never terminate.
With these defaults the goal-seeking expert succeeds in every episode (it needs at most about 12 steps) and
uniform random actions in about 4% (:mod:`veorl_torchrl.envs.synthetic_policies` has the measured rates).

Two looks (``style``): ``"target"`` (:data:`~veorl_torchrl.testing.synthetic.TARGET_STYLE`, an orange square on
navy, green goal) and ``"source"`` (:data:`~veorl_torchrl.testing.synthetic.SOURCE_STYLE`, a larger yellow disc
on khaki, magenta goal), or any :class:`~veorl_torchrl.testing.synthetic.WorldStyle`; the source look renders
the shifted domain of :mod:`veorl_torchrl.envs.synthetic_source`.

Observations follow the package's pixel convention (see :mod:`veorl_torchrl.envs.behavior`): a ``Dict`` with
``"pixels"`` only (``uint8``, ``(3, H, W)``). The object's position and the goal are simulator state for scripted
policies (:attr:`SyntheticReach.position`, :attr:`SyntheticReach.goal`), never part of the observation.
Rendering is a small numpy composite (no MuJoCo, no OpenGL, no torch threads): thousands of frames per second.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import EnvBase

from veorl_torchrl.envs.synthetic_frames import base_frame, draw_object, move
from veorl_torchrl.envs.torchrl_env import to_torchrl_env
from veorl_torchrl.testing.synthetic import SOURCE_STYLE, TARGET_STYLE, WorldStyle

__all__ = [
    "MAX_EPISODE_STEPS",
    "MIN_START_DISTANCE",
    "STYLES",
    "SUCCESS_RADIUS",
    "TASKS",
    "SyntheticReach",
    "make_synthetic_env",
    "make_synthetic_gym",
    "resolve_style",
]

TASKS = ("reach", "reach-sparse")
"""The tasks of the ``synthetic`` benchmark: ``reach`` (dense distance reward), ``reach-sparse`` (1 on success)."""

STYLES: dict[str, WorldStyle] = {"target": TARGET_STYLE, "source": SOURCE_STYLE}
"""The named looks: the target domain and the shifted source domain of :mod:`veorl_torchrl.testing.synthetic`."""

MAX_EPISODE_STEPS = 50
"""Default episode length (truncation): the expert needs at most about 12 steps, random actions rarely get there."""

SUCCESS_RADIUS = 0.05
"""Default success distance as a fraction of the image size (``-reward < SUCCESS_RADIUS``)."""

MIN_START_DISTANCE = 0.25
"""Default smallest start-to-goal distance at reset, as a fraction of the image size."""


def resolve_style(style: str | WorldStyle) -> WorldStyle:
    """The :class:`~veorl_torchrl.testing.synthetic.WorldStyle` of a look name (``"target"``, ``"source"``) or style.

    Raises:
        ValueError: For another name or type; the message lists the names.
    """
    if isinstance(style, WorldStyle):
        return style
    if isinstance(style, str) and style in STYLES:
        return STYLES[style]
    raise ValueError(
        f"style={style!r} is not a look of the synthetic world; use one of {sorted(STYLES)} or pass a "
        "veorl_torchrl.testing.synthetic.WorldStyle"
    )


def resolve_task(task: str) -> str:
    """Check a ``synthetic`` task name (``"reach"``, ``"reach-sparse"``) and return it.

    Raises:
        ValueError: For an unknown task; the message lists the tasks.
    """
    if task not in TASKS:
        raise ValueError(f"unknown synthetic task {task!r}; choose one of {list(TASKS)} (env='synthetic/reach')")
    return task


class SyntheticReach(gym.Env):
    """Reach the goal marker: the synthetic video world as a seeded gymnasium pixel env.

    Args:
        seed: Seed of the start / goal RNG; ``reset(seed=k)`` reseeds it.
        image_size: Side of the square frames (>= 8).
        style: The look, ``"target"``, ``"source"`` or a :class:`~veorl_torchrl.testing.synthetic.WorldStyle`
            (its ``speed`` and ``object_size`` set the dynamics' step and bounds).
        max_episode_steps: Truncate episodes after this many steps.
        success_radius: Success distance as a fraction of ``image_size``, in ``(0, 1)``.
        min_start_distance: Smallest start-to-goal distance at reset as a fraction of ``image_size``, ``>= 0``.
        sparse: reward 1.0 at success steps and 0 elsewhere (``synthetic/reach-sparse``) instead of minus the
            distance.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}
    hidden_position_name = "object centre (x, y) in pixels"
    """What :meth:`hidden_position` returns, for the hidden side files (source and target sets)."""

    def __init__(
        self,
        *,
        seed: int,
        image_size: int = 64,
        style: str | WorldStyle = "target",
        max_episode_steps: int = MAX_EPISODE_STEPS,
        success_radius: float = SUCCESS_RADIUS,
        min_start_distance: float = MIN_START_DISTANCE,
        sparse: bool = False,
    ) -> None:
        _check_seed(seed)
        if isinstance(image_size, bool) or not isinstance(image_size, (int, np.integer)) or image_size < 8:
            raise ValueError(f"image_size must be an integer >= 8 (the side of square frames), got {image_size!r}")
        if isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, (int, np.integer)):
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        if max_episode_steps < 1:
            raise ValueError(f"max_episode_steps must be a positive integer, got {max_episode_steps!r}")
        if not 0.0 < float(success_radius) < 1.0:
            raise ValueError(
                f"success_radius={success_radius!r} must be in (0, 1): a distance as a fraction of the image size"
            )
        self.style = resolve_style(style)
        self.image_size = int(image_size)
        self.max_episode_steps = int(max_episode_steps)
        self.success_radius = float(success_radius)
        self.min_start_distance = float(min_start_distance)
        self.sparse = bool(sparse)
        half = self.style.half_extent(self.image_size)
        self._low, self._high = half, self.image_size - half
        # from any goal, some start is at least half the diagonal of the allowed square away
        half_diagonal = 0.5 * (self._high - self._low) * np.sqrt(2.0) / self.image_size
        if not 0.0 <= self.min_start_distance < half_diagonal:
            raise ValueError(
                f"min_start_distance={min_start_distance!r} must be in [0, {half_diagonal:.3f}) for this style and "
                f"image size (half the diagonal of the square the object moves in); lower it"
            )
        self.render_mode = "rgb_array"
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        size = self.image_size
        self.observation_space = gym.spaces.Dict({"pixels": gym.spaces.Box(0, 255, (3, size, size), np.uint8)})
        self.seed_value = int(seed)
        self._rng = np.random.default_rng(int(seed))
        self._position = np.zeros(2, dtype=np.float32)
        self._goal = np.zeros(2, dtype=np.float32)
        self._steps = 0
        self._needs_reset = True
        self._frame: np.ndarray | None = None
        self._base: np.ndarray | None = None

    @property
    def position(self) -> np.ndarray:
        """The object's centre ``(x, y)`` in pixels (float32 copy): simulator state, not an observation."""
        return self._position.copy()

    @property
    def goal(self) -> np.ndarray:
        """The goal marker's centre ``(x, y)`` in pixels (float32 copy): simulator state, not an observation."""
        return self._goal.copy()

    @property
    def step_pixels(self) -> float:
        """Displacement per step along one axis at ``|a| = 1``, in pixels (``speed * image_size``)."""
        return float(self.style.speed * self.image_size)

    def hidden_position(self) -> np.ndarray:
        """The object's centre ``(x, y)`` in pixels, for the hidden side files of datasets (diagnosis only)."""
        return self.position

    def distance(self) -> float:
        """``||p_t - goal|| / image_size``: minus the reward, compared with ``success_radius`` for success."""
        return float(np.linalg.norm(self._position.astype(np.float64) - self._goal) / self.image_size)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Draw a new goal and start (``seed``, optional, reseeds the RNG first) and render the first frame."""
        super().reset(seed=seed)
        if seed is not None:
            _check_seed(seed)
            self._rng = np.random.default_rng(int(seed))
            self.seed_value = int(seed)
        low, high = self._low, self._high
        self._goal = self._rng.uniform(low, high, size=2).astype(np.float32)
        for _ in range(1000):
            start = self._rng.uniform(low, high, size=2).astype(np.float32)
            if np.linalg.norm(start.astype(np.float64) - self._goal) >= self.min_start_distance * self.image_size:
                break
        self._position = start
        self._base = base_frame(self._goal, image_size=self.image_size, style=self.style)
        self._steps = 0
        self._needs_reset = False
        return self._observation(), {"success": 0.0}

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Move by ``speed * image_size * clip(action, -1, 1)`` (kept inside the frame) and render once."""
        if self._needs_reset:
            raise RuntimeError(
                "SyntheticReach.step() called after the episode ended (or before reset()); call reset() first"
            )
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (2,):
            raise ValueError(f"action must have 2 entries (dx, dy) in [-1, 1], got shape {action.shape}")
        if not np.isfinite(action).all():
            raise ValueError(f"action must be finite, got {action.tolist()}")
        action = np.clip(action, -1.0, 1.0)
        self._position = move(self._position, action, image_size=self.image_size, style=self.style)
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        self._needs_reset = truncated
        distance = self.distance()
        success = float(distance < self.success_radius)
        info = {"success": success, "distance": distance}
        return self._observation(), success if self.sparse else -distance, False, truncated, info

    def render(self) -> np.ndarray | None:
        """The last observed frame as ``(H, W, 3)`` uint8, without re-rendering."""
        return None if self._frame is None else self._frame.transpose(1, 2, 0).copy()

    def _observation(self) -> dict[str, np.ndarray]:
        self._frame = draw_object(self._base, self._position, style=self.style)
        return {"pixels": self._frame}


def make_synthetic_gym(
    task: str,
    *,
    seed: int,
    image_size: int = 64,
    style: str = "target",
    max_episode_steps: int = MAX_EPISODE_STEPS,
    success_radius: float = SUCCESS_RADIUS,
    min_start_distance: float = MIN_START_DISTANCE,
) -> gym.Env:
    """Build a ``synthetic/<task>`` pixel env (:class:`SyntheticReach`).

    Args:
        task: ``"reach"`` or ``"reach-sparse"``.
        seed: Seed of the start / goal sequence.
        image_size: Side of the square frames.
        style: ``"target"`` (the target look) or ``"source"`` (the shifted source look).
        max_episode_steps: Episode length (truncation).
        success_radius: Success distance as a fraction of the image size.
        min_start_distance: Smallest start-to-goal distance at reset as a fraction of the image size.

    Returns:
        The gymnasium env.
    """
    return SyntheticReach(
        seed=seed,
        image_size=image_size,
        style=style,
        max_episode_steps=max_episode_steps,
        success_radius=success_radius,
        min_start_distance=min_start_distance,
        sparse=resolve_task(task) == "reach-sparse",
    )


def make_synthetic_env(
    task: str,
    *,
    seed: int,
    image_size: int = 64,
    style: str = "target",
    max_episode_steps: int = MAX_EPISODE_STEPS,
    success_radius: float = SUCCESS_RADIUS,
    min_start_distance: float = MIN_START_DISTANCE,
    device: str | torch.device = "cpu",
) -> EnvBase:
    """Build a ``synthetic/<task>`` pixel env as a TorchRL env.

    Its tensordicts hold ``"pixels"`` (uint8 ``[3, H, W]``) and ``"success"`` (float32 ``[1]``, per step); the
    action is float32 ``[2]`` in ``[-1, 1]``. Arguments are those of :func:`make_synthetic_gym`, plus the TorchRL
    ``device``.
    """
    env = make_synthetic_gym(
        task,
        seed=seed,
        image_size=image_size,
        style=style,
        max_episode_steps=max_episode_steps,
        success_radius=success_radius,
        min_start_distance=min_start_distance,
    )
    return to_torchrl_env(env, info_keys=("success",), device=device)


def _check_seed(seed: Any) -> None:
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
