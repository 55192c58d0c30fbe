"""The config keys of the divergence guard, the reward sanity bound and the resumable fields."""

from __future__ import annotations

import pytest

from veorl_torchrl.config import RESUMABLE_FIELDS, ConfigError, config_diff


def test_the_defaults_reach_the_config(compose):
    cfg = compose()
    assert dict(cfg.optim.guard) == {"max_loss": 1e6, "max_grad_norm": 1e6, "growth": 1e3, "window": 200}
    assert cfg.data.reward_warn_bound == 1e4
    assert cfg.checkpoint.keep_previous is True and cfg.checkpoint.allow_data_change is False


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("optim.guard.max_loss=0", r"optim\.guard\.max_loss=0\.0 must be > 0, or null to switch it off"),
        ("optim.guard.growth=-1", r"optim\.guard\.growth=-1\.0 must be > 0"),
        ("data.reward_warn_bound=0", r"data\.reward_warn_bound=0\.0 must be > 0"),
        ("optim.guard.window=0", r"optim\.guard\.window=0 must be >= 1"),
    ],
)
def test_bad_bounds_are_refused_naming_the_key(compose, override, message):
    with pytest.raises(ConfigError, match=message):
        compose(override)


def test_bounds_can_be_switched_off(compose):
    cfg = compose("optim.guard.max_loss=null", "optim.guard.growth=null", "data.reward_warn_bound=null")
    assert cfg.optim.guard.max_loss is None and cfg.data.reward_warn_bound is None


def test_learning_rates_intervals_and_the_guard_may_change_on_resume_and_nothing_else():
    saved = {
        "optim": {"model_lr": 3e-4, "actor_lr": 8e-5, "value_lr": 8e-5, "grad_clip": 100.0, "guard": {"max_loss": 1e6}},
        "eval": {"interval": 3000, "episodes": 50},
        "stop_after": None,
    }
    now = {
        "optim": {"model_lr": 1e-4, "actor_lr": 1e-5, "value_lr": 1e-5, "grad_clip": 100.0, "guard": {"max_loss": 1e8}},
        "eval": {"interval": 500, "episodes": 50},
        "stop_after": 10,
    }
    assert config_diff(saved, now, ignore=RESUMABLE_FIELDS) == {}
    now["optim"]["grad_clip"], now["eval"]["episodes"] = 10.0, 10
    assert set(config_diff(saved, now, ignore=RESUMABLE_FIELDS)) == {"optim.grad_clip", "eval.episodes"}


def test_a_key_added_to_the_schema_since_the_checkpoint_counts_as_unchanged_at_its_default():
    from veorl_torchrl.config_resume import schema_defaults

    saved = {"model": {"units": 400}, "seed": 0}  # written before model.decoder_kernels existed
    now = {"model": {"units": 400, "decoder_kernels": None}, "seed": 0}
    assert config_diff(saved, now, defaults=schema_defaults()) == {}
    now["model"]["decoder_kernels"] = [4, 4, 4, 6]  # not the default: the checkpoint's run did not use it
    assert config_diff(saved, now, defaults=schema_defaults()) == {"model.decoder_kernels": ("<absent>", [4, 4, 4, 6])}
    assert "model.decoder_kernels" in config_diff(saved, {"model": {"units": 400, "decoder_kernels": None}})
