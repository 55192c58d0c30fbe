"""Tests of the stage schedules (veorl_torchrl.trainers.stages) and the offline trainer (trainers.trainer).

The trainer runs here on toy parts: buffers that draw from their own ``torch.Generator``, tiny linear losses and
Adam optimizers; no env, no dataset. ``Stage.trainable`` is checked on a real tiny world model.
"""

from __future__ import annotations

import math
import os
import signal
from types import SimpleNamespace

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from veorl_torchrl.testing import tiny_world_model
from veorl_torchrl.trainers.checkpoint import CheckpointMismatch, load_checkpoint
from veorl_torchrl.trainers.stages import HandOver, LossStep, Phase, Stage, first_phase_of, make_schedule
from veorl_torchrl.trainers.trainer import HOOK_POINTS, VeoRLTrainer


# ---------------------------------------------------------------- schedules
def test_sequential_schedule():
    assert make_schedule("sequential", ban_updates=3, world_model_updates=4, policy_updates=5) == [
        Phase("ban", 3),
        Phase("world_model", 4),
        Phase("policy", 5),
    ]
    # rounds do not matter for it, and stages with 0 updates are left out
    assert make_schedule("sequential", ban_updates=0, world_model_updates=4, policy_updates=5, rounds=3) == [
        Phase("world_model", 4),
        Phase("policy", 5),
    ]
    assert make_schedule("sequential", ban_updates=0, world_model_updates=0, policy_updates=0) == []


def test_alternating_schedule():
    assert make_schedule("alternating", ban_updates=4, world_model_updates=6, policy_updates=5, rounds=2) == [
        Phase("ban", 2),
        Phase("world_model", 3),
        Phase("ban", 2),
        Phase("world_model", 3),
        Phase("policy", 5),
    ]
    assert make_schedule("alternating", ban_updates=0, world_model_updates=6, policy_updates=0, rounds=2) == [
        Phase("world_model", 3),
        Phase("world_model", 3),
    ]
    assert make_schedule("alternating", ban_updates=2, world_model_updates=2, policy_updates=1, rounds=1) == [
        Phase("ban", 2),
        Phase("world_model", 2),
        Phase("policy", 1),
    ]


def test_schedule_errors_name_the_argument():
    with pytest.raises(ValueError, match=r"kind='random'; expected 'sequential' or 'alternating'"):
        make_schedule("random", ban_updates=1, world_model_updates=1, policy_updates=1)
    with pytest.raises(ValueError, match=r"ban_updates=5 is not a multiple of rounds=2"):
        make_schedule("alternating", ban_updates=5, world_model_updates=4, policy_updates=1, rounds=2)
    with pytest.raises(ValueError, match=r"world_model_updates=7 is not a multiple of rounds=2"):
        make_schedule("alternating", ban_updates=4, world_model_updates=7, policy_updates=1, rounds=2)
    with pytest.raises(ValueError, match=r"rounds=0; expected >= 1"):
        make_schedule("alternating", ban_updates=4, world_model_updates=4, policy_updates=1, rounds=0)


def test_first_phase_of():
    schedule = make_schedule("alternating", ban_updates=4, world_model_updates=6, policy_updates=5, rounds=2)
    assert first_phase_of(schedule, "ban") == 0
    assert first_phase_of(schedule, "world_model") == 1
    assert first_phase_of(schedule, "policy") == 4
    assert first_phase_of(schedule[1:2], "ban") is None


# ---------------------------------------------------------------- toy parts
class ToyBuffer:
    """A replay-buffer stand-in: ``sample()`` draws ``x`` of shape ``[4, 3]`` from its own generator."""

    def __init__(self, seed: int, width: int = 3) -> None:
        self.generator = torch.Generator().manual_seed(seed)
        self.width, self.samples = width, 0

    def sample(self) -> TensorDict:
        self.samples += 1
        x = torch.randn(4, self.width, generator=self.generator)
        return TensorDict({"x": x, "index": torch.arange(4)}, [4])


