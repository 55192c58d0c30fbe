"""Measure what one run of a benchmark protocol costs per update and per evaluation step; project its wall time.

For each algorithm of the protocol that runs on the measured task (the first, or ``--task``; for a task with
``pretrained_on``, the task it is pretrained on), the run's config is composed exactly as
``veorl benchmark`` composes it (:func:`veorl_torchrl.benchmarking.protocol.expand`: the protocol's ``common``
and algorithm overrides, the task's env), pointed at a synthetic dataset of the run's shapes, and built by the
trainer's own code (:func:`veorl_torchrl.trainers.run.prepare_run`, i.e. ``check_inputs`` + ``build_run``). Then
each stage of its schedule runs ``--warmup`` + ``--iters`` updates in a
:class:`~veorl_torchrl.trainers.trainer.VeoRLTrainer` (sampling from the replay buffers, the stage's losses,
backward, clip, Adam: what a training run does per update), timed between updates by a ``post_optim`` hook. One
more update per stage runs under a FLOP counter (matmuls and convolutions, forward + backward) and a count of
the aten ops it dispatches; one checkpoint write is timed. Evaluation: ``--eval-steps`` env steps in 4 short
episodes with the run's acting policy (the evaluation hook's
:func:`~veorl_torchrl.trainers.evaluation.evaluate_policy`, with the model's reward prediction), and as many env
steps alone (simulation + rendering).

The synthetic frames are uniform uint8 noise, on which the BAN changes its label at almost every transition: the
plan net's shortcut sequences are then near their cap (their mean lengths are printed), the most expensive
stage-2 update; real videos, with long constant behaviour segments, give shorter ones. The projection's high end
uses the median times, its low end the minimum ones.

Each algorithm runs in its own subprocess; by default all of them at once with ``--threads`` each, as
``veorl benchmark <protocol> --workers 2`` runs 2 runs with 1 thread each on 2 cores. ``--sequential`` runs them
one after the other: closer to the protocol's load where other work already takes a core. The report: seconds
per update of each stage, per evaluation step and per checkpoint; the projected wall time per run and for the
whole protocol with ``--workers`` runs at a time (list scheduling in the harness's run order, plus an estimate of
the dataset builds); and for a GPU an ESTIMATE, not a measurement: per update from
``max(FLOP / fast rate, ops x short op time)`` (optimistic) to ``FLOP / slow rate + ops x long op time``
(pessimistic), the rates and op times assumed (``--gpu-tflops``, ``--gpu-op-us``), with the evaluation episodes
simulated and rendered on the CPU as measured here.

Offline-to-online protocols (a task with ``pretrained_on``, runs with ``online.enabled=true``;
:mod:`protocol_projection`): the stages are measured on the pretraining task, and every run of the protocol is
projected with its own composed schedule: its offline updates, ``online.rounds`` x ``online.model_updates`` world-model
and ``online.policy_updates`` policy updates at the measured seconds per update of those stages (the finetuning runs
use the model and batch of the pretraining runs), ``online.rounds`` x ``online.episodes_per_round`` x the episode's
steps at the measured evaluation step (policy + env), and its evaluations (at 0 env steps, every
``online.eval_interval_steps``, the final one). An algorithm not measured (a ``scratch`` one that runs only on the
finetuning task) takes the times of the measured algorithm with the same ``algorithm=``. In the makespan a
finetuning run starts only after its pretraining run finished, as the harness runs them.

Run from the repository root (Meta-World needs ``MUJOCO_GL=egl``):

    MUJOCO_GL=egl python benchmarks/protocol_cost.py mw_medium          # -> a table on stdout
    python benchmarks/protocol_cost.py mw_medium --only veorl           # one algorithm, in this process
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from flop_counting import flop_counter
from protocol_projection import measured_task, report
from torch.utils._python_dispatch import TorchDispatchMode

STAGE_KEYS = {"ban": "ban_updates", "world_model": "world_model_updates", "policy": "policy_updates"}
PLAN_LENGTHS = ("plan_target_length", "plan_source_length")  # the stage-2 loss's mean shortcut sequence lengths
EVAL_CHUNKS = 4  # the measured evaluation steps are split into this many short episodes (median and minimum)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("protocol", help="a protocol name (configs/protocol/<name>.yaml) or a yaml path")
    parser.add_argument(
        "--task",
        default=None,
        help="the task whose runs are measured (the protocol's first; a pretrained_on task: its pretraining task)",
    )
    parser.add_argument("--iters", type=int, default=10, help="timed updates per stage (10)")
    parser.add_argument("--warmup", type=int, default=2, help="untimed updates per stage first (2)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads per run (1, as with --workers 2)")
    parser.add_argument("--workers", type=int, default=2, help="runs at a time in the projection (2)")
    parser.add_argument("--eval-steps", type=int, default=100, help="env steps of the measured evaluation episode")
    parser.add_argument("--episodes", type=int, default=3, help="synthetic target episodes of 500 steps (3)")
    parser.add_argument("--sequential", action="store_true", help="measure the algorithms one after the other")
    parser.add_argument("--only", default=None, help="measure one algorithm in this process (prints a RESULT line)")
    parser.add_argument(
        "--gpu-tflops", type=float, nargs=2, default=(5.0, 20.0), help="assumed sustained GPU TFLOP/s, low high"
    )
    parser.add_argument(
        "--gpu-op-us", type=float, nargs=2, default=(8.0, 20.0), help="assumed GPU time per dispatched op (us)"
    )
    parser.add_argument(
        "--override",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a config override after the protocol's own (repeatable), e.g. --override device=cpu",
    )
    parser.add_argument("--seed", type=int, default=0)
    return parser.parse_args(argv)


class OpCounter(TorchDispatchMode):
    """Counts the aten ops dispatched (forward and backward): on a GPU each is a kernel launch or at least a
    trip through the dispatcher, the per-update latency floor of small-batch recurrent models."""

    def __init__(self) -> None:
        super().__init__()
        self.ops = 0

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        self.ops += 1
        return func(*args, **(kwargs or {}))


# ---------------------------------------------------------------------------------------------- one algorithm
def write_synthetic_data(root: Path, image_size: int, action_dim: int, episodes: int, gen: np.random.Generator):
    """Target episodes of 500 steps and source clips of 100 frames, noise frames, in the episode format."""
    from veorl_torchrl.data.dataset_dir import episode_path
    from veorl_torchrl.data.episodes import write_episode

    rows = 501
    for i in range(episodes):
        action = gen.uniform(-1, 1, (rows, action_dim)).astype(np.float32)
        action[0] = 0
        reward = gen.uniform(0, 10, rows).astype(np.float32)
        reward[0] = 0
        image = gen.integers(0, 256, (rows, image_size, image_size, 3), dtype=np.uint8)
        write_episode(episode_path(root / "target", i), {"image": image, "action": action, "reward": reward})
    for i in range(max(4, episodes)):
        image = gen.integers(0, 256, (100, image_size, image_size, 3), dtype=np.uint8)
        write_episode(episode_path(root / "source", i), {"image": image, "is_first": np.arange(100) == 0}, source=True)


def action_dim(cfg) -> int:
    """The size of the run's env's (continuous, box) actions; the synthetic data is written with as many."""
    from veorl_torchrl.envs.registry import make_torchrl_env

    env = make_torchrl_env(cfg.env.name, seed=0, image_size=cfg.env.image_size, **cfg.env.kwargs)
    try:
        if hasattr(env.action_spec, "n"):
            raise SystemExit(f"protocol_cost.py: {cfg.env.name} has discrete actions; only box actions are supported.")
        return int(env.action_spec.shape[-1])
    finally:
        env.close()


def compose_run_config(args, algorithm: str, root: Path):
    """The run's config as the harness composes it, with the data and run folders moved to ``root``."""
    from hydra import compose, initialize_config_dir

    from veorl_torchrl.benchmarking.protocol import expand, load_protocol, override_key
    from veorl_torchrl.config import config_dir, register_configs, to_train_config

    protocol = load_protocol(args.protocol)
    task = measured_task(protocol, args.task)
    spec = next((s for s in expand(protocol, root) if s.algorithm == algorithm and s.task == task), None)
    if spec is None:
        raise SystemExit(f"protocol_cost.py: {algorithm} does not run on {task} in {protocol.name}")
    moved = ("data.target_dir", "data.source_dir", "run_dir")
    overrides = [o for o in spec.overrides if override_key(o) not in moved]
    overrides += [
        f"data.target_dir={root / 'target'}",
        f"data.source_dir={root / 'source'}",
        f"run_dir={root / 'run'}",
        f"threads={args.threads}",
        "logger.progress=false",
        *args.override,
    ]
    register_configs()
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        return to_train_config(compose("train", overrides=overrides)), overrides, task


