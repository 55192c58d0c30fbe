"""The offline-to-online learning curves of a benchmark: evaluation success rate and return against online env
steps, over seeds, for the runs with an online phase (``metrics.json`` with an ``online`` record).

:func:`collect_online` reads ``<out_dir>/runs/<algorithm>/<task>/seed<k>/metrics.json`` (finished runs with an
``online`` record only): each run's evaluations that carry ``env_steps`` (the ones made during the online phase,
the final evaluation included), keeping the last evaluation at each env-step count (an evaluation the online
phase asks for before a round can follow one made at the same count). :func:`online_curves` gives, per
(algorithm, task), one point per env-step count that every seed of the group evaluated at (Meta-World and the
synthetic world never end an episode early, so runs of the same settings share them; counts only some seeds have
are left out): the mean over seeds, the sample std (ddof=1) and the percentile-bootstrap interval of the mean
over seeds (:func:`~veorl_torchrl.benchmarking.aggregate.bootstrap_ci`, a generator seeded afresh for every
point). :func:`write_online_curves` writes ``online_curves.csv``, ``online_curves.md`` and ``online_curves.png``
(nothing when no run has an online phase); ``results.*`` keep the final evaluation of every run as for offline
runs. In the plot, a row whose runs all started from scratch (no pretrained run loaded) is also drawn, dashed, in
the panel of every other task with the same env: the floor of each finetuning task. The protocol's reference
policies on a finetuning task (``references:``, runs ``zero_action`` / ``random_action``, which evaluate on the
same episodes as the agents of each seed) are horizontal dotted lines with their interval over seeds, and a table
in ``online_curves.md`` (:func:`reference_levels`).
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure

from veorl_torchrl.atomic_files import write_text_atomic
from veorl_torchrl.benchmarking.aggregate import (
    _csv,
    _finish_panel,
    _fmt,
    _in_protocol_order,
    _protocol_order,
    _run_identity,
    _run_metrics,
    _spread,
)
from veorl_torchrl.trainers.report import save_figure

__all__ = ["CURVE_COLUMNS", "collect_online", "online_curves", "reference_levels", "write_online_curves"]

CURVE_COLUMNS = (
    "algorithm", "task", "env", "start", "env_steps", "n_seeds", "seeds",
    "success_mean", "success_std", "success_ci_low", "success_ci_high",
    "return_mean", "return_std", "return_ci_low", "return_ci_high",
)  # fmt: skip


def _points(evaluations: Sequence[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """The evaluations with ``env_steps``, by env-step count (the last one at each count)."""
    points: dict[int, dict[str, Any]] = {}
    for e in evaluations:
        if isinstance(e, dict) and e.get("env_steps") is not None:
            points[int(e["env_steps"])] = e
    return dict(sorted(points.items()))


def collect_online(out_dir: str | os.PathLike) -> list[dict[str, Any]]:
    """One row per finished run with an ``online`` record under ``<out_dir>/runs``, in the protocol's order: its
    ``algorithm``, ``task``, ``seed``, ``run_dir``, ``online`` (the record: ``episodes``, ``env_steps``,
    ``returns``, ``lengths``, ``successes``), ``pretrained`` (its ``init.from_run`` note, when it started from a
    pretrained run: the note's text) and ``points``: ``{env_steps: evaluation}`` (:func:`_points`)."""
    out_dir = Path(out_dir)
    rows = []
    for path, seed, metrics in _run_metrics(out_dir, "finished"):
        online = metrics.get("online")
        if not isinstance(online, dict):
            continue
        loaded = [n for n in metrics.get("notes") or [] if isinstance(n, str) and n.startswith("loaded ")]
        rows.append({
            **_run_identity(path, seed),
            "env": metrics.get("env"),
            "run_dir": str(path.parent),
            "online": online,
            "pretrained": loaded[0] if loaded else None,
            "points": _points(metrics.get("evaluations") or []),
        })  # fmt: skip
    return _in_protocol_order(rows, out_dir)


def online_curves(
    rows: Sequence[dict[str, Any]], *, n_boot: int = 10000, seed: int = 0, ci: float = 0.95
) -> list[dict[str, Any]]:
    """The learning curve of each (algorithm, task) of ``rows`` (:func:`collect_online`), in first-seen order
    and then by env steps: one row per env-step count every run of the group evaluated at, with the columns of
    :data:`CURVE_COLUMNS` (``env``: the first run's; ``start``: ``pretrained``, ``from scratch`` or ``mixed``;
    ``success_*`` over the seeds that report a success rate there, None when none do)."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["algorithm"], row["task"]), []).append(row)
    table = []
    for (algorithm, task), members in groups.items():
        shared = set.intersection(*(set(m["points"]) for m in members))
        start = _start(members)
        for steps in sorted(shared):
            evaluations = [m["points"][steps] for m in members]
            successes = [float(e["success_rate"]) for e in evaluations if e.get("success_rate") is not None]
            returns = [float(e["return_mean"]) for e in evaluations if e.get("return_mean") is not None]
            s_mean, s_std, s_low, s_high = _spread(successes, n_boot=n_boot, seed=seed, ci=ci)
            r_mean, r_std, r_low, r_high = _spread(returns, n_boot=n_boot, seed=seed, ci=ci)
            table.append({
                "algorithm": algorithm, "task": task, "env": members[0].get("env"), "start": start,
                "env_steps": steps, "n_seeds": len(members),
                "seeds": [m["seed"] for m in members],
                "success_mean": s_mean, "success_std": s_std, "success_ci_low": s_low, "success_ci_high": s_high,
                "return_mean": r_mean, "return_std": r_std, "return_ci_low": r_low, "return_ci_high": r_high,
            })  # fmt: skip
    return table


def reference_levels(
    out_dir: str | os.PathLike, tasks: Sequence[str], *, n_boot: int = 10000, seed: int = 0, ci: float = 0.95
) -> list[dict[str, Any]]:
    """The reference policies' final evaluations on ``tasks`` (finished runs of ``metrics.json`` with a
    ``reference`` entry): per (reference, task), the mean, std and bootstrap interval over seeds of the success rate
    and the return, with the columns of :data:`CURVE_COLUMNS` but ``env_steps`` (None) and ``start``
    (``reference``)."""
    groups: dict[tuple[str, str], list[tuple[int, dict[str, Any]]]] = {}
    for path, run_seed, metrics in _run_metrics(out_dir, "finished"):
        identity = _run_identity(path, run_seed)
        if metrics.get("reference") is None or identity["task"] not in tasks:
            continue
        final = metrics.get("final_eval") or {}
        groups.setdefault((identity["algorithm"], identity["task"]), []).append((run_seed, final))
    levels = []
    for (algorithm, task), members in groups.items():
        successes = [float(f["success_rate"]) for _, f in members if f.get("success_rate") is not None]
        returns = [float(f["return_mean"]) for _, f in members if f.get("return_mean") is not None]
        s_mean, s_std, s_low, s_high = _spread(successes, n_boot=n_boot, seed=seed, ci=ci)
        r_mean, r_std, r_low, r_high = _spread(returns, n_boot=n_boot, seed=seed, ci=ci)
        levels.append({
            "algorithm": algorithm, "task": task, "env": None, "start": "reference", "env_steps": None,
            "n_seeds": len(members), "seeds": sorted(s for s, _ in members),
            "success_mean": s_mean, "success_std": s_std, "success_ci_low": s_low, "success_ci_high": s_high,
            "return_mean": r_mean, "return_std": r_std, "return_ci_low": r_low, "return_ci_high": r_high,
        })  # fmt: skip
    return levels


def _start(members: Sequence[dict[str, Any]]) -> str:
    """``pretrained`` (every run loaded a pretrained run), ``from scratch`` (none did) or ``mixed``."""
    loaded = [bool(m.get("pretrained")) for m in members]
    return "pretrained" if all(loaded) else "from scratch" if not any(loaded) else "mixed"


def _metric_cells(r: dict[str, Any]) -> list[str]:
    """The success and return cells of a table row: mean ± std, then the interval (n/a without a value)."""
    cells = []
    for metric, digits in (("success", 3), ("return", 1)):
        mean, std = r[f"{metric}_mean"], r[f"{metric}_std"]
        low, high = r[f"{metric}_ci_low"], r[f"{metric}_ci_high"]
        cells += ["n/a", "n/a"] if mean is None else [
            f"{mean:.{digits}f} ± {std:.{digits}f}", f"[{_fmt(low, digits)}, {_fmt(high, digits)}]"]  # fmt: skip
    return cells


def _markdown(
    table: Sequence[dict[str, Any]],
    rows: Sequence[dict[str, Any]],
    *,
    name: str,
    n_boot: int,
    ci: float,
    levels: Sequence[dict[str, Any]] = (),
) -> str:
    level = f"{100 * ci:g}%"
    lines = [
        f"# Online finetuning curves: {name}",
        "",
        "Evaluation during the online phase against the online env steps collected so far (0: the agent the online "
        "phase starts from: the pretrained one, or an untrained one from scratch). Mean ± std over seeds (ddof=1) "
        f"and the {level} percentile-bootstrap interval of the mean over seeds ({n_boot} resamples), at the env-step "
        "counts every seed of the row evaluated at. The final evaluation of each run is in results.md.",
        "",
        f"| algorithm | task | env steps | seeds | success rate | success {level} CI | return | return {level} CI |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in table:
        cells = [r["algorithm"], r["task"], str(r["env_steps"]), str(r["n_seeds"]), *_metric_cells(r)]
        lines.append("| " + " | ".join(cells) + " |")
    if levels:
        lines += [
            "",
            "Reference policies on the finetuning tasks (no learning: the lines the curves should rise above), "
            "each evaluated on the same episodes as the agents of its seed:",
            "",
            f"| reference | task | seeds | success rate | success {level} CI | return | return {level} CI |",
            "| --- | --- | ---: | ---: | ---: | ---: | ---: |",
        ]
        for r in levels:
            lines.append("| " + " | ".join([r["algorithm"], r["task"], str(r["n_seeds"]), *_metric_cells(r)]) + " |")
    lines += [
        "",
        "Collected episodes (the exploring actor's, not the evaluation's): per row, episodes and env steps per run, "
        "and the mean return and success rate of the collected episodes over all its runs.",
        "",
        "| algorithm | task | seeds | start | episodes per run | env steps per run | collected return | "
        "collected success |",
        "| --- | --- | ---: | --- | ---: | ---: | ---: | ---: |",
    ]
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for row in rows:
        groups.setdefault((row["algorithm"], row["task"]), []).append(row)
    for (algorithm, task), members in groups.items():
        episodes = sorted({int(m["online"].get("episodes", 0)) for m in members})
        steps = sorted({int(m["online"].get("env_steps", 0)) for m in members})
        returns = [float(x) for m in members for x in m["online"].get("returns") or []]
        flags = [s for m in members for s in m["online"].get("successes") or [] if s is not None]
        cells = [algorithm, task, str(len(members)), _start(members), "/".join(map(str, episodes)),
                 "/".join(map(str, steps)), _fmt(float(np.mean(returns)) if returns else None, 1),
                 _fmt(float(np.mean(flags)) if flags else None, 3)]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _plot(table: Sequence[dict[str, Any]], path: Path, *, ci: float, levels: Sequence[dict[str, Any]] = ()) -> Path:
    """Success rate (top) and return (bottom) against online env steps, one column per task, one line per
    algorithm (mean over seeds) with its bootstrap interval as a band; dashed, the from-scratch rows of other tasks
    with the same env; dotted, the reference policies' levels on the task."""
    tasks = list(dict.fromkeys(r["task"] for r in table))
    envs = {r["task"]: r["env"] for r in table}
    colors = {a: f"C{i % 10}" for i, a in enumerate(dict.fromkeys(r["algorithm"] for r in table))}
    fig = Figure(figsize=(max(5.0, 4.2 * len(tasks)), 6.5), layout="constrained")
    axes = fig.subplots(2, max(1, len(tasks)), squeeze=False)
    for column, task in enumerate(tasks):
        mine = [r for r in table if r["task"] == task]
        floors = [r for r in table if r["task"] != task and r["start"] == "from scratch" and r["env"] == envs[task]]
        for row_index, (metric, label) in enumerate((("success", "success rate"), ("return", "return"))):
            ax = axes[row_index][column]
            groups = [(False, k, list(g)) for k, g in itertools.groupby(mine, key=lambda r: r["algorithm"])]
            groups += [
                (True, k, list(g)) for k, g in itertools.groupby(floors, key=lambda r: (r["algorithm"], r["task"]))
            ]
            for floor, key, points in groups:
                points = [p for p in points if p[f"{metric}_mean"] is not None]
                if not points:
                    continue
                x = [p["env_steps"] for p in points]
                mean = [p[f"{metric}_mean"] for p in points]
                name = f"{key[0]} on {key[1]}" if floor else key
                color = colors[key[0] if floor else key]
                ax.plot(x, mean, marker="o" if len(x) < 30 else None, linestyle="--" if floor else "-", color=color,
                        label=f"{name} ({points[0]['n_seeds']})")  # fmt: skip
                low = [p[f"{metric}_ci_low"] for p in points]
                high = [p[f"{metric}_ci_high"] for p in points]
                ax.fill_between(x, low, high, color=color, alpha=0.1 if floor else 0.2)
            for k, level in enumerate(r for r in levels if r["task"] == task and r[f"{metric}_mean"] is not None):
                gray = f"{0.2 + 0.3 * k:.1f}"
                ax.axhline(level[f"{metric}_mean"], color=gray, linestyle=":",
                           label=f"{level['algorithm']} ({level['n_seeds']})")  # fmt: skip
                ax.axhspan(level[f"{metric}_ci_low"], level[f"{metric}_ci_high"], color=gray, alpha=0.08)
            title = f"{task}: {label} (mean, {100 * ci:g}% bootstrap CI)"
            _finish_panel(ax, title, "online env steps", success=metric == "success")
    return save_figure(fig, path)


