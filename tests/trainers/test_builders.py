"""The run's builders, each on its own config node: models (``cfg.model`` + the action space), buffers
(``cfg.data`` + caches + seed), losses (``cfg.algorithm``), stages / schedule / hand-overs, optimizers
(``cfg.optim``); ``build_run`` composes them in the order they draw from torch's generator; the world-model-only
builder ``veorl analyze`` uses builds nothing else."""

from __future__ import annotations

import dataclasses

import pytest
import torch
from torchrl.objectives import HardUpdate, SoftUpdate

from veorl_torchrl.config import ConfigError
from veorl_torchrl.modules import LatentActor, LatentCritic
from veorl_torchrl.objectives import TrunkLoss, TwoStreamWorldModelLoss
from veorl_torchrl.trainers.build import (
    BAN_GATE,
    ActionSpace,
    Models,
    WorldModelRun,
    build_buffers,
    build_handovers,
    build_losses,
    build_models,
    build_optimizers,
    build_run,
    build_schedule,
    build_stages,
    build_world_model,
    build_world_model_run,
    check_inputs,
    omega_default,
)

BOX = ActionSpace(4, False, [-1.0] * 4, [1.0] * 4)
ONE_HOT = ActionSpace(3, True, [0.0] * 3, [1.0] * 3)


@pytest.fixture
def debug(compose, data):
    """``debug(*overrides)`` -> ``(cfg, caches)`` of ``preset=debug`` on the tiny real datasets."""

    def _debug(*overrides: str):
        paths = f"data.target_dir={data['target']}", f"data.source_dir={data['source']}"
        cfg = compose("preset=debug", *paths, *overrides)
        return cfg, check_inputs(cfg, progress=False)

    return _debug


def _models(cfg, space=BOX) -> Models:
    return build_models(cfg.model, cfg.algorithm.behavior, space, image_size=cfg.env.image_size, device="cpu")


def _losses(cfg, models, space=BOX, omega=None):
    return build_losses(
        cfg.algorithm,
        models,
        space,
        omega=omega_default(cfg) if omega is None else omega,
        batch_length=cfg.data.batch_length,
        window_length=cfg.data.window_length,
    )


def _equal_weights(a: torch.nn.Module, b: torch.nn.Module) -> bool:
    sa, sb = a.state_dict(), b.state_dict()
    return sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


# ------------------------------------------------------------------------------------------ models
@pytest.mark.parametrize(("space", "dist"), [(BOX, "truncated_normal"), (ONE_HOT, "onehot")])
def test_build_models_reads_the_model_node_and_the_action_space(compose, space, dist):
    cfg = compose("preset=debug", "model.units=24", "algorithm.behavior.use_latent=false")
    models = _models(cfg, space)
    assert models.world_model.action_dim == space.dim
    assert models.actor.distribution == dist and not models.actor.use_latent and not models.critic.use_latent
    widths = {m.out_features for m in models.critic.modules() if isinstance(m, torch.nn.Linear)}
    assert widths == {24, 1}  # model.units wide, one value out
    if not space.discrete:
        assert torch.equal(models.actor.low, torch.tensor(space.low))


def test_build_models_refuses_a_distribution_that_does_not_fit_the_actions(compose):
    with pytest.raises(ConfigError, match=r"actor_dist='onehot' but the dataset's actions are continuous"):
        _models(compose("preset=debug", "algorithm.behavior.actor_dist=onehot"), BOX)
    with pytest.raises(ConfigError, match=r"actor_dist='truncated_normal' but .* discrete .*use onehot"):
        _models(compose("preset=debug", "algorithm.behavior.actor_dist=truncated_normal"), ONE_HOT)


def test_build_models_draws_the_world_model_then_the_actor_then_the_critic(compose):
    cfg = compose("preset=debug")
    torch.manual_seed(0)
    alone = build_world_model(cfg.model, BOX, image_size=cfg.env.image_size)
    sizes = alone.trunk.feature_dim, alone.ban.code_dim
    actor = LatentActor(*sizes, BOX.dim, layers=cfg.model.actor_layers, units=cfg.model.units, low=-1.0, high=1.0)
    critic = LatentCritic(*sizes, layers=cfg.model.critic_layers, units=cfg.model.units)
    torch.manual_seed(0)
    models = _models(cfg)
    assert _equal_weights(alone, models.world_model)
    assert _equal_weights(actor, models.actor) and _equal_weights(critic, models.critic)


