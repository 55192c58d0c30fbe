"""The stage-3 guards against model exploitation in the config and the built run: return normalisation, the
return-scaled entropy, the reward ensemble and its pessimism (validation, wiring, checkpoint and resume)."""

from __future__ import annotations

import json
from pathlib import Path

import hydra
import pytest
import torch
from omegaconf import OmegaConf

from veorl_torchrl.config import ConfigError, to_train_config
from veorl_torchrl.modules.heads import RewardEnsemble, RewardHead

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
GUARDS = (
    "algorithm.behavior.return_norm=percentile",
    "algorithm.behavior.pessimism=1.0",
    "model.reward_ensemble=3",
)


@pytest.fixture
def check(compose):
    """Dotted overrides merged into the composed default config (no second hydra composition)."""
    base = OmegaConf.to_container(hydra.compose("train"), resolve=False)
    return lambda *o: to_train_config(OmegaConf.merge(OmegaConf.create(base), OmegaConf.from_dotlist(list(o))))


def test_defaults_are_todays_behaviour(compose):
    cfg = compose()
    behavior = cfg.algorithm.behavior
    assert (behavior.return_norm, behavior.entropy_scale, behavior.pessimism) == ("none", "none", 0.0)
    assert cfg.model.reward_ensemble == 1


@pytest.mark.parametrize(
    ("override", "message"),
    [
        (
            "algorithm.behavior.return_norm=dreamerv3",
            r"^algorithm\.behavior\.return_norm='dreamerv3' is not allowed; expected one of \['none', 'percentile'\]",
        ),
        (
            "algorithm.behavior.entropy_scale=reward",
            r"^algorithm\.behavior\.entropy_scale='reward' is not allowed; expected one of \['none', 'return_scale'\]",
        ),
        ("model.reward_ensemble=0", r"^model\.reward_ensemble=0 must be >= 1\.$"),
        ("algorithm.behavior.pessimism=-1.0", r"^algorithm\.behavior\.pessimism=-1\.0 must be >= 0"),
        (
            "algorithm.behavior.pessimism=0.5",
            r"pessimism=0\.5 penalises .* model\.reward_ensemble=1; set model\.reward_ensemble=5 .* or "
            r"algorithm\.behavior\.pessimism=0",
        ),
    ],
)
def test_bad_values_fail_early_naming_the_field(check, override, message):
    with pytest.raises(ConfigError, match=message):
        check(override)


def test_normalisation_and_scaled_entropy_do_not_combine(check):
    with pytest.raises(ConfigError, match=r"counts the return scale S twice .* set one of them to none"):
        check("algorithm.behavior.return_norm=percentile", "algorithm.behavior.entropy_scale=return_scale")


@pytest.fixture
def built(compose, data):
    from veorl_torchrl.trainers.build import build_run, check_inputs

    def _built(*overrides: str):
        cfg = compose(*overrides, f"data.target_dir={data['target']}", f"data.source_dir={data['source']}")
        return build_run(cfg, check_inputs(cfg, progress=False))

    return _built


@pytest.mark.parametrize("algorithm", ["veorl", "dreamerv2"])
def test_the_options_reach_the_built_losses_of_both_algorithms(built, algorithm):
    run = built("preset=debug", f"algorithm={algorithm}", *GUARDS)
    actor_loss = run.stages["policy"].steps[0].loss
    assert actor_loss.return_norm == "percentile" and actor_loss.entropy_scale == "none"
    assert actor_loss.imagination.pessimism == 1.0
    assert isinstance(run.world_model.reward_head, RewardEnsemble) and run.world_model.reward_head.num_heads == 3
    assert run.modules()["return_scale"] is actor_loss.return_scale  # checkpointed with the models
    entropy = built("preset=debug", f"algorithm={algorithm}", "algorithm.behavior.entropy_scale=return_scale")
    assert entropy.stages["policy"].steps[0].loss.entropy_scale == "return_scale"
    assert "return_scale" in entropy.modules()


def test_defaults_build_todays_run(built):
    run = built("preset=debug")
    actor_loss = run.stages["policy"].steps[0].loss
    assert actor_loss.return_scale is None and actor_loss.imagination.pessimism == 0.0
    assert type(run.world_model.reward_head) is RewardHead
    assert set(run.modules()) == {"world_model", "actor", "critic", "slow"}  # the checkpoint's parts, unchanged


def test_resumed_in_the_policy_stage_equals_straight_through(data, tmp_path):
    """The return scale S is checkpointed: a run stopped in the policy stage and resumed ends where an
    uninterrupted one does, S included."""
    pytest.importorskip("av")
    from veorl_torchrl.cli import main

    def train(run_dir: Path, *extra: str) -> int:
        args = ["train", "preset=debug", f"data.target_dir={data['target']}", f"data.source_dir={data['source']}"]
        return main([*args, f"run_dir={run_dir}", *GUARDS, "eval.imagined_video=false", *extra])

    straight, resumed = tmp_path / "straight", tmp_path / "resumed"
    assert train(straight) == 0
    assert train(resumed, "stop_after=11") == 0
    stopped = torch.load(resumed / "checkpoint.pt", weights_only=True)
    assert int(stopped["modules"]["return_scale"]["count"]) > 0  # stopped after some policy updates
    assert train(resumed) == 0
    a = torch.load(straight / "checkpoint.pt", weights_only=True)["modules"]
    b = torch.load(resumed / "checkpoint.pt", weights_only=True)["modules"]
    assert (
        int(a["return_scale"]["count"])
        == int(b["return_scale"]["count"])
        > int(stopped["modules"]["return_scale"]["count"])
    )
    torch.testing.assert_close(a["return_scale"]["scale"], b["return_scale"]["scale"])
    assert a["return_scale"]["scale"] > 0
    heads = [k for k in a["world_model"] if k.startswith("reward_head.heads.")]
    assert {k.split(".")[2] for k in heads} == {"0", "1", "2"}
    for key in a["actor"]:
        torch.testing.assert_close(a["actor"][key], b["actor"][key], atol=1e-6, rtol=0)
    last = json.loads((straight / "metrics.json").read_text())["last_losses"]["policy"]
    assert "actor/return_scale" in last and "actor/reward_disagreement" in last  # logged diagnostics
