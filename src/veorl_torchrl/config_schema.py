"""The structured config schema of a VeoRL training run: one dataclass per node of ``configs/train.yaml``.

:class:`TrainConfig` is the root; :func:`veorl_torchrl.config.to_train_config` merges a composed hydra config into
it (unknown keys and wrong types are refused) and :func:`veorl_torchrl.config.validate` checks the values.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "MMD_KINDS",
    "AlgorithmConfig",
    "BanConfig",
    "BanGateConfig",
    "BehaviorConfig",
    "CheckpointConfig",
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
]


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
    reward_warn_bound: float | None = 1e4  # warn when a target |reward| exceeds it (null: no check)
    batch_size: int = 16  # sequences per batch
    batch_length: int = 50  # target sequence length
    source_batch_size: int | None = None  # None: batch_size
    source_length: int = 25  # source clip length
    window_length: int | None = 200  # stage-2 target window the shortcut sequences are refined from
    source_fraction: float = 1.0  # use the first fraction of the source clips (an ablation: 0.25, 0.5, 1)
    pin_memory: bool = True  # device=cuda: copy each batch through pinned host memory, without blocking


@dataclass
class ModelConfig:
    """Sizes of the world model, the actor and the critic (``make_world_model`` arguments and the MLPs)."""

    cnn_depth: int = 32
    encoder_kernel: int = 4  # 4, stride 2 (reference code); 3 is one reading of the paper's "Conv3-32"
    # the image decoder's stride-2 transposed-conv kernels, e.g. [4, 4, 4, 6] for 48 px; null: 5s and 6s chosen for
    # env.image_size (DreamerV2's [5, 5, 6, 6] at 64 px, [5, 6, 6] at 32 px)
    decoder_kernels: list[int] | None = None
    # torch.compile (nn.Module.compile: the state dict keys stay) of the RSSM cells (the recurrent step of every
    # observe and imagination loop) and of the actor's and critic's MLPs; the first updates pay the compile time
    compile: bool = False
    # torch.compile's mode for model.compile: default | reduce-overhead (CUDA graphs of the compiled steps on a GPU; the
    # trainer marks each update as a new graph step) | max-autotune (autotuned kernels, CUDA graphs too) |
    # max-autotune-no-cudagraphs
    compile_mode: str = "default"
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
MMD_KINDS = ("linear", "kernel", "linear_normalized", "kernel_normalized")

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
class GuardConfig:
    """The divergence guard (:class:`~veorl_torchrl.trainers.divergence.DivergenceGuard`): a loss step whose
    loss term or gradient norm crosses a bound stops the run before it is stepped (null switches a bound off;
    non-finite values always stop). May change on resume."""

    max_loss: float | None = 1e6  # the largest |loss term| of a step
    max_grad_norm: float | None = 1e6  # the largest gradient norm before clipping
    growth: float | None = 1e3  # the largest gradient norm / median of the step's last `window` norms
    window: int = 200


@dataclass
class OptimConfig:
    model_lr: float = 3e-4
    model_eps: float = 1e-5
    actor_lr: float = 8e-5
    value_lr: float = 8e-5
    eps: float = 1e-5
    grad_clip: float = 100.0
    guard: GuardConfig = field(default_factory=GuardConfig)
    # fp32 | bf16 (autocast of each loss step's forward) | fp16 (autocast plus a GradScaler: a step whose scaled
    # gradients overflow is skipped and the scale lowered, as torch.amp does)
    precision: str = "fp32"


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
    keep_previous: bool = True  # keep the checkpoint before the latest as checkpoint.prev.pt
    allow_data_change: bool = False  # resume even if the target/source files changed since the checkpoint


@dataclass
class InitConfig:
    """Start from trained parts of another run (the paper's cross-task codebook transfer)."""

    ban_from: str | None = None  # a run folder or checkpoint.pt whose BAN (and codebook) is loaded
    freeze_ban: bool = True  # keep the loaded BAN fixed: no BAN stage, frozen in the world-model stage
    # a run folder or checkpoint.pt whose every module (world model, actor, critic, slow critic) is loaded: the
    # pretrained run an online finetuning starts from (`from` is a Python keyword, hence the name)
    from_run: str | None = None


@dataclass
class OnlineConfig:
    """The online phase after the offline stages (offline-to-online finetuning in ``env.*``): ``rounds`` rounds of
    ``episodes_per_round`` episodes collected with the current actor, then ``model_updates`` world-model updates
    (trunk, plan net, F_BC; the BAN and its codebook stay frozen) and ``policy_updates`` behaviour updates."""

    enabled: bool = False
    rounds: int = 20
    episodes_per_round: int = 1
    model_updates: int = 100  # world-model updates per round
    policy_updates: int = 100  # behaviour updates per round
    max_steps: int | None = None  # steps per online episode (null: the env's own limit)
    exploration: str = "sample"  # sample: the actor's sample | noise: its mode plus `noise`
    noise: float = 0.3  # Gaussian std (continuous) or the probability of a uniformly random action (discrete)
    buffer_start: str = "offline"  # offline: the online episodes join the target data | empty: only they are used
    # with buffer_start=offline: the share of each target batch drawn from the online episodes alone (balanced
    # sampling; 0: all rows alike, so a few online episodes are a tiny share of the batches)
    online_fraction: float = 0.0
    eval_interval_steps: int = 0  # evaluate every N online env steps (0: only at the end)
    workers: int = 1  # processes that roll a round's episodes in parallel (1: in the training process)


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
    online: OnlineConfig = field(default_factory=OnlineConfig)
    stop_after: int | None = None  # stop (checkpointed, resumable) after this many updates in all; for tests
