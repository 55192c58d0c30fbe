"""TorchRL's stock trainer hooks on VeoRL's offline trainer, each registered with its own ``register(trainer)``.

Each test checks the hook's observable effect: the value it logs, the learning rate it sets, the target
parameters it moves, the samples it provides. The parts are tiny: a linear regression loss on toy buffers, and a
stock ``DQNLoss`` (with target parameters) on a read-only ``TensorDictReplayBuffer`` of random transitions.
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import LazyTensorStorage, OneHot, TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter
from torchrl.modules import QValueActor
from torchrl.objectives import DQNLoss, HardUpdate, SoftUpdate
from torchrl.trainers import (
    CountFramesLog,
    EarlyStopping,
    LogScalar,
    LRSchedulerHook,
    ReplayBufferTrainer,
    TargetNetUpdaterHook,
    UTDRHook,
)

from veorl_torchrl.trainers.stages import LossStep, Phase, Stage
from veorl_torchrl.trainers.torchrl_contract import TORCHRL_HOOK_POINTS, torchrl_op
from veorl_torchrl.trainers.trainer import VeoRLTrainer

pytestmark = pytest.mark.filterwarnings("ignore:No target network updater:UserWarning")


# ---------------------------------------------------------------- toy parts
class DrawingBuffer:
    """``sample()`` draws ``x`` of shape ``[4, 3]`` from its own generator and keeps what it drew."""

    def __init__(self, seed: int = 1) -> None:
        self.generator = torch.Generator().manual_seed(seed)
        self.drawn: list[torch.Tensor] = []

    def sample(self) -> TensorDict:
        x = torch.randn(4, 3, generator=self.generator)
        self.drawn.append(x)
        return TensorDict({"x": x}, [4])


class Regression(nn.Module):
    """A linear regression of ``sum(x)``; returns its term as ``loss_mse``."""

    def __init__(self) -> None:
        super().__init__()
        self.lin = nn.Linear(3, 1)

    def forward(self, td: TensorDict) -> TensorDict:
        x = td["target", "x"]
        return TensorDict({"loss_mse": (self.lin(x).squeeze(-1) - x.sum(-1)).pow(2).mean()}, [])


class RecordingLogger:
    def __init__(self) -> None:
        self.scalars: list[tuple[str, float, int]] = []

    def log_scalar(self, name: str, value: float, step: int | None = None) -> None:
        self.scalars.append((name, value, step))


def _regression_trainer(updates=4, *, log_interval=1, buffer=None, lr=0.05, **kwargs):
    torch.manual_seed(0)
    loss = Regression()
    optimizer = torch.optim.Adam(loss.parameters(), lr=lr)
    trainer = VeoRLTrainer(
        stages={"fit": Stage("fit", [LossStep("fit", loss, "adam")], ("target",))},
        schedule=[Phase("fit", updates)],
        buffers={"target": buffer if buffer is not None else DrawingBuffer()},
        optimizers={"adam": optimizer},
        log_interval=log_interval,
        progress=False,
        **kwargs,
    )
    return trainer, loss, optimizer


def _transitions(n: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        {
            "observation": torch.randn(n, 3, generator=g),
            "action": nn.functional.one_hot(torch.randint(2, (n,), generator=g), 2),
            "next": {
                "observation": torch.randn(n, 3, generator=g),
                "reward": torch.randn(n, 1, generator=g),
                "done": torch.zeros(n, 1, dtype=torch.bool),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        [n],
    )


def _offline_buffer(n=12, batch_size=4, seed=3) -> TensorDictReplayBuffer:
    """A read-only dataset buffer as VeoRL's (TensorStorage + ImmutableDatasetWriter), with its own generator."""
    return TensorDictReplayBuffer(
        storage=TensorStorage(_transitions(n, seed)),
        writer=ImmutableDatasetWriter(),
        batch_size=batch_size,
        generator=torch.Generator().manual_seed(seed),
    )


def _dqn() -> DQNLoss:
    actor = QValueActor(nn.Linear(3, 2), in_keys=["observation"], spec=OneHot(2))
    return DQNLoss(actor, action_space="one-hot", delay_value=True)


