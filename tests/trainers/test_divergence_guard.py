"""The divergence guard: each bound stops a step by name before it is stepped; windows survive a checkpoint."""

from __future__ import annotations

import math

import pytest
import torch

from veorl_torchrl.trainers.divergence import DivergenceGuard, TrainingDiverged
from veorl_torchrl.trainers.stages import LossStep, Phase, Stage
from veorl_torchrl.trainers.trainer import VeoRLTrainer


def test_values_within_the_bounds_pass():
    guard = DivergenceGuard(max_loss=10.0, max_grad_norm=10.0, growth=None)
    for update in range(1, 50):
        guard.check("value", update, {"loss_value": -9.9, "loss": 9.9}, 9.9)


@pytest.mark.parametrize(
    ("terms", "norm", "term", "bound"),
    [
        ({"loss_value": 3e14, "loss": 3e14}, 1.0, "loss_value", 1e6),
        ({"loss_value": -2e6, "loss": -2e6}, 1.0, "loss_value", 1e6),  # magnitude, either sign
        ({"loss_value": 1.0, "loss": 1.0}, 5e6, "grad_norm", 1e6),
        ({"loss_value": math.nan, "loss": math.nan}, 1.0, "loss_value", None),
        ({"loss_value": 1.0, "loss": 1.0}, math.inf, "grad_norm", None),
    ],
)
def test_each_bound_stops_naming_the_step_term_value_and_update(terms, norm, term, bound):
    guard = DivergenceGuard()
    with pytest.raises(TrainingDiverged) as info:
        guard.check("value", 1234, terms, norm)
    err = info.value
    assert (err.step, err.term, err.update, err.bound) == ("value", term, 1234, bound)
    assert "update 1234" in str(err) and "'value'" in str(err) and term in str(err)
    assert "nothing was stepped" in str(err)


def test_non_finite_stops_even_with_every_bound_off():
    guard = DivergenceGuard(max_loss=None, max_grad_norm=None, growth=None)
    guard.check("actor", 1, {"loss": 1e30}, 1e30)  # huge but finite: allowed when off
    with pytest.raises(TrainingDiverged, match="not finite"):
        guard.check("actor", 2, {"loss": math.inf}, 1.0)


def test_growth_compares_with_the_median_of_the_window_once_it_is_full():
    guard = DivergenceGuard(max_grad_norm=None, growth=100.0, window=4)
    guard.check("model", 1, {"loss": 1.0}, 500.0)  # window not full: no growth check yet
    for update, norm in enumerate([1.0, 2.0, 3.0], start=2):
        guard.check("model", update, {"loss": 1.0}, norm)
    # window [500, 1, 2, 3]: median 2.5, so 250 passes and 251 stops
    guard.check("model", 5, {"loss": 1.0}, 250.0)
    guard.check("other", 5, {"loss": 1.0}, 1e5)  # windows are per step
    with pytest.raises(TrainingDiverged, match=r"median 2\.5.*growth=100") as info:
        guard.check("model", 6, {"loss": 1.0}, 1e4)  # window [1, 2, 3, 250]: median 2.5
    assert info.value.term == "grad_norm" and info.value.bound == pytest.approx(250.0)


def test_the_windows_round_trip_through_state_dict():
    a = DivergenceGuard(growth=10.0, window=3)
    for update, norm in enumerate([1.0, 1.0, 1.0]):
        a.check("s", update, {"loss": 0.0}, norm)
    b = DivergenceGuard(growth=10.0, window=3)
    b.load_state_dict(a.state_dict())
    with pytest.raises(TrainingDiverged):
        b.check("s", 4, {"loss": 0.0}, 11.0)


@pytest.mark.parametrize("kwargs", [{"max_loss": 0.0}, {"growth": -1.0}, {"window": 0}])
def test_bad_settings_are_refused(kwargs):
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        DivergenceGuard(**kwargs)


class _Blowup(torch.nn.Module):
    """A loss whose value is ``w * scale[update]``: the schedule of scales makes it diverge at a known update."""

    def __init__(self, scales):
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(()))
        self.scales, self.calls = scales, 0

    def forward(self, batch):
        from tensordict import TensorDict

        scale = self.scales[min(self.calls, len(self.scales) - 1)]
        self.calls += 1
        return TensorDict({"loss_blowup": self.w * scale}, batch_size=[])


def test_the_trainer_stops_before_stepping_and_never_saves_the_diverged_update(tmp_path):
    loss = _Blowup([1.0] * 5 + [1e9])
    opt = torch.optim.SGD(loss.parameters(), lr=0.01)
    stage = Stage(name="toy", steps=[LossStep("toy", loss, "opt")], members=())
    trainer = VeoRLTrainer(
        stages={"toy": stage},
        schedule=[Phase("toy", 10)],
        buffers={},
        optimizers={"opt": opt},
        checkpoint_path=tmp_path / "checkpoint.pt",
        checkpoint_interval=2,
        progress=False,
        guard=DivergenceGuard(max_loss=1e6),
    )
    trainer.register_module("loss", loss)
    with pytest.raises(TrainingDiverged) as info:
        trainer.train()
    assert (info.value.update, info.value.term, info.value.step) == (6, "loss_blowup", "toy")
    assert trainer.update == 5  # update 6 was refused
    assert loss.w.item() == pytest.approx(1.0 - 5 * 0.01)  # five SGD steps of d(w*1)/dw = 1, none of update 6
    assert trainer.saved_update == 4  # the checkpoint a resume picks: the last one before the divergence
    saved = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    assert saved["position"]["update"] == 4


def test_the_trainer_refuses_to_checkpoint_non_finite_weights(tmp_path):
    loss = _Blowup([1.0])
    trainer = VeoRLTrainer(
        stages={"toy": Stage(name="toy", steps=[LossStep("toy", loss, "opt")], members=())},
        schedule=[Phase("toy", 1)],
        buffers={},
        optimizers={"opt": torch.optim.SGD(loss.parameters(), lr=0.01)},
        checkpoint_path=tmp_path / "checkpoint.pt",
        progress=False,
    )
    trainer.register_module("loss", loss)
    with torch.no_grad():
        loss.w.fill_(math.nan)
    with pytest.raises(FloatingPointError, match=r"loss\.w holds non-finite values"):
        trainer.save()
    assert not (tmp_path / "checkpoint.pt").exists()
