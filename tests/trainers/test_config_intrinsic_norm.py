"""``algorithm.behavior.intrinsic_norm``: its default, its values, the plan-stream check and the built loss."""

from __future__ import annotations

from pathlib import Path

import pytest

from veorl_torchrl.config import ConfigError

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


def test_intrinsic_norm_default_values_and_plan_stream_check(compose):
    assert compose().algorithm.behavior.intrinsic_norm == "none"  # the paper's raw omega * r_bar
    assert compose("algorithm.behavior.intrinsic_norm=task").algorithm.behavior.intrinsic_norm == "task"
    with pytest.raises(ConfigError, match=r"algorithm\.behavior\.intrinsic_norm='x' is not allowed"):
        compose("algorithm.behavior.intrinsic_norm=x")
    with pytest.raises(ConfigError, match=r"intrinsic_norm='task' but plan_stream='none'.*intrinsic_norm=none"):
        compose("algorithm=dreamerv2", "algorithm.behavior.intrinsic_norm=task")


def test_intrinsic_norm_reaches_the_built_loss(compose, data):
    from veorl_torchrl.trainers.build import build_run, check_inputs

    def loss(*overrides: str):
        cfg = compose(
            "preset=debug", *overrides, f"data.target_dir={data['target']}", f"data.source_dir={data['source']}"
        )
        return build_run(cfg, check_inputs(cfg, progress=False)).stages["policy"].steps[0].loss

    assert loss().intrinsic_norm == "none"
    assert loss("algorithm.behavior.intrinsic_norm=task").intrinsic_norm == "task"