# ------------------------------------------------------------------------------------------ the analysis builder
def test_world_model_run_builds_the_world_model_alone(debug):
    cfg, caches = debug("init.ban_from=/no/such/run")
    with pytest.raises(FileNotFoundError, match="init.ban_from='/no/such/run'"):
        build_run(cfg, caches)  # the full run loads init.ban_from ...
    torch.manual_seed(0)
    wm_run = build_world_model_run(cfg, caches)  # ... the world-model builder does not (the checkpoint's weights do)
    after_world_model_run = torch.rand(3)
    assert isinstance(wm_run, WorldModelRun)
    assert {f.name for f in dataclasses.fields(wm_run)} == {"world_model", "action_space", "caches"}
    assert wm_run.caches is caches and wm_run.action_space == ActionSpace.from_cache(caches["target"])
    # it draws the world model's weights and nothing else: no actor, critic, loss or buffer
    torch.manual_seed(0)
    build_world_model(cfg.model, wm_run.action_space, image_size=cfg.env.image_size)
    assert torch.equal(torch.rand(3), after_world_model_run)
    torch.manual_seed(0)
    run = build_run(*debug())
    assert not torch.equal(torch.rand(3), after_world_model_run)
    assert _equal_weights(wm_run.world_model, run.world_model)  # a run's checkpoint loads into it as it is
    assert not any(isinstance(m, LatentActor | LatentCritic) for m in wm_run.world_model.modules())


# ------------------------------------------------------------------------------------------ buffers
@pytest.mark.parametrize(
    ("overrides", "baseline", "members"),
    [
        ((), False, {"target", "source", "target_window"}),
        (("data.window_length=null",), False, {"target", "source"}),
        ((), True, {"target", "source"}),  # the baseline refines no shortcut windows
    ],
)
def test_build_buffers_reads_the_data_node_and_seeds_each_member(debug, overrides, baseline, members):
    cfg, caches = debug(*overrides)
    buffers, generators = build_buffers(cfg.data, caches, 7, baseline=baseline)
    assert set(buffers) == set(generators) == members
    offsets = {"target": 1, "source": 2, "target_window": 3}
    assert {name: g.initial_seed() for name, g in generators.items()} == {m: 7 + offsets[m] for m in members}
    lengths = {"target": cfg.data.batch_length, "source": cfg.data.source_length, "target_window": 12}
    for name in members:
        assert buffers[name].sample().batch_size == (cfg.data.batch_size, lengths[name])
    samples = []
    for seed in (7, 7, 8):  # the same seed samples the same sequences, another seed others
        torch.manual_seed(0)
        samples.append(build_buffers(cfg.data, caches, seed, baseline=baseline)[0]["target"].sample()["index"])
    assert torch.equal(samples[0], samples[1]) and not torch.equal(samples[0], samples[2])
    only_target = build_buffers(cfg.data, {"target": caches["target"]}, 7, baseline=baseline)[0]
    assert set(only_target) == members - {"source"}


# ------------------------------------------------------------------------------------------ losses
@pytest.mark.parametrize("algorithm", ["veorl", "dreamerv2"])
def test_build_losses_reads_the_algorithm_node(compose, algorithm):
    cfg = compose("preset=debug", f"algorithm={algorithm}", "algorithm.behavior.target_update=soft")
    models = _models(cfg)
    omega = 0.25 if algorithm == "veorl" else 0.0  # the baseline has no intrinsic reward
    losses = _losses(cfg, models, omega=omega)
    assert isinstance(losses.world_model, TrunkLoss if algorithm == "dreamerv2" else TwoStreamWorldModelLoss)
    assert losses.actor.omega == omega and losses.actor.rho == 0.0  # rho null: 0 for a box
    assert losses.actor.imagination.horizon == cfg.algorithm.behavior.horizon == 3
    assert isinstance(losses.slow_critic.updater, SoftUpdate)
    targets = list(losses.actor.target_critic_params.values(True, True))
    assert all(torch.equal(t, p) for t, p in zip(targets, models.critic.parameters(), strict=True))  # update 0
    assert losses.value.critic is models.critic and losses.ban.world_model is models.world_model


def test_build_losses_rho_and_updater_follow_the_actions_and_the_options(compose):
    cfg = compose("preset=debug")
    losses = _losses(cfg, _models(cfg, ONE_HOT), ONE_HOT)
    assert losses.actor.rho == 1.0  # rho null: REINFORCE for one-hot actions
    updater = losses.slow_critic.updater
    assert isinstance(updater, HardUpdate) and updater.value_network_update_interval == 2  # slow_interval


