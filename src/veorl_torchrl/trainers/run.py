"""One training run from a config: check the inputs, build, train (resuming), evaluate, write the report.

The run folder (``run_dir``) holds::

    config.yaml          the resolved config
    checkpoint.pt        the latest checkpoint (atomic; resumed from when present)
    logs/                the TorchRL logger's files (CSV by default): the logged rows' scalars, the resolved
                         config (log_hparams; CSV: texts/hparams0.txt) and the videos below (log_video; CSV:
                         videos/eval/video_<update>.pt and videos/imagined/video_<update>.pt, uint8 [1, T, 3, H, W],
                         or .mp4 with torchcodec installed)
    history.csv          every logged row (losses and diagnostics averaged over logger.interval updates)
    losses.png           loss curves per stage
    eval.png             success rate and return against policy updates
    videos/eval_*.mp4    the first eval.record episodes of each evaluation
    imagined.mp4         ground truth, trunk reconstruction/prediction and plan-net prediction side by side
    metrics.json         final evaluation, every evaluation, last losses, wall times, hand-overs
    checkpoint.prev.pt   the checkpoint before the latest (checkpoint.keep_previous=true)
    diverged.json        only when the divergence guard stopped the run: the loss step, term, value and update
    .train.lock          held while a training runs in the folder (.train.owner.json: which process)
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import random
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from veorl_torchrl.config import CUDA_GRAPH_MODES, RESUMABLE_FIELDS, ConfigError, as_dict, to_train_config
from veorl_torchrl.data.replay import make_sequence_buffer
from veorl_torchrl.envs.registry import env_config, make_torchrl_env
from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy
from veorl_torchrl.trainers.build import BAN_GATE, Run, build_run, check_env_actions, check_inputs, is_baseline
from veorl_torchrl.trainers.build_optimizers import LEARNING_RATES, resume_learning_rates
from veorl_torchrl.trainers.checkpoint import load_checkpoint, previous_checkpoint
from veorl_torchrl.trainers.data_binding import DATA_RECORD, data_changes, data_record, saved_data_record
from veorl_torchrl.trainers.distributed import DistContext, barrier, broadcast_modules, context_from_env
from veorl_torchrl.trainers.divergence import DivergenceGuard, TrainingDiverged
from veorl_torchrl.trainers.evaluation import EPISODE_LISTS, imagined_rollout_frames
from veorl_torchrl.trainers.hooks import EvaluationHook
from veorl_torchrl.trainers.online import online_collection
from veorl_torchrl.trainers.report import (
    log_config,
    plot_evaluations,
    plot_history,
    plot_online,
    write_history_csv,
    write_metrics,
)
from veorl_torchrl.trainers.run_faults import (
    Interrupted,
    check_run_folder_writable,
    demote_wrecked_checkpoint,
    signals_interrupt,
)
from veorl_torchrl.trainers.run_lock import hold_run_folder
from veorl_torchrl.trainers.trainer import VeoRLTrainer
from veorl_torchrl.trainers.video import log_video, write_video

__all__ = [
    "EVAL_SEED_OFFSET",
    "check_video_support",
    "eval_env_factory",
    "evaluate_checkpoint",
    "evaluate_once",
    "evaluation_hook",
    "evaluation_records",
    "evaluation_scalars",
    "make_logger",
    "prepare_run",
    "train",
]

EVAL_SEED_OFFSET = 10_000
CHECKPOINT = "checkpoint.pt"
DATA_NOTES = "data_notes"  # prepare_run's notes of an allowed data change, handed to the trainer's records


def make_logger(cfg: DictConfig, run_dir: Path):
    """The TorchRL logger of ``logger.backend`` writing under ``<run_dir>/logs`` (None for ``none``).

    The CSV logger saves the logged videos as mp4 when torchcodec is installed (what ``get_logger("csv")``
    always asks for), else as ``.pt`` tensors (uint8 ``[1, T, 3, H, W]``; the mp4 files under ``videos/`` are
    written with PyAV either way).
    """
    backend = cfg.logger.backend
    if backend == "none":
        return None
    from torchrl.record.loggers import CSVLogger, get_logger

    if backend == "csv":
        video_format = "mp4" if importlib.util.find_spec("torchcodec") is not None else "pt"
        return CSVLogger(exp_name="veorl", log_dir=str(run_dir / "logs"), video_format=video_format)

    kwargs: dict[str, Any] = {}
    if backend == "wandb":
        kwargs["project"] = cfg.logger.project
    try:
        return get_logger(backend, logger_name=str(run_dir / "logs"), experiment_name="veorl", **kwargs)
    except ImportError as err:
        package = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(backend, backend)
        raise ImportError(
            f"logger.backend={backend!r} needs the package {package!r} ({err}); pip install {package}, or use "
            "logger.backend=csv."
        ) from err


def _check_logger_backend(backend: str, *, videos: bool = False) -> None:
    """Refuse a logger backend whose package is missing (and, when the run logs videos, TensorBoard without
    moviepy, which TorchRL's TensorboardLogger.log_video needs)."""
    package = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(backend)
    if package is not None and importlib.util.find_spec(package) is None:
        raise ConfigError(
            f"logger.backend={backend!r} needs the package {package!r}: pip install {package}, or use "
            "logger.backend=csv."
        )
    if backend == "tensorboard" and videos and importlib.util.find_spec("moviepy") is None:
        raise ConfigError(
            "logger.backend='tensorboard' logs the run's videos (eval.record > 0 or eval.imagined_video=true), "
            "which TorchRL's TensorboardLogger encodes with moviepy: pip install moviepy, or set eval.record=0 "
            "eval.imagined_video=false, or use logger.backend=csv."
        )


def _seed_everything(seed: int) -> None:
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)


