"""The training instruments of a run, read from its own logs: is each VeoRL mechanism doing its job?

A run folder holds ``history.csv`` (the logged scalars per update and stage,
:func:`~veorl_torchrl.trainers.report.write_history_csv`) and ``metrics.json`` (the evaluations). From them
:func:`training_instruments` takes, per stage, the first and last logged value of each of :data:`INSTRUMENTS`
(codebook health, encoder health, trunk KL, plan-net sequence lengths, actor entropy and imagined rewards), the
trunk KL in units of its configured free nats (``trunk_kl_over_free_nats``: near 1 or below, the KL sits on the
floor where it gets no gradient) and the world model's predicted return against the real one along the evaluation
episodes (``imagined_vs_real``: a predicted return far above the real one is model exploitation).
:func:`plot_training_instruments` draws them over the updates (``instruments.png``); :func:`run_instruments`
does both for a run folder. Columns a run did not log are skipped.

Examples:
    >>> rows = [{"update": 1, "stage": "world_model", "world_model/trunk_kl": 3.0},
    ...         {"update": 2, "stage": "world_model", "world_model/trunk_kl": 0.5}]
    >>> training_instruments(rows, free_nats=1.0)["trunk_kl_over_free_nats"]
    {'free_nats': 1.0, 'first': 3.0, 'last': 0.5}
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from veorl_torchrl.trainers.report import save_figure

__all__ = [
    "FIGURE_FILE",
    "HISTORY_FILE",
    "INSTRUMENTS",
    "plot_training_instruments",
    "read_history",
    "run_instruments",
    "training_instruments",
]

HISTORY_FILE = "history.csv"
METRICS_FILE = "metrics.json"
FIGURE_FILE = "instruments.png"
TRUNK_KL = "world_model/trunk_kl"
CODEBOOK = ("ban/codes_in_use", "ban/perplexity", "ban/source_codes_in_use", "ban/codes_shared")
EMBED_VAR = ("ban/embed_var", "ban/source_embed_var", "world_model/embed_var", "world_model/source_embed_var")
# The figure's panels: (title, columns, columns on a right-hand axis, log scale).
PANELS = (
    ("codebook usage", CODEBOOK, (), False),
    ("code restarts", ("ban/restarts",), (), False),
    ("encoder health: embedding variance", EMBED_VAR, (), True),
    ("trunk KL (dashed: free nats)", (TRUNK_KL,), (), False),
    ("plan-net sequence length", ("world_model/plan_target_length", "world_model/plan_source_length"), (), False),
    ("actor entropy", ("actor/entropy",), (), False),
    ("imagined rewards: task (left) vs intrinsic (right)", ("actor/reward_task",), ("actor/reward_intrinsic",), False),
)
# The columns summarised: those of the panels and the actor's imagined return.
INSTRUMENTS = (*(name for _, left, right, _ in PANELS for name in (*left, *right)), "actor/return_mean")


def read_history(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a ``history.csv``: ``stage`` as text, every other non-empty cell as a float (cells that are
    empty, the columns a row's stage does not log, or not a number are left out)."""
    rows = []
    with open(path, newline="") as f:
        for raw in csv.DictReader(f):
            row: dict[str, Any] = {}
            for key, text in raw.items():
                if key is None or text in (None, ""):
                    continue
                if key == "stage":
                    row[key] = text
                    continue
                try:
                    row[key] = float(text)
                except ValueError:
                    continue
            rows.append(row)
    return rows


