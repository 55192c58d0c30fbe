"""Latent-behaviour analysis of a trained VeoRL world model (the paper's t-SNE of constant-behaviour action chunks).

The behaviour abstraction network (BAN) labels every transition ``o_{t-1} -> o_t`` of a dataset with one of its
``K`` codes (:func:`label_dataset`). From those labels this module measures

* how the codebook is used, per domain (:func:`codebook_usage`: counts, codes in use, perplexity);
* whether a code stands for a consistent way of acting: the real actions ``a_{t:t+L}`` of the windows of ``L``
  consecutive transitions during which the code stays constant (:func:`constant_chunks`) are clustered with
  k-means (:func:`cluster_actions`, ``k`` = the number of distinct codes among the chunks) and compared with
  the codes by normalized mutual information (:func:`normalized_mutual_information`: 1 when the action
  clusters are the codes, about 0 when they are unrelated);
* what the codes look like: a t-SNE of the action chunks coloured by code (:func:`tsne_2d`, the paper's
  figure) and example frame pairs per code from the target data and from the action-free source clips.

:func:`analyze` writes all of it as ``latent_behaviors.png`` and ``latent_behaviors.json``;
:func:`analyze_run` does so for a run folder (``checkpoint.pt``). The t-SNE needs scikit-learn
(``pip install scikit-learn``); everything else needs only numpy, torch and matplotlib.

Examples:
    >>> import numpy as np
    >>> normalized_mutual_information(np.array([0, 0, 1, 1]), np.array([5, 5, 7, 7]))
    1.0
    >>> codebook_usage(np.array([0, 0, 1, 3]), 4)["codes_in_use"]
    3
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from torch import Tensor

from veorl_torchrl.analysis.action_clusters import (
    _MIN_TSNE_POINTS,
    _tsne_perplexity,
    cluster_actions,
    normalized_mutual_information,
    tsne_2d,
)
from veorl_torchrl.analysis.hidden_truth import hidden_source_truth, hidden_target_positions, label_truth_report
from veorl_torchrl.analysis.intrinsic_report import intrinsic_report
from veorl_torchrl.analysis.latent_figure import _code_colors, _examples, _mosaic, _plot, _shown_codes
from veorl_torchrl.analysis.latent_labels import (
    LatentLabels,
    _constant_runs,
    codebook_usage,
    constant_chunks,
    label_dataset,
    labels_from_frames,
)
from veorl_torchrl.analysis.training_instruments import run_instruments
from veorl_torchrl.config import ConfigError, to_train_config
from veorl_torchrl.data import keys
from veorl_torchrl.data.dataset_dir import write_json_atomic
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.trainers.build import build_world_model_run, check_inputs
from veorl_torchrl.trainers.checkpoint import load_checkpoint
from veorl_torchrl.trainers.label_cache import frame_labels

__all__ = [
    "FIGURE_FILE",
    "STAGE1_FIGURE_FILE",
    "SUMMARY_FILE",
    "LatentLabels",
    "analyze",
    "analyze_run",
    "cluster_actions",
    "codebook_usage",
    "constant_chunks",
    "describe_labels",
    "label_dataset",
    "labels_from_frames",
    "normalized_mutual_information",
    "tsne_2d",
]

FIGURE_FILE = "latent_behaviors.png"
STAGE1_FIGURE_FILE = "latent_behaviors_stage1.png"
SUMMARY_FILE = "latent_behaviors.json"
CHECKPOINT_FILE = "checkpoint.pt"


def analyze(
    world_model: VeoRLWorldModel,
    target_data: TensorDictBase,
    source_data: TensorDictBase | None = None,
    *,
    out_dir: str | os.PathLike,
    seed: int = 0,
    chunk_length: int = 4,
    examples_per_code: int = 3,
    codes_shown: int = 6,
    max_points: int = 2000,
    perplexity: float = 30.0,
    batch_frames: int = 512,
    stage1_labels: dict[str, Tensor] | None = None,
    final_labels: dict[str, Tensor] | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Label the target (and source) data with the BAN and write ``latent_behaviors.png`` and ``.json``.

    The figure holds the codebook usage of both domains, the t-SNE of the target's constant-code action chunks
    coloured by code (at most ``max_points`` of them) and, for the ``codes_shown`` codes the target data uses
    most, ``examples_per_code`` random frame pairs ``prev | next`` from each domain (a gray cell: fewer
    examples of that code). ``k`` of the k-means is the number of distinct codes among the chunks.

    Args:
        target_data, source_data: flat frame TensorDicts (as :func:`label_dataset`); the target needs
            ``action``.
        out_dir: where both files go (created; each written atomically).
        seed: seeds the k-means, the t-SNE, its subsample and the examples.
        chunk_length: transitions per action chunk (4, the paper's ``a_{t:t+4}``).
        stage1_labels: per-frame codes of the data by ``"target"`` (and ``"source"``) as a checkpoint's
            ``ban_labels`` hold them (the BAN as stage 1 left it, :func:`labels_from_frames`): also described, the
            same way, in ``latent_behaviors_stage1.png`` (summary ``stage1``, or ``{"skipped": reason}``).
        final_labels: the same per-frame codes of ``world_model``'s BAN, when the caller has them already
            (:func:`analyze_run` labels each dataset once for this and its ``truth``); None labels the data here.

    Returns:
        The JSON summary: ``seed``, ``num_codes``, ``chunk_length``, ``target`` and ``source`` (None without
        source data), each ``{"transitions", "counts", "fraction", "codes_in_use", "perplexity"}``,
        ``num_chunks``, ``chunk_codes_in_use``, ``k``, ``nmi``, ``tsne_points``, ``tsne_perplexity`` (None
        without a t-SNE), ``examples`` (``{"codes", "target", "source"}``: the shown codes and their
        ``[prev, next]`` frame rows), with ``stage1_labels`` ``stage1`` (the same numbers of those labels), and
        ``files`` (``figure``, ``summary``, with ``stage1_labels`` ``figure_stage1``).

    Raises:
        ValueError: no target transitions, no constant-code chunk (try a shorter ``chunk_length``), or a bad
            argument (named).
    """
    _check_int_arguments(chunk_length=chunk_length, examples_per_code=examples_per_code, codes_shown=codes_shown)
    if keys.ACTION not in target_data.keys():
        raise KeyError(
            f"analyze: target_data has no '{keys.ACTION}' key (it has {sorted(map(str, target_data.keys()))}); the "
            "action chunks come from the target data: pass the target dataset (load_cache(..., kind='target'))."
        )
    out = Path(out_dir)
    num_codes = int(world_model.ban.num_codes)

    def labelled(name: str, data: TensorDictBase) -> LatentLabels:
        if final_labels is not None and name in final_labels:
            return labels_from_frames(data, final_labels[name], num_codes)
        return label_dataset(
            world_model, data, batch_frames=batch_frames, progress=progress, desc=f"labelling {name} transitions"
        )

    target = labelled("target", target_data)
    if len(target) == 0:
        raise ValueError(
            f"analyze: target_data ({target_data.batch_size[0]} frames) has no transition inside an episode "
            "(every episode has one frame); pass episodes of at least two frames."
        )
    source = None
    if source_data is not None:
        source = labelled("source", source_data)
        if len(source) == 0:
            raise ValueError(
                f"analyze: source_data ({source_data.batch_size[0]} frames) has no transition inside a clip; pass "
                "clips of at least two frames, or source_data=None."
            )
    settings = dict(
        seed=seed,
        chunk_length=chunk_length,
        examples_per_code=examples_per_code,
        codes_shown=codes_shown,
        max_points=max_points,
        perplexity=perplexity,
    )
    data = (target_data, source_data)
    summary = {"seed": seed, **describe_labels(target, source, *data, figure_path=out / FIGURE_FILE, **settings)}
    files = {"figure": str(out / FIGURE_FILE), "summary": str(out / SUMMARY_FILE)}
    if stage1_labels:  # a checkpoint without cached labels holds none (or an empty dict)
        try:
            stage1 = {
                name: labels_from_frames(frames, stage1_labels[name], target.num_codes)
                for name, frames in zip(("target", "source"), data, strict=True)
                if frames is not None and name in stage1_labels
            }
            if "target" not in stage1:
                raise ValueError(f"the stage-1 labels hold no target labels (only {sorted(stage1_labels)})")
            summary["stage1"] = describe_labels(
                stage1["target"], stage1.get("source"), *data, figure_path=out / STAGE1_FIGURE_FILE, **settings
            )
            files["figure_stage1"] = str(out / STAGE1_FIGURE_FILE)
        except ValueError as err:  # e.g. no constant-code chunk among the stage-1 labels
            summary["stage1"] = {"skipped": str(err)}
    summary["files"] = files
    write_json_atomic(out / SUMMARY_FILE, summary)
    return summary


