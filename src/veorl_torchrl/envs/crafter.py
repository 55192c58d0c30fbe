"""Crafter (1.8.3) as the stand-in for the paper's MineDojo tasks.

MineDojo needs Java and Minecraft assets that cannot be installed here; Crafter is a 2-D, top-down Minecraft-like
world (pure Python) with the same flavour of tasks. ``CrafterPixels`` is a gymnasium shim over
``crafter.Env(seed, size, length)`` (old gym API: ``reset()`` returns the observation only, ``step`` a 4-tuple)
with the package's pixel convention ``{"pixels": uint8 (3, H, W)}``, ``Discrete(17)`` actions, ``truncated`` at
the ``length`` limit (1000 steps, as the paper) and ``terminated`` on death.

Task mapping (``CRAFTER_TASKS``; the task is reached when the Crafter achievement has been unlocked ``count``
times in the episode, counted with Crafter's cumulative achievement counters):

=============================  ===================  ================================================================
MineDojo task (paper)          Crafter achievement  why
=============================  ===================  ================================================================
harvest log in plains          ``collect_wood``     the same act: walk to a tree and hit it
harvest water with bucket      ``collect_drink``    the same resource: walk to water and interact with it
harvest sand                   ``collect_sapling``  Crafter has no sand item. Saplings are, like sand, harvested by
                                                    hand from a ground block (grass), with no tool and no crafting;
                                                    each try succeeds with probability 0.1, which also mimics the
                                                    repeated digging. ``place_table`` (2 wood, then place) is a
                                                    crafting task, further from "harvest"; it is available as the
                                                    task ``place_table``.
cobblestone (wooden pickaxe)   ``collect_stone``    the same chain: wood -> table -> wooden pickaxe -> stone
=============================  ===================  ================================================================

Single achievements take a scripted agent about 5-10 steps, so the default ``count`` targets of the tasks make
them longer (see ``CRAFTER_TASKS``); pass ``count=1`` for the single-achievement version.

Reward: binary, ``1.0`` at the step the task completes and ``0`` otherwise (the paper's MineDojo reward without
MineCLIP). ``info["success"]`` is ``1.0`` from that step on. The episode terminates on success by default
(``terminate_on_success=False`` keeps it running to the time limit). ``shaped_reward=True`` adds Crafter's own
reward (+1 per first unlock of each achievement, +-0.1 per health point).

Crafter has a day/night cycle (300-step period; nights are darker and noisier and zombies spawn), so a 1000-step
episode sees about three nights. An agent that neither eats nor drinks dies after roughly 300 steps.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import crafter
import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import EnvBase

from veorl_torchrl.envs.torchrl_env import to_torchrl_env

__all__ = [
    "CRAFTER_ACTIONS",
    "CRAFTER_TASKS",
    "CrafterPixels",
    "CrafterTask",
    "make_crafter_env",
    "make_crafter_gym",
]

CRAFTER_ACTIONS: tuple[str, ...] = tuple(crafter.constants.actions)
"""Crafter's 17 action names, in action-index order."""


@dataclass(frozen=True)
class CrafterTask:
    """A target task: a Crafter achievement unlocked ``count`` times.

    Attributes:
        achievement: Crafter achievement name, e.g. ``collect_wood``.
        count: Unlocks needed for success (Crafter's cumulative achievement counter).
        minedojo: The paper's MineDojo task this stands in for.
    """

    achievement: str
    count: int
    minedojo: str


CRAFTER_TASKS: dict[str, CrafterTask] = {
    "harvest_log": CrafterTask("collect_wood", 5, "harvest log in plains"),
    "harvest_water": CrafterTask("collect_drink", 3, "harvest water with bucket"),
    "harvest_sand": CrafterTask("collect_sapling", 3, "harvest sand"),
    "cobblestone": CrafterTask("collect_stone", 3, "obtain cobblestone with a wooden pickaxe"),
    "place_table": CrafterTask("place_table", 1, "harvest sand (alternative mapping: a two-stage crafting task)"),
}
"""The paper's MineDojo tasks mapped to Crafter (see the module docstring)."""


def _check_task(task: str) -> CrafterTask:
    if task not in CRAFTER_TASKS:
        raise ValueError(f"unknown Crafter task {task!r}; choose one of {sorted(CRAFTER_TASKS)}")
    return CRAFTER_TASKS[task]


