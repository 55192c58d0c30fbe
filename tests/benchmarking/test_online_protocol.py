"""Offline-to-online benchmark protocols: ``pretrained_on`` tasks (validation, the run list with ``init.from_run``
and the pretraining task's datasets), the harness's order (a dependent run starts only after its pretraining run
finished; a failed or gated pretraining run skips its dependents), the learning curves against online env steps,
the named protocols, and one tiny protocol on the synthetic world through real ``veorl`` processes."""

from __future__ import annotations

import csv
import json
import sys
import textwrap

import numpy as np
import pytest

from veorl_torchrl.benchmarking import Protocol, ProtocolError, datasets, expand, load_protocol, run_protocol
from veorl_torchrl.benchmarking.aggregate import write_results
from veorl_torchrl.benchmarking.online_curves import (
    collect_online,
    online_curves,
    reference_levels,
    write_online_curves,
)
from veorl_torchrl.benchmarking.protocol import quote, target_dir

ONLINE = ["online.enabled=true", "online.rounds=3", "online.max_steps=10", "schedule.policy_updates=0"]
BASE = {
    "name": "o2o",
    "algorithms": {
        "good": ["algorithm=veorl"],
        "other": ["algorithm=dreamerv2"],
        "scratch": [
            "algorithm=dreamerv2",
            "online.buffer_start=empty",
            "schedule.ban_updates=0",
            "schedule.world_model_updates=0",
        ],
    },
    "tasks": {
        "pre": {
            "env": "metaworld_handle_press",
            "target": ["episodes=3"],
            "source": ["clips=2"],
            "algorithms": ["good", "other"],
        },
        "fine": {"env": "metaworld_soccer", "pretrained_on": "pre", "train": ONLINE},
    },  # fmt: skip
    "seeds": [0, 1],
    "common": ["preset=debug"],
    "scratch": ["scratch"],
}


def _data(**changes) -> dict:
    data = json.loads(json.dumps(BASE))
    for key, value in changes.items():
        if key.startswith("tasks."):  # tasks.<name>: replace (None: remove) one task
            name = key.split(".", 1)[1]
            if value is None:
                data["tasks"].pop(name)
            else:
                data["tasks"][name] = value
        elif value is None:
            data.pop(key, None)
        else:
            data[key] = value
    return data


def _protocol(**changes) -> Protocol:
    return Protocol.from_dict(_data(**changes))


# --- validation ------------------------------------------------------------------------------------------------

FINE = {"env": "metaworld_soccer", "pretrained_on": "pre"}


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        (
            {"tasks.fine": {**FINE, "pretrained_on": "nope"}},
            r"'tasks\.fine\.pretrained_on' names 'nope', which is not a task",
        ),
        ({"tasks.fine": {**FINE, "pretrained_on": 3}}, r"'tasks\.fine\.pretrained_on' must name a task"),
        ({"tasks.fine": {**FINE, "pretrained_on": "fine"}}, r"'tasks\.fine\.pretrained_on'.*cycle \(fine -> fine\)"),
        (
            {"tasks.pre": {"env": "metaworld_handle_press", "pretrained_on": "fine", "algorithms": ["good", "other"]}},
            r"'tasks\.pre\.pretrained_on'.*cycle \(pre -> fine -> pre\)",
        ),
        (
            {"tasks.pre": {"env": "metaworld_handle_press", "algorithms": ["good"]}},
            r"'tasks\.fine\.pretrained_on': \['other'\] run on 'fine' from their run on 'pre', but do not run on 'pre'",
        ),
        ({"scratch": "scratch"}, r"'scratch' must be a list"),
        ({"scratch": ["nope"]}, r"'scratch' names \['nope'\], which are not among the protocol's algorithms"),
        ({"scratch": ["scratch", "scratch"]}, r"'scratch' lists an algorithm twice"),
        (
            {"tasks.fine": {"env": "metaworld_soccer", "algorithms": ["scratch"]}},
            r"'scratch'.*no task has 'pretrained_on'",
        ),
        ({"tasks.fine": {**FINE, "train": ["init.from_run=x"]}}, r"'tasks\.fine\.train' sets 'init\.from_run'"),
        ({"tasks.fine": {**FINE, "train": "online.enabled=true"}}, r"'tasks\.fine\.train' must be a list"),
        ({"tasks.fine": {**FINE, "train": ["seed=1"]}}, r"'tasks\.fine\.train' sets 'seed'"),
        ({"common": ["init.from_run=x"]}, r"'common' sets 'init\.from_run'"),
        ({"algorithms": {"good": ["+init.from_run=x"]}}, r"'algorithms\.good' sets 'init\.from_run'"),
        ({"tasks.fine": {**FINE, "target": ["out_dir=x"]}}, r"'tasks\.fine\.target' sets 'out_dir'"),
        ({"tasks.fine": {**FINE, "after": "pre"}}, r"'tasks\.fine' has unknown key.*after"),
    ],
)
def test_pretraining_fields_are_validated_naming_the_field(changes, message):
    with pytest.raises(ProtocolError, match=message):
        Protocol.from_dict(_data(**changes))