class ToyLoss(nn.Module):
    """A linear regression of ``sum(x)`` (plus noise from the global torch RNG) with a small weight penalty."""

    def __init__(self, member: str = "target") -> None:
        super().__init__()
        self.lin = nn.Linear(3, 1)
        self.member = member
        self.inputs: list[TensorDict] = []

    def forward(self, td: TensorDict) -> TensorDict:
        self.inputs.append(td)
        x = td[self.member, "x"]
        pred = self.lin(x).squeeze(-1)
        target = 3.0 * x.sum(-1) + 0.1 * torch.randn(x.shape[0])
        return TensorDict(
            {
                "loss_mse": (pred - target).pow(2).mean(),
                "loss_reg": 0.01 * self.lin.weight.pow(2).sum(),
                "diag": pred.detach().mean(),
                "pred": pred.detach(),  # not a scalar: not logged
            },
            [],
        )


def _build(tmp_path=None, *, schedule=None, log_interval=2, stop_after=None, config=None, **kwargs):
    """Two stages (``first`` on the target buffer, ``second`` on target + source), each with its own Adam."""
    torch.manual_seed(0)
    target, source = ToyBuffer(1), ToyBuffer(2)
    loss_a, loss_b = ToyLoss("target"), ToyLoss("source")
    optimizers = {
        "a": torch.optim.Adam(loss_a.parameters(), lr=0.05),
        "b": torch.optim.Adam(loss_b.parameters(), lr=0.05),
    }
    stages = {
        "first": Stage("first", [LossStep("toy", loss_a, "a")], ("target",)),
        "second": Stage("second", [LossStep("src", loss_b, "b")], ("target", "source")),
    }
    handover_runs: list[int] = []
    handovers = [HandOver("swap", 1, lambda: handover_runs.append(1) or "swapped")]
    trainer = VeoRLTrainer(
        stages=stages,
        schedule=schedule if schedule is not None else [Phase("first", 5), Phase("second", 4)],
        buffers={"target": target, "source": source},
        optimizers=optimizers,
        generators={"target": target.generator, "source": source.generator},
        handovers=handovers,
        log_interval=log_interval,
        checkpoint_path=None if tmp_path is None else tmp_path / "checkpoint.pt",
        config=config,
        stop_after=stop_after,
        progress=False,
        **kwargs,
    )
    trainer.register_module("loss_a", loss_a)
    trainer.register_module("loss_b", loss_b)
    return SimpleNamespace(
        trainer=trainer,
        target=target,
        source=source,
        loss_a=loss_a,
        loss_b=loss_b,
        optimizers=optimizers,
        handover_runs=handover_runs,
    )


def _rows(history):
    return [{k: v for k, v in row.items() if k != "train_time_s"} for row in history]


def _assert_nested_equal(a, b):
    if isinstance(a, torch.Tensor):
        assert torch.equal(a, b)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for key in a:
            _assert_nested_equal(a[key], b[key])
    elif isinstance(a, list | tuple):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_nested_equal(x, y)
    else:
        assert a == b


# ---------------------------------------------------------------- hooks
def test_hook_points():
    assert HOOK_POINTS == (
        "setup",
        "pre_stage",
        "batch_process",
        "post_loss",
        "post_optim",
        "post_optim_log",
        "post_stage",
        "shutdown",
    )


