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

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from matplotlib import colormaps
from matplotlib.figure import Figure
from tensordict import TensorDictBase
from torch import Tensor
from tqdm.auto import tqdm

from veorl_torchrl.config import ConfigError, to_train_config
from veorl_torchrl.data import keys
from veorl_torchrl.data.dataset_dir import write_json_atomic
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.plan_net import label_window
from veorl_torchrl.trainers.build import build_run, check_inputs
from veorl_torchrl.trainers.checkpoint import load_checkpoint
from veorl_torchrl.trainers.report import save_figure

__all__ = [
    "FIGURE_FILE",
    "SUMMARY_FILE",
    "LatentLabels",
    "analyze",
    "analyze_run",
    "cluster_actions",
    "codebook_usage",
    "constant_chunks",
    "label_dataset",
    "normalized_mutual_information",
    "tsne_2d",
]

FIGURE_FILE = "latent_behaviors.png"
SUMMARY_FILE = "latent_behaviors.json"
CHECKPOINT_FILE = "checkpoint.pt"
_MIN_TSNE_POINTS = 4
_SEP = 6  # pixels between the example cells of a mosaic

ArrayLike = np.ndarray | Tensor | Sequence[int]


@dataclass(frozen=True)
class LatentLabels:
    """The BAN code of every transition ``prev -> next`` of a flat dataset (transitions in frame order).

    Attributes:
        index: code index per transition, int64 ``[M]``.
        prev, next: frame indices (rows of the labelled data) of the transition's two frames, int64 ``[M]``;
            ``next = prev + 1`` and both lie in one episode.
        action: the action that led from ``prev`` to ``next`` (row ``next`` of the data's ``action``, the
            DreamerV2 layout), float ``[M, A]``; None for action-free (source) data.
        episode: episode id per transition, int64 ``[M]`` (the data's ``episode`` key, else counted from
            ``is_init``).
        num_codes: codebook size ``K`` of the BAN that labelled them.
    """

    index: Tensor
    prev: Tensor
    next: Tensor
    action: Tensor | None
    episode: Tensor
    num_codes: int

    def __len__(self) -> int:
        return int(self.index.shape[0])


# ----------------------------------------------------------------------------------------------- labelling


def _episode_ids(data: TensorDictBase, is_init: Tensor) -> Tensor:
    if "episode" in data.keys():
        return data["episode"].to("cpu", torch.int64).reshape(-1)
    starts = is_init.clone()
    starts[0] = True
    return starts.cumsum(0) - 1


