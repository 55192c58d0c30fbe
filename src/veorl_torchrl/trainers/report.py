"""The report of a run: loss curves and evaluation curves as PNG, the history as CSV, ``metrics.json``."""

from __future__ import annotations

import csv
import itertools
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from veorl_torchrl.atomic_files import atomic_path
from veorl_torchrl.data.dataset_dir import write_json_atomic

__all__ = [
    "flat_config",
    "log_config",
    "plot_evaluations",
    "plot_online",
    "plot_history",
    "save_figure",
    "write_history_csv",
    "write_metrics",
]

# The curves drawn per stage: (panel title, scalar names).
PANELS = {
    "ban": [
        ("plan-net image NLL", ["ban/loss_plan_image"]),
        ("VQ", ["ban/loss_vq_codebook", "ban/loss_vq_commitment"]),
        ("plan KL / BC / MMD", ["ban/loss_plan_kl", "ban/loss_plan_bc", "ban/loss_mmd"]),
        ("codebook", ["ban/perplexity", "ban/codes_in_use"]),
    ],
    "world_model": [
        ("image NLL", ["world_model/loss_trunk_image", "world_model/loss_plan_target_image",
                       "world_model/loss_plan_source_image"]),
        ("reward NLL", ["world_model/loss_trunk_reward"]),
        ("KL", ["world_model/trunk_kl", "world_model/plan_target_kl", "world_model/plan_source_kl"]),
        ("behaviour cloning", ["world_model/loss_plan_target_bc", "world_model/loss_plan_source_bc",
                               "world_model/loss_mmd"]),
    ],
    "policy": [
        ("actor", ["actor/loss_actor"]),
        ("critic", ["value/loss_value", "value/value_mean"]),
        ("imagined return", ["actor/return_mean"]),
        ("rewards (task / intrinsic)", ["actor/reward_task", "actor/reward_intrinsic", "actor/entropy"]),
    ],
}  # fmt: skip


def save_figure(fig: Figure, path: str | os.PathLike) -> Path:
    """Save a matplotlib figure as PNG atomically (temporary file, then rename)."""
    path = Path(path)
    with atomic_path(path, suffix=path.suffix) as tmp:  # savefig reads the format from the suffix
        fig.savefig(tmp, dpi=100)
    return path


def _number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def plot_history(history: Sequence[dict[str, Any]], path: str | os.PathLike) -> Path:
    """Loss curves: one row of panels per stage that has rows in ``history``, over the update count."""
    stages = [s for s in PANELS if any(r.get("stage") == s for r in history)]
    fig = Figure(figsize=(16, 3.2 * max(1, len(stages))), layout="constrained")
    axes = fig.subplots(max(1, len(stages)), 4, squeeze=False)
    for row_axes, stage in zip(axes, stages, strict=False):
        rows = [r for r in history if r.get("stage") == stage]
        for ax, (title, names) in zip(row_axes, PANELS[stage], strict=True):
            for name in names:
                points = [(r["update"], r[name]) for r in rows if _number(r.get(name))]
                if points:
                    x, y = zip(*points, strict=True)
                    ax.plot(x, y, label=name.split("/", 1)[1], marker="." if len(points) < 20 else None)
            ax.set_title(f"{stage}: {title}", fontsize=9)
            ax.set_xlabel("update")
            if ax.lines:
                ax.legend(fontsize=7)
    if not stages:
        axes[0][0].set_title("no training rows yet")
    return save_figure(fig, path)