def test_hooks_run_in_order_with_their_arguments():
    run = _build(schedule=[Phase("first", 2), Phase("second", 1)], log_interval=1)
    trainer, events = run.trainer, []
    run.trainer.stages["first"].prepare = lambda batch: events.append(("prepare",)) or batch
    run.trainer.stages["first"].after_update.append(("count", lambda: events.append(("after_update",))))
    run.trainer.handovers[0].run = lambda: events.append(("handover",)) or "done"

    def batch_process(batch):
        assert batch.batch_size == torch.Size([])
        assert set(batch.keys(include_nested=True, leaves_only=True)) <= {
            ("target", "x"),
            ("source", "x"),
        }  # the buffers' bookkeeping keys ("index") are left out
        events.append(("batch_process", tuple(sorted(batch.keys()))))
        batch = batch.clone()
        batch["target", "x"] = torch.ones(4, 3)  # what the losses see
        return batch

    def post_loss(step_name, out):
        events.append(("post_loss", step_name, sorted(out.keys())))

    def post_optim():  # evaluation hooks read these
        events.append(("post_optim", trainer.update, trainer.current_stage, dict(trainer.stage_updates)))

    def post_optim_log(scalars):
        events.append(("post_optim_log", trainer.update, "toy/loss_mse" in scalars or "src/loss_mse" in scalars))
        return {"extra": float(10 * trainer.update)}

    trainer.register_op("setup", lambda: events.append(("setup",)))
    trainer.register_op("pre_stage", lambda phase: events.append(("pre_stage", phase)))
    trainer.register_op("batch_process", batch_process)
    trainer.register_op("post_loss", post_loss)
    trainer.register_op("post_optim", post_optim)
    trainer.register_op("post_optim_log", post_optim_log)
    trainer.register_op("post_optim_log", lambda scalars: None)  # None adds nothing
    trainer.register_op("post_stage", lambda phase: events.append(("post_stage", phase, len(trainer.history))))
    trainer.register_op("shutdown", lambda: events.append(("shutdown",)))

    assert trainer.train() is True
    out_keys = ["diag", "loss_mse", "loss_reg", "pred"]

    def update(step, n, stage, counts, members, prepare):
        return [
            ("batch_process", members),
            *([("prepare",)] if prepare else []),
            ("post_loss", step, out_keys),
            *([("after_update",)] if prepare else []),
            ("post_optim", n, stage, counts),  # TorchRL's order: post_optim, then post_optim_log
            ("post_optim_log", n, True),
        ]

    assert events == [
        ("setup",),
        ("pre_stage", Phase("first", 2)),
        *update("toy", 1, "first", {"first": 1, "second": 0}, ("target",), True),
        *update("toy", 2, "first", {"first": 2, "second": 0}, ("target",), True),
        ("post_stage", Phase("first", 2), 2),
        ("handover",),  # hand-overs run when their phase starts, before pre_stage
        ("pre_stage", Phase("second", 1)),
        *update("src", 3, "second", {"first": 2, "second": 1}, ("source", "target"), False),
        ("post_stage", Phase("second", 1), 3),
        ("shutdown",),
    ]
    # batch_process's batch is what the losses read
    assert all(torch.equal(td["target", "x"], torch.ones(4, 3)) for td in run.loss_a.inputs + run.loss_b.inputs)
    assert "index" not in run.loss_a.inputs[0]["target"].keys()
    # post_optim_log's dicts end up in the history rows
    assert [row["extra"] for row in trainer.history] == [10.0, 20.0, 30.0]
    assert trainer.handover_log == ["swap (before phase 1): done"]
    assert trainer.current_stage is None and trainer.update == trainer.total_updates == 3


def test_register_op_passes_its_keyword_arguments():
    run = _build(schedule=[Phase("first", 2)])
    seen = []
    run.trainer.register_op("post_optim", lambda tag, scale: seen.append((tag, scale)), tag="t", scale=2)
    run.trainer.register_hook("setup", lambda tag: seen.append(tag), tag="setup")  # the TorchRL alias
    run.trainer.train()
    assert seen == ["setup", ("t", 2), ("t", 2)]


def test_register_op_unknown_destination():
    trainer = _build().trainer
    with pytest.raises(ValueError) as info:
        trainer.register_op("post_step", lambda: None)
    message = str(info.value)
    assert "dest='post_step'" in message
    assert str(list(HOOK_POINTS)) in message


def test_register_module_twice():
    run = _build()
    with pytest.raises(ValueError, match="a module named 'loss_a' is already registered"):
        run.trainer.register_module("loss_a", nn.Linear(1, 1))


# ---------------------------------------------------------------- constructor checks
def _stage_kwargs(**overrides):
    loss = ToyLoss()
    kwargs = dict(
        stages={"first": Stage("first", [LossStep("toy", loss, "a")], ("target",))},
        schedule=[Phase("first", 1)],
        buffers={"target": ToyBuffer(0)},
        optimizers={"a": torch.optim.Adam(loss.parameters())},
    )
    return {**kwargs, **overrides}


