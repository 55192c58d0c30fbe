"""Trainer hooks: evaluation of the acting policy in the real env during the policy stage."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.envs import EnvBase, TransformedEnv

from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy
from veorl_torchrl.trainers.evaluation import evaluate_policy
from veorl_torchrl.trainers.video import log_video, write_video

__all__ = ["EvaluationHook"]


class EvaluationHook:
    """Evaluate ``policy`` every ``interval`` policy updates (and on :meth:`evaluate` calls); with ``at_start``
    also before the first policy update (the untrained actor: the learning curve's starting point).

    Each evaluation builds a fresh env with ``make_env()`` (so every round sees the same episode seeds), runs
    ``episodes`` deterministic episodes under its own random seed (``torch.random.fork_rng``: evaluating does
    not move the training random stream, and the same round gives the same result after a resume), writes the
    first ``record`` episodes to ``<video_dir>/eval_<policy updates>.mp4`` and to the TorchRL logger (video
    ``eval/video`` at step ``trainer.update``), records the return the world model predicts along the real
    episodes (``predicted_return_mean``), logs ``eval/*`` scalars (also kept in ``trainer._log_dict``, where
    TorchRL's ``EarlyStopping`` can monitor them) and appends its summary to ``trainer.records["evaluations"]``
    (kept in checkpoints). ``annotate()`` (if given) adds entries to each summary (the online env steps).
    """

    def __init__(
        self,
        make_env: Callable[[], EnvBase],
        policy: VeoRLActingPolicy,
        *,
        episodes: int,
        interval: int,
        record: int = 0,
        max_steps: int | None = None,
        video_dir: str | Path | None = None,
        seed: int = 0,
        progress: bool = True,
        at_start: bool = False,
        annotate: Callable[[], dict] | None = None,
    ) -> None:
        self.make_env, self.policy, self.at_start = make_env, policy, at_start
        self.annotate = annotate
        self.episodes, self.interval, self.record, self.max_steps = episodes, interval, record, max_steps
        self.video_dir = Path(video_dir) if video_dir is not None else None
        self.seed, self.progress = seed, progress
        self.trainer: Any = None

    def register(self, trainer, name: str = "evaluation") -> None:
        self.trainer = trainer
        trainer.register_op("post_optim", self)
        if self.at_start:
            trainer.register_op("pre_stage", self.before_stage)

    def before_stage(self, phase) -> None:
        """``pre_stage`` op: evaluate the untrained actor when the first policy phase starts."""
        if phase.stage == "policy" and self.trainer.stage_updates.get("policy", 0) == 0:
            self.evaluate()

    @property
    def evaluations(self) -> list[dict]:
        return self.trainer.records.setdefault("evaluations", [])

    def __call__(self) -> None:
        trainer = self.trainer
        if trainer.current_stage != "policy" or not self.interval:
            return
        done = trainer.stage_updates["policy"]
        if done % self.interval == 0:
            self.evaluate()

    def evaluate(self) -> dict:
        """Run one evaluation now (skipped, returning the last one, if this policy update count was evaluated)."""
        trainer = self.trainer
        done = trainer.stage_updates.get("policy", 0)
        if self.evaluations and self.evaluations[-1]["policy_updates"] == done:
            return self.evaluations[-1]
        with torch.random.fork_rng():  # the CPU and every CUDA generator come back as they were
            torch.manual_seed(self.seed)
            env = TransformedEnv(self.make_env(), self.policy.env_transforms())
            try:
                result = evaluate_policy(
                    env,
                    self.policy,
                    episodes=self.episodes,
                    max_steps=self.max_steps,
                    record=self.record,
                    progress=self.progress,
                    desc=f"eval @ {done} policy updates",
                    predict_reward=self.policy.model_reward,
                )
            finally:
                env.close()
        summary = {"update": trainer.update, "policy_updates": done, **result.summary()}
        if self.annotate is not None:  # e.g. the online phase's env steps
            summary.update(self.annotate())
        if result.frames:
            frames = np.concatenate(result.frames)
            if self.video_dir is not None:
                path = write_video(frames, self.video_dir / f"eval_{done:07d}.mp4")
                summary["video"] = str(path.relative_to(self.video_dir.parent))  # relative: the same in every run
            log_video(trainer.logger, "eval/video", frames, step=trainer.update)
        self.evaluations.append(summary)
        log_dict = getattr(trainer, "_log_dict", None)  # absent on evaluate_once's stand-in trainer
        for key in ("success_rate", "return_mean", "return_std", "length_mean", "predicted_return_mean"):
            if summary.get(key) is None:
                continue
            if trainer.logger is not None:
                trainer.logger.log_scalar(f"eval/{key}", float(summary[key]), step=trainer.update)
            if log_dict is not None:
                log_dict[f"eval/{key}"].append(float(summary[key]))
        return summary
