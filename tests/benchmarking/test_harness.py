"""Tests of the multi-seed benchmark: protocols, the run list, aggregation over seeds, the result files and the
resumable harness (with a fake ``veorl`` command line that writes a ``metrics.json`` in milliseconds)."""

from __future__ import annotations

import csv
import json
import sys
import textwrap

import numpy as np
import pytest
import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser

from veorl_torchrl.benchmarking import (
    Protocol,
    ProtocolError,
    ProtocolMismatch,
    aggregate,
    bootstrap_ci,
    collect_results,
    datasets,
    expand,
    load_protocol,
    run_protocol,
    write_results,
)
from veorl_torchrl.benchmarking.aggregate import permutation_test, permutation_tests, saved_results
from veorl_torchrl.benchmarking.harness import main, train_command
from veorl_torchrl.benchmarking.protocol import quote, reference_runs

BASE = {
    "name": "tiny",
    "algorithms": {"good": ["algorithm=veorl"], "bad": ["algorithm=veorl", "model=debug"]},
    "tasks": {"drawer": {"env": "metaworld_drawer_open", "target": ["episodes=3"], "source": ["clips=2"]}},
    "seeds": [0, 1],
    "common": ["preset=debug"],
}

# Stands in for `python -m veorl_torchrl`: dataset builds append to <out_dir>/calls; a train run counts its calls
# in <run_dir>/calls and writes a finished metrics.json, except model=debug with seed=1, which fails; a dataset
# build whose arguments contain $FAKE_FAIL fails.
FAKE_VEORL = textwrap.dedent(
    """
    import json, os, pathlib, sys

    command, args = sys.argv[1], sys.argv[2:]
    options = dict(a.split("=", 1) for a in args if "=" in a)
    options = {k: v.strip("'") for k, v in options.items()}
    print("fake", command, " ".join(args))
    if command in ("collect", "make-source"):
        out = pathlib.Path(options["out_dir"])
        out.mkdir(parents=True, exist_ok=True)
        with open(out / "calls", "a") as f:
            f.write(command + "\\n")
        fail = os.environ.get("FAKE_FAIL")
        sys.exit(3 if fail and fail in " ".join(args) else 0)
    run_dir = pathlib.Path(options["run_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    with open(run_dir / "calls", "a") as f:
        f.write(options["threads"] + "\\n")
    seed = int(options["seed"])
    if options.get("model") == "debug" and seed == 1:
        print("boom", file=sys.stderr)
        sys.exit(2)
    returns = [float(seed), float(seed) + 1.0]
    metrics = {
        "status": "finished", "env": options["env"], "seed": seed,
        "final_eval": {"episodes": 2, "return_mean": seed + 0.5, "return_std": 0.5, "success_rate": 0.5},
        "final_eval_episodes": {"returns": returns, "successes": [True, False], "lengths": [10, 20]},
        "evaluations": [
            {"policy_updates": 0, "success_rate": 0.0, "return_mean": 0.0, "return_std": 0.0},
            {"policy_updates": 4, "success_rate": 0.5, "return_mean": seed + 0.5, "return_std": 0.5},
        ],
    }
    (run_dir / "metrics.json").write_text(json.dumps(metrics))
    """
)


def _protocol(**changes) -> Protocol:
    return Protocol.from_dict({**json.loads(json.dumps(BASE)), **changes})


@pytest.fixture
def launcher(tmp_path):
    script = tmp_path / "fake_veorl.py"
    script.write_text(FAKE_VEORL)
    return [sys.executable, str(script)]


def _calls(path) -> list[str]:
    return path.read_text().split() if path.exists() else []


# --- protocols -------------------------------------------------------------------------------------------------


def test_named_protocols_load():
    small = load_protocol("cpu_small")
    assert small.name == "cpu_small" and small.seeds == [0, 1, 2] and "preset=cpu_bench" in small.common
    assert small.algorithms == {"veorl": ["algorithm=veorl"], "dreamerv2": ["algorithm=dreamerv2"]}
    task = small.tasks["handle-press"]
    assert task.env == "metaworld_handle_press"
    assert task.target[:2] == ["env=metaworld/handle-press", "recipe=medium"]
    assert task.source[0] == "benchmark=metaworld"
    tuning = load_protocol("cpu_small_tuning")  # the same runs and data on other seeds: sizes are chosen there
    assert set(tuning.seeds).isdisjoint(small.seeds)
    assert (tuning.algorithms, tuning.tasks, tuning.common, tuning.data_root) == (
        small.algorithms, small.tasks, small.common, small.data_root
    )  # fmt: skip
    paper = load_protocol("paper")
    names = ["button-press", "drawer-open", "handle-pull", "handle-press", "plate-slide", "coffee-push"]
    assert list(paper.tasks) == names and len(paper.seeds) == 3 and paper.common == ["preset=paper"]
    for name, task in paper.tasks.items():
        assert task.env == "metaworld_" + name.replace("-", "_")
        assert f"env=metaworld/{name}" in task.target and "episodes=200" in task.target
        assert "clips=500" in task.source
    assert len({d.out_dir for d in datasets(paper, "out") if d.command == "make-source"}) == 1  # one shared set