def label_dataset(
    world_model: VeoRLWorldModel,
    data: TensorDictBase,
    *,
    batch_frames: int = 512,
    progress: bool = True,
    desc: str = "labelling transitions",
) -> LatentLabels:
    """Label every transition ``t-1 -> t`` inside an episode of a flat dataset with its BAN code.

    No transition crosses an episode start (``is_init[t]`` true, or a change of the ``episode`` key). The
    frames are read and encoded ``batch_frames`` at a time under ``torch.no_grad()`` with the world model in
    eval mode (its mode is restored after), by :func:`~veorl_torchrl.objectives.plan_net.label_window`, so the
    memory used does not grow with the dataset (a memory-mapped cache stays on disk but for one chunk).

    Args:
        world_model: uses ``ban_encoder`` and ``ban``; frames go to the device of its parameters.
        data: a flat TensorDict ``[N]`` with ``pixels`` ``[N, C, H, W]`` and ``is_init`` ``[N]``; ``action``
            ``[N, A]`` (row ``t`` holds ``a_{t-1}``) and ``episode`` ``[N]`` are used when present (the layout
            of :func:`~veorl_torchrl.data.cache.load_cache`).
        batch_frames: frames encoded per step (>= 1).
        progress, desc: show a progress bar, with this description.
    """
    if isinstance(batch_frames, bool) or not isinstance(batch_frames, int) or batch_frames < 1:
        raise ValueError(f"label_dataset: batch_frames={batch_frames!r}; expected an int >= 1 (e.g. 512).")
    if data.batch_dims != 1:
        raise ValueError(
            f"label_dataset: data must be a flat TensorDict of frames [N] (e.g. load_cache(...).data), got "
            f"batch_size={tuple(data.batch_size)}; flatten it with data.reshape(-1) (one row per frame)."
        )
    missing = [k for k in (keys.PIXELS, keys.IS_INIT) if k not in data.keys()]
    if missing:
        raise KeyError(
            f"label_dataset: data has no {missing} key(s) (it has {sorted(map(str, data.keys()))}); the BAN labels "
            "image frames: pass a pixel dataset with 'pixels' [N, C, H, W] and 'is_init' [N]."
        )
    num_frames = data.batch_size[0]
    is_init = data[keys.IS_INIT].to("cpu", torch.bool).reshape(-1)
    episode = _episode_ids(data, is_init)
    # transition t-1 -> t is kept when frame t does not start an episode.
    valid = torch.zeros(num_frames, dtype=torch.bool)
    if num_frames > 1:
        valid[1:] = ~is_init[1:] & (episode[1:] == episode[:-1])
    nxt = valid.nonzero().flatten()
    device = next(world_model.parameters()).device
    pixels = data[keys.PIXELS]
    codes = torch.empty(num_frames, dtype=torch.int64)
    was_training = world_model.training
    world_model.eval()
    bar = tqdm(total=max(num_frames - 1, 0), desc=desc, unit="frame", disable=not progress, leave=False)
    try:
        with torch.no_grad():
            for start in range(1, num_frames, batch_frames):
                stop = min(start + batch_frames, num_frames)
                if valid[start:stop].any():
                    frames = pixels[start - 1 : stop].to(device)[None]  # [1, n + 1, C, H, W]
                    codes[start:stop] = label_window(world_model, frames, chunk=frames.shape[1])[0].cpu()
                bar.update(stop - start)
    finally:
        bar.close()
        world_model.train(was_training)
    action = data[keys.ACTION][nxt].to("cpu").float() if keys.ACTION in data.keys() else None
    return LatentLabels(
        index=codes[nxt],
        prev=nxt - 1,
        next=nxt,
        action=action,
        episode=episode[nxt],
        num_codes=int(world_model.ban.num_codes),
    )


# ----------------------------------------------------------------------------------------------- statistics


def _as_numpy(x: ArrayLike, dtype=None) -> np.ndarray:
    array = x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x)
    return array.astype(dtype, copy=False) if dtype is not None else array


def codebook_usage(index: ArrayLike, num_codes: int) -> dict[str, Any]:
    """How often each of ``num_codes`` codes occurs in ``index``.

    Returns:
        ``{"counts": [K] ints, "fraction": [K] floats summing to 1, "codes_in_use": codes with a count > 0,
        "perplexity": exp(entropy of the usage distribution)}`` (natural log; the perplexity lies in
        ``[1, codes_in_use]`` and equals ``codes_in_use`` for uniform use).
    """
    if isinstance(num_codes, bool) or not isinstance(num_codes, int) or num_codes < 1:
        raise ValueError(f"codebook_usage: num_codes={num_codes!r}; expected an int >= 1 (the codebook size).")
    idx = _as_numpy(index).reshape(-1)
    if idx.size == 0:
        raise ValueError("codebook_usage: index is empty; there is no usage to measure (label some transitions).")
    if not np.issubdtype(idx.dtype, np.integer):
        raise TypeError(f"codebook_usage: index must hold integer code indices, got dtype {idx.dtype}.")
    if idx.min() < 0 or idx.max() >= num_codes:
        raise ValueError(
            f"codebook_usage: index holds values in [{idx.min()}, {idx.max()}], outside [0, {num_codes - 1}]; "
            "pass num_codes = the BAN's codebook size (world_model.ban.num_codes)."
        )
    counts = np.bincount(idx.astype(np.int64), minlength=num_codes)
    fraction = counts / counts.sum()
    return {
        "counts": [int(c) for c in counts],
        "fraction": [float(f) for f in fraction],
        "codes_in_use": int((counts > 0).sum()),
        "perplexity": math.exp(_entropy(counts)),
    }


