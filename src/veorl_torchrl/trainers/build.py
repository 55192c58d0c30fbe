"""Build everything a training run needs from a validated :class:`~veorl_torchrl.config.TrainConfig`.

:func:`check_inputs` opens the datasets and the env before anything trains, so a wrong path, an image size or
an action space that does not match fails first, with the fix in the message. :func:`build_run` then makes the
world model, the actor and critic, the losses, the three :class:`~veorl_torchrl.trainers.stages.Stage` objects,
the schedule, the named hand-over steps, the replay buffers (one seeded generator each) and the optimizers.
"""

from __future__ import annotations

import inspect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from torch import nn
from torchrl.objectives.utils import TargetNetUpdater
from torchrl.trainers import TargetNetUpdaterHook

from veorl_torchrl.atomic_files import write_text_atomic
from veorl_torchrl.config import ConfigError
from veorl_torchrl.data import keys
from veorl_torchrl.data.cache import DatasetCache, load_cache
from veorl_torchrl.data.replay import make_sequence_buffer
from veorl_torchrl.envs.registry import paper_omega
from veorl_torchrl.modules import LatentActor, LatentCritic, TwoStreamImagination, make_world_model
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives import (
    BehaviorAbstractionLoss,
    ImaginationActorLoss,
    ImaginationValueLoss,
    PlanNetLoss,
    TrunkLoss,
    TwoStreamWorldModelLoss,
    start_states,
)
from veorl_torchrl.objectives.actor_critic import make_target_updater
from veorl_torchrl.trainers.checkpoint import load_checkpoint
from veorl_torchrl.trainers.label_cache import BanLabelCache, frame_labels
from veorl_torchrl.trainers.optimizers import adam
from veorl_torchrl.trainers.stages import HandOver, LossStep, Phase, Stage, StopTraining, first_phase_of, make_schedule

__all__ = [
    "BAN_GATE",
    "ActionSpace",
    "Run",
    "SlowCriticState",
    "build_run",
    "check_inputs",
    "entropy_default",
    "omega_default",
]

_MODEL_ONLY = ("actor_layers", "critic_layers")


@dataclass
class ActionSpace:
    """The target data's action space: ``dim`` entries, one-hot (discrete) or a box ``[low, high]``."""

    dim: int
    discrete: bool
    low: list[float]
    high: list[float]

    @classmethod
    def from_cache(cls, cache: DatasetCache) -> ActionSpace:
        dim = cache.action_dim
        space = (cache.metadata or {}).get("action_space") or {}
        if space.get("type") == "Discrete":
            return cls(dim, True, [0.0] * dim, [1.0] * dim)
        low, high = space.get("low", -1.0), space.get("high", 1.0)
        low = [float(low)] * dim if not isinstance(low, list) else [float(v) for v in low]
        high = [float(high)] * dim if not isinstance(high, list) else [float(v) for v in high]
        return cls(dim, False, low, high)


class SlowCriticState:
    """The slow critic's part of a checkpoint (``Run.modules()["slow"]``): the actor loss's TorchRL target
    parameters (``target_critic_params.<name>``) and its updater's progress (``updater.counter`` of
    ``HardUpdate``, ``updater.initialized``), as a flat dict of tensors through ``state_dict`` /
    ``load_state_dict`` (the trainer's ``register_module`` contract), so a run resumed mid-stage copies at the
    same updates as one that ran straight through."""

    PARAMS, UPDATER = "target_critic_params.", "updater."

    def __init__(self, loss: ImaginationActorLoss, updater: TargetNetUpdater) -> None:
        self.loss, self.updater = loss, updater

    def state_dict(self) -> dict[str, torch.Tensor]:
        params = self.loss.target_critic_params.flatten_keys(".")
        state = {self.PARAMS + name: value.detach() for name, value in params.items()}
        state.update({self.UPDATER + k: torch.as_tensor(v) for k, v in self.updater.state_dict().items()})
        return state

    @torch.no_grad()
    def load_state_dict(self, state: dict[str, torch.Tensor]) -> None:
        saved = {k[len(self.PARAMS) :]: v for k, v in state.items() if k.startswith(self.PARAMS)}
        if not saved:
            raise KeyError(
                f"the checkpoint's slow critic holds {sorted(state)[:4]}..., no target_critic_params: it was written "
                "by the SlowCopy of an older version, which this version does not resume; start a new run_dir."
            )
        params = self.loss.target_critic_params
        own = set(params.flatten_keys(".").keys())
        if set(saved) != own:
            raise KeyError(
                f"the checkpoint's slow critic has {sorted(set(saved) - own)} that this critic lacks and lacks "
                f"{sorted(own - set(saved))}; build the critic with the checkpoint's model.units, model.critic_layers "
                "and algorithm.behavior.use_latent."
            )
        for name, value in saved.items():
            params.get(tuple(name.split("."))).copy_(value)
        progress = {k[len(self.UPDATER) :]: v.item() for k, v in state.items() if k.startswith(self.UPDATER)}
        self.updater.load_state_dict(progress)