def test_mw_medium_protocol_loads_and_its_runs_compose_at_the_issued_sizes(tmp_path):
    """mw_medium: 64 px Meta-World, 5 seeds, >= 10k world-model and >= 5k policy updates, >= 20 evaluation episodes;
    its tuning protocol has the same runs and data on a seed of its own. Every run's overrides compose and
    validate as `veorl train` would get them."""
    from hydra import compose, initialize_config_dir

    from veorl_torchrl.config import config_dir, register_configs, to_train_config

    medium, tuning = load_protocol("mw_medium"), load_protocol("mw_medium_tuning")
    assert medium.name == "mw_medium" and medium.seeds == [0, 1, 2, 3, 4] and tuning.seeds == [100]
    assert medium.algorithms == {"veorl": ["algorithm=veorl"], "dreamerv2": ["algorithm=dreamerv2"]}
    assert (tuning.algorithms, tuning.tasks, tuning.common, tuning.data_root) == (
        medium.algorithms, medium.tasks, medium.common, medium.data_root
    )  # fmt: skip
    for task in medium.tasks.values():
        assert "recipe=medium" in task.target and "episodes=200" in task.target and "image_size=64" in task.target
        assert "image_size=64" in task.source
    runs = expand(medium, tmp_path)
    assert len(runs) == 5 * len(medium.tasks) * 2
    register_configs()
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        for spec in runs[:2]:  # seed 0: VeoRL and DreamerV2 (the other seeds differ in seed and run_dir only)
            cfg = to_train_config(compose("train", overrides=list(spec.overrides)))
            assert cfg.env.image_size == 64 and cfg.env.name == "metaworld/handle-press"
            assert cfg.schedule.world_model_updates >= 10_000 and cfg.schedule.policy_updates >= 5_000
            assert cfg.schedule.ban_updates > 0
            assert cfg.eval.episodes >= 20 and cfg.eval.interval > 0 and cfg.checkpoint.interval > 0
            assert cfg.algorithm.name == spec.algorithm and cfg.seed == spec.seed


def test_protocol_from_a_path_round_trips(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text(_protocol().to_yaml())
    assert load_protocol(path) == _protocol()
    assert load_protocol(str(path)).to_dict() == _protocol().to_dict()


def test_unknown_protocol_name_lists_the_known_ones():
    with pytest.raises(FileNotFoundError, match="cpu_small"):
        load_protocol("no_such_protocol")


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"seeds": None}, "missing field.*seeds"),
        ({"seeds": [0, "1"]}, "'seeds'"),
        ({"seeds": [0, 0]}, "'seeds' lists a seed twice"),
        ({"seeds": []}, "'seeds'"),
        ({"colour": "red"}, "unknown field.*colour"),
        ({"name": "a/b"}, "'name'"),
        ({"algorithms": {}}, "'algorithms'"),
        ({"algorithms": {"x": "algorithm=veorl"}}, "'algorithms.x'"),
        ({"algorithms": {"x": ["algorithm"]}}, "'algorithms.x'.*not an override"),
        ({"algorithms": {"x/y": []}}, "'algorithms' has the key"),
        ({"common": ["seed=3"]}, "'common' sets 'seed'"),
        ({"common": ["+run_dir=x"]}, "'common' sets 'run_dir'"),
        ({"tasks": {"t": {"target": []}}}, "'tasks.t.env'"),
        ({"tasks": {"t": {"env": "no_such_env"}}}, "'tasks.t.env'.*no env option 'no_such_env'"),
        ({"tasks": {"t": {"env": "metaworld_drawer_open", "target": ["out_dir=x"]}}}, "'tasks.t.target' sets"),
        ({"tasks": {"t": {"env": "metaworld_drawer_open", "other": 1}}}, "'tasks.t' has unknown key.*other"),
        ({"tasks": {"t": {"env": "metaworld_drawer_open", "algorithms": ["nope"]}}}, "'tasks.t.algorithms' names"),
        (
            {"tasks": {"t": {"env": "metaworld_drawer_open", "algorithms": []}}},
            "'tasks.t.algorithms' must be a non-empty",
        ),
        ({"data_root": 3}, "'data_root'"),
        ({"eval_seeds_note": ["x"]}, "'eval_seeds_note'"),
        ({"references": "zero"}, "'references' must be a list"),
        ({"references": ["zero", "expert"]}, "'references' names unknown reference policies \\['expert'\\].*zero"),
        ({"references": ["zero", "zero"]}, "'references' lists a policy twice"),
        ({"references": ["zero"], "algorithms": {"zero_action": ["algorithm=veorl"]}}, "rename those algorithms"),
    ],
)
def test_protocol_validation_names_the_field(changes, message):
    data = {**json.loads(json.dumps(BASE)), **changes}
    data = {k: v for k, v in data.items() if v is not None}
    with pytest.raises(ProtocolError, match=message):
        Protocol.from_dict(data)


