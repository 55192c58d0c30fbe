"""Scripted ``synthetic/reach`` behaviour policies: expert, "medium" (perception-noise expert) and random.

The expert reads the object's position and the goal from the simulator (:attr:`SyntheticReach.position`,
:attr:`SyntheticReach.goal`; a pixel agent never sees them) and heads straight for the goal: the action is the
remaining displacement in steps, ``d = (goal - p) / (speed * image_size)``, scaled down to ``max |d_i| = 1``
when it is farther than one step, plus Gaussian noise (:data:`EXPERT_ACTION_NOISE_STD`, 0.1: "a little").

The medium recipe follows the project's meaning (see :mod:`veorl_torchrl.envs.metaworld_policies`): mostly
purposeful behaviour that often fails, like a half-trained agent. Each episode draws one constant offset
``delta ~ N(0, (sigma * image_size)^2)`` on where the expert believes the goal is, and every action gets
N(0, 0.3^2) noise: ``a = clip(expert(goal + delta) + noise, -1, 1)``. Misses are systematic (the object settles
beside the goal). ``sigma`` (:data:`MEDIUM_GOAL_OFFSET_STD`) is set so that about 40% of episodes succeed.

Measured episode success rates with the env defaults (64x64, 50 steps, success radius 0.05), with
:func:`evaluate_policy`: expert 1.00 / 1.00, medium 0.42 / 0.43, random 0.04 / 0.03 (50 episodes with seed 100 /
200 episodes with seed 1). ``sigma`` was picked on other seeds (0.39 to 0.42 over 300 episodes each of seeds 1, 5,
100; 0.40 over 600 of seed 3); the rate flattens out slowly with ``sigma`` because the action noise lets some
offset episodes stumble onto the goal (0.45 at 0.10, 0.34 at 0.13, 0.25 at 0.20).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from veorl_torchrl.envs.behavior import RECIPES, BehaviorPolicy, RandomPolicy, run_episodes
from veorl_torchrl.envs.synthetic import SyntheticReach, make_synthetic_gym, resolve_task

__all__ = [
    "EXPERT_ACTION_NOISE_STD",
    "MEDIUM_ACTION_NOISE_STD",
    "MEDIUM_GOAL_OFFSET_STD",
    "RECIPES",
    "SyntheticReachPolicy",
    "evaluate_policy",
    "make_synthetic_policy",
]

EXPERT_ACTION_NOISE_STD = 0.1
"""Per-step Gaussian action noise of the expert recipe."""

MEDIUM_ACTION_NOISE_STD = 0.3
"""Per-step Gaussian action noise of the medium recipe (as Meta-World's medium recipe)."""

MEDIUM_GOAL_OFFSET_STD = 0.115
"""Std of the medium recipe's per-episode goal offset, as a fraction of the image size (success about 0.4)."""


def _synthetic_env(env: gym.Env, who: str) -> SyntheticReach:
    inner = env.unwrapped
    if not isinstance(inner, SyntheticReach):
        raise TypeError(f"{who} needs a SyntheticReach env (env='synthetic/reach'), got {type(inner).__name__}")
    return inner


class SyntheticReachPolicy:
    """The goal-seeking expert with a per-episode goal offset and per-step action noise.

    Implements :class:`~veorl_torchrl.envs.behavior.BehaviorPolicy`; reads the position and the goal from the
    env given to :meth:`reset` (through wrappers, via ``env.unwrapped``).

    Args:
        goal_offset_std: Std of the per-episode offset on the believed goal, as a fraction of the image size.
        action_noise_std: Std of the per-step Gaussian action noise.
    """

    def __init__(self, *, goal_offset_std: float = 0.0, action_noise_std: float = EXPERT_ACTION_NOISE_STD) -> None:
        for name, value in (("goal_offset_std", goal_offset_std), ("action_noise_std", action_noise_std)):
            if not np.isfinite(value) or value < 0:
                raise ValueError(f"SyntheticReachPolicy: {name} must be a finite value >= 0, got {value!r}")
        self.goal_offset_std = float(goal_offset_std)
        self.action_noise_std = float(action_noise_std)
        self._env: SyntheticReach | None = None
        self._rng: np.random.Generator | None = None
        self._offset = np.zeros(2)

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        """Remember the env, draw this episode's goal offset from ``rng`` (kept for the action noise too).

        Returns:
            JSON-serialisable per-episode parameters: both stds and the drawn offset (in pixels).
        """
        self._env = _synthetic_env(env, "SyntheticReachPolicy")
        self._rng = rng
        scale = self.goal_offset_std * self._env.image_size
        self._offset = rng.normal(0.0, scale, size=2) if scale > 0 else np.zeros(2)
        return {
            "goal_offset_std": self.goal_offset_std,
            "action_noise_std": self.action_noise_std,
            "goal_offset": [float(x) for x in self._offset],
        }

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        """Return ``clip(toward(goal + offset) + noise, -1, 1)`` as float32, from the env's state."""
        if self._env is None or self._rng is None:
            raise RuntimeError("SyntheticReachPolicy.reset(env, rng) must be called before the first action")
        env = self._env
        steps = (env.goal.astype(np.float64) + self._offset - env.position) / env.step_pixels
        action = steps / max(1.0, float(np.abs(steps).max()))
        if self.action_noise_std > 0:
            action = action + self._rng.normal(0.0, self.action_noise_std, size=2)
        return np.clip(action, -1.0, 1.0).astype(np.float32)


def make_synthetic_policy(
    task: str,
    recipe: str,
    *,
    goal_offset_std: float | None = None,
    action_noise_std: float | None = None,
) -> BehaviorPolicy:
    """Build a behaviour policy for a synthetic task from a recipe name.

    Args:
        task: ``"reach"``.
        recipe: ``"expert"`` (action noise 0.1), ``"medium"`` (goal offset std :data:`MEDIUM_GOAL_OFFSET_STD`,
            action noise 0.3) or ``"random"`` (uniform actions).
        goal_offset_std: Override the recipe's goal offset std (expert and medium).
        action_noise_std: Override the recipe's action noise std (expert and medium).

    Returns:
        The policy.

    Raises:
        ValueError: For an unknown recipe or task.
    """
    if recipe not in RECIPES:
        raise ValueError(f"unknown synthetic behaviour recipe {recipe!r}; choose one of {list(RECIPES)}")
    resolve_task(task)
    if recipe == "random":
        return RandomPolicy()
    offset, noise = (
        (0.0, EXPERT_ACTION_NOISE_STD) if recipe == "expert" else (MEDIUM_GOAL_OFFSET_STD, MEDIUM_ACTION_NOISE_STD)
    )
    return SyntheticReachPolicy(
        goal_offset_std=offset if goal_offset_std is None else goal_offset_std,
        action_noise_std=noise if action_noise_std is None else action_noise_std,
    )


def evaluate_policy(
    policy: BehaviorPolicy, *, episodes: int, seed: int, **env_kwargs: Any
) -> tuple[np.ndarray, np.ndarray]:
    """Roll ``policy`` in ``synthetic/reach`` and return per-episode success and return.

    The env is seeded with ``seed`` (its goal sequence follows from it) and episode ``i``'s policy RNG is
    ``np.random.default_rng([seed, i])``, so two calls with the same seed use the same goals and noise draws.

    Args:
        policy: The behaviour policy.
        episodes: Number of episodes.
        seed: Seed of the env and of the per-episode policy RNGs.
        env_kwargs: Arguments of :func:`~veorl_torchrl.envs.synthetic.make_synthetic_gym` (``image_size``,
            ``max_episode_steps``, ``success_radius``, ...).

    Returns:
        ``(success, returns)``: float arrays of shape ``(episodes,)``; success is 1 where any step succeeded.
    """
    return run_episodes(make_synthetic_gym("reach", seed=seed, **env_kwargs), policy, episodes, seed)