def describe_labels(
    target: LatentLabels,
    source: LatentLabels | None,
    target_data: TensorDictBase,
    source_data: TensorDictBase | None,
    *,
    figure_path: Path,
    seed: int,
    chunk_length: int,
    examples_per_code: int,
    codes_shown: int,
    max_points: int,
    perplexity: float,
) -> dict[str, Any]:
    """What :func:`analyze` measures of given labels (of ``target_data`` / ``source_data``, e.g. those a checkpoint
    stored at the stage hand-over): writes the figure to ``figure_path`` and returns the summary's numbers
    (:func:`analyze`'s summary less ``seed`` and ``files``). Raises ``ValueError`` without a constant-code chunk."""
    num_codes = target.num_codes
    usage = {"target": {"transitions": len(target), **codebook_usage(target.index, num_codes)}, "source": None}
    if source is not None:
        usage["source"] = {"transitions": len(source), **codebook_usage(source.index, num_codes)}

    chunks, chunk_code = constant_chunks(target, chunk_length)
    if len(chunk_code) == 0:
        longest = int(_constant_runs(target)[1].max())
        raise ValueError(
            f"analyze: no chunk of {chunk_length} consecutive target transitions with one constant latent "
            f"behaviour (the longest constant run is {longest} transition(s), over {len(target)} transitions "
            f"and {usage['target']['codes_in_use']} codes in use); pass a shorter chunk length: "
            f"--chunk-length {max(longest, 1)} (veorl analyze) or chunk_length={max(longest, 1)} (Python)."
        )
    k = int(torch.unique(chunk_code).numel())
    clusters = cluster_actions(chunks, k, seed)
    nmi = normalized_mutual_information(chunk_code, clusters)

    tsne = None
    tsne_perplexity = None
    if len(chunk_code) >= _MIN_TSNE_POINTS:
        points, rows = tsne_2d(chunks, seed, perplexity, max_points=max_points)
        tsne = (points, chunk_code.numpy()[rows])
        tsne_perplexity = _tsne_perplexity(perplexity, len(rows))

    rng = np.random.default_rng(seed)
    shown = _shown_codes(usage["target"], usage["source"], codes_shown)
    examples = {
        "codes": shown,
        "target": _examples(target, shown, examples_per_code, rng),
        "source": _examples(source, shown, examples_per_code, rng) if source is not None else None,
    }
    summary = {
        "num_codes": num_codes,
        "chunk_length": chunk_length,
        "target": usage["target"],
        "source": usage["source"],
        "num_chunks": int(len(chunk_code)),
        "chunk_codes_in_use": k,
        "k": k,
        "nmi": nmi,
        "tsne_points": 0 if tsne is None else int(len(tsne[1])),
        "tsne_perplexity": tsne_perplexity,
        "examples": examples,
    }
    mosaics = {
        "target": _mosaic(target_data, examples["target"], examples_per_code),
        "source": _mosaic(source_data, examples["source"], examples_per_code) if source is not None else None,
    }
    _plot(figure_path, summary, _code_colors(num_codes), tsne, mosaics, shown)
    return summary