def test_scratch_algorithms_need_not_run_on_the_pretraining_task_and_the_protocol_round_trips(tmp_path):
    protocol = _protocol()
    assert protocol.scratch == ["scratch"] and protocol.tasks["fine"].pretrained_on == "pre"
    assert protocol.tasks["fine"].target is None and protocol.tasks["fine"].source is None  # the pretraining task's
    saved = protocol.to_dict()
    assert saved["scratch"] == ["scratch"]
    assert saved["tasks"]["fine"] == {"env": "metaworld_soccer", "train": ONLINE, "pretrained_on": "pre"}
    assert Protocol.from_dict(saved) == protocol
    path = tmp_path / "o2o.yaml"
    path.write_text(protocol.to_yaml())
    assert load_protocol(path) == protocol and load_protocol(path).to_dict() == saved
    # a protocol without the new fields saves none of them (as the files written before they existed)
    offline = _protocol(scratch=None, **{"tasks.fine": None})
    assert "scratch" not in offline.to_dict()
    assert set(offline.to_dict()["tasks"]["pre"]) == {"env", "target", "source", "algorithms"}
    # a finetuning task may build its own target data and read the pretraining task's source clips only
    own = _protocol(**{"tasks.fine": {**FINE, "target": ["episodes=5"]}})
    assert own.tasks["fine"].target == ["episodes=5"] and own.tasks["fine"].source is None
    assert Protocol.from_dict(own.to_dict()) == own


# --- the run list ----------------------------------------------------------------------------------------------


def test_expand_starts_pretrained_runs_from_the_pretraining_run_and_reads_its_datasets(tmp_path):
    # the finetuning task listed first: its pretraining task still comes first in every seed
    data = _data()
    data["tasks"] = {"fine": data["tasks"]["fine"], "pre": data["tasks"]["pre"]}
    protocol, out = Protocol.from_dict(data), tmp_path / "out"
    runs = expand(protocol, out)
    per_seed = [("pre", "good"), ("pre", "other"), ("fine", "good"), ("fine", "other"), ("fine", "scratch")]
    assert [(r.seed, r.task, r.algorithm) for r in runs] == [(s, t, a) for s in (0, 1) for t, a in per_seed]
    by_key = {(r.algorithm, r.task, r.seed): r for r in runs}
    pre_dir = out / "runs" / "good" / "pre" / "seed1"
    fine = by_key["good", "fine", 1]
    (target, source) = datasets(protocol, out)  # one build each, shared with the finetuning task
    assert (target.command, target.tasks, source.command, source.tasks) == (
        "collect", ("fine", "pre"), "make-source", ("fine", "pre")
    )  # fmt: skip
    assert target.out_dir == out / "data" / "target" / "pre" and target.overrides[0] == "episodes=3"
    assert target_dir(protocol, "fine", out) == target.out_dir
    assert fine.pretrained_run == pre_dir
    assert fine.overrides == (
        "preset=debug",
        *ONLINE,  # the task's train overrides, after common and before the algorithm's
        "algorithm=veorl",
        "env=metaworld_soccer",
        "seed=1",
        f"data.target_dir={target.out_dir}",
        f"data.source_dir={source.out_dir}",
        f"init.from_run={quote(str(pre_dir))}",
        f"run_dir={out / 'runs' / 'good' / 'fine' / 'seed1'}",
    )
    assert by_key["other", "fine", 0].pretrained_run == out / "runs" / "other" / "pre" / "seed0"
    scratch = by_key["scratch", "fine", 0]  # from scratch: no init.from_run, no dependency, the same datasets
    assert scratch.pretrained_run is None and not any(o.startswith("init.from_run=") for o in scratch.overrides)
    assert scratch.overrides[-4:-1] == ("seed=0", f"data.target_dir={target.out_dir}",
                                        f"data.source_dir={source.out_dir}")  # fmt: skip
    assert scratch.overrides.index("online.buffer_start=empty") > scratch.overrides.index(ONLINE[-1])
    for r in runs:  # the pretraining runs themselves start from nothing
        if r.task == "pre":
            assert r.pretrained_run is None and not any("init.from_run" in o for o in r.overrides)


