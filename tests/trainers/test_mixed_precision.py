"""optim.precision: bf16 autocasts each loss step's forward, fp16 adds a GradScaler whose overflowing steps are
skipped (and not judged by the divergence guard), the scale is checkpointed, and a bad value is refused by key."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.config import ConfigError
from veorl_torchrl.trainers.divergence import DivergenceGuard
from veorl_torchrl.trainers.mixed_precision import MixedPrecision


def test_bf16_autocasts_the_forward_and_fp32_does_nothing():
    layer = torch.nn.Linear(3, 2)
    with MixedPrecision("bf16").autocast():
        assert layer(torch.ones(1, 3)).dtype == torch.bfloat16
    with MixedPrecision("fp32").autocast():
        assert layer(torch.ones(1, 3)).dtype == torch.float32
    sgd = torch.optim.SGD(layer.parameters(), lr=0.1)
    assert MixedPrecision("fp32").scaler is None and not MixedPrecision("fp32").overflowed(sgd)
    with pytest.raises(ValueError, match=r"optim\.precision='fp8'; choose one of fp32, bf16, fp16"):
        MixedPrecision("fp8")


def test_fp16_skips_an_overflowing_step_lowers_the_scale_and_the_guard_lets_it_pass():
    layer = torch.nn.Linear(3, 1)
    optimizer = torch.optim.Adam(layer.parameters(), lr=0.1)
    amp = MixedPrecision("fp16")
    before = [p.detach().clone() for p in layer.parameters()]
    scale = amp.scaler.get_scale()
    optimizer.zero_grad()
    amp.backward(layer(torch.full((1, 3), 3e38)).sum())  # the scaled gradients (x times the scale) overflow
    amp.unscale(optimizer)
    assert amp.overflowed(optimizer)
    DivergenceGuard().check("step", 1, {"loss": 1.0}, None)  # no norm to judge: no stop
    amp.step(optimizer)
    assert all(torch.equal(a, p) for a, p in zip(before, layer.parameters(), strict=True))  # skipped
    assert amp.scaler.get_scale() == scale / 2
    optimizer.zero_grad()
    amp.backward(layer(torch.ones(1, 3)).sum())  # a normal step goes through
    amp.unscale(optimizer)
    assert not amp.overflowed(optimizer)
    amp.step(optimizer)
    assert not all(torch.equal(a, p) for a, p in zip(before, layer.parameters(), strict=True))
    state = amp.state_dict()
    again = MixedPrecision("fp16")
    again.load_state_dict(state)
    assert again.scaler.get_scale() == amp.scaler.get_scale()


@pytest.mark.parametrize("precision", ["bf16", "fp16"])
def test_a_debug_run_trains_in_mixed_precision(compose, synthetic, tmp_path, precision):
    from veorl_torchrl.trainers.run import train

    cfg = compose("env=synthetic_reach", "preset=debug", "env.image_size=32", f"data.target_dir={synthetic['target']}",
                  f"data.source_dir={synthetic['source']}", f"run_dir={tmp_path}", "eval.record=0",
                  "eval.imagined_video=false", f"optim.precision={precision}")  # fmt: skip
    metrics = train(cfg)
    assert metrics["status"] == "finished"
    state = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    if precision == "fp16":
        assert state["amp"]["scale"] < 65536.0  # the first steps overflowed: the scale came down
        assert "world_model/amp_skipped" in metrics["last_losses"]["world_model"]
    else:
        assert state["amp"] == {}
    assert all(torch.isfinite(v).all() for v in state["modules"]["world_model"].values() if v.is_floating_point())


def test_a_bad_precision_is_refused_by_key(compose, tmp_path):
    with pytest.raises(ConfigError, match=r"optim\.precision"):
        compose("preset=debug", "optim.precision=half", f"run_dir={tmp_path}")