def _dqn_trainer(updates, *, members=("target",), buffers=None, **kwargs):
    torch.manual_seed(0)
    loss = _dqn()
    optimizer = torch.optim.SGD(loss.parameters(), lr=0.5)
    prepare = (lambda batch: batch["target"]) if members else None
    trainer = VeoRLTrainer(
        stages={"q": Stage("q", [LossStep("dqn", loss, "sgd")], members, prepare=prepare)},
        schedule=[Phase("q", updates)],
        buffers=buffers if buffers is not None else ({"target": _offline_buffer()} if members else {}),
        optimizers={"sgd": optimizer},
        log_interval=1,
        progress=False,
        **kwargs,
    )
    return trainer, loss, optimizer


def _params(td) -> list[torch.Tensor]:
    return [p.detach().clone() for p in td.values(True, True)]


# ---------------------------------------------------------------- LogScalar
def test_log_scalar_logs_the_mean_and_std_of_a_batch_key_after_batch_process():
    trainer, _, _ = _regression_trainer(4)
    logger = trainer.logger = RecordingLogger()
    LogScalar(("target", "x"), "x_mean").register(trainer)
    shift = lambda batch: batch.set(("target", "x"), batch["target", "x"] + 1.0)  # noqa: E731
    trainer.register_op("batch_process", shift)  # pre_steps_log sees the processed batch
    trainer.train()
    drawn = trainer.buffers["target"].drawn
    assert [row["x_mean"] for row in trainer.history] == pytest.approx([(x + 1).mean().item() for x in drawn])
    assert [row["x_mean_std"] for row in trainer.history] == pytest.approx([x.std().item() for x in drawn])
    assert list(trainer._log_dict["x_mean"]) == [row["x_mean"] for row in trainer.history]
    logged = [(value, step) for name, value, step in logger.scalars if name == "x_mean"]
    assert logged == [(row["x_mean"], row["update"]) for row in trainer.history]


def test_torchrl_logged_values_enter_the_rows_as_their_last_value():
    trainer, _, _ = _regression_trainer(4, log_interval=2)
    LogScalar(("target", "x"), "x_mean", include_std=False).register(trainer)
    trainer.train()
    means = [x.mean().item() for x in trainer.buffers["target"].drawn]
    assert [row["x_mean"] for row in trainer.history] == pytest.approx([means[1], means[3]])  # not averaged


# ---------------------------------------------------------------- CountFramesLog
def test_count_frames_log_counts_frame_skip_frames_per_update():
    trainer, _, _ = _regression_trainer(5, log_interval=2, frame_skip=3)
    logger = trainer.logger = RecordingLogger()
    hook = CountFramesLog(frame_skip=trainer.frame_skip)
    hook.register(trainer)
    assert trainer.total_frames == 15
    trainer.train()
    assert [(r["update"], r["n_frames"]) for r in trainer.history] == [(2, 6), (4, 12), (5, 15)]
    assert [(v, s) for n, v, s in logger.scalars if n == "n_frames"] == [(6.0, 2), (12.0, 4), (15.0, 5)]
    assert hook.frame_count == trainer.collected_frames == trainer.total_frames
    assert trainer.state_dict()["modules"]["count_frames_log"] == {"frame_count": 15}