def test_a_chain_of_pretraining_tasks_and_own_datasets(tmp_path):
    tasks = {
        "a": {"env": "metaworld_handle_press", "target": ["episodes=3"], "source": ["clips=2"]},
        "b": {"env": "metaworld_soccer", "pretrained_on": "a", "target": ["episodes=4"]},  # own target, a's source
        "c": {"env": "metaworld_soccer", "pretrained_on": "b"},  # b's target, a's source (through b)
    }
    protocol = Protocol.from_dict({"name": "chain", "algorithms": {"x": ["algorithm=veorl"]}, "tasks": tasks,
                                   "seeds": [0]})  # fmt: skip
    out = tmp_path / "out"
    a, b, c = expand(protocol, out)
    assert (a.pretrained_run, b.pretrained_run, c.pretrained_run) == (None, a.run_dir, b.run_dir)
    builds = datasets(protocol, out)
    assert [(d.command, d.out_dir.name, d.tasks) for d in builds] == [
        ("collect", "a", ("a",)), ("collect", "b", ("b", "c")), ("make-source", builds[2].out_dir.name, ("a", "b", "c"))
    ]  # fmt: skip
    assert f"data.target_dir={out / 'data' / 'target' / 'b'}" in c.overrides


# --- the harness: order and dependencies ----------------------------------------------------------------------

# Stands in for `python -m veorl_torchrl`: appends "start|end <run_dir> <time>" to $FAKE_LOG; a run with
# init.from_run exits 7 unless that folder holds a finished metrics.json (so it cannot start too early); a run
# whose folder contains $FAKE_FAIL fails, one containing $FAKE_GATE stops at the BAN gate; an online run writes an
# online record and evaluations with env steps.
FAKE_VEORL = textwrap.dedent(
    """
    import json, os, pathlib, sys, time

    command, args = sys.argv[1], sys.argv[2:]
    options = {k: v.strip("'") for k, v in (a.split("=", 1) for a in args if "=" in a)}
    log = pathlib.Path(os.environ["FAKE_LOG"])
    if command in ("collect", "make-source"):
        pathlib.Path(options["out_dir"]).mkdir(parents=True, exist_ok=True)
        sys.exit(0)
    run_dir = pathlib.Path(options["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)

    def note(event):
        with open(log, "a") as f:
            f.write(f"{event} {run_dir} {time.time()!r}\\n")

    note("start")
    source = options.get("init.from_run")
    if source is not None:
        try:
            status = json.loads((pathlib.Path(source) / "metrics.json").read_text())["status"]
        except (OSError, ValueError, KeyError):
            status = None
        if status != "finished":
            print("the pretraining run has not finished:", source)
            sys.exit(7)
    time.sleep(float(os.environ.get("FAKE_SLEEP", "0")))
    fail, gate = os.environ.get("FAKE_FAIL"), os.environ.get("FAKE_GATE")
    if fail and fail in str(run_dir):
        note("end")
        sys.exit(2)
    if gate and gate in str(run_dir):
        metrics = {"status": "gated", "reason": "ban_gate: collapsed", "gate": {"verdict": "collapsed"}}
        (run_dir / "metrics.json").write_text(json.dumps(metrics))
        note("end")
        sys.exit(0)
    seed = int(options["seed"])
    metrics = {
        "status": "finished", "env": options["env"], "seed": seed,
        "final_eval": {"episodes": 2, "return_mean": 1.0, "return_std": 0.0, "success_rate": 0.5},
        "final_eval_episodes": {"returns": [1.0, 1.0], "successes": [True, False], "lengths": [10, 10]},
        "evaluations": [{"policy_updates": 0, "success_rate": 0.0, "return_mean": 0.0}],
        "notes": [f"loaded 3 tensors of world_model from {source}/checkpoint.pt"] if source else [],
    }
    if options.get("online.enabled") == "true":
        rounds, steps = int(options["online.rounds"]), int(options["online.max_steps"])
        metrics["online"] = {"episodes": rounds, "env_steps": rounds * steps, "returns": [1.0] * rounds,
                             "lengths": [steps] * rounds, "successes": [False] * rounds}
        metrics["evaluations"] = [{"policy_updates": k, "env_steps": k * steps, "success_rate": k / rounds,
                                   "return_mean": float(k + seed)} for k in range(rounds + 1)]
    (run_dir / "metrics.json").write_text(json.dumps(metrics))
    note("end")
    """
)


