"""Training VeoRL: stages as data, the schedules, the trainer with TorchRL-style hooks, evaluation, checkpoints
and the report of a run."""

from veorl_torchrl.trainers.checkpoint import CheckpointMismatch, load_checkpoint, save_checkpoint
from veorl_torchrl.trainers.evaluation import EvalResult, evaluate_policy, imagined_rollout_frames
from veorl_torchrl.trainers.hooks import EvaluationHook
from veorl_torchrl.trainers.stages import HandOver, LossStep, Phase, Stage, make_schedule
from veorl_torchrl.trainers.trainer import HOOK_POINTS, VeoRLTrainer

__all__ = [
    "HOOK_POINTS",
    "CheckpointMismatch",
    "EvalResult",
    "EvaluationHook",
    "HandOver",
    "LossStep",
    "Phase",
    "Stage",
    "VeoRLTrainer",
    "evaluate_policy",
    "imagined_rollout_frames",
    "load_checkpoint",
    "make_schedule",
    "save_checkpoint",
]