def test_constructor_refuses_an_unknown_stage():
    with pytest.raises(ValueError) as info:
        VeoRLTrainer(**_stage_kwargs(schedule=[Phase("first", 1), Phase("policy", 2)]))
    assert "the schedule names stage 'policy'; stages are ['first']" in str(info.value)


def test_constructor_refuses_a_member_without_buffer():
    loss = ToyLoss()
    stages = {"first": Stage("first", [LossStep("toy", loss, "a")], ("target", "source"))}
    with pytest.raises(ValueError) as info:
        VeoRLTrainer(**_stage_kwargs(stages=stages))
    message = str(info.value)
    assert "stage 'first' samples 'source' but no such buffer was given" in message
    assert "(buffers: ['target'])" in message


def test_constructor_refuses_an_unknown_optimizer():
    loss = ToyLoss()
    stages = {"first": Stage("first", [LossStep("toy", loss, "model")], ("target",))}
    with pytest.raises(ValueError) as info:
        VeoRLTrainer(**_stage_kwargs(stages=stages))
    assert "loss step 'toy' uses optimizer 'model'; optimizers are ['a']" in str(info.value)


def test_constructor_refuses_a_zero_log_interval():
    with pytest.raises(ValueError, match="log_interval=0; expected >= 1"):
        VeoRLTrainer(**_stage_kwargs(), log_interval=0)


# ---------------------------------------------------------------- updates and history
def test_history_rows_are_means_over_log_interval_updates():
    run = _build(log_interval=2)
    seen: dict[str, list[dict[str, float]]] = {"toy": [], "src": []}
    run.trainer.register_op(
        "post_loss",
        lambda name, out: seen[name].append({k: float(out[k].detach()) for k in ("loss_mse", "loss_reg", "diag")}),
    )
    logged = []
    run.trainer.logger = SimpleNamespace(log_scalar=lambda name, value, step: logged.append((name, value, step)))
    assert run.trainer.train() is True

    history = run.trainer.history
    # 5 updates of "first" -> rows after 2, 4 and (phase end) 5; 4 of "second" -> rows after 2 and 4
    assert [(r["update"], r["stage"], r["stage_update"]) for r in history] == [
        (2, "first", 2),
        (4, "first", 4),
        (5, "first", 5),
        (7, "second", 2),
        (9, "second", 4),
    ]
    windows = [("toy", 0, 2), ("toy", 2, 4), ("toy", 4, 5), ("src", 0, 2), ("src", 2, 4)]
    for row, (step, lo, hi) in zip(history, windows, strict=True):
        values = seen[step][lo:hi]
        for key in ("loss_mse", "loss_reg", "diag"):
            assert row[f"{step}/{key}"] == pytest.approx(sum(v[key] for v in values) / len(values), rel=1e-12)
        # the step's loss is the sum of its loss_* entries (diag is not one)
        expected = sum(v["loss_mse"] + v["loss_reg"] for v in values) / len(values)
        assert row[f"{step}/loss"] == pytest.approx(expected, rel=1e-6)
        assert row[f"{step}/grad_norm"] > 0
        assert f"{step}/pred" not in row  # only one-element tensors are scalars
        other = "src" if step == "toy" else "toy"
        assert not any(k.startswith(other + "/") for k in row)
        assert row["train_time_s"] > 0
    assert [r["train_time_s"] for r in history] == sorted(r["train_time_s"] for r in history)
    # every numeric entry of each row goes to the logger at the row's update
    expected_logged = [(k, float(v), row["update"]) for row in history for k, v in row.items() if k != "stage"]
    assert logged == expected_logged


def test_history_means_skip_non_finite_values():
    run = _build(schedule=[Phase("first", 4)], log_interval=2)
    trainer = run.trainer
    trainer.register_op(
        "post_optim_log",
        lambda scalars: {
            "sometimes": float("nan") if trainer.update % 2 else float(trainer.update),
            "never": float("inf") if trainer.update < 3 else float("nan"),
        },
    )
    trainer.train()
    assert [r["sometimes"] for r in trainer.history] == [2.0, 4.0]
    assert all(math.isnan(r["never"]) for r in trainer.history)


