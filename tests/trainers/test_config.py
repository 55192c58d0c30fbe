"""Tests of the training config schema, its validation and the hydra yaml files (veorl_torchrl.config, configs/)."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest
from omegaconf import DictConfig, OmegaConf

from veorl_torchrl.config import (
    HANDOVERS,
    RESUMABLE_FIELDS,
    ConfigError,
    TrainConfig,
    as_dict,
    config_diff,
    register_configs,
    to_train_config,
)

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
ENVS = {
    "metaworld_button_press": ("metaworld/button-press", "metaworld"),
    "metaworld_coffee_push": ("metaworld/coffee-push", "metaworld"),
    "metaworld_drawer_open": ("metaworld/drawer-open", "metaworld"),
    "metaworld_handle_press": ("metaworld/handle-press", "metaworld"),
    "metaworld_handle_pull": ("metaworld/handle-pull", "metaworld"),
    "metaworld_plate_slide": ("metaworld/plate-slide", "metaworld"),
    "metaworld_soccer": ("metaworld/soccer", "metaworld"),
    "highway": ("highway", "highway"),
    "highway_night": ("highway", "highway"),
    "crafter": ("crafter/harvest_log", "crafter"),
    "crafter_harvest_sand": ("crafter/harvest_sand", "crafter"),
    "crafter_cobblestone": ("crafter/cobblestone", "crafter"),
    "synthetic_reach": ("synthetic/reach", "synthetic"),
    "synthetic_reach_sparse": ("synthetic/reach-sparse", "synthetic"),
}
PRESETS = ("debug", "cpu_small", "cpu_bench", "paper", "reference", "minedojo_paper", "mechanism_small", "mw_medium")
MODELS = ("debug", "mechanism", "minedojo_paper", "paper", "small")


@pytest.fixture(scope="module")
def compose():
    """``compose(*overrides)`` -> the validated TrainConfig of ``train.yaml`` with those hydra overrides."""
    register_configs()
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):

        def _compose(*overrides: str) -> DictConfig:
            return to_train_config(hydra.compose("train", overrides=list(overrides)))

        yield _compose


@pytest.fixture(scope="module")
def check(compose):
    """``check(*overrides)``: like ``compose`` but merges dotted overrides into the composed default config
    without another hydra composition (fast; for the many validation cases)."""
    base = OmegaConf.to_container(hydra.compose("train"), resolve=False)

    def _check(*overrides: str) -> DictConfig:
        return to_train_config(OmegaConf.merge(OmegaConf.create(base), OmegaConf.from_dotlist(list(overrides))))

    return _check


@pytest.fixture(scope="module")
def built(compose, data):
    """``built(*overrides)``: ``build_run`` of the composed config on the tiny real datasets (models, losses,
    stages; nothing trained)."""
    from veorl_torchrl.trainers.build import build_run, check_inputs

    def _built(*overrides: str):
        cfg = compose(*overrides, f"data.target_dir={data['target']}", f"data.source_dir={data['source']}")
        return build_run(cfg, check_inputs(cfg, progress=False))

    return _built


def _preset(name: str) -> dict:
    """The values a preset yaml sets (without its defaults list)."""
    values = OmegaConf.to_container(OmegaConf.load(CONFIG_DIR / "preset" / f"{name}.yaml"))
    values.pop("defaults", None)
    return values


def test_the_yaml_groups_are_the_tested_ones():
    assert sorted(p.stem for p in (CONFIG_DIR / "env").glob("*.yaml")) == sorted(ENVS)
    assert sorted(p.stem for p in (CONFIG_DIR / "preset").glob("*.yaml")) == sorted(PRESETS)
    assert sorted(p.stem for p in (CONFIG_DIR / "model").glob("*.yaml")) == sorted(MODELS)


# ---------------------------------------------------------------- composition and precedence
def test_default_config_is_the_paper_form(compose):
    cfg = compose()
    assert isinstance(cfg, DictConfig)
    assert cfg.env.name == "metaworld/button-press" and cfg.env.benchmark == "metaworld"
    assert cfg.run_dir == "runs/metaworld/button-press/seed0"  # interpolations are resolved
    assert cfg.data.target_dir == "data/metaworld/button-press/medium"
    assert cfg.data.source_dir == "data/source/metaworld"
    # bugs and reference-code forms are never defaults
    assert cfg.algorithm.behavior.reverse_lambda_bug is False
    assert cfg.algorithm.behavior.value_stop_grad is False
    assert cfg.algorithm.behavior.omega is None
    assert cfg.model.ban_projection == "identity"
    assert cfg.model.behavior_head_mode == "categorical"
    assert cfg.algorithm.ban.vq_distance == "l2"
    assert cfg.model.cnn_depth == 32 and cfg.model.deter_dim == 200  # model: paper
    assert cfg.schedule.kind == "sequential"
    assert list(cfg.schedule.handover) == list(HANDOVERS)
    assert cfg.stop_after is None
    # the paper's L = 15 imagined states is 14 steps (README "Paper form and reference-code form")
    assert cfg.algorithm.behavior.horizon == 14
    # our corrections, each one key away from the paper's form (README table)
    assert cfg.algorithm.behavior.reward_alignment == "next"  # "current" is Eq. 6 as written
    assert cfg.algorithm.world_model.mmd_form == "none"  # Algorithm 1's BAN-stage-only MMD
    # every stage's KL settings are in the config, DreamerV2's values
    assert (cfg.algorithm.ban.free_nats, cfg.algorithm.ban.kl_balance) == (1.0, 0.8)
    assert dict(cfg.algorithm.world_model.trunk) == dict(cfg.algorithm.world_model.plan)
    assert dict(cfg.algorithm.world_model.trunk) == {"free_nats": 1.0, "kl_balance": 0.8}


def test_yaml_defaults_match_the_dataclass_defaults(compose):
    """Without a preset, train.yaml + its default groups give exactly the schema's defaults (one source of truth)."""
    from_yaml = as_dict(compose())
    from_schema = as_dict(OmegaConf.structured(TrainConfig))
    assert config_diff(from_schema, from_yaml, ignore=()) == {}