def test_bad_yaml_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("name: [unclosed\n")
    with pytest.raises(ProtocolError, match="not valid yaml"):
        load_protocol(path)
    path.write_text("- a list\n")
    with pytest.raises(ProtocolError, match="expected a mapping"):
        load_protocol(path)


# --- the run list ----------------------------------------------------------------------------------------------


def test_expand_gives_every_run_with_its_overrides(tmp_path):
    tasks = {
        "t1": {"env": "metaworld_drawer_open", "target": ["episodes=3"], "source": ["benchmark=metaworld", "clips=2"]},
        "t2": {"env": "metaworld_button_press", "target": ["episodes=4"], "source": ["benchmark=metaworld", "clips=2"]},
    }
    protocol = _protocol(tasks=tasks, seeds=[3, 5], data_root=str(tmp_path / "data"))
    out = tmp_path / "out"
    runs = expand(protocol, out)
    assert [(r.seed, r.task, r.algorithm) for r in runs] == [
        (s, t, a) for s in (3, 5) for t in ("t1", "t2") for a in ("good", "bad")
    ]
    run = runs[-1]  # seed 5, t2, bad
    assert run.run_dir == out / "runs" / "bad" / "t2" / "seed5"
    (build_1, build_2, source) = datasets(protocol, out)
    assert (build_1.command, build_2.command, source.command) == ("collect", "collect", "make-source")
    assert build_2.out_dir == tmp_path / "data" / "target" / "t2"
    assert build_2.overrides == ("episodes=4", f"out_dir={tmp_path / 'data' / 'target' / 't2'}")
    assert source.tasks == ("t1", "t2") and source.out_dir.parent == tmp_path / "data" / "source"
    assert source.out_dir.name.startswith("metaworld-")
    assert run.overrides == (
        "preset=debug",
        "algorithm=veorl",
        "model=debug",
        "env=metaworld_button_press",
        "seed=5",
        f"data.target_dir={build_2.out_dir}",
        f"data.source_dir={source.out_dir}",
        f"run_dir={out / 'runs' / 'bad' / 't2' / 'seed5'}",
    )
    # without a data_root the datasets live in the output folder
    assert datasets(_protocol(), out)[0].out_dir == out / "data" / "target" / "drawer"


def test_a_task_may_run_a_subset_of_the_algorithms(tmp_path):
    tasks = {
        "t1": {"env": "metaworld_drawer_open", "target": ["episodes=3"], "source": ["benchmark=metaworld"]},
        "control": {"env": "metaworld_drawer_open", "target": ["episodes=3"], "source": ["benchmark=metaworld",
                    "scenes=control"], "algorithms": ["bad"]},
    }  # fmt: skip
    protocol = _protocol(tasks=tasks, seeds=[0, 1])
    runs = expand(protocol, tmp_path)
    assert [(r.seed, r.task, r.algorithm) for r in runs] == [
        (s, t, a) for s in (0, 1) for t, a in (("t1", "good"), ("t1", "bad"), ("control", "bad"))
    ]
    assert Protocol.from_dict(protocol.to_dict()) == protocol
    assert "algorithms" not in protocol.to_dict()["tasks"]["t1"]


def test_references_are_runs_of_veorl_reference_on_every_task_and_seed(tmp_path):
    tasks = {
        "t1": {"env": "metaworld_drawer_open", "target": ["episodes=3"], "source": ["benchmark=metaworld"]},
        "t2": {"env": "metaworld_button_press", "target": ["episodes=3"], "source": ["benchmark=metaworld"],
               "algorithms": ["bad"]},
    }  # fmt: skip
    protocol = _protocol(tasks=tasks, references=["zero", "random"])
    runs = expand(protocol, tmp_path)
    per_seed = [("t1", "good"), ("t1", "bad"), ("t1", "zero_action"), ("t1", "random_action"), ("t2", "bad"),
                ("t2", "zero_action"), ("t2", "random_action")]  # fmt: skip
    assert [(r.seed, r.task, r.algorithm) for r in runs] == [(s, t, a) for s in (0, 1) for t, a in per_seed]
    zero = runs[-2]
    assert zero.command == "reference" and zero.run_dir == tmp_path / "runs" / "zero_action" / "t2" / "seed1"
    # the common overrides (preset, eval.*, env.image_size: the evaluation's), no algorithm's, no dataset
    assert zero.overrides == ("preset=debug", "env=metaworld_button_press", "seed=1", f"run_dir={zero.run_dir}",
                              "policy=zero")  # fmt: skip
    assert train_command(zero, 2, ["veorl"]) == ["veorl", "reference", *zero.overrides, "threads=2",
                                                 "logger.progress=false"]  # fmt: skip
    assert all(r.command == "train" for r in runs if not r.algorithm.endswith("_action"))
    assert reference_runs(protocol, tmp_path) == [r for r in runs if r.command == "reference"]
    assert [r.algorithm for r in reference_runs(_protocol(), tmp_path, ["random"])] == ["random_action"] * 2
    # saved and read back; a protocol without references saves no such field (as the files written before it)
    assert Protocol.from_dict(protocol.to_dict()) == protocol and protocol.to_dict()["references"] == ["zero", "random"]
    assert "references" not in _protocol().to_dict() and _protocol().references == []