def test_update_steps_each_loss_and_samples_each_member_once():
    run = _build()
    counts = []
    run.trainer.stages["second"].after_update.append(("count", lambda: counts.append(run.trainer.update)))
    initial_a = run.loss_a.lin.weight.detach().clone()
    initial_b = run.loss_b.lin.weight.detach().clone()
    run.trainer.train()
    assert run.target.samples == 9 and run.source.samples == 4
    assert counts == [5, 6, 7, 8]  # after_update runs after the update, before the counters move on
    assert len(run.loss_a.inputs) == 5 and len(run.loss_b.inputs) == 4
    assert not torch.equal(run.loss_a.lin.weight, initial_a) and not torch.equal(run.loss_b.lin.weight, initial_b)
    assert [int(s["step"]) for s in run.optimizers["a"].state_dict()["state"].values()] == [5, 5]
    assert [int(s["step"]) for s in run.optimizers["b"].state_dict()["state"].values()] == [4, 4]
    assert run.trainer.stage_updates == {"first": 5, "second": 4}


def test_a_step_can_read_an_earlier_steps_output():
    run = _build(schedule=[Phase("first", 2)])
    outs, reads = [], []

    class ReadsFirst(nn.Module):
        def __init__(self):
            super().__init__()
            self.scale = nn.Parameter(torch.ones(()))

        def forward(self, td):
            reads.append(td)
            return TensorDict({"loss_follow": (self.scale * td["diag"]).pow(2)}, [])

    follower = ReadsFirst()
    run.trainer.optimizers["c"] = torch.optim.SGD(follower.parameters(), lr=0.1)
    run.trainer.stages["first"].steps.append(LossStep("follow", follower, "c", reads="toy"))
    run.trainer.register_op("post_loss", lambda name, out: outs.append((name, out)))
    run.trainer.train()
    assert [name for name, _ in outs] == ["toy", "follow", "toy", "follow"]
    assert reads[0] is outs[0][1] and reads[1] is outs[2][1]
    assert "follow/loss_follow" in run.trainer.history[0]


def test_gradients_are_clipped_to_grad_clip():
    torch.manual_seed(0)
    loss = ToyLoss()
    before = [p.detach().clone() for p in loss.parameters()]
    trainer = VeoRLTrainer(
        stages={"first": Stage("first", [LossStep("toy", loss, "sgd")], ("target",))},
        schedule=[Phase("first", 1)],
        buffers={"target": ToyBuffer(0)},
        optimizers={"sgd": torch.optim.SGD(loss.parameters(), lr=1.0)},
        grad_clip=1e-3,
        log_interval=1,
        progress=False,
    )
    trainer.train()
    change = torch.cat([(p.detach() - b).flatten() for p, b in zip(loss.parameters(), before, strict=True)])
    assert change.norm() == pytest.approx(1e-3, rel=1e-4)  # SGD with lr 1 moves by exactly the clipped gradient
    assert trainer.history[0]["toy/grad_norm"] > 1e-2  # the logged norm is the one before clipping


# ---------------------------------------------------------------- stopping, checkpoints, resume
def test_stop_after_returns_false_and_writes_a_checkpoint(tmp_path):
    run = _build(tmp_path, stop_after=3)
    events = []
    run.trainer.register_op("post_stage", lambda phase: events.append("post_stage"))
    run.trainer.register_op("shutdown", lambda: events.append("shutdown"))
    assert run.trainer.train() is False
    assert run.trainer.update == 3 and run.target.samples == 3
    assert events == ["shutdown"]
    state = load_checkpoint(tmp_path / "checkpoint.pt")
    assert state["position"] == {"phase_index": 0, "phase_update": 3, "update": 3}
    assert state["stage_updates"] == {"first": 3, "second": 0}
    assert torch.equal(state["modules"]["loss_a"]["lin.weight"], run.loss_a.lin.weight.detach())
    assert torch.equal(state["generators"]["target"], run.target.generator.get_state())


def test_checkpoints_are_written_at_the_interval_and_phase_ends(tmp_path):
    run = _build(tmp_path, checkpoint_interval=2)
    saved = []
    save = run.trainer.save
    run.trainer.save = lambda: saved.append(run.trainer.update) or save()
    assert run.trainer.train() is True
    assert saved == [2, 4, 5, 6, 8, 9]
    assert load_checkpoint(tmp_path / "checkpoint.pt")["position"] == {"phase_index": 2, "phase_update": 0, "update": 9}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["checkpoint.pt"]