def plot_evaluations(evaluations: Sequence[dict[str, Any]], path: str | os.PathLike) -> Path:
    """Success rate and return (mean +- std over episodes) against the number of policy updates; with
    ``predicted_return_mean`` in the evaluations also the return the world model predicts for those episodes."""
    fig = Figure(figsize=(10, 3.5), layout="constrained")
    ax_s, ax_r = fig.subplots(1, 2)
    x = [e["policy_updates"] for e in evaluations]
    rated = [(e["policy_updates"], e["success_rate"]) for e in evaluations if e.get("success_rate") is not None]
    if rated:
        ax_s.plot(*zip(*rated, strict=True), marker="o")
        ax_s.set_ylim(-0.05, 1.05)
    ax_s.set_title(f"success rate ({evaluations[0]['episodes'] if evaluations else 0} episodes)")
    mean = [e["return_mean"] for e in evaluations]
    std = [e["return_std"] for e in evaluations]
    ax_r.errorbar(x, mean, yerr=std, marker="o", capsize=3, label="real")
    predicted = [(e["policy_updates"], e["predicted_return_mean"]) for e in evaluations
                 if e.get("predicted_return_mean") is not None]  # fmt: skip
    if predicted:  # the world model's reward along the same real episodes: the gap is model exploitation
        ax_r.plot(*zip(*predicted, strict=True), marker="x", linestyle="--", label="world model's prediction")
        ax_r.legend()
    ax_r.set_title("return (mean +- std)")
    for ax in (ax_s, ax_r):
        ax.set_xlabel("policy updates")
    return save_figure(fig, path)


def plot_online(online: dict[str, Any], evaluations: Sequence[dict[str, Any]], path: str | os.PathLike) -> Path:
    """The online phase against env steps (the paper's offline-to-online curve): the evaluations' success rate
    and return made during it, and each collected episode's return (exploring, so below the evaluated one)."""
    fig = Figure(figsize=(10, 3.5), layout="constrained")
    ax_s, ax_r = fig.subplots(1, 2)
    during = [e for e in evaluations if e.get("env_steps") is not None]
    rated = [(e["env_steps"], e["success_rate"]) for e in during if e.get("success_rate") is not None]
    if rated:
        ax_s.plot(*zip(*rated, strict=True), marker="o")
        ax_s.set_ylim(-0.05, 1.05)
    ax_s.set_title("success rate (evaluation)")
    if during:
        ax_r.errorbar(
            [e["env_steps"] for e in during],
            [e["return_mean"] for e in during],
            yerr=[e["return_std"] for e in during],
            marker="o",
            capsize=3,
            label="evaluation (mode)",
        )
    steps = list(itertools.accumulate(online.get("lengths", [])))
    if steps:
        ax_r.plot(steps, online["returns"], marker=".", linestyle=":", label="collected episodes (exploring)")
    ax_r.legend()
    ax_r.set_title("return")
    for ax in (ax_s, ax_r):
        ax.set_xlabel("online env steps")
    return save_figure(fig, path)


def write_history_csv(history: Sequence[dict[str, Any]], path: str | os.PathLike) -> Path:
    """All rows of ``history`` in one CSV (columns: the union of the rows' keys, in first-seen order)."""
    fields: list[str] = []
    for row in history:
        fields += [k for k in row if k not in fields]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(history)
    return Path(path)


def write_metrics(path: str | os.PathLike, metrics: dict[str, Any]) -> Path:
    """``metrics.json``, written atomically."""
    return write_json_atomic(path, metrics)


def flat_config(config: Mapping[str, Any], prefix: str = "") -> dict[str, bool | int | float | str]:
    """A nested config as one level of dotted keys (``{"optim": {"lr": 1e-3}}`` -> ``{"optim.lr": 1e-3}``);
    values that are not bool, int, float or str (None, lists) become their ``str``, as hyperparameter tables
    (TensorBoard's ``add_hparams``) take only those types."""
    flat: dict[str, bool | int | float | str] = {}
    for key, value in config.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flat_config(value, prefix=f"{name}."))
        else:
            flat[name] = value if isinstance(value, bool | int | float | str) else str(value)
    return flat


def log_config(logger: Any, config: Mapping[str, Any]) -> None:
    """Send the resolved run config to a TorchRL logger (``logger.log_hparams``; the CSV logger writes it to
    ``texts/hparams0.txt``) as :func:`flat_config`; nothing when ``logger`` is None."""
    if logger is not None:
        logger.log_hparams(flat_config(config))