def _check_int_arguments(**values: Any) -> None:
    """Refuse an argument of :func:`analyze` that is not an int >= 1, naming it as ``veorl analyze`` (for
    ``chunk_length``) and Python do, before any labelling."""
    for name, value in values.items():
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            option = " (--chunk-length of veorl analyze; the paper uses 4)" if name == "chunk_length" else ""
            raise ValueError(f"analyze: {name}={value!r}; expected an int >= 1{option}.")


def _check_out_dir(out_dir: str | os.PathLike | None) -> None:
    """Refuse an output folder that is a file (or lies under one) before any labelling."""
    if out_dir is None:
        return
    for path in (Path(out_dir), *Path(out_dir).parents):
        if path.exists():
            if not path.is_dir():
                where = "is a file" if path == Path(out_dir) else f"lies under the file {path}"
                raise ConfigError(
                    f"analyze_run: out_dir={str(out_dir)!r} (--out of veorl analyze) {where}; it must be a folder "
                    "(created if missing): choose another."
                )
            return


def _check_data_dirs(cfg: DictConfig, target_dir: str | None, source_dir: str | None) -> None:
    """Refuse a dataset folder of the run (or the one passed for it) that is not a folder here, naming the option
    that points to the folder where it is now, before any cache is opened."""
    from veorl_torchrl.trainers.build import _uses_source

    names = {"target": target_dir, "source": source_dir}
    for name, given in names.items():
        if name == "source" and not _uses_source(cfg):
            continue
        folder = cfg.data.get(f"{name}_dir")
        if folder is not None and Path(folder).is_dir():
            continue
        if given is not None:
            what = f"--{name}-dir {given!r} ({name}_dir= in Python): no such directory"
        else:
            what = f"the run's {name} dataset (data.{name}_dir={folder!r}) is not a folder here"
        raise FileNotFoundError(
            f"analyze_run: {what} (paths are read relative to the working directory {os.getcwd()!r}); pass the "
            f"folder where it is now: --{name}-dir DIR (veorl analyze) or {name}_dir=DIR (analyze_run)."
        )