# ---------------------------------------------------------------- LRSchedulerHook
@pytest.mark.parametrize("interval", ["optim", "batch"])
def test_lr_scheduler_hook_steps_the_schedule_once_per_update(interval):
    trainer, _, optimizer = _regression_trainer(5, lr=0.1)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=2, gamma=0.5)
    LRSchedulerHook(scheduler, interval=interval).register(trainer)
    used = []
    trainer.register_op("post_loss", lambda name, out: used.append(optimizer.param_groups[0]["lr"]))
    trainer.train()
    assert used == pytest.approx([0.1, 0.1, 0.05, 0.05, 0.025])  # the rate each update stepped with
    assert optimizer.param_groups[0]["lr"] == pytest.approx(0.1 * 0.5 ** (5 // 2))
    assert trainer.state_dict()["modules"]["lr_scheduler"]["last_optim_count"] == 5


# ---------------------------------------------------------------- UTDRHook
def _lazy_buffer(n: int) -> TensorDictReplayBuffer:
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(2 * n), batch_size=4)
    buffer.extend(TensorDict({"x": torch.randn(n, 3)}, [n]))
    return buffer


@pytest.mark.parametrize(
    ("make", "stored"),
    [
        (lambda: TensorDictReplayBuffer(storage=TensorStorage(TensorDict({"x": torch.randn(10, 3)}, [10])),
                                        writer=ImmutableDatasetWriter(), batch_size=4), 10),
        (lambda: _lazy_buffer(6), 6),
    ],
    ids=["read-only dataset", "written buffer"],
)  # fmt: skip
def test_utdr_hook_logs_sampled_over_stored_frames(make, stored):
    trainer, _, _ = _regression_trainer(4, buffer=make())
    UTDRHook(trainer).register(trainer)
    trainer.train()
    # pre_steps_log of update k: k - 1 updates of 4 frames were done
    assert [r["utd_ratio"] for r in trainer.history] == pytest.approx([4 * k / stored for k in range(4)])
    assert [r["update_count"] for r in trainer.history] == [0, 1, 2, 3]
    assert {r["write_count"] for r in trainer.history} == {stored}


# ---------------------------------------------------------------- ReplayBufferTrainer
class PriorityRecordingBuffer(TensorDictReplayBuffer):
    """Keeps what ``update_tensordict_priority`` receives (a prioritised sampler needs a C++ extension that this
    torchrl build lacks)."""

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.priority_updates: list[TensorDict] = []

    def update_tensordict_priority(self, data) -> None:
        self.priority_updates.append(data.detach().clone())


def test_replay_buffer_trainer_provides_the_batches_of_a_stage_without_members():
    rb = PriorityRecordingBuffer(storage=LazyTensorStorage(16), batch_size=8)
    rb.extend(_transitions(16, seed=5))
    trainer, loss, _ = _dqn_trainer(3, members=())
    ReplayBufferTrainer(rb).register(trainer)
    UTDRHook(trainer).register(trainer)
    seen = []
    trainer.register_op("post_optim_log", torchrl_op(lambda batch: seen.append(batch.clone()) or None))
    trainer.train()
    assert len(seen) == 3 and len(rb) == 16 and rb.write_count == 16  # sampled 3 times, nothing written
    stored = rb.storage.get(torch.arange(16))
    for batch, update in zip(seen, rb.priority_updates, strict=True):
        assert batch.batch_size == torch.Size([8])
        assert torch.equal(batch["observation"], stored["observation"][batch["index"]])  # a sample of rb
        # update_priority (TorchRL's post_loss) received the loss's input, with the td_error the loss wrote
        assert torch.equal(update["index"], batch["index"]) and torch.equal(update["td_error"], batch["td_error"])
        assert update["td_error"].abs().sum() > 0
    assert trainer.replay_buffer.buffer is rb  # what UTDRHook reads
    assert [r["utd_ratio"] for r in trainer.history] == pytest.approx([0.0, 0.5, 1.0])
    assert "dqn/loss" in trainer.history[0]  # DQNLoss's single "loss" term (TorchRL's "loss*" rule)


def test_replay_buffer_trainer_is_refused_where_a_stage_samples_members():
    trainer, _, _ = _regression_trainer(2)
    with pytest.raises(ValueError, match=r"stage 'fit' samples \['target'\].*members=\(\)"):
        ReplayBufferTrainer(_lazy_buffer(6)).register(trainer)


# ---------------------------------------------------------------- TargetNetUpdaterHook
def test_target_net_updater_hook_soft_update_moves_the_target_by_eps():
    trainer, loss, _ = _dqn_trainer(4)
    TargetNetUpdaterHook(SoftUpdate(loss, eps=0.75)).register(trainer, "soft_update")
    before: dict[str, list] = {}
    checks = []

    def snapshot():  # post_optim: the source after this update's step, the target before post_steps
        before.update(source=_params(loss.value_network_params), target=_params(loss.target_value_network_params))

    def check(batch):  # post_steps_log, after TargetNetUpdaterHook (post_steps)
        after = _params(loss.target_value_network_params)
        expected = [0.75 * t + 0.25 * s for t, s in zip(before["target"], before["source"], strict=True)]
        moved = any(not torch.equal(a, t) for a, t in zip(after, before["target"], strict=True))
        checks.append(moved and all(torch.allclose(a, e) for a, e in zip(after, expected, strict=True)))

    trainer.register_op("post_optim", snapshot)
    trainer.register_op("post_steps_log", check)
    trainer.train()
    assert checks == [True] * 4


def test_target_net_updater_hook_hard_update_copies_at_the_interval():
    trainer, loss, _ = _dqn_trainer(7)
    TargetNetUpdaterHook(HardUpdate(loss, value_network_update_interval=3)).register(trainer, "hard_update")
    copied = []

    def check(batch):
        source, target = _params(loss.value_network_params), _params(loss.target_value_network_params)
        copied.append(all(torch.equal(s, t) for s, t in zip(source, target, strict=True)))

    trainer.register_op("post_steps_log", check)
    trainer.train()
    assert copied == [False, False, True, False, False, True, False]


# ---------------------------------------------------------------- checkpoints
def _hooked_run(path, *, stop_after=None):
    """A DQN on a ReplayBufferTrainer's buffer with a step schedule, a frame counter and a hard target update."""
    torch.manual_seed(0)
    loss = _dqn()
    optimizer = torch.optim.SGD(loss.parameters(), lr=0.5)
    updater = HardUpdate(loss, value_network_update_interval=3)
    trainer = VeoRLTrainer(
        stages={"q": Stage("q", [LossStep("dqn", loss, "sgd")], ())},
        schedule=[Phase("q", 4), Phase("q", 3)],
        buffers={},
        optimizers={"sgd": optimizer},
        log_interval=2,
        checkpoint_path=path,
        stop_after=stop_after,
        progress=False,
        target_net_updater=updater,
        frame_skip=2,
    )
    trainer.register_module("loss", loss)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(16), batch_size=8)
    rb.extend(_transitions(16, seed=7))
    ReplayBufferTrainer(rb).register(trainer)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=2, gamma=0.5)
    LRSchedulerHook(scheduler).register(trainer)
    frames = CountFramesLog(frame_skip=2)
    frames.register(trainer)
    # the replay sample is the optimisation batch (the collected batch of a stage without members is empty)
    trainer.register_op("post_optim_log", LogScalar(("next", "reward"), "reward"))
    TargetNetUpdaterHook(updater).register(trainer, "target_updater")
    return SimpleNamespace(
        trainer=trainer, loss=loss, optimizer=optimizer, scheduler=scheduler, frames=frames, updater=updater
    )


