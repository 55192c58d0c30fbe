"""TorchRL's trainer hook contract, kept by VeoRL's offline trainer so that TorchRL's stock hooks work on it.

:class:`~veorl_torchrl.trainers.trainer.VeoRLTrainer` does not subclass ``torchrl.trainers.Trainer``: that class
iterates a collector and steps one loss with one optimizer, while a VeoRL update runs a stage of several losses
and optimizers and must resume exactly mid-stage. It keeps the Trainer's hook contract instead (this module):
every destination of ``Trainer.register_op`` with TorchRL's calling conventions, TorchRL's ``_log``, and the
attributes the stock hooks read. A stock hook is used unchanged, with its own ``register(trainer)``.

**One update is one TorchRL iteration with one optimisation step** (``optim_steps_per_batch = num_epochs = 1``):

1. the stage's members are sampled from the trainer's buffers: the iteration's batch,
   ``TensorDict({member: sample}, batch_size=[])``. A stage with no members samples nothing (an empty
   TensorDict) and runs no ``batch_process`` op, as TorchRL skips it when its collector yields no batch;
2. ``batch_process(batch) -> batch``, then ``collected_frames += batch.numel() * frame_skip`` (TorchRL's count);
3. ``pre_steps_log(batch)``, ``pre_optim_steps()``, ``pre_epoch_log(batch)``, ``pre_epoch(batch) -> batch``;
4. ``process_optim_batch(batch) -> batch``: the optimisation batch (``ReplayBufferTrainer.sample`` replaces it
   with a sample of its own buffer); the stage's ``prepare`` turns it into the losses' input;
5. for each loss step: forward, VeoRL's ``post_loss(step_name, out)``, ``process_loss(input, out) -> out``,
   backward, clip, optimizer step; TorchRL's ``post_loss(input)`` runs once, after the last step's forward;
6. the counters move on (``update``, which is TorchRL's ``_optim_count``), then ``post_optim()``,
   ``post_optim_log`` (see below), ``post_epoch_log(batch)``, ``post_epoch()``,
   ``post_optim_complete_log(optim_steps, losses)``, ``post_steps()``, ``post_steps_log(batch)``.

Ops that return a TensorDict replace the batch (the others leave it), as in TorchRL. The ``*_log`` ops return
a dict of scalars (with an optional ``"log_pbar"``) that goes to :meth:`TorchRLContract._log`.

**Two points have two conventions.** ``post_loss`` and ``post_optim_log`` existed in VeoRL before, with
``post_loss(step_name, out)`` once per loss step and ``post_optim_log(scalars) -> dict`` (the dict joins the
update's scalars, averaged into the history rows). An op follows TorchRL's convention instead
(``post_loss(batch)``, ``post_optim_log(batch) -> dict`` logged through ``_log``) when it is a
``torchrl.trainers.TrainerHookBase`` (or a method of one, e.g. ``ReplayBufferTrainer.update_priority``), or
when it is wrapped with :func:`torchrl_op`.

**Frames offline.** Nothing is collected, so TorchRL's count gives the batch of each update (``batch_size=[]``)
one frame: ``collected_frames = updates * frame_skip`` (``frame_skip = 1`` by default) and ``total_frames`` is the
schedule's updates times ``frame_skip``; this is also how TorchRL's own offline trainers count (a
pseudo-collector of one-element batches; ``OfflineToOnlineTrainer`` steps by updates). So ``CountFramesLog``
and the hooks that read ``collected_frames`` (``EarlyStopping(patience=, wait_for=)``,
``EvaluatorHook(every_frames=)``) count updates. The data side is
``trainer.replay_buffer`` (the ``target`` buffer by default): its ``write_count`` is the number of frames it
holds (:class:`OfflineBuffer`), so ``UTDRHook``'s ``utd_ratio`` is the number of passes over the target data.

**Logging.** ``_log`` appends each value to ``_log_dict`` (the last :data:`LOG_DICT_LENGTH` per key, as do the
update's own scalars) and, for scalars, keeps the last value; history rows (and the logger, at step ``update``)
get these last values next to the means of the update scalars, every ``log_interval`` updates.

**ReplayBufferTrainer.** Its ``sample`` (``process_optim_batch``) replaces the batch of every update, its
``extend`` (``batch_process``) writes the collected batch into its buffer and ``update_priority`` (TorchRL's
``post_loss``) gets the losses' input. Offline it fits a trainer whose stages all have ``members=()``: they
collect nothing (no ``extend``), read its samples, and update its priorities; registering its ``extend`` where a
stage samples members is refused. Its state (the buffer, storage included) goes into every checkpoint;
``iterate=True`` does not resume exactly (its iterator is not in its state). On such stages the collected batch
is empty, so hooks that read batch keys (``LogScalar``) go at ``post_optim_log``, which gets the sample.

**What does not work offline.** ``register_op("optimizer", ...)`` is refused: each loss step backpropagates and
steps its own optimizer (``LossStep.optimizer``, clipped to ``grad_clip``), and TorchRL deprecates that point
(``OptimizerHook``) for ``OptimizationStepper``. ``UpdateWeights`` needs a collector to send weights to (there is
none). ``BatchSubSampler`` needs a flat ``[B]`` or ``[B, T]`` batch: it fails on VeoRL's batch of members
(``batch_size=[]``) and works on a ``ReplayBufferTrainer`` sample.
"""

