"""The latent-behaviour figure: codebook usage, the t-SNE of action chunks, example frame pairs per code."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from matplotlib import colormaps
from matplotlib.figure import Figure
from tensordict import TensorDictBase

from veorl_torchrl.analysis.latent_labels import LatentLabels
from veorl_torchrl.data import keys
from veorl_torchrl.trainers.report import save_figure

_SEP = 6  # pixels between the example cells of a mosaic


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
