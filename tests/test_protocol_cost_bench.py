"""benchmarks/protocol_cost.py's projection (benchmarks/protocol_projection.py) of an offline-to-online protocol,
from hand-made per-update times (no measurement): each run's hours by part, and the makespan in which every
finetuning run waits for its pretraining run, against a hand computation."""

from __future__ import annotations

import importlib.util
import random
from pathlib import Path

import pytest

from veorl_torchrl.benchmarking.protocol import Protocol, expand, load_protocol

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("protocol_projection", ROOT / "benchmarks" / "protocol_projection.py")
projection = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(projection)


def _protocol(seeds=(0, 1)) -> Protocol:
    return Protocol.from_dict(
        {
            "name": "online_hand",
            "algorithms": {
                "a": ["algorithm=veorl"],
                "b": ["algorithm=dreamerv2"],
                "b_scratch": ["algorithm=dreamerv2"],
            },
            "tasks": {
                "pre": {"env": "metaworld_handle_press", "algorithms": ["a", "b"]},
                "fine": {"env": "metaworld_soccer", "pretrained_on": "pre"},
            },
            "scratch": ["b_scratch"],
            "seeds": list(seeds),
        }
    )


def _times(name: str, stages: dict[str, float]) -> dict:
    """Measured times: ``s`` per update as given (``s_min`` half of it), 1 s per env build, 0.01 s per policy +
    env step (0.005 at the minimum), 0.5 s per checkpoint."""
    return {
        "algorithm": name,
        "task": "pre",
        "stages": {k: {"s": s, "s_min": s / 2, "gflop": 1.0, "ops": 1000} for k, s in stages.items()},
        "evaluation": {
            "env_build_s": 1.0,
            "step_s": 0.01,
            "step_s_min": 0.005,
            "env_step_s": 0.008,
            "env_step_s_min": 0.004,
            "step_ops": 100,
        },  # fmt: skip
        "checkpoint_s": 0.5,
    }


EVAL = {"episodes": 2, "interval": 0, "max_steps": 100}
ONLINE = {"rounds": 6, "episodes_per_round": 1, "steps": 150, "model_updates": 100, "policy_updates": 100,
          "eval_interval_steps": 300}  # fmt: skip
PRE_A = {"stages": {"ban": 100, "world_model": 200, "policy": 50}, "phases": 3,
         "eval": {**EVAL, "at_start": False}, "checkpoint_interval": 1000, "online": None}  # fmt: skip
PRE_B = {**PRE_A, "stages": {"world_model": 200, "policy": 50}, "phases": 2}
FINE = {"stages": {}, "phases": 12, "eval": {**EVAL, "at_start": True}, "checkpoint_interval": 1000, "online": ONLINE}
PLANS = {
    ("a", "pre"): PRE_A,
    ("b", "pre"): PRE_B,
    ("a", "fine"): FINE,
    ("b", "fine"): FINE,
    ("b_scratch", "fine"): FINE,
}
RESULTS = {"a": _times("a", {"ban": 1.0, "world_model": 2.0, "policy": 3.0}),
           "b": _times("b", {"world_model": 1.0, "policy": 2.0})}  # fmt: skip


def test_online_evaluations_and_counts():
    # at 0 env steps (also at_start), 300 and 600 (rounds 2 and 4 start; policy updates 200, 400), and the final
    assert projection.plan_evaluations(FINE) == 4
    assert projection.plan_evaluations({**FINE, "online": {**ONLINE, "eval_interval_steps": 0}}) == 2  # 0 + final
    assert projection.plan_evaluations(PRE_A) == 1  # the final one only
    assert projection.plan_updates(FINE) == {"online_world_model": 600, "online_policy": 600}
    assert projection.online_steps(FINE) == 900