from __future__ import annotations

import contextlib
import functools
import numbers
from collections import defaultdict, deque
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.trainers import ReplayBufferTrainer, TrainerHookBase

from veorl_torchrl.trainers.checkpoint import load_checkpoint

__all__ = [
    "HOOK_POINTS",
    "LOG_DICT_LENGTH",
    "TORCHRL_HOOK_POINTS",
    "ModuleAlreadyRegistered",
    "OfflineBuffer",
    "TorchRLContract",
    "torchrl_op",
    "uses_torchrl_convention",
]

# VeoRL's own hook points (pre_stage/post_stage are VeoRL's; the others are TorchRL names too).
HOOK_POINTS = (
    "setup",
    "pre_stage",
    "batch_process",
    "post_loss",
    "post_optim",
    "post_optim_log",
    "post_stage",
    "shutdown",
)
# Every destination of torchrl.trainers.Trainer.register_op (0.15).
TORCHRL_HOOK_POINTS = (
    "batch_process",
    "pre_optim_steps",
    "process_optim_batch",
    "post_loss",
    "process_loss",
    "optimizer",
    "post_steps",
    "post_optim",
    "pre_steps_log",
    "post_steps_log",
    "post_optim_log",
    "pre_epoch_log",
    "post_epoch_log",
    "post_optim_complete_log",
    "pre_epoch",
    "post_epoch",
    "setup",
    "shutdown",
)
_REFUSED = {
    "optimizer": (
        "each loss step backpropagates and steps its own optimizer (LossStep.optimizer, gradients clipped to "
        "grad_clip), and TorchRL deprecates this point in favour of OptimizationStepper. Fix: name the optimizer "
        "in the stage's LossStep (and its learning-rate schedule with torchrl.trainers.LRSchedulerHook)"
    )
}
# Where ops with TorchRL's convention go at the points whose VeoRL convention differs.
_TORCHRL_STYLE = {"post_loss": "post_loss:torchrl", "post_optim_log": "post_optim_log:torchrl"}
OP_LISTS = tuple(dict.fromkeys((*HOOK_POINTS, *TORCHRL_HOOK_POINTS, *_TORCHRL_STYLE.values())))
LOG_DICT_LENGTH = 10_000
_TORCHRL_CONVENTION = "_veorl_torchrl_convention"


class ModuleAlreadyRegistered(ValueError, RuntimeError):
    """``register_module`` with a name in use (a ValueError, and a RuntimeError as TorchRL raises)."""


def torchrl_op(op: Callable) -> Callable:
    """``op`` marked to follow TorchRL's convention at ``post_loss`` (``op(batch)``) and ``post_optim_log``
    (``op(batch) -> dict``, logged through ``_log``); needed only for plain functions (TorchRL's hook objects
    are recognised)."""

    @functools.wraps(op)
    def wrapped(*args, **kwargs):
        return op(*args, **kwargs)

    setattr(wrapped, _TORCHRL_CONVENTION, True)
    return wrapped


def uses_torchrl_convention(op: Callable) -> bool:
    """True for a TorchRL ``TrainerHookBase``, a method of one, or an op wrapped with :func:`torchrl_op`."""
    if getattr(op, _TORCHRL_CONVENTION, False):
        return True
    return isinstance(getattr(op, "__self__", op), TrainerHookBase)