@pytest.mark.parametrize(
    ("env", "preset"),
    [(env, None) for env in sorted(ENVS)]
    + [(env, preset) for preset in PRESETS for env in ("metaworld_drawer_open", "highway", "crafter")],
)
def test_every_env_and_preset_composes_and_validates(compose, env, preset):
    overrides = [f"env={env}"] + ([f"preset={preset}"] if preset else [])
    cfg = compose(*overrides)
    name, benchmark = ENVS[env]
    assert cfg.env.name == name
    assert cfg.env.benchmark == benchmark
    assert cfg.run_dir == f"runs/{name}/seed0"
    assert cfg.data.source_dir == f"data/source/{benchmark}"
    if benchmark in ("highway", "crafter", "synthetic"):  # no long shortcut windows there, whatever the preset says
        assert cfg.data.window_length is None
    if benchmark == "crafter":
        assert cfg.model.stoch_type == "categorical"
    if preset is not None:  # the preset's schedule is used
        sizes = _preset(preset).get("schedule", {})
        for key, value in sizes.items():
            assert cfg.schedule[key] == value


def test_env_settings_hold_under_a_preset(compose):
    cfg = compose("env=crafter", "preset=cpu_small")
    # what is intrinsic to the env wins over the preset ...
    assert cfg.model.stoch_type == "categorical"
    assert cfg.model.discount_head is True
    assert cfg.algorithm.behavior.use_discount_head is True
    assert cfg.data.window_length is None  # cpu_small says 64
    # ... and the preset's sizes still apply
    assert cfg.model.cnn_depth == 16  # model: small
    preset = _preset("cpu_small")
    assert preset["data"]["window_length"] is not None
    assert cfg.data.batch_length == preset["data"]["batch_length"]
    assert cfg.data.batch_size == preset["data"]["batch_size"]
    assert cfg.schedule.ban_updates == preset["schedule"]["ban_updates"]
    assert cfg.optim.model_lr == preset["optim"]["model_lr"]
    # and without crafter, the preset's window is used
    assert compose("preset=cpu_small").data.window_length == preset["data"]["window_length"]