@pytest.fixture
def fake(tmp_path, monkeypatch):
    script = tmp_path / "fake_veorl.py"
    script.write_text(FAKE_VEORL)
    log = tmp_path / "events.log"
    monkeypatch.setenv("FAKE_LOG", str(log))
    return [sys.executable, str(script)], log


def _events(log) -> list[tuple[str, str, float]]:
    lines = [line.split() for line in log.read_text().splitlines()] if log.exists() else []
    return [(event, run_dir, float(t)) for event, run_dir, t in lines]


@pytest.mark.parametrize("workers", [1, 2])
def test_a_dependent_run_starts_only_after_its_pretraining_run_finished(tmp_path, fake, monkeypatch, workers):
    launcher, log = fake
    monkeypatch.setenv("FAKE_SLEEP", "0.2")
    protocol, out = _protocol(), tmp_path / "out"
    records = run_protocol(protocol, out, workers=workers, threads_per_run=1, progress=False, launcher=launcher)
    assert [r["status"] for r in records] == ["finished"] * 10, [r["reason"] for r in records]
    events = _events(log)
    started = {d: t for e, d, t in events if e == "start"}
    ended = {d: t for e, d, t in events if e == "end"}
    specs = expand(protocol, out)
    for spec in specs:
        if spec.pretrained_run is not None:
            assert started[str(spec.run_dir)] >= ended[str(spec.pretrained_run)]
    if workers == 1:  # one at a time: exactly the expand order (every pretraining run comes first)
        assert [d for e, d, _ in events if e == "start"] == [str(s.run_dir) for s in specs]
    else:  # two at a time, and the finetuning runs of seed 0 do not wait for the pretraining runs of seed 1
        overlaps = [a for a in specs for b in specs if a != b and started[str(a.run_dir)] < ended[str(b.run_dir)]
                    and started[str(b.run_dir)] < ended[str(a.run_dir)]]  # fmt: skip
        assert overlaps
    again = run_protocol(protocol, out, workers=workers, threads_per_run=1, progress=False, launcher=launcher)
    assert all(r["skipped"] and r["status"] == "finished" for r in again)


def test_a_failed_or_gated_pretraining_run_skips_its_dependents_with_the_reason(tmp_path, fake, monkeypatch, capsys):
    launcher, log = fake
    protocol, out = _protocol(), tmp_path / "out"
    monkeypatch.setenv("FAKE_FAIL", "good/pre/seed1")
    monkeypatch.setenv("FAKE_GATE", "other/pre/seed0")
    records = run_protocol(protocol, out, workers=2, threads_per_run=1, progress=False, launcher=launcher)
    status = {(r["algorithm"], r["task"], r["seed"]): r for r in records}
    assert status["good", "pre", 1]["status"] == "failed" and status["other", "pre", 0]["status"] == "gated"
    failed_dependent, gated_dependent = status["good", "fine", 1], status["other", "fine", 0]
    for record, why in ((failed_dependent, "failed (exit code 2"), (gated_dependent, "was stopped at the BAN gate")):
        assert record["status"] == "skipped" and record["skipped"] and record["returncode"] is None
        pretraining = record["run_dir"].replace("/fine/", "/pre/")
        assert record["reason"].startswith(f"not run: its pretraining run {pretraining} {why}")
    started = {d for e, d, _ in _events(log) if e == "start"}
    assert failed_dependent["run_dir"] not in started and gated_dependent["run_dir"] not in started  # never launched
    # the other runs are not held up: the scratch runs and the other seeds' dependents finished
    assert status["scratch", "fine", 1]["status"] == "finished" and status["good", "fine", 0]["status"] == "finished"
    assert sum(r["status"] == "finished" for r in records) == 6
    printed = capsys.readouterr().out
    assert "2 not run (their pretraining run did not finish)" in printed
    assert (
        f"skipped: good/fine/seed1: not run: its pretraining run {out / 'runs' / 'good' / 'pre' / 'seed1'}" in printed
    )

    # fixed: the failed pretraining run and its dependent run now; the gated one stays gated (done), so its
    # dependent is skipped again
    monkeypatch.delenv("FAKE_FAIL")
    again = run_protocol(protocol, out, workers=1, threads_per_run=1, progress=False, launcher=launcher)
    status = {(r["algorithm"], r["task"], r["seed"]): r for r in again}
    assert (status["good", "pre", 1]["status"], status["good", "fine", 1]["status"]) == ("finished", "finished")
    assert status["other", "fine", 0]["status"] == "skipped"
    # the dry run marks the runs that wait for a pretraining run
    (out / "runs" / "good" / "pre" / "seed0" / "metrics.json").unlink()
    (out / "runs" / "good" / "fine" / "seed0" / "metrics.json").unlink()
    capsys.readouterr()
    run_protocol(protocol, out, dry_run=True, threads_per_run=1, launcher=launcher)
    printed = capsys.readouterr().out.splitlines()
    wait_line = printed.index(f"# after {out / 'runs' / 'good' / 'pre' / 'seed0'} has finished (init.from_run):")
    assert "run_dir=" + str(out / "runs" / "good" / "fine" / "seed0") in printed[wait_line + 1]


