"""The offline trainer: walks a schedule of stages, runs their updates, calls hooks, logs and checkpoints.

It keeps the hook contract of ``torchrl.trainers.Trainer`` (:mod:`~veorl_torchrl.trainers.torchrl_contract`:
every ``register_op`` destination with TorchRL's calling conventions, hook objects with a ``register(trainer)``
method, ``register_module(name, module)`` for what a checkpoint holds, TorchRL's ``_log`` and counters), so
TorchRL's stock hooks work on it unchanged, but has no collector: every update samples its batch from the
replay buffers its stage names. VeoRL's own hook points:

* ``setup()`` before the first update and ``shutdown()`` after the last (also after an interrupt);
* ``pre_stage(phase)`` / ``post_stage(phase)`` when a phase starts (not when it is resumed mid-way) and ends;
* ``batch_process(batch) -> batch`` on each sampled batch, before the stage's ``prepare`` (a stage with
  ``members=()`` samples nothing and skips it; its batch comes from ``process_optim_batch``, e.g. TorchRL's
  ``ReplayBufferTrainer``);
* ``post_loss(step_name, out)`` after each loss forward;
* ``post_optim()`` after each update (evaluation hooks go here; they read ``trainer.update``,
  ``trainer.stage_updates`` and ``trainer.current_stage``), then
* ``post_optim_log(scalars) -> dict | None``: extra scalars to log for this update (TorchRL's order);

and TorchRL's others (``pre_steps_log``, ``process_optim_batch``, ``post_steps``, ...) at the places the
contract module lists.

Scalars of the updates are averaged over ``log_interval`` updates into rows of :attr:`history` (kept in the
checkpoint, so a resumed run reports the same rows as one that ran straight through) and written to the
TorchRL logger. A checkpoint is written every ``checkpoint_interval`` updates, at every phase end, and when the
run stops early: at ``stop_after`` updates, or on SIGINT (Ctrl-C) / SIGTERM, which stop the run at the next
update boundary, so the checkpoint never holds a half-done update (a second Ctrl-C interrupts at once; a
``KeyboardInterrupt`` raised outside an update, for example in an evaluation hook, also checkpoints). Hand-overs
that have run are recorded and never run again on resume.
"""

from __future__ import annotations

import contextlib
import json
import math
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from tqdm import tqdm

from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.sharding import sharded
from veorl_torchrl.trainers.checkpoint import (
    CheckpointMismatch,
    load_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
)
from veorl_torchrl.trainers.distributed import (
    DistContext,
    GradientAverager,
    any_rank,
    barrier,
    broadcast_tensors,
    check_in_sync,
    gather_objects,
    rank0_state,
    read_scalars,
    shard_rows,
)
from veorl_torchrl.trainers.divergence import DivergenceGuard
from veorl_torchrl.trainers.mixed_precision import MixedPrecision
from veorl_torchrl.trainers.stages import HandOver, Phase, Stage, StopTraining
from veorl_torchrl.trainers.torchrl_contract import HOOK_POINTS, OP_LISTS, TORCHRL_HOOK_POINTS, TorchRLContract

__all__ = ["HOOK_POINTS", "TORCHRL_HOOK_POINTS", "VeoRLTrainer"]

_BOOKKEEPING = ("index", "collector")
# Scalars shown in the progress bar of each stage (when present).
_SHOWN = {
    "ban": ("ban/loss_plan_image", "ban/loss_vq_codebook", "ban/codes_in_use"),
    "world_model": ("world_model/loss_trunk_image", "world_model/loss_trunk_reward", "world_model/trunk_kl"),
    "policy": ("actor/return_mean", "value/loss_value", "actor/reward_intrinsic"),
}


@contextlib.contextmanager
def _frozen_parts(world_model: VeoRLWorldModel | None, trainable: tuple[str, ...] | None) -> Iterator[None]:
    """Freeze the world-model parts not in ``trainable`` (all of them trainable when None)."""
    if world_model is None or trainable is None:
        yield
        return
    frozen = [
        p
        for name, params in world_model.parameter_groups().items()
        if name not in trainable
        for p in params
        if p.requires_grad
    ]
    for p in frozen:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in frozen:
            p.requires_grad_(True)


