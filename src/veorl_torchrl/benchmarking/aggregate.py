"""Aggregate a benchmark's finished runs over seeds: tables, bootstrap confidence intervals, permutation tests and
plots.

:func:`collect_results` reads ``<out_dir>/runs/<algorithm>/<task>/seed<k>/metrics.json`` (finished runs only,
reference policies of ``veorl reference`` included; the world model's return for the evaluation episodes and the
target dataset's statistics where known), :func:`aggregate` summarises them per (algorithm, task),
:func:`permutation_tests` compares every two rows of a task episode by episode, and :func:`write_results` writes
``results.csv``, ``episodes.csv``, ``results.json``, ``results.md``, ``results.png`` and ``learning_curves.png``;
where runs have an online phase, also the learning curves against online env steps
(:mod:`~veorl_torchrl.benchmarking.online_curves`: ``online_curves.csv``, ``.md``, ``.png``).

The spread is over seeds (one number per run: its final evaluation's success rate or mean return): the sample
standard deviation (``ddof=1``; 0 with one seed) and a percentile bootstrap interval of the mean over seeds
(seeds resampled with replacement; with one seed the interval is ``[mean, mean]``). The permutation tests pool the
evaluation episodes of the seeds two rows share and shuffle the row labels within each seed
(:func:`permutation_test`): they ask whether the difference is larger than the episodes' own noise, not whether it
holds across training seeds.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from matplotlib.figure import Figure

from veorl_torchrl.atomic_files import write_text_atomic
from veorl_torchrl.benchmarking.permutation import permutation_test, permutation_tests
from veorl_torchrl.benchmarking.protocol import REFERENCES
from veorl_torchrl.data.dataset_dir import collected_env, read_metadata
from veorl_torchrl.trainers.report import save_figure

__all__ = [
    "EPISODE_COLUMNS",
    "RESULT_COLUMNS",
    "aggregate",
    "collect_gated",
    "bootstrap_ci",
    "collect_results",
    "permutation_test",
    "permutation_tests",
    "saved_results",
    "target_dataset_statistics",
    "write_results",
]

RESULT_COLUMNS = (
    "algorithm", "task", "n_seeds", "seeds", "episodes",
    "success_mean", "success_std", "success_ci_low", "success_ci_high",
    "return_mean", "return_std", "return_ci_low", "return_ci_high", "model_return_mean",
)  # fmt: skip
EPISODE_COLUMNS = ("algorithm", "task", "seed", "episode", "return", "success", "length", "model_return")
_SEED_DIR = re.compile(r"^seed(\d+)$")
REFERENCE_NOTE = {"zero": "the zero action", "random": "actions drawn uniformly within the action bounds"}
REFERENCE_COLORS = {"zero": "black", "random": "C9"}  # away from the first colours, which the curves take


def _protocol_order(out_dir: Path) -> dict[str, Any]:
    try:
        saved = yaml.safe_load((out_dir / "protocol.yaml").read_text())
    except (OSError, yaml.YAMLError):
        return {}
    return saved if isinstance(saved, dict) else {}


def target_dataset_statistics(run_dir: str | os.PathLike) -> dict[str, Any]:
    """The ``statistics`` of the target dataset a run trained on: ``data.target_dir`` of its ``config.yaml``
    (a relative path is taken from the current folder, as the run took it), then that folder's
    ``metadata.json``; ``{}`` when the config, the folder or its statistics are missing or unreadable, and when
    the data was collected in another env than the run's (a finetuning on another task: that behaviour policy is
    no reference line for this task)."""
    try:
        config = yaml.safe_load((Path(run_dir) / "config.yaml").read_text())
        metadata = read_metadata(config["data"]["target_dir"]) or {}
        collected = collected_env(metadata)
        if collected is not None and collected != config["env"]["name"]:
            return {}
    except (OSError, ValueError, TypeError, KeyError, AttributeError, yaml.YAMLError):
        return {}
    statistics = metadata.get("statistics", {})
    return statistics if isinstance(statistics, dict) else {}


def _run_metrics(out_dir: str | os.PathLike, status: str):
    """``(metrics.json path, seed, metrics)`` of every run under ``<out_dir>/runs/<algorithm>/<task>/seed<k>/``
    whose readable ``metrics.json`` has this ``status``, in path order (unreadable files are skipped)."""
    for path in sorted(Path(out_dir, "runs").glob("*/*/seed*/metrics.json")):
        match = _SEED_DIR.match(path.parent.name)
        if match is None:
            continue
        try:
            metrics = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        if isinstance(metrics, dict) and metrics.get("status") == status:
            yield path, int(match.group(1)), metrics


def _run_identity(path: Path, seed: int) -> dict[str, Any]:
    return {"algorithm": path.parent.parent.parent.name, "task": path.parent.parent.name, "seed": seed}


def collect_gated(out_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The runs under ``<out_dir>/runs`` that the BAN gate stopped after stage 1 (``metrics.json`` status
    ``gated``): one row each with ``algorithm``, ``task``, ``seed``, ``run_dir`` and the gate's ``verdict``. They
    trained no policy, so they are not in the results table; the report lists them."""
    return [
        {
            **_run_identity(path, seed),
            "run_dir": str(path.parent),
            "verdict": metrics.get("gate", {}).get("verdict", metrics.get("reason")),
        }
        for path, seed, metrics in _run_metrics(out_dir, "gated")
    ]