def test_quoted_values_read_back_unchanged_by_hydra():
    parser = OverridesParser.create()
    for value in ["/tmp/a b/c,d", "it's", "plain/path-1.0", "123", "null", "x=y"]:
        assert parser.parse_override(f"key={quote(value)}").value() == value


# --- aggregation -----------------------------------------------------------------------------------------------


def _row(algorithm, seed, success, ret, task="drawer", episodes=2):
    return {
        "algorithm": algorithm, "task": task, "seed": seed, "success_rate": success, "return_mean": ret,
        "returns": [ret] * episodes, "successes": [True] * episodes, "lengths": [5] * episodes,
        "evaluations": [{"policy_updates": 0, "success_rate": 0.0, "return_mean": 0.0},
                        {"policy_updates": 10, "success_rate": success, "return_mean": ret}],
    }  # fmt: skip


ROWS = [_row("a", 0, 0.2, 10.0), _row("a", 1, 0.4, 20.0), _row("a", 2, 0.6, 30.0),
        _row("b", 0, 0.0, 0.0), _row("b", 1, 0.5, 50.0), _row("b", 2, 1.0, 100.0)]  # fmt: skip


def test_aggregate_matches_a_hand_computed_table():
    a, b = aggregate(ROWS, n_boot=2000, seed=0)
    assert (a["algorithm"], a["task"], a["n_seeds"], a["seeds"], a["episodes"]) == ("a", "drawer", 3, [0, 1, 2], 6)
    assert a["success_mean"] == pytest.approx(0.4) and a["success_std"] == pytest.approx(0.2)  # ddof=1
    assert a["return_mean"] == pytest.approx(20.0) and a["return_std"] == pytest.approx(10.0)
    assert b["success_mean"] == pytest.approx(0.5) and b["success_std"] == pytest.approx(0.5)
    assert b["return_mean"] == pytest.approx(50.0) and b["return_std"] == pytest.approx(50.0)
    for row in (a, b):
        for metric, values in (("success", (0.0, 1.0)), ("return", (0.0, 100.0))):
            low, high, mean = row[f"{metric}_ci_low"], row[f"{metric}_ci_high"], row[f"{metric}_mean"]
            assert values[0] <= low < mean < high <= values[1]
    # the same as resampling by hand with the seeded generator
    rng = np.random.default_rng(0)
    means = np.array([0.2, 0.4, 0.6])[rng.integers(0, 3, size=(2000, 3))].mean(axis=1)
    assert (a["success_ci_low"], a["success_ci_high"]) == pytest.approx(tuple(np.percentile(means, [2.5, 97.5])))
    assert aggregate(ROWS, n_boot=2000, seed=0) == [a, b]  # deterministic for a seed


def test_aggregate_one_seed_and_no_success_information():
    (one,) = aggregate([_row("a", 4, 0.3, 7.0)])
    assert one["n_seeds"] == 1 and one["success_std"] == 0.0 and one["return_std"] == 0.0
    assert (one["success_ci_low"], one["success_ci_high"]) == (pytest.approx(0.3), pytest.approx(0.3))
    assert (one["return_ci_low"], one["return_ci_high"]) == (7.0, 7.0)
    (none,) = aggregate([_row("a", 0, None, 1.0), _row("a", 1, None, 3.0)])
    assert none["success_mean"] is None and none["success_ci_low"] is None and none["return_mean"] == 2.0
    with pytest.raises(ValueError, match="ci="):
        bootstrap_ci([1.0, 2.0], ci=95)