def test_reference_preset_turns_on_the_reference_forms(compose):
    cfg = compose("preset=reference")
    behavior = cfg.algorithm.behavior
    assert behavior.reverse_lambda_bug is True
    assert behavior.omega == 1.0
    assert behavior.actor_dist == "normal"
    assert behavior.reward_alignment == "current"
    assert behavior.value_stop_grad is True
    assert cfg.model.ban_projection == "mlp"
    assert cfg.model.behavior_head_mode == "regression"
    assert cfg.model.separate_ban_encoder is True and cfg.model.separate_plan_decoder is True
    assert cfg.algorithm.ban.vq_distance == "squared"
    assert cfg.algorithm.ban.behavior_cloning is False
    plan = {"form": "reference", "mask_kl": False, "bc_detach_input": True}
    assert dict(cfg.algorithm.world_model.plan) == {**plan, "free_nats": 1.0, "kl_balance": 0.8}  # KL: defaults
    # a stage-2 MMD, the closest offered form to the code's MMD over zero-padded frames
    assert cfg.algorithm.world_model.mmd_form == "shortcut"
    assert cfg.data.batch_size == 50


def test_debug_preset_is_tiny(compose):
    cfg = compose("preset=debug")
    assert cfg.env.image_size == 32
    assert cfg.model.cnn_depth == 4 and cfg.model.deter_dim == 16  # model: debug
    preset = _preset("debug")
    assert cfg.threads == preset["threads"]
    assert dict(cfg.schedule) == {**dict(compose().schedule), **preset["schedule"]}
    assert cfg.eval.max_steps == preset["eval"]["max_steps"]
    assert cfg.logger.progress is False


def test_paper_preset(compose):
    cfg = compose("preset=paper")
    assert cfg.device == "cuda" and cfg.threads is None
    assert cfg.model.units == 400 and cfg.data.window_length == 200


def test_cpu_bench_keeps_the_horizon_its_committed_results_were_measured_with(compose):
    assert compose("preset=cpu_bench").algorithm.behavior.horizon == 15
    assert compose("preset=cpu_small").algorithm.behavior.horizon == 14


def test_cpu_bench_keeps_the_stage2_mmd_its_committed_results_were_measured_with(compose):
    assert compose("preset=cpu_bench").algorithm.world_model.mmd_form == "shortcut"
    assert compose("preset=cpu_small").algorithm.world_model.mmd_form == "none"
    # the ablations still mean what they say under the benchmark preset
    no_mmd = compose("preset=cpu_bench", "algorithm=veorl_no_mmd").algorithm
    assert no_mmd.ban.mmd_weight == no_mmd.world_model.mmd_weight == 0.0
    no_source = compose("preset=cpu_bench", "algorithm=veorl_no_source").algorithm
    assert no_source.world_model.mmd_weight == 0.0 and not no_source.world_model.use_source


def test_minedojo_paper_preset_gives_the_papers_minedojo_column(compose):
    cfg = compose("env=crafter", "preset=minedojo_paper")
    model = cfg.model
    assert (model.deter_dim, model.hidden_dim, model.cnn_depth) == (4096, 1024, 96)
    assert (model.stoch_type, model.stoch_dim, model.num_classes) == ("categorical", 32, 32)
    assert (model.actor_layers, model.critic_layers, model.num_codes) == (5, 5, 50)
    assert (cfg.optim.model_lr, cfg.optim.actor_lr, cfg.optim.value_lr) == (1e-4, 3e-5, 3e-5)
    behavior = cfg.algorithm.behavior
    assert (behavior.entropy_coef, behavior.omega, behavior.rho, behavior.horizon) == (3e-4, 1e-5, 1.0, 14)
    assert cfg.schedule.ban_updates == 30000 and cfg.device == "cuda"
    # the default crafter setting is the CPU-sized one
    assert compose("env=crafter").model.deter_dim == 200