def eval_env_factory(cfg: DictConfig):
    """``make_env()`` of a run's evaluation env: ``env.*`` of the config, seeded with ``seed + EVAL_SEED_OFFSET``."""
    name, size, kwargs = cfg.env.name, cfg.env.image_size, dict(cfg.env.kwargs)
    seed = cfg.seed + EVAL_SEED_OFFSET

    def make_env():
        return make_torchrl_env(name, seed=seed, image_size=size, **kwargs)

    return make_env


def check_video_support(cfg: DictConfig, *, imagined: bool = True) -> None:
    """Refuse ``eval.record > 0`` (or, with ``imagined``, ``eval.imagined_video=true``) without PyAV."""
    wanted = cfg.eval.record > 0 or (imagined and cfg.eval.imagined_video)
    if wanted and importlib.util.find_spec("av") is None:
        raise ConfigError(
            "eval.record > 0 or eval.imagined_video=true writes videos, which needs PyAV: pip install "
            "'veorl-torchrl[video]', or set eval.record=0 eval.imagined_video=false."
        )


def evaluation_hook(
    cfg: DictConfig,
    make_env,
    policy,
    *,
    video_dir: Path,
    interval: int = 0,
    at_start: bool = False,
    progress: bool | None = None,
) -> EvaluationHook:
    """The evaluation of a run's config: ``eval.episodes`` episodes of at most ``eval.max_steps`` steps of
    ``make_env()`` (:func:`eval_env_factory`), under the torch seed ``seed + EVAL_SEED_OFFSET``, the first
    ``eval.record`` written to ``video_dir``. Training, ``veorl evaluate`` and ``veorl reference`` all use it, so
    that they see the same episodes for the same seed and ``eval.*`` settings."""
    return EvaluationHook(
        make_env,
        policy,
        episodes=cfg.eval.episodes,
        interval=interval,
        record=cfg.eval.record,
        max_steps=cfg.eval.max_steps,
        video_dir=video_dir,
        seed=cfg.seed + EVAL_SEED_OFFSET,
        progress=cfg.logger.progress if progress is None else progress,
        at_start=at_start,
    )


def evaluate_once(hook: EvaluationHook, *, stage_updates: dict[str, int], update: int) -> dict:
    """One evaluation of ``hook`` outside training, recorded at ``stage_updates`` / ``update``; its summary."""
    hook.trainer = SimpleNamespace(records={}, stage_updates=stage_updates, update=update, logger=None)
    return hook.evaluate()


def evaluation_records(final: dict, evaluations: list[dict]) -> dict[str, Any]:
    """The evaluation entries of a run's ``metrics.json``: ``final_eval`` (scalars), ``final_eval_episodes`` (only
    the final evaluation's per-episode lists) and ``evaluations`` (every evaluation's scalars)."""
    return {
        "final_eval": {k: v for k, v in final.items() if k not in EPISODE_LISTS},
        "final_eval_episodes": {k: final[k] for k in EPISODE_LISTS if k in final},
        "evaluations": evaluation_scalars(evaluations),
    }


