"""highway-env (1.12) as the stand-in for the paper's CARLA driving benchmark.

``make_highway_gym`` builds ``highway-v0`` (or ``highway-fast-v0``) with the paper's CARLA settings: a
continuous ``[acceleration, steering]`` action in ``[-1, 1]^2`` (mapped by highway-env to ``[-5, 5]`` m/s² and
``[-pi/4, pi/4]`` rad), 30 other vehicles on 4 lanes, 1000 agent steps, a 20 Hz simulation with action repeat
4 (policy at 5 Hz, as in the paper's table; ``action_repeat=1`` gives the official VeoRL code's 20 Hz policy),
64x64 RGB frames from ``render()`` and a CARLA/DBC-form reward (``carla_reward``)::

    r_t = v * cos(heading) * dt  -  crash_coef * 1[crashed] * mass * |dv|  -  steer_coef * |steer|

* ``v`` is the ego speed (m/s) after the step and ``heading`` its angle to the lane direction, ``dt`` the
  duration of one agent step (``action_repeat / simulation_frequency`` s), so the first term is the forward
  progress in metres.
* ``mass * |dv|`` stands in for CARLA's collision intensity (an impulse, kg m/s): ``dv`` is the relative
  velocity between the ego and the vehicle it hit, taken before the step (the ego speed for a static obstacle).
  With ``mass = 1500`` kg and ``crash_coef = 1e-4`` (DBC), a 10 m/s impact costs 1.5.
* ``steer`` is the normalised steering command in ``[-1, 1]`` and ``steer_coef = 1`` (DBC).

The observation follows the package's pixel convention: ``{"pixels": uint8 (3, H, W)}``. ``info`` carries
``crashed`` (float 0/1), ``offroad`` (float 0/1), ``speed`` (m/s), ``heading`` (rad, relative to the lane),
``distance`` (m driven along the road since reset), ``collision_intensity`` (kg m/s, 0 unless the step crashed)
and ``steer`` (the normalised steering command applied). There is no ``success`` key: the paper reports returns
for CARLA, not a success rate.

Differences from CARLA, to keep in mind when reading results:

* The camera is a top-down, bird's-eye view centred on the ego (drawn green; other cars blue, crashed cars red),
  with the road running horizontally, not CARLA's forward-facing dashcam.
* The episode ends on a crash (``terminated``) and on leaving the road; DBC's CARLA env keeps going until the
  car has been stuck in collisions for a while.
* There is no weather, lighting or pedestrians; the vehicles follow a kinematic bicycle model, not a physics
  engine, and other traffic is driven by IDM/MOBIL instead of CARLA's autopilot.
* The action order is ``[acceleration, steering]`` by default; DBC's CARLA uses ``[steer, throttle_brake]``,
  available as ``action_order="steer_accel"``.

Looks (``look=``, one of ``LOOKS``): ``"day"`` (the default) is highway-env's own palette, the offline/pretraining
env. ``"night"`` passes every frame through the source scenes' night transform
(:func:`veorl_torchrl.envs.frame_transforms.night`, as the ``merge_night``/``u_turn_night`` source scenes): gamma
2 darkening scaled by 0.6, a blue tint ``(0.8, 0.9, 1.25)`` and Gaussian sensor noise (std 6), drawn from an RNG
seeded with the reset seed. It stands in for the paper's CARLA night-mode finetuning task (pretrain on day data,
finetune online at night); dynamics, traffic and reward are those of the day env.

``SDL_VIDEODRIVER`` is set to ``offscreen`` (unless already set) when this module is imported: pygame's
``dummy`` driver makes highway-env skip drawing and return all-black frames.
"""

from __future__ import annotations

import os

os.environ.setdefault("SDL_VIDEODRIVER", "offscreen")

from collections.abc import Callable, Sequence  # noqa: E402
from typing import Any  # noqa: E402

import gymnasium as gym  # noqa: E402
import highway_env  # noqa: E402, F401  (registers the highway-env scenarios with gymnasium)
import numpy as np  # noqa: E402
import torch  # noqa: E402
from highway_env.vehicle.graphics import VehicleGraphics  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

from veorl_torchrl.envs.frame_transforms import night  # noqa: E402
from veorl_torchrl.envs.torchrl_env import to_torchrl_env  # noqa: E402