def test_minedojo_paper_sizes_reach_the_built_modules(built):
    """The MineDojo sizes build (on the CPU, a few seconds) and reach every module they name."""
    import torch

    torch.manual_seed(0)
    run = built(
        "preset=minedojo_paper",
        "device=cpu",
        "env.image_size=32",
        "data.batch_length=8",
        "data.window_length=12",
        "data.source_length=6",
    )
    wm = run.world_model
    assert wm.trunk.deter_dim == wm.plan.deter_dim == 4096
    assert wm.trunk.stoch_size == wm.plan.stoch_size == 32 * 32
    assert wm.trunk.feature_dim == 4096 + 32 * 32
    assert wm.encoder.net[0].out_channels == 96
    assert wm.trunk.input_stoch.out_features == wm.plan.input_stoch.out_features == 1024  # RSSM units
    assert wm.discount_head is not None
    for net, layers in ((run.actor, 5), (run.critic, 5)):
        linears = [m for m in net.modules() if isinstance(m, torch.nn.Linear)]
        assert len(linears) == layers + 1 and linears[0].out_features == 400, type(net).__name__
    lrs = {name: opt.param_groups[0]["lr"] for name, opt in run.optimizers.items()}
    assert lrs == {"model": 1e-4, "actor": 3e-5, "value": 3e-5}
    actor_loss = run.stages["policy"].steps[0].loss
    assert (actor_loss.omega, actor_loss.rho, actor_loss.entropy_coef) == (1e-5, 1.0, 3e-4)
    assert actor_loss.imagination.horizon == 14


def test_intrinsic_states_reach_the_rollout_and_need_a_plan_net(compose, built):
    assert compose().algorithm.behavior.intrinsic_states == "sample"  # the paper's form stays the default
    run = built("preset=debug", "algorithm.behavior.intrinsic_states=mean")
    assert run.stages["policy"].steps[0].loss.imagination.intrinsic_states == "mean"
    with pytest.raises(ConfigError, match=r"intrinsic_states='mean' but plan_stream='none'"):
        compose("algorithm=dreamerv2", "algorithm.behavior.intrinsic_states=mean")
    with pytest.raises(ConfigError, match=r"algorithm.behavior.intrinsic_states='x' is not allowed"):
        compose("algorithm.behavior.intrinsic_states=x")


def test_encoder_kernel_reaches_the_built_encoder(compose, built):
    import torch

    run = built("preset=debug", "model.encoder_kernel=3")
    kernels = {m.kernel_size for m in run.world_model.encoder.modules() if isinstance(m, torch.nn.Conv2d)}
    assert kernels == {(3, 3)}
    with pytest.raises(ConfigError, match=r"model.encoder_kernel=0 must be >= 1"):
        compose("model.encoder_kernel=0")


def test_command_line_overrides_win_over_the_preset(compose):
    cfg = compose("preset=debug", "env.image_size=64", "model.cnn_depth=8", "seed=3")
    assert cfg.env.image_size == 64  # the preset's is 32
    assert cfg.model.cnn_depth == 8
    assert cfg.run_dir == "runs/metaworld/button-press/seed3"


def test_alternating_debug_schedule_validates(compose):
    cfg = compose("preset=debug", "schedule.kind=alternating")
    assert cfg.schedule.kind == "alternating" and cfg.schedule.rounds == 2


# ---------------------------------------------------------------- ConfigError
@pytest.mark.parametrize(
    ("override", "parts"),
    [
        ("model.stoch_type=fancy", ["model.stoch_type", "'fancy'", "['gaussian', 'categorical']"]),
        ("schedule.kind=random", ["schedule.kind", "'random'", "['sequential', 'alternating']"]),
        ("logger.backend=mlflow", ["logger.backend", "'mlflow'", "['csv', 'tensorboard', 'wandb', 'none']"]),
        ("env.benchmark=dmc", ["env.benchmark", "'dmc'", "['metaworld', 'highway', 'crafter', 'synthetic']"]),
        (
            "algorithm.world_model.mmd_form=padded",
            ["algorithm.world_model.mmd_form", "'padded'", "['shortcut', 'none']"],
        ),
        (
            "algorithm.behavior.actor_dist=beta",
            ["algorithm.behavior.actor_dist", "'beta'", "[None, 'truncated_normal', 'normal', 'onehot']"],
        ),
    ],
)
def test_value_outside_a_choice_list(check, override, parts):
    with pytest.raises(ConfigError) as info:
        check(override)
    message = str(info.value)
    for part in parts:
        assert part in message
    assert "is not allowed" in message