def _scalar(value: Any) -> float | None:
    """``value`` as a float when it is a number or a one-element tensor, else None."""
    if isinstance(value, numbers.Real):  # also bools and numpy scalars
        return float(value)
    if isinstance(value, torch.Tensor) and value.numel() == 1:
        return float(value.detach())
    return None


class OfflineBuffer:
    """``trainer.replay_buffer``: a view of one of the trainer's buffers whose ``write_count`` is the number of
    frames written to it, or, for a read-only dataset (TorchRL's ``ImmutableDatasetWriter`` keeps no count), the
    number it holds. Other attributes are the buffer's (``.buffer`` is the buffer itself)."""

    def __init__(self, buffer: Any) -> None:
        self.buffer = buffer

    @property
    def write_count(self) -> int:
        try:
            count = self.buffer.write_count
        except AttributeError:
            count = 0
        count = int(count() if callable(count) else count)
        return count or len(self.buffer)

    @property
    def batch_size(self) -> int | None:
        return getattr(self.buffer, "batch_size", None)

    def __len__(self) -> int:
        return len(self.buffer)

    def __getattr__(self, name: str) -> Any:
        if name == "buffer":
            raise AttributeError(name)
        return getattr(self.buffer, name)


class TorchRLContract:
    """The TorchRL side of :class:`~veorl_torchrl.trainers.trainer.VeoRLTrainer` (a mixin; see the module doc).

    Attributes read by TorchRL's stock hooks: ``collected_frames``, ``total_frames``, ``frame_skip``,
    ``_optim_count`` (= ``update``), ``replay_buffer`` (an :class:`OfflineBuffer` or None), ``collector``
    (None: there is none), ``logger``, ``_log_dict``, ``_last_log`` (frames at each key's last logged row),
    ``_stop_training``, ``optimizer`` (the only optimizer, else None; see ``optimizers``), ``loss_module`` (the
    only loss module, else an ``nn.ModuleDict`` of them by step name) and ``_modules`` (what
    ``register_module`` registered).
    """

    # set by the trainer
    stages: dict
    schedule: list
    buffers: dict
    optimizers: dict
    modules: dict
    update: int
    progress: bool
    config: dict | None
    grad_clip: float
    _ops: dict[str, list[tuple[Callable, dict]]]
    _stop_reason: str | None
    _in_update: bool

    optim_steps_per_batch = 1
    num_epochs = 1
    async_collection = False
    learner_backend = "local"
    optimization_stepper = None
    clip_grad_norm = True
    collector = None

    def _init_torchrl(self, *, frame_skip: int, replay_buffer: Any, target_net_updater: Any) -> None:
        if isinstance(frame_skip, bool) or not isinstance(frame_skip, int) or frame_skip < 1:
            raise ValueError(f"VeoRLTrainer: frame_skip={frame_skip!r}; expected an integer >= 1 (frames per update).")
        self.frame_skip = frame_skip
        self.collected_frames = 0
        self._log_dict: defaultdict[str, deque] = defaultdict(functools.partial(deque, maxlen=LOG_DICT_LENGTH))
        self._last_log: dict[str, int] = {}
        self._pending_last: dict[str, float] = {}
        self._pbar_str: dict[str, float] = {}
        self._save_requested = False
        if replay_buffer is None and "target" in self.buffers:
            replay_buffer = self.buffers["target"]
        elif replay_buffer is None and len(self.buffers) == 1:
            replay_buffer = next(iter(self.buffers.values()))
        self.replay_buffer = OfflineBuffer(replay_buffer) if replay_buffer is not None else None
        self.target_net_updater = target_net_updater
        if target_net_updater is not None:
            self.register_module("target_net_updater", target_net_updater)

    # ------------------------------------------------------------------ registration
    def register_op(self, dest: str, op: Callable, **kwargs) -> None:
        """Add ``op`` at ``dest``: one of VeoRL's :data:`HOOK_POINTS` or TorchRL's :data:`TORCHRL_HOOK_POINTS`
        (except ``"optimizer"``), called with ``kwargs`` (the module doc gives each point's convention)."""
        if dest in _REFUSED:
            raise ValueError(f"register_op: dest={dest!r} is not supported by VeoRLTrainer: {_REFUSED[dest]}.")
        if dest not in HOOK_POINTS and dest not in TORCHRL_HOOK_POINTS:
            extra = [d for d in TORCHRL_HOOK_POINTS if d not in HOOK_POINTS and d not in _REFUSED]
            raise ValueError(f"register_op: dest={dest!r}; expected one of {list(HOOK_POINTS)} or TorchRL's {extra}.")
        if dest == "batch_process" and getattr(op, "__func__", None) is ReplayBufferTrainer.extend:
            self._check_replay_buffer_trainer()
        if dest == "process_optim_batch" and getattr(op, "__func__", None) is ReplayBufferTrainer.sample:
            if self.replay_buffer is None:  # the buffer the updates sample (UTDRHook reads it)
                self.replay_buffer = OfflineBuffer(op.__self__.replay_buffer)
        if dest in _TORCHRL_STYLE and uses_torchrl_convention(op):
            dest = _TORCHRL_STYLE[dest]
        self._ops[dest].append((op, kwargs))

    register_hook = register_op

    def register_module(self, name: str, module: Any) -> None:
        """Include ``module``'s state dict in checkpoints under ``name`` (anything with ``state_dict`` and
        ``load_state_dict``, as TorchRL's stateful hooks)."""
        if name in self.modules:
            raise ModuleAlreadyRegistered(f"register_module: a module named {name!r} is already registered.")
        self.modules[name] = module

    def _check_replay_buffer_trainer(self) -> None:
        sampling = [(p.stage, self.stages[p.stage].members) for p in self.schedule if self.stages[p.stage].members]
        if sampling:
            stage, members = sampling[0]
            raise ValueError(
                f"register_op('batch_process', ReplayBufferTrainer.extend): stage {stage!r} samples {list(members)} "
                "from the trainer's buffers; extend would write that batch into its buffer, while its sample "
                "(process_optim_batch) would replace every stage's batch. Fix: use it on a trainer whose "
                "stages all have members=() (they read its samples), or give the buffer to buffers= and name it in "
                "a stage's members."
            )

    # ------------------------------------------------------------------ attributes the stock hooks read
    @property
    def _optim_count(self) -> int:
        return self.update

    @property
    def _modules(self) -> dict:
        return self.modules

    @property
    def _stop_training(self) -> bool:
        return self._stop_reason is not None

    @property
    def total_frames(self) -> int:
        return sum(p.updates for p in self.schedule) * self.frame_skip

    @property
    def checkpoint_step(self) -> int:
        return self.collected_frames

    @property
    def clip_norm(self) -> float:
        return self.grad_clip

    @property
    def optimizer(self) -> torch.optim.Optimizer | None:
        return next(iter(self.optimizers.values())) if len(self.optimizers) == 1 else None

    @property
    def loss_module(self) -> nn.Module | None:
        losses: dict[str, nn.Module] = {}
        for stage in self.stages.values():
            for step in stage.steps:
                if not any(step.loss is loss for loss in losses.values()):
                    losses[step.name if step.name not in losses else f"{stage.name}_{step.name}"] = step.loss
        if len(losses) <= 1:
            return next(iter(losses.values()), None)
        return nn.ModuleDict(losses)

    # ------------------------------------------------------------------ checkpoints (TorchRL's entry points)
    def save_trainer(self, force_save: bool = False) -> None:
        """Write a checkpoint (VeoRL's format; ``force_save`` does not matter, a call always writes one): now
        between updates, at the end of the update when called from a hook inside one."""
        if self._in_update:
            self._save_requested = True
        else:
            self.save()

    def load_from_file(self, file: str | Path, **kwargs) -> TorchRLContract:
        """Load a checkpoint written by this trainer (checked against its config); returns the trainer."""
        if kwargs:
            raise TypeError(
                f"load_from_file: got {sorted(kwargs)}; VeoRL checkpoints always load with torch.load("
                "weights_only=True, map_location='cpu'). Fix: call load_from_file(file)."
            )
        self.load_state_dict(load_checkpoint(file, self.config))
        return self

    @contextlib.contextmanager
    def stop_on_signal(self, signals=None) -> Iterator[None]:
        """TorchRL's context for ``train()``: VeoRL's ``train`` already stops at the next update boundary, with
        a checkpoint, on SIGINT/SIGTERM, so this adds nothing."""
        yield

    def torchrl_state(self) -> dict[str, Any]:
        return {
            "collected_frames": int(self.collected_frames),
            "last_log": dict(self._last_log),
            "pending_last": dict(self._pending_last),
        }

    def load_torchrl_state(self, state: dict[str, Any] | None) -> None:
        state = state or {}
        self.collected_frames = int(state.get("collected_frames", self.update * self.frame_skip))
        self._last_log = dict(state.get("last_log", {}))
        self._pending_last = dict(state.get("pending_last", {}))

    # ------------------------------------------------------------------ calling the ops
    def _pipe(self, dest: str, batch: TensorDictBase, *extra) -> TensorDictBase:
        """Run ``dest``'s ops as ``op(*extra, batch)`` in turn; an op that returns a TensorDict replaces
        ``batch`` (``process_loss`` passes the losses' input as ``extra`` and their output as ``batch``)."""
        for op, kwargs in self._ops[dest]:
            out = op(*extra, batch, **kwargs)
            if isinstance(out, TensorDictBase):
                batch = out
        return batch

    def _log_ops(self, dest: str, *args) -> None:
        for op, kwargs in self._ops[dest]:
            result = op(*args, **kwargs)
            if result is not None:
                self._log(**result)

    def _log(self, log_pbar: bool = False, **kwargs) -> None:
        """TorchRL's ``Trainer._log``: keep each value in ``_log_dict``; scalars go to the next history row (the
        last value) and, with ``log_pbar``, to the progress bar."""
        for key, item in kwargs.items():
            self._log_dict[key].append(item)
            value = _scalar(item)
            if value is None:
                continue
            self._pending_last[key] = value
            if log_pbar:
                self._pbar_str[key] = value

    def _before_optim(self, batch: TensorDictBase, *, collected: bool) -> TensorDictBase:
        """Steps 2-4 of an update: the collected batch's hooks, then the optimisation batch."""
        if collected:
            batch = self._pipe("batch_process", batch)
        mask = batch.get(("collector", "mask"), None)
        frames = int(mask.sum()) if mask is not None else batch.numel()
        self.collected_frames += frames * self.frame_skip
        self._log_ops("pre_steps_log", batch)
        self._run_ops("pre_optim_steps")
        self._log_ops("pre_epoch_log", batch)
        return self._pipe("pre_epoch", batch)

    def _torchrl_post_loss(self, data: TensorDictBase) -> None:
        """TorchRL's ``post_loss(batch)`` ops, on the losses' input (where a loss writes e.g. its td_error)."""
        self._pipe(_TORCHRL_STYLE["post_loss"], data)

    def _optim_batch(self, batch: TensorDictBase) -> TensorDictBase:
        try:
            return self._pipe("process_optim_batch", batch)
        except StopIteration:  # an iterating ReplayBufferTrainer finished a pass; it has restarted its iterator
            return self._pipe("process_optim_batch", batch)

    def _run_ops(self, dest: str) -> None:
        """Call ``dest``'s ops with no argument (their keyword arguments only)."""
        for op, kwargs in self._ops[dest]:
            op(**kwargs)

    def _after_optim(self, batch: TensorDictBase, optim_batch: TensorDictBase, scalars: dict[str, float]) -> None:
        """Step 6 of an update, after ``post_optim`` and VeoRL's ``post_optim_log``."""
        self._remember(scalars)
        self._log_ops(_TORCHRL_STYLE["post_optim_log"], optim_batch)
        self._log_ops("post_epoch_log", batch)
        self._run_ops("post_epoch")
        if self._ops["post_optim_complete_log"]:
            losses = TensorDict({k: torch.tensor(v) for k, v in scalars.items()}, batch_size=[])
            self._log_ops("post_optim_complete_log", self._optim_count, losses)
        self._run_ops("post_steps")
        self._log_ops("post_steps_log", batch)

    def _row_extras(self) -> dict[str, float]:
        """The last values logged through ``_log`` since the last row (then forgotten)."""
        extras, self._pending_last = self._pending_last, {}
        return extras

    def _logged(self, keys) -> None:
        for key in keys:
            self._last_log[key] = self.collected_frames

    def _remember(self, scalars: dict[str, float]) -> None:
        """Keep an update's own scalars in ``_log_dict`` too (``EarlyStopping`` may monitor a loss)."""
        for key, value in scalars.items():
            self._log_dict[key].append(value)