def _constant_runs(labels: LatentLabels) -> tuple[np.ndarray, np.ndarray]:
    """Start and length of each maximal run of consecutive transitions of one episode with one code."""
    index = labels.index.cpu().numpy()
    nxt = labels.next.cpu().numpy()
    episode = labels.episode.cpu().numpy()
    num = index.shape[0]
    # a run breaks where the code, the episode or the frame contiguity changes.
    breaks = np.ones(num, dtype=bool)
    if num > 1:
        breaks[1:] = (index[1:] != index[:-1]) | (episode[1:] != episode[:-1]) | (nxt[1:] != nxt[:-1] + 1)
    run_start = np.flatnonzero(breaks)
    return run_start, np.diff(np.append(run_start, num))


def constant_chunks(labels: LatentLabels, length: int = 4) -> tuple[Tensor, Tensor]:
    """The real-action chunks ``a_{t:t+length}`` during which the latent behaviour stays constant.

    Scanning each episode left to right, every window of ``length`` consecutive transitions with one code is
    taken and the scan continues after it (non-overlapping): a run of ``r`` equal codes gives ``r // length``
    chunks, starting at its first transition. No window crosses an episode boundary.

    Returns:
        ``(chunks, code)``: the flattened actions ``[C, length * A]`` (transition order, then action dims) and
        the chunk's code ``[C]`` int64; ``C`` may be 0.
    """
    if isinstance(length, bool) or not isinstance(length, int) or length < 1:
        raise ValueError(f"constant_chunks: length={length!r}; expected an int >= 1 (the paper uses 4).")
    if labels.action is None:
        raise ValueError(
            "constant_chunks: these labels have no actions (source clips are action-free); label the target "
            "dataset, whose rows carry 'action'."
        )
    action_dim = labels.action.shape[-1]
    run_start, run_length = _constant_runs(labels)
    per_run = run_length // length
    starts = np.repeat(run_start, per_run) + length * (
        np.arange(per_run.sum()) - np.repeat(np.cumsum(per_run) - per_run, per_run)
    )
    rows = torch.from_numpy((starts[:, None] + np.arange(length)).astype(np.int64))
    chunks = labels.action[rows].reshape(len(starts), length * action_dim)
    return chunks, labels.index[torch.from_numpy(starts.astype(np.int64))].clone()


def _entropy(counts: np.ndarray) -> float:
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum())


def normalized_mutual_information(codes: ArrayLike, clusters: ArrayLike) -> float:
    """NMI of two labelings of the same items, ``I(U; V) / ((H(U) + H(V)) / 2)`` (natural log).

    The arithmetic-mean normalisation of ``sklearn.metrics.normalized_mutual_info_score``'s default, with its
    conventions: two labelings with one class each give 1.0, zero mutual information gives 0.0. Label values
    are arbitrary (only equality matters).
    """
    u = _as_numpy(codes).reshape(-1)
    v = _as_numpy(clusters).reshape(-1)
    if u.shape != v.shape:
        raise ValueError(
            f"normalized_mutual_information: codes has {u.size} items but clusters has {v.size}; pass one label "
            "per item in both."
        )
    if u.size == 0:
        raise ValueError("normalized_mutual_information: no items to compare (both labelings are empty).")
    u_classes, u_index = np.unique(u, return_inverse=True)
    v_classes, v_index = np.unique(v, return_inverse=True)
    if len(u_classes) == len(v_classes) == 1:
        return 1.0
    table = np.zeros((len(u_classes), len(v_classes)), dtype=np.float64)
    np.add.at(table, (u_index.reshape(-1), v_index.reshape(-1)), 1.0)
    total = table.sum()
    rows, cols = table.sum(1), table.sum(0)
    nz = table > 0
    joint = table[nz] / total
    outer = (rows[:, None] * cols[None, :])[nz] / (total * total)
    mutual = float((joint * (np.log(joint) - np.log(outer))).sum())
    if mutual <= 0.0:
        return 0.0
    normalizer = max(0.5 * (_entropy(rows) + _entropy(cols)), np.finfo(np.float64).eps)
    return float(min(mutual / normalizer, 1.0))


