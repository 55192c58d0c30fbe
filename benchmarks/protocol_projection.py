"""The projection of :mod:`protocol_cost`: a protocol's runs' wall time from the per-update times measured there.

Offline protocols: every run of an algorithm is projected as the measured run (:func:`cpu_run_hours`). Protocols
with an online phase (a task with ``pretrained_on``, or ``online.enabled=true``): each run's own schedule is read
from its composed config (:func:`run_plans`: its offline updates per stage, ``online.rounds`` x
``online.model_updates`` / ``online.policy_updates``, ``online.episodes_per_round`` x the episode's steps, its
evaluations and checkpoints) and priced at the measured times of the stages (:func:`plan_hours`): the finetuning
runs at the times measured on their pretraining task (same model and batch), a ``scratch`` algorithm at those of
the measured algorithm with the same ``algorithm=`` (:func:`stand_ins`). The online env steps (episodes of
``online.max_steps``: Meta-World never ends one early) are priced at the measured evaluation step (policy + env;
on the measured task's env). The makespan (:func:`makespan`) schedules the runs as the harness does: in
:func:`~veorl_torchrl.benchmarking.protocol.expand` order, a free slot taking the first run whose pretraining run
has finished.
"""

from __future__ import annotations

SECONDS_PER_HOUR = 3600.0
EPISODE_STEPS = 500  # Meta-World's time limit (episodes never terminate early)
ONLINE_PARTS = {"online_world_model": "world_model", "online_policy": "policy"}  # part -> the stage it runs


# ---------------------------------------------------------------------------------------------- offline runs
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


def gpu_rates(args, optimistic: bool) -> tuple[float, float]:
    """``(TFLOP/s, us per op)`` of the optimistic or the pessimistic GPU estimate."""
    return (args.gpu_tflops[1], args.gpu_op_us[0]) if optimistic else (args.gpu_tflops[0], args.gpu_op_us[1])


def gpu_run_hours(r: dict, args, *, optimistic: bool) -> dict[str, float]:
    """Hours of one run on a GPU, an ESTIMATE: updates from FLOPs and op counts at the assumed rates; evaluation
    steps = the env's measured CPU step + the policy's ops at the assumed per-op time."""
    tflops, op_us = gpu_rates(args, optimistic)
    parts = {
        stage: s["updates"] * gpu_update_seconds(s, tflops, op_us, optimistic=optimistic) / SECONDS_PER_HOUR
        for stage, s in r["stages"].items()
    }
    e, steps = r["evaluation"], r["eval"]["max_steps"] or EPISODE_STEPS
    step = e["env_step_s_min" if optimistic else "env_step_s"] + e["step_ops"] * op_us * 1e-6
    parts["evaluation"] = evaluations(r) * (e["env_build_s"] + r["eval"]["episodes"] * steps * step) / SECONDS_PER_HOUR
    return parts


def makespan(durations: list[float], workers: int, after: list[int | None] | None = None) -> float:
    """Wall time of running ``durations`` on ``workers`` slots as the harness runs them: whenever a slot is free
    it takes the first waiting run (in order) whose ``after`` run (an index, or None) has finished. Without
    ``after``: list scheduling in order, each slot taking the next run when free."""
    after = after or [None] * len(durations)
    waiting, running, done, ends, now = list(range(len(durations))), [], set(), [0.0], 0.0
    while waiting or running:
        left = []
        for i in waiting:
            if (after[i] is None or after[i] in done) and len(running) < max(1, workers):
                running.append((now + durations[i], i))
                ends.append(now + durations[i])
            else:
                left.append(i)
        waiting = left
        if not running:
            raise ValueError(f"makespan: runs {waiting} wait for runs that never finish")
        now = min(end for end, _ in running)
        done.update(i for end, i in running if end == now)
        running = [(end, i) for end, i in running if end != now]
    return max(ends)