class CrafterPixels(gym.Env):
    """A gymnasium Crafter env with a binary task reward (see the module docstring).

    Args:
        task: A key of ``CRAFTER_TASKS``.
        seed: Crafter world seed for the first reset (``None``: random); ``reset(seed=s)`` restarts the world
            sequence from seed ``s``. Episode ``k`` after seeding uses Crafter's world ``hash((seed, k))``.
        image_size: Frame height and width in pixels.
        length: Time limit in steps (``truncated``).
        count: Unlocks needed for success; ``None`` uses the task's default.
        terminate_on_success: End the episode (``terminated``) when the task completes.
        shaped_reward: Add Crafter's own reward to the binary task reward.
        view: Crafter's view grid in cells (``(9, 9)``: a 9x7 local view plus a 9x2 inventory strip).
        area: World size in cells.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        task: str,
        *,
        seed: int | None,
        image_size: int = 64,
        length: int = 1000,
        count: int | None = None,
        terminate_on_success: bool = True,
        shaped_reward: bool = False,
        view: tuple[int, int] = (9, 9),
        area: tuple[int, int] = (64, 64),
    ) -> None:
        spec = _check_task(task)
        if not isinstance(image_size, int | np.integer) or image_size < 9:
            raise ValueError(f"image_size must be an int >= 9, got {image_size!r}; use e.g. 64")
        if length < 1:
            raise ValueError(f"length must be >= 1, got {length!r}; the paper uses 1000")
        count = spec.count if count is None else int(count)
        if count < 1:
            raise ValueError(f"count must be >= 1, got {count!r}")
        self.task = task
        self.achievement = spec.achievement
        self.count = count
        self.length = int(length)
        self.terminate_on_success = bool(terminate_on_success)
        self.shaped_reward = bool(shaped_reward)
        self.render_mode = "rgb_array"
        self._kwargs = {"area": tuple(area), "view": tuple(view), "size": (int(image_size),) * 2, "length": length}
        self._pending_seed = seed
        self._crafter: crafter.Env | None = None
        self._success = False
        self._last_obs: np.ndarray | None = None
        self.observation_space = gym.spaces.Dict(
            {"pixels": gym.spaces.Box(0, 255, (3, int(image_size), int(image_size)), np.uint8)}
        )
        self.action_space = gym.spaces.Discrete(len(CRAFTER_ACTIONS))

    @property
    def world(self) -> Any:
        """The ``crafter.engine.World`` of the current episode (for scripted agents)."""
        return self._require()._world

    @property
    def player(self) -> Any:
        """The ``crafter.objects.Player`` of the current episode (for scripted agents)."""
        return self._require()._player

    @property
    def world_seed(self) -> int | None:
        """The Crafter seed of the current world sequence (``None`` before the first reset)."""
        return None if self._crafter is None else int(self._crafter._seed)

    def task_progress(self) -> int:
        """How many times the task's achievement has been unlocked in this episode."""
        return int(self.player.achievements[self.achievement])

    def _require(self) -> crafter.Env:
        if self._crafter is None or self._crafter._player is None:
            raise RuntimeError("CrafterPixels.reset() must be called before stepping or reading the world")
        return self._crafter

    @staticmethod
    def _pixels(frame: np.ndarray) -> dict[str, np.ndarray]:
        return {"pixels": np.ascontiguousarray(frame.transpose(2, 0, 1))}

    def _info(self, raw: dict[str, Any] | None) -> dict[str, Any]:
        player = self.player
        return {
            "success": float(self._success),
            "task_progress": self.task_progress(),
            "inventory": dict(player.inventory),
            "achievements": dict(player.achievements),
            "discount": 1.0 if raw is None else float(raw["discount"]),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None and self._pending_seed is not None:
            seed = self._pending_seed
        self._pending_seed = None
        if seed is not None:
            self.action_space.seed(seed)
        if seed is not None or self._crafter is None:
            self._crafter = crafter.Env(seed=seed, reward=True, **self._kwargs)
        frame = self._crafter.reset()
        self._success = False
        self._last_obs = frame
        return self._pixels(frame), self._info(None)

    def step(self, action):
        env = self._require()
        action = int(np.asarray(action).reshape(()))
        if not 0 <= action < len(CRAFTER_ACTIONS):
            raise ValueError(f"action must be an int in [0, {len(CRAFTER_ACTIONS)}), got {action!r}")
        frame, crafter_reward, done, raw = env.step(action)
        self._last_obs = frame
        completed = not self._success and self.task_progress() >= self.count
        self._success = self._success or completed
        reward = float(completed) + (float(crafter_reward) if self.shaped_reward else 0.0)
        dead = raw["discount"] == 0
        terminated = bool(dead or (self._success and self.terminate_on_success))
        truncated = bool(done and not terminated)
        return self._pixels(frame), reward, terminated, truncated, self._info(raw)

    def render(self) -> np.ndarray | None:
        """The last frame as ``uint8 (H, W, 3)``."""
        return None if self._last_obs is None else self._last_obs.copy()


def make_crafter_gym(
    task: str,
    *,
    seed: int | None,
    image_size: int = 64,
    length: int = 1000,
    count: int | None = None,
    terminate_on_success: bool = True,
    shaped_reward: bool = False,
    view: tuple[int, int] = (9, 9),
    area: tuple[int, int] = (64, 64),
) -> CrafterPixels:
    """Build a Crafter task as a gymnasium pixel env; the arguments are those of ``CrafterPixels``."""
    return CrafterPixels(
        task,
        seed=seed,
        image_size=image_size,
        length=length,
        count=count,
        terminate_on_success=terminate_on_success,
        shaped_reward=shaped_reward,
        view=view,
        area=area,
    )


def make_crafter_env(task: str, *, device: str | torch.device = "cpu", **kwargs: Any) -> EnvBase:
    """``make_crafter_gym(task, **kwargs)`` as a TorchRL env with ``"pixels"`` and a ``"success"`` entry per step.

    Actions are one-hot (TorchRL's default ``OneHot`` spec with 17 entries), which matches the paper's discrete
    one-hot actor (its rho=1 REINFORCE path).

    Args:
        task: A key of ``CRAFTER_TASKS``.
        device: TorchRL device.
        **kwargs: Other arguments of ``make_crafter_gym`` (``seed`` is required).

    Returns:
        A TorchRL ``GymWrapper`` env.
    """
    return to_torchrl_env(
        make_crafter_gym(task, **kwargs), info_keys=("success",), categorical_action_encoding=False, device=device
    )