__all__ = [
    "ACTION_ORDERS",
    "CRASH_COEF",
    "HIGHWAY_SCENARIOS",
    "LOOKS",
    "SIMULATION_FREQUENCY",
    "STEER_COEF",
    "VEHICLE_MASS",
    "HighwayPixels",
    "HighwayRenderPixels",
    "carla_reward",
    "look_transform",
    "make_highway_env",
    "make_highway_gym",
    "pixel_render_config",
]

SIMULATION_FREQUENCY = 20
"""Simulation rate (Hz), as CARLA's fixed 0.05 s step."""
VEHICLE_MASS = 1500.0
"""Ego mass (kg) that turns a velocity change into a CARLA-like collision impulse."""
CRASH_COEF = 1e-4
"""Weight of the collision impulse in the reward (DBC's CARLA value)."""
STEER_COEF = 1.0
"""Weight of ``|steer|`` in the reward (DBC's CARLA value)."""
HIGHWAY_SCENARIOS = ("highway-v0", "highway-fast-v0")
"""Target scenarios ``make_highway_gym`` accepts (``-fast`` skips collision checks between other cars)."""
ACTION_ORDERS = ("accel_steer", "steer_accel")
"""``accel_steer``: highway-env's ``[acceleration, steering]``; ``steer_accel``: CARLA/DBC's ``[steer, throttle]``."""

LOOKS = ("day", "night")
"""Target looks: ``day`` (highway-env's palette, untouched) and ``night`` (the source scenes' night transform)."""

FrameTransform = Callable[[np.ndarray, np.random.Generator], np.ndarray]
_LOOK_TRANSFORMS: dict[str, FrameTransform | None] = {"day": None, "night": night}
_LOOK_STREAM = 0x4E17  # keys the look's noise RNG, so it is not the traffic RNG of the same seed


def look_transform(look: str) -> FrameTransform | None:
    """The ``(frame, rng) -> frame`` transform of a target look (``None`` for ``"day"``: frames are untouched)."""
    if look not in _LOOK_TRANSFORMS:
        raise ValueError(f"look must be one of {LOOKS}, got {look!r}; 'night' is the finetuning task's look")
    return _LOOK_TRANSFORMS[look]


_DEFAULT_SCALING = 1.6
"""Pixels per metre at 64x64 (about 40 m of road across the frame); scaled with ``image_size``."""
_DEFAULT_CENTERING = (0.3, 0.5)


def pixel_render_config(
    image_size: int,
    *,
    scaling: float | None = None,
    centering_position: Sequence[float] = _DEFAULT_CENTERING,
) -> dict[str, Any]:
    """highway-env config entries for square ``image_size`` RGB frames and a cheap (ignored) observation.

    Args:
        image_size: Frame height and width in pixels.
        scaling: Pixels per metre; ``None`` keeps the 64x64 field of view (``1.6 * image_size / 64``).
        centering_position: Where the ego sits in the frame, as fractions of ``(width, height)``.

    Returns:
        Config entries to merge into a highway-env config. The observation type is a trivial
        ``AttributesObservation`` because the pixels come from ``render()`` (highway-env's ``Kinematics``
        observation builds pandas frames every step and costs about a quarter of the step time).
    """
    if not isinstance(image_size, int | np.integer) or image_size < 8:
        raise ValueError(f"image_size must be an int >= 8, got {image_size!r}; use e.g. 64")
    if len(centering_position) != 2:
        raise ValueError(f"centering_position must be (x, y) fractions, got {centering_position!r}; use (0.3, 0.5)")
    return {
        "observation": {"type": "AttributesObservation", "attributes": ["time"]},
        "screen_width": int(image_size),
        "screen_height": int(image_size),
        "scaling": float(scaling) if scaling is not None else _DEFAULT_SCALING * image_size / 64,
        "centering_position": [float(c) for c in centering_position],
        "offscreen_rendering": True,
    }


def _check_video_driver() -> None:
    if os.environ.get("SDL_VIDEODRIVER") == "dummy":
        raise RuntimeError(
            "SDL_VIDEODRIVER='dummy' makes highway-env return all-black frames; "
            "set SDL_VIDEODRIVER=offscreen before pygame is imported"
        )