def cluster_actions(chunks: ArrayLike, k: int, seed: int = 0, *, iterations: int = 50) -> np.ndarray:
    """Seeded k-means (k-means++ initialisation, at most ``iterations`` Lloyd steps) of ``chunks`` ``[C, D]``.

    Returns the cluster of each chunk, int64 ``[C]`` in ``0..k-1``. A cluster that loses all its points keeps
    its centre; the steps stop early once no assignment changes (the result of the fixed count, sooner).
    """
    x = _as_numpy(chunks, np.float64)
    if x.ndim != 2:
        raise ValueError(f"cluster_actions: chunks must be [num_chunks, features], got shape {x.shape}.")
    num = x.shape[0]
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= num:
        raise ValueError(f"cluster_actions: k={k!r}; expected an int in [1, {num}] (at most one cluster per chunk).")
    if iterations < 1:
        raise ValueError(f"cluster_actions: iterations={iterations!r}; expected >= 1.")
    rng = np.random.default_rng(seed)
    centers = np.empty((k, x.shape[1]), dtype=np.float64)
    centers[0] = x[rng.integers(num)]
    closest = ((x - centers[0]) ** 2).sum(1)
    for j in range(1, k):
        total = closest.sum()
        pick = rng.choice(num, p=closest / total) if total > 0 else rng.integers(num)
        centers[j] = x[pick]
        closest = np.minimum(closest, ((x - centers[j]) ** 2).sum(1))
    squared = (x * x).sum(1, keepdims=True)
    assign = np.full(num, -1, dtype=np.int64)
    for _ in range(iterations):
        dist = squared - 2.0 * x @ centers.T + (centers * centers).sum(1)[None]
        new = dist.argmin(1).astype(np.int64)
        if np.array_equal(new, assign):
            break
        assign = new
        sums = np.zeros_like(centers)
        np.add.at(sums, assign, x)
        sizes = np.bincount(assign, minlength=k)
        filled = sizes > 0
        centers[filled] = sums[filled] / sizes[filled, None]
    return assign


def _tsne_perplexity(perplexity: float, num_points: int) -> float:
    return min(float(perplexity), (num_points - 1) / 3.0)


def tsne_2d(
    x: ArrayLike, seed: int = 0, perplexity: float = 30.0, *, max_points: int = 2000
) -> tuple[np.ndarray, np.ndarray]:
    """2-D t-SNE (``sklearn.manifold.TSNE(init="pca", random_state=seed)``) of at most ``max_points`` rows of ``x``.

    Rows beyond ``max_points`` are left out by a seeded draw. The perplexity is capped at ``(n - 1) / 3`` for
    small ``n`` (t-SNE needs it below the number of points). It runs single-threaded: the result does not
    depend on the machine's thread count, and on a loaded machine it is several times faster than threaded
    (2000 points: a few seconds).

    Returns:
        ``(embedding [n, 2], rows [n])``: the 2-D points and which rows of ``x`` they are (sorted).

    Raises:
        ModuleNotFoundError: scikit-learn is not installed (``pip install scikit-learn``).
    """
    try:
        from sklearn.manifold import TSNE
        from threadpoolctl import threadpool_limits  # a scikit-learn dependency
    except ImportError as err:
        raise ModuleNotFoundError(
            "tsne_2d needs scikit-learn for the t-SNE of the action chunks; install it with `pip install scikit-learn`."
        ) from err
    data = _as_numpy(x, np.float64)
    if data.ndim != 2:
        raise ValueError(f"tsne_2d: x must be [points, features], got shape {data.shape}.")
    if max_points < _MIN_TSNE_POINTS:
        raise ValueError(f"tsne_2d: max_points={max_points!r}; expected >= {_MIN_TSNE_POINTS}.")
    if data.shape[0] < _MIN_TSNE_POINTS:
        raise ValueError(
            f"tsne_2d: {data.shape[0]} point(s); a t-SNE needs at least {_MIN_TSNE_POINTS}. Use more data or a "
            "shorter chunk_length (more constant-code chunks)."
        )
    if perplexity <= 0:
        raise ValueError(f"tsne_2d: perplexity={perplexity!r}; expected > 0 (t-SNE's default is 30).")
    rng = np.random.default_rng(seed)
    rows = np.arange(data.shape[0])
    if data.shape[0] > max_points:
        rows = np.sort(rng.choice(data.shape[0], size=max_points, replace=False))
    points = data[rows]
    if points.shape[1] < 2:  # PCA initialisation needs two features
        points = np.concatenate([points, np.zeros((len(points), 2 - points.shape[1]))], 1)
    spread = np.ptp(points, axis=0)
    init = "pca" if spread.max() > 0 else "random"  # PCA init divides by the spread of the first component
    tsne = TSNE(n_components=2, perplexity=_tsne_perplexity(perplexity, len(points)), init=init, random_state=seed)
    with threadpool_limits(limits=1):
        embedding = tsne.fit_transform(points)
    return np.asarray(embedding, dtype=np.float64), rows