def evaluation_scalars(evaluations: list[dict]) -> list[dict]:
    """Each evaluation's scalars (without the per-episode lists)."""
    return [{k: v for k, v in e.items() if k not in EPISODE_LISTS} for e in evaluations]


def prepare_run(
    cfg: DictConfig | dict, *, progress: bool | None = None, resuming: bool = True
) -> tuple[DictConfig, Run, Any, Any, dict | None]:
    """Validate the config and the inputs (paths, data, env) and build the run; nothing is trained yet.

    ``resuming``: check an existing checkpoint in ``run_dir`` against the config (training does).

    Returns ``(cfg, run, make_env, action_spec, resume_state)``, the last the checked checkpoint of ``run_dir``
    (None when there is none or ``resuming`` is False), loaded once here.
    """
    cfg = to_train_config(cfg)
    progress = cfg.logger.progress if progress is None else progress
    env_config(cfg.env.name, image_size=cfg.env.image_size, **cfg.env.kwargs)  # unknown env or kwargs: fails here
    run_dir = Path(cfg.run_dir)
    checkpoint = run_dir / CHECKPOINT
    resume_state = None
    previous = previous_checkpoint(checkpoint)
    if resuming and not checkpoint.exists() and previous.exists():  # starting over would overwrite the fallback
        raise ConfigError(
            f"run_dir={str(run_dir)!r} holds {previous.name} but no {CHECKPOINT}: to resume from it, "
            f"mv {previous} {checkpoint}; to start over, delete {previous} (or choose another run_dir)."
        )
    if resuming and checkpoint.exists():
        if not cfg.checkpoint.resume:
            raise FileExistsError(
                f"run_dir={str(run_dir)!r} already holds a checkpoint and checkpoint.resume=false; pick another "
                "run_dir, delete the old run, or set checkpoint.resume=true to continue it."
            )
        resume_state = load_checkpoint(checkpoint, as_dict(cfg))  # a mismatch fails before anything is built
    if torch.device(cfg.device).type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"device={cfg.device!r} but torch sees no CUDA device here; set device=cpu.")
    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    caches = check_inputs(cfg, progress=progress)
    if resume_state is not None:  # changed data fails here, before anything is built
        resume_state[DATA_NOTES] = data_changes(
            saved_data_record(resume_state), caches, allow=cfg.checkpoint.allow_data_change, checkpoint=str(checkpoint)
        )
    _seed_everything(cfg.seed)
    run = build_run(cfg, caches, load_init=resume_state is None)
    _check_logger_backend(cfg.logger.backend, videos=cfg.eval.record > 0 or cfg.eval.imagined_video)
    check_video_support(cfg)
    make_env = eval_env_factory(cfg)
    env = make_env()
    try:
        check_env_actions(env, run.action_space, cfg.env.name)
        action_spec = env.action_spec.clone()
    finally:
        env.close()
    return cfg, run, make_env, action_spec, resume_state


def _imagined_video(cfg: DictConfig, run: Run, path: Path, *, logger: Any = None, step: int = 0) -> Path | None:
    """Write the imagined-rollout video to ``path`` and to ``logger`` (video ``imagined/video`` at ``step``)."""
    cache = run.caches["target"]
    length = cfg.data.batch_length
    buffer = make_sequence_buffer(
        cache, num_slices=4, slice_len=length, generator=torch.Generator().manual_seed(cfg.seed + 7)
    )
    with torch.random.fork_rng():
        torch.manual_seed(cfg.seed + 7)
        frames = imagined_rollout_frames(
            run.world_model, buffer.sample(), context=min(5, length - 1), plan_stream=not is_baseline(cfg)
        )
    log_video(logger, "imagined/video", frames, step=step, fps=10)
    return write_video(frames, path, fps=10)


