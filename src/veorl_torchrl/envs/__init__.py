"""Target environments (Meta-World v3, highway-env, Crafter), scripted behaviour policies, source scenes."""

from veorl_torchrl.envs.behaviour import BehaviourPolicy, RandomPolicy, SourceScene
from veorl_torchrl.envs.torchrl_env import ArrayInfo, to_torchrl_env

__all__ = ["ArrayInfo", "BehaviourPolicy", "RandomPolicy", "SourceScene", "to_torchrl_env"]