# ----------------------------------------------------------------------------------------------- report


def _code_colors(num_codes: int) -> list[tuple[float, float, float, float]]:
    if num_codes <= 10:
        return [colormaps["tab10"](c) for c in range(num_codes)]
    if num_codes <= 20:  # the 10 dark tab20 colours first, then their light variants
        return [colormaps["tab20"](2 * c if c < 10 else 2 * (c - 10) + 1) for c in range(num_codes)]
    cmap = colormaps["turbo"]
    return [cmap(c / (num_codes - 1)) for c in range(num_codes)]


def _shown_codes(target: dict, source: dict | None, count: int) -> list[int]:
    """The ``count`` codes used most in the target data (ties and the rest ordered by the source usage)."""
    t = np.asarray(target["counts"])
    s = np.asarray(source["counts"]) if source is not None else np.zeros_like(t)
    order = sorted(range(len(t)), key=lambda c: (-t[c], -s[c], c))
    return [c for c in order if t[c] + s[c] > 0][:count]


def _examples(labels: LatentLabels | None, codes: list[int], per_code: int, rng: np.random.Generator) -> list:
    """Up to ``per_code`` random (prev, next) frame pairs per code."""
    if labels is None:
        return [[] for _ in codes]
    index = labels.index.numpy()
    out = []
    for code in codes:
        where = np.flatnonzero(index == code)
        if len(where) > per_code:
            where = np.sort(rng.choice(where, size=per_code, replace=False))
        out.append([[int(labels.prev[i]), int(labels.next[i])] for i in where])
    return out


def _frame(data: TensorDictBase, row: int) -> np.ndarray:
    image = data[keys.PIXELS][row].cpu()
    if image.dtype != torch.uint8:  # float frames in [-0.5, 0.5] (the encoders' scaling)
        image = ((image.float() + 0.5).clamp(0, 1) * 255).round().to(torch.uint8)
    image = image.numpy().transpose(1, 2, 0)
    return np.repeat(image, 3, axis=2) if image.shape[2] == 1 else image[..., :3]


def _mosaic(data: TensorDictBase | None, pairs: list, per_code: int) -> np.ndarray | None:
    """One image of rows of ``prev | next`` pairs (a gray cell where a code has fewer examples)."""
    if data is None:
        return None
    height, width = data[keys.PIXELS].shape[-2:]
    gap, sep = 2, _SEP
    cell_w = 2 * width + gap
    canvas = np.full(
        (len(pairs) * (height + sep) + sep, per_code * (cell_w + sep) + sep, 3), 255, dtype=np.uint8
    )  # white
    for r, row in enumerate(pairs):
        y = sep + r * (height + sep)
        for j in range(per_code):
            x = sep + j * (cell_w + sep)
            if j >= len(row):
                canvas[y : y + height, x : x + cell_w] = 200
                continue
            prev, nxt = row[j]
            canvas[y : y + height, x : x + width] = _frame(data, prev)
            canvas[y : y + height, x + width + gap : x + cell_w] = _frame(data, nxt)
    return canvas


