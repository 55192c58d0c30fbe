"""Scripted drivers for the highway-env CARLA stand-in: an IDM/MOBIL shadow expert, its noisy medium, random.

``HighwayShadowExpert`` keeps a ``highway_env.vehicle.behavior.IDMVehicle`` "shadow" of the ego. Every step it
copies the ego's pose and speed into the shadow, swaps the shadow into ``road.vehicles`` in place of the ego
(otherwise the neighbour queries would see the ego as a car 0 m ahead of itself), lets it decide (IDM for the
acceleration, MOBIL for lane changes, highway-env's lane-keeping controller for the steering), swaps the ego
back and returns the shadow's acceleration and steering normalised to the ``ContinuousAction`` range. The
shadow is never stepped: it only decides, the ego executes.

Recipes (``make_highway_policy``):

* ``expert``: the shadow expert alone.
* ``medium``: the expert + ``N(0, 0.3^2)`` noise on the normalised acceleration + ``N(0, sigma_s^2)`` on the
  normalised steering with ``sigma_s ~ U(0.05, 0.2)`` drawn per episode + "careless lane changes": at each step,
  with probability ``p``, the shadow's target lane is forced to a random adjacent lane, skipping MOBIL's safety
  check, with ``p = MEDIUM_CARELESS_PROB``. Calibrated on the default 1000-step episodes: the medium return is
  54 % of the expert's (2260 +- 1575 against 4221 +- 31; half the medium episodes end in a crash and 15 % off the
  road, after 551 steps on average; see ``MEDIUM_CALIBRATION``). The ratio depends on the episode length: a
  crash ends the episode, so shorter episodes lose less of the expert's return to the same per-step risk
  (76 % on 300-step episodes).
* ``random``: uniform actions (``RandomPolicy``). These episodes leave the road within a few steps.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from highway_env.vehicle.behavior import IDMVehicle

from veorl_torchrl.envs.behavior import RECIPES, BehaviorPolicy, RandomPolicy

__all__ = [
    "EXPERT_TARGET_SPEED",
    "HIGHWAY_RECIPES",
    "MEDIUM_CALIBRATION",
    "MEDIUM_CARELESS_PROB",
    "HighwayShadowExpert",
    "make_highway_policy",
]

EXPERT_TARGET_SPEED = 25.0
"""Cruise speed of the shadow expert (m/s); the road's speed limit is 30."""
MEDIUM_CARELESS_PROB = 0.02
"""Per-step probability of a careless lane change in the ``medium`` recipe."""
HIGHWAY_RECIPES = RECIPES
MEDIUM_CALIBRATION: dict[str, Any] = {
    "env": "make_highway_gym defaults: highway-v0, action_repeat=4, 30 vehicles, 4 lanes, 1000 steps",
    "expert": {"return_mean": 4220.8, "return_std": 31.0, "crash_rate": 0.0, "length": 1000.0, "episodes": 5},
    "medium": {
        "return_mean": 2260.4,
        "return_std": 1575.4,
        "crash_rate": 0.50,
        "offroad_rate": 0.15,
        "length": 551.3,
        "episodes": 20,
    },
    "medium_over_expert": 0.54,
    "seeds": "reset(seed=1000 + episode); policy rng numpy.random.default_rng(0) shared over the episodes",
    "300_step_episodes": {"expert_return": 1284.8, "medium_return": 975.2, "medium_over_expert": 0.76},
}
"""Measured returns of the recipes (mean and std over episodes; see the module docstring)."""


def _find_attr(env: gym.Env, name: str, default: Any) -> Any:
    """An attribute of the outermost wrapper in ``env``'s chain that has it, else ``default``."""
    while env is not None:
        if name in vars(env) or hasattr(type(env), name):
            return getattr(env, name)
        env = getattr(env, "env", None)
    return default


