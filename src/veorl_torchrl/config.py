"""The config of a VeoRL training run: the schema (:mod:`~veorl_torchrl.config_schema`, re-exported here), its
validation, and what a resume may change (:mod:`~veorl_torchrl.config_resume`).

The hydra yaml files under ``configs/`` (groups ``env``, ``algorithm``, ``model``, ``logger``, ``preset``) fill
:class:`TrainConfig`; :func:`to_train_config` merges a composed config into the schema (unknown keys and wrong
types are rejected by OmegaConf, naming the key) and :func:`validate` checks the values, raising
:class:`ConfigError` with the field, the value and what is allowed (:mod:`~veorl_torchrl.config_overrides` turns
OmegaConf's errors on overrides into one line).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from veorl_torchrl.config_overrides import override_error_message, type_mismatch
from veorl_torchrl.config_resume import RESUMABLE_FIELDS, config_diff
from veorl_torchrl.config_schema import (
    MMD_KINDS,
    AlgorithmConfig,
    BanConfig,
    BanGateConfig,
    BehaviorConfig,
    CheckpointConfig,
    DataConfig,
    EnvConfig,
    EvalConfig,
    GuardConfig,
    InitConfig,
    LoggerConfig,
    ModelConfig,
    OnlineConfig,
    OptimConfig,
    ScheduleConfig,
    TrainConfig,
    WorldModelLossConfig,
)

__all__ = [
    "AlgorithmConfig",
    "BanConfig",
    "BanGateConfig",
    "BehaviorConfig",
    "CheckpointConfig",
    "RESUMABLE_FIELDS",
    "ConfigError",
    "DataConfig",
    "EnvConfig",
    "EvalConfig",
    "GuardConfig",
    "InitConfig",
    "LoggerConfig",
    "ModelConfig",
    "OnlineConfig",
    "OptimConfig",
    "ScheduleConfig",
    "TrainConfig",
    "WorldModelLossConfig",
    "as_dict",
    "config_diff",
    "config_dir",
    "override_error_message",
    "register_configs",
    "to_train_config",
    "validate",
]


def config_dir() -> Path:
    """The packaged hydra config folder (``veorl_torchrl/configs``, the repository's ``configs/``)."""
    return Path(__file__).resolve().parent / "configs"


class ConfigError(ValueError):
    """A config value that is not allowed; the message names the field, the value and the fix."""


BENCHMARKS = ("metaworld", "highway", "crafter", "synthetic")
COMPILE_MODES = ("default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")
CUDA_GRAPH_MODES = ("reduce-overhead", "max-autotune")  # torch.compile's modes that record CUDA graphs on a GPU
_CHOICES = {
    "env.benchmark": BENCHMARKS,
    "model.stoch_type": ("gaussian", "categorical"),
    "model.ban_projection": ("identity", "mlp"),
    "model.ban_input": ("pair", "difference"),
    "model.pixel_range": ("centered", "unit"),
    "model.code_restart": ("steps", "ema"),
    "model.behavior_head_mode": ("categorical", "regression"),
    "algorithm.name": ("veorl", "dreamerv2"),
    "algorithm.ban.vq_distance": ("l2", "squared"),
    "algorithm.ban.mmd_kind": MMD_KINDS,
    "algorithm.ban.mmd_on": ("embedding", "behavior_input"),
    "algorithm.world_model.mmd_kind": MMD_KINDS,
    "algorithm.world_model.mmd_form": ("shortcut", "none"),
    "algorithm.behavior.plan_stream": ("rerooted", "persistent", "none"),
    "algorithm.behavior.intrinsic_states": ("sample", "mean"),
    "algorithm.behavior.intrinsic_norm": ("none", "task"),
    "algorithm.behavior.actor_dist": (None, "truncated_normal", "normal", "onehot"),
    "algorithm.behavior.reward_alignment": ("next", "current"),
    "algorithm.behavior.return_norm": ("none", "percentile"),
    "algorithm.behavior.entropy_scale": ("none", "return_scale"),
    "algorithm.behavior.target_update": ("hard", "soft"),
    "schedule.kind": ("sequential", "alternating"),
    "online.exploration": ("sample", "noise"),
    "optim.precision": ("fp32", "bf16", "fp16"),
    "model.compile_mode": COMPILE_MODES,
    "online.buffer_start": ("offline", "empty"),
    "logger.backend": ("csv", "tensorboard", "wandb", "none"),
}
HANDOVERS = ("warm_start_encoder", "warm_start_decoder")
_POSITIVE = (
    "online.rounds",
    "online.episodes_per_round",
    "online.workers",
    "optim.guard.window",
    "env.image_size",
    "data.batch_size",
    "data.batch_length",
    "data.source_length",
    "model.cnn_depth",
    "model.encoder_kernel",
    "model.deter_dim",
    "model.hidden_dim",
    "model.stoch_dim",
    "model.num_codes",
    "model.code_dim",
    "model.units",
    "model.num_classes",
    "model.ban_hidden",
    "model.code_restart_interval",
    "model.reward_layers",
    "model.reward_ensemble",
    "model.actor_layers",
    "model.critic_layers",
    "algorithm.behavior.horizon",
    "algorithm.behavior.slow_interval",
    "schedule.rounds",
    "eval.episodes",
    "logger.interval",
)
_NON_NEGATIVE = (
    "schedule.ban_updates",
    "schedule.world_model_updates",
    "schedule.policy_updates",
    "online.model_updates",
    "online.policy_updates",
    "online.eval_interval_steps",
    "online.noise",
    "eval.interval",
    "eval.record",
    "checkpoint.interval",
    "seed",
    "model.dead_code_steps",
)
_WEIGHTS = (
    "algorithm.ban.alpha",
    "algorithm.ban.beta",
    "algorithm.ban.mmd_weight",
    "algorithm.ban.prior_image_weight",
    "algorithm.world_model.mmd_weight",
    "algorithm.behavior.entropy_coef",
)
# The KL settings of every stage: (free nats, KL balance) paths.
_KL_SETTINGS = (
    ("algorithm.ban.free_nats", "algorithm.ban.kl_balance"),
    ("algorithm.world_model.trunk.free_nats", "algorithm.world_model.trunk.kl_balance"),
    ("algorithm.world_model.plan.free_nats", "algorithm.world_model.plan.kl_balance"),
)
_OPTIONAL_BOUNDS = ("optim.guard.max_loss", "optim.guard.max_grad_norm", "optim.guard.growth", "data.reward_warn_bound")
_RATES = ("optim.model_lr", "optim.actor_lr", "optim.value_lr", "optim.model_eps", "optim.eps", "optim.grad_clip")


def register_configs() -> None:
    """Register :class:`TrainConfig` in hydra's ConfigStore as ``train_schema`` (for ``defaults`` lists)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name="train_schema", node=TrainConfig)


def to_train_config(cfg: DictConfig | dict) -> DictConfig:
    """Merge a composed config into the :class:`TrainConfig` schema and resolve it; then :func:`validate` it.

    Raises:
        ConfigError: an unknown key, a value of the wrong type, or a value :func:`validate` rejects.
    """
    schema = OmegaConf.structured(TrainConfig)
    # As plain containers, so that keys hydra force-added (``+key=value``) are checked against the schema too.
    plain = OmegaConf.to_container(cfg, resolve=False) if isinstance(cfg, DictConfig) else cfg
    try:
        merged = OmegaConf.merge(schema, plain)
        OmegaConf.resolve(merged)
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None)
        message = str(getattr(err, "msg", err)).splitlines()[0]
        mismatch = type_mismatch(err)
        if mismatch is not None:
            message = f"got {mismatch[1]!r}, expected {mismatch[2]}"
        raise ConfigError(
            f"config key {key!r}: {message}. "
            "See configs/train.yaml and veorl_torchrl/config.py for the allowed keys and types."
        ) from err
    validate(merged)
    return merged


def online_max_steps(cfg: DictConfig) -> int | None:
    """Steps per online episode: ``online.max_steps``, else ``eval.max_steps`` (None when neither is set)."""
    return cfg.online.max_steps if cfg.online.max_steps is not None else cfg.eval.max_steps


def behavior_uses_discount(cfg: DictConfig) -> bool:
    return bool(cfg.algorithm.behavior.use_discount_head)


def _get(cfg: DictConfig, path: str) -> Any:
    return OmegaConf.select(cfg, path, throw_on_missing=True)


def _validate_device(device: str) -> None:
    import torch

    try:
        torch.device(device)
    except (RuntimeError, TypeError):
        raise ConfigError(
            f"device={device!r} is not a torch device; use device=cpu, device=cuda or device=cuda:<index>."
        ) from None


def validate(cfg: DictConfig) -> None:
    """Check the values of a :class:`TrainConfig`; raise :class:`ConfigError` naming the field and the fix."""
    for path, allowed in _CHOICES.items():
        value = _get(cfg, path)
        if value not in allowed:
            raise ConfigError(f"{path}={value!r} is not allowed; expected one of {list(allowed)}.")
    for path in _POSITIVE:
        value = _get(cfg, path)
        if value < 1:
            raise ConfigError(f"{path}={value} must be >= 1.")
    for path in _NON_NEGATIVE:
        value = _get(cfg, path)
        if value < 0:
            raise ConfigError(f"{path}={value} must be >= 0.")
    _validate_device(cfg.device)
    for path in ("data.batch_length", "data.source_length", "model.num_codes"):
        if _get(cfg, path) < 2:
            raise ConfigError(f"{path}={_get(cfg, path)} must be >= 2 (frame pairs / more than one latent behaviour).")
    if behavior_uses_discount(cfg) and not cfg.model.discount_head:
        raise ConfigError(
            "algorithm.behavior.use_discount_head=true needs model.discount_head=true (a head to predict it)."
        )
    for path in _WEIGHTS:
        value = _get(cfg, path)
        if value < 0:
            raise ConfigError(f"{path}={value} must be >= 0.")
    _validate_kl_settings(cfg)
    _validate_online(cfg)
    if cfg.stop_after is not None and cfg.stop_after < 0:
        raise ConfigError(f"stop_after={cfg.stop_after} must be >= 0 (updates in all), or null to run to the end.")
    if not 0.0 <= cfg.model.code_usage_decay < 1.0:
        raise ConfigError(
            f"model.code_usage_decay={cfg.model.code_usage_decay} must be in [0, 1) (the usage average's decay per "
            "update; e.g. 0.99)."
        )
    if not 0.0 < cfg.model.code_usage_threshold < 1.0:
        raise ConfigError(
            f"model.code_usage_threshold={cfg.model.code_usage_threshold} must be in (0, 1) (a share of the uniform "
            "code usage 1/K; e.g. 0.05)."
        )
    if cfg.data.source_batch_size is not None and cfg.data.source_batch_size < 1:
        raise ConfigError(f"data.source_batch_size={cfg.data.source_batch_size} must be >= 1 or null (batch_size).")
    if cfg.eval.record > cfg.eval.episodes:
        raise ConfigError(
            f"eval.record={cfg.eval.record} exceeds eval.episodes={cfg.eval.episodes}; record at most every episode."
        )
    for path in _RATES:
        value = _get(cfg, path)
        if not value > 0:
            raise ConfigError(f"{path}={value} must be > 0.")
    for path in _OPTIONAL_BOUNDS:
        value = _get(cfg, path)
        if value is not None and not value > 0:
            raise ConfigError(f"{path}={value} must be > 0, or null to switch it off.")
    behavior = cfg.algorithm.behavior
    for name in ("gamma", "lmbda"):
        value = behavior[name]
        if not 0.0 <= value <= 1.0:
            raise ConfigError(f"algorithm.behavior.{name}={value} must be in [0, 1].")
    if behavior.rho is not None and not 0.0 <= behavior.rho <= 1.0:
        raise ConfigError(f"algorithm.behavior.rho={behavior.rho} must be in [0, 1] (or null for the default).")
    if not 0.0 < behavior.target_tau <= 1.0:
        raise ConfigError(
            f"algorithm.behavior.target_tau={behavior.target_tau} must be in (0, 1] (the share of the online critic "
            "moved into the slow one per update with target_update=soft)."
        )
    if behavior.omega is not None and behavior.omega < 0:
        raise ConfigError(f"algorithm.behavior.omega={behavior.omega} must be >= 0 (0 turns the intrinsic reward off).")
    for name in cfg.schedule.handover:
        if name not in HANDOVERS:
            raise ConfigError(f"schedule.handover contains {name!r}; allowed steps are {list(HANDOVERS)}.")
    if cfg.schedule.kind == "alternating":
        for name in ("ban_updates", "world_model_updates"):
            if cfg.schedule[name] % cfg.schedule.rounds:
                raise ConfigError(
                    f"schedule.{name}={cfg.schedule[name]} is not a multiple of schedule.rounds={cfg.schedule.rounds};"
                    " the alternating schedule splits it evenly over the rounds."
                )
    if cfg.data.window_length is not None and cfg.data.window_length < cfg.data.batch_length:
        raise ConfigError(
            f"data.window_length={cfg.data.window_length} is shorter than data.batch_length={cfg.data.batch_length};"
            " the shortcut window must be at least a batch sequence long (or null to refine the batch sequences)."
        )
    if not 0.0 < cfg.data.source_fraction <= 1.0:
        raise ConfigError(f"data.source_fraction={cfg.data.source_fraction} must be in (0, 1].")
    _validate_algorithm(cfg)
    _validate_exploitation_guards(cfg)
    _validate_env_name(cfg.env.name)
    _validate_image_size(cfg.env.image_size, cfg.model.decoder_kernels)
    if cfg.eval.max_steps is not None and cfg.eval.max_steps < 1:
        raise ConfigError(f"eval.max_steps={cfg.eval.max_steps} must be >= 1 or null (the env's own limit).")
    if cfg.threads is not None and cfg.threads < 1:
        raise ConfigError(f"threads={cfg.threads} must be >= 1 or null.")
    if cfg.algorithm.world_model.use_source and cfg.data.source_dir is None:
        raise ConfigError(
            "data.source_dir is null but algorithm.world_model.use_source is true; give the source clip folder or "
            "set algorithm.world_model.use_source=false."
        )
    if cfg.algorithm.ban.mmd_weight > 0 and cfg.data.source_dir is None:
        raise ConfigError(
            "data.source_dir is null but algorithm.ban.mmd_weight > 0 (MMD needs source frames); give the source "
            "clip folder or set algorithm.ban.mmd_weight=0."
        )
    wml = cfg.algorithm.world_model
    if wml.mmd_form != "none" and wml.mmd_weight > 0 and not wml.use_source:
        raise ConfigError(
            f"algorithm.world_model.mmd_form={wml.mmd_form!r} with algorithm.world_model.mmd_weight={wml.mmd_weight} "
            "needs source frames in the world-model stage, but algorithm.world_model.use_source is false; set "
            "algorithm.world_model.mmd_form=none (the paper), algorithm.world_model.mmd_weight=0 or "
            "algorithm.world_model.use_source=true."
        )


def _validate_env_name(name: str) -> None:
    """An unknown benchmark or task in ``env.name`` is a :class:`ConfigError` listing the choices or close
    matches (:func:`~veorl_torchrl.envs.registry.check_env_name`; nothing is built)."""
    from veorl_torchrl.envs.registry import check_env_name

    check_env_name(name, key="env.name")


def _override_list(values: Any) -> str:
    """``[4,4,4,6]``: a list as a hydra override writes it (no spaces, so that it pastes into a shell)."""
    return "[" + ",".join(map(str, values)) + "]"


def _validate_image_size(image_size: int, kernels: Any) -> None:
    """The image decoder can make ``env.image_size`` pixels with ``model.decoder_kernels`` (null: the default
    kernels); otherwise a :class:`ConfigError` with the sizes they make and kernels that make this one."""
    from veorl_torchrl.modules.encoders import check_image_size

    kernels = None if kernels is None else list(kernels)
    if kernels is not None and (not kernels or min(kernels) < 1):
        raise ConfigError(
            f"model.decoder_kernels={kernels} must be a non-empty list of kernel sizes >= 1, or null (the default "
            "kernels for env.image_size)."
        )
    try:
        check_image_size(image_size, kernels)
    except ValueError:
        raise ConfigError(_image_size_message(image_size, kernels)) from None


def _image_size_message(image_size: int, kernels: list[int] | None) -> str:
    """Why the decoder kernels cannot make ``image_size`` pixels: the sizes they make, and the fixes."""
    from veorl_torchrl.modules.encoders import decoder_image_sizes, suggest_decoder_kernels

    suggestion = suggest_decoder_kernels(image_size)
    fix = f"model.decoder_kernels={_override_list(suggestion)} (makes {image_size} px)" if suggestion else None
    defaults = ", ".join(map(str, decoder_image_sizes()))
    if kernels is None:
        return (
            f"env.image_size={image_size}: the image decoder's default kernels (model.decoder_kernels=null: "
            f"stride-2 stacks of 5s and 6s) make only {defaults} px images; use one of those sizes"
            + (f", or set {fix}." if fix else ".")
        )
    made = decoder_image_sizes(kernels)[0]
    return (
        f"env.image_size={image_size}: model.decoder_kernels={_override_list(kernels)} make {made} px images; set "
        f"env.image_size={made}, " + (f"{fix} " if fix else "") + "or model.decoder_kernels=null (the default "
        f"kernels, for {defaults} px)."
    )


def _validate_online(cfg: DictConfig) -> None:
    """The online phase's settings that depend on others (``online.*``, ``init.from_run``)."""
    online, init = cfg.online, cfg.init
    if init.from_run is not None and init.ban_from is not None:
        raise ConfigError(
            f"init.from_run={init.from_run!r} loads every module, the BAN included, and init.ban_from="
            f"{init.ban_from!r} loads the BAN again; set one of them (init.ban_from=null)."
        )
    if not online.enabled:
        return
    if online.max_steps is not None and online.max_steps < 1:
        raise ConfigError(f"online.max_steps={online.max_steps} must be >= 1, or null for eval.max_steps.")
    if online.max_steps is None and cfg.eval.max_steps is None:
        raise ConfigError(
            "online.enabled=true needs the steps per online episode (the growing buffer is sized by it): set "
            "online.max_steps (e.g. 500 for Meta-World), or eval.max_steps, which it defaults to."
        )
    if online.workers > online.episodes_per_round:
        raise ConfigError(
            f"online.workers={online.workers} > online.episodes_per_round={online.episodes_per_round}: each worker "
            "rolls whole episodes of a round, so the extra ones would idle; set online.workers<="
            f"{online.episodes_per_round}, or collect more episodes per round."
        )
    skipped_ban = (init.from_run is not None or init.ban_from is not None) and init.freeze_ban  # no BAN phase
    names = (
        ("world_model_updates", "policy_updates")
        if skipped_ban
        else ("ban_updates", "world_model_updates", "policy_updates")
    )
    if not 0.0 <= online.online_fraction < 1.0 or (online.online_fraction and online.buffer_start == "empty"):
        raise ConfigError(
            f"online.online_fraction={online.online_fraction} must be in [0, 1), and 0 with online.buffer_start=empty "
            "(every sample is an online one there)."
        )
    rows = online_max_steps(cfg) + 1  # frames per episode
    if online.buffer_start == "empty":  # every sequence comes from an online episode: it must fit in one
        lengths = {"data.batch_length": cfg.data.batch_length}
        if cfg.algorithm.name != "dreamerv2" and cfg.data.window_length is not None:
            lengths["data.window_length"] = cfg.data.window_length
        over = {k: v for k, v in lengths.items() if v > rows}
        if over:
            listed = ", ".join(f"{k}={v}" for k, v in over.items())
            raise ConfigError(
                f"online.buffer_start=empty samples only online episodes of at most {rows} frames (online.max_steps "
                f"+ 1), shorter than {listed}; lower {' and '.join(over)} to <= {rows} (window_length=null refines "
                "the shortcut sequences from the target batch), or raise online.max_steps."
            )
    offline = {k: cfg.schedule[k] for k in names}
    if online.buffer_start == "empty" and any(offline.values()):
        listed = ", ".join(f"schedule.{k}={v}" for k, v in offline.items() if v)
        raise ConfigError(
            f"online.buffer_start=empty trains only on the online episodes, but {listed} asks for offline updates "
            "before them; set those to 0 (and start from a pretrained run with init.from_run=...), or use "
            "online.buffer_start=offline."
        )
    if cfg.algorithm.world_model.cached_labels:
        raise ConfigError(
            "online.enabled=true with algorithm.world_model.cached_labels=true: the labels are computed once for the "
            "offline data, and the online episodes would have none; set algorithm.world_model.cached_labels=false."
        )


def _validate_kl_settings(cfg: DictConfig) -> None:
    """Free nats >= 0 and KL balance in [0, 1], for every stage's KL (an absent dict entry: the loss default)."""
    for free_path, balance_path in _KL_SETTINGS:
        free, balance = OmegaConf.select(cfg, free_path), OmegaConf.select(cfg, balance_path)
        if free is not None and (not _is_number(free) or free < 0):
            raise ConfigError(
                f"{free_path}={free!r} must be a number >= 0 (the floor of the KL's batch mean; 0 turns it off, "
                f"1.0 is DreamerV2's); set {free_path}=1.0."
            )
        if balance is not None and (not _is_number(balance) or not 0.0 <= balance <= 1.0):
            raise ConfigError(
                f"{balance_path}={balance!r} must be a number in [0, 1] (the prior-learning share of the KL "
                f"gradient; 0.8 is DreamerV2's); set {balance_path}=0.8."
            )


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


# What the offline DreamerV2 baseline must have (it has no BAN, plan net, source videos or latent behaviours).
DREAMER_SETTINGS = {
    "algorithm.behavior.plan_stream": "none",
    "algorithm.behavior.use_latent": False,
    "algorithm.behavior.omega": 0.0,
    "algorithm.world_model.use_source": False,
    "algorithm.ban.mmd_weight": 0.0,
    "algorithm.world_model.mmd_weight": 0.0,
}


def _validate_algorithm(cfg: DictConfig) -> None:
    behavior = cfg.algorithm.behavior
    if behavior.intrinsic_states == "mean" and behavior.plan_stream == "none":
        raise ConfigError(
            "algorithm.behavior.intrinsic_states='mean' but plan_stream='none' has no plan net and no intrinsic "
            "reward; set algorithm.behavior.intrinsic_states=sample."
        )
    if behavior.intrinsic_norm == "task" and behavior.plan_stream == "none":
        raise ConfigError(
            "algorithm.behavior.intrinsic_norm='task' but plan_stream='none' has no plan net and no intrinsic "
            "reward to normalise; set algorithm.behavior.intrinsic_norm=none."
        )
    if cfg.algorithm.name == "dreamerv2":
        for path, expected in DREAMER_SETTINGS.items():
            value = _get(cfg, path)
            if value != expected:
                raise ConfigError(
                    f"algorithm.name=dreamerv2 needs {path}={expected!r}, got {value!r}: the baseline has no BAN, "
                    "plan net, source videos or latent behaviours (use algorithm=dreamerv2, which sets them)."
                )
        if cfg.init.ban_from is not None:
            raise ConfigError("init.ban_from is set but algorithm.name=dreamerv2 has no BAN; remove init.ban_from.")
    elif behavior.plan_stream == "none":
        raise ConfigError(
            "algorithm.behavior.plan_stream='none' (trunk only) is the dreamerv2 baseline; with algorithm.name=veorl "
            "use 'rerooted' or 'persistent'."
        )


def _validate_exploitation_guards(cfg: DictConfig) -> None:
    """The return normalisation, the entropy scale and the reward ensemble's pessimism fit together."""
    behavior = cfg.algorithm.behavior
    if behavior.return_norm == "percentile" and behavior.entropy_scale == "return_scale":
        raise ConfigError(
            "algorithm.behavior.return_norm=percentile with algorithm.behavior.entropy_scale=return_scale counts the "
            "return scale S twice (returns divided by max(1, S), eta multiplied by it); set one of them to none."
        )
    kappa = behavior.pessimism
    if not kappa >= 0:
        raise ConfigError(f"algorithm.behavior.pessimism={kappa} must be >= 0 (0 turns the penalty off).")
    if kappa > 0 and cfg.model.reward_ensemble < 2:
        raise ConfigError(
            f"algorithm.behavior.pessimism={kappa} penalises the disagreement of reward heads, but "
            f"model.reward_ensemble={cfg.model.reward_ensemble}; set model.reward_ensemble=5 (any N >= 2) or "
            "algorithm.behavior.pessimism=0."
        )


def as_dict(cfg: DictConfig) -> dict:
    """The resolved config as plain Python containers."""
    return OmegaConf.to_container(cfg, resolve=True)