def _finite(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _series(rows: Sequence[dict[str, Any]], name: str) -> list[tuple[float, float]]:
    """``(update, value)`` of the rows that logged ``name`` (the row's position where it has no update)."""
    return [(float(r.get("update", i)), float(r[name])) for i, r in enumerate(rows) if _finite(r.get(name))]


def _first_last(rows: Sequence[dict[str, Any]], name: str) -> dict[str, float | int] | None:
    points = _series(rows, name)
    if not points:
        return None
    (u0, v0), (u1, v1) = points[0], points[-1]
    return {"first": v0, "last": v1, "first_update": int(u0), "last_update": int(u1), "logged": len(points)}


def _imagined_vs_real(evaluations: Sequence[dict[str, Any]] | None) -> dict[str, Any]:
    if evaluations is None:
        return {"missing": METRICS_FILE}
    rated = [e for e in evaluations if _finite(e.get("predicted_return_mean")) and _finite(e.get("return_mean"))]
    if not rated:
        return {"missing": "predicted_return_mean"}
    return {
        "policy_updates": [e.get("policy_updates") for e in rated],
        "return_mean": [float(e["return_mean"]) for e in rated],
        "predicted_return_mean": [float(e["predicted_return_mean"]) for e in rated],
        "last_gap": float(rated[-1]["predicted_return_mean"]) - float(rated[-1]["return_mean"]),
    }


def training_instruments(
    history: Sequence[dict[str, Any]],
    *,
    free_nats: float | None = None,
    evaluations: Sequence[dict[str, Any]] | None = None,
) -> dict[str, Any]:
    """The instruments of a run's history (rows as :func:`read_history` gives them).

    Args:
        history: the logged rows (``update``, ``stage`` and the scalars).
        free_nats: the trunk KL's floor (``algorithm.world_model.trunk.free_nats``); None: no ratio.
        evaluations: ``metrics.json``'s ``evaluations`` (None: there is no metrics.json).

    Returns:
        ``{"stages": {stage: {column: {"first", "last", "first_update", "last_update", "logged"}}},
        "trunk_kl_over_free_nats": {"free_nats", "first", "last"} (None without a logged trunk KL or a positive
        free_nats), "imagined_vs_real": {"policy_updates", "return_mean", "predicted_return_mean", "last_gap"}
        (predicted less real at the last evaluation) or {"missing": what}}``. Only columns the run logged appear.
    """
    stages: dict[str, dict[str, Any]] = {}
    for stage in dict.fromkeys(str(r.get("stage")) for r in history):
        rows = [r for r in history if str(r.get("stage")) == stage]
        found = {name: _first_last(rows, name) for name in INSTRUMENTS}
        found = {name: values for name, values in found.items() if values is not None}
        if found:
            stages[stage] = found
    kl = _first_last(history, TRUNK_KL)
    ratio = None
    if kl is not None and free_nats is not None and free_nats > 0:
        ratio = {"free_nats": float(free_nats), "first": kl["first"] / free_nats, "last": kl["last"] / free_nats}
    return {"stages": stages, "trunk_kl_over_free_nats": ratio, "imagined_vs_real": _imagined_vs_real(evaluations)}


def plot_training_instruments(
    history: Sequence[dict[str, Any]],
    path: str | os.PathLike,
    *,
    free_nats: float | None = None,
    evaluations: Sequence[dict[str, Any]] | None = None,
) -> Path:
    """A grid of small panels over the updates (:data:`PANELS`, and the predicted against the real evaluation
    return); dotted lines mark where a stage starts. Saves a PNG to ``path`` and returns it."""
    fig = Figure(figsize=(18, 7), layout="constrained")
    axes = fig.subplots(2, 4).flatten()
    stage_starts = [
        float(r["update"])
        for prev, r in zip(history, history[1:], strict=False)
        if prev.get("stage") != r.get("stage") and _finite(r.get("update"))
    ]
    for ax, (title, names, right, log) in zip(axes, PANELS, strict=False):
        _curves(ax, history, names, log)
        if TRUNK_KL in names and ax.lines and free_nats is not None:
            ax.axhline(free_nats, color="gray", linestyle="--", label=f"free nats {free_nats:g}")
        twin = ax.twinx() if any(_series(history, name) for name in right) else None
        if twin is not None:
            _curves(twin, history, right, log, color="tab:orange")
            twin.legend(fontsize=6, loc="lower right")
        _finish(ax, title, stage_starts, log)
    ax = axes[len(PANELS)]
    real = _imagined_vs_real(evaluations)
    if "missing" not in real:
        ax.plot(real["policy_updates"], real["return_mean"], marker="o", label="real")
        ax.plot(real["policy_updates"], real["predicted_return_mean"], marker="x", linestyle="--", label="imagined")
    _finish(ax, "evaluation return: world model's vs real", [], False, xlabel="policy updates")
    return save_figure(fig, path)


def _curves(ax, history: Sequence[dict[str, Any]], names: Sequence[str], log: bool, **style: Any) -> None:
    for name in names:
        points = [(u, v) for u, v in _series(history, name) if v > 0 or not log]
        if points:
            x, y = zip(*points, strict=True)
            ax.plot(x, y, label=name, marker="." if len(points) < 20 else None, **style)


def _finish(ax, title: str, stage_starts: list[float], log: bool, *, xlabel: str = "update") -> None:
    ax.set_title(title, fontsize=9)
    if not ax.lines:
        ax.text(0.5, 0.5, "not logged", ha="center", va="center", transform=ax.transAxes, color="gray")
        return
    low, high = ax.get_xlim()
    for x in stage_starts:  # only the stage starts inside the logged range
        if low < x < high:
            ax.axvline(x, color="black", linestyle=":", linewidth=0.8)
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.legend(fontsize=6, loc="upper left")


def run_instruments(
    run_dir: str | os.PathLike, out_dir: str | os.PathLike, *, free_nats: float | None = None
) -> tuple[dict[str, Any], Path | None]:
    """:func:`training_instruments` of a run folder's ``history.csv`` (and ``metrics.json``'s evaluations, when
    there), with :func:`plot_training_instruments` to ``<out_dir>/instruments.png``. Returns the instruments and
    the figure's path; a folder without ``history.csv`` gives ``({"missing": "history.csv"}, None)``."""
    run_dir = Path(run_dir)
    if not (run_dir / HISTORY_FILE).is_file():
        return {"missing": HISTORY_FILE}, None
    history = read_history(run_dir / HISTORY_FILE)
    evaluations = None
    if (run_dir / METRICS_FILE).is_file():
        evaluations = json.loads((run_dir / METRICS_FILE).read_text()).get("evaluations") or []
    args = dict(free_nats=free_nats, evaluations=evaluations)
    figure = plot_training_instruments(history, Path(out_dir) / FIGURE_FILE, **args)
    return training_instruments(history, **args), figure
