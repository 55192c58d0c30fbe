"""Target environments (Meta-World v3, highway-env, Crafter), scripted behaviour policies, source scenes.

The benchmark modules (``envs.metaworld``, ``envs.highway``, ``envs.crafter`` and their ``*_policies`` /
``*_source`` companions) import their simulators, so they are not imported here; reach them through the
registry (``make_torchrl_env("metaworld/button-press", seed=0)``) or import them directly.
"""

from veorl_torchrl.envs.behaviour import BehaviourPolicy, RandomPolicy, SourceScene
from veorl_torchrl.envs.registry import (
    BENCHMARKS,
    RECIPES,
    make_behaviour_policy,
    make_gym_env,
    make_torchrl_env,
    source_scenes,
)
from veorl_torchrl.envs.torchrl_env import ArrayInfo, to_torchrl_env

__all__ = [
    "BENCHMARKS",
    "RECIPES",
    "ArrayInfo",
    "BehaviourPolicy",
    "RandomPolicy",
    "SourceScene",
    "make_behaviour_policy",
    "make_gym_env",
    "make_torchrl_env",
    "source_scenes",
    "to_torchrl_env",
]