def data_hours(protocol, r: dict, workers: int) -> float:
    """Dataset builds (an estimate): every target episode and source frame simulated and rendered at the measured
    env step rate, ``workers`` processes in parallel (the collection's scripted policy is cheap)."""
    from veorl_torchrl.benchmarking.protocol import datasets

    steps = 0
    for spec in datasets(protocol, "out"):
        values = dict(o.split("=", 1) for o in spec.overrides if "=" in o)
        if spec.command == "collect":
            steps += int(values.get("episodes", 200)) * EPISODE_STEPS
        else:
            steps += int(values.get("clips", 500)) * int(values.get("clip_length", 100))
    return steps * r["evaluation"]["env_step_s"] / max(1, workers) / SECONDS_PER_HOUR


# ---------------------------------------------------------------------------------------------- runs' own plans
def measured_task(protocol, task: str | None) -> str:
    """The task whose runs are measured: ``task`` (default the protocol's first), or for a ``pretrained_on``
    task the task it is pretrained on (following the chain; its runs have the offline stages to time)."""
    name = task or next(iter(protocol.tasks))
    if name not in protocol.tasks:
        raise SystemExit(f"protocol_cost.py: --task {name!r} is not a task of {protocol.name} ({list(protocol.tasks)})")
    while protocol.tasks[name].pretrained_on is not None:
        name = protocol.tasks[name].pretrained_on
    return name


def _algorithm_option(protocol, name: str) -> str | None:
    return next((o.split("=", 1)[1] for o in protocol.algorithms[name] if o.startswith("algorithm=")), None)


def stand_ins(protocol, measured) -> dict[str, str]:
    """Every algorithm of the protocol -> the measured one whose times it is projected with: itself, or (not
    measured, e.g. a ``scratch`` algorithm that runs only on a finetuning task) the first measured algorithm with
    the same ``algorithm=`` override (the same model and batch)."""
    out = {}
    for name in protocol.algorithms:
        option = _algorithm_option(protocol, name)
        same = [m for m in measured if option is not None and _algorithm_option(protocol, m) == option]
        if name in measured or same:
            out[name] = name if name in measured else same[0]
    return out


def run_plan(cfg) -> dict:
    """What one run of a composed train config does: its offline updates per stage, phases, evaluation settings,
    checkpoint interval and online phase (None when ``online.enabled`` is false), as the trainer's schedule
    (:func:`~veorl_torchrl.trainers.build.build_schedule`, :func:`~veorl_torchrl.trainers.build.add_online_rounds`)."""
    from veorl_torchrl.config import online_max_steps
    from veorl_torchrl.trainers.build import add_online_rounds, build_schedule, is_baseline

    offline = build_schedule(cfg.schedule, cfg.init, baseline=is_baseline(cfg))
    phases, _ = add_online_rounds(offline, cfg.online)
    stages: dict[str, int] = {}
    for phase in offline:
        stages[phase.stage] = stages.get(phase.stage, 0) + phase.updates
    on, ev = cfg.online, cfg.eval
    online = None
    if on.enabled:
        online = {"rounds": on.rounds, "episodes_per_round": on.episodes_per_round, "steps": online_max_steps(cfg),
                  "model_updates": on.model_updates, "policy_updates": on.policy_updates,
                  "eval_interval_steps": on.eval_interval_steps}  # fmt: skip
    return {
        "stages": stages,
        "phases": len(phases),
        "eval": {"episodes": ev.episodes, "interval": ev.interval, "at_start": ev.at_start, "max_steps": ev.max_steps},
        "checkpoint_interval": cfg.checkpoint.interval,
        "online": online,
    }


def run_plans(protocol) -> dict[tuple[str, str], dict]:
    """``(algorithm, task) -> run_plan`` of every train run of the protocol (composed as the harness composes it;
    seeds do not change the plan)."""
    from hydra import compose, initialize_config_dir

    from veorl_torchrl.benchmarking.protocol import expand
    from veorl_torchrl.config import config_dir, register_configs, to_train_config

    plans = {}
    register_configs()
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        for spec in expand(protocol, "out"):
            if spec.command == "train" and (spec.algorithm, spec.task) not in plans:
                cfg = to_train_config(compose("train", overrides=list(spec.overrides)))
                plans[spec.algorithm, spec.task] = run_plan(cfg)
    return plans


