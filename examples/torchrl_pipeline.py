"""VeoRL's world model and behaviour trained inside a stock TorchRL pipeline, with no glue of its own.

A TorchRL ``Collector`` fills two ``TensorDictReplayBuffer``s with ``SliceSampler``s (target: pixels, actions,
rewards; source: another look, its actions never read), VeoRL's losses read the sampled ``("next", ...)``
transition slices through ``from_torchrl_layout``, and ``VeoRLTrainer`` runs the three stages with TorchRL's
stock hooks: ``CountFramesLog``, ``LogScalar``, ``UTDRHook``, ``LRSchedulerHook`` and ``TargetNetUpdaterHook``
stepping the slow critic's ``HardUpdate``.

    python examples/torchrl_pipeline.py                 # a few minutes on a laptop CPU
    python examples/torchrl_pipeline.py --tiny          # seconds (what CI runs)
"""

from __future__ import annotations

import argparse

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.trainers import CountFramesLog, LogScalar, LRSchedulerHook, TargetNetUpdaterHook, UTDRHook

from veorl_torchrl.data import from_torchrl_layout
from veorl_torchrl.envs.synthetic import make_synthetic_env
from veorl_torchrl.modules import LatentActor, LatentCritic, TwoStreamImagination, make_world_model
from veorl_torchrl.objectives import (
    BehaviorAbstractionLoss,
    ImaginationActorLoss,
    ImaginationValueLoss,
    TwoStreamWorldModelLoss,
    make_target_updater,
    start_states,
)
from veorl_torchrl.trainers import VeoRLTrainer
from veorl_torchrl.trainers.stages import LossStep, Phase, Stage

SIZE, SLICE = 32, 16


def slice_buffer(style: str, frames: int, slices: int) -> TensorDictReplayBuffer:
    """A replay buffer of ``frames`` random-action transitions of the synthetic world, sampled as slices."""
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(frames),
        sampler=SliceSampler(slice_len=SLICE, traj_key=("collector", "traj_ids"), output_layout="batch_time"),
        batch_size=slices * SLICE,
    )
    make_env = lambda: TransformedEnv(make_synthetic_env("reach", seed=0, image_size=SIZE, style=style), InitTracker())  # noqa: E731
    collector = Collector(make_env, policy=None, frames_per_batch=min(frames, 200), total_frames=frames)
    for batch in collector:  # a random policy: the offline data
        buffer.extend(batch)
    collector.shutdown()
    return buffer


def as_rows(batch: TensorDict) -> TensorDict:
    """The sampled members in VeoRL's row layout (``[B, T]`` transitions -> ``[B, T + 1]`` rows, no frame lost)."""
    rows = {member: from_torchrl_layout(batch[member]) for member in batch.keys()}
    rows["source"] = rows["source"].select("pixels", "is_init")  # action-free clips: the losses see no action
    return TensorDict(rows, batch_size=[])


def main(tiny: bool) -> VeoRLTrainer:
    torch.manual_seed(0)
    frames, updates = (400, 4) if tiny else (5000, 200)
    buffers = {"target": slice_buffer("target", frames, 4), "source": slice_buffer("source", frames, 4)}
    wm = make_world_model(action_dim=2, image_size=SIZE, cnn_depth=8, deter_dim=32, hidden_dim=32, stoch_dim=8,
                          units=32, num_codes=8)  # fmt: skip
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, action_dim=2, units=32)
    critic = LatentCritic(wm.trunk.feature_dim, wm.ban.code_dim, units=32)
    actor_loss = ImaginationActorLoss(TwoStreamImagination(wm, actor, horizon=8), critic, omega=0.05)
    slow_critic = make_target_updater(actor_loss, "hard", interval=50)  # TorchRL's HardUpdate of the critic
    world_model_loss = TwoStreamWorldModelLoss(wm)
    # the shortcut sequences are refined from the target slices themselves (no separate long window member)
    world_model_loss.set_keys(target_pixels=("target", "pixels"), target_is_init=("target", "is_init"),
                              target_labels=("target", "ban_label"))  # fmt: skip
    stages = {
        "ban": Stage("ban", [LossStep("ban", BehaviorAbstractionLoss(wm), "model")], ("target", "source"), as_rows),
        "world_model": Stage(
            "world_model", [LossStep("world_model", world_model_loss, "model")], ("target", "source"), as_rows
        ),  # fmt: skip
        "policy": Stage(
            "policy",
            [
                LossStep("actor", actor_loss, "actor"),
                LossStep("value", ImaginationValueLoss(critic), "critic", reads="actor"),
            ],
            ("target",),
            lambda batch: start_states(wm, from_torchrl_layout(batch["target"])),
        ),  # fmt: skip
    }
    optimizers = {
        "model": torch.optim.Adam(wm.parameters(), lr=3e-4),
        "actor": torch.optim.Adam(actor.parameters(), lr=8e-5),
        "critic": torch.optim.Adam(critic.parameters(), lr=8e-5),
    }
    trainer = VeoRLTrainer(
        stages=stages,
        schedule=[Phase("ban", updates), Phase("world_model", updates), Phase("policy", updates)],
        buffers=buffers,
        optimizers=optimizers,
        world_model=wm,
        target_net_updater=slow_critic,
        progress=not tiny,
    )
    CountFramesLog(frame_skip=1).register(trainer)  # TorchRL's stock hooks, registered as on torchrl's Trainer
    LogScalar(("target", "next", "reward"), "reward_sampled").register(trainer)
    UTDRHook(trainer).register(trainer)
    schedule = torch.optim.lr_scheduler.StepLR(optimizers["model"], step_size=max(1, updates), gamma=0.5)
    LRSchedulerHook(schedule).register(trainer)
    TargetNetUpdaterHook(slow_critic).register(trainer, "slow_critic")
    trainer.train()
    last = trainer.history[-1]
    print({k: round(v, 4) for k, v in last.items() if isinstance(v, float)})
    return trainer


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tiny", action="store_true", help="a few frames and updates (seconds)")
    main(parser.parse_args().tiny)
