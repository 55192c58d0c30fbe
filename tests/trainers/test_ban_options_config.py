"""The BAN options in the config: defaults (the paper's form), validation, and their way into the built run."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest
from omegaconf import OmegaConf

from veorl_torchrl.config import ConfigError, to_train_config

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture
def check(compose):
    """Dotted overrides merged into the composed default config (no second hydra composition)."""
    base = OmegaConf.to_container(hydra.compose("train"), resolve=False)
    return lambda *overrides: to_train_config(
        OmegaConf.merge(OmegaConf.create(base), OmegaConf.from_dotlist(list(overrides)))
    )


def test_defaults_are_the_paper_form(compose):
    cfg = compose()
    assert cfg.model.ban_input == "pair"
    assert cfg.algorithm.ban.prior_image_weight == 0.0
    assert cfg.model.code_restart == "steps" and cfg.model.dead_code_steps == 0  # no restarts at all
    assert cfg.model.codebook_kmeans_init is False


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("model.ban_input=delta", "model.ban_input='delta' is not allowed; expected one of ['pair', 'difference']."),
        ("model.code_restart=often", "model.code_restart='often' is not allowed; expected one of ['steps', 'ema']."),
        ("model.code_restart_interval=0", "model.code_restart_interval=0 must be >= 1."),
        ("algorithm.ban.prior_image_weight=-1", "algorithm.ban.prior_image_weight=-1.0 must be >= 0."),
        ("model.code_usage_decay=1.0", "model.code_usage_decay=1.0 must be in [0, 1)"),
        ("model.code_usage_threshold=0", "model.code_usage_threshold=0.0 must be in (0, 1)"),
    ],
)
def test_bad_values_fail_early_naming_the_field(check, override, message):
    with pytest.raises(ConfigError) as info:
        check(override)
    assert message in str(info.value)


def test_options_reach_the_built_run(compose, data):
    from veorl_torchrl.trainers.build import build_run, check_inputs

    cfg = compose(
        "preset=debug",
        f"data.target_dir={data['target']}",
        f"data.source_dir={data['source']}",
        "model.ban_input=difference",
        "model.code_restart=ema",
        "model.code_restart_interval=9",
        "model.code_usage_threshold=0.1",
        "model.codebook_kmeans_init=true",
        "algorithm.ban.prior_image_weight=0.5",
    )
    run = build_run(cfg, check_inputs(cfg, progress=False))
    ban = run.world_model.ban
    assert ban.inputs == "difference"
    assert (ban.quantizer.restart, ban.quantizer.restart_interval, ban.quantizer.usage_threshold) == ("ema", 9, 0.1)
    assert ban.quantizer.kmeans_init
    assert run.stages["ban"].steps[0].loss.prior_image_weight == 0.5
