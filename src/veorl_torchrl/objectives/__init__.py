"""TorchRL losses of VeoRL; the pure maths is in :mod:`veorl_torchrl.objectives.functional`."""

from veorl_torchrl.objectives import functional
from veorl_torchrl.objectives.actor_critic import (
    ImaginationActorLoss,
    ImaginationValueLoss,
    imagination_latents,
    make_target_updater,
    start_states,
)
from veorl_torchrl.objectives.behavior_abstraction import BehaviorAbstractionLoss
from veorl_torchrl.objectives.mmd import MMDLoss
from veorl_torchrl.objectives.plan_net import PlanNetLoss, build_shortcut_sequence
from veorl_torchrl.objectives.trunk import TrunkLoss
from veorl_torchrl.objectives.two_stream import TwoStreamWorldModelLoss
from veorl_torchrl.objectives.vq import VQLoss

__all__ = [
    "BehaviorAbstractionLoss",
    "ImaginationActorLoss",
    "ImaginationValueLoss",
    "MMDLoss",
    "PlanNetLoss",
    "TrunkLoss",
    "TwoStreamWorldModelLoss",
    "VQLoss",
    "build_shortcut_sequence",
    "functional",
    "imagination_latents",
    "make_target_updater",
    "start_states",
]