def test_no_checkpoint_path_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    run = _build(stop_after=2)
    assert run.trainer.save() is None
    assert run.trainer.train() is False
    assert list(tmp_path.iterdir()) == []


def _record_hook(trainer):
    """A hook that keeps its own list in ``trainer.records`` (checkpointed)."""

    def post_optim():
        if trainer.update % 3 == 0:
            trainer.records.setdefault("marks", []).append(
                {"update": trainer.update, "rows": _rows(trainer.history[-1:])}
            )

    trainer.register_op("post_optim", post_optim)


@pytest.mark.parametrize("stop", [3, 5, 7])  # mid-phase, at a phase end (before post_stage), in the 2nd phase
def test_resume_gives_the_same_run_as_training_straight_through(tmp_path, stop):
    first = _build(tmp_path, stop_after=stop, config={"seed": 0, "stop_after": stop})
    _record_hook(first.trainer)
    assert first.trainer.train() is False

    resumed = _build(tmp_path, config={"seed": 0, "stop_after": None})  # stop_after may differ on resume
    _record_hook(resumed.trainer)
    pre, post = [], []
    resumed.trainer.register_op("pre_stage", lambda phase: pre.append(phase.stage))
    resumed.trainer.register_op("post_stage", lambda phase: post.append(phase.stage))
    assert resumed.trainer.resume() is True
    assert resumed.trainer.update == stop
    assert resumed.trainer.train() is True

    straight = _build(config={"seed": 0, "stop_after": None})
    _record_hook(straight.trainer)
    assert straight.trainer.train() is True

    for a, b in ((resumed, straight),):
        for pa, pb in zip(
            list(a.loss_a.parameters()) + list(a.loss_b.parameters()),
            list(b.loss_a.parameters()) + list(b.loss_b.parameters()),
            strict=True,
        ):
            assert torch.equal(pa, pb)
        for name in ("a", "b"):
            _assert_nested_equal(a.optimizers[name].state_dict(), b.optimizers[name].state_dict())
        assert _rows(a.trainer.history) == _rows(b.trainer.history)
        assert a.trainer.records == b.trainer.records
        assert a.trainer.handover_log == b.trainer.handover_log == ["swap (before phase 1): swapped"]
        assert a.trainer.stage_updates == b.trainer.stage_updates
        assert (a.trainer.update, a.trainer.phase_index) == (b.trainer.update, b.trainer.phase_index)
        assert torch.equal(a.target.generator.get_state(), b.target.generator.get_state())
        assert torch.equal(a.source.generator.get_state(), b.source.generator.get_state())
    # the resumed trainer starts only the phases it had not started, and runs the hand-over once in all
    # (stop 5 ends the first phase; the stop is taken before the first update of the second, which had started)
    assert pre == (["second"] if stop <= 5 else [])
    assert post == (["first", "second"] if stop < 5 else ["second"])
    assert len(first.handover_runs) + len(resumed.handover_runs) == 1
    # train_time_s goes on from the checkpoint's
    assert resumed.trainer.train_time_s >= first.trainer.train_time_s


def test_resume_refuses_another_config(tmp_path):
    first = _build(tmp_path, stop_after=2, config={"seed": 0, "model": {"units": 4}})
    first.trainer.train()
    other = _build(tmp_path, config={"seed": 0, "model": {"units": 8}})
    with pytest.raises(CheckpointMismatch, match=r"model\.units: checkpoint 4, now 8"):
        other.trainer.resume()
    assert other.trainer.update == 0


def test_resume_without_a_checkpoint(tmp_path):
    run = _build(tmp_path)
    assert run.trainer.resume() is False
    assert run.trainer.resume(tmp_path / "elsewhere.pt") is False
    assert _build().trainer.resume() is False  # no checkpoint_path at all