@dataclass
class Run:
    """The built pieces of a training run."""

    world_model: VeoRLWorldModel
    actor: LatentActor
    critic: LatentCritic
    slow_critic: SlowCriticState  # target params + updater (the updater steps after each policy update)
    stages: dict[str, Stage]
    schedule: list[Phase]
    handovers: list[HandOver]
    buffers: dict[str, Any]
    generators: dict[str, torch.Generator]
    optimizers: dict[str, torch.optim.Optimizer]
    action_space: ActionSpace
    caches: dict[str, DatasetCache] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    # other state a checkpoint holds: the actor loss's return scale S (algorithm.behavior.return_norm /
    # entropy_scale) and the BAN labels of the data ("ban_labels", algorithm.world_model.cached_labels), when kept
    stateful: dict[str, nn.Module] = field(default_factory=dict)

    @property
    def label_cache(self) -> BanLabelCache | None:
        """The BAN labels computed once when the world-model stage starts (``cached_labels``), or None."""
        return self.stateful.get("ban_labels")

    def modules(self) -> dict[str, Any]:
        parts = {"world_model": self.world_model, "actor": self.actor, "critic": self.critic, "slow": self.slow_critic}
        return {**parts, **self.stateful}


def is_baseline(cfg: DictConfig) -> bool:
    """The offline DreamerV2 baseline (trunk net, actor and critic only)."""
    return cfg.algorithm.name == "dreamerv2"


def omega_default(cfg: DictConfig) -> float:
    omega = cfg.algorithm.behavior.omega
    return paper_omega(cfg.env.benchmark) if omega is None else float(omega)


def entropy_default(cfg: DictConfig) -> float:
    return float(cfg.algorithm.behavior.entropy_coef)


def _uses_source(cfg: DictConfig) -> bool:
    return cfg.algorithm.world_model.use_source or cfg.algorithm.ban.mmd_weight > 0


def _path(cfg_value: str | None, field_name: str, what: str) -> Path:
    path = Path(cfg_value)
    if not path.is_dir():
        raise FileNotFoundError(
            f"{field_name}={cfg_value!r}: no such directory. {what} Pass {field_name}=<folder> on the command line."
        )
    return path


def check_loss_options(cfg: DictConfig) -> None:
    """Refuse keys of ``algorithm.world_model.trunk`` / ``.plan`` that the loss modules do not take."""
    for name, cls in (("trunk", TrunkLoss), ("plan", PlanNetLoss)):
        accepted = [k for k, p in inspect.signature(cls).parameters.items() if p.kind is p.KEYWORD_ONLY]
        unknown = sorted(set(cfg.algorithm.world_model[name]) - set(accepted) - {"use_source"})
        if unknown:
            raise ConfigError(
                f"algorithm.world_model.{name} has {unknown}, which {cls.__name__} does not take; "
                f"it accepts {accepted}."
            )


