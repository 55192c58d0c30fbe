"""The offline DreamerV2 baseline, the ablation switches and the cross-task BAN transfer: each changes exactly
what it names."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from veorl_torchrl.cli import config_dir, main
from veorl_torchrl.config import ConfigError, as_dict, config_diff, register_configs, to_train_config
from veorl_torchrl.objectives import TrunkLoss, TwoStreamWorldModelLoss
from veorl_torchrl.trainers.build import build_run, check_inputs

pytest.importorskip("metaworld")

# What each algorithm option changes relative to algorithm=veorl.
CHANGES = {
    "veorl_no_latent": {"algorithm.behavior.use_latent"},
    "veorl_no_intrinsic": {"algorithm.behavior.omega"},
    "veorl_no_source": {"algorithm.ban.mmd_weight", "algorithm.world_model.mmd_weight",
                        "algorithm.world_model.use_source"},
    "veorl_no_mmd": {"algorithm.ban.mmd_weight", "algorithm.world_model.mmd_weight"},
    "veorl_stage2_mmd": {"algorithm.world_model.mmd_form"},
    "dreamerv2": {"algorithm.name", "algorithm.behavior.plan_stream", "algorithm.behavior.omega",
                  "algorithm.behavior.use_latent", "algorithm.ban.mmd_weight", "algorithm.world_model.mmd_weight",
                  "algorithm.world_model.use_source"},
}  # fmt: skip


def _cfg(data, *overrides: str, run_dir: Path | None = None):
    register_configs()
    base = ["preset=debug", f"data.target_dir={data['target']}", f"data.source_dir={data['source']}"]
    if run_dir is not None:
        base.append(f"run_dir={run_dir}")
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        return to_train_config(compose("train", overrides=[*base, *overrides]))


def _build(data, *overrides: str):
    cfg = _cfg(data, *overrides)
    torch.manual_seed(0)
    return cfg, build_run(cfg, check_inputs(cfg, progress=False))


@pytest.mark.parametrize("algorithm", sorted(CHANGES))
def test_each_algorithm_option_changes_exactly_what_it_names(data, algorithm):
    reference = as_dict(_cfg(data, "algorithm=veorl"))
    other = as_dict(_cfg(data, f"algorithm={algorithm}"))
    assert set(config_diff(reference, other)) == CHANGES[algorithm]


def test_dreamerv2_baseline_is_the_trunk_net_alone(data):
    _, run = _build(data, "algorithm=dreamerv2")
    assert [p.stage for p in run.schedule] == ["world_model", "policy"]  # no BAN stage
    assert "source" not in run.buffers and "source" not in run.caches  # the source clips are never opened
    wm_step = run.stages["world_model"].steps[0]
    assert isinstance(wm_step.loss, TrunkLoss) and run.stages["world_model"].members == ("target",)
    actor_loss = run.stages["policy"].steps[0].loss
    assert actor_loss.imagination.plan_stream == "none" and actor_loss.omega == 0.0
    assert not run.actor.use_latent and not run.critic.use_latent
    out = actor_loss(_target_batch(run))
    assert set(out["imagination"].keys()) == {"feature", "action", "target", "weight"}  # no latent behaviours
    assert float(out["reward_intrinsic"]) == 0.0


def _target_batch(run):
    from tensordict import TensorDict

    target = run.buffers["target"].sample().exclude("index", "collector")
    return run.stages["policy"].prepare(TensorDict({"target": target}, batch_size=[]))


def test_dreamerv2_trains_end_to_end(data, tmp_path):
    run_dir = tmp_path / "dreamer"
    args = ["train", "preset=debug", "algorithm=dreamerv2", f"data.target_dir={data['target']}",
            f"data.source_dir={data['source']}", f"run_dir={run_dir}", "eval.imagined_video=false"]  # fmt: skip
    assert main(args) == 0
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["stage_updates"] == {"ban": 0, "world_model": 4, "policy": 4}
    assert metrics["last_losses"]["policy"]["actor/reward_intrinsic"] == 0.0
    assert not any(key.startswith("world_model/loss_plan") for key in metrics["last_losses"]["world_model"])


def test_dreamerv2_refuses_settings_it_does_not_have(data):
    with pytest.raises(ConfigError, match=r"algorithm.name=dreamerv2 needs algorithm.behavior.use_latent=False"):
        _cfg(data, "algorithm=dreamerv2", "algorithm.behavior.use_latent=true")
    with pytest.raises(ConfigError, match="plan_stream='none' \\(trunk only\\) is the dreamerv2 baseline"):
        _cfg(data, "algorithm.behavior.plan_stream=none")


def test_no_source_never_opens_or_samples_the_source_clips(data):
    _, run = _build(data, "algorithm=veorl_no_source")
    assert "source" not in run.buffers and "source" not in run.caches
    assert all("source" not in stage.members for stage in run.stages.values())
    wm_loss = run.stages["world_model"].steps[0].loss
    assert isinstance(wm_loss, TwoStreamWorldModelLoss) and not wm_loss.use_source  # plan net on the target data


def test_no_mmd_keeps_the_source_clips_for_the_plan_net_only(data):
    _, run = _build(data, "algorithm=veorl_no_mmd")
    assert run.stages["ban"].members == ("target",)  # the BAN stage reads source frames only for the MMD
    assert "source" in run.stages["world_model"].members
    assert run.stages["world_model"].steps[0].loss.mmd_weight == 0.0


def _world_model_batch(run):
    from tensordict import TensorDict

    members = run.stages["world_model"].members
    return TensorDict({m: run.buffers[m].sample().exclude("index", "collector") for m in members}, batch_size=[])


def test_default_has_the_papers_ban_stage_only_mmd_and_stage2_mmd_is_an_option(data):
    _, paper = _build(data)  # algorithm=veorl: the paper's Algorithm 1
    _, ours = _build(data, "algorithm=veorl_stage2_mmd")
    assert paper.stages["world_model"].steps[0].loss.mmd_form == "none"
    assert ours.stages["world_model"].steps[0].loss.mmd_form == "shortcut"
    assert paper.stages["ban"].members == ("target", "source")  # the BAN stage keeps its MMD (Algorithm 1)
    assert paper.stages["ban"].steps[0].loss.mmd_weight == 5.0
    batch = _world_model_batch(ours)
    out_ours = ours.stages["world_model"].steps[0].loss(batch)
    out_paper = paper.stages["world_model"].steps[0].loss(batch)
    assert "loss_mmd" in out_ours.keys() and float(out_ours["mmd"]) > 0
    assert "loss_mmd" not in out_paper.keys() and "mmd" not in out_paper.keys()
    assert "loss_plan_source_image" in out_paper.keys()  # the plan net still trains on the source clips
    ban_batch = _world_model_batch(paper).select("target", "source")
    assert float(paper.stages["ban"].steps[0].loss(ban_batch)["mmd"]) > 0


def test_no_intrinsic_and_no_latent_switches(data):
    _, veorl = _build(data)
    _, no_intrinsic = _build(data, "algorithm=veorl_no_intrinsic")
    _, no_latent = _build(data, "algorithm=veorl_no_latent")
    assert veorl.stages["policy"].steps[0].loss.omega == 0.05  # the paper's Meta-World weight
    assert no_intrinsic.stages["policy"].steps[0].loss.omega == 0.0
    assert veorl.actor.use_latent and not no_latent.actor.use_latent and not no_latent.critic.use_latent
    assert no_latent.stages["policy"].steps[0].loss.imagination.plan_stream == "rerooted"  # the plan stream stays


@pytest.mark.parametrize(("fraction", "clips"), [(0.3, 1), (0.5, 2), (1.0, 3)])
def test_source_fraction_keeps_the_first_clips(data, fraction, clips):
    _, run = _build(data, f"data.source_fraction={fraction}")
    cache = run.caches["source"]
    starts = [*cache.episode_starts, cache.data.shape[0]]
    assert len(run.buffers["source"]) == starts[clips]


def test_cross_task_transfer_loads_and_freezes_the_ban(data, tmp_path):
    first = tmp_path / "task_a"
    args = ["train", "preset=debug", f"data.target_dir={data['target']}", f"data.source_dir={data['source']}"]
    assert main([*args, f"run_dir={first}", "stop_after=4"]) == 0  # after the BAN stage
    saved = torch.load(first / "checkpoint.pt", weights_only=True)["modules"]["world_model"]
    _, run = _build(data, f"init.ban_from={first}")
    assert [p.stage for p in run.schedule] == ["world_model", "policy"]
    assert run.notes and "BAN and encoder tensors" in run.notes[0]
    own = run.world_model.state_dict()
    ban_keys = [k for k in saved if k.startswith("ban.")]
    assert ban_keys and all(torch.equal(own[k], saved[k]) for k in ban_keys)
    second = tmp_path / "task_b"
    assert main([*args, f"run_dir={second}", f"init.ban_from={first}", "eval.imagined_video=false"]) == 0
    after = torch.load(second / "checkpoint.pt", weights_only=True)["modules"]["world_model"]
    assert all(torch.equal(after[k], saved[k]) for k in ban_keys)  # frozen through the world-model stage
    assert any(not torch.equal(after[k], saved[k]) for k in saved if k.startswith("trunk."))


def test_cross_task_transfer_refuses_another_codebook_size(data, tmp_path):
    first = tmp_path / "task_a"
    args = ["train", "preset=debug", f"data.target_dir={data['target']}", f"data.source_dir={data['source']}"]
    assert main([*args, f"run_dir={first}", "stop_after=4"]) == 0
    with pytest.raises(ConfigError, match="build the model with the same model"):
        _build(data, f"init.ban_from={first}", "model.num_codes=7")


def test_no_intrinsic_gives_the_losses_of_a_run_without_the_intrinsic_term(data):
    """omega = 0 equals the paper's loss with the intrinsic term deleted, for the whole actor and value update."""
    _, ablation = _build(data, "algorithm=veorl_no_intrinsic")
    _, veorl = _build(data)  # same seed: same initial weights
    loss_off, loss_on = ablation.stages["policy"].steps[0].loss, veorl.stages["policy"].steps[0].loss
    original = loss_on._rewards

    def without_intrinsic(traj, extras=None, stats=None):
        _, task, intrinsic = original(traj, extras, stats)
        return task, task, intrinsic

    loss_on._rewards = without_intrinsic
    start = _target_batch(ablation)
    torch.manual_seed(11)
    a = loss_off(start)
    torch.manual_seed(11)
    b = loss_on(start)
    assert torch.equal(a["loss_actor"], b["loss_actor"])
    assert torch.equal(a["imagination", "target"], b["imagination", "target"])
    loss_on._rewards = original
    torch.manual_seed(11)
    assert not torch.equal(loss_on(start)["loss_actor"], a["loss_actor"])  # with the term, the loss differs


def test_every_stage_steps_a_fused_adam_on_cpu(data):
    _, run = _build(data, "algorithm=veorl")
    assert set(run.optimizers) >= {"model", "actor", "value"}
    for name, opt in run.optimizers.items():
        assert isinstance(opt, torch.optim.Adam) and opt.param_groups[0]["fused"], name