class HighwayRenderPixels(gym.Wrapper):
    """Any highway-env scenario with ``render()`` frames as ``{"pixels": uint8 (3, H, W)}`` observations.

    Before each step it clears ``enable_auto_render`` so that the intermediate simulation substeps are not drawn
    (highway-env draws every substep once ``render()`` has been called). The ego vehicle is painted green, and red
    once it has crashed, whatever its vehicle class. The constructor ``seed`` is used at the first ``reset()``
    that passes none, so that a TorchRL rollout (which resets without a seed) is reproducible.

    Args:
        env: A highway-env env made with ``render_mode="rgb_array"``.
        seed: Seed for the first reset, or ``None``.
        frame_transform: ``(frame, rng) -> frame`` applied to every ``uint8 (3, H, W)`` frame (a look such as
            :func:`look_transform` ``("night")``); its RNG is reseeded at every seeded reset. ``None``: raw frames.
    """

    def __init__(self, env: gym.Env, *, seed: int | None = None, frame_transform: FrameTransform | None = None) -> None:
        _check_video_driver()
        super().__init__(env)
        if env.render_mode != "rgb_array":
            raise ValueError(
                f"render_mode must be 'rgb_array' for pixel observations, got {env.render_mode!r}; "
                "pass render_mode='rgb_array' to gym.make"
            )
        config = env.unwrapped.config
        shape = (3, int(config["screen_height"]), int(config["screen_width"]))
        self.observation_space = gym.spaces.Dict({"pixels": gym.spaces.Box(0, 255, shape, np.uint8)})
        self._pending_seed = seed
        self.frame_transform = frame_transform
        self._look_rng = np.random.default_rng()

    @property
    def highway(self) -> Any:
        """The underlying highway-env ``AbstractEnv`` (road, vehicles, config)."""
        return self.env.unwrapped

    def _frame(self) -> dict[str, np.ndarray]:
        ego = self.highway.vehicle
        if ego is not None:
            ego.color = VehicleGraphics.RED if ego.crashed else VehicleGraphics.EGO_COLOR
        image = self.env.render()
        pixels = np.ascontiguousarray(image.transpose(2, 0, 1))
        if self.frame_transform is not None:
            pixels = np.ascontiguousarray(self.frame_transform(pixels, self._look_rng))
        return {"pixels": pixels}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is None and self._pending_seed is not None:
            seed = self._pending_seed
        self._pending_seed = None
        if seed is not None:
            self.action_space.seed(seed)
            self._look_rng = np.random.default_rng([int(seed), _LOOK_STREAM])
        _, info = self.env.reset(seed=seed, options=options)
        return self._frame(), info

    def step(self, action):
        self.highway.enable_auto_render = False
        _, reward, terminated, truncated, info = self.env.step(action)
        return self._frame(), reward, terminated, truncated, info


def carla_reward(
    *,
    speed: float,
    heading: float,
    dt: float,
    crashed: bool,
    impact_speed: float,
    steer: float,
    vehicle_mass: float = VEHICLE_MASS,
    crash_coef: float = CRASH_COEF,
    steer_coef: float = STEER_COEF,
) -> float:
    """The CARLA/DBC-form reward ``v cos(heading) dt - crash_coef 1[crashed] mass |dv| - steer_coef |steer|``.

    Args:
        speed: Ego speed after the step (m/s).
        heading: Ego heading relative to the lane direction (rad).
        dt: Duration of the agent step (s).
        crashed: Whether the ego crashed during this step.
        impact_speed: ``|dv|``, the relative speed of the collision (m/s); ignored unless ``crashed``.
        steer: Normalised steering command in ``[-1, 1]``.
        vehicle_mass: Mass turning ``|dv|`` into an impulse (kg).
        crash_coef: Weight of the impulse.
        steer_coef: Weight of ``|steer|``.

    Returns:
        The scalar reward.
    """
    progress = speed * np.cos(heading) * dt
    crash = crash_coef * vehicle_mass * abs(impact_speed) if crashed else 0.0
    return float(progress - crash - steer_coef * abs(steer))