class HighwayShadowExpert:
    """IDM/MOBIL shadow-vehicle driver with optional noise and careless lane changes (see the module docstring).

    Args:
        target_speed: Cruise speed of the shadow (m/s).
        accel_noise: Std of the Gaussian noise on the normalised acceleration.
        steer_noise_range: ``(low, high)`` of the per-episode uniform draw of the steering-noise std.
        careless_prob: Per-step probability of a careless lane change (forced target lane, no safety check).
    """

    def __init__(
        self,
        *,
        target_speed: float = EXPERT_TARGET_SPEED,
        accel_noise: float = 0.0,
        steer_noise_range: tuple[float, float] = (0.0, 0.0),
        careless_prob: float = 0.0,
    ) -> None:
        if accel_noise < 0 or min(steer_noise_range) < 0 or steer_noise_range[0] > steer_noise_range[1]:
            raise ValueError(
                f"noise stds must be >= 0 with low <= high, got accel_noise={accel_noise!r}, "
                f"steer_noise_range={steer_noise_range!r}"
            )
        if not 0.0 <= careless_prob <= 1.0:
            raise ValueError(f"careless_prob must be in [0, 1], got {careless_prob!r}")
        self.target_speed = float(target_speed)
        self.accel_noise = float(accel_noise)
        self.steer_noise_range = (float(steer_noise_range[0]), float(steer_noise_range[1]))
        self.careless_prob = float(careless_prob)
        self._highway: Any = None
        self._shadow: IDMVehicle | None = None
        self._rng: np.random.Generator | None = None
        self._steer_noise = 0.0
        self._flip = False
        self._dt = 0.2

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        highway = env.unwrapped
        if not hasattr(highway, "road") or not hasattr(highway, "action_type"):
            raise TypeError(f"HighwayShadowExpert needs a highway-env env, got {type(highway).__name__}")
        self._highway = highway
        self._rng = rng
        self._flip = _find_attr(env, "action_order", "accel_steer") == "steer_accel"
        self._dt = 1.0 / float(highway.config["policy_frequency"])
        ego = highway.vehicle
        self._shadow = IDMVehicle(
            highway.road,
            np.array(ego.position, dtype=float),
            heading=float(ego.heading),
            speed=float(ego.speed),
            target_lane_index=ego.lane_index,
            target_speed=self.target_speed,
        )
        low, high = self.steer_noise_range
        self._steer_noise = float(rng.uniform(low, high)) if high > 0 else 0.0
        return {"steer_noise": self._steer_noise, "accel_noise": self.accel_noise, "careless_prob": self.careless_prob}

    def _careless_lane_change(self) -> None:
        shadow, road = self._shadow, self._highway.road
        if shadow.lane_index != shadow.target_lane_index:
            return  # already changing lanes
        side_lanes = road.network.side_lanes(shadow.lane_index)
        if side_lanes:
            shadow.target_lane_index = side_lanes[int(self._rng.integers(len(side_lanes)))]

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> np.ndarray:
        if self._shadow is None or self._rng is None:
            raise RuntimeError("HighwayShadowExpert.reset(env, rng) must be called before the first action")
        highway, shadow = self._highway, self._shadow
        ego, road = highway.vehicle, highway.road
        shadow.position = np.array(ego.position, dtype=float)
        shadow.heading = float(ego.heading)
        shadow.speed = float(ego.speed)
        shadow.lane_index, shadow.lane = ego.lane_index, ego.lane
        shadow.timer += self._dt
        if self.careless_prob > 0 and self._rng.random() < self.careless_prob:
            self._careless_lane_change()
        index = road.vehicles.index(ego)
        road.vehicles[index] = shadow
        try:
            shadow.act()
        finally:
            road.vehicles[index] = ego
        action_type = highway.action_type
        accel = shadow.action["acceleration"] / max(abs(a) for a in action_type.acceleration_range)
        steer = shadow.action["steering"] / max(abs(s) for s in action_type.steering_range)
        if self.accel_noise > 0:
            accel += self.accel_noise * self._rng.standard_normal()
        if self._steer_noise > 0:
            steer += self._steer_noise * self._rng.standard_normal()
        action = np.clip(np.array([accel, steer], dtype=np.float32), -1.0, 1.0)
        return action[::-1].copy() if self._flip else action


def make_highway_policy(recipe: str) -> BehaviorPolicy:
    """A behaviour policy for ``make_highway_gym`` envs.

    Args:
        recipe: One of ``HIGHWAY_RECIPES``: ``expert``, ``medium`` or ``random``.

    Returns:
        A fresh policy; call ``reset(env, rng)`` after each ``env.reset()``.
    """
    if recipe == "expert":
        return HighwayShadowExpert()
    if recipe == "medium":
        return HighwayShadowExpert(accel_noise=0.3, steer_noise_range=(0.05, 0.2), careless_prob=MEDIUM_CARELESS_PROB)
    if recipe == "random":
        return RandomPolicy()
    raise ValueError(f"unknown highway recipe {recipe!r}; choose one of {HIGHWAY_RECIPES}")
