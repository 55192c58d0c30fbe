"""The intrinsic reward's action dependence on a trained run: from its own target data, in both state forms.

:func:`intrinsic_report` samples ``N`` target sequences of the run's ``batch_length`` (seeded), takes the last trunk
posterior of each as a start state (:func:`sequence_starts`), steps it under a fixed set of candidate actions
(:func:`candidate_actions`: every one-hot action when discrete, the eight compass directions for a 2-D box, else
seeded uniform actions in the bounds) and runs
:func:`~veorl_torchrl.analysis.intrinsic_reward.intrinsic_action_dependence` with ``reduce="sample"`` (sampled
states, the rollout's ``intrinsic_states=sample``) and ``reduce="mean"`` (the priors' means). The offline DreamerV2
baseline trains no plan net and has no intrinsic reward: its report is skipped with the reason.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDict

from veorl_torchrl.analysis.intrinsic_reward import intrinsic_action_dependence, plot_intrinsic_action_dependence
from veorl_torchrl.data.cache import DatasetCache
from veorl_torchrl.data.replay import make_sequence_buffer
from veorl_torchrl.modules.imagination import check_plan_steps_from_trunk
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.actor_critic import start_states
from veorl_torchrl.trainers.build import ActionSpace, Run, WorldModelRun, is_baseline

__all__ = ["FIGURE_FILE", "candidate_actions", "intrinsic_report", "sequence_starts"]

FIGURE_FILE = "intrinsic_action_dependence.png"


def candidate_actions(space: ActionSpace, *, count: int = 8, generator: torch.Generator) -> tuple[torch.Tensor, str]:
    """The candidate actions ``[A, dim]`` of an action space and how they were chosen: all one-hot actions
    (discrete), the eight compass directions scaled into the box (2-D box: its centre plus the half-widths times
    ``(cos, sin)`` of 0, 45, ..., 315 degrees), else ``count`` uniform draws in the bounds."""
    if space.discrete:
        return torch.eye(space.dim), "one-hot"
    low, high = torch.tensor(space.low), torch.tensor(space.high)
    if space.dim == 2:
        angle = torch.arange(8, dtype=torch.float32) * (math.pi / 4.0)
        return (low + high) / 2 + (high - low) / 2 * torch.stack([angle.cos(), angle.sin()], -1), "compass"
    return low + (high - low) * torch.rand(count, space.dim, generator=generator), "uniform"


def sequence_starts(
    world_model: VeoRLWorldModel, cache: DatasetCache, *, count: int, length: int, seed: int
) -> TensorDict:
    """The last trunk posterior of each of ``count`` target sequences of ``length`` frames (sampled within episodes,
    as the training buffer samples them): ``[count]`` states, no grad. ``seed`` seeds the sequences and the
    posterior samples (the global generator's state is left as it was)."""
    buffer = make_sequence_buffer(
        cache, num_slices=count, slice_len=length, generator=torch.Generator().manual_seed(seed)
    )
    device = next(world_model.parameters()).device
    # the slice sampler and the posterior samples of the trunk's observe draw from the global generator
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []), torch.no_grad():
        torch.manual_seed(seed)
        batch = buffer.sample()
        return start_states(world_model, batch.to(device)).reshape(batch.batch_size)[:, -1]


def _skip_reason(cfg: DictConfig, world_model: VeoRLWorldModel) -> str | None:
    if is_baseline(cfg):
        return (
            f"algorithm.name={cfg.algorithm.name}: the offline DreamerV2 baseline trains no plan net (trunk only), "
            "so it has no intrinsic reward"
        )
    try:
        check_plan_steps_from_trunk(world_model, "intrinsic_report")
    except ValueError as err:
        return str(err)
    return None


def _json_number(value: Any) -> Any:
    return None if isinstance(value, float) and not math.isfinite(value) else value


def intrinsic_report(
    run: Run | WorldModelRun,
    cfg: DictConfig,
    out_dir: str | os.PathLike,
    *,
    seed: int = 0,
    starts: int = 32,
    samples: int = 8,
) -> tuple[dict[str, Any], Path | None]:
    """The intrinsic-reward action dependence of a built run's world model (weights loaded), and its figure
    ``<out_dir>/intrinsic_action_dependence.png`` (both forms, :func:`plot_intrinsic_action_dependence`).

    Args:
        run, cfg: the run (its world model, action space and target cache: a built :class:`Run` or the
            :class:`WorldModelRun` that ``analyze_run`` builds) and its validated config.
        seed: seeds the sequences, the random candidate actions and the draws (deterministic).
        starts: start states ``N``; samples: draws per ``(s, a)`` for ``reduce="sample"``.

    Returns:
        ``(summary, figure)``: summary ``{"starts", "sequence_length", "actions", "candidate_actions",
        "rollout_states", "sample", "mean"}`` with the two
        :meth:`~veorl_torchrl.analysis.intrinsic_reward.IntrinsicActionDependence.summary` (``inf`` / ``nan`` as
        None; ``rollout_states`` the run's ``intrinsic_states``), or ``({"skipped": reason}, None)`` for a run
        without a plan net to step.
    """
    world_model = run.world_model
    reason = _skip_reason(cfg, world_model)
    if reason is not None:
        return {"skipped": reason}, None
    generator = torch.Generator().manual_seed(seed)
    actions, chosen = candidate_actions(run.action_space, generator=generator)
    length = int(cfg.data.batch_length)
    was_training = world_model.training
    world_model.eval()
    try:
        states = sequence_starts(world_model, run.caches["target"], count=starts, length=length, seed=seed)
        results = {
            reduce: intrinsic_action_dependence(
                world_model, states, actions=actions, samples=samples, reduce=reduce, generator=generator
            )
            for reduce in ("sample", "mean")
        }
    finally:
        world_model.train(was_training)
    figure = plot_intrinsic_action_dependence(
        {"sampled states": results["sample"], "prior means": results["mean"]}, Path(out_dir) / FIGURE_FILE
    )
    summary = {
        "starts": starts,
        "sequence_length": length,
        "actions": chosen,
        "candidate_actions": actions.tolist(),
        "rollout_states": cfg.algorithm.behavior.intrinsic_states,
        **{reduce: {k: _json_number(v) for k, v in r.summary().items()} for reduce, r in results.items()},
    }
    return summary, figure