def make_trainer(run, cfg, stage: str, updates: int, checkpoint_path: Path | None = None):
    """The run's trainer (as ``veorl train`` builds it, without logger and hand-overs) on one phase of ``stage``."""
    from veorl_torchrl.trainers.run import mark_graph_steps
    from veorl_torchrl.trainers.stages import Phase
    from veorl_torchrl.trainers.trainer import VeoRLTrainer

    trainer = VeoRLTrainer(
        stages=run.stages,
        schedule=[Phase(stage, updates)],
        buffers=run.buffers,
        optimizers=run.optimizers,
        generators=run.generators,
        world_model=run.world_model,
        grad_clip=cfg.optim.grad_clip,
        log_interval=cfg.logger.interval,
        progress=False,
        device=cfg.device,
        annotate=run.label_cache.attach if run.label_cache is not None else None,
        checkpoint_path=checkpoint_path,
        precision=cfg.optim.precision,
        pin_memory=cfg.data.pin_memory,
    )
    for name, module in run.modules().items():
        trainer.register_module(name, module)
    mark_graph_steps(cfg, trainer)  # as veorl train does
    return trainer


def time_stage(run, cfg, stage: str, updates: int, *, count: bool = False) -> dict:
    """``updates`` updates of ``stage`` in the trainer; the seconds of each (or, with ``count``, the FLOPs and
    aten ops per update)."""
    trainer = make_trainer(run, cfg, stage, updates)
    stamps: list[float] = []
    lengths: dict[str, list[float]] = {}

    def record_lengths(step_name, out):  # kept on the device; read after the timed updates
        for key in PLAN_LENGTHS:
            if key in out.keys():
                lengths.setdefault(key, []).append(out[key].detach())

    cuda = torch.device(cfg.device).type == "cuda"

    def stamp(*_) -> None:  # on a GPU, after the update's kernels have run
        if cuda:
            torch.cuda.synchronize()
        stamps.append(time.perf_counter())

    trainer.register_op("pre_stage", stamp)
    trainer.register_op("post_optim", stamp)
    trainer.register_op("post_loss", record_lengths)
    if not count:
        trainer.train()
        seconds = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
        return {"seconds": seconds, "lengths": {k: statistics.mean(map(float, v)) for k, v in lengths.items()}}
    ops = OpCounter()
    with flop_counter() as flops, ops:
        trainer.train()
    return {"gflop": flops.get_total_flops() / 1e9 / updates, "ops": ops.ops / updates}