def test_per_run_hours_include_online_updates_steps_and_evaluations():
    hours = projection.plan_hours(RESULTS["a"], FINE)
    seconds = {k: v * 3600 for k, v in hours.items()}
    assert seconds == pytest.approx(
        {
            "online_world_model": 600 * 2.0,
            "online_policy": 600 * 3.0,
            "online_env": 1.0 + 900 * 0.01,  # one env, 6 rounds x 1 episode x 150 steps
            "evaluation": 4 * (1.0 + 2 * 100 * 0.01),  # 4 evaluations of 2 episodes x 100 steps
            "checkpoints": (1200 // 1000 + 12 + 1) * 0.5,  # every 1000 updates, each phase end, the final one
        }
    )
    assert sum(seconds.values()) == pytest.approx(3029.0)
    fastest = projection.plan_hours(RESULTS["a"], FINE, fastest=True)
    assert sum(fastest.values()) * 3600 == pytest.approx(600 + 900 + 1.0 + 4.5 + 4 * 2.0 + 7.0)
    pre = projection.plan_hours(RESULTS["a"], PRE_A)
    assert sum(pre.values()) * 3600 == pytest.approx(100 * 1.0 + 200 * 2.0 + 50 * 3.0 + 3.0 + 4 * 0.5)  # 655
    assert sum(projection.plan_hours(RESULTS["b"], PRE_B).values()) * 3600 == pytest.approx(304.5)
    assert sum(projection.plan_hours(RESULTS["b"], FINE).values()) * 3600 == pytest.approx(1829.0)


def test_makespan_waits_for_the_pretraining_run():
    protocol = _protocol()
    specs = expand(protocol, "out")
    assert [(s.algorithm, s.task, s.seed) for s in specs] == [
        (a, t, seed) for seed in (0, 1) for a, t in (("a", "pre"), ("b", "pre"), ("a", "fine"), ("b", "fine"),
                                                     ("b_scratch", "fine"))]  # fmt: skip
    assert projection.dependencies(specs) == [None, None, 0, 1, None, None, None, 5, 6, None]
    stand_in = projection.stand_ins(protocol, ["a", "b"])
    assert stand_in == {"a": "a", "b": "b", "b_scratch": "b"}
    times = {name: RESULTS[m] for name, m in stand_in.items()}
    hours, run_hours, wall = projection.project_runs(specs, times, PLANS, workers=2)
    assert {k: sum(v.values()) * 3600 for k, v in hours.items()} == pytest.approx(
        {
            ("a", "pre"): 655.0,
            ("b", "pre"): 304.5,
            ("a", "fine"): 3029.0,
            ("b", "fine"): 1829.0,
            ("b_scratch", "fine"): 1829.0,
        }  # fmt: skip
    )
    assert run_hours * 3600 == pytest.approx(2 * (655 + 304.5 + 3029 + 1829 + 1829))
    # 2 slots, expand order, a finetuning run only after its pretraining run:
    # 0: a/pre 0-655, b/pre 0-304.5 | 304.5: a/fine waits (a/pre runs), b/fine 304.5-2133.5 | 655: a/fine 655-3684
    # 2133.5: b_scratch 2133.5-3962.5 | 3684: a/pre seed 1 3684-4339 | 3962.5: b/pre 3962.5-4267
    # 4267: a/fine waits, b/fine 4267-6096 | 4339: a/fine 4339-7368 | 6096: b_scratch 6096-7925
    assert wall * 3600 == pytest.approx(7925.0)
    durations = [sum(hours[s.algorithm, s.task].values()) for s in specs]
    assert projection.makespan(durations, 2) * 3600 == pytest.approx(7971.0)  # no wait: a/fine at 304.5


def test_makespan_without_dependencies_is_list_scheduling():
    rng = random.Random(0)
    for _ in range(50):
        durations = [rng.choice([rng.random(), 1.0]) for _ in range(rng.randint(0, 12))]
        workers = rng.randint(1, 4)
        slots = [0.0] * workers
        for d in durations:
            slots[slots.index(min(slots))] += d
        assert projection.makespan(durations, workers) == max(slots)


def test_online_small_plans_from_its_configs():
    """The real protocol's runs, composed as the harness composes them (no run is built or measured)."""
    protocol = load_protocol("online_small")
    assert projection.measured_task(protocol, None) == "handle-press"
    assert projection.measured_task(protocol, "soccer") == "handle-press"
    assert projection.stand_ins(protocol, ["veorl", "dreamerv2"])["dreamerv2_scratch"] == "dreamerv2"
    plans = projection.run_plans(protocol)
    assert set(plans) == {("veorl", "handle-press"), ("dreamerv2", "handle-press"), ("veorl", "soccer"),
                          ("dreamerv2", "soccer"), ("dreamerv2_scratch", "soccer")}  # fmt: skip
    assert plans["veorl", "handle-press"]["stages"] == {"ban": 500, "world_model": 1000, "policy": 250}
    assert plans["dreamerv2", "handle-press"]["stages"] == {"world_model": 1000, "policy": 250}
    assert projection.plan_evaluations(plans["veorl", "handle-press"]) == 1
    for name in ("veorl", "dreamerv2", "dreamerv2_scratch"):
        plan = plans[name, "soccer"]
        assert plan["stages"] == {}  # the BAN frozen (init.from_run) or none, no offline updates
        assert plan["online"] == {**ONLINE, "steps": 150}
        assert plan["phases"] == 12
        assert plan["eval"]["episodes"] == 10 and plan["eval"]["max_steps"] == 150
        assert projection.plan_evaluations(plan) == 4  # at 0, 300, 600 and 900 env steps
    specs = [s for s in expand(protocol, "out") if s.command == "train"]
    assert len(specs) == 15 and sum(d is not None for d in projection.dependencies(specs)) == 6