def _plot(
    path: Path,
    summary: dict,
    colors: list,
    tsne: tuple[np.ndarray, np.ndarray] | None,
    mosaics: dict[str, np.ndarray | None],
    shown: list[int],
) -> Path:
    num_codes = summary["num_codes"]
    fig = Figure(figsize=(16, 6 + 0.9 * max(len(shown), 1)), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=[1.0, 0.25 + 0.18 * max(len(shown), 1)])

    ax = fig.add_subplot(grid[0, 0])
    codes = np.arange(num_codes)
    domains = [d for d in ("target", "source") if summary[d] is not None]
    width = 0.8 / len(domains)
    for i, domain in enumerate(domains):
        usage = summary[domain]
        ax.bar(
            codes + (i - (len(domains) - 1) / 2) * width,
            usage["fraction"],
            width,
            color=colors if domain == "target" else "none",
            edgecolor=colors,
            hatch=None if domain == "target" else "//",
            label=f"{domain}: {usage['codes_in_use']} codes in use, perplexity {usage['perplexity']:.2f}",
        )
    ax.set_xlabel("latent behaviour (code)")
    ax.set_ylabel("fraction of transitions")
    ax.set_title("codebook usage")
    ax.set_xticks(codes if num_codes <= 32 else codes[:: max(num_codes // 16, 1)])
    ax.legend(loc="upper right", fontsize="small")

    ax = fig.add_subplot(grid[0, 1])
    length = summary["chunk_length"]
    if tsne is not None:
        points, code = tsne
        ax.scatter(points[:, 0], points[:, 1], c=[colors[c] for c in code], s=8, alpha=0.8, linewidths=0)
        present = sorted(set(code.tolist()))
        if len(present) <= 20:
            handles = [
                ax.scatter([], [], color=colors[c], s=20, label=f"code {c}") for c in present
            ]  # legend entries only
            ax.legend(handles=handles, fontsize="x-small", loc="best", ncols=2 if len(present) > 10 else 1)
        ax.set_xticks([])
        ax.set_yticks([])
    else:
        ax.axis("off")
        ax.text(0.5, 0.5, "too few chunks for a t-SNE", ha="center", va="center", transform=ax.transAxes)
    ax.set_title(
        f"t-SNE of {length}-step action chunks of constant latent behaviour\n"
        f"{summary['tsne_points']} of {summary['num_chunks']} chunks; "
        f"NMI(code, k-means of actions, k={summary['k']}) = {summary['nmi']:.3f}"
    )

    for col, domain in enumerate(("target", "source")):
        ax = fig.add_subplot(grid[1, col])
        mosaic = mosaics[domain]
        if mosaic is None or not shown:
            ax.axis("off")
            ax.text(0.5, 0.5, f"no {domain} data", ha="center", va="center", transform=ax.transAxes)
            continue
        ax.imshow(mosaic, interpolation="nearest")
        pitch = (mosaic.shape[0] - _SEP) / len(shown)  # frame height + separator
        ax.set_yticks([_SEP + r * pitch + (pitch - _SEP) / 2 for r in range(len(shown))])
        counts = summary[domain]["counts"]
        ax.set_yticklabels([f"code {c} ({counts[c]})" for c in shown])
        for r, c in enumerate(shown):
            ax.get_yticklabels()[r].set_color(colors[c])
        ax.set_xticks([])
        ax.set_title(f"{domain}: example transitions per code (prev | next)")
    return save_figure(fig, path)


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

    Returns:
        The JSON summary: ``seed``, ``num_codes``, ``chunk_length``, ``target`` and ``source`` (None without
        source data), each ``{"transitions", "counts", "fraction", "codes_in_use", "perplexity"}``,
        ``num_chunks``, ``chunk_codes_in_use``, ``k``, ``nmi``, ``tsne_points``, ``tsne_perplexity`` (None
        without a t-SNE), ``examples`` (``{"codes", "target", "source"}``: the shown codes and their
        ``[prev, next]`` frame rows) and ``files`` (``figure``, ``summary``).

    Raises:
        ValueError: no target transitions, no constant-code chunk (try a shorter ``chunk_length``), or a bad
            argument (named).
    """
    for name, value, low in (("examples_per_code", examples_per_code, 1), ("codes_shown", codes_shown, 1)):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise ValueError(f"analyze: {name}={value!r}; expected an int >= {low}.")
    if keys.ACTION not in target_data.keys():
        raise KeyError(
            f"analyze: target_data has no '{keys.ACTION}' key (it has {sorted(map(str, target_data.keys()))}); the "
            "action chunks come from the target data: pass the target dataset (load_cache(..., kind='target'))."
        )
    out = Path(out_dir)
    num_codes = int(world_model.ban.num_codes)
    target = label_dataset(
        world_model, target_data, batch_frames=batch_frames, progress=progress, desc="labelling target transitions"
    )
    if len(target) == 0:
        raise ValueError(
            f"analyze: target_data ({target_data.batch_size[0]} frames) has no transition inside an episode "
            "(every episode has one frame); pass episodes of at least two frames."
        )
    source = None
    if source_data is not None:
        source = label_dataset(
            world_model, source_data, batch_frames=batch_frames, progress=progress, desc="labelling source transitions"
        )
        if len(source) == 0:
            raise ValueError(
                f"analyze: source_data ({source_data.batch_size[0]} frames) has no transition inside a clip; pass "
                "clips of at least two frames, or source_data=None."
            )
    usage = {"target": {"transitions": len(target), **codebook_usage(target.index, num_codes)}, "source": None}
    if source is not None:
        usage["source"] = {"transitions": len(source), **codebook_usage(source.index, num_codes)}

    chunks, chunk_code = constant_chunks(target, chunk_length)
    if len(chunk_code) == 0:
        longest = int(_constant_runs(target)[1].max())
        raise ValueError(
            f"analyze: no chunk of {chunk_length} consecutive target transitions with one constant latent "
            f"behaviour (the longest constant run is {longest} transition(s), over {len(target)} transitions "
            f"and {usage['target']['codes_in_use']} codes in use); pass a shorter chunk_length "
            f"(e.g. chunk_length={max(longest, 1)})."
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
    figure_path, summary_path = out / FIGURE_FILE, out / SUMMARY_FILE
    summary = {
        "seed": seed,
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
        "files": {"figure": str(figure_path), "summary": str(summary_path)},
    }
    mosaics = {
        "target": _mosaic(target_data, examples["target"], examples_per_code),
        "source": _mosaic(source_data, examples["source"], examples_per_code) if source is not None else None,
    }
    _plot(figure_path, summary, _code_colors(num_codes), tsne, mosaics, shown)
    write_json_atomic(summary_path, summary)
    return summary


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
    """:func:`analyze` the world model of a training run (``<run_dir>/checkpoint.pt``).

    The run's saved config is validated again, its caches are opened (the target dataset, and the source clips
    when the config trains on them) and the run is rebuilt; the world model gets the checkpoint's weights.

    Args:
        run_dir: the run folder; the files go there unless ``out_dir`` is given.
        device: where the world model runs (default: the config's ``device``).
        target_dir, source_dir: the datasets, when they are no longer where the config says (e.g. a config
            with relative paths read from another working directory).
        kwargs: passed to :func:`analyze` (``chunk_length``, ``examples_per_code``, ``codes_shown``, ...).
    """
    run_dir = Path(run_dir)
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
    try:
        caches = check_inputs(cfg, progress=progress)
    except FileNotFoundError as err:
        raise FileNotFoundError(
            f"analyze_run: {err} (paths are read relative to the working directory {os.getcwd()!r}); pass "
            "target_dir=... / source_dir=... to analyze_run if the data moved."
        ) from err
    run = build_run(cfg, caches)
    run.world_model.load_state_dict(state["modules"]["world_model"])
    source = caches["source"].data if "source" in caches else None
    return analyze(
        run.world_model,
        caches["target"].data,
        source,
        out_dir=run_dir if out_dir is None else out_dir,
        seed=seed,
        progress=progress,
        **kwargs,
    )