def _all_params(loss: DQNLoss) -> list[torch.Tensor]:
    return _params(loss.value_network_params) + _params(loss.target_value_network_params)


def test_checkpoint_round_trip_keeps_the_hooks_state(tmp_path):
    first = _hooked_run(tmp_path / "checkpoint.pt", stop_after=5)  # in the second phase, mid hard-update period
    assert first.trainer.train() is False
    resumed = _hooked_run(tmp_path / "checkpoint.pt")
    assert resumed.trainer.resume() is True
    assert (resumed.frames.frame_count, resumed.updater.counter, resumed.trainer.collected_frames) == (10, 2, 10)
    assert resumed.trainer.train() is True
    straight = _hooked_run(None)
    assert straight.trainer.train() is True

    a, b = resumed, straight
    assert all(torch.equal(pa, pb) for pa, pb in zip(_all_params(a.loss), _all_params(b.loss), strict=True))
    assert a.optimizer.param_groups[0]["lr"] == b.optimizer.param_groups[0]["lr"] == pytest.approx(0.5 * 0.5**3)
    assert a.scheduler.state_dict() == b.scheduler.state_dict()
    assert a.frames.frame_count == b.frames.frame_count == a.trainer.collected_frames == 14
    assert a.updater.counter == b.updater.counter == 1
    rows = lambda run: [{k: v for k, v in r.items() if k != "train_time_s"} for r in run.trainer.history]  # noqa: E731
    assert rows(a) == rows(b)
    assert {"reward", "reward_std", "n_frames", "dqn/loss"} <= set(a.trainer.history[-1])


