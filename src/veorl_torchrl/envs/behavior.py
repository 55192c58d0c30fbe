"""The contract between scripted behaviour policies and dataset collection.

Collection runs at the gymnasium level (scripted experts read simulator state that a pixel agent never
sees), so a behaviour policy is a small stateful callable, not a TensorDictModule:

* ``reset(env, rng)`` is called right after ``env.reset()`` at every episode start. It may draw
  per-episode noise parameters from ``rng`` and returns them as a JSON-serialisable dict, which collection
  stores in the dataset's per-episode metadata.
* ``__call__(obs, info)`` returns the next action as a ``float32`` numpy array inside the env's action space
  (continuous) or an ``int`` (discrete), given the observation dict and info of the last step.

Pixel envs in this package share one observation convention at the gymnasium level: a ``Dict`` space whose
``"pixels"`` entry is ``uint8`` with shape ``(3, H, W)``, plus optional low-dimensional entries (for example
``"state"``) that scripted policies use and datasets do not store. ``info["success"]`` (``float`` 0/1, per
step) is present where the task defines success.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np

__all__ = ["RECIPES", "BehaviorPolicy", "RandomPolicy", "SourceScene", "run_episodes"]

RECIPES = ("expert", "medium", "random")
"""The behaviour recipes every benchmark offers: the scripted expert, a noisy ~40%-success version, uniform."""


@runtime_checkable
class BehaviorPolicy(Protocol):
    """A scripted behaviour policy used to collect offline datasets."""

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]: ...

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray | int: ...


class RandomPolicy:
    """Uniform random actions from the env's action space, drawn from the collection RNG."""

    def __init__(self) -> None:
        self._space: gym.Space | None = None
        self._rng: np.random.Generator | None = None

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        self._space = env.action_space
        self._rng = rng
        return {}

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray | int:
        if self._space is None or self._rng is None:
            raise RuntimeError("RandomPolicy.reset(env, rng) must be called before the first action")
        space = self._space
        if isinstance(space, gym.spaces.Discrete):
            return int(space.start + self._rng.integers(space.n))
        if isinstance(space, gym.spaces.Box):
            return self._rng.uniform(space.low, space.high).astype(np.float32)
        raise TypeError(f"RandomPolicy supports Box and Discrete action spaces, got {type(space).__name__}")


@dataclass(frozen=True)
class SourceScene:
    """One kind of out-of-domain, action-free source clip: an env, a policy that drives it, a look.

    The source-set builder rolls ``make_policy()`` in ``make_env(seed)`` and keeps only the pixels, after
    ``frame_transform`` (``uint8 (3, H, W) -> uint8 (3, H, W)``, for example a colour shift) when given.
    ``make_env`` must return a gymnasium env following this module's pixel convention.
    """

    name: str
    make_env: Callable[[int], gym.Env]
    make_policy: Callable[[], BehaviorPolicy]
    frame_transform: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None = None
    info: dict[str, Any] = field(default_factory=dict)


def run_episodes(env, policy: BehaviorPolicy, episodes: int, seed: int, *, progress: Any = None):
    """Roll ``policy`` for ``episodes`` episodes of a gymnasium ``env`` (closed afterwards) and return
    ``(success, returns)``, float arrays ``(episodes,)``; success is 1 where any step had ``info["success"]``.

    Episode ``i``'s policy RNG is ``np.random.default_rng([seed, i])``, so two calls with the same seed and an
    env seeded alike use the same noise draws. ``progress`` (a tqdm bar or None) advances once per episode.
    """
    success = np.zeros(episodes)
    returns = np.zeros(episodes)
    try:
        for episode in range(episodes):
            obs, info = env.reset()
            policy.reset(env, np.random.default_rng([seed, episode]))
            truncated = False
            while not truncated:
                obs, reward, _, truncated, info = env.step(policy(obs, info))
                returns[episode] += reward
                success[episode] = max(success[episode], info["success"])
            if progress is not None:
                progress.update(1)
    finally:
        env.close()
    return success, returns