def check_inputs(cfg: DictConfig, *, progress: bool = True) -> dict[str, DatasetCache]:
    """Open (build if needed) the caches of the target dataset and the source clips, and check them against the
    config and the env; returns ``{"target": cache, "source": cache}`` (source absent when unused).

    Raises:
        FileNotFoundError / ValueError: a missing folder, no usable episodes, another image size or action space.
    """
    data = cfg.data
    target_dir = _path(
        data.target_dir,
        "data.target_dir",
        "Collect a target dataset first (veorl collect env=... out_dir=...) or point to yours.",
    )
    check_loss_options(cfg)
    window = None if is_baseline(cfg) else data.window_length  # the baseline refines no shortcut windows
    min_length = max(data.batch_length, window or 0)
    caches = {
        "target": load_cache(
            target_dir, kind="target", min_length=min_length, cache_dir=data.cache_dir, progress=progress
        )
    }
    if _uses_source(cfg):
        source_dir = _path(
            data.source_dir,
            "data.source_dir",
            "Build a source clip set first (veorl make-source benchmark=... out_dir=...) or point to yours.",
        )
        caches["source"] = load_cache(
            source_dir, kind="source", min_length=data.source_length, cache_dir=data.cache_dir, progress=progress
        )
    size = cfg.env.image_size
    for name, cache in caches.items():
        shape = cache.image_shape
        if shape[-1] != size or shape[-2] != size:
            raise ConfigError(
                f"data.{name}_dir={getattr(data, name + '_dir')!r} holds "
                f"{shape[-2]}x{shape[-1]} frames but env.image_size={size}; set env.image_size={shape[-1]} or use "
                f"data of {size}x{size} frames."
            )
    return caches


def check_env_actions(env, space: ActionSpace, env_name: str) -> None:
    """Refuse an env whose action size differs from the dataset's."""
    shape = env.action_spec.shape
    dim = int(shape[-1]) if len(shape) else 1
    if space.discrete and hasattr(env.action_spec, "n"):
        dim = int(env.action_spec.n)
    if dim != space.dim:
        raise ConfigError(
            f"env.name={env_name!r} has {dim}-d actions but the target dataset has {space.dim}-d actions; "
            "evaluate in the env the dataset was collected in."
        )


def source_subset(cache: DatasetCache, fraction: float):
    """The first ``ceil(fraction * clips)`` clips of a cache (in its file order; all of them for 1.0)."""
    if fraction >= 1.0:
        return cache
    keep = max(1, math.ceil(fraction * cache.num_episodes))
    if keep >= cache.num_episodes:
        return cache
    return cache.data[: cache.episode_starts[keep]]


def load_ban(world_model: VeoRLWorldModel, source: str) -> str:
    """Load the BAN (its network and codebook, and the encoder it reads) of another run's checkpoint.

    With the paper's shared encoder the BAN's input embeddings come from the trunk encoder, so that encoder is
    loaded too (as the starting point of the trunk's encoder); with a separate BAN encoder only that one is.
    """
    path = Path(source)
    path = path / "checkpoint.pt" if path.is_dir() else path
    if not path.is_file():
        raise FileNotFoundError(f"init.ban_from={source!r}: no checkpoint there (expected a run folder or a .pt file).")
    state = load_checkpoint(path)["modules"]["world_model"]
    shared = world_model.ban_encoder is world_model.encoder
    prefixes = ("ban.", "encoder.") if shared else ("ban.", "ban_encoder.")
    subset = {k: v for k, v in state.items() if k.startswith(prefixes)}
    own = world_model.state_dict()
    for key, value in subset.items():
        if key not in own or own[key].shape != value.shape:
            raise ConfigError(
                f"init.ban_from={source!r}: its {key} has shape {tuple(value.shape)}, this model's "
                f"{tuple(own[key].shape) if key in own else 'has no such entry'}; build the model with the same "
                "model.* sizes (num_codes, ban_projection, code_dim, cnn_depth, image size)."
            )
    world_model.load_state_dict({**own, **subset})
    return f"loaded {len(subset)} BAN{' and encoder' if shared else ''} tensors from {path}"


def _buffer(cache: DatasetCache, num_slices: int, slice_len: int, seed: int) -> tuple[Any, torch.Generator]:
    generator = torch.Generator().manual_seed(seed)
    return make_sequence_buffer(cache, num_slices=num_slices, slice_len=slice_len, generator=generator), generator