def test_choice_error_through_hydra(compose):
    with pytest.raises(ConfigError, match=r"^model\.stoch_type='fancy' is not allowed; expected one of \['gaussian', "):
        compose("model.stoch_type=fancy")


@pytest.mark.parametrize(
    "override", ["data.batch_size=0", "model.cnn_depth=-2", "env.image_size=0", "algorithm.behavior.horizon=0"]
)
def test_non_positive_size(check, override):
    field, value = override.split("=")
    with pytest.raises(ConfigError, match=rf"^{field}={value} must be >= 1\.$"):
        check(override)


@pytest.mark.parametrize(
    "field", ["schedule.ban_updates", "schedule.world_model_updates", "schedule.policy_updates", "eval.interval"]
)
def test_negative_update_counts(check, field):
    with pytest.raises(ConfigError, match=rf"^{field}=-1 must be >= 0\.$"):
        check(f"{field}=-1")


def test_zero_update_counts_are_allowed(check):
    cfg = check("schedule.ban_updates=0", "schedule.policy_updates=0")
    assert cfg.schedule.ban_updates == 0 and cfg.schedule.policy_updates == 0


@pytest.mark.parametrize("value", ["1.5", "-0.1"])
@pytest.mark.parametrize("name", ["gamma", "lmbda"])
def test_discounts_outside_unit_interval(check, name, value):
    with pytest.raises(ConfigError, match=rf"algorithm\.behavior\.{name}={value} must be in \[0, 1\]"):
        check(f"algorithm.behavior.{name}={value}")


def test_gamma_bounds_are_inclusive(check):
    assert check("algorithm.behavior.gamma=1.0").algorithm.behavior.gamma == 1.0
    assert check("algorithm.behavior.gamma=0.0").algorithm.behavior.gamma == 0.0


def test_rates_must_be_positive(check):
    with pytest.raises(ConfigError, match=r"optim\.model_lr=0\.0 must be > 0"):
        check("optim.model_lr=0.0")


def test_unknown_handover(compose):
    with pytest.raises(ConfigError) as info:
        compose("schedule.handover=[warm_start_encoder,warm_start_everything]")
    message = str(info.value)
    assert "schedule.handover" in message and "'warm_start_everything'" in message
    assert "['warm_start_encoder', 'warm_start_decoder']" in message


def test_empty_handover_is_allowed(check):
    assert list(check("schedule.handover=[]").schedule.handover) == []


@pytest.mark.parametrize("field", ["ban_updates", "world_model_updates"])
def test_alternating_counts_must_divide_into_rounds(check, field):
    with pytest.raises(ConfigError) as info:
        check("schedule.kind=alternating", "schedule.rounds=4", f"schedule.{field}=10")
    message = str(info.value)
    assert f"schedule.{field}=10" in message and "schedule.rounds=4" in message


def test_sequential_counts_need_not_divide_into_rounds(check):
    assert check("schedule.rounds=3", "schedule.ban_updates=10").schedule.ban_updates == 10


def test_window_shorter_than_batch_length(check):
    with pytest.raises(ConfigError) as info:
        check("data.batch_length=50", "data.window_length=49")
    message = str(info.value)
    assert "data.window_length=49" in message and "data.batch_length=50" in message
    # equal lengths and no window are fine
    assert check("data.batch_length=50", "data.window_length=50").data.window_length == 50
    assert check("data.window_length=null").data.window_length is None


def test_unknown_key_forced_in(compose):
    with pytest.raises(ConfigError) as info:
        compose("+model.foo=1")
    assert "'model.foo'" in str(info.value)


def test_unknown_top_level_key_in_a_plain_dict():
    with pytest.raises(ConfigError) as info:
        to_train_config({"nonsense": 1})
    assert "'nonsense'" in str(info.value)