class VeoRLTrainer(TorchRLContract):
    """Runs ``schedule`` (a list of :class:`~veorl_torchrl.trainers.stages.Phase`) over ``stages``.

    Args:
        stages: ``{name: Stage}``.
        schedule: the phases in order.
        buffers: ``{member: replay buffer}`` the stages sample from (``"target"``, ``"source"``, ...).
        optimizers: ``{name: torch optimizer}`` that the stages' loss steps name.
        generators: the replay buffers' ``torch.Generator`` objects (their states are checkpointed).
        world_model: frees/freezes the parts a stage does not train (``Stage.trainable``).
        handovers: named steps run when their phase starts.
        grad_clip: gradient-norm clip of every step (100).
        logger: a TorchRL logger (``torchrl.record.loggers``) or None.
        log_interval: updates per logged row.
        checkpoint_path: where checkpoints go (None: none are written).
        checkpoint_interval: updates between checkpoints (0: only at phase ends, stops and interrupts).
        config: the resolved run config (saved in checkpoints; a checkpoint with another one is refused).
        stop_after: stop after this many updates in all (a checkpoint is written; ``train`` returns False).
        progress: show a progress bar per phase.
        device: where the sampled batches go (the modules must be there already).
        pin_memory: with a CUDA ``device``, each sampled batch is copied through pinned host memory without blocking
            the host (tensordict's ``non_blocking_pin``); ignored on a CPU.
        annotate: ``(member, sample) -> sample`` applied to each member's replay-buffer sample while it still
            holds the buffer's ``index`` (e.g. :meth:`~veorl_torchrl.trainers.label_cache.BanLabelCache.attach`,
            which adds the cached BAN labels), or None.
        frame_skip: TorchRL's frames per update (``collected_frames`` grows by it each update; see the contract).
        replay_buffer: TorchRL's ``trainer.replay_buffer`` (what ``UTDRHook`` reads); default: the ``target``
            buffer, or the only buffer.
        target_net_updater: a TorchRL ``SoftUpdate``/``HardUpdate`` whose state (``HardUpdate``'s counter) is
            checkpointed; stepping it is ``TargetNetUpdaterHook``'s job, as in TorchRL.
        guard: the :class:`~veorl_torchrl.trainers.divergence.DivergenceGuard` asked about every loss step before
            it is stepped (default: its default bounds); a diverged run raises ``TrainingDiverged`` with nothing
            stepped and nothing saved, and a checkpoint of non-finite weights is never written.
        keep_previous: keep the checkpoint each save replaces as ``<name>.prev.pt``.
    """

    def __init__(
        self,
        *,
        stages: dict[str, Stage],
        schedule: list[Phase],
        buffers: dict[str, Any],
        optimizers: dict[str, torch.optim.Optimizer],
        generators: dict[str, torch.Generator] | None = None,
        world_model: VeoRLWorldModel | None = None,
        handovers: list[HandOver] | None = None,
        grad_clip: float = 100.0,
        logger: Any = None,
        log_interval: int = 10,
        checkpoint_path: str | Path | None = None,
        checkpoint_interval: int = 0,
        config: dict | None = None,
        stop_after: int | None = None,
        progress: bool = True,
        device: str | torch.device = "cpu",
        annotate: Callable[[str, TensorDictBase], TensorDictBase] | None = None,
        frame_skip: int = 1,
        replay_buffer: Any = None,
        target_net_updater: Any = None,
        guard: DivergenceGuard | None = None,
        keep_previous: bool = False,
        dist: DistContext | None = None,
        precision: str = "fp32",
        pin_memory: bool = True,
    ) -> None:
        for phase in schedule:
            if phase.stage not in stages:
                raise ValueError(f"VeoRLTrainer: the schedule names stage {phase.stage!r}; stages are {list(stages)}.")
            for member in stages[phase.stage].members:
                if member not in buffers:
                    raise ValueError(
                        f"VeoRLTrainer: stage {phase.stage!r} samples {member!r} but no such buffer was given "
                        f"(buffers: {list(buffers)})."
                    )
            for step in stages[phase.stage].steps:
                if step.optimizer not in optimizers:
                    raise ValueError(
                        f"VeoRLTrainer: loss step {step.name!r} uses optimizer {step.optimizer!r}; "
                        f"optimizers are {list(optimizers)}."
                    )
        if log_interval < 1:
            raise ValueError(f"VeoRLTrainer: log_interval={log_interval}; expected >= 1.")
        self.stages, self.schedule, self.buffers, self.optimizers = stages, schedule, buffers, optimizers
        self.generators = generators or {}
        self.world_model, self.handovers, self.grad_clip = world_model, handovers or [], grad_clip
        self.logger, self.log_interval = logger, log_interval
        self.checkpoint_path = Path(checkpoint_path) if checkpoint_path is not None else None
        self.checkpoint_interval, self.config, self.stop_after = checkpoint_interval, config, stop_after
        self.progress, self.device, self.annotate = progress, torch.device(device), annotate
        self.modules: dict[str, nn.Module] = {}
        self.guard = guard if guard is not None else DivergenceGuard()
        self.saved_update: int | None = None  # the update of the last checkpoint written (or loaded)
        self.keep_previous = keep_previous
        self.dist = dist if dist is not None else DistContext()
        self.precision = MixedPrecision(precision, self.device)
        self.pin_memory = pin_memory and self.device.type == "cuda"
        self.averager = GradientAverager()
        self._rank0_state: list[torch.Tensor] | None = None
        self._rank_rng = None  # every rank's RNG state at the last collective save
        self._ops: dict[str, list[tuple[Callable, dict]]] = {name: [] for name in OP_LISTS}
        # position and history (checkpointed)
        self.phase_index, self.phase_update, self.update = 0, 0, 0
        self.stage_updates: dict[str, int] = {name: 0 for name in stages}
        self.history: list[dict[str, float]] = []
        self.records: dict[str, list] = {}  # hook-owned lists (e.g. evaluations), checkpointed as JSON
        self.handover_log: list[str] = []
        self.handovers_done: list[int] = []
        self.train_time_s = 0.0
        self._pending: dict[str, list[float]] = {}
        self._in_update = False
        self._stop_reason: str | None = None
        self.stopped_because: str | None = None
        self._init_torchrl(frame_skip=frame_skip, replay_buffer=replay_buffer, target_net_updater=target_net_updater)

    def _call(self, dest: str, *args) -> list:
        return [op(*args, **kwargs) for op, kwargs in self._ops[dest]]

    @property
    def current_stage(self) -> str | None:
        return self.schedule[self.phase_index].stage if self.phase_index < len(self.schedule) else None

    @property
    def total_updates(self) -> int:
        return sum(p.updates for p in self.schedule)

    # ------------------------------------------------------------------ state
    def state_dict(self, *, collective: bool = True) -> dict[str, Any]:
        """The checkpointed state; with several ranks every rank must call it (its random states are gathered)
        unless ``collective=False`` (see :meth:`_rank_state`)."""
        return {
            "position": {"phase_index": self.phase_index, "phase_update": self.phase_update, "update": self.update},
            "stage_updates": dict(self.stage_updates),
            "modules": {name: m.state_dict() for name, m in self.modules.items()},
            "optimizers": {name: o.state_dict() for name, o in self.optimizers.items()},
            "generators": {name: g.get_state() for name, g in self.generators.items()},
            "rng": rng_state(),
            "history": json.dumps(self.history),
            "records": json.dumps(self.records),
            "handover_log": list(self.handover_log),
            "handovers_done": list(self.handovers_done),
            "pending": json.dumps(self._pending),
            "train_time_s": float(self.train_time_s),
            "torchrl": self.torchrl_state(),
            "guard": json.dumps(self.guard.state_dict()),
            "amp": self.precision.state_dict(),
            **self._rank_state(collective),
        }

    def _rank_state(self, collective: bool) -> dict[str, Any]:
        """With several ranks: the world size and every rank's torch RNG state, gathered (collective: every rank
        calls it) unless the save is rank 0's alone (then the states of the last collective save, which are
        current when the other ranks have stopped updating). The data generators need nothing: every rank samples
        the same full batch and keeps its rows."""
        if not self.dist.enabled:
            return {}
        if collective or self._rank_rng is None:
            self._rank_rng = gather_objects(rng_state())
        return {"world_size": self.dist.world_size, "rank_rng": self._rank_rng}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        position = state["position"]
        self.phase_index, self.phase_update = position["phase_index"], position["phase_update"]
        self.update = position["update"]
        self.stage_updates.update(state["stage_updates"])
        for name, module in self.modules.items():
            module.load_state_dict(state["modules"][name])
        for name, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][name])
        for name, gen in self.generators.items():
            gen.set_state(state["generators"][name])
        saved_world = state.get("world_size", 1)
        if saved_world != self.dist.world_size:
            raise CheckpointMismatch(
                f"the checkpoint was written by {saved_world} rank(s) and this run has {self.dist.world_size}: each "
                "rank's random state is in it, so resume with the same count (torchrun --nproc_per_node="
                f"{saved_world}{' ...' if saved_world > 1 else ', or plain veorl train'}), or start a new run_dir."
            )
        set_rng_state(state["rank_rng"][self.dist.rank] if self.dist.enabled else state["rng"])
        self.history = json.loads(state["history"])
        self.records = json.loads(state["records"])
        self.handover_log = list(state["handover_log"])
        self.handovers_done = list(state["handovers_done"])
        self._pending = json.loads(state["pending"])
        self.train_time_s = state["train_time_s"]
        self.load_torchrl_state(state.get("torchrl"))  # absent in checkpoints written before it
        self.guard.load_state_dict(json.loads(state.get("guard", "{}")))
        self.precision.load_state_dict(state.get("amp") or {})
        self.saved_update = self.update

    def save(self, *, collective: bool = True) -> Path | None:
        """Write a checkpoint now (if a path was given); refuses (FloatingPointError) weights that are not
        finite, so that a resume never picks them up.

        With several ranks every rank calls it (the ranks' parameters are checked equal, their random states
        gathered) and rank 0 alone writes; ``collective=False`` is rank 0's own save after the training, when the
        other ranks have returned (the final evaluation's records)."""
        if self.checkpoint_path is None:
            return None
        self._check_finite_weights()
        if collective:
            check_in_sync(self.modules, where=f"checkpoint at update {self.update}")
        state = self.state_dict(collective=collective)
        path = None
        if self.dist.is_main:  # rank 0 alone writes
            path = save_checkpoint(self.checkpoint_path, state, self.config or {}, keep_previous=self.keep_previous)
        if collective:
            barrier()
        self.saved_update = self.update
        return path

    def _check_finite_weights(self) -> None:
        for name, module in self.modules.items():
            for key, value in module.state_dict().items():
                if isinstance(value, torch.Tensor) and value.is_floating_point() and not bool(value.isfinite().all()):
                    raise FloatingPointError(
                        f"not writing the checkpoint at update {self.update}: {name}.{key} holds non-finite values; "
                        f"the last checkpoint (update {self.saved_update}) is kept. Lower the learning rate and "
                        "resume from it."
                    )

    def resume(self, path: str | Path | None = None) -> bool:
        """Load the checkpoint at ``path`` (default ``checkpoint_path``) if it exists; True if one was loaded."""
        path = Path(path) if path is not None else self.checkpoint_path
        if path is None or not path.is_file():
            return False
        self.load_state_dict(load_checkpoint(path, self.config))
        return True

    # ------------------------------------------------------------------ the loop
    def train(self) -> bool:
        """Run the remaining schedule; True when it finished, False when it stopped early (``stop_after``, or a
        SIGINT/SIGTERM, which take effect at the next update boundary after writing a checkpoint)."""
        self._call("setup")
        previous = self._install_signal_handlers()
        try:
            finished = self._run()
        except KeyboardInterrupt:
            if not self._in_update:  # between updates the state is consistent: keep it
                self.save()
            raise
        finally:
            for signum, handler in previous.items():
                signal.signal(signum, handler)
            self._call("shutdown")
        return finished

    def request_stop(self, reason: str = "requested") -> None:
        """Stop at the next update boundary, with a checkpoint (as TorchRL's ``Trainer.request_stop``)."""
        self._stop_reason = reason

    def _install_signal_handlers(self) -> dict:
        """SIGINT and SIGTERM request a stop at the next update boundary; a second SIGINT interrupts at once."""
        if threading.current_thread() is not threading.main_thread():
            return {}

        def on_signal(signum, frame):
            if self._stop_reason is not None and signum == signal.SIGINT:
                raise KeyboardInterrupt
            self.request_stop(f"signal {signum}")

        return {signum: signal.signal(signum, on_signal) for signum in (signal.SIGINT, signal.SIGTERM)}

    def _stop_now(self) -> bool:
        if self.dist.enabled and any_rank(self._stop_reason is not None) and self._stop_reason is None:
            self._stop_reason = "a stop requested on another rank"  # every rank stops at the same boundary
        if self._stop_reason is None and not (self.stop_after is not None and self.update >= self.stop_after):
            return False
        self.stopped_because = self._stop_reason or f"stop_after={self.stop_after}"
        self._stop_reason = None
        self.save()
        return True

    def _run(self) -> bool:
        while self.phase_index < len(self.schedule):
            phase = self.schedule[self.phase_index]
            stage = self.stages[phase.stage]
            if self.phase_update == 0:
                for index, handover in enumerate(self.handovers):
                    if handover.phase_index == self.phase_index and index not in self.handovers_done:
                        try:
                            done = handover.run()
                        except StopTraining as stop:
                            done = str(stop)
                            self.request_stop(f"{handover.name}: {stop}")
                        self.handovers_done.append(index)
                        self.handover_log.append(f"{handover.name} (before phase {self.phase_index}): {done}")
                self._call("pre_stage", phase)
            desc = f"{self.phase_index + 1}/{len(self.schedule)} {phase.stage}"
            with tqdm(
                total=phase.updates, initial=self.phase_update, desc=desc, disable=not self.progress, dynamic_ncols=True
            ) as bar:
                while self.phase_update < phase.updates:
                    if self._stop_now():
                        return False
                    started = time.perf_counter()
                    # An update is in progress (not checkpointable) until its hooks and logging are done.
                    self._in_update = True
                    scalars, batch, optim_batch = self._update(stage)
                    self.phase_update += 1
                    self.update += 1
                    self.stage_updates[phase.stage] += 1
                    self.train_time_s += time.perf_counter() - started
                    self._call("post_optim")
                    for extra in self._call("post_optim_log", scalars):
                        if extra:
                            scalars.update(extra)
                    self._after_optim(batch, optim_batch, scalars)
                    self._accumulate(scalars, phase.stage)
                    self._in_update = False
                    bar.update(1)
                    shown = {k.split("/", 1)[1]: scalars[k] for k in _SHOWN.get(phase.stage, ()) if k in scalars}
                    shown.update(self._pbar_str)
                    bar.set_postfix({k: f"{v:.3g}" for k, v in shown.items()}, refresh=False)
                    due = self.checkpoint_interval and self.update % self.checkpoint_interval == 0
                    if due or self._save_requested:
                        self._save_requested = False
                        self.save()
            self._flush(phase.stage)
            self._call("post_stage", phase)
            self.phase_index += 1
            self.phase_update = 0
            self.save()
        return True

    def _sample(self, stage: Stage) -> TensorDict:
        members = {m: shard_rows(self.buffers[m].sample(), self.dist) for m in stage.members}
        if self.annotate is not None:
            members = {m: self.annotate(m, sample) for m, sample in members.items()}
        members = {m: sample.exclude(*_BOOKKEEPING) for m, sample in members.items()}
        batch = TensorDict(members, batch_size=[])
        if self.pin_memory:  # pinned, then copied without blocking: the host goes on to the loss forward
            return batch.to(self.device, non_blocking_pin=True)
        return batch.to(self.device)

    def _update(self, stage: Stage) -> tuple[dict[str, float], TensorDictBase, TensorDictBase]:
        """One update; returns its scalars, its (collected) batch and its optimisation batch. With several ranks it
        runs :func:`~veorl_torchrl.sharding.sharded`: the noise and the batch statistics are the global batch's."""
        with sharded(self.dist.rank, self.dist.world_size):
            return self._sharded_update(stage)

    def _sharded_update(self, stage: Stage) -> tuple[dict[str, float], TensorDictBase, TensorDictBase]:
        batch = self._before_optim(self._sample(stage), collected=bool(stage.members))
        optim_batch = self._optim_batch(batch)
        data = stage.prepare(optim_batch) if stage.prepare is not None else optim_batch
        outputs: dict[str, TensorDictBase] = {}
        scalars: dict[str, float] = {}
        with _frozen_parts(self.world_model, stage.trainable):
            for index, step in enumerate(stage.steps):
                source = data if step.reads == "batch" else outputs[step.reads]
                with self.precision.autocast():
                    out = step.loss(source)
                self._call("post_loss", step.name, out)
                if index == len(stage.steps) - 1:
                    self._torchrl_post_loss(data)
                out = self._pipe("process_loss", out, source)
                # TorchRL's rule (DefaultOptimizationStepper): the entries whose names start with "loss"
                term_keys = [k for k in out.keys() if isinstance(k, str) and k.startswith("loss")]
                if not term_keys:
                    raise ValueError(
                        f"loss step {step.name!r}: {type(step.loss).__name__} returned no 'loss*' entry "
                        f"(keys: {list(out.keys())}); a stage's losses must return their terms as loss_<name>."
                    )
                loss = sum(out[k] for k in term_keys)
                optimizer = self.optimizers[step.optimizer]
                optimizer.zero_grad(set_to_none=True)
                self.precision.backward(loss)
                if self.dist.enabled:  # the mean gradient over the ranks' shares, before the clip
                    self.averager([p for group in optimizer.param_groups for p in group["params"]])
                self.precision.unscale(optimizer)  # fp16: the true gradients, for the clip and the guard
                params = [p for group in optimizer.param_groups for p in group["params"] if p.grad is not None]
                if params:
                    grad_norm = torch.nn.utils.clip_grad_norm_(params, self.grad_clip)
                else:
                    grad_norm = torch.zeros((), device=loss.device)
                # every scalar of the step read at once (one host sync on a GPU), for the guard and the logged row;
                # the loss terms as their means over the ranks, so that every rank's guard takes the same decision
                extra_keys = [
                    k for k, v in out.items() if k not in term_keys and isinstance(v, torch.Tensor) and v.numel() == 1
                ]
                values, local = read_scalars(
                    [out[k] for k in term_keys] + [loss], [grad_norm] + [out[k] for k in extra_keys]
                )
                named, total, norm = dict(zip(term_keys, values[:-1], strict=True)), values[-1], local[0]
                # stop before the step: the parameters and the last checkpoint stay those of the last good update;
                # fp16: an overflow of the scaled gradients is the scaler's to handle (the step is skipped)
                overflow = self.precision.overflowed(optimizer)
                self.guard.check(step.name, self.update + 1, {**named, "loss": total}, None if overflow else norm)
                self.precision.step(optimizer)
                outputs[step.name] = out
                extras = dict(zip(extra_keys, local[1:], strict=True))
                for key in out.keys():
                    if key in named or key in extras:
                        scalars[f"{step.name}/{key}"] = named[key] if key in named else extras[key]
                scalars[f"{step.name}/loss"] = total
                scalars[f"{step.name}/grad_norm"] = norm
                if self.precision.scaler is not None:
                    scalars[f"{step.name}/amp_skipped"] = float(overflow)
        for _, fn in stage.after_update:
            fn()
        if self.dist.enabled:  # batch-dependent state (restarted codes, counters): rank 0's, on every rank
            if self._rank0_state is None:
                self._rank0_state = rank0_state(self.modules)
            self.averager.bytes_reduced += broadcast_tensors(self._rank0_state)
        return scalars, batch, optim_batch

    # ------------------------------------------------------------------ logging
    def _accumulate(self, scalars: dict[str, float], stage: str) -> None:
        for key, value in scalars.items():
            self._pending.setdefault(key, []).append(value)
        if self.phase_update % self.log_interval == 0:
            self._flush(stage)

    def _flush(self, stage: str) -> None:
        if not self._pending and not self._pending_last:
            return
        row: dict[str, Any] = {"update": self.update, "stage": stage, "stage_update": self.stage_updates[stage]}
        for key, values in self._pending.items():
            finite = [v for v in values if math.isfinite(v)]
            row[key] = sum(finite) / len(finite) if finite else float("nan")
        for key, value in self._row_extras().items():  # the last values of TorchRL's _log
            row.setdefault(key, value)
        row["train_time_s"] = self.train_time_s
        self._logged(k for k in row if k != "stage")
        self._pending = {}
        self.history.append(row)
        if self.logger is not None:
            for key, value in row.items():
                if key != "stage" and isinstance(value, float | int):
                    self.logger.log_scalar(key, float(value), step=self.update)