def _copy_weights(dst: nn.Module, src: nn.Module, what: str) -> str:
    if dst is src:
        return f"skipped: {what} is shared (one module), nothing to copy"
    dst.load_state_dict(src.state_dict())
    return f"copied {what}"


def build_run(cfg: DictConfig, caches: dict[str, DatasetCache], *, load_init: bool = True) -> Run:
    """Make the models, losses, stages, schedule, buffers and optimizers of a run (torch seeded by the caller).

    ``load_init=False`` skips loading ``init.ban_from`` (a resumed run restores those weights from its own
    checkpoint, so the source run may have moved).
    """
    data, model, algo, optim = cfg.data, cfg.model, cfg.algorithm, cfg.optim
    behavior = algo.behavior
    space = ActionSpace.from_cache(caches["target"])
    wm_kwargs = {k: v for k, v in model.items() if k not in _MODEL_ONLY}
    world_model = make_world_model(action_dim=space.dim, image_size=cfg.env.image_size, **wm_kwargs)
    feature_dim, code_dim = world_model.trunk.feature_dim, world_model.ban.code_dim
    dist = behavior.actor_dist or ("onehot" if space.discrete else "truncated_normal")
    if not space.discrete and dist == "onehot":
        raise ConfigError(
            "algorithm.behavior.actor_dist='onehot' but the dataset's actions are continuous; use truncated_normal "
            "(or null for the default)."
        )
    if space.discrete and dist != "onehot":
        raise ConfigError(
            f"algorithm.behavior.actor_dist={dist!r} but the dataset's actions are discrete (one-hot); use onehot."
        )
    bounds = {} if space.discrete else {"low": torch.tensor(space.low), "high": torch.tensor(space.high)}
    actor = LatentActor(
        feature_dim,
        code_dim,
        space.dim,
        distribution=dist,
        layers=model.actor_layers,
        units=model.units,
        use_latent=behavior.use_latent,
        **bounds,
    )
    critic = LatentCritic(
        feature_dim, code_dim, layers=model.critic_layers, units=model.units, use_latent=behavior.use_latent
    )
    device = torch.device(cfg.device)
    world_model.to(device)
    actor.to(device)
    critic.to(device)

    # ---- buffers (one generator each, seeded from the run seed)
    seed = cfg.seed
    buffers, generators = {}, {}
    buffers["target"], generators["target"] = _buffer(caches["target"], data.batch_size, data.batch_length, seed + 1)
    if "source" in caches:
        buffers["source"], generators["source"] = _buffer(
            source_subset(caches["source"], data.source_fraction),
            data.source_batch_size or data.batch_size,
            data.source_length,
            seed + 2,
        )
    if data.window_length is not None and not is_baseline(cfg):
        buffers["target_window"], generators["target_window"] = _buffer(
            caches["target"], data.batch_size, data.window_length, seed + 3
        )

    # ---- losses
    ban = algo.ban
    ban_loss = BehaviorAbstractionLoss(
        world_model,
        alpha=ban.alpha,
        beta=ban.beta,
        vq_distance=ban.vq_distance,
        mmd_weight=ban.mmd_weight,
        mmd_kind=ban.mmd_kind,
        mmd_on=ban.mmd_on,
        behavior_cloning=ban.behavior_cloning,
        prior_image_weight=ban.prior_image_weight,
        free_nats=ban.free_nats,
        kl_balance=ban.kl_balance,
    )
    wml = algo.world_model
    plan_kwargs = dict(wml.plan)
    plan_kwargs.setdefault("target_max_length", data.batch_length)
    wm_loss = TwoStreamWorldModelLoss(
        world_model,
        mmd_weight=wml.mmd_weight,
        mmd_kind=wml.mmd_kind,
        mmd_form=wml.mmd_form,
        use_source=wml.use_source,
        trunk_kwargs=dict(wml.trunk),
        plan_kwargs=plan_kwargs,
    )
    if data.window_length is None:  # refine the shortcut sequences from the batch sequences themselves
        wm_loss.set_keys(
            target_pixels=(keys.TARGET, keys.PIXELS),
            target_is_init=(keys.TARGET, keys.IS_INIT),
            target_labels=(keys.TARGET, keys.BAN_LABEL),
        )
    baseline = is_baseline(cfg)
    if baseline:  # offline DreamerV2: the trunk net alone
        wm_loss = TrunkLoss(world_model, **dict(wml.trunk))
    imagination = TwoStreamImagination(
        world_model,
        actor,
        horizon=behavior.horizon,
        plan_stream=behavior.plan_stream,
        intrinsic_states=behavior.intrinsic_states,
        pessimism=behavior.pessimism,
    )
    rho = behavior.rho if behavior.rho is not None else (1.0 if space.discrete else 0.0)
    actor_loss = ImaginationActorLoss(
        imagination,
        critic,
        omega=omega_default(cfg),
        gamma=behavior.gamma,
        lmbda=behavior.lmbda,
        rho=rho,
        entropy_coef=entropy_default(cfg),
        use_discount_head=behavior.use_discount_head,
        reward_alignment=behavior.reward_alignment,
        reverse_lambda_bug=behavior.reverse_lambda_bug,
        value_stop_grad=behavior.value_stop_grad,
        return_norm=behavior.return_norm,
        entropy_scale=behavior.entropy_scale,
        intrinsic_norm=behavior.intrinsic_norm,
    )
    if actor_loss.return_scale is not None:  # the return scale's buffers, with the models
        actor_loss.return_scale.to(device)
    value_loss = ImaginationValueLoss(critic)
    # the slow critic: the loss's target params, copied from the critic now (update 0) and then by TorchRL's updater
    # after each policy update (a trainer-wide post_steps hook would count the BAN and world-model updates too)
    updater = make_target_updater(
        actor_loss, behavior.target_update, interval=behavior.slow_interval, tau=behavior.target_tau
    )
    slow = SlowCriticState(actor_loss, updater)

    # ---- stages as data
    ban_members = ("target", "source") if ban.mmd_weight > 0 else ("target",)
    wm_members: tuple[str, ...] = ("target",)
    if not baseline:
        wm_members += ("source",) if wml.use_source else ()
        wm_members += ("target_window",) if data.window_length is not None else ()
    stages = {
        "ban": Stage("ban", [LossStep("ban", ban_loss, "model")], ban_members),
        "world_model": Stage(
            "world_model",
            [LossStep("world_model", wm_loss, "model")],
            wm_members,
            trainable=tuple(n for n in world_model.parameter_groups() if n not in ("ban", "ban_encoder")),
        ),
        "policy": Stage(
            "policy",
            [LossStep("actor", actor_loss, "actor"), LossStep("value", value_loss, "value", reads="actor")],
            ("target",),
            prepare=lambda batch: start_states(world_model, batch, in_keys=wm_loss.tensor_keys),
            after_update=[("slow_critic", TargetNetUpdaterHook(updater))],
        ),
    }
    notes = []
    if cfg.init.ban_from is not None and load_init:
        notes.append(load_ban(world_model, cfg.init.ban_from))
    sched = cfg.schedule
    # no BAN stage for the baseline, nor when a loaded BAN stays fixed
    ban_updates = 0 if baseline or (cfg.init.ban_from is not None and cfg.init.freeze_ban) else sched.ban_updates
    schedule = make_schedule(
        sched.kind,
        ban_updates=ban_updates,
        world_model_updates=sched.world_model_updates,
        policy_updates=sched.policy_updates,
        rounds=sched.rounds,
    )
    handovers = []
    first_wm = first_phase_of(schedule, "world_model")
    trained_ban = (first_wm or 0) > 0 or cfg.init.ban_from is not None
    if first_wm is not None and trained_ban:  # only after some BAN training (here, or in the run it came from)
        steps = {
            "warm_start_encoder": lambda: _copy_weights(
                world_model.encoder, world_model.ban_encoder, "the BAN encoder into the trunk encoder"
            ),
            "warm_start_decoder": lambda: _copy_weights(
                world_model.decoder, world_model.plan_decoder, "the stage-1 (plan-net) decoder into the trunk decoder"
            ),
        }
        handovers = [HandOver(name, first_wm, steps[name]) for name in sched.handover]
    label_cache = None
    if wml.cached_labels and not baseline:
        label_cache, label_handovers = _label_cache(world_model, caches, schedule, cfg)
        handovers += label_handovers
    if algo.ban_gate.enabled and not baseline and (first_wm or 0) > 0:
        handovers.append(HandOver(BAN_GATE, first_wm, lambda: _ban_gate(world_model, caches, label_cache, cfg)))

    optimizers = {
        "model": adam(world_model.parameters(), optim.model_lr, optim.model_eps),
        "actor": adam(actor.parameters(), optim.actor_lr, optim.eps),
        "value": adam(critic.parameters(), optim.value_lr, optim.eps),
    }
    run = Run(
        world_model=world_model,
        actor=actor,
        critic=critic,
        slow_critic=slow,
        stages=stages,
        schedule=schedule,
        handovers=handovers,
        buffers=buffers,
        generators=generators,
        optimizers=optimizers,
        action_space=space,
        caches=caches,
        notes=notes,
        stateful={} if actor_loss.return_scale is None else {"return_scale": actor_loss.return_scale},
    )
    if label_cache is not None:
        run.stateful["ban_labels"] = label_cache
    return run