# ---------------------------------------------------------------- EarlyStopping, order and conventions
def test_early_stopping_stops_at_the_next_update_with_a_checkpoint(tmp_path):
    trainer, _, _ = _regression_trainer(6, checkpoint_path=tmp_path / "checkpoint.pt")
    trainer.register_op("post_optim_log", lambda scalars: {"plateau": 1.0})
    hook = EarlyStopping(monitor="plateau", mode="min", patience=2, wait_for=0)
    hook.register(trainer)
    assert trainer.train() is False
    assert trainer.update == 3 and "did not improve for 2 frames" in trainer.stopped_because
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=True)["position"]["update"] == 3


def test_every_torchrl_point_runs_once_per_update_in_torchrl_order():
    trainer, loss, _ = _regression_trainer(2)
    events = []

    def note(name, returns=None):
        def op(*args):
            events.append((name, trainer.update, tuple(type(a).__name__ for a in args)))
            return returns

        return torchrl_op(op)

    for dest in TORCHRL_HOOK_POINTS:
        if dest != "optimizer":
            trainer.register_op(dest, note(dest, {f"{dest}_ran": 1.0} if dest.endswith("_log") else None))
    trainer.train()
    td, none = ("TensorDict",), ()
    update = lambda n: [  # noqa: E731
        ("batch_process", n - 1, td),
        ("pre_steps_log", n - 1, td),
        ("pre_optim_steps", n - 1, none),
        ("pre_epoch_log", n - 1, td),
        ("pre_epoch", n - 1, td),
        ("process_optim_batch", n - 1, td),
        ("post_loss", n - 1, td),
        ("process_loss", n - 1, ("TensorDict", "TensorDict")),
        ("post_optim", n, none),
        ("post_optim_log", n, td),
        ("post_epoch_log", n, td),
        ("post_epoch", n, none),
        ("post_optim_complete_log", n, ("int", "TensorDict")),
        ("post_steps", n, none),
        ("post_steps_log", n, td),
    ]
    assert events == [("setup", 0, none), *update(1), *update(2), ("shutdown", 2, none)]
    assert all(trainer.history[-1][f"{d}_ran"] == 1.0 for d in TORCHRL_HOOK_POINTS if d.endswith("_log"))


def test_process_loss_replaces_the_losses_before_backward():
    trainer, loss, _ = _regression_trainer(3)
    before = [p.detach().clone() for p in loss.parameters()]
    trainer.register_op("process_loss", lambda source, out: out.apply(lambda t: t * 0.0))
    trainer.train()
    assert all(torch.equal(p, b) for p, b in zip(loss.parameters(), before, strict=True))  # zero gradients
    assert all(row["fit/loss"] == 0.0 for row in trainer.history)


def test_the_optimizer_point_is_refused_with_the_fix():
    trainer, _, _ = _regression_trainer(1)
    with pytest.raises(ValueError, match=r"dest='optimizer' is not supported.*LossStep.*LRSchedulerHook"):
        trainer.register_op("optimizer", lambda *args: None)
    with pytest.raises(ValueError, match=r"dest='post_step'; expected one of .*'pre_steps_log'"):
        trainer.register_op("post_step", lambda: None)


def test_attributes_the_stock_hooks_read():
    trainer, loss, optimizer = _regression_trainer(3, frame_skip=2)
    assert trainer.collector is None and trainer._optim_count == 0 and trainer.total_frames == 6
    assert trainer.loss_module is loss and trainer.optimizer is optimizer
    trainer.train()
    assert trainer._optim_count == trainer.update == 3 and trainer.collected_frames == 6
    assert len(trainer._log_dict["fit/loss"]) == 3 and all(math.isfinite(v) for v in trainer._log_dict["fit/loss"])
    trainer.register_module("count", CountFramesLog(1))
    with pytest.raises(RuntimeError, match="already registered"):  # TorchRL raises a RuntimeError here
        trainer.register_module("count", CountFramesLog(1))