# --- learning curves against online env steps -----------------------------------------------------------------


def _online_run(out, algorithm, seed, evaluations, *, task="soccer", status="finished", online=True, loaded=True):
    run_dir = out / "runs" / algorithm / task / f"seed{seed}"
    run_dir.mkdir(parents=True)
    metrics = {
        "status": status, "env": "metaworld/soccer", "seed": seed,
        "final_eval": {"episodes": 2, "return_mean": 1.0, "return_std": 0.0, "success_rate": 0.5},
        "final_eval_episodes": {"returns": [1.0, 1.0], "successes": [True, False], "lengths": [150, 150]},
        "evaluations": evaluations, "notes": ["loaded 9 tensors of world_model from x/checkpoint.pt"] if loaded else [],
    }  # fmt: skip
    if online:
        metrics["online"] = {"episodes": 2, "env_steps": 300, "returns": [2.0, 4.0], "lengths": [150, 150],
                             "successes": [False, True]}  # fmt: skip
    (run_dir / "metrics.json").write_text(json.dumps(metrics))


def _e(steps, success, ret, updates=0):
    out = {"policy_updates": updates, "success_rate": success, "return_mean": ret, "return_std": 0.0}
    return out if steps is None else {**out, "env_steps": steps}


def _hand_ci(values, n_boot):
    rng = np.random.default_rng(0)
    means = np.asarray(values)[rng.integers(0, len(values), size=(n_boot, len(values)))].mean(axis=1)
    return tuple(np.percentile(means, [2.5, 97.5]))