def train(cfg: DictConfig | dict, *, progress: bool | None = None) -> dict[str, Any]:
    """Train a run to the end (or to ``stop_after``), evaluate it and write its report; returns the metrics.

    A run folder with a checkpoint is resumed (``checkpoint.resume=true``, the default) if its config matches.
    One training at a time per run folder: a second one on the same ``run_dir`` fails at once
    (:class:`~veorl_torchrl.trainers.run_lock.RunFolderBusy`, naming the process that holds it).
    """
    cfg = to_train_config(cfg)
    owned = not torch.distributed.is_initialized()
    ctx = context_from_env(cfg.device)  # torchrun: this process's rank; else rank 0 of 1
    try:
        check_distributed(cfg, ctx)
        check_run_folder_writable(cfg.run_dir)  # before any cache is built
        # before the checkpoint is read: two runs never both start or resume (rank 0 holds it for all ranks)
        with hold_run_folder(cfg.run_dir) if ctx.is_main else contextlib.nullcontext():
            return _train(cfg, progress=progress, ctx=ctx)
    finally:
        if ctx.enabled and owned:
            torch.distributed.destroy_process_group()


def mark_graph_steps(cfg: DictConfig, trainer: VeoRLTrainer) -> None:
    """With a ``model.compile_mode`` that records CUDA graphs, each update starts a new graph step
    (``torch.compiler.cudagraph_mark_step_begin`` on ``pre_optim_steps``), so that the last update's outputs may be
    overwritten."""
    if cfg.model.compile and cfg.model.compile_mode in CUDA_GRAPH_MODES:
        trainer.register_op("pre_optim_steps", torch.compiler.cudagraph_mark_step_begin)


def check_distributed(cfg: DictConfig, ctx: DistContext) -> None:
    """What data-parallel training (several ranks) does not support yet, refused naming the key."""
    if not ctx.enabled:
        return
    if cfg.data.batch_size % ctx.world_size:
        raise ConfigError(
            f"data.batch_size={cfg.data.batch_size} cannot be split over {ctx.world_size} ranks: each rank trains on "
            f"batch_size / ranks sequences; use a multiple of {ctx.world_size}."
        )
    if cfg.online.enabled:
        raise ConfigError(
            f"online.enabled=true with {ctx.world_size} ranks: the online phase collects in one process; run it "
            "without torchrun (the offline stages may use several ranks, then finetune from that run)."
        )


def _guard(cfg: DictConfig) -> DivergenceGuard:
    g = cfg.optim.guard
    fix = (
        "Lower the learning rate (optim.model_lr, optim.actor_lr, optim.value_lr may change on resume), or raise "
        "optim.guard.max_loss / max_grad_norm / growth (null: off) if such values are legitimate."
    )
    return DivergenceGuard(
        max_loss=g.max_loss, max_grad_norm=g.max_grad_norm, growth=g.growth, window=g.window, fix=fix
    )


def _diverged(cfg: DictConfig, run: Run, trainer: VeoRLTrainer, err: TrainingDiverged) -> TrainingDiverged:
    """Write what a diverged run leaves for diagnosis (its history, loss curves and ``diverged.json``); returns the
    error with the step's learning-rate key and where a resume starts added to its message."""
    run_dir = Path(cfg.run_dir)
    write_history_csv(trainer.history, run_dir / "history.csv")
    plot_history(trainer.history, run_dir / "losses.png")
    optimizer = {s.name: s.optimizer for stage in run.stages.values() for s in stage.steps}.get(err.step)
    keys = [f"optim.{k}={cfg.optim[k]:g}" for k, name in LEARNING_RATES.items() if name == optimizer]
    where = demote_wrecked_checkpoint(run_dir / CHECKPOINT, trainer.saved_update, err.update)
    message = f"{err} This step's learning rate: {', '.join(keys) or 'n/a'}; {where}. Details: {run_dir}/diverged.json"
    write_metrics(run_dir / "diverged.json", {**err.record(), "last_checkpoint_update": trainer.saved_update})
    return TrainingDiverged(message, **err.record())