def test_wrong_type_in_a_plain_dict():
    with pytest.raises(ConfigError) as info:
        to_train_config({"model": {"cnn_depth": "deep"}})
    assert "'model.cnn_depth'" in str(info.value)


def test_plain_dict_fills_the_schema_defaults():
    cfg = to_train_config({"env": {"name": "highway", "benchmark": "highway"}, "seed": 7})
    assert cfg.run_dir == "runs/highway/seed7"
    assert cfg.data.source_dir == "data/source/highway"
    assert cfg.model.cnn_depth == 32


def test_source_dir_null_with_use_source(compose):
    with pytest.raises(ConfigError) as info:
        compose("data.source_dir=null")
    message = str(info.value)
    assert "data.source_dir" in message and "algorithm.world_model.use_source" in message


def test_source_dir_null_with_mmd(check):
    with pytest.raises(ConfigError) as info:
        check("data.source_dir=null", "algorithm.world_model.use_source=false")
    message = str(info.value)
    assert "data.source_dir" in message and "algorithm.ban.mmd_weight" in message


def test_stage2_mmd_without_source_frames_is_refused(check):
    with pytest.raises(ConfigError) as info:
        check("algorithm.world_model.mmd_form=shortcut", "algorithm.world_model.use_source=false")
    message = str(info.value)
    for part in ("algorithm.world_model.mmd_form='shortcut'", "mmd_weight=5.0", "use_source is false",
                 "algorithm.world_model.mmd_form=none"):  # fmt: skip
        assert part in message
    # the paper's form (the default) needs no source frames in that stage
    assert not check("algorithm.world_model.use_source=false").algorithm.world_model.use_source


@pytest.mark.parametrize(
    ("override", "parts"),
    [
        ("algorithm.ban.free_nats=-0.5", ["algorithm.ban.free_nats=-0.5", ">= 0", "set algorithm.ban.free_nats=1.0"]),
        ("algorithm.world_model.trunk.free_nats=-1", ["algorithm.world_model.trunk.free_nats=-1", ">= 0"]),
        ("algorithm.world_model.plan.free_nats=abc", ["algorithm.world_model.plan.free_nats='abc'", "a number"]),
        ("algorithm.ban.kl_balance=1.5", ["algorithm.ban.kl_balance=1.5", "in [0, 1]", "=0.8"]),
        ("algorithm.world_model.plan.kl_balance=-0.1", ["algorithm.world_model.plan.kl_balance=-0.1", "in [0, 1]"]),
    ],
)
def test_kl_settings_are_checked(check, override, parts):
    with pytest.raises(ConfigError) as info:
        check(override)
    for part in parts:
        assert part in str(info.value)


def test_kl_settings_of_every_stage_reach_the_built_losses(built):
    run = built(
        "preset=debug",
        "algorithm.ban.free_nats=0.25",
        "algorithm.ban.kl_balance=0.5",
        "algorithm.world_model.trunk.free_nats=0.0",
        "algorithm.world_model.trunk.kl_balance=0.6",
        "algorithm.world_model.plan.free_nats=3.0",
    )
    ban, wm = run.stages["ban"].steps[0].loss, run.stages["world_model"].steps[0].loss
    assert (ban.free_nats, ban.kl_balance) == (0.25, 0.5)
    assert (wm.trunk_loss.free_nats, wm.trunk_loss.kl_balance) == (0.0, 0.6)
    assert (wm.plan_loss.free_nats, wm.plan_loss.kl_balance) == (3.0, 0.8)
    # the offline DreamerV2 baseline's world model is the trunk loss alone: the same key
    dreamer = built("preset=debug", "algorithm=dreamerv2", "algorithm.world_model.trunk.free_nats=2.0")
    assert dreamer.stages["world_model"].steps[0].loss.free_nats == 2.0


def test_source_dir_null_is_fine_without_source_users(check):
    cfg = check("data.source_dir=null", "algorithm.world_model.use_source=false", "algorithm.ban.mmd_weight=0")
    assert cfg.data.source_dir is None