def analyze_run(
    run_dir: str | os.PathLike,
    *,
    out_dir: str | os.PathLike | None = None,
    seed: int = 0,
    device: str | None = None,
    target_dir: str | None = None,
    source_dir: str | None = None,
    progress: bool = True,
    **kwargs: Any,
) -> dict[str, Any]:
    """:func:`analyze` the world model of a training run (``<run_dir>/checkpoint.pt``), with every instrument.

    The run's saved config is validated again, its caches are opened (the target dataset, and the source clips
    when the config trains on them) and the run's world model is rebuilt (alone:
    :func:`~veorl_torchrl.trainers.build_models.build_world_model_run`); it gets the checkpoint's weights. The
    summary gains ``truth`` (:func:`truth_reports`), ``stage1`` and ``latent_behaviors_stage1.png`` when the
    checkpoint holds the labels cached at the stage hand-over (``ban_labels``), ``intrinsic`` (the intrinsic
    reward's action dependence, :func:`~veorl_torchrl.analysis.intrinsic_report.intrinsic_report`, and
    ``intrinsic_action_dependence.png``) and ``instruments`` (from the run's ``history.csv`` and ``metrics.json``,
    :func:`~veorl_torchrl.analysis.training_instruments.run_instruments`, and ``instruments.png``); every figure
    is listed in ``files``.

    Args:
        run_dir: the run folder; the files go there unless ``out_dir`` is given.
        device: where the world model runs (default: the config's ``device``).
        target_dir, source_dir: the datasets, when they are no longer where the config says (e.g. a config
            with relative paths read from another working directory).
        kwargs: passed to :func:`analyze` (``chunk_length``, ``examples_per_code``, ``codes_shown``, ...).
    """
    run_dir = Path(run_dir)
    _check_out_dir(out_dir)
    _check_int_arguments(**{k: kwargs[k] for k in ("chunk_length", "examples_per_code", "codes_shown") if k in kwargs})
    path = run_dir / CHECKPOINT_FILE
    if not path.is_file():
        found = sorted(p.name for p in run_dir.iterdir())[:10] if run_dir.is_dir() else None
        where = f"it holds {found}" if found is not None else "the folder does not exist"
        raise FileNotFoundError(
            f"analyze_run: run_dir={str(run_dir)!r} has no {CHECKPOINT_FILE} ({where}); pass the folder of a "
            "training run (its run_dir), after at least one checkpoint was written."
        )
    state = load_checkpoint(path)
    if "world_model" not in state.get("modules", {}):
        raise KeyError(
            f"analyze_run: {path} holds no world-model weights (modules: {sorted(state.get('modules', {}))}); "
            "it was not written by a VeoRL training run."
        )
    config = dict(state["config"])
    config["data"] = dict(config.get("data", {}))
    for name, value in (("target_dir", target_dir), ("source_dir", source_dir)):
        if value is not None:
            config["data"][name] = str(value)
    if device is not None:
        config["device"] = device
    cfg = to_train_config(config)
    if torch.device(cfg.device).type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(
            f"analyze_run: the run's device={cfg.device!r} but torch sees no CUDA device here; pass device='cpu'."
        )
    _check_data_dirs(cfg, target_dir, source_dir)
    try:
        caches = check_inputs(cfg, progress=progress)
    except FileNotFoundError as err:
        raise FileNotFoundError(
            f"analyze_run: {err} (paths are read relative to the working directory {os.getcwd()!r}); pass "
            "--target-dir / --source-dir (veorl analyze), or target_dir=... / source_dir=... (analyze_run), if the "
            "data moved."
        ) from err
    run = build_world_model_run(cfg, caches)  # the world model alone: no actor, critic, loss or buffer
    run.world_model.load_state_dict(state["modules"]["world_model"])
    source = caches["source"].data if "source" in caches else None
    out = run_dir if out_dir is None else Path(out_dir)
    stage1 = state["modules"].get("ban_labels")
    # the final BAN's codes of every frame, computed once for the figure and for the truth reports
    final = {
        name: frame_labels(run.world_model, cache.data, progress=progress, desc=f"labelling {name} (final BAN)")
        for name, cache in caches.items()
    }
    summary = analyze(
        run.world_model,
        caches["target"].data,
        source,
        out_dir=out,
        seed=seed,
        stage1_labels=stage1,
        final_labels=final,
        progress=progress,
        **kwargs,
    )
    data_dirs = {"target": cfg.data.target_dir, "source": cfg.data.source_dir}
    summary["truth"] = truth_reports(int(run.world_model.ban.num_codes), caches, data_dirs, final, stage1, seed)
    summary["intrinsic"], intrinsic_figure = intrinsic_report(run, cfg, out, seed=seed)
    free_nats = cfg.algorithm.world_model.trunk.get("free_nats")
    summary["instruments"], instruments_figure = run_instruments(run_dir, out, free_nats=free_nats)
    for name, figure in (("intrinsic", intrinsic_figure), ("instruments", instruments_figure)):
        if figure is not None:
            summary["files"][name] = str(figure)
    write_json_atomic(summary["files"]["summary"], summary)
    return summary