def _train(cfg: DictConfig, *, progress: bool | None, ctx: DistContext) -> dict[str, Any]:
    started = time.perf_counter()
    if not ctx.is_main:
        barrier()  # rank 0 checks the inputs and builds the data caches first; the others then read them
    cfg, run, make_env, action_spec, resume_state = prepare_run(cfg, progress=progress and ctx.is_main)
    if ctx.is_main:
        barrier()
    progress = (cfg.logger.progress if progress is None else progress) and ctx.is_main
    if ctx.enabled:
        # the same start on every rank; the random streams stay the same on every rank too: inside an update each
        # draws the noise of the global batch and keeps its rows (veorl_torchrl.sharding)
        broadcast_modules(run.modules())
    run_dir = Path(cfg.run_dir)
    if ctx.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.yaml").write_text(OmegaConf.to_yaml(cfg))
    config = as_dict(cfg)
    trainer = VeoRLTrainer(
        stages=run.stages,
        schedule=run.schedule,
        buffers=run.buffers,
        optimizers=run.optimizers,
        generators=run.generators,
        world_model=run.world_model,
        handovers=run.handovers,
        grad_clip=cfg.optim.grad_clip,
        logger=make_logger(cfg, run_dir) if ctx.is_main else None,
        log_interval=cfg.logger.interval,
        checkpoint_path=run_dir / CHECKPOINT,
        checkpoint_interval=cfg.checkpoint.interval,
        config=config,
        stop_after=cfg.stop_after,
        progress=progress,
        device=cfg.device,
        annotate=run.label_cache.attach if run.label_cache is not None else None,
        guard=_guard(cfg),
        keep_previous=cfg.checkpoint.keep_previous,
        dist=ctx,
        precision=cfg.optim.precision,
        pin_memory=cfg.data.pin_memory,
    )
    mark_graph_steps(cfg, trainer)
    log_config(trainer.logger, config)  # the resolved config, as config.yaml
    for name, module in run.modules().items():
        trainer.register_module(name, module)
    policy = VeoRLActingPolicy(run.world_model, run.actor, deterministic=True, action_spec=action_spec)
    hook = evaluation_hook(
        cfg,
        make_env,
        policy,
        video_dir=run_dir / "videos",
        interval=cfg.eval.interval,
        at_start=cfg.eval.at_start,
        progress=progress,
    )
    if ctx.is_main:  # rank 0 alone evaluates (the others wait at the next update's all-reduce)
        hook.register(trainer)
    online = online_collection(cfg, run, action_spec, evaluation=hook, progress=progress)
    if online is not None:
        online.register(trainer)
    resumed_at = None
    if resume_state is not None:
        trainer.load_state_dict(resume_state)
        resumed_at = trainer.update
        changed = resume_learning_rates(
            trainer.optimizers, resume_state["config"].get("optim", {}), cfg.optim, update=resumed_at
        )
        trainer.records.setdefault("notes", []).extend([*changed, *resume_state.get(DATA_NOTES, [])])
    if resumed_at is None:
        trainer.records["notes"] = list(run.notes)  # checkpointed: a resumed run reports them too
    trainer.records[DATA_RECORD] = data_record(run.caches)  # what a resume compares with
    try:
        finished = trainer.train()
    except TrainingDiverged as err:
        raise _diverged(cfg, run, trainer, err) if ctx.is_main else err from None
    if not ctx.is_main:  # rank 0 writes the report; its checkpoints already hold this rank's state
        return {"status": "finished" if finished else "stopped", "rank": ctx.rank, "update": trainer.update}
    write_history_csv(trainer.history, run_dir / "history.csv")
    plot_history(trainer.history, run_dir / "losses.png")
    if not finished:
        if str(trainer.stopped_because).startswith(f"{BAN_GATE}:"):
            # a deliberate end (a benchmark does not run it again), so it leaves a metrics.json; the same command
            # again resumes past the gate and overwrites it
            gated = {
                "status": "gated",
                "reason": trainer.stopped_because,
                "env": cfg.env.name,
                "seed": cfg.seed,
                "update": trainer.update,
                "stage_updates": trainer.stage_updates,
                "resumed_at": resumed_at,
                "gate": json.loads((run_dir / "ban_gate.json").read_text()),
                "handovers": trainer.handover_log,
            }
            write_metrics(run_dir / "metrics.json", gated)
            return gated
        return {
            "status": "stopped",
            "reason": trainer.stopped_because,
            "update": trainer.update,
            "resumed_at": resumed_at,
        }
    try:
        with signals_interrupt():
            final = hook.evaluate()
    except Interrupted as err:
        interrupted = {
            "status": "interrupted",
            "reason": f"{err} during the final evaluation (training is complete and checkpointed; run the same "
            "command again to evaluate)",
            "env": cfg.env.name,
            "seed": cfg.seed,
            "update": trainer.update,
            "stage_updates": trainer.stage_updates,
            "evaluations": evaluation_scalars(trainer.records.get("evaluations", [])),
            "resumed_at": resumed_at,
        }
        write_metrics(run_dir / "metrics.json", interrupted)
        return interrupted
    trainer.save(collective=False)  # rank 0's alone: the other ranks have returned
    files = {"losses": "losses.png", "history": "history.csv", "config": "config.yaml"}
    evaluations = trainer.records.get("evaluations", [])
    plot_evaluations(evaluations, run_dir / "eval.png")
    files["eval_plot"] = "eval.png"
    if "online" in trainer.records:
        plot_online(trainer.records["online"], evaluations, run_dir / "online.png")
        files["online_plot"] = "online.png"
    if cfg.eval.imagined_video:
        _imagined_video(cfg, run, run_dir / "imagined.mp4", logger=trainer.logger, step=trainer.update)
        files["imagined_video"] = "imagined.mp4"
    last = {}
    for row in trainer.history:
        last.setdefault(row["stage"], {}).update({k: v for k, v in row.items() if k not in ("stage",)})
    metrics = {
        "status": "finished",
        "env": cfg.env.name,
        "seed": cfg.seed,
        "updates": trainer.update,
        "stage_updates": trainer.stage_updates,
        **evaluation_records(final, evaluations),
        "last_losses": last,
        "handovers": trainer.handover_log,
        "notes": trainer.records.get("notes", []),
        **({"online": trainer.records["online"]} if "online" in trainer.records else {}),
        "train_time_s": trainer.train_time_s,
        "wall_time_s": time.perf_counter() - started,
        "resumed_at_update": resumed_at,
        "files": files,
        **({"distributed": _distributed_record(ctx, trainer)} if ctx.enabled else {}),
    }  # fmt: skip
    write_metrics(run_dir / "metrics.json", metrics)
    return metrics