@pytest.mark.parametrize(
    ("override", "part"),
    [
        ("eval.max_steps=0", "eval.max_steps=0 must be >= 1 or null"),
        ("threads=0", "threads=0 must be >= 1 or null"),
        ("algorithm.behavior.rho=2.0", "algorithm.behavior.rho=2.0 must be in [0, 1]"),
        ("algorithm.behavior.omega=-1.0", "algorithm.behavior.omega=-1.0 must be >= 0"),
    ],
)
def test_other_range_checks(check, override, part):
    with pytest.raises(ConfigError) as info:
        check(override)
    assert part in str(info.value)


# ---------------------------------------------------------------- config_diff
def test_config_diff_lists_exactly_the_differing_dotted_fields():
    saved = {
        "seed": 0,
        "model": {"cnn_depth": 32, "units": 400, "stoch_type": "gaussian"},
        "algorithm": {"behavior": {"gamma": 0.99, "omega": None}, "ban": {"alpha": 1.0}},
        "schedule": {"handover": ["warm_start_encoder"]},
        "old": 1,
    }
    current = {
        "seed": 0,
        "model": {"cnn_depth": 16, "units": 400, "stoch_type": "gaussian"},
        "algorithm": {"behavior": {"gamma": 0.99, "omega": 0.05}, "ban": {"alpha": 1.0}},
        "schedule": {"handover": ["warm_start_encoder", "warm_start_decoder"]},
        "new": {"x": 2},
    }
    assert config_diff(saved, current) == {
        "algorithm.behavior.omega": (None, 0.05),
        "model.cnn_depth": (32, 16),
        "new.x": ("<absent>", 2),
        "old": (1, "<absent>"),
        "schedule.handover": (["warm_start_encoder"], ["warm_start_encoder", "warm_start_decoder"]),
    }
    assert config_diff(saved, saved) == {}


def test_config_diff_ignores_the_resumable_fields():
    saved = {
        "logger": {"backend": "csv", "interval": 10},
        "checkpoint": {"interval": 100},
        "stop_after": 5,
        "data": {"cache_dir": "a", "batch_size": 16},
        "eval": {"record": 3, "episodes": 50},
        "threads": 2,
        "seed": 0,
    }
    current = {
        "logger": {"backend": "wandb", "interval": 1, "project": "x"},
        "checkpoint": {"interval": 7},
        "stop_after": None,
        "data": {"cache_dir": None, "batch_size": 16},
        "eval": {"record": 0, "episodes": 50},
        "seed": 0,
    }
    assert config_diff(saved, current) == {}
    assert set(RESUMABLE_FIELDS) >= {"logger", "stop_after"}
    # ... but only those: a sibling with the same prefix, or another field of the same group, is compared
    saved["logger_extra"], current["logger_extra"] = 1, 2
    current["eval"]["episodes"] = 10
    assert config_diff(saved, current) == {"eval.episodes": (50, 10), "logger_extra": (1, 2)}


def test_config_diff_custom_ignore():
    saved, current = {"a": {"b": 1, "c": 2}, "d": 3}, {"a": {"b": 5, "c": 6}, "d": 4}
    assert config_diff(saved, current, ignore=("a",)) == {"d": (3, 4)}
    assert config_diff(saved, current, ignore=("a.b",)) == {"a.c": (2, 6), "d": (3, 4)}
    assert config_diff(saved, current, ignore=()) == {"a.b": (1, 5), "a.c": (2, 6), "d": (3, 4)}


def test_config_diff_of_composed_configs(compose):
    a, b = as_dict(compose()), as_dict(compose("preset=debug", "logger.interval=5"))
    diff = config_diff(a, b)
    assert diff["env.image_size"] == (64, 32)
    assert diff["model.cnn_depth"] == (32, 4)
    assert not any(k.startswith("logger.") or k == "threads" for k in diff)


def test_an_unknown_device_is_a_config_error_naming_the_choices(compose):
    with pytest.raises(ConfigError, match=r"device='banana' is not a torch device; use device=cpu, device=cuda"):
        compose("device=banana")
    assert compose("device=cuda:1").device == "cuda:1"  # a valid device string passes the check (no GPU needed)