def write_online_curves(
    out_dir: str | os.PathLike,
    results_dir: str | os.PathLike | None = None,
    *,
    n_boot: int = 10000,
    seed: int = 0,
    ci: float = 0.95,
) -> dict[str, Path]:
    """Write ``online_curves.csv``, ``online_curves.md`` and ``online_curves.png`` of the online runs of
    ``out_dir`` into ``results_dir`` (default ``out_dir``); returns their paths by name, ``{}`` (and writes
    nothing) when no finished run has an online phase."""
    out_dir = Path(out_dir)
    results_dir = Path(results_dir) if results_dir is not None else out_dir
    rows = collect_online(out_dir)
    if not rows:
        return {}
    table = online_curves(rows, n_boot=n_boot, seed=seed, ci=ci)
    levels = reference_levels(out_dir, list(dict.fromkeys(r["task"] for r in rows)), n_boot=n_boot, seed=seed, ci=ci)
    name = str(_protocol_order(out_dir).get("name") or out_dir.name)
    markdown = _markdown(table, rows, name=name, n_boot=n_boot, ci=ci, levels=levels)
    return {
        "online_curves.csv": write_text_atomic(
            results_dir / "online_curves.csv", _csv(CURVE_COLUMNS, [*table, *levels])
        ),
        "online_curves.md": write_text_atomic(results_dir / "online_curves.md", markdown),
        "online_curves.png": _plot(table, results_dir / "online_curves.png", ci=ci, levels=levels),
    }