class HighwayPixels(HighwayRenderPixels):
    """``highway-v0`` with a continuous 2-d action, the CARLA-form reward and a step-count time limit.

    Args:
        env: A ``highway-v0``/``highway-fast-v0`` env made with a ``ContinuousAction`` action config.
        seed: Seed for the first reset, or ``None``.
        frame_transform: A look applied to every frame (see :class:`HighwayRenderPixels`), or ``None``.
        duration_steps: Agent steps before ``truncated``.
        action_order: One of ``ACTION_ORDERS``.
        vehicle_mass: Mass turning the impact speed into an impulse (kg).
        crash_coef: Weight of the collision impulse.
        steer_coef: Weight of ``|steer|``.
    """

    def __init__(
        self,
        env: gym.Env,
        *,
        seed: int | None = None,
        frame_transform: FrameTransform | None = None,
        duration_steps: int = 1000,
        action_order: str = "accel_steer",
        vehicle_mass: float = VEHICLE_MASS,
        crash_coef: float = CRASH_COEF,
        steer_coef: float = STEER_COEF,
    ) -> None:
        super().__init__(env, seed=seed, frame_transform=frame_transform)
        if action_order not in ACTION_ORDERS:
            raise ValueError(f"action_order must be one of {ACTION_ORDERS}, got {action_order!r}")
        if duration_steps < 1:
            raise ValueError(f"duration_steps must be >= 1, got {duration_steps!r}; the paper uses 1000")
        self.action_order = action_order
        self.duration_steps = int(duration_steps)
        self.vehicle_mass = float(vehicle_mass)
        self.crash_coef = float(crash_coef)
        self.steer_coef = float(steer_coef)
        config = self.highway.config
        self.action_repeat = int(config["simulation_frequency"] // config["policy_frequency"])
        self.dt = 1.0 / float(config["policy_frequency"])
        self.action_space = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self._steps = 0
        self._start_x = 0.0

    def _state_info(self, *, collision_intensity: float = 0.0, steer: float = 0.0) -> dict[str, float]:
        ego = self.highway.vehicle
        lane = ego.lane
        heading = float(lane.local_angle(ego.heading, lane.local_coordinates(ego.position)[0])) if lane else 0.0
        return {
            "speed": float(ego.speed),
            "heading": heading,
            "crashed": float(ego.crashed),
            "offroad": float(not ego.on_road),
            "distance": float(ego.position[0] - self._start_x),
            "collision_intensity": float(collision_intensity),
            "steer": float(steer),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, _ = super().reset(seed=seed, options=options)
        self._steps = 0
        self._start_x = float(self.highway.vehicle.position[0])
        return obs, self._state_info()

    def _impact_speed(self, velocities: dict[int, np.ndarray]) -> float:
        """Relative speed between the ego and the nearest crashed road user, from the pre-step velocities."""
        road, ego = self.highway.road, self.highway.vehicle
        best, best_dist = None, np.inf
        for other in list(road.vehicles) + list(road.objects):
            if other is ego or not (getattr(other, "crashed", False) or getattr(other, "hit", False)):
                continue
            dist = float(np.linalg.norm(other.position - ego.position))
            if dist < best_dist:
                best, best_dist = other, dist
        ego_velocity = velocities[id(ego)]
        if best is None:
            return float(np.linalg.norm(ego_velocity))
        other_velocity = velocities.get(id(best), np.asarray(best.velocity, dtype=float))
        return float(np.linalg.norm(ego_velocity - other_velocity))

    def step(self, action):
        action = np.asarray(action, dtype=np.float32).reshape(-1)
        if action.shape != (2,):
            raise ValueError(f"action must have 2 entries ({self.action_order}), got shape {action.shape}")
        action = np.clip(action, -1.0, 1.0)
        accel_steer = action[::-1].copy() if self.action_order == "steer_accel" else action
        ego = self.highway.vehicle
        was_crashed = bool(ego.crashed)
        velocities = {id(v): np.array(v.velocity, dtype=float) for v in self.highway.road.vehicles}
        obs, _, terminated, _, _ = super().step(accel_steer)
        self._steps += 1
        crashed_now = bool(ego.crashed) and not was_crashed
        impact = self._impact_speed(velocities) if crashed_now else 0.0
        steer = float(accel_steer[1])
        info = self._state_info(collision_intensity=self.vehicle_mass * impact, steer=steer)
        reward = carla_reward(
            speed=info["speed"],
            heading=info["heading"],
            dt=self.dt,
            crashed=crashed_now,
            impact_speed=impact,
            steer=steer,
            vehicle_mass=self.vehicle_mass,
            crash_coef=self.crash_coef,
            steer_coef=self.steer_coef,
        )
        truncated = self._steps >= self.duration_steps and not terminated
        return obs, reward, bool(terminated), bool(truncated), info


def make_highway_gym(
    *,
    seed: int | None,
    image_size: int = 64,
    action_repeat: int = 4,
    vehicles_count: int = 30,
    lanes_count: int = 4,
    duration_steps: int = 1000,
    scenario: str = "highway-v0",
    action_order: str = "accel_steer",
    simulation_frequency: int = SIMULATION_FREQUENCY,
    scaling: float | None = None,
    centering_position: Sequence[float] = _DEFAULT_CENTERING,
    vehicle_mass: float = VEHICLE_MASS,
    crash_coef: float = CRASH_COEF,
    steer_coef: float = STEER_COEF,
    config_overrides: dict[str, Any] | None = None,
    look: str = "day",
) -> HighwayPixels:
    """Build the CARLA stand-in as a gymnasium pixel env (see the module docstring).

    Args:
        seed: Seed of the first reset (traffic layout), or ``None``.
        image_size: Frame height and width in pixels.
        action_repeat: Simulation substeps per agent step: 4 (paper: 20 Hz sim, 5 Hz policy) or 1 (official
            VeoRL code); any positive divisor of ``simulation_frequency``.
        vehicles_count: Other vehicles on the road (paper: 30).
        lanes_count: Lanes of the straight road.
        duration_steps: Agent steps per episode (paper: 1000).
        scenario: One of ``HIGHWAY_SCENARIOS``.
        action_order: One of ``ACTION_ORDERS``.
        simulation_frequency: Simulation rate in Hz (20 matches CARLA).
        scaling: Pixels per metre; ``None`` keeps the 64x64 field of view at any ``image_size``.
        centering_position: Ego position in the frame as fractions of ``(width, height)``.
        vehicle_mass: Mass turning the impact speed into an impulse (kg).
        crash_coef: Weight of the collision impulse in the reward.
        steer_coef: Weight of ``|steer|`` in the reward.
        config_overrides: Extra highway-env config entries, applied last.
        look: One of ``LOOKS``: ``"day"`` (highway-env's frames) or ``"night"`` (the night-mode finetuning task:
            darker, blue-tinted, noisy frames; see the module docstring).

    Returns:
        A ``HighwayPixels`` env.
    """
    if scenario not in HIGHWAY_SCENARIOS:
        raise ValueError(
            f"scenario must be one of {HIGHWAY_SCENARIOS}, got {scenario!r}; "
            "other highway-env layouts are source scenes (veorl_torchrl.envs.highway_source)"
        )
    if action_repeat < 1 or simulation_frequency % action_repeat:
        raise ValueError(
            f"action_repeat must be a positive divisor of simulation_frequency={simulation_frequency}, "
            f"got {action_repeat!r}; use 4 (paper) or 1 (official VeoRL code)"
        )
    transform = look_transform(look)
    policy_frequency = simulation_frequency // action_repeat
    config: dict[str, Any] = {
        "action": {"type": "ContinuousAction"},
        "simulation_frequency": int(simulation_frequency),
        "policy_frequency": int(policy_frequency),
        # Seconds; one step beyond the agent-step limit so that HighwayPixels does the truncation exactly.
        "duration": (duration_steps + 1) / policy_frequency,
        "vehicles_count": int(vehicles_count),
        "lanes_count": int(lanes_count),
        "offroad_terminal": True,
        "normalize_reward": False,
        **pixel_render_config(image_size, scaling=scaling, centering_position=centering_position),
    }
    config.update(config_overrides or {})
    env = gym.make(scenario, render_mode="rgb_array", config=config, disable_env_checker=True)
    return HighwayPixels(
        env,
        seed=seed,
        frame_transform=transform,
        duration_steps=duration_steps,
        action_order=action_order,
        vehicle_mass=vehicle_mass,
        crash_coef=crash_coef,
        steer_coef=steer_coef,
    )


def make_highway_env(*, device: str | torch.device = "cpu", **kwargs: Any) -> EnvBase:
    """``make_highway_gym(**kwargs)`` as a TorchRL env with ``"pixels"`` and a ``"crashed"`` entry per step.

    Args:
        device: TorchRL device.
        **kwargs: Arguments of ``make_highway_gym`` (``seed`` is required).

    Returns:
        A TorchRL ``GymWrapper`` env; the action spec is bounded in ``[-1, 1]^2``.
    """
    return to_torchrl_env(make_highway_gym(**kwargs), info_keys=("crashed",), device=device)
