"""Measure what one run of a benchmark protocol costs per update and per evaluation step; project its wall time.

For each algorithm of the protocol (its first task, or ``--task``), the run's config is composed exactly as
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
from torch.utils._python_dispatch import TorchDispatchMode

STAGE_KEYS = {"ban": "ban_updates", "world_model": "world_model_updates", "policy": "policy_updates"}
SECONDS_PER_HOUR = 3600.0
PLAN_LENGTHS = ("plan_target_length", "plan_source_length")  # the stage-2 loss's mean shortcut sequence lengths
EPISODE_STEPS = 500  # Meta-World's time limit (episodes never terminate early)
EVAL_CHUNKS = 4  # the measured evaluation steps are split into this many short episodes (median and minimum)


def parse_args(argv=None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("protocol", help="a protocol name (configs/protocol/<name>.yaml) or a yaml path")
    parser.add_argument("--task", default=None, help="the task whose runs are measured (the protocol's first)")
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
    task = args.task or next(iter(protocol.tasks))
    spec = next(s for s in expand(protocol, root) if s.algorithm == algorithm and s.task == task)
    moved = ("data.target_dir", "data.source_dir", "run_dir")
    overrides = [o for o in spec.overrides if override_key(o) not in moved]
    overrides += [
        f"data.target_dir={root / 'target'}",
        f"data.source_dir={root / 'source'}",
        f"run_dir={root / 'run'}",
        f"threads={args.threads}",
        "logger.progress=false",
    ]
    register_configs()
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        return to_train_config(compose("train", overrides=overrides)), overrides, task


def make_trainer(run, cfg, stage: str, updates: int, checkpoint_path: Path | None = None):
    """The run's trainer (as ``veorl train`` builds it, without logger and hand-overs) on one phase of ``stage``."""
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
    )
    for name, module in run.modules().items():
        trainer.register_module(name, module)
    return trainer


def time_stage(run, cfg, stage: str, updates: int, *, count: bool = False) -> dict:
    """``updates`` updates of ``stage`` in the trainer; the seconds of each (or, with ``count``, the FLOPs and
    aten ops per update)."""
    trainer = make_trainer(run, cfg, stage, updates)
    stamps: list[float] = []
    lengths: dict[str, list[float]] = {}

    def record_lengths(step_name, out):
        for key in PLAN_LENGTHS:
            if key in out.keys():
                lengths.setdefault(key, []).append(float(out[key]))

    trainer.register_op("pre_stage", lambda phase: stamps.append(time.perf_counter()))
    trainer.register_op("post_optim", lambda: stamps.append(time.perf_counter()))
    trainer.register_op("post_loss", record_lengths)
    if not count:
        trainer.train()
        seconds = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
        return {"seconds": seconds, "lengths": {k: statistics.mean(v) for k, v in lengths.items()}}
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


# ---------------------------------------------------------------------------------------------- projection


