"""Stages as data, and the schedules that order them.

A :class:`Stage` names what one training update of that stage does: which batch members it samples, how the
batch becomes the losses' input, which losses run (each a TorchRL ``LossModule`` followed by backward, a
gradient-norm clip and a step of a named optimizer), which world-model parts it trains, and what runs after
the update (the slow critic's counter). A schedule is a list of :class:`Phase` entries ``(stage, updates)``;
the trainer walks it, so no module holds an ``if step < ...``. Hand-overs (the reference code's encoder
warm start) are named :class:`HandOver` steps that run when a given phase starts.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from tensordict import TensorDictBase
from torch import nn

__all__ = ["HandOver", "LossStep", "Phase", "Stage", "StageName", "make_schedule"]

StageName = str
STAGE_ORDER = ("ban", "world_model", "policy")


@dataclass
class LossStep:
    """One loss of a stage: ``out = loss(input)``, ``sum(out["loss_*"]).backward()``, clip, ``optimizer.step()``.

    Attributes:
        name: the step's name (prefixes its logged scalars, e.g. ``actor/loss_actor``).
        loss: the loss module.
        optimizer: key of the trainer's optimizer that steps after it.
        reads: ``"batch"`` (the stage's prepared batch) or the name of an earlier step of the same stage whose
            output TensorDict this loss reads (the value loss reads the actor loss's imagined trajectory).
    """

    name: str
    loss: nn.Module
    optimizer: str
    reads: str = "batch"


@dataclass
class Stage:
    """What one update of a stage does.

    Attributes:
        name: ``"ban"``, ``"world_model"`` or ``"policy"``.
        steps: the losses, run in order.
        members: batch members sampled for each update (``"target"``, ``"source"``, ``"target_window"``).
        prepare: maps the sampled batch to the losses' input (identity when None); the policy stage turns the
            target batch into detached trunk posteriors here.
        trainable: world-model parts (``VeoRLWorldModel.parameter_groups()`` names) this stage trains; the
            other parts are frozen during its updates. None: every parameter its losses reach.
        after_update: named callables run after every update (for example the slow critic's ``step``).
    """

    name: StageName
    steps: list[LossStep]
    members: tuple[str, ...]
    prepare: Callable[[TensorDictBase], TensorDictBase] | None = None
    trainable: tuple[str, ...] | None = None
    after_update: list[tuple[str, Callable[[], object]]] = field(default_factory=list)


@dataclass(frozen=True)
class Phase:
    """``updates`` consecutive updates of stage ``stage``."""

    stage: StageName
    updates: int


class StopTraining(Exception):
    """Raised by a hand-over to stop the run before its phase starts (with a checkpoint; e.g. the BAN gate).

    The hand-over counts as done: running the same run folder again goes on with the phase.
    """


@dataclass
class HandOver:
    """A named step the trainer runs when phase ``phase_index`` starts (never again on resume); it may raise
    :class:`StopTraining` to stop the run there."""

    name: str
    phase_index: int
    run: Callable[[], str]  # returns a one-line description of what it did


def make_schedule(
    kind: str, *, ban_updates: int, world_model_updates: int, policy_updates: int, rounds: int = 1
) -> list[Phase]:
    """The phases of a ``"sequential"`` or ``"alternating"`` schedule (stages with 0 updates are left out).

    ``sequential``: BAN, world model, policy (the reference code). ``alternating`` (the paper's Algorithm 1):
    ``rounds`` x (``ban_updates / rounds`` BAN, ``world_model_updates / rounds`` world model), then the policy.
    """
    if kind == "sequential":
        phases = [Phase("ban", ban_updates), Phase("world_model", world_model_updates), Phase("policy", policy_updates)]
    elif kind == "alternating":
        if rounds < 1:
            raise ValueError(f"make_schedule: rounds={rounds}; expected >= 1.")
        for name, value in (("ban_updates", ban_updates), ("world_model_updates", world_model_updates)):
            if value % rounds:
                raise ValueError(f"make_schedule: {name}={value} is not a multiple of rounds={rounds}.")
        phases = []
        for _ in range(rounds):
            phases += [Phase("ban", ban_updates // rounds), Phase("world_model", world_model_updates // rounds)]
        phases.append(Phase("policy", policy_updates))
    else:
        raise ValueError(f"make_schedule: kind={kind!r}; expected 'sequential' or 'alternating'.")
    return [p for p in phases if p.updates > 0]


def first_phase_of(schedule: Sequence[Phase], stage: StageName) -> int | None:
    """Index of the first phase of ``stage`` in ``schedule`` (None if it has none)."""
    return next((i for i, p in enumerate(schedule) if p.stage == stage), None)