# ---------------------------------------------------------------- image sizes, env names, wrong types


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("size", [32, 64])
def test_every_model_takes_the_image_sizes_of_the_configs(compose, model, size):
    cfg = compose(f"model={model}", f"env.image_size={size}")
    assert cfg.model.decoder_kernels is None and cfg.env.image_size == size


def test_an_image_size_the_decoder_cannot_make_fails_the_config_check(check):
    with pytest.raises(ConfigError) as info:
        check("env.image_size=48")
    message = str(info.value)
    assert message.startswith("env.image_size=48: ") and "32, 36, 61, 62, 64" in message
    assert "model.decoder_kernels=[4,4,4,6] (makes 48 px)" in message
    with pytest.raises(ConfigError, match=r"model.decoder_kernels=\[5,5,6,6\] make 64 px.*env.image_size=64"):
        check("env.image_size=32", "model.decoder_kernels=[5,5,6,6]")
    with pytest.raises(ConfigError, match="model.decoder_kernels=\\[\\] must be a non-empty list"):
        check("model.decoder_kernels=[]")
    assert check("env.image_size=48", "model.decoder_kernels=[4,4,4,6]").model.decoder_kernels == [4, 4, 4, 6]


def test_decoder_kernels_build_a_world_model_for_their_image_size(compose):
    import torch

    from veorl_torchrl.trainers.build import ActionSpace, build_world_model

    cfg = compose("preset=debug", "env.image_size=48", "model.decoder_kernels=[4,4,4,6]")
    world_model = build_world_model(cfg.model, ActionSpace(2, False, [-1.0] * 2, [1.0] * 2), image_size=48)
    kernels = [m.kernel_size[0] for m in world_model.decoder.modules() if isinstance(m, torch.nn.ConvTranspose2d)]
    assert kernels == [4, 4, 6] and world_model.decoder.first_bias.shape == (4 * cfg.model.cnn_depth,)
    frames = world_model.decoder(torch.zeros(2, 5, world_model.trunk.feature_dim))
    assert frames.shape == (2, 5, 3, 48, 48)
    embed = world_model.encoder(torch.zeros(2, 3, 48, 48, dtype=torch.uint8))
    assert embed.shape == (2, world_model.encoder.out_features)


def test_the_default_decoder_kernels_spelled_out_build_the_same_model(compose):
    import torch

    from veorl_torchrl.trainers.build import ActionSpace, build_world_model

    space = ActionSpace(2, False, [-1.0] * 2, [1.0] * 2)
    states = []
    for kernels in ("null", "[5,5,6,6]"):
        cfg = compose("model=small", f"model.decoder_kernels={kernels}")
        torch.manual_seed(0)
        states.append(build_world_model(cfg.model, space, image_size=64).state_dict())
    assert list(states[0]) == list(states[1])
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])


@pytest.mark.parametrize(
    ("name", "parts"),
    [
        ("metaworld/nope-v3", ["env.name='metaworld/nope-v3'", "unknown Meta-World task", "close matches"]),
        ("crafter/harvest_wood", ["env.name='crafter/harvest_wood'", "harvest_log"]),
        ("synthetic/push", ["unknown synthetic task 'push'", "reach-sparse"]),
        ("metaworl/reach", ["unknown benchmark 'metaworl'", "did you mean 'metaworld'"]),
        ("highway/fast", ["highway takes no task"]),
    ],
)
def test_an_unknown_env_name_fails_the_config_check(check, name, parts):
    with pytest.raises(ConfigError) as info:
        check(f"env.name={name}")
    assert all(part in str(info.value) for part in parts), str(info.value)


def test_a_wrong_type_names_the_key_the_value_and_the_type():
    with pytest.raises(ConfigError) as info:
        to_train_config({"data": {"batch_size": "abc"}})
    assert "'data.batch_size': got 'abc', expected an int" in str(info.value)
    with pytest.raises(ConfigError, match=r"'model.decoder_kernels': got 5, expected a list of ints or null"):
        to_train_config({"model": {"decoder_kernels": 5}})