def _write_run(out, algorithm, task, seed, success, ret, episodes, status="finished", predicted=None):
    run_dir = out / "runs" / algorithm / task / f"seed{seed}"
    run_dir.mkdir(parents=True)
    metrics = {
        "status": status, "env": "metaworld/drawer-open", "seed": seed,
        "final_eval": {"episodes": episodes, "return_mean": ret, "return_std": 1.0, "success_rate": success},
        "final_eval_episodes": {"returns": [ret] * episodes, "successes": [True, False] * (episodes // 2),
                                "lengths": list(range(episodes))},
        "evaluations": [{"policy_updates": 0, "success_rate": 0.0, "return_mean": 0.0, "return_std": 0.0},
                        {"policy_updates": 5 * (seed + 1), "success_rate": success, "return_mean": ret,
                         "return_std": 1.0}],
    }  # fmt: skip
    if predicted is not None:  # the world model's return along the final evaluation's episodes
        metrics["final_eval"]["predicted_return_mean"] = predicted
        metrics["final_eval_episodes"]["predicted_returns"] = [predicted] * episodes
    (run_dir / "metrics.json").write_text(json.dumps(metrics))


def test_write_results_writes_every_file(tmp_path):
    out = tmp_path / "out"
    for seed, (s, r) in enumerate([(0.2, 10.0), (0.4, 20.0), (0.6, 30.0)]):
        _write_run(out, "a", "drawer", seed, s, r, episodes=4, predicted=40.0)
    _write_run(out, "b", "drawer", 0, 0.5, 5.0, episodes=2)
    _write_run(out, "b", "button", 0, 1.0, 8.0, episodes=2)
    _write_run(out, "b", "drawer", 1, 0.5, 5.0, episodes=2, status="stopped")  # not counted
    data = tmp_path / "data" / "drawer"  # the target data of the runs of 'a' (the others have no config.yaml)
    data.mkdir(parents=True)
    (data / "metadata.json").write_text(
        json.dumps({"statistics": {"episodes": 7, "success_rate": 0.25, "return_mean": 12.5, "return_std": 2.0}})
    )
    for seed in range(3):
        (out / "runs" / "a" / "drawer" / f"seed{seed}" / "config.yaml").write_text(f"data:\n  target_dir: {data}\n")
    rows = collect_results(out)
    assert rows[0]["dataset"]["return_mean"] == 12.5 and rows[-1]["dataset"] == {}
    assert [(r["algorithm"], r["task"], r["seed"]) for r in rows] == [
        ("a", "drawer", 0), ("a", "drawer", 1), ("a", "drawer", 2), ("b", "button", 0), ("b", "drawer", 0)
    ]  # fmt: skip
    paths = write_results(out, tmp_path / "results", n_boot=500)
    names = ["results.csv", "episodes.csv", "results.json", "results.md", "results.png", "learning_curves.png"]
    assert sorted(paths) == sorted(names)
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == sorted(names)  # no temporaries left
    with open(paths["episodes.csv"]) as f:
        episodes = list(csv.DictReader(f))
    assert len(episodes) == sum(len(r["returns"]) for r in rows) == 16
    assert set(episodes[0]) == {"algorithm", "task", "seed", "episode", "return", "success", "length", "model_return"}
    assert [e["model_return"] for e in episodes[:4]] == ["40.0"] * 4 and episodes[-1]["model_return"] == ""
    with open(paths["results.csv"]) as f:
        table = list(csv.DictReader(f))
    assert [(t["algorithm"], t["task"], t["n_seeds"]) for t in table] == [
        ("a", "drawer", "3"), ("b", "button", "1"), ("b", "drawer", "1")
    ]  # fmt: skip
    assert float(table[0]["success_mean"]) == pytest.approx(0.4)
    assert float(table[0]["success_std"]) == pytest.approx(0.2)
    saved = json.loads(paths["results.json"].read_text())
    assert saved["n_boot"] == 500 and len(saved["results"]) == 3 and len(saved["runs"]) == 5
    assert "| a | drawer | 3 | 0.400 ± 0.200 |" in paths["results.md"].read_text()
    assert float(table[0]["model_return_mean"]) == pytest.approx(40.0)  # runs of 'a' recorded it, 'b' did not
    markdown = paths["results.md"].read_text()
    assert table[1]["model_return_mean"] == "" and "| b | drawer | 1 | 0.500 ± 0.000 |" in markdown
    head, tests = markdown.split("\n## Per-episode permutation tests\n")
    assert head.splitlines()[-3].endswith("| n/a |")  # 'b' recorded no model return
    assert head.rstrip().endswith("drawer (its behaviour policy): 7 episodes, success rate 0.250, return 12.5 ± 2.0.")
    assert tests.rstrip().endswith("| drawer | a | b | 1 | 4 / 2 | +5.00 | 0.0667 | +0.000 | 1.0000 |")  # 15 splits
    for name in ("results.png", "learning_curves.png"):
        assert paths[name].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(FileNotFoundError, match="no finished runs"):
        write_results(tmp_path / "empty")


def test_permutation_test_matches_hand_enumerated_cases():
    # one seed, A = [1, 2], B = [3, 4]: 6 relabellings with |difference| 2, 1, 0, 0, 1, 2; the observed is -2
    assert permutation_test([[1.0, 2.0]], [[3.0, 4.0]]) == (pytest.approx(-2.0), pytest.approx(2 / 6), True)
    # two seeds: 2 x 2 relabellings, A-sums {1, 2} + {10, 20}; observed A = [1] [10] against B = [2] [20]
    diff, p, exact = permutation_test([[1.0], [10.0]], [[2.0], [20.0]])
    assert exact and diff == pytest.approx(-5.5) and p == pytest.approx(2 / 4)  # |-5.5| twice among 4.5, 5.5, 5.5, 6.5
    # identical lists: every relabelling is as extreme as the observed 0 (exactly or with random relabellings)
    assert permutation_test([[1.0, 2.0, 3.0]], [[1.0, 2.0, 3.0]])[1:] == (1.0, True)
    same = [[float(i % 3) for i in range(20)]] * 3
    assert permutation_test(same, same, n_permutations=500) == (0.0, 1.0, False)
    # clearly separated: the smallest p the random relabellings can give
    diff, p, exact = permutation_test([[10.0, 11.0] * 10] * 2, [[0.0, 1.0] * 10] * 2, n_permutations=2000, seed=3)
    assert diff == 10.0 and not exact and p == pytest.approx(1 / 2001) and p < 0.01
    # stratified by seed: A's mean is 4 above B's only because A has more episodes of the high-return seed; within
    # each seed A is lower, and no relabelling within the seeds makes the difference smaller than 4
    assert permutation_test([[0.0], [10.0, 10.0, 10.0]], [[1.0, 1.0, 1.0], [11.0]]) == (4.0, 1.0, True)
    # random relabellings are reproducible for a generator seed
    a, b = [[0.0, 1.0, 2.0, 5.0] * 5], [[1.0, 2.0, 3.0, 3.0] * 5]
    assert permutation_test(a, b, seed=1) == permutation_test(a, b, seed=1)
    assert 0.05 < permutation_test(a, b)[1] < 1.0
    with pytest.raises(ValueError, match="strata"):
        permutation_test([[1.0], []], [[1.0], [2.0]])
    with pytest.raises(ValueError, match="n_permutations"):
        permutation_test([[1.0]], [[2.0]], n_permutations=0)


def test_permutation_tests_compare_every_two_rows_of_a_task_on_their_shared_seeds():
    rows = [_row("a", 0, 0.5, 1.0), _row("a", 1, 0.5, 2.0), _row("b", 1, 0.5, 2.0), _row("b", 2, 0.5, 9.0),
            _row("c", 5, 0.5, 0.0), _row("a", 0, 0.5, 3.0, task="other")]  # fmt: skip
    rows[2]["successes"] = None  # no success flags in one of the shared runs: no success test
    (test,) = permutation_tests(rows)
    assert (test["task"], test["a"], test["b"], test["seeds"]) == ("drawer", "a", "b", [1])  # c shares no seed
    assert (test["episodes_a"], test["episodes_b"], test["return_diff"], test["return_p"]) == (2, 2, 0.0, 1.0)
    assert test["success_diff"] is None and test["success_p"] is None and test["exact"]


def test_write_results_has_reference_rows_and_permutation_tests_and_keeps_saved_runs(tmp_path):
    out = tmp_path / "out"
    (out / "runs").mkdir(parents=True)
    (out / "protocol.yaml").write_text(_protocol(seeds=[0, 1, 2]).to_yaml())
    for seed in range(3):
        _write_run(out, "good", "drawer", seed, 0.5, 10.0 + seed, episodes=4, predicted=12.0)
        _write_run(out, "zero_action", "drawer", seed, 0.0, 1.0, episodes=4)
        metrics_path = out / "runs" / "zero_action" / "drawer" / f"seed{seed}" / "metrics.json"
        metrics = json.loads(metrics_path.read_text())
        metrics["final_eval_episodes"]["successes"] = [False] * 4
        metrics_path.write_text(json.dumps({**metrics, "reference": "zero", "evaluations": metrics["evaluations"][:1]}))
    paths = write_results(out, n_boot=200, n_permutations=300)
    markdown = paths["results.md"].read_text()
    assert "| zero_action | drawer | 3 | 0.000 ± 0.000 |" in markdown  # a row like any other
    assert (
        "Reference policies (`veorl reference`, no training)" in markdown and "zero_action: the zero action" in markdown
    )
    assert "## Per-episode permutation tests" in markdown
    assert "| drawer | good | zero_action | 3 | 12 / 12 | +10.00 | 0.0033 | +0.500 | 0.0" in markdown
    saved = json.loads(paths["results.json"].read_text())
    assert saved["references"] == {"zero_action": "zero"} and saved["n_permutations"] == 300
    (test,) = saved["permutation_tests"]
    assert test["return_p"] == pytest.approx(1 / 301) and test["seeds"] == [0, 1, 2]
    assert "learning_curves.png" in paths

    # the training runs' folders are gone (not in git): their rows come back from results.json and episodes.csv
    rows = collect_results(out)
    assert saved_results(out) == [{**r, "evaluations": []} for r in json.loads(json.dumps(rows))]
    for seed in range(3):
        for name in ("metrics.json", "config.yaml"):
            (out / "runs" / "good" / "drawer" / f"seed{seed}" / name).unlink(missing_ok=True)
    curves = paths["learning_curves.png"].read_bytes()
    again = write_results(out, n_boot=200, n_permutations=300, keep_saved=True)
    kept = again["results.md"].read_text()
    assert "learning_curves.png" not in again and paths["learning_curves.png"].read_bytes() == curves
    assert kept.replace(
        "\n3 runs are read back from the previous aggregate of this folder (results.json and "
        "episodes.csv; their run folders are not here): learning_curves.png is not redrawn.\n",
        "",
    ) == (markdown)  # the same tables, numbers and tests
    assert json.loads(again["results.json"].read_text())["results"] == saved["results"]


def test_runs_as_submitit_jobs_give_the_records_local_processes_give(tmp_path, launcher):
    pytest.importorskip("submitit")
    protocol = _protocol()
    jobs = run_protocol(protocol, tmp_path / "jobs", workers=2, threads_per_run=1, progress=False, launcher=launcher,
                        runner="submitit-local", runner_options={"timeout_min": 5})  # fmt: skip
    # what local processes give (test_run_protocol_resumes_skips_finished_and_reports_failures)
    assert {(r["algorithm"], r["seed"]): (r["status"], r["returncode"]) for r in jobs} == {
        ("good", 0): ("finished", 0), ("bad", 0): ("finished", 0),
        ("good", 1): ("finished", 0), ("bad", 1): ("failed", 2),
    }  # fmt: skip
    assert "fake train" in open(jobs[0]["log"]).read()  # the job's output went to the run's own log
    assert any((tmp_path / "jobs" / "submitit").iterdir())  # submitit's job files
    with pytest.raises(ValueError, match=r"--launcher-opt .*nonsense"):
        run_protocol(protocol, tmp_path / "bad", progress=False, launcher=launcher, runner="submitit-local",
                     runner_options={"nonsense": 1})  # fmt: skip
    assert not (tmp_path / "bad").exists()  # refused before anything is written
    with pytest.raises(ValueError, match=r"--launcher local takes none"):
        run_protocol(protocol, tmp_path / "bad", progress=False, launcher=launcher, runner_options={"x": 1})


def test_launcher_options_parse_and_a_malformed_one_is_named():
    from veorl_torchrl.benchmarking.launchers import parse_launcher_options

    assert parse_launcher_options(["slurm_partition=gpu", "timeout_min=600", "mem_gb=3.5", "x=true"]) == {
        "slurm_partition": "gpu", "timeout_min": 600, "mem_gb": 3.5, "x": True
    }  # fmt: skip
    with pytest.raises(ValueError, match=r"--launcher-opt 'gpu': expected key=value"):
        parse_launcher_options(["gpu"])


def test_run_protocol_resumes_skips_finished_and_reports_failures(tmp_path, launcher, capsys):
    protocol, out = _protocol(), tmp_path / "out"
    records = run_protocol(protocol, out, workers=2, threads_per_run=1, progress=False, launcher=launcher)
    status = {(r["algorithm"], r["seed"]): r["status"] for r in records}
    assert status == {("good", 0): "finished", ("bad", 0): "finished", ("good", 1): "finished", ("bad", 1): "failed"}
    failed = next(r for r in records if r["status"] == "failed")
    assert failed["returncode"] == 2 and failed["log"].endswith("train.log") and "boom" in open(failed["log"]).read()
    assert "1 failed" in capsys.readouterr().out
    assert yaml.safe_load((out / "protocol.yaml").read_text()) == protocol.to_dict()
    runs = {(r.algorithm, r.seed): r.run_dir for r in expand(protocol, out)}
    assert all(_calls(d / "calls") == ["1"] for d in runs.values())  # threads=1 was passed
    assert "fake train" in (runs["good", 0] / "train.log").read_text()
    target = out / "data" / "target" / "drawer"
    assert _calls(target / "calls") == ["collect"]

    again = run_protocol(protocol, out, workers=1, threads_per_run=3, progress=False, launcher=launcher)
    assert [r["skipped"] for r in again] == [True, True, True, False]
    assert [r["status"] for r in again] == ["finished", "finished", "finished", "failed"]
    assert _calls(runs["good", 0] / "calls") == ["1"]  # finished runs are never run again
    assert _calls(runs["bad", 1] / "calls") == ["1", "3"]  # the failed one is tried again
    assert "1 failed" in capsys.readouterr().out

    rows = collect_results(out)
    assert len(rows) == 3 and aggregate(rows)[0]["n_seeds"] == 2

    # the dry run prints the remaining commands and runs nothing
    run_protocol(protocol, out, dry_run=True, threads_per_run=1, launcher=launcher)
    printed = capsys.readouterr().out
    assert printed.count(" train ") == 1 and "seed=1" in printed and "finished, skipped" in printed
    assert _calls(runs["bad", 1] / "calls") == ["1", "3"]

    changed = _protocol(seeds=[0, 1, 2], common=["preset=cpu_small"])
    with pytest.raises(ProtocolMismatch, match="these fields differ") as refused:
        run_protocol(changed, out, progress=False, launcher=launcher)
    differing = [line.split(":")[0].strip() for line in str(refused.value).splitlines() if line.startswith("  ")]
    assert differing == ["seeds", "common"]
    assert yaml.safe_load((out / "protocol.yaml").read_text()) == protocol.to_dict()  # left as it was


def test_reference_runs_need_no_dataset_and_are_skipped_when_finished(tmp_path, launcher, monkeypatch):
    protocol = _protocol(algorithms={"good": ["algorithm=veorl"]}, seeds=[0], references=["zero", "random"])
    out = tmp_path / "out"
    monkeypatch.setenv("FAKE_FAIL", "episodes=3")  # the target dataset cannot be built
    records = run_protocol(protocol, out, threads_per_run=1, progress=False, launcher=launcher)
    assert [(r["algorithm"], r["status"]) for r in records] == [
        ("good", "failed"), ("zero_action", "finished"), ("random_action", "finished")
    ]  # fmt: skip
    log = (out / "runs" / "zero_action" / "drawer" / "seed0" / "train.log").read_text()
    assert "fake reference " in log and "policy=zero" in log and "data.target_dir" not in log
    monkeypatch.delenv("FAKE_FAIL")
    again = run_protocol(protocol, out, threads_per_run=1, progress=False, launcher=launcher)
    assert [(r["status"], r["skipped"]) for r in again] == [("finished", False), ("finished", True), ("finished", True)]
    assert _calls(out / "runs" / "random_action" / "drawer" / "seed0" / "calls") == ["1"]  # not run again
    # only reference runs left to run: no dataset is built for them
    (out / "runs" / "zero_action" / "drawer" / "seed0" / "metrics.json").unlink()
    target = out / "data" / "target" / "drawer"
    before = _calls(target / "calls")
    run_protocol(protocol, out, threads_per_run=1, progress=False, launcher=launcher)
    assert _calls(target / "calls") == before
    rows = collect_results(out)
    assert [r["algorithm"] for r in rows] == ["good", "zero_action", "random_action"]  # the protocol's order


def test_failed_dataset_build_fails_its_runs_only(tmp_path, launcher, monkeypatch):
    tasks = {
        "drawer": {"env": "metaworld_drawer_open", "target": ["episodes=3"], "source": ["clips=2"]},
        "button": {"env": "metaworld_button_press", "target": ["episodes=3"], "source": []},
    }
    protocol = _protocol(tasks=tasks, algorithms={"good": ["algorithm=veorl"]}, seeds=[0])
    monkeypatch.setenv("FAKE_FAIL", "clips=2")  # the drawer task's source set
    records = run_protocol(protocol, tmp_path / "out", threads_per_run=1, progress=False, launcher=launcher)
    assert [(r["task"], r["status"]) for r in records] == [("drawer", "failed"), ("button", "finished")]
    assert "make-source of its dataset failed" in records[0]["reason"] and records[0]["log"].endswith(".log")
    assert not (tmp_path / "out" / "runs" / "good" / "drawer").exists()  # never started
    monkeypatch.delenv("FAKE_FAIL")
    records = run_protocol(protocol, tmp_path / "out", threads_per_run=1, progress=False, launcher=launcher)
    assert [(r["status"], r["skipped"]) for r in records] == [("finished", False), ("finished", True)]


def test_run_protocol_checks_its_arguments(tmp_path):
    with pytest.raises(ValueError, match="workers"):
        run_protocol(_protocol(), tmp_path, workers=0)
    with pytest.raises(ValueError, match="threads_per_run"):
        run_protocol(_protocol(), tmp_path, threads_per_run=0)


def test_main_dry_run_prints_the_commands_and_writes_nothing(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["cpu_small", "--dry-run"]) == 0
    printed = capsys.readouterr().out
    assert "benchmarks/results/cpu_small/runs/dreamerv2/handle-press/seed2" in printed
    assert printed.count(" train ") == 6 and " collect " in printed and " make-source " in printed
    assert list(tmp_path.iterdir()) == []
    assert main(["no_such_protocol", "--dry-run"]) == 1
    assert "no protocol named" in capsys.readouterr().err


def test_main_aggregate_only(tmp_path, capsys):
    out = tmp_path / "out"
    path = tmp_path / "tiny.yaml"
    path.write_text(_protocol().to_yaml())
    assert main([str(path), "--out", str(out), "--aggregate-only"]) == 1  # nothing finished yet
    assert "no finished runs" in capsys.readouterr().err
    _write_run(out, "good", "drawer", 0, 0.5, 3.0, episodes=2)
    assert main([str(path), "--out", str(out), "--aggregate-only"]) == 0
    assert (out / "results.md").is_file() and (out / "learning_curves.png").is_file()


def test_a_run_stopped_at_the_ban_gate_is_not_run_again_and_is_listed(tmp_path, launcher, capsys):
    protocol, out = _protocol(), tmp_path / "out"
    runs = {(r.algorithm, r.seed): r.run_dir for r in expand(protocol, out)}
    gated_dir = runs["good", 1]
    gated_dir.mkdir(parents=True)
    verdict = "BAN gate failed (perplexity 1.04 < 2.5)"
    gated = {"status": "gated", "reason": f"ban_gate: {verdict}", "gate": {"passed": False, "verdict": verdict}}
    (gated_dir / "metrics.json").write_text(json.dumps(gated))

    records = run_protocol(protocol, out, workers=1, threads_per_run=1, progress=False, launcher=launcher)
    status = {(r["algorithm"], r["seed"]): (r["status"], r["skipped"]) for r in records}
    assert status["good", 1] == ("gated", True) and status["good", 0] == ("finished", False)
    assert not (gated_dir / "calls").exists()  # never launched
    assert "2 finished, 1 stopped at the BAN gate" in capsys.readouterr().out

    paths = write_results(out)
    markdown = paths["results.md"].read_text()
    assert "Stopped at the BAN gate after stage 1 (1 runs" in markdown
    assert f"- good / drawer / seed 1: {verdict}" in markdown
    good = next(r for r in aggregate(collect_results(out)) if r["algorithm"] == "good")
    assert good["n_seeds"] == 1  # the gated seed trained no policy: not in the table
    assert json.loads(paths["results.json"].read_text())["gated"][0]["seed"] == 1