def truth_reports(
    num_codes: int,
    caches: dict,
    data_dirs: dict[str, str | None],
    final_labels: dict[str, Tensor],
    stage1_labels: dict | None,
    seed: int,
) -> dict[str, Any]:
    """:func:`~veorl_torchrl.analysis.hidden_truth.label_truth_report` of the target and source data with the
    final BAN's per-frame codes ``final_labels`` (``"final"``) and, when the checkpoint holds the labels cached at
    the stage hand-over (``algorithm.world_model.cached_labels``), with the BAN as stage 1 left it (``"stage1"``).
    ``data_dirs`` maps ``"target"`` / ``"source"`` to the dataset folders. Positions (both domains) and the
    source's actions come from the hidden side files; the target's actions from its episodes. A set without side
    files (e.g. a target set collected before they existed) gets ``position_nmi`` null, and ``missing_side_files``
    counts its episodes."""
    truth: dict[str, Any] = {}
    for name, cache in caches.items():
        where = (data_dirs[name], cache.files, cache.episode_starts, len(cache.data))
        if name == "target":
            actions = cache.data[keys.ACTION] if keys.ACTION in cache.data.keys() else None
            positions, missing = hidden_target_positions(*where)
        else:
            actions, positions, missing = hidden_source_truth(*where)
        rows: dict[str, Any] = {"missing_side_files": missing}
        args = dict(num_codes=num_codes, actions=actions, positions=positions, seed=seed)
        rows["final"] = label_truth_report(final_labels[name], **args)
        if stage1_labels is not None and name in stage1_labels:
            rows["stage1"] = label_truth_report(stage1_labels[name].long(), **args)
        truth[name] = rows
    return truth