def time_evaluation(run, cfg, make_env, action_spec, steps: int) -> dict:
    """One evaluation episode of ``steps`` env steps with the run's acting policy, then as many env steps alone."""
    from torchrl.envs import TransformedEnv

    from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy
    from veorl_torchrl.trainers.evaluation import evaluate_policy

    policy = VeoRLActingPolicy(run.world_model, run.actor, deterministic=True, action_spec=action_spec)
    start = time.perf_counter()
    env = TransformedEnv(make_env(), policy.env_transforms())
    built = time.perf_counter() - start
    evaluate_policy(env, policy, episodes=1, max_steps=10, progress=False)  # warm-up
    chunk = max(1, steps // EVAL_CHUNKS)
    with_policy = []
    for _ in range(EVAL_CHUNKS):  # episodes of `chunk` steps, each from a reset, as the hook runs them
        start = time.perf_counter()
        evaluate_policy(env, policy, episodes=1, max_steps=chunk, progress=False, predict_reward=policy.model_reward)
        with_policy.append((time.perf_counter() - start) / chunk)
    ops = OpCounter()
    with ops:
        evaluate_policy(env, policy, episodes=1, max_steps=10, progress=False, predict_reward=policy.model_reward)
    env.close()
    raw = make_env()
    raw.rollout(10)  # warm-up
    env_only = []
    for _ in range(EVAL_CHUNKS):
        start = time.perf_counter()
        with torch.no_grad():
            raw.rollout(chunk, break_when_any_done=False)
        env_only.append((time.perf_counter() - start) / chunk)
    raw.close()
    return {
        "env_build_s": built,
        "step_s": statistics.median(with_policy),
        "step_s_min": min(with_policy),
        "env_step_s": statistics.median(env_only),
        "env_step_s_min": min(env_only),
        "step_ops": ops.ops / 10,  # the policy's and the env wrapper's ops (the simulator's C code is not seen)
    }


def measure(args) -> dict:
    """Build one algorithm's run and time its stages, a checkpoint and evaluation steps (in this process)."""
    from veorl_torchrl.trainers.run import prepare_run

    torch.set_num_threads(args.threads)
    gen = np.random.default_rng(args.seed)
    with tempfile.TemporaryDirectory(prefix="protocol_cost_") as tmp:
        root = Path(tmp)
        cfg, overrides, task = compose_run_config(args, args.only, root)
        write_synthetic_data(root, cfg.env.image_size, action_dim(cfg), args.episodes, gen)
        cfg, run, make_env, action_spec, _ = prepare_run(cfg, progress=False, resuming=False)
        # evaluation first: with the algorithms measured at once, each one's env steps then share the CPU with
        # another run's work, as in the protocol
        evaluation = time_evaluation(run, cfg, make_env, action_spec, args.eval_steps)
        stages: dict[str, dict] = {}
        for phase in run.schedule:  # in the run's order: the world-model stage reads the BAN's labels
            measured = time_stage(run, cfg, phase.stage, args.warmup + args.iters)
            timed = measured["seconds"][args.warmup :]
            stages[phase.stage] = {
                "updates": phase.updates,
                "s": statistics.median(timed),
                "s_min": min(timed),
                "s_all": [round(x, 3) for x in timed],
                "lengths": measured["lengths"],
                **time_stage(run, cfg, phase.stage, 1, count=True),
            }
            print(f"{args.only} {phase.stage}: {stages[phase.stage]['s']:.3f} s/update", file=sys.stderr, flush=True)
        trainer = make_trainer(run, cfg, run.schedule[-1].stage, 1, root / "checkpoint.pt")
        start = time.perf_counter()
        trainer.save()
        checkpoint_s = time.perf_counter() - start
    sched, ev = cfg.schedule, cfg.eval
    return {
        "algorithm": args.only,
        "task": task,
        "overrides": overrides,
        "image_size": cfg.env.image_size,
        "model": {k: cfg.model[k] for k in ("cnn_depth", "deter_dim", "hidden_dim", "stoch_dim", "num_codes", "units")},
        "batch": [cfg.data.batch_size, cfg.data.batch_length, cfg.data.window_length],
        "threads": args.threads,
        "stages": stages,
        "schedule": {k: int(sched[k]) for k in STAGE_KEYS.values()},
        "eval": {"episodes": ev.episodes, "interval": ev.interval, "at_start": ev.at_start, "max_steps": ev.max_steps},
        "checkpoint_interval": cfg.checkpoint.interval,
        "checkpoint_s": checkpoint_s,
        "evaluation": evaluation,
        "env_name": cfg.env.name,
    }


def spawn_one(args, algorithm: str) -> subprocess.Popen:
    cmd = [sys.executable, __file__, args.protocol, "--only", algorithm]
    for name in ("task", "iters", "warmup", "threads", "eval_steps", "episodes", "seed"):
        value = getattr(args, name)
        if value is not None:
            cmd += [f"--{name.replace('_', '-')}", str(value)]
    for override in args.override:
        cmd += ["--override", override]
    env = {**os.environ, "OMP_NUM_THREADS": str(args.threads)}
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env=env)


