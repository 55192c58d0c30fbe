"""The stages of a run as data, its schedule and its named hand-over steps.

:func:`build_stages` makes the three :class:`~veorl_torchrl.trainers.stages.Stage` objects from the losses (which
loss steps which optimizer, which batch members each stage samples); :func:`build_schedule` the phases of
``cfg.schedule``; :func:`build_handovers` the steps run when a phase starts (the warm starts, the BAN-label cache
of ``algorithm.world_model.cached_labels``, the BAN gate).
"""

from __future__ import annotations

import json
from pathlib import Path

from omegaconf import DictConfig
from torch import nn
from torchrl.trainers import TargetNetUpdaterHook

from veorl_torchrl.atomic_files import write_text_atomic
from veorl_torchrl.data import keys
from veorl_torchrl.data.cache import DatasetCache
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives import start_states
from veorl_torchrl.trainers.build_losses import BASELINE, Losses, is_baseline
from veorl_torchrl.trainers.build_models import Models
from veorl_torchrl.trainers.label_cache import BanLabelCache, frame_labels
from veorl_torchrl.trainers.online import online_phases
from veorl_torchrl.trainers.stages import HandOver, LossStep, Phase, Stage, StopTraining, first_phase_of, make_schedule

__all__ = ["BAN_GATE", "add_online_rounds", "build_handovers", "build_schedule", "build_stages", "copy_weights"]

BAN_GATE = "ban_gate"
"""The name of the BAN gate's hand-over; a run it stops ends with ``status: gated`` in ``metrics.json``."""


def build_stages(algorithm: DictConfig, data: DictConfig, models: Models, losses: Losses) -> dict[str, Stage]:
    """``{"ban", "world_model", "policy"}`` stages of ``cfg.algorithm`` (its ``name``, ``ban.mmd_weight``,
    ``world_model.use_source``) and ``cfg.data`` (``window_length``: the world-model stage samples target windows)
    on the built models and losses; the policy stage steps the slow critic's updater after each update."""
    world_model, wm_loss = models.world_model, losses.world_model
    baseline = algorithm.name == BASELINE
    ban_members = ("target", "source") if algorithm.ban.mmd_weight > 0 else ("target",)
    wm_members: tuple[str, ...] = ("target",)
    if not baseline:
        wm_members += ("source",) if algorithm.world_model.use_source else ()
        wm_members += ("target_window",) if data.window_length is not None else ()
    return {
        "ban": Stage("ban", [LossStep("ban", losses.ban, "model")], ban_members),
        "world_model": Stage(
            "world_model",
            [LossStep("world_model", wm_loss, "model")],
            wm_members,
            trainable=tuple(n for n in world_model.parameter_groups() if n not in ("ban", "ban_encoder")),
        ),
        "policy": Stage(
            "policy",
            [LossStep("actor", losses.actor, "actor"), LossStep("value", losses.value, "value", reads="actor")],
            ("target",),
            prepare=lambda batch: start_states(world_model, batch, in_keys=wm_loss.tensor_keys),
            after_update=[("slow_critic", TargetNetUpdaterHook(losses.slow_critic.updater))],
        ),
    }


def build_schedule(schedule: DictConfig, init: DictConfig, *, baseline: bool = False) -> list[Phase]:
    """The phases of ``cfg.schedule``; no BAN phase for the baseline, nor when a BAN loaded by ``init.ban_from``
    or ``init.from_run`` stays fixed (``init.freeze_ban``)."""
    frozen_ban = (init.ban_from is not None or init.get("from_run") is not None) and init.freeze_ban
    ban_updates = 0 if baseline or frozen_ban else schedule.ban_updates
    return make_schedule(
        schedule.kind,
        ban_updates=ban_updates,
        world_model_updates=schedule.world_model_updates,
        policy_updates=schedule.policy_updates,
        rounds=schedule.rounds,
    )


def add_online_rounds(phases: list[Phase], online: DictConfig) -> tuple[list[Phase], list[int]]:
    """``(phases, round starts)``: ``phases`` followed by the online rounds of ``cfg.online`` (none unless
    ``online.enabled``), and the phase index where each round starts (where its episodes are collected)."""
    if not online.enabled:
        return phases, []
    extra, starts = online_phases(online.rounds, online.model_updates, online.policy_updates)
    return [*phases, *extra], [len(phases) + s for s in starts]