def online_steps(plan: dict) -> int:
    online = plan["online"]
    return online["rounds"] * online["episodes_per_round"] * online["steps"] if online else 0


def plan_updates(plan: dict) -> dict[str, int]:
    """Updates of a run by part: each offline stage, then ``online_world_model`` and ``online_policy``."""
    parts = dict(plan["stages"])
    if plan["online"]:
        rounds = plan["online"]["rounds"]
        parts["online_world_model"] = rounds * plan["online"]["model_updates"]
        parts["online_policy"] = rounds * plan["online"]["policy_updates"]
    return parts


def plan_evaluations(plan: dict) -> int:
    """Evaluations of a run, as the evaluation hook and the online collection run them: the untrained actor
    (``at_start``, when the first policy phase starts), every ``eval.interval`` policy updates, before an online
    round's collection when ``online.eval_interval_steps`` env steps were collected since the last (and before the
    first round: the point at 0 env steps), and the final one; an evaluation at the policy-update count of the
    previous one is skipped."""
    ev, online = plan["eval"], plan["online"]
    offline = plan["stages"].get("policy", 0)
    total = sum(n for part, n in plan_updates(plan).items() if part in ("policy", "online_policy"))
    points = {total}  # the final evaluation
    online_policy_phase = online and (online["policy_updates"] or not online["model_updates"])  # online_phases
    if ev["at_start"] and ("policy" in plan["stages"] or online_policy_phase):  # when a first policy phase starts
        points.add(0)
    if ev["interval"]:
        points.update(range(ev["interval"], total + 1, ev["interval"]))
    if online and online["eval_interval_steps"]:
        per_round, last = online["episodes_per_round"] * online["steps"], 0
        for k in range(online["rounds"]):
            if k == 0 or k * per_round - last >= online["eval_interval_steps"]:
                points.add(offline + k * online["policy_updates"])
                last = k * per_round
    return len(points)


def _stage_seconds(times: dict, stage: str, key: str) -> float:
    if stage not in times["stages"]:
        raise ValueError(f"{times['algorithm']}: no measured {stage!r} stage to project the run's {stage} updates")
    return times["stages"][stage][key]


