"""Out-of-domain, action-free source scenes for the Crafter target (the paper's YouTube-Minecraft stand-in).

The scenes use other worlds (seeds offset by ``SOURCE_SEED_OFFSET``, so disjoint from target seeds below it),
other behaviour than the task-directed scripts (an achievement hunter cycling subgoals, a straight-line
explorer), other zooms (Crafter's ``view`` grid: 7x7 zooms in, 13x13 zooms out) and a night-like colouring
(``night``: gamma darkening, a blue tint and noise drawn from the ``rng`` argument).
The env's task is irrelevant here (episodes run to the time limit or the player's death). The player's grid
position goes to the hidden side files of the source set with the actions (:mod:`veorl_torchrl.envs.hidden_position`).
"""

from __future__ import annotations

from functools import partial

import gymnasium as gym
import numpy as np

from veorl_torchrl.envs.behavior import SourceScene
from veorl_torchrl.envs.crafter import make_crafter_gym
from veorl_torchrl.envs.crafter_policies import CrafterAchievementHunter, CrafterExplorer
from veorl_torchrl.envs.frame_transforms import night as _night
from veorl_torchrl.envs.hidden_position import with_hidden_position

__all__ = ["PLAYER_CELL", "SOURCE_SEED_OFFSET", "crafter_source_scenes", "night", "player_position"]

PLAYER_CELL = "player grid cell (x, y)"
"""What :func:`player_position` returns, for the hidden side files."""

SOURCE_SEED_OFFSET = 10**6
"""Added to the source seeds; keep target-task seeds below it."""


def night(frame: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Crafter's night look: :func:`~veorl_torchrl.envs.frame_transforms.night` with a stronger blue cast."""
    return _night(frame, rng, gamma=1.8, brightness=0.55, tint=(0.7, 0.85, 1.3), noise_std=8.0)


def player_position(env: gym.Env) -> np.ndarray:
    """The player's ``(x, y)`` world-grid cell of an unwrapped ``CrafterPixels`` env."""
    return np.asarray(env.player.pos, dtype=np.float32)


def _make_env(seed: int, *, image_size: int, view: tuple[int, int], length: int) -> gym.Env:
    return make_crafter_gym(
        "harvest_log",
        seed=SOURCE_SEED_OFFSET + int(seed),
        image_size=image_size,
        length=length,
        terminate_on_success=False,
        view=view,
    )


def crafter_source_scenes(*, image_size: int = 64, length: int = 1000) -> list[SourceScene]:
    """Source scenes for the Crafter target: other worlds, behaviours, zooms and a night look.

    Args:
        image_size: Frame height and width in pixels.
        length: Time limit of the source episodes in steps.

    Returns:
        ``SourceScene``s; ``info`` gives the view, the behaviour and the seed offset.
    """
    specs = (
        ("hunter", (9, 9), CrafterAchievementHunter, None),
        ("explorer_zoom_in", (7, 7), CrafterExplorer, None),
        ("hunter_zoom_out", (13, 13), CrafterAchievementHunter, None),
        ("explorer_night", (9, 9), CrafterExplorer, night),
        ("hunter_zoom_out_night", (13, 13), CrafterAchievementHunter, night),
    )
    scenes = [
        SourceScene(
            name=f"crafter_{name}",
            make_env=partial(_make_env, image_size=image_size, view=view, length=length),
            make_policy=policy,
            frame_transform=transform,
            info={"view": view, "behaviour": policy.__name__, "seed_offset": SOURCE_SEED_OFFSET},
        )
        for name, view, policy, transform in specs
    ]
    return [with_hidden_position(scene, player_position, PLAYER_CELL) for scene in scenes]