def _distributed_record(ctx: DistContext, trainer: VeoRLTrainer) -> dict[str, Any]:
    """The ranks, and the gradient all-reduces of this session on rank 0 (every rank reduces the same bytes)."""
    averager = trainer.averager
    return {
        "world_size": ctx.world_size,
        "backend": ctx.backend,
        "allreduce_calls": averager.calls,
        "allreduce_bytes": averager.bytes_reduced,
        "bytes_per_call": averager.bytes_reduced / averager.calls if averager.calls else None,
    }


def evaluate_checkpoint(cfg: DictConfig | dict, *, checkpoint: str | None = None, out: str | None = None) -> dict:
    """Evaluate the actor of a run's checkpoint (``<run_dir>/checkpoint.pt`` by default; ``checkpoint`` is a .pt file
    or a run folder holding one); writes ``out`` JSON."""
    cfg, run, make_env, action_spec, _ = prepare_run(cfg, resuming=False)
    path = Path(checkpoint) if checkpoint else Path(cfg.run_dir) / CHECKPOINT
    if path.is_dir():  # a run folder: its checkpoint
        if not (path / CHECKPOINT).is_file():
            held = sorted(p.name for p in path.glob("*.pt"))
            raise FileNotFoundError(
                f"checkpoint={checkpoint!r} is a folder without {CHECKPOINT}"
                + (f" (it holds {', '.join(held)})" if held else "")
                + f"; pass a run folder that holds {CHECKPOINT}, or the .pt file itself "
                "(checkpoint=<folder>/<file>.pt)."
            )
        path = path / CHECKPOINT
    fix = "Evaluate with the overrides the run was trained with (its config.yaml); only eval.* may differ."
    state = load_checkpoint(path, as_dict(cfg), ignore=(*RESUMABLE_FIELDS, "eval"), fix=fix)  # eval.* may differ
    for name, module in run.modules().items():
        module.load_state_dict(state["modules"][name])
    policy = VeoRLActingPolicy(run.world_model, run.actor, deterministic=True, action_spec=action_spec)
    video_dir = Path(out).parent if out else Path(cfg.run_dir) / "evaluate"  # not over the run's own videos
    hook = evaluation_hook(cfg, make_env, policy, video_dir=video_dir)
    summary = evaluate_once(hook, stage_updates=state["stage_updates"], update=state["position"]["update"])
    write_metrics(Path(out) if out else Path(cfg.run_dir) / "evaluation.json", summary)
    return summary