# ------------------------------------------------------------------------------- stages, schedule, hand-overs
@pytest.mark.parametrize(
    ("overrides", "ban_members", "wm_members"),
    [
        ((), ("target", "source"), ("target", "source", "target_window")),
        (("algorithm=veorl_no_source",), ("target",), ("target", "target_window")),
        (("algorithm=dreamerv2",), ("target",), ("target",)),
    ],
)
def test_build_stages_members_follow_the_algorithm_and_data_nodes(compose, overrides, ban_members, wm_members):
    cfg = compose("preset=debug", *overrides)
    models = _models(cfg)
    losses = _losses(cfg, models)
    stages = build_stages(cfg.algorithm, cfg.data, models, losses)
    assert list(stages) == ["ban", "world_model", "policy"]
    assert stages["ban"].members == ban_members and stages["world_model"].members == wm_members
    assert [s.loss for s in stages["policy"].steps] == [losses.actor, losses.value]
    (name, hook), *rest = stages["policy"].after_update
    assert name == "slow_critic" and not rest and hook.target_params_updater is losses.slow_critic.updater


def test_build_schedule_reads_the_schedule_and_init_nodes(compose):
    cfg = compose("preset=debug")
    stages = [p.stage for p in build_schedule(cfg.schedule, cfg.init)]
    assert stages == ["ban", "world_model", "policy"]
    assert [p.updates for p in build_schedule(cfg.schedule, cfg.init)] == [4, 4, 4]
    assert "ban" not in [p.stage for p in build_schedule(cfg.schedule, cfg.init, baseline=True)]
    frozen = compose("preset=debug", "init.ban_from=/some/run")
    assert "ban" not in [p.stage for p in build_schedule(frozen.schedule, frozen.init)]  # a loaded BAN stays fixed
    alternating = compose("preset=debug", "schedule.kind=alternating")
    assert len(build_schedule(alternating.schedule, alternating.init)) > len(stages)


def test_build_handovers_names_the_steps_of_the_config(debug):
    cfg, caches = debug("algorithm.world_model.cached_labels=true", "algorithm.ban_gate.enabled=true")
    world_model = build_world_model(cfg.model, BOX, image_size=cfg.env.image_size)
    schedule = build_schedule(cfg.schedule, cfg.init)
    handovers, label_cache = build_handovers(cfg, world_model, caches, schedule)
    names = [h.name for h in handovers]
    assert names == ["warm_start_encoder", "warm_start_decoder", "cache_labels", BAN_GATE]
    assert {h.phase_index for h in handovers} == {1} and label_cache is not None  # when the world-model phase starts
    baseline = debug("algorithm=dreamerv2")[0]
    baseline_schedule = build_schedule(baseline.schedule, baseline.init, baseline=True)
    assert build_handovers(baseline, world_model, caches, baseline_schedule) == ([], None)


# ------------------------------------------------------------------------------------------ optimizers
def test_build_optimizers_reads_the_optim_node(compose):
    cfg = compose("preset=debug", "optim.model_lr=0.01", "optim.actor_lr=0.02", "optim.value_lr=0.03", "optim.eps=0.5")
    models = _models(cfg)
    optimizers = build_optimizers(cfg.optim, models)
    modules = {"model": models.world_model, "actor": models.actor, "value": models.critic}
    for name, opt in optimizers.items():
        (group,) = opt.param_groups
        assert [id(p) for p in group["params"]] == [id(p) for p in modules[name].parameters()]
    assert [o.param_groups[0]["lr"] for o in optimizers.values()] == [0.01, 0.02, 0.03]
    assert optimizers["actor"].param_groups[0]["eps"] == optimizers["value"].param_groups[0]["eps"] == 0.5


# ------------------------------------------------------------------------------------------ the composition
def test_build_run_composes_the_builders_in_their_drawing_order(debug):
    cfg, caches = debug()
    torch.manual_seed(0)
    run = build_run(cfg, caches)
    after_run = torch.rand(3)
    torch.manual_seed(0)
    space = ActionSpace.from_cache(caches["target"])
    models = _models(cfg, space)
    buffers, _ = build_buffers(cfg.data, caches, cfg.seed)
    losses = _losses(cfg, models, space)
    build_stages(cfg.algorithm, cfg.data, models, losses)
    assert torch.equal(torch.rand(3), after_run)  # nothing else draws from torch's generator
    for ours, theirs in ((run.world_model, models.world_model), (run.actor, models.actor), (run.critic, models.critic)):
        assert _equal_weights(ours, theirs)
    assert set(run.buffers) == set(buffers) and set(run.optimizers) == {"model", "actor", "value"}
    assert run.slow_critic.loss is run.stages["policy"].steps[0].loss