def collect_results(out_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """One row per finished run under ``<out_dir>/runs``, in the protocol's order (``protocol.yaml``) when known.

    Each row: ``algorithm``, ``task``, ``seed``, ``env``, ``run_dir``, the final evaluation's ``success_rate``
    (None without success information), ``return_mean``, ``return_std``, ``episodes``, the per-episode lists
    ``returns``, ``successes`` (or None), ``lengths``, ``predicted_return_mean`` and ``predicted_returns`` (the
    world model's return along the same episodes; None / [] when not recorded), ``evaluations`` (every
    evaluation during training) and ``dataset`` (:func:`target_dataset_statistics`).
    """
    out_dir = Path(out_dir)
    rows = []
    for path, seed, metrics in _run_metrics(out_dir, "finished"):
        final, episodes = metrics.get("final_eval", {}), metrics.get("final_eval_episodes", {})
        returns = [float(r) for r in episodes.get("returns", [])]
        successes = episodes.get("successes")
        rows.append({
            **_run_identity(path, seed),
            "env": metrics.get("env"),
            "run_dir": str(path.parent),
            "success_rate": final.get("success_rate"),
            "return_mean": final.get("return_mean"),
            "return_std": final.get("return_std"),
            "episodes": final.get("episodes", len(returns)),
            "returns": returns,
            "successes": None if successes is None else [bool(s) for s in successes],
            "lengths": [int(n) for n in episodes.get("lengths", [])],
            "predicted_return_mean": final.get("predicted_return_mean"),
            "predicted_returns": [  # runs started before the lists moved kept them in final_eval
                float(r) for r in episodes.get("predicted_returns") or final.get("predicted_returns") or []
            ],
            "evaluations": list(metrics.get("evaluations", [])),
            "reference": metrics.get("reference"),  # a scripted policy's name: it trained on no dataset
            "dataset": {} if metrics.get("reference") else target_dataset_statistics(path.parent),
        })  # fmt: skip
    return _in_protocol_order(rows, out_dir)


def _in_protocol_order(rows: list[dict[str, Any]], out_dir: Path) -> list[dict[str, Any]]:
    """Rows sorted by algorithm (the protocol's, then others by name, then the reference policies), task and seed,
    in the order of ``<out_dir>/protocol.yaml`` where it lists them."""
    saved = _protocol_order(out_dir)
    algorithms = list(saved.get("algorithms") or {})
    references = [REFERENCES.get(r, r) for r in saved.get("references") or []]
    references = list(dict.fromkeys([*references, *REFERENCES.values()]))
    tasks = list(saved.get("tasks") or {})
    seeds = list(saved.get("seeds") or [])

    def position(names: list, value: Any) -> tuple[int, Any]:
        return (names.index(value), "") if value in names else (len(names), value)

    def algorithm(name: str) -> tuple[int, int, Any]:
        group = 0 if name in algorithms else 2 if name in references else 1
        return (group, *position(algorithms if group == 0 else references, name))

    return sorted(rows, key=lambda r: (algorithm(r["algorithm"]), position(tasks, r["task"]),
                                       position(seeds, r["seed"])))  # fmt: skip


def saved_results(results_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of an earlier aggregate in ``results_dir`` (its ``results.json`` runs and their ``episodes.csv``
    lists), for runs whose folders are gone (``runs/`` is not kept in git): the rows of :func:`collect_results`
    without the evaluation history (``evaluations`` is empty). ``[]`` without a readable ``results.json``."""
    results_dir = Path(results_dir)
    try:
        runs = json.loads((results_dir / "results.json").read_text())["runs"]
        with open(results_dir / "episodes.csv", newline="") as f:
            episodes = list(csv.DictReader(f))
    except (OSError, ValueError, KeyError, TypeError):
        return []
    lists: dict[tuple[str, str, int], list[dict[str, str]]] = {}
    for e in episodes:
        lists.setdefault((e["algorithm"], e["task"], int(e["seed"])), []).append(e)
    rows = []
    for run in runs:
        mine = sorted(lists.get((run["algorithm"], run["task"], int(run["seed"])), []), key=lambda e: int(e["episode"]))
        successes = [bool(int(e["success"])) for e in mine if e["success"] != ""]
        rows.append({
            **run,
            "returns": [float(e["return"]) for e in mine],
            "successes": successes if mine and len(successes) == len(mine) else None,
            "lengths": [int(e["length"]) for e in mine if e["length"] != ""],
            "predicted_returns": [float(e["model_return"]) for e in mine if e["model_return"] != ""],
            "evaluations": [],
            "reference": run.get("reference"),
            "dataset": run.get("dataset") or {},
        })  # fmt: skip
    return rows


def bootstrap_ci(
    values: Sequence[float], *, n_boot: int = 10000, seed: int = 0, ci: float = 0.95
) -> tuple[float | None, float | None]:
    """Percentile bootstrap interval of the mean: ``n_boot`` resamples of ``values`` with replacement, drawn with
    ``numpy.random.default_rng(seed)``; ``(None, None)`` for no values."""
    if not 0 < ci < 1:
        raise ValueError(f"ci={ci!r}; expected a level between 0 and 1 (e.g. 0.95).")
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 1:
        raise ValueError(f"n_boot={n_boot!r}; expected an integer >= 1.")
    data = np.asarray(values, dtype=np.float64)
    if data.size == 0:
        return None, None
    if np.all(data == data[0]):
        return float(data[0]), float(data[0])
    rng = np.random.default_rng(seed)
    means = data[rng.integers(0, data.size, size=(n_boot, data.size))].mean(axis=1)
    low, high = np.percentile(means, [100 * (1 - ci) / 2, 100 * (1 + ci) / 2])
    return float(low), float(high)


def _spread(values: list[float], *, n_boot: int, seed: int, ci: float) -> tuple[float | None, ...]:
    if not values:
        return None, None, None, None
    std = float(np.std(values, ddof=1)) if len(values) >= 2 else 0.0
    low, high = bootstrap_ci(values, n_boot=n_boot, seed=seed, ci=ci)
    return float(np.mean(values)), std, low, high


def aggregate(
    rows: Sequence[dict[str, Any]], *, n_boot: int = 10000, seed: int = 0, ci: float = 0.95
) -> list[dict[str, Any]]:
    """One row per (algorithm, task), in first-seen order, with the columns of :data:`RESULT_COLUMNS`.

    ``success_*`` are over the seeds whose runs report a success rate (None when none do); ``model_return_mean``
    is the mean over seeds of the world model's return along the final evaluation's episodes (None unless every
    run recorded it: a real return far below it is model exploitation); every interval uses
    a generator seeded with ``seed`` afresh, so a group's numbers do not depend on the other groups.
    """
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["algorithm"], row["task"]), []).append(row)
    table = []
    for (algorithm, task), members in groups.items():
        successes = [float(r["success_rate"]) for r in members if r.get("success_rate") is not None]
        returns = [float(r["return_mean"]) for r in members if r.get("return_mean") is not None]
        s_mean, s_std, s_low, s_high = _spread(successes, n_boot=n_boot, seed=seed, ci=ci)
        r_mean, r_std, r_low, r_high = _spread(returns, n_boot=n_boot, seed=seed, ci=ci)
        predicted = [float(r["predicted_return_mean"]) for r in members if r.get("predicted_return_mean") is not None]
        table.append({
            "algorithm": algorithm,
            "task": task,
            "n_seeds": len(members),
            "seeds": [r["seed"] for r in members],
            "episodes": sum(len(r.get("returns") or []) for r in members),
            "success_mean": s_mean, "success_std": s_std, "success_ci_low": s_low, "success_ci_high": s_high,
            "return_mean": r_mean, "return_std": r_std, "return_ci_low": r_low, "return_ci_high": r_high,
            "model_return_mean": float(np.mean(predicted)) if len(predicted) == len(members) else None,
        })  # fmt: skip
    return table


def _csv(columns: Sequence[str], rows: Sequence[dict[str, Any]]) -> str:
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=list(columns), lineterminator="\n")
    writer.writeheader()
    for row in rows:
        writer.writerow({
            k: " ".join(map(str, v)) if isinstance(v, list) else ("" if v is None else v) for k, v in row.items()
            if k in columns
        })  # fmt: skip
    return buffer.getvalue()


def _episode_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for row in rows:
        successes, lengths = row.get("successes"), row.get("lengths") or []
        predicted = row.get("predicted_returns") or []
        for i, value in enumerate(row.get("returns") or []):
            success = None if successes is None or i >= len(successes) else int(bool(successes[i]))
            out.append({
                "algorithm": row["algorithm"], "task": row["task"], "seed": row["seed"], "episode": i,
                "return": value, "success": success, "length": lengths[i] if i < len(lengths) else None,
                "model_return": predicted[i] if i < len(predicted) else None,
            })  # fmt: skip
    return out


def _fmt(value: float | None, digits: int) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def _markdown(
    table: Sequence[dict[str, Any]],
    *,
    name: str,
    note: str,
    n_boot: int,
    ci: float,
    datasets: dict[str, dict[str, Any]] | None = None,
    gated: Sequence[dict[str, Any]] = (),
    references: dict[str, str] | None = None,
    tests: Sequence[dict[str, Any]] = (),
    n_permutations: int = 10000,
    seed: int = 0,
    kept: int = 0,
    online: bool = False,
) -> str:
    level = f"{100 * ci:g}%"
    lines = [
        f"# Benchmark results: {name}",
        "",
        f"Final evaluation of each run; mean ± std over seeds (ddof=1), and the {level} percentile-bootstrap "
        f"interval of the mean over seeds ({n_boot} resamples). Model's return: what the run's world model "
        "predicts for the same real episodes (mean over seeds); far above the real return, the policy exploits "
        "model error.",
    ]
    if note:
        lines += ["", f"Evaluation seeds: {note.strip()}"]
    lines += [
        "",
        f"| algorithm | task | seeds | success rate | success {level} CI | return | return {level} CI "
        "| model's return |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in table:
        cells = [r["algorithm"], r["task"], str(r["n_seeds"])]
        for metric, digits in (("success", 3), ("return", 1)):
            mean, std = r[f"{metric}_mean"], r[f"{metric}_std"]
            low, high = r[f"{metric}_ci_low"], r[f"{metric}_ci_high"]
            cells += ["n/a", "n/a"] if mean is None else [
                f"{mean:.{digits}f} ± {std:.{digits}f}", f"[{_fmt(low, digits)}, {_fmt(high, digits)}]"]  # fmt: skip
        cells.append(_fmt(r.get("model_return_mean"), 1))
        lines.append("| " + " | ".join(cells) + " |")
    if gated:
        lines += ["", f"Stopped at the BAN gate after stage 1 ({len(gated)} runs: no policy trained, so not in the "
                      "table; the seeds column counts the others):", ""]  # fmt: skip
        lines += [f"- {g['algorithm']} / {g['task']} / seed {g['seed']}: {g['verdict']}" for g in gated]
    if references:
        described = "; ".join(f"{name}: {REFERENCE_NOTE.get(policy, policy)}" for name, policy in references.items())
        lines += ["", "Reference policies (`veorl reference`, no training), evaluated on the evaluation episodes of "
                      f"the runs of the same seed: {described}."]  # fmt: skip
    for task, stats in (datasets or {}).items():
        lines += ["", f"Target dataset of {task} (its behaviour policy): {stats.get('episodes', 'n/a')} episodes, "
                      f"success rate {_fmt(stats.get('success_rate'), 3)}, return {_fmt(stats.get('return_mean'), 1)} "
                      f"± {_fmt(stats.get('return_std'), 1)}."]  # fmt: skip
    if kept:
        lines += ["", f"{kept} runs are read back from the previous aggregate of this folder (results.json and "
                      "episodes.csv; their run folders are not here): learning_curves.png is not redrawn."]  # fmt: skip
    if online:
        lines += ["", "Online finetuning: success rate and return against the online env steps, over seeds, in "
                      "online_curves.md (.csv, .png)."]  # fmt: skip
    if tests:
        lines += _permutation_markdown(tests, n_permutations=n_permutations, seed=seed)
    return "\n".join(lines) + "\n"


def _p(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.4f}"


def _permutation_markdown(tests: Sequence[dict[str, Any]], *, n_permutations: int, seed: int) -> list[str]:
    lines = [
        "",
        "## Per-episode permutation tests",
        "",
        "For each task and each two rows A, B with seeds in common: the difference A − B of the mean per-episode "
        "return and success rate over the pooled evaluation episodes of the shared seeds, and the two-sided p-value "
        "of a permutation test that shuffles the A/B labels within each seed (the episodes of one seed share their "
        f"evaluation env seeds): {n_permutations} random relabellings (generator seed {seed}), or all of them where "
        "there are no more. p ≥ 0.05: the difference is within the noise of the evaluation episodes. The episodes "
        "are taken as independent draws, so the test does not cover the spread between training seeds (the "
        "intervals above do).",
        "",
        "| task | A | B | seeds | episodes (A / B) | return diff | p | success diff | p |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for t in tests:
        cells = [t["task"], t["a"], t["b"], str(len(t["seeds"])), f"{t['episodes_a']} / {t['episodes_b']}",
                 f"{t['return_diff']:+.2f}", _p(t["return_p"]),
                 "n/a" if t["success_diff"] is None else f"{t['success_diff']:+.3f}", _p(t["success_p"])]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _plot_results(table: Sequence[dict[str, Any]], path: Path, *, ci: float) -> Path:
    """Success rate and return per task, one bar per algorithm, whiskers from the confidence interval."""
    algorithms = list(dict.fromkeys(r["algorithm"] for r in table))
    tasks = list(dict.fromkeys(r["task"] for r in table))
    by_key = {(r["algorithm"], r["task"]): r for r in table}
    fig = Figure(figsize=(max(8.0, 2 * (2.0 + 1.1 * len(tasks))), 4.0), layout="constrained")
    axes = fig.subplots(1, 2)
    width = 0.8 / max(1, len(algorithms))
    x = np.arange(len(tasks), dtype=np.float64)
    for ax, metric, title in ((axes[0], "success", "success rate"), (axes[1], "return", "return")):
        for i, algorithm in enumerate(algorithms):
            means, low, high = [], [], []
            for task in tasks:
                row = by_key.get((algorithm, task))
                mean = None if row is None else row[f"{metric}_mean"]
                means.append(math.nan if mean is None else mean)
                low.append(0.0 if mean is None else mean - row[f"{metric}_ci_low"])
                high.append(0.0 if mean is None else row[f"{metric}_ci_high"] - mean)
            ax.bar(x - 0.4 + width * (i + 0.5), means, width, yerr=[low, high], capsize=3, label=algorithm)
        ax.set_xticks(x, tasks, rotation=20 if len(tasks) > 3 else 0)
        ax.set_title(f"{title} (mean over seeds, {100 * ci:g}% bootstrap CI)", fontsize=10)
        if metric == "success":
            ax.set_ylim(0.0, 1.05)
        ax.legend(fontsize=8)
    return save_figure(fig, path)


def _curve(runs: Sequence[dict[str, Any]], key: str) -> tuple[list[float], list[float], list[float]]:
    """Mean and std over seeds at each number of policy updates any seed evaluated at."""
    points: dict[float, list[float]] = {}
    for row in runs:
        for e in row.get("evaluations") or []:
            if e.get(key) is not None and e.get("policy_updates") is not None:
                points.setdefault(float(e["policy_updates"]), []).append(float(e[key]))
    x = sorted(points)
    mean = [float(np.mean(points[u])) for u in x]
    std = [float(np.std(points[u], ddof=1)) if len(points[u]) >= 2 else 0.0 for u in x]
    return x, mean, std


def _task_datasets(rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per task, the target dataset statistics of its first run that has them."""
    datasets: dict[str, dict[str, Any]] = {}
    for row in rows:
        if row.get("dataset"):
            datasets.setdefault(row["task"], row["dataset"])
    return datasets


def _plot_learning_curves(
    rows: Sequence[dict[str, Any]], path: Path, datasets: dict[str, dict[str, Any]] | None = None
) -> Path:
    """Success rate and return against policy updates per task (columns), one line per algorithm (mean over
    seeds, band: +- std over seeds); dashed on the return axis, the world model's return for the same episodes;
    dash-dotted, a reference policy's mean final value; dotted, the target dataset's mean (its behaviour policy)."""
    algorithms = list(dict.fromkeys(r["algorithm"] for r in rows))
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    fig = Figure(figsize=(max(5.0, 3.8 * len(tasks)), 6.5), layout="constrained")
    axes = fig.subplots(2, max(1, len(tasks)), squeeze=False)
    for column, task in enumerate(tasks):
        for row_index, (key, label) in enumerate((("success_rate", "success rate"), ("return_mean", "return"))):
            ax = axes[row_index][column]
            for algorithm in algorithms:
                runs = [r for r in rows if r["algorithm"] == algorithm and r["task"] == task]
                finals = [float(r[key]) for r in runs if r.get(key) is not None]
                if runs and finals and all(r.get("reference") for r in runs):  # no training: a level, not a curve
                    color = REFERENCE_COLORS.get(runs[0]["reference"], "C8")
                    ax.axhline(float(np.mean(finals)), linestyle="-.", color=color, label=f"{algorithm} ({len(runs)})")
                    continue
                x, mean, std = _curve(runs, key)
                if not x:
                    continue
                (line,) = ax.plot(x, mean, marker="." if len(x) < 30 else None, label=f"{algorithm} ({len(runs)})")
                ax.fill_between(x, np.subtract(mean, std), np.add(mean, std), color=line.get_color(), alpha=0.2)
                px, pmean, _ = _curve(runs, "predicted_return_mean") if key == "return_mean" else ([], [], [])
                if px:  # the world model's return along the same real episodes
                    ax.plot(px, pmean, linestyle="--", color=line.get_color(), label=f"{algorithm}: model's return")
            data = (datasets or {}).get(task, {})
            if data.get(key) is not None:  # the behaviour policy that collected the target data
                ax.axhline(float(data[key]), color="gray", linestyle=":", label="target dataset")
            _finish_panel(ax, f"{task}: {label}", "policy updates", success=key == "success_rate")
    return save_figure(fig, path)


def _finish_panel(ax, title: str, xlabel: str, *, success: bool) -> None:
    """A learning-curve panel's title, x label, the success rate's [0, 1] range and the legend of its lines."""
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel)
    if success:
        ax.set_ylim(-0.05, 1.05)
    if ax.lines:
        ax.legend(fontsize=8, title="algorithm (seeds)", title_fontsize=8)


def write_results(
    out_dir: str | os.PathLike,
    results_dir: str | os.PathLike | None = None,
    *,
    n_boot: int = 10000,
    seed: int = 0,
    ci: float = 0.95,
    n_permutations: int = 10000,
    keep_saved: bool = False,
) -> dict[str, Path]:
    """Aggregate the finished runs of ``out_dir`` and write the result files into ``results_dir`` (default
    ``out_dir``), each atomically; returns their paths by name.

    ``seed`` seeds the bootstrap and the permutation tests (:func:`permutation_tests`, ``n_permutations`` random
    relabellings). With ``keep_saved``, the runs of the previous aggregate in ``results_dir``
    (:func:`saved_results`) that have no finished run folder under ``out_dir`` are kept; they have no evaluation
    history, so ``learning_curves.png`` is then left as it is (and not among the paths returned). Runs with an
    online phase add ``online_curves.csv``, ``online_curves.md`` and ``online_curves.png``
    (:func:`~veorl_torchrl.benchmarking.online_curves.write_online_curves`) and a line in ``results.md``.

    Raises:
        FileNotFoundError: no finished run under ``<out_dir>/runs`` (nor, with ``keep_saved``, a saved one).
    """
    out_dir = Path(out_dir)
    results_dir = Path(results_dir) if results_dir is not None else out_dir
    rows = collect_results(out_dir)
    kept: list[dict[str, Any]] = []
    if keep_saved:
        have = {(r["algorithm"], r["task"], r["seed"]) for r in rows}
        kept = [r for r in saved_results(results_dir) if (r["algorithm"], r["task"], r["seed"]) not in have]
        rows = _in_protocol_order([*rows, *kept], out_dir)
    if not rows:
        raise FileNotFoundError(f"no finished runs under {out_dir / 'runs'} (no metrics.json with status finished).")
    table = aggregate(rows, n_boot=n_boot, seed=seed, ci=ci)
    tests = permutation_tests(rows, n_permutations=n_permutations, seed=seed)
    references = {r["algorithm"]: r["reference"] for r in rows if r.get("reference")}
    saved = _protocol_order(out_dir)
    name = str(saved.get("name") or out_dir.name)
    note = str(saved.get("eval_seeds_note") or "")
    lists = ("returns", "successes", "lengths", "predicted_returns", "evaluations")  # in episodes.csv / metrics
    runs = [{k: v for k, v in r.items() if k not in lists} for r in rows]
    datasets = _task_datasets(rows)
    gated = collect_gated(out_dir)
    payload = {"protocol": name, "ci": ci, "n_boot": n_boot, "bootstrap_seed": seed, "eval_seeds_note": note,
               "results": table, "runs": runs, "gated": gated, "references": references,
               "n_permutations": n_permutations, "permutation_seed": seed, "permutation_tests": tests}  # fmt: skip
    from veorl_torchrl.benchmarking.online_curves import write_online_curves  # it imports this module

    online = write_online_curves(out_dir, results_dir, n_boot=n_boot, seed=seed, ci=ci)
    markdown = _markdown(table, name=name, note=note, n_boot=n_boot, ci=ci, datasets=datasets, gated=gated,
                         references=references, tests=tests, n_permutations=n_permutations, seed=seed,
                         kept=len(kept), online=bool(online))  # fmt: skip
    paths = {
        "results.csv": write_text_atomic(results_dir / "results.csv", _csv(RESULT_COLUMNS, table)),
        "episodes.csv": write_text_atomic(results_dir / "episodes.csv", _csv(EPISODE_COLUMNS, _episode_rows(rows))),
        "results.json": write_text_atomic(results_dir / "results.json", json.dumps(payload, indent=2) + "\n"),
        "results.md": write_text_atomic(results_dir / "results.md", markdown),
        "results.png": _plot_results(table, results_dir / "results.png", ci=ci),
    }
    if not kept:
        paths["learning_curves.png"] = _plot_learning_curves(rows, results_dir / "learning_curves.png", datasets)
    return {**paths, **online}
