"""What each command of the ``veorl`` command line does, given its composed config (also used by ``examples/``).

* :func:`collect` (``configs/commands/collect.yaml``): an offline target dataset from a scripted behaviour policy;
* :func:`make_source` (``configs/commands/make_source.yaml``): an action-free source clip set, simulated or imported;
* :func:`train_run` (``configs/train.yaml``): the three stages, evaluation and the report;
* :func:`evaluate_run` (``configs/train.yaml`` plus ``checkpoint``): evaluate a run's checkpoint;
* :func:`reference_run` (``configs/train.yaml`` plus ``policy``): a scripted reference policy on a run's
  evaluation episodes;
* :func:`demo` (``configs/commands/demo.yaml``): collect a small Meta-World dataset and source set, train, report.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

__all__ = [
    "collect",
    "demo",
    "evaluate_run",
    "make_source",
    "reference_run",
    "summarize_metrics",
    "train_run",
]


def _check_options(options: dict, schema: type, where: str) -> None:
    """Refuse an unknown key or a value of the wrong type of a command's config (its dataclass's annotations), as
    one line naming the key (``where`` is put before it: ``"collect."`` in demo), before anything is written."""
    from veorl_torchrl.config import ConfigError
    from veorl_torchrl.config_overrides import option_error

    message = option_error(options, schema, prefix=where)
    if message is not None:
        raise ConfigError(message)


def collect(cfg: DictConfig, where: str = "") -> dict:
    """Collect a target dataset; prints and returns its metadata. ``where``: the prefix of the config's keys in
    error messages (``"collect."`` in :func:`demo`)."""
    from veorl_torchrl.collection.collect import CollectConfig, collect_dataset

    options = OmegaConf.to_container(cfg, resolve=True)
    progress = options.pop("progress", True)
    _check_options(options, CollectConfig, where)
    metadata = collect_dataset(CollectConfig(**options), progress=progress)
    stats = metadata["statistics"]
    success = "n/a" if stats["success_rate"] is None else f"{stats['success_rate']:.2f}"
    print(
        f"{stats['episodes']} episodes, {stats['steps']} steps in {options['out_dir']}: success rate {success}, "
        f"return {stats['return_mean']:.1f} +- {stats['return_std']:.1f}"
    )
    return metadata


def make_source(cfg: DictConfig, where: str = "") -> dict:
    """Simulate (or, with ``import.kind``, import) a source clip set; prints and returns its metadata. ``where``:
    the prefix of the config's keys in error messages (``"source."`` in :func:`demo`)."""
    from veorl_torchrl.collection.source_set import SourceSetConfig, build_source_set, import_videos

    options = OmegaConf.to_container(cfg, resolve=True)
    progress = options.pop("progress", True)
    imported = options.pop("import")
    if imported["kind"] is not None:
        # the top-level sizes and lengths reach every loader, even when import.options is replaced whole
        shared = {key: options[key] for key in ("image_size", "min_length", "max_length") if key in options}
        loader_options = {**shared, **imported["options"]}
        metadata, report = import_videos(
            imported["kind"], imported["root"], options["out_dir"], progress=progress, **loader_options
        )
        print(report.summary())
    else:
        _check_options(options, SourceSetConfig, where)
        metadata = build_source_set(SourceSetConfig(**options), progress=progress)
    stats = metadata["statistics"]
    print(f"{stats['clips']} clips, {stats['frames']} frames in {options['out_dir']}")
    return metadata


def summarize_metrics(metrics: dict[str, Any], run_dir: str | Path) -> str:
    """A few lines on a finished (or stopped) run for the terminal."""
    if metrics.get("status") == "gated":
        return (
            f"stopped at the BAN gate after {metrics['update']} updates: {metrics['gate']['verdict']}. "
            f"The gate's report: {run_dir}/ban_gate.json; run the same command again to go on past the gate."
        )
    if metrics.get("status") != "finished":
        again = "again"
        if str(metrics.get("reason")).startswith("stop_after"):
            again = "again without stop_after (or with a larger one)"
        return (
            f"stopped after {metrics['update']} updates ({metrics.get('reason')}); run the same command {again} "
            f"to resume ({run_dir})."
        )
    final = metrics["final_eval"]
    success = "n/a" if final.get("success_rate") is None else f"{final['success_rate']:.2f}"
    return (
        f"done: {metrics['updates']} updates in {metrics['train_time_s']:.0f} s of training "
        f"({metrics['wall_time_s']:.0f} s wall). Final evaluation over {final['episodes']} episodes: success rate "
        f"{success}, return {final['return_mean']:.1f} +- {final['return_std']:.1f}.\nReport: {run_dir}/ "
        f"(metrics.json, losses.png, eval.png, videos/, imagined.mp4)"
    )


def train_run(cfg: DictConfig) -> dict:
    """Train, evaluate and write the report of one run."""
    from veorl_torchrl.trainers.run import train

    metrics = train(cfg)
    if "rank" not in metrics:  # a data-parallel run's other ranks: rank 0 prints the summary
        print(summarize_metrics(metrics, cfg.run_dir))
    return metrics


def _print_evaluation(summary: dict[str, Any], suffix: str = "") -> None:
    success = "n/a" if summary.get("success_rate") is None else f"{summary['success_rate']:.2f}"
    print(
        f"{summary['episodes']} episodes: success rate {success}, return {summary['return_mean']:.1f} +- "
        f"{summary['return_std']:.1f}{suffix}"
    )


def evaluate_run(cfg: DictConfig, checkpoint: str | None = None, out: str | None = None) -> dict:
    """Evaluate the checkpoint of a run (default ``<run_dir>/checkpoint.pt``)."""
    from veorl_torchrl.trainers.run import evaluate_checkpoint

    summary = evaluate_checkpoint(cfg, checkpoint=checkpoint, out=out)
    _print_evaluation(summary)
    return summary


def reference_run(cfg: DictConfig, policy: str | None) -> dict:
    """Evaluate the scripted reference ``policy`` (``zero`` or ``random``) on the evaluation episodes of a run of
    ``cfg``; writes ``<run_dir>/metrics.json`` as a finished run's and returns it."""
    from veorl_torchrl.trainers.reference import evaluate_reference

    metrics = evaluate_reference(cfg, policy)
    _print_evaluation(metrics["final_eval"], f" (policy={policy}; {cfg.run_dir}/metrics.json)")
    return metrics


def demo(collect_cfg: DictConfig, source_cfg: DictConfig, train_cfg: DictConfig) -> dict:
    """Collect (resumable), build the source set (resumable), train (resumable); returns the run's metrics."""
    started = time.perf_counter()
    print("[demo] 1/3 target dataset")
    collect(collect_cfg, where="collect.")
    print("[demo] 2/3 source clips")
    make_source(source_cfg, where="source.")
    print("[demo] 3/3 training")
    metrics = train_run(train_cfg)
    print(f"[demo] total wall time {time.perf_counter() - started:.0f} s")
    return metrics
