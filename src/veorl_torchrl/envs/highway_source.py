"""Out-of-domain, action-free source scenes for the highway-env target (the paper's NuScenes stand-in).

The scenes use other highway-env layouts than the ``highway-v0`` target (merge, roundabout, intersection,
racetrack, two-way, exit, u-turn), another zoom and viewpoint (``scaling``, ``centering_position``) and other
colours (``dusk``: hue rotation plus a colour cast; ``night``: gamma darkening, a blue tint and noise, which also
covers the paper's day-to-night transfer).
They are driven by the scenario's own cruise controller through its default meta-actions (``MetaActionDriver``:
mostly ``IDLE``, sometimes another available meta-action) or, on the racetrack, by the IDM/MOBIL shadow expert
with a continuous action. The ego vehicle's position (metres, road frame) goes to the hidden side files of the
source set with the actions (:mod:`veorl_torchrl.envs.hidden_position`); the clips keep only the pixels.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np

from veorl_torchrl.envs.behavior import SourceScene
from veorl_torchrl.envs.frame_transforms import dusk, hue_rotation, night
from veorl_torchrl.envs.hidden_position import with_hidden_position
from veorl_torchrl.envs.highway import HighwayRenderPixels, pixel_render_config
from veorl_torchrl.envs.highway_policies import HighwayShadowExpert

__all__ = ["EGO_POSITION", "MetaActionDriver", "dusk", "ego_position", "highway_source_scenes", "hue_rotation", "night"]

EGO_POSITION = "ego vehicle (x, y) (m)"
"""What :func:`ego_position` returns, for the hidden side files."""


class MetaActionDriver:
    """Drives a ``DiscreteMetaAction`` scenario: ``IDLE`` (keep lane and speed) or, rarely, another action.

    Args:
        idle_prob: Probability of ``IDLE`` at each step; otherwise a uniform pick among the available actions.
    """

    def __init__(self, *, idle_prob: float = 0.95) -> None:
        if not 0.0 <= idle_prob <= 1.0:
            raise ValueError(f"idle_prob must be in [0, 1], got {idle_prob!r}")
        self.idle_prob = float(idle_prob)
        self._highway: Any = None
        self._rng: np.random.Generator | None = None

    def reset(self, env: gym.Env, rng: np.random.Generator) -> dict[str, Any]:
        highway = env.unwrapped
        if not hasattr(getattr(highway, "action_type", None), "actions_indexes"):
            raise TypeError(
                f"MetaActionDriver needs a DiscreteMetaAction highway-env env, got {type(highway).__name__}"
            )
        self._highway, self._rng = highway, rng
        return {}

    def __call__(self, obs: dict[str, np.ndarray], info: dict[str, Any]) -> int:
        if self._highway is None or self._rng is None:
            raise RuntimeError("MetaActionDriver.reset(env, rng) must be called before the first action")
        idle = int(self._highway.action_type.actions_indexes["IDLE"])
        if self._rng.random() < self.idle_prob:
            return idle
        available = self._highway.get_available_actions()
        return int(available[int(self._rng.integers(len(available)))])


def ego_position(env: gym.Env) -> np.ndarray:
    """The ego vehicle's position ``(x, y)`` in metres of an unwrapped highway-env env."""
    return np.asarray(env.vehicle.position, dtype=np.float32)


def _night_hue(frame: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    return night(hue_rotation(frame, rng, degrees=200.0), rng)


@dataclass(frozen=True)
class _Scene:
    name: str
    scenario: str
    scaling_at_64: float  # pixels per metre at 64x64; below about 1.6 cars lose their fill colour
    centering_position: tuple[float, float]
    config: dict[str, Any]
    driver: str  # "meta": MetaActionDriver; "shadow": IDM/MOBIL shadow expert with a continuous action
    transform: Callable[[np.ndarray, np.random.Generator], np.ndarray] | None


_META = {"policy_frequency": 5}  # 0.2 s per frame, as the target's 20 Hz simulation with action repeat 4
_SCENES = (
    _Scene("merge_night", "merge-v0", 1.6, (0.3, 0.5), _META, "meta", night),
    _Scene("roundabout_dusk", "roundabout-v0", 2.0, (0.5, 0.5), {**_META, "duration": 30}, "meta", dusk),
    _Scene("intersection_zoom_out", "intersection-v0", 1.0, (0.5, 0.6), {**_META, "duration": 30}, "meta", None),
    _Scene(
        "racetrack_night_hue",
        "racetrack-v0",
        2.0,
        (0.5, 0.5),
        {"action": {"type": "ContinuousAction"}, "other_vehicles": 2},
        "shadow",
        _night_hue,
    ),
    _Scene("two_way_zoom_in", "two-way-v0", 2.4, (0.4, 0.5), _META, "meta", None),
    _Scene("exit_dusk", "exit-v0", 1.8, (0.3, 0.4), _META, "meta", partial(dusk, degrees=240.0)),
    _Scene("u_turn_night", "u-turn-v0", 1.8, (0.5, 0.5), {**_META, "duration": 20}, "meta", night),
)


def _make_scenario(
    scenario: str,
    seed: int,
    *,
    image_size: int,
    scaling_at_64: float,
    centering_position: Sequence[float],
    config: dict[str, Any],
) -> gym.Env:
    render = pixel_render_config(
        image_size, scaling=scaling_at_64 * image_size / 64, centering_position=centering_position
    )
    env = gym.make(scenario, render_mode="rgb_array", config={**config, **render}, disable_env_checker=True)
    return HighwayRenderPixels(env, seed=seed)


def _driver(kind: str) -> Callable[[], Any]:
    if kind == "meta":
        return MetaActionDriver
    return partial(HighwayShadowExpert, target_speed=10.0)


def highway_source_scenes(*, image_size: int = 64) -> list[SourceScene]:
    """Source scenes for the highway-env target: other layouts, zooms and colours (no ``highway-v0``).

    Args:
        image_size: Frame height and width in pixels (the field of view is kept as at 64x64).

    Returns:
        One ``SourceScene`` per layout; ``info`` names the scenario, the zoom and the driver.
    """
    scenes = [
        SourceScene(
            name=f"highway_{scene.name}",
            make_env=partial(
                _make_scenario,
                scene.scenario,
                image_size=image_size,
                scaling_at_64=scene.scaling_at_64,
                centering_position=scene.centering_position,
                config=scene.config,
            ),
            make_policy=_driver(scene.driver),
            frame_transform=scene.transform,
            info={
                "scenario": scene.scenario,
                "scaling_at_64": scene.scaling_at_64,
                "centering_position": scene.centering_position,
                "driver": scene.driver,
            },
        )
        for scene in _SCENES
    ]
    return [with_hidden_position(scene, ego_position, EGO_POSITION) for scene in scenes]