BAN_GATE = "ban_gate"
"""The name of the BAN gate's hand-over; a run it stops ends with ``status: gated`` in ``metrics.json``."""


def _ban_gate(
    world_model: VeoRLWorldModel, caches: dict[str, DatasetCache], label_cache: BanLabelCache | None, cfg: DictConfig
) -> str:
    """The BAN gate's verdict on the target data's labels; raises :class:`StopTraining` when it fails."""
    # imported here: the analysis package imports this module (analyze_run rebuilds a run)
    from veorl_torchrl.analysis.ban_gate import ban_health, gate_verdict

    gate = cfg.algorithm.ban_gate
    data = caches["target"].data
    if label_cache is not None and label_cache.ready:
        labels = label_cache.labels["target"]
    else:
        labels = frame_labels(world_model, data, progress=bool(cfg.logger.progress), desc="BAN gate: labelling")
    actions = data[keys.ACTION] if keys.ACTION in data.keys() else None
    health = ban_health(labels, world_model.ban.num_codes, actions, clusters=int(gate.clusters), seed=int(cfg.seed))
    passed, line = gate_verdict(
        health, min_perplexity=float(gate.min_perplexity), min_action_nmi=float(gate.min_action_nmi)
    )
    report = {"passed": passed, "verdict": line, **health.summary(), "bounds": dict(gate)}
    write_text_atomic(Path(cfg.run_dir) / "ban_gate.json", json.dumps(report, indent=2) + "\n")
    if not passed:
        raise StopTraining(
            f"{line}. The run stops before the world-model stage; look at the codebook (veorl analyze run_dir=...), "
            "or run the same command again to go on past the gate."
        )
    return line


