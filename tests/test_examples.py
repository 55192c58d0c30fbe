"""The TorchRL pipeline example runs at tiny size and really trains through TorchRL's stock pieces."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import torch

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "torchrl_pipeline.py"


def _load():
    spec = importlib.util.spec_from_file_location("torchrl_pipeline", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_torchrl_pipeline_example_trains_all_three_stages_with_stock_hooks():
    trainer = _load().main(tiny=True)
    assert trainer.stage_updates == {"ban": 4, "world_model": 4, "policy": 4}
    last = trainer.history[-1]
    # the stock hooks logged: CountFramesLog (one frame per update), LogScalar on the sampled TorchRL batch, UTDRHook
    assert last["n_frames"] == 12 and last["write_count"] == 400
    assert torch.isfinite(torch.tensor(last["reward_sampled"])) and last["reward_sampled"] < 0  # distance rewards
    assert all(torch.isfinite(torch.tensor(v)) for k, v in last.items() if k.endswith("/loss"))
    # LRSchedulerHook (StepLR, step 4, gamma 0.5) halved the world model's learning rate after its steps
    assert trainer.optimizers["model"].param_groups[0]["lr"] < 3e-4