def build_handovers(
    cfg: DictConfig, world_model: VeoRLWorldModel, caches: dict[str, DatasetCache], schedule: list[Phase]
) -> tuple[list[HandOver], BanLabelCache | None]:
    """``(hand-overs, label cache or None)``: the warm starts of ``schedule.handover`` when the first world-model
    phase starts after some BAN training (here or in the ``init.ban_from`` run), the label computations of
    ``algorithm.world_model.cached_labels`` and the BAN gate (``algorithm.ban_gate.enabled``), in that order."""
    baseline = is_baseline(cfg)
    handovers = []
    first_wm = first_phase_of(schedule, "world_model")
    trained_ban = (first_wm or 0) > 0 or cfg.init.ban_from is not None
    if first_wm is not None and trained_ban:  # only after some BAN training (here, or in the run it came from)
        steps = {
            "warm_start_encoder": lambda: copy_weights(
                world_model.encoder, world_model.ban_encoder, "the BAN encoder into the trunk encoder"
            ),
            "warm_start_decoder": lambda: copy_weights(
                world_model.decoder, world_model.plan_decoder, "the stage-1 (plan-net) decoder into the trunk decoder"
            ),
        }
        handovers = [HandOver(name, first_wm, steps[name]) for name in cfg.schedule.handover]
    label_cache = None
    if cfg.algorithm.world_model.cached_labels and not baseline:
        label_cache, label_handovers = _label_cache(world_model, caches, schedule, cfg)
        handovers += label_handovers
    if cfg.algorithm.ban_gate.enabled and not baseline and (first_wm or 0) > 0:
        handovers.append(HandOver(BAN_GATE, first_wm, lambda: _ban_gate(world_model, caches, label_cache, cfg)))
    return handovers, label_cache


def copy_weights(dst: nn.Module, src: nn.Module, what: str) -> str:
    """Load ``src``'s weights into ``dst`` (a warm start); the line the run's log shows."""
    if dst is src:
        return f"skipped: {what} is shared (one module), nothing to copy"
    dst.load_state_dict(src.state_dict())
    return f"copied {what}"


def _ban_gate(
    world_model: VeoRLWorldModel, caches: dict[str, DatasetCache], label_cache: BanLabelCache | None, cfg: DictConfig
) -> str:
    """The BAN gate's verdict on the target data's labels; raises :class:`StopTraining` when it fails."""
    # imported here: the analysis package imports the trainers' build modules (analyze_run rebuilds a world model)
    from veorl_torchrl.analysis.ban_gate import ban_health, gate_verdict

    gate = cfg.algorithm.ban_gate
    data = caches["target"].data
    if label_cache is not None and label_cache.ready:
        labels = label_cache.labels["target"]
    else:
        labels = frame_labels(world_model, data, progress=bool(cfg.logger.progress), desc="BAN gate: labelling")
    actions = data[keys.ACTION] if keys.ACTION in data.keys() else None
    health = ban_health(labels, world_model.ban.num_codes, actions, clusters=int(gate.clusters), seed=int(cfg.seed))
    passed, line = gate_verdict(
        health, min_perplexity=float(gate.min_perplexity), min_action_nmi=float(gate.min_action_nmi)
    )
    report = {"passed": passed, "verdict": line, **health.summary(), "bounds": dict(gate)}
    write_text_atomic(Path(cfg.run_dir) / "ban_gate.json", json.dumps(report, indent=2) + "\n")
    if not passed:
        raise StopTraining(
            f"{line}. The run stops before the world-model stage; look at the codebook (veorl analyze run_dir=...), "
            "or run the same command again to go on past the gate."
        )
    return line


def _label_cache(
    world_model: VeoRLWorldModel, caches: dict[str, DatasetCache], schedule: list[Phase], cfg: DictConfig
) -> tuple[BanLabelCache, list[HandOver]]:
    """The label cache of ``algorithm.world_model.cached_labels`` and its hand-overs: the data is labelled when
    each world-model phase that follows BAN training starts (once in the sequential schedule; every round in
    the alternating one), so the labels are always those of the BAN as it was last trained."""
    datasets = {name: cache.data for name, cache in caches.items()}
    # only the member the plan net refines its target sequences from (no labels on the trunk's or the policy's
    # target batches when a separate window is sampled)
    window = keys.TARGET_WINDOW if cfg.data.window_length is not None else keys.TARGET
    members = {window: "target"}
    if "source" in caches:
        members[keys.SOURCE] = "source"
    cache = BanLabelCache(world_model, datasets, members)
    progress = bool(cfg.logger.progress)
    handovers = []
    for index, phase in enumerate(schedule):
        trained_before = any(p.stage == "ban" and p.updates > 0 for p in schedule[:index])
        if phase.stage == "world_model" and (trained_before or cfg.init.ban_from is not None):
            handovers.append(HandOver("cache_labels", index, lambda: cache.compute(progress=progress)))
    return cache, handovers