def _label_cache(
    world_model: VeoRLWorldModel, caches: dict[str, DatasetCache], schedule: list[Phase], cfg: DictConfig
) -> tuple[BanLabelCache, list[HandOver]]:
    """The label cache of ``algorithm.world_model.cached_labels`` and its hand-overs: the data is labelled when
    each world-model phase that follows BAN training starts (once in the sequential schedule; every round in
    the alternating one), so the labels are always those of the BAN as it was last trained."""
    datasets = {name: cache.data for name, cache in caches.items()}
    # only the member the plan net refines its target sequences from (no labels on the trunk's or the policy's
    # target batches when a separate window is sampled)
    window = keys.TARGET_WINDOW if cfg.data.window_length is not None else keys.TARGET
    members = {window: "target"}
    if "source" in caches:
        members[keys.SOURCE] = "source"
    cache = BanLabelCache(world_model, datasets, members)
    progress = bool(cfg.logger.progress)
    handovers = []
    for index, phase in enumerate(schedule):
        trained_before = any(p.stage == "ban" and p.updates > 0 for p in schedule[:index])
        if phase.stage == "world_model" and (trained_before or cfg.init.ban_from is not None):
            handovers.append(HandOver("cache_labels", index, lambda: cache.compute(progress=progress)))
    return cache, handovers