def plan_hours(times: dict, plan: dict, *, fastest: bool = False) -> dict[str, float]:
    """Hours of one run (``plan``, :func:`run_plan`) on this CPU at the measured ``times`` (a measurement of
    :func:`protocol_cost.measure`), by part: its offline and online updates at the stages' seconds per update, its
    online env steps and evaluations at the measured policy + env step, its checkpoints."""
    key, e = ("s_min" if fastest else "s"), times["evaluation"]
    step = e["step_s_min" if fastest else "step_s"]
    parts = {}
    for part, n in plan_updates(plan).items():
        if n:
            parts[part] = n * _stage_seconds(times, ONLINE_PARTS.get(part, part), key) / SECONDS_PER_HOUR
    if plan["online"]:  # one env for the whole phase, then every step of every round's episodes
        parts["online_env"] = (e["env_build_s"] + online_steps(plan) * step) / SECONDS_PER_HOUR
    episode = plan["eval"]["episodes"] * (plan["eval"]["max_steps"] or EPISODE_STEPS)
    parts["evaluation"] = plan_evaluations(plan) * (e["env_build_s"] + episode * step) / SECONDS_PER_HOUR
    updates, interval = sum(plan_updates(plan).values()), plan["checkpoint_interval"]
    checkpoints = (updates // interval if interval else 0) + plan["phases"] + 1  # every interval, phase end, final
    parts["checkpoints"] = checkpoints * times["checkpoint_s"] / SECONDS_PER_HOUR
    return parts


def plan_gpu_hours(times: dict, plan: dict, args, *, optimistic: bool) -> dict[str, float]:
    """:func:`plan_hours` on a GPU, an ESTIMATE as :func:`gpu_run_hours` (env steps on the CPU as measured)."""
    tflops, op_us = gpu_rates(args, optimistic)
    e = times["evaluation"]
    step = e["env_step_s_min" if optimistic else "env_step_s"] + e["step_ops"] * op_us * 1e-6
    parts = {}
    for part, n in plan_updates(plan).items():
        if n:
            stage = times["stages"][ONLINE_PARTS.get(part, part)]
            parts[part] = n * gpu_update_seconds(stage, tflops, op_us, optimistic=optimistic) / SECONDS_PER_HOUR
    if plan["online"]:
        parts["online_env"] = (e["env_build_s"] + online_steps(plan) * step) / SECONDS_PER_HOUR
    episode = plan["eval"]["episodes"] * (plan["eval"]["max_steps"] or EPISODE_STEPS)
    parts["evaluation"] = plan_evaluations(plan) * (e["env_build_s"] + episode * step) / SECONDS_PER_HOUR
    return parts


def dependencies(specs) -> list[int | None]:
    """For each run, the index in ``specs`` of the run it waits for (its ``pretrained_run``), or None."""
    index = {spec.run_dir: i for i, spec in enumerate(specs)}
    return [index.get(spec.pretrained_run) if spec.pretrained_run is not None else None for spec in specs]


def project_runs(specs, results: dict, plans: dict, workers: int, *, fastest: bool = False):
    """``(hours per (algorithm, task), run-hours, makespan)``: each run at its algorithm's stand-in's ``results``
    (``results`` keyed by every algorithm that has one), every finetuning run after its pretraining run."""
    hours = {(s.algorithm, s.task): plan_hours(results[s.algorithm], plans[s.algorithm, s.task], fastest=fastest)
             for s in specs}  # fmt: skip
    durations = [sum(hours[s.algorithm, s.task].values()) for s in specs]
    return hours, sum(durations), makespan(durations, workers, dependencies(specs))


# ---------------------------------------------------------------------------------------------- the report
def print_measurements(results: dict[str, dict]) -> None:
    print(
        "algorithm  stage         updates   s/update   min s  updates/s   GFLOP/update  aten ops/update   hours"
        "   all (s; the first 12)"
    )
    for name, r in results.items():
        for stage, s in r["stages"].items():
            hours = s["updates"] * s["s"] / SECONDS_PER_HOUR
            shown = " ".join(f"{x:.2f}" for x in s["s_all"][:12]) + (" ..." if len(s["s_all"]) > 12 else "")
            print(
                f"{name:<10} {stage:<12} {s['updates']:>8} {s['s']:>10.3f} {s['s_min']:>7.3f} {1 / s['s']:>10.2f}"
                f" {s['gflop']:>14.2f} {s['ops']:>16.0f} {hours:>7.2f}   {shown}"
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


def gpu_header(args) -> None:
    low_t, high_t = args.gpu_tflops
    low_op, high_op = args.gpu_op_us
    print(
        f"# GPU: an ESTIMATE, not a measurement. Assumed sustained {low_t:g}-{high_t:g} TFLOP/s for these "
        f"small-batch recurrent updates and {low_op:g}-{high_op:g} us per dispatched aten op (eager PyTorch: launch "
        "+ dispatcher, the latency floor of the sequential RSSM loops); per update max(FLOP/rate, ops x op time) "
        "(optimistic) to FLOP/rate + ops x op time (pessimistic); evaluation env steps on the CPU as measured here "
        "(minimum to median)"
    )


def report(args, results: dict[str, dict]) -> None:
    from veorl_torchrl.benchmarking.protocol import load_protocol

    protocol = load_protocol(args.protocol)
    print_measurements(results)
    plans = run_plans(protocol)
    if any(t.pretrained_on for t in protocol.tasks.values()) or any(p["online"] for p in plans.values()):
        online_report(args, protocol, results, plans)
    else:
        offline_report(args, protocol, results)


def offline_report(args, protocol, results: dict[str, dict]) -> None:
    from veorl_torchrl.benchmarking.protocol import expand

    any_result = next(iter(results.values()))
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
    gpu_header(args)
    low_t, high_t = args.gpu_tflops
    low_op, high_op = args.gpu_op_us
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


def _counts(plan: dict) -> str:
    """A run's updates, online steps and evaluations, in words."""
    words = [f"{part} {n}" for part, n in plan["stages"].items()]
    online = plan["online"]
    if online:
        words.append(
            f"online {online['rounds']} rounds x ({online['episodes_per_round']} x {online['steps']} env steps + "
            f"{online['model_updates']} world-model + {online['policy_updates']} policy updates)"
        )
    ev = plan["eval"]
    words.append(f"{plan_evaluations(plan)} evaluations x {ev['episodes']} x {ev['max_steps'] or EPISODE_STEPS} steps")
    return ", ".join(words)


def online_report(args, protocol, results: dict[str, dict], plans: dict) -> None:
    """The projection of a protocol whose runs differ by task (finetuning runs): each (algorithm, task) with its
    own plan, every run in the makespan, each finetuning run after its pretraining run."""
    from veorl_torchrl.benchmarking.protocol import expand

    stand_in = stand_ins(protocol, list(results))
    times = {name: results[m] for name, m in stand_in.items()}
    specs = [s for s in expand(protocol, "out") if s.command == "train"]
    runs = [s for s in specs if s.algorithm in times]
    missing = sorted({s.algorithm for s in expand(protocol, "out")} - set(times))
    measured_on = next(iter(results.values()))["task"]
    print(
        f"# projection per run on this CPU ({args.threads} thread(s) per run), hours at the median times "
        f"[at the minimum times]; every run with its own updates, online env steps and evaluations, at the "
        f"per-update times measured on {measured_on} (the finetuning runs: same model and batch)"
        + "".join(f"; {a}: {m}'s times" for a, m in stand_in.items() if a != m)
        + "; online env steps at the measured evaluation step (policy + env)"
    )
    (cpu, run_hours, wall), (cpu_min, run_hours_min, wall_min) = (
        project_runs(runs, times, plans, args.workers, fastest=fastest) for fastest in (False, True)
    )
    width = max(len(name) for name, _ in cpu)
    task_width = max(len(task) for _, task in cpu)
    for (name, task), parts in cpu.items():
        detail = ", ".join(f"{k} {v:.2f}" for k, v in parts.items())
        fastest = sum(cpu_min[name, task].values())
        print(
            f"{name:<{width}} {task:<{task_width}} {sum(parts.values()):6.2f} h [{fastest:.2f} h]  ({detail}; "
            f"{_counts(plans[name, task])})"
        )
    data = data_hours(protocol, next(iter(results.values())), args.workers)
    waits = sum(s.pretrained_run is not None for s in runs)
    print(
        f"protocol {protocol.name}: {len(runs)} runs ({', '.join(sorted({s.algorithm for s in runs}))}; "
        f"{len(protocol.seeds)} seeds x {len(protocol.tasks)} task(s)), {run_hours:.1f} [{run_hours_min:.1f}] "
        f"run-hours; with {args.workers} at a time, {waits} finetuning runs each after its pretraining run: "
        f"{wall:.1f} [{wall_min:.1f}] h of runs + ~{data:.1f} h of dataset builds (estimate) = {wall + data:.1f} "
        f"[{wall_min + data:.1f}] h wall" + (f"; not measured: {missing}" if missing else "")
    )
    print()
    gpu_header(args)
    gpu = {}
    for (name, task), plan in ((key, plans[key]) for key in cpu):
        optimistic = plan_gpu_hours(times[name], plan, args, optimistic=True)
        pessimistic = plan_gpu_hours(times[name], plan, args, optimistic=False)
        gpu[name, task] = (sum(optimistic.values()), sum(pessimistic.values()))
        detail = ", ".join(f"{k} {optimistic[k]:.2f}-{pessimistic[k]:.2f}" for k in optimistic)
        print(f"{name:<{width}} {task:<{task_width}} {gpu[name, task][0]:5.2f}-{gpu[name, task][1]:.2f} h per run "
              f"({detail})")  # fmt: skip
    low, high = (sum(gpu[s.algorithm, s.task][i] for s in runs) for i in (0, 1))
    print(f"protocol {protocol.name} on one GPU, one run at a time: {low:.1f}-{high:.1f} h of runs (+ dataset builds)")