def test_online_curves_match_a_hand_computation(tmp_path):
    out = tmp_path / "out"
    _online_run(out, "a", 0, [_e(None, 0.9, 99.0), _e(0, 0.0, 1.0), _e(0, 0.1, 2.0, 1),  # the last at 0 counts
                              _e(150, 0.2, 10.0, 2), _e(300, 0.4, 20.0, 3)])  # fmt: skip
    _online_run(out, "a", 1, [_e(0, 0.0, 3.0), _e(150, 0.5, 30.0), _e(225, 1.0, 99.0), _e(300, 0.6, 40.0)])
    _online_run(out, "a", 2, [_e(0, 0.2, 1.0), _e(150, 0.2, 20.0), _e(300, 1.0, 60.0)])
    _online_run(out, "b", 0, [_e(0, None, 5.0), _e(300, None, 7.0)], loaded=False)  # no success information
    _online_run(out, "a", 3, [_e(0, 0.0, 0.0)], status="stopped")  # not finished: left out
    _online_run(out, "a", 0, [_e(None, 0.5, 1.0)], task="handle-press", online=False)  # offline: left out
    rows = collect_online(out)
    assert [(r["algorithm"], r["task"], r["seed"]) for r in rows] == [("a", "soccer", s) for s in (0, 1, 2)] + [
        ("b", "soccer", 0)
    ]
    assert list(rows[0]["points"]) == [0, 150, 300] and rows[0]["points"][0]["return_mean"] == 2.0
    table = online_curves(rows, n_boot=1000, seed=0)
    a = [r for r in table if r["algorithm"] == "a"]
    assert [r["env_steps"] for r in a] == [0, 150, 300]  # 225: only seed 1 evaluated there
    expected = {  # env steps: (successes over seeds 0, 1, 2), (returns)
        0: ((0.1, 0.0, 0.2), (2.0, 3.0, 1.0)),
        150: ((0.2, 0.5, 0.2), (10.0, 30.0, 20.0)),
        300: ((0.4, 0.6, 1.0), (20.0, 40.0, 60.0)),
    }
    for row in a:
        successes, returns = expected[row["env_steps"]]
        assert row["n_seeds"] == 3 and row["seeds"] == [0, 1, 2]
        assert row["success_mean"] == pytest.approx(np.mean(successes))
        assert row["success_std"] == pytest.approx(np.std(successes, ddof=1))
        assert row["return_mean"] == pytest.approx(np.mean(returns))
        assert row["return_std"] == pytest.approx(np.std(returns, ddof=1))
        assert (row["success_ci_low"], row["success_ci_high"]) == pytest.approx(_hand_ci(successes, 1000))
        assert (row["return_ci_low"], row["return_ci_high"]) == pytest.approx(_hand_ci(returns, 1000))
    assert a[1]["return_mean"] == pytest.approx(20.0) and a[1]["return_std"] == pytest.approx(10.0)
    b0, b300 = (r for r in table if r["algorithm"] == "b")
    assert (b0["env_steps"], b0["success_mean"], b0["success_ci_low"]) == (0, None, None)
    assert (b300["return_mean"], b300["return_ci_low"], b300["return_ci_high"], b300["return_std"]) == (
        7.0,
        7.0,
        7.0,
        0.0,
    )

    paths = write_results(out, tmp_path / "results", n_boot=1000)
    assert {"online_curves.csv", "online_curves.md", "online_curves.png"} <= set(paths)
    assert {"results.csv", "results.md", "learning_curves.png"} <= set(paths)  # the final evaluations as before
    with open(paths["online_curves.csv"]) as f:
        written = list(csv.DictReader(f))
    assert [(r["algorithm"], r["env_steps"], r["n_seeds"]) for r in written] == [
        ("a", "0", "3"), ("a", "150", "3"), ("a", "300", "3"), ("b", "0", "1"), ("b", "300", "1")
    ]  # fmt: skip
    assert float(written[2]["success_mean"]) == pytest.approx(2 / 3) and written[3]["success_mean"] == ""
    markdown = paths["online_curves.md"].read_text()
    assert "| a | soccer | 150 | 3 | 0.300 ± 0.173 |" in markdown
    assert "| a | soccer | 3 | pretrained | 2 | 300 | 3.0 | 0.500 |" in markdown
    assert "| b | soccer | 1 | from scratch | 2 | 300 | 3.0 | 0.500 |" in markdown
    assert "online_curves.md" in paths["results.md"].read_text()
    assert paths["online_curves.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert write_online_curves(tmp_path / "nothing") == {}  # no online runs: no files


def test_reference_policies_are_levels_on_the_finetuning_tasks(tmp_path):
    out = tmp_path / "out"
    _online_run(out, "a", 0, [_e(0, 0.0, 1.0), _e(300, 0.2, 5.0)])
    _online_run(out, "a", 1, [_e(0, 0.0, 3.0), _e(300, 0.4, 7.0)])
    for seed, ret in ((0, 2.0), (1, 4.0)):  # zero_action on soccer, 2 seeds; and on the pretraining task
        for task in ("soccer", "handle-press"):
            run_dir = out / "runs" / "zero_action" / task / f"seed{seed}"
            run_dir.mkdir(parents=True)
            final = {"episodes": 10, "return_mean": ret, "return_std": 0.0, "success_rate": 0.0}
            record = {"status": "finished", "reference": "zero", "seed": seed, "final_eval": final}
            (run_dir / "metrics.json").write_text(json.dumps({**record, "evaluations": [final]}))
    levels = reference_levels(out, ["soccer"], n_boot=1000)
    assert [(r["algorithm"], r["task"], r["n_seeds"], r["start"]) for r in levels] == [
        ("zero_action", "soccer", 2, "reference")
    ]
    assert levels[0]["return_mean"] == pytest.approx(3.0) and levels[0]["return_std"] == pytest.approx(2**0.5)
    assert (levels[0]["return_ci_low"], levels[0]["return_ci_high"]) == pytest.approx(_hand_ci([2.0, 4.0], 1000))
    paths = write_online_curves(out, n_boot=1000)
    markdown = paths["online_curves.md"].read_text()
    assert "| zero_action | soccer | 2 | 0.000 ± 0.000 | [0.000, 0.000] | 3.0 ± 1.4 |" in markdown
    assert "handle-press" not in markdown  # the pretraining task has no curve, so no level
    with open(paths["online_curves.csv"]) as f:
        assert [r["start"] for r in csv.DictReader(f)] == ["pretrained", "pretrained", "reference"]
    assert paths["online_curves.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --- the named protocols --------------------------------------------------------------------------------------


def _compose(spec):
    from hydra import compose

    from veorl_torchrl.config import to_train_config

    return to_train_config(compose("train", overrides=list(spec.overrides)))


def test_named_online_protocols_load_and_their_runs_compose(tmp_path):
    from hydra import initialize_config_dir

    from veorl_torchrl.config import config_dir, register_configs

    small, tuning, paper = (
        load_protocol("online_small"),
        load_protocol("online_small_tuning_round2"),  # the tuning round whose settings online_small took
        load_protocol("online_paper"),
    )
    assert small.seeds == [0, 1, 2] and tuning.seeds == [100]
    assert (tuning.algorithms, tuning.tasks, tuning.common, tuning.data_root, tuning.scratch) == (
        small.algorithms, small.tasks, small.common, small.data_root, small.scratch
    )  # fmt: skip
    assert set(small.algorithms) == {"veorl", "dreamerv2", "dreamerv2_scratch"} and small.scratch == [
        "dreamerv2_scratch"
    ]
    assert small.tasks["soccer"].pretrained_on == "handle-press" and small.tasks["soccer"].env == "metaworld_soccer"
    runs = expand(small, tmp_path)
    assert len([r for r in runs if r.command == "train"]) == 3 * 5
    references = [(r.algorithm, r.task) for r in runs if r.command == "reference" and r.seed == 0]
    assert sorted(references) == [(p, t) for p in ("random_action", "zero_action") for t in ("handle-press", "soccer")]
    register_configs()
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        configs = {(r.algorithm, r.task): _compose(r) for r in runs if r.seed == 0 and r.command == "train"}
        for algorithm in ("veorl", "dreamerv2"):
            pre, fine = configs[algorithm, "handle-press"], configs[algorithm, "soccer"]
            assert not pre.online.enabled and pre.env.image_size == 32 and pre.schedule.world_model_updates > 0
            assert fine.online.enabled and fine.init.from_run == str(
                tmp_path / "runs" / algorithm / "handle-press" / "seed0"
            )
            assert fine.online.max_steps == fine.eval.max_steps == 150 and fine.online.eval_interval_steps > 0
            assert fine.schedule.world_model_updates == fine.schedule.policy_updates == 0
            assert fine.online.buffer_start == "empty" and fine.model == pre.model  # the sizes it loads
        scratch = configs["dreamerv2_scratch", "soccer"]
        assert scratch.init.from_run is None and scratch.online.buffer_start == "empty"
        pretrained = configs["dreamerv2", "soccer"].online
        assert scratch.algorithm.name == "dreamerv2" and scratch.online == pretrained  # the same online phase
        schedule = scratch.schedule
        assert (schedule.ban_updates, schedule.world_model_updates, schedule.policy_updates) == (0, 0, 0)
        # the paper sizes: 40k / 40k / 50k offline on the six tasks, each pretrained agent finetuned on soccer
        offline = [t for t, task in paper.tasks.items() if task.pretrained_on is None]
        assert len(offline) == 6 and all(
            paper.tasks[t].env == "metaworld_soccer" for t in paper.tasks if t not in offline
        )
        assert len(paper.seeds) == 3 and "preset=paper" in paper.common
        first = {(r.algorithm, r.task): r for r in expand(paper, tmp_path) if r.seed == 0}
        pre = _compose(first["veorl", offline[0]])
        assert (pre.schedule.ban_updates, pre.schedule.world_model_updates, pre.schedule.policy_updates) == (
            40_000, 40_000, 50_000
        )  # fmt: skip
        fine = next(s for (a, t), s in first.items() if a == "veorl" and paper.tasks[t].pretrained_on == offline[0])
        assert _compose(fine).online.enabled and _compose(fine).init.from_run == str(first["veorl", offline[0]].run_dir)


# --- end to end: real veorl processes on the synthetic world --------------------------------------------------


def test_tiny_online_protocol_end_to_end(tmp_path):
    """Pretrain VeoRL offline on synthetic/reach, finetune it online on synthetic/reach-sparse, and DreamerV2 from
    scratch there, through real `veorl collect / make-source / train` processes, then aggregate the curves."""
    online = ["online.enabled=true", "online.rounds=2", "online.model_updates=2", "online.policy_updates=2",
              "online.max_steps=20", "online.eval_interval_steps=20",
              "schedule.world_model_updates=0", "schedule.policy_updates=0"]  # fmt: skip
    protocol = Protocol.from_dict(
        {
            "name": "tiny_online",
            "algorithms": {
                "veorl": ["algorithm=veorl"],
                "dreamerv2_scratch": ["algorithm=dreamerv2", "online.buffer_start=empty", "schedule.ban_updates=0"],
            },
            "tasks": {
                "reach": {
                    "env": "synthetic_reach",
                    "algorithms": ["veorl"],
                    "target": ["env=synthetic/reach", "recipe=random", "episodes=3", "image_size=32"],
                    "source": ["benchmark=synthetic", "clips=3", "image_size=32"],
                },
                "sparse": {"env": "synthetic_reach_sparse", "pretrained_on": "reach", "train": online},
            },
            "scratch": ["dreamerv2_scratch"],
            "seeds": [0],
            "common": [
                "preset=debug",
                "env.image_size=32",
                "eval.max_steps=20",
                "eval.record=0",
                "eval.imagined_video=false",
            ],
        }  # fmt: skip
    )
    records = run_protocol(protocol, tmp_path, workers=2, threads_per_run=1, progress=False)
    assert [(r["algorithm"], r["task"], r["status"]) for r in records] == [
        ("veorl", "reach", "finished"), ("veorl", "sparse", "finished"), ("dreamerv2_scratch", "sparse", "finished")
    ], [r["log"] for r in records]  # fmt: skip
    pretrained = tmp_path / "runs" / "veorl" / "reach" / "seed0"
    finetuned = json.loads((tmp_path / "runs" / "veorl" / "sparse" / "seed0" / "metrics.json").read_text())
    scratch = json.loads((tmp_path / "runs" / "dreamerv2_scratch" / "sparse" / "seed0" / "metrics.json").read_text())
    assert any(n.startswith("loaded ") and str(pretrained) in n for n in finetuned["notes"])
    assert not any(n.startswith("loaded ") for n in scratch["notes"])
    for metrics in (finetuned, scratch):
        assert metrics["env"] == "synthetic/reach-sparse" and metrics["online"]["env_steps"] == 40
        assert [e["env_steps"] for e in metrics["evaluations"] if "env_steps" in e] == [0, 20, 40]
    assert finetuned["stage_updates"]["ban"] == 0 and finetuned["stage_updates"]["world_model"] == 4
    files = write_results(tmp_path, tmp_path / "results", n_boot=100)
    with open(files["online_curves.csv"]) as f:
        curve = [(r["algorithm"], r["task"], int(r["env_steps"])) for r in csv.DictReader(f)]
    assert curve == [(a, "sparse", s) for a in ("veorl", "dreamerv2_scratch") for s in (0, 20, 40)]
    with open(files["results.csv"]) as f:  # the final evaluations: the pretraining run and both online runs
        assert [(r["algorithm"], r["task"]) for r in csv.DictReader(f)] == [
            ("veorl", "reach"), ("veorl", "sparse"), ("dreamerv2_scratch", "sparse")
        ]  # fmt: skip


def test_a_bad_override_is_refused_before_any_dataset_is_built(tmp_path):
    data = _data()
    data["algorithms"]["good"] = ["algorithm=nosuch"]
    protocol = Protocol.from_dict(data)
    with pytest.raises(ProtocolError, match=r"run good/pre/seed0: .*algorithm"):
        run_protocol(protocol, tmp_path / "out", launcher=["false"], progress=False)
    assert not (tmp_path / "out").exists()
    data = _data()
    data["common"] = ["preset=debug", "data.batch_size=abc"]
    with pytest.raises(ProtocolError, match=r"data\.batch_size='abc': expected an int"):
        run_protocol(Protocol.from_dict(data), tmp_path / "out", dry_run=True, progress=False)


def test_a_dataset_of_another_env_gives_no_behaviour_policy_line(tmp_path):
    from veorl_torchrl.benchmarking.aggregate import target_dataset_statistics

    data = tmp_path / "data"
    data.mkdir()
    stats = {"episodes": 5, "success_rate": 0.4, "return_mean": 1.0, "return_std": 0.5}
    (data / "metadata.json").write_text(json.dumps({"config": {"env": "metaworld/handle-press"}, "statistics": stats}))
    for env, expected in (("metaworld/handle-press", stats), ("metaworld/soccer", {})):
        run = tmp_path / env.replace("/", "_")
        run.mkdir()
        (run / "config.yaml").write_text(f"env:\n  name: {env}\ndata:\n  target_dir: {data}\n")
        assert target_dataset_statistics(run) == expected