def test_keyboard_interrupt_in_a_hook_propagates_without_a_half_done_checkpoint(tmp_path):
    """A KeyboardInterrupt in post_optim (say, during an evaluation) comes before that update's hooks and logging
    finished: saving then would lose the evaluation on resume, so the last complete checkpoint stays."""
    run = _build(tmp_path, checkpoint_interval=2)
    events = []

    def post_optim():
        if run.trainer.update == 3:
            raise KeyboardInterrupt

    run.trainer.register_op("post_optim", post_optim)
    run.trainer.register_op("shutdown", lambda: events.append("shutdown"))
    with pytest.raises(KeyboardInterrupt):
        run.trainer.train()
    assert events == ["shutdown"]
    assert load_checkpoint(tmp_path / "checkpoint.pt")["position"]["update"] == 2


def test_keyboard_interrupt_between_updates_writes_a_checkpoint(tmp_path):
    run = _build(tmp_path)

    def pre_stage(phase):
        if phase.stage == "second":
            raise KeyboardInterrupt

    run.trainer.register_op("pre_stage", pre_stage)
    with pytest.raises(KeyboardInterrupt):
        run.trainer.train()
    assert load_checkpoint(tmp_path / "checkpoint.pt")["position"]["phase_index"] == 1


@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_at_the_next_update_boundary_with_a_checkpoint(tmp_path, signum):
    run = _build(tmp_path)
    before = signal.getsignal(signum)

    def post_optim():
        if run.trainer.update == 2:
            os.kill(os.getpid(), signum)

    run.trainer.register_op("post_optim", post_optim)
    assert run.trainer.train() is False
    assert "signal" in run.trainer.stopped_because
    assert load_checkpoint(tmp_path / "checkpoint.pt")["position"]["update"] == 2
    assert signal.getsignal(signum) == before  # the previous handler is back


def test_stop_after_all_updates_finishes_the_run(tmp_path):
    run = _build(tmp_path, stop_after=run_total(_build()))
    stages = []
    run.trainer.register_op("post_stage", lambda phase: stages.append(phase.stage))
    assert run.trainer.train() is True
    assert stages == [p.stage for p in run.trainer.schedule]


def test_keyboard_interrupt_inside_an_update_writes_no_half_done_checkpoint(tmp_path):
    run = _build(tmp_path)

    def batch_process(batch):
        if run.target.samples == 3:
            raise KeyboardInterrupt
        return batch

    run.trainer.register_op("batch_process", batch_process)
    with pytest.raises(KeyboardInterrupt):
        run.trainer.train()
    assert not (tmp_path / "checkpoint.pt").exists()  # the sampler had moved on: that state is not saved


def run_total(run) -> int:
    return run.trainer.total_updates


# ---------------------------------------------------------------- Stage.trainable on a real world model
class FeatureBuffer:
    def __init__(self, feature_dim: int) -> None:
        self.generator = torch.Generator().manual_seed(5)
        self.feature_dim = feature_dim

    def sample(self) -> TensorDict:
        return TensorDict({"features": torch.randn(4, self.feature_dim, generator=self.generator)}, [4])


class TwoPartLoss(nn.Module):
    """Touches the reward head and the behaviour head (F_BC) of the world model."""

    def __init__(self, world_model) -> None:
        super().__init__()
        self.world_model = world_model

    def forward(self, td: TensorDict) -> TensorDict:
        features = td["target", "features"]
        return TensorDict(
            {
                "loss_reward": self.world_model.reward_head(features).mean(),
                "loss_bc": self.world_model.behavior_head.net(features).pow(2).mean(),
            },
            [],
        )


def _world_model_trainer(wm, schedule):
    loss = TwoPartLoss(wm)
    stages = {
        "both": Stage("both", [LossStep("wm", loss, "model")], ("target",)),
        "reward_only": Stage("reward_only", [LossStep("wm", loss, "model")], ("target",), trainable=("reward_head",)),
    }
    return VeoRLTrainer(
        stages=stages,
        schedule=schedule,
        buffers={"target": FeatureBuffer(wm.trunk.feature_dim)},
        optimizers={"model": torch.optim.Adam(wm.parameters(), lr=1e-2)},
        world_model=wm,
        progress=False,
    )


def _snapshot(module):
    return [p.detach().clone() for p in module.parameters()]


