"""Target environments (Meta-World v3, highway-env, Crafter), scripted behaviour policies, source scenes.

The benchmark modules (``envs.metaworld``, ``envs.highway``, ``envs.crafter`` and their ``*_policies`` /
``*_source`` companions) import their simulators, so they are not imported here; reach them through the
registry (``make_torchrl_env("metaworld/button-press", seed=0)``) or import them directly.
"""

from veorl_torchrl.envs.behavior import BehaviorPolicy, RandomPolicy, SourceScene
from veorl_torchrl.envs.registry import (
    BENCHMARKS,
    RECIPES,
    make_behavior_policy,
    make_gym_env,
    make_torchrl_env,
    source_scenes,
)
from veorl_torchrl.envs.torchrl_env import ArrayInfo, to_torchrl_env

__all__ = [
    "BENCHMARKS",
    "RECIPES",
    "ArrayInfo",
    "BehaviorPolicy",
    "RandomPolicy",
    "SourceScene",
    "make_behavior_policy",
    "make_gym_env",
    "make_torchrl_env",
    "source_scenes",
    "to_torchrl_env",
]

_RENAMED = {"BehaviourPolicy": "BehaviorPolicy", "make_behaviour_policy": "make_behavior_policy"}


def __getattr__(name: str):
    """The old British-spelled names, for one release (with a DeprecationWarning)."""
    if name in _RENAMED:
        import warnings

        warnings.warn(
            f"veorl_torchrl.envs.{name} is renamed {_RENAMED[name]}; the old name goes in the next release.",
            DeprecationWarning,
            stacklevel=2,
        )
        return globals()[_RENAMED[name]]
    raise AttributeError(f"module 'veorl_torchrl.envs' has no attribute {name!r}")