def evaluations(r: dict) -> int:
    """Evaluations of a run: the untrained actor (at_start), every interval, and the final one (skipped when the
    last interval already evaluated that policy)."""
    ev, updates = r["eval"], r["schedule"]["policy_updates"]
    count = int(bool(ev["at_start"])) + (updates // ev["interval"] if ev["interval"] else 0)
    return count + (0 if ev["interval"] and updates % ev["interval"] == 0 else 1)


def cpu_run_hours(r: dict, *, fastest: bool = False) -> dict[str, float]:
    """Hours of one run on this CPU, by part, at the median times (``fastest``: at the minimum ones, the
    estimate least disturbed by other load)."""
    key = "s_min" if fastest else "s"
    parts = {stage: s["updates"] * s[key] / SECONDS_PER_HOUR for stage, s in r["stages"].items()}
    steps = r["eval"]["max_steps"] or EPISODE_STEPS
    n_eval, e = evaluations(r), r["evaluation"]
    step = e["step_s_min" if fastest else "step_s"]
    parts["evaluation"] = n_eval * (e["env_build_s"] + r["eval"]["episodes"] * steps * step) / SECONDS_PER_HOUR
    total_updates = sum(s["updates"] for s in r["stages"].values())
    checkpoints = total_updates // r["checkpoint_interval"] + len(r["stages"]) + 1
    parts["checkpoints"] = checkpoints * r["checkpoint_s"] / SECONDS_PER_HOUR
    return parts


def gpu_update_seconds(stage: dict, tflops: float, op_us: float, *, optimistic: bool) -> float:
    compute, latency = stage["gflop"] / (tflops * 1e3), stage["ops"] * op_us * 1e-6
    return max(compute, latency) if optimistic else compute + latency


def gpu_run_hours(r: dict, args, *, optimistic: bool) -> dict[str, float]:
    """Hours of one run on a GPU, an ESTIMATE: updates from FLOPs and op counts at the assumed rates; evaluation
    steps = the env's measured CPU step + the policy's ops at the assumed per-op time."""
    tflops = args.gpu_tflops[1] if optimistic else args.gpu_tflops[0]
    op_us = args.gpu_op_us[0] if optimistic else args.gpu_op_us[1]
    parts = {
        stage: s["updates"] * gpu_update_seconds(s, tflops, op_us, optimistic=optimistic) / SECONDS_PER_HOUR
        for stage, s in r["stages"].items()
    }
    e, steps = r["evaluation"], r["eval"]["max_steps"] or EPISODE_STEPS
    step = e["env_step_s_min" if optimistic else "env_step_s"] + e["step_ops"] * op_us * 1e-6
    parts["evaluation"] = evaluations(r) * (e["env_build_s"] + r["eval"]["episodes"] * steps * step) / SECONDS_PER_HOUR
    return parts


def makespan(durations: list[float], workers: int) -> float:
    """Wall time of running ``durations`` in order on ``workers`` slots, each taking the next run when free."""
    slots = [0.0] * max(1, workers)
    for d in durations:
        i = slots.index(min(slots))
        slots[i] += d
    return max(slots)


def data_hours(protocol, r: dict, workers: int) -> float:
    """Dataset builds (an estimate): every target episode and source frame simulated and rendered at the measured
    env step rate, ``workers`` processes in parallel (the collection's scripted policy is cheap)."""
    steps = 0
    for spec in _datasets(protocol):
        values = dict(o.split("=", 1) for o in spec.overrides if "=" in o)
        if spec.command == "collect":
            steps += int(values.get("episodes", 200)) * EPISODE_STEPS
        else:
            steps += int(values.get("clips", 500)) * int(values.get("clip_length", 100))
    return steps * r["evaluation"]["env_step_s"] / max(1, workers) / SECONDS_PER_HOUR


def _datasets(protocol):
    from veorl_torchrl.benchmarking.protocol import datasets

    return datasets(protocol, "out")


def report(args, results: dict[str, dict]) -> None:
    from veorl_torchrl.benchmarking.protocol import expand, load_protocol

    protocol = load_protocol(args.protocol)
    any_result = next(iter(results.values()))
    print("algorithm  stage         updates   s/update   min s   GFLOP/update  aten ops/update   hours   all (s)")
    for name, r in results.items():
        for stage, s in r["stages"].items():
            hours = s["updates"] * s["s"] / SECONDS_PER_HOUR
            print(
                f"{name:<10} {stage:<12} {s['updates']:>8} {s['s']:>10.3f} {s['s_min']:>7.3f} {s['gflop']:>14.2f}"
                f" {s['ops']:>16.0f} {hours:>7.2f}   {' '.join(f'{x:.2f}' for x in s['s_all'])}"
            )
            if s.get("lengths"):
                lengths = ", ".join(f"{k} {v:.1f}" for k, v in s["lengths"].items())
                print(f"{'':<23} mean shortcut lengths of the timed updates: {lengths}")
    print()
    print("algorithm  eval env build s  step s (policy + env, min)  env step s (alone, min)  ops/step  checkpoint s")
    for name, r in results.items():
        e = r["evaluation"]
        print(
            f"{name:<10} {e['env_build_s']:>16.2f} {e['step_s']:>17.4f} ({e['step_s_min']:.4f})"
            f" {e['env_step_s']:>15.4f} ({e['env_step_s_min']:.4f}) {e['step_ops']:>9.0f} {r['checkpoint_s']:>13.2f}"
        )
    print()
    print(
        f"# projection per run on this CPU ({args.threads} thread(s) per run), hours at the median times "
        "[at the minimum times]"
    )
    runs = [spec for spec in expand(protocol, "out") if spec.algorithm in results]
    missing = sorted({spec.algorithm for spec in expand(protocol, "out")} - set(results))
    totals = {}
    for fastest in (False, True):
        cpu = {name: cpu_run_hours(r, fastest=fastest) for name, r in results.items()}
        durations = [sum(cpu[spec.algorithm].values()) for spec in runs]
        totals[fastest] = (cpu, sum(durations), makespan(durations, args.workers))
    (cpu, run_hours, wall), (cpu_min, run_hours_min, wall_min) = totals[False], totals[True]
    for name, parts in cpu.items():
        r, ev = results[name], results[name]["eval"]
        detail = ", ".join(f"{k} {v:.2f}" for k, v in parts.items())
        print(
            f"{name:<10} {sum(parts.values()):6.2f} h [{sum(cpu_min[name].values()):.2f} h]  ({detail}; "
            f"{evaluations(r)} evaluations x {ev['episodes']} episodes x {ev['max_steps'] or EPISODE_STEPS} steps)"
        )
    data = data_hours(protocol, any_result, args.workers)
    print(
        f"protocol {protocol.name}: {len(runs)} runs ({', '.join(sorted(results))}; {len(protocol.seeds)} seeds x "
        f"{len(protocol.tasks)} task(s)), {run_hours:.1f} [{run_hours_min:.1f}] run-hours; with {args.workers} at a "
        f"time: {wall:.1f} [{wall_min:.1f}] h of runs + ~{data:.1f} h of dataset builds (estimate) = "
        f"{wall + data:.1f} [{wall_min + data:.1f}] h wall" + (f"; not measured: {missing}" if missing else "")
    )
    print()
    low_t, high_t = args.gpu_tflops
    low_op, high_op = args.gpu_op_us
    print(
        f"# GPU: an ESTIMATE, not a measurement. Assumed sustained {low_t:g}-{high_t:g} TFLOP/s for these "
        f"small-batch recurrent updates and {low_op:g}-{high_op:g} us per dispatched aten op (eager PyTorch: launch "
        "+ dispatcher, the latency floor of the sequential RSSM loops); per update max(FLOP/rate, ops x op time) "
        "(optimistic) to FLOP/rate + ops x op time (pessimistic); evaluation env steps on the CPU as measured here "
        "(minimum to median)"
    )
    gpu_totals = {}
    for name, r in results.items():
        optimistic, pessimistic = gpu_run_hours(r, args, optimistic=True), gpu_run_hours(r, args, optimistic=False)
        gpu_totals[name] = (sum(optimistic.values()), sum(pessimistic.values()))
        per_update = ", ".join(
            f"{stage} {gpu_update_seconds(s, high_t, low_op, optimistic=True) * 1e3:.0f}-"
            f"{gpu_update_seconds(s, low_t, high_op, optimistic=False) * 1e3:.0f} ms"
            for stage, s in r["stages"].items()
        )
        print(
            f"{name:<10} {gpu_totals[name][0]:5.2f}-{gpu_totals[name][1]:.2f} h per run (per update: {per_update}; "
            f"evaluation {optimistic['evaluation']:.2f}-{pessimistic['evaluation']:.2f} h)"
        )
    low = sum(gpu_totals[spec.algorithm][0] for spec in runs)
    high = sum(gpu_totals[spec.algorithm][1] for spec in runs)
    print(f"protocol {protocol.name} on one GPU, one run at a time: {low:.1f}-{high:.1f} h of runs (+ dataset builds)")


def spawn_one(args, algorithm: str) -> subprocess.Popen:
    cmd = [sys.executable, __file__, args.protocol, "--only", algorithm]
    for name in ("task", "iters", "warmup", "threads", "eval_steps", "episodes", "seed"):
        value = getattr(args, name)
        if value is not None:
            cmd += [f"--{name.replace('_', '-')}", str(value)]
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
    algorithms = list(protocol.algorithms)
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