def _same(module, snapshot):
    return all(torch.equal(p, s) for p, s in zip(module.parameters(), snapshot, strict=True))


def test_stage_trainable_freezes_the_other_parts():
    wm = tiny_world_model(action_dim=2)
    assert {"reward_head", "behavior_head"} <= set(wm.parameter_groups())
    pre_frozen = wm.behavior_head.net[0].bias
    pre_frozen.requires_grad_(False)  # frozen by the user: stays frozen
    trainer = _world_model_trainer(wm, [Phase("both", 2), Phase("reward_only", 3)])
    initial = {"reward": _snapshot(wm.reward_head), "bc": _snapshot(wm.behavior_head), "trunk": _snapshot(wm.trunk)}
    at_switch, during = {}, []

    def pre_stage(phase):
        if phase.stage == "reward_only":
            at_switch.update(reward=_snapshot(wm.reward_head), bc=_snapshot(wm.behavior_head))

    def post_loss(name, out):
        during.append(
            (
                trainer.current_stage,
                all(p.requires_grad for p in wm.reward_head.parameters()),
                [p.requires_grad for p in wm.behavior_head.parameters()],
                any(p.requires_grad for p in wm.trunk.parameters()),
            )
        )

    def post_optim():
        if trainer.current_stage == "reward_only":  # no gradient reached the frozen parts
            assert all(p.grad is None for p in wm.behavior_head.parameters())
            assert all(p.grad is not None for p in wm.reward_head.parameters())

    trainer.register_op("pre_stage", pre_stage)
    trainer.register_op("post_loss", post_loss)
    trainer.register_op("post_optim", post_optim)
    trainer.train()

    all_bc = [True, False, True, True]  # behavior_head.net: weight, bias (pre-frozen), weight, bias
    assert during == [("both", True, all_bc, True)] * 2 + [("reward_only", True, [False] * 4, False)] * 3
    # the first stage trains both heads (except the pre-frozen bias), the second only the reward head
    assert not _same(wm.reward_head, initial["reward"]) and not _same(wm.behavior_head, initial["bc"])
    assert torch.equal(pre_frozen, initial["bc"][1])
    assert _same(wm.behavior_head, at_switch["bc"])  # Adam's momentum moved nothing either
    assert not _same(wm.reward_head, at_switch["reward"])
    assert _same(wm.trunk, initial["trunk"])
    # requires_grad is given back afterwards, and the user's frozen parameter stays frozen
    assert [p.requires_grad for p in wm.behavior_head.parameters()] == all_bc
    assert all(p.requires_grad for name, p in wm.named_parameters() if p is not pre_frozen)


def test_stage_trainable_unfreezes_after_an_interrupt():
    wm = tiny_world_model(action_dim=2)
    trainer = _world_model_trainer(wm, [Phase("reward_only", 3)])

    def post_loss(name, out):
        assert not any(p.requires_grad for p in wm.behavior_head.parameters())
        raise KeyboardInterrupt

    trainer.register_op("post_loss", post_loss)
    with pytest.raises(KeyboardInterrupt):
        trainer.train()
    assert all(p.requires_grad for p in wm.parameters())


def test_torchrl_hook_objects_register_under_torchrl_names(tmp_path):
    """A hook written for torchrl.trainers.Trainer (register(trainer, name) -> register_op("post_steps", ...) and
    register_module) runs after every update and has its state checkpointed."""

    class CountingHook:  # the shape of torchrl.trainers.TargetNetUpdaterHook / LRSchedulerHook
        def __init__(self):
            self.calls = 0

        def register(self, trainer, name="counter"):
            trainer.register_op("post_steps", self)
            trainer.register_module(name, self)

        def __call__(self, batch=None):
            self.calls += 1

        def state_dict(self):
            return {"calls": self.calls}

        def load_state_dict(self, state):
            self.calls = state["calls"]

    run = _build(tmp_path, stop_after=2)
    hook = CountingHook()
    hook.register(run.trainer)
    assert run.trainer.train() is False
    assert hook.calls == 2
    resumed = _build(tmp_path)
    other = CountingHook()
    other.register(resumed.trainer)
    assert resumed.trainer.resume() and other.calls == 2