def collect(proc: subprocess.Popen, algorithm: str) -> dict:
    out, _ = proc.communicate()
    lines = [line for line in out.splitlines() if line.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"measuring {algorithm} failed (exit {proc.returncode}); see its stderr above")
    return json.loads(lines[-1][len("RESULT ") :])


def main(argv=None) -> None:
    args = parse_args(argv)
    if args.only is not None:
        print("RESULT " + json.dumps(measure(args)))
        return
    from veorl_torchrl.benchmarking.protocol import load_protocol

    protocol = load_protocol(args.protocol)
    task = measured_task(protocol, args.task)
    algorithms = [a for a in protocol.algorithms if protocol.runs_on(a, task)]  # the others: stand_ins' times
    cpu = platform.processor() or platform.machine()
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), cpu)
    print(f"# {datetime.datetime.now().isoformat(timespec='seconds')}  python {' '.join(sys.argv)}")
    print(
        f"# torch {torch.__version__}, {cpu}, {os.cpu_count()} CPUs, threads={args.threads} per run, "
        f"{'one after the other' if args.sequential else f'{len(algorithms)} runs measured at once'}, warm-up "
        f"{args.warmup}, median of {args.iters} updates per stage, evaluation step over {args.eval_steps} steps; "
        f"load average at start {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    if task != (args.task or next(iter(protocol.tasks))):
        print(f"# --task {args.task} starts from its pretraining task {task}: measured there (same model and batch)")
    started = time.perf_counter()
    results = {}
    if args.sequential:
        for name in algorithms:
            results[name] = collect(spawn_one(args, name), name)
    else:
        procs = {name: spawn_one(args, name) for name in algorithms}
        results = {name: collect(proc, name) for name, proc in procs.items()}
    first = next(iter(results.values()))
    print(
        f"# task {first['task']} ({first['env_name']}), {first['image_size']} px, model {first['model']}, batch "
        f"{first['batch'][0]} x {first['batch'][1]}, window {first['batch'][2]}; measuring took "
        f"{time.perf_counter() - started:.0f} s; load average at end {' '.join(f'{x:.2f}' for x in os.getloadavg())}"
    )
    for name, r in results.items():
        print(f"# {name}: veorl train {' '.join(r['overrides'])}")
    print()
    report(args, results)


if __name__ == "__main__":
    main()
