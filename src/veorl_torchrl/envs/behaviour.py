"""Deprecated module name: :mod:`veorl_torchrl.envs.behavior` (one spelling, "behavior", across public names).

Kept for one release; ``BehaviourPolicy`` is :class:`~veorl_torchrl.envs.behavior.BehaviorPolicy`.
"""

import warnings

from veorl_torchrl.envs.behavior import *  # noqa: F403
from veorl_torchrl.envs.behavior import BehaviorPolicy

warnings.warn(
    "veorl_torchrl.envs.behaviour is renamed veorl_torchrl.envs.behavior (BehaviourPolicy -> BehaviorPolicy); "
    "the old names go in the next release.",
    DeprecationWarning,
    stacklevel=2,
)
BehaviourPolicy = BehaviorPolicy
