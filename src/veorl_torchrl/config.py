"""Structured config schemas of a VeoRL training run, and their validation.

The hydra yaml files under ``configs/`` (groups ``env``, ``algorithm``, ``model``, ``logger``, ``preset``) fill
:class:`TrainConfig`; :func:`to_train_config` merges a composed config into the schema (unknown keys and wrong
types are rejected by OmegaConf, naming the key) and :func:`validate` checks the values, raising
:class:`ConfigError` with the field, the value and what is allowed. This is the only library module that imports
hydra/OmegaConf.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

__all__ = [
    "AlgorithmConfig",
    "BanConfig",
    "BehaviorConfig",
    "CheckpointConfig",
    "ConfigError",
    "DataConfig",
    "EnvConfig",
    "EvalConfig",
    "LoggerConfig",
    "ModelConfig",
    "OptimConfig",
    "ScheduleConfig",
    "TrainConfig",
    "WorldModelLossConfig",
    "as_dict",
    "config_diff",
    "config_dir",
    "register_configs",
    "to_train_config",
    "validate",
]


def config_dir() -> Path:
    """The packaged hydra config folder (``veorl_torchrl/configs``, the repository's ``configs/``)."""
    return Path(__file__).resolve().parent / "configs"


class ConfigError(ValueError):
    """A config value that is not allowed; the message names the field, the value and the fix."""


@dataclass
class EnvConfig:
    """The target environment (evaluation) and what its frames look like."""

    name: str = "metaworld/button-press"  # metaworld/<task>, highway, crafter/<task>
    benchmark: str = "metaworld"  # metaworld | highway | crafter | synthetic: picks the paper's omega and eta defaults
    image_size: int = 64
    kwargs: dict[str, Any] = field(default_factory=dict)  # extra arguments of the env factory


@dataclass
class DataConfig:
    """Where the target dataset and the source clips are, and the batch shapes."""

    target_dir: str = "data/${env.name}/medium"
    source_dir: str | None = "data/source/${env.benchmark}"
    cache_dir: str | None = None
    batch_size: int = 16  # sequences per batch
    batch_length: int = 50  # target sequence length
    source_batch_size: int | None = None  # None: batch_size
    source_length: int = 25  # source clip length
    window_length: int | None = 200  # stage-2 target window the shortcut sequences are refined from
    source_fraction: float = 1.0  # use the first fraction of the source clips (an ablation: 0.25, 0.5, 1)


@dataclass
class ModelConfig:
    """Sizes of the world model, the actor and the critic (``make_world_model`` arguments and the MLPs)."""

    cnn_depth: int = 32
    encoder_kernel: int = 4  # 4, stride 2 (reference code); 3 is one reading of the paper's "Conv3-32"
    # floating pixels in [-0.5, 0.5] (centered) or [0, 1] (unit: TorchRL's ToTensorImage); uint8 is [0, 255] always
    pixel_range: str = "centered"
    deter_dim: int = 200
    hidden_dim: int = 200
    stoch_dim: int = 50
    stoch_type: str = "gaussian"  # gaussian | categorical
    num_classes: int = 32
    num_codes: int = 50
    ban_projection: str = "identity"  # identity (paper) | mlp (reference code)
    code_dim: int = 8
    ban_hidden: int = 128
    dead_code_steps: int = 0  # code_restart=steps: restart a code unused this many updates (0: no restarts)
    ban_input: str = "pair"  # pair [e_{t-1}, e_t] (paper, reference code) | difference [e_{t-1}, e_t - e_{t-1}]
    code_restart: str = "steps"  # steps (dead_code_steps) | ema (usage average, at most every interval updates)
    code_usage_decay: float = 0.99  # code_restart=ema: decay of the usage average per update, in [0, 1)
    code_usage_threshold: float = 0.05  # code_restart=ema: dead below this share of the uniform usage 1/K
    code_restart_interval: int = 50  # code_restart=ema: restart at most every this many updates
    codebook_kmeans_init: bool = False  # codebook = k-means centres of the first BAN batch's inputs
    behavior_head_mode: str = "categorical"  # categorical (paper) | regression (reference code)
    units: int = 400
    reward_layers: int = 2
    reward_ensemble: int = 1  # reward heads N (1: the paper's one head); N >= 2 for algorithm.behavior.pessimism
    discount_head: bool = False
    actor_layers: int = 4
    critic_layers: int = 3
    separate_ban_encoder: bool = False
    separate_plan_decoder: bool = False


# linear (paper) | kernel, each also on pooled-scale-normalised embeddings (ours: shrinking cannot satisfy it)
_MMD_KINDS = ("linear", "kernel", "linear_normalized", "kernel_normalized")

# DreamerV2's (and the reference code's) KL settings, the default of every stage
_KL_DEFAULTS = {"free_nats": 1.0, "kl_balance": 0.8}


@dataclass
class BanConfig:
    """Stage 1: ``BehaviorAbstractionLoss`` arguments."""

    alpha: float = 1.0
    beta: float = 1.0
    vq_distance: str = "l2"  # l2 (paper) | squared (reference code)
    mmd_weight: float = 5.0
    mmd_kind: str = "linear"  # linear (paper) | kernel | linear_normalized | kernel_normalized
    mmd_on: str = "embedding"  # embedding (paper) | behavior_input (ours: the BAN's projected pair inputs z_e)
    behavior_cloning: bool = True  # the paper's l_plan has BC; the reference code has none in stage 1
    # ours: also decode the plan prior reached with the code before its frame is seen (0: the paper's l_plan)
    prior_image_weight: float = 0.0
    # the one-step plan-net KL (DreamerV2's and the reference code's values): its batch-mean floor, prior share
    free_nats: float = _KL_DEFAULTS["free_nats"]
    kl_balance: float = _KL_DEFAULTS["kl_balance"]


@dataclass
class WorldModelLossConfig:
    """Stage 2: ``TwoStreamWorldModelLoss`` arguments."""

    mmd_weight: float = 5.0
    mmd_kind: str = "linear"
    # none: MMD in the BAN stage only (the paper's Algorithm 1) | shortcut: MMD here too, kept source shortcut
    # frames vs target trunk frames (ours; the reference code has a padded-frame MMD here)
    mmd_form: str = "none"
    use_source: bool = True
    # label the data once with the BAN when this stage starts (labels cached, checkpointed) instead of labelling
    # each sampled window with the BAN on every update: no labelling pass, and no label drift with a shared
    # encoder that keeps training here
    cached_labels: bool = False
    # TrunkLoss / PlanNetLoss keyword arguments; the KL settings are spelled out (DreamerV2's values)
    trunk: dict[str, Any] = field(default_factory=lambda: dict(_KL_DEFAULTS))
    plan: dict[str, Any] = field(default_factory=lambda: dict(_KL_DEFAULTS))


@dataclass
class BehaviorConfig:
    """Stage 3: imagination, actor and critic (``ImaginationActorLoss`` / ``LatentActor`` arguments)."""

    horizon: int = 14  # H steps: H + 1 states s_0 .. s_H, H targets; the paper's L = H + 1 = 15
    plan_stream: str = "rerooted"  # rerooted (reference code) | persistent | none (trunk only: dreamerv2)
    intrinsic_states: str = "sample"  # sample (paper, reference code) | mean (the priors' means: action-dependent)
    intrinsic_norm: str = "none"  # none (paper) | task (ours: r_bar to zero mean and the task reward's std)
    omega: float | None = None  # None: the paper's value for env.benchmark
    gamma: float = 0.99
    lmbda: float = 0.95
    rho: float | None = None  # None: 0 for continuous actions, 1 for discrete
    entropy_coef: float = 1e-4
    actor_dist: str | None = None  # None: truncated_normal (continuous) or onehot (discrete); normal = reference
    use_latent: bool = True
    # the slow critic (TorchRL target parameters of the actor loss): hard (HardUpdate: a copy every slow_interval
    # updates, the paper's and the reference code's) | soft (SoftUpdate: target += target_tau * (online - target)
    # every update; ours, an option)
    target_update: str = "hard"
    slow_interval: int = 100
    target_tau: float = 0.02  # used by target_update=soft (0.02: DreamerV3's slow-critic rate, a mean lag of 50)
    # next: r_hat(s_{t+1}), our correction (the reward head learns the DreamerV2 layout, reward on arrival) |
    # current: r_hat(s_t), the paper's Eq. 6 as written and the reference code
    reward_alignment: str = "next"
    reverse_lambda_bug: bool = False
    value_stop_grad: bool = False
    use_discount_head: bool = False
    # against model exploitation (ours; the defaults are the paper's): none | percentile (DreamerV3: the actor's
    # returns over max(1, S), S the EMA of their P95 - P5)
    return_norm: str = "none"
    entropy_scale: str = "none"  # none | return_scale (eta * max(1, S) instead; not with return_norm=percentile)
    pessimism: float = 0.0  # kappa: reward mean - kappa * std over model.reward_ensemble heads (MOPO-style)
    # the codebook-table fast path of the rollout and the stage-3 losses (TwoStreamImagination(fused=...)): true |
    # false (the plain computation, the reference; the same values up to float rounding)
    fused: bool = True


@dataclass
class BanGateConfig:
    """The check after the BAN stage (``analysis.ban_gate``): stop before stage 2 when, on the target data's
    labels, the codebook's perplexity or the codes' NMI with k-means clusters of the actions is below a bound.
    Running the same run folder again goes on past the gate."""

    enabled: bool = False
    min_perplexity: float = 3.0  # chosen on mechanism_small's tuning seed (configs/algorithm/veorl.yaml)
    min_action_nmi: float = 0.015
    clusters: int = 8  # k of the k-means over continuous actions (discrete actions are their own clusters)


@dataclass
class AlgorithmConfig:
    """``name``: ``veorl`` (BAN, two-stream world model, latent-conditioned behaviour) or ``dreamerv2`` (the
    paper's offline DreamerV2 baseline: the same trunk net, actor and critic; no BAN, plan net, source videos,
    latent input or intrinsic reward)."""

    name: str = "veorl"
    ban: BanConfig = field(default_factory=BanConfig)
    world_model: WorldModelLossConfig = field(default_factory=WorldModelLossConfig)
    behavior: BehaviorConfig = field(default_factory=BehaviorConfig)
    ban_gate: BanGateConfig = field(default_factory=BanGateConfig)


@dataclass
class OptimConfig:
    model_lr: float = 3e-4
    model_eps: float = 1e-5
    actor_lr: float = 8e-5
    value_lr: float = 8e-5
    eps: float = 1e-5
    grad_clip: float = 100.0


@dataclass
class ScheduleConfig:
    """How many updates each stage gets, and in what order.

    ``sequential``: ``ban_updates`` BAN updates, then ``world_model_updates``, then ``policy_updates`` (the
    reference code: 40k / 40k / 50k). ``alternating`` (the paper's Algorithm 1): ``rounds`` rounds of
    ``ban_updates / rounds`` BAN and ``world_model_updates / rounds`` world-model updates, then the policy.
    """

    kind: str = "sequential"  # sequential | alternating
    ban_updates: int = 40000
    world_model_updates: int = 40000
    policy_updates: int = 50000
    rounds: int = 4
    handover: list[str] = field(default_factory=lambda: ["warm_start_encoder", "warm_start_decoder"])


@dataclass
class EvalConfig:
    episodes: int = 50
    interval: int = 3000  # policy updates between evaluations (0: only at the end)
    at_start: bool = False  # also evaluate the untrained actor before the first policy update
    record: int = 3  # episodes of each evaluation written as a video
    max_steps: int | None = None  # None: the env's own limit
    imagined_video: bool = True


@dataclass
class LoggerConfig:
    backend: str = "csv"  # csv | tensorboard | wandb | none
    interval: int = 10  # updates between logged rows
    progress: bool = True
    project: str = "veorl"  # W&B project


@dataclass
class CheckpointConfig:
    interval: int = 1000  # updates between checkpoints (0: only at stage ends, the end and on interrupt)
    resume: bool = True  # continue from <run_dir>/checkpoint.pt when it exists


@dataclass
class InitConfig:
    """Start from trained parts of another run (the paper's cross-task codebook transfer)."""

    ban_from: str | None = None  # a run folder or checkpoint.pt whose BAN (and codebook) is loaded
    freeze_ban: bool = True  # keep the loaded BAN fixed: no BAN stage, frozen in the world-model stage


@dataclass
class TrainConfig:
    seed: int = 0
    device: str = "cpu"
    threads: int | None = 2  # torch intra-op threads (None: leave torch's default)
    run_dir: str = "runs/${env.name}/seed${seed}"
    env: EnvConfig = field(default_factory=EnvConfig)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    algorithm: AlgorithmConfig = field(default_factory=AlgorithmConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    init: InitConfig = field(default_factory=InitConfig)
    stop_after: int | None = None  # stop (checkpointed, resumable) after this many updates in all; for tests


BENCHMARKS = ("metaworld", "highway", "crafter", "synthetic")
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
    "algorithm.ban.mmd_kind": _MMD_KINDS,
    "algorithm.ban.mmd_on": ("embedding", "behavior_input"),
    "algorithm.world_model.mmd_kind": _MMD_KINDS,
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
    "logger.backend": ("csv", "tensorboard", "wandb", "none"),
}
HANDOVERS = ("warm_start_encoder", "warm_start_decoder")
_POSITIVE = (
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
        raise ConfigError(
            f"config key {key!r}: {message}. "
            "See configs/train.yaml and veorl_torchrl/config.py for the allowed keys and types."
        ) from err
    validate(merged)
    return merged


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


# Fields that may differ between a checkpoint and the run that resumes it (they do not change what is trained).
# (threads and device may change float rounding, nothing else; run_dir may move.)
RESUMABLE_FIELDS = (
    "logger",
    "checkpoint",
    "stop_after",
    "data.cache_dir",
    "eval.record",
    "threads",
    "device",
    "run_dir",
)


def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict) and node:
        out: dict[str, Any] = {}
        for key, value in node.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: node}


def config_diff(saved: dict, current: dict, *, ignore: tuple[str, ...] = RESUMABLE_FIELDS) -> dict[str, tuple]:
    """``{field: (saved value, current value)}`` of the dotted fields that differ, except under ``ignore``."""
    flat_saved, flat_current = _flatten(saved), _flatten(current)
    diff = {}
    for key in sorted(set(flat_saved) | set(flat_current)):
        if any(key == i or key.startswith(i + ".") for i in ignore):
            continue
        a, b = flat_saved.get(key, "<absent>"), flat_current.get(key, "<absent>")
        if a != b:
            diff[key] = (a, b)
    return diff


def as_dict(cfg: DictConfig) -> dict:
    """The resolved config as plain Python containers."""
    return OmegaConf.to_container(cfg, resolve=True)
