"""Expose the moving object's / agent's position of a source scene's or target task's env, for hidden side files only.

The source-set builder (:mod:`veorl_torchrl.collection.source_set`) records, next to each action-free clip, the actions
that made it and, where the simulator has it cheaply, the position of what moves; the target collector
(:mod:`veorl_torchrl.collection.collect`) records that position for each target episode
(:mod:`veorl_torchrl.data.hidden_side_files`); training never reads them. An env offers that position through a
method ``hidden_position() -> np.ndarray`` anywhere in its wrapper chain (found with ``get_wrapper_attr``).
:class:`~veorl_torchrl.envs.synthetic.SyntheticReach` defines it itself; for the other simulators
:func:`with_hidden_position` wraps a scene's env (and :func:`with_target_position` a target env) in
:class:`HiddenPosition` with a probe that reads it from the simulator state (Meta-World's end effector,
highway-env's ego vehicle, Crafter's player; a target env gets the probe its benchmark's source scenes use). The
wrapper changes nothing else: same observations, actions, rewards and ``unwrapped`` env, and it forwards attribute
access to the env it wraps.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from functools import partial
from typing import Any

import gymnasium as gym
import numpy as np

from veorl_torchrl.envs.behavior import SourceScene

__all__ = ["HiddenPosition", "Probe", "with_hidden_position", "with_target_position"]

Probe = Callable[[gym.Env], np.ndarray]
"""Reads the position from the unwrapped env (``env.unwrapped``): a float array of fixed shape, e.g. ``(3,)``."""


class HiddenPosition(gym.Wrapper):
    """Adds ``hidden_position()`` to an env: ``probe(env.unwrapped)`` as a float32 copy.

    Args:
        env: The env to wrap.
        probe: Reads the position from the unwrapped env.
        name: What the position is, for the side file (for example ``"end effector xyz (m)"``).
    """

    def __init__(self, env: gym.Env, probe: Probe, name: str) -> None:
        super().__init__(env)
        self._probe = probe
        self.hidden_position_name = name

    def __getattr__(self, name: str) -> Any:
        # gymnasium 1.x wrappers do not forward attributes; this one does, so a scene's env keeps its interface
        # (``env.world_seed``, ``env.unwrapped_metaworld``, ...) with the wrapper on.
        if name.startswith("_") or "env" not in self.__dict__:
            raise AttributeError(f"{type(self).__name__} has no attribute {name!r}")
        return getattr(self.env, name)

    def hidden_position(self) -> np.ndarray:
        """The current position, float32, from the probe."""
        return np.array(self._probe(self.env.unwrapped), dtype=np.float32, copy=True).reshape(-1)


def _wrapped_make_env(seed: int, *, make_env: Callable[[int], gym.Env], probe: Probe, name: str) -> gym.Env:
    return HiddenPosition(make_env(seed), probe, name)


def with_hidden_position(scene: SourceScene, probe: Probe, name: str) -> SourceScene:
    """The same scene whose ``make_env`` wraps its env in :class:`HiddenPosition` (picklable for workers).

    Args:
        scene: The source scene.
        probe: Reads the position from the scene's unwrapped env.
        name: What the position is (stored in the scene's ``info["hidden_position"]`` and the side files).
    """
    make_env = partial(_wrapped_make_env, make_env=scene.make_env, probe=probe, name=name)
    return dataclasses.replace(scene, make_env=make_env, info={**scene.info, "hidden_position": name})


# benchmark -> (module, probe, its name): the probes of the benchmark's source scenes, which read the same simulators
_TARGET_PROBES = {
    "metaworld": ("veorl_torchrl.envs.metaworld_source", "metaworld_end_effector", "END_EFFECTOR"),
    "highway": ("veorl_torchrl.envs.highway_source", "ego_position", "EGO_POSITION"),
    "crafter": ("veorl_torchrl.envs.crafter_source", "player_position", "PLAYER_CELL"),
}


def with_target_position(env: gym.Env, benchmark: str) -> gym.Env:
    """A target env that offers ``hidden_position()``: ``env`` itself when it has one (the synthetic world), else
    ``env`` in :class:`HiddenPosition` with the probe of ``benchmark``'s source scenes; ``env`` unchanged when the
    benchmark has no probe."""
    try:
        env.get_wrapper_attr("hidden_position")
        return env
    except AttributeError:
        pass
    if benchmark not in _TARGET_PROBES:
        return env
    module, probe, name = _TARGET_PROBES[benchmark]
    found = importlib.import_module(module)
    return HiddenPosition(env, getattr(found, probe), getattr(found, name))
