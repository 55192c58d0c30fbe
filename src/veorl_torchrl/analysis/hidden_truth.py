"""Do the latent behaviours follow movement or position? NMI against the hidden truth of the data.

For the diagnosis only: the target data's actions are in the dataset, the source clips' hidden actions and
positions in their side files (:mod:`veorl_torchrl.data.hidden_side_files`, never read by training). Given the
per-frame BAN labels of a dataset (``-1`` at episode starts, as
:class:`~veorl_torchrl.trainers.label_cache.BanLabelCache` keeps them: the labels of the BAN as stage 1 left it,
stored in the checkpoint), :func:`label_truth_report` gives, per domain, the codebook's perplexity and the NMI of
the codes with k-means clusters of the actions ("movement") and with a grid cell of the position before the
transition ("position"). Codes that encode the state rather than the behaviour show a position NMI above the
movement NMI.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor

from veorl_torchrl.analysis.action_clusters import normalized_mutual_information
from veorl_torchrl.analysis.ban_gate import ban_health
from veorl_torchrl.data.hidden_side_files import HIDDEN_DIR, HIDDEN_SUFFIX, read_hidden

__all__ = ["hidden_source_truth", "label_truth_report", "position_cells"]


def hidden_source_truth(source_root: str | os.PathLike, files: list[str], episode_starts: list[int], num_frames: int):
    """The hidden actions ``[N, A]`` and positions ``[N, D]`` (None where a side file has none) of a source cache.

    Args:
        source_root: the source set's folder (holding ``hidden/``).
        files: the cache's clip file names in its order (``DatasetCache.files``).
        episode_starts: the first cache row of each clip (``DatasetCache.episode_starts``).
        num_frames: the cache's number of rows.

    Returns:
        ``(actions, positions, missing)``: tensors over the cache's rows (None when no clip has them) and the
        number of clips without a side file (their rows are NaN).

    Raises:
        ValueError: a side file shorter than its clip in the cache.
    """
    ends = [*episode_starts[1:], num_frames]
    actions: list[np.ndarray | None] = []
    positions: list[np.ndarray | None] = []
    lengths, missing = [], 0
    for name, start, end in zip(files, episode_starts, ends, strict=True):
        path = Path(source_root) / HIDDEN_DIR / (Path(name).stem + HIDDEN_SUFFIX)
        length = end - start
        lengths.append(length)
        if not path.is_file():
            missing += 1
            actions.append(None)
            positions.append(None)
            continue
        hidden = read_hidden(path)
        if hidden["action"].shape[0] < length:
            raise ValueError(
                f"hidden_source_truth: {path} has {hidden['action'].shape[0]} rows but its clip {name} has {length} "
                "frames in the cache; the side file does not belong to this clip (rebuild the source set)."
            )
        actions.append(hidden["action"][:length])
        positions.append(hidden["position"][:length] if "position" in hidden else None)
    return _stack(actions, lengths), _stack(positions, lengths), missing


def _stack(parts: list[np.ndarray | None], lengths: list[int]) -> Tensor | None:
    width = next((p.shape[1] for p in parts if p is not None), None)
    if width is None:
        return None
    rows = [
        p if p is not None else np.full((n, width), np.nan, np.float32) for p, n in zip(parts, lengths, strict=True)
    ]
    return torch.from_numpy(np.concatenate(rows).astype(np.float32))


def position_cells(positions: Tensor, grid: int = 4) -> Tensor:
    """The ``grid x grid`` cell (an int per row) of each position ``[N, D]``, over the data's own range per dim."""
    low = torch.nan_to_num(positions, nan=np.inf).min(0).values
    high = torch.nan_to_num(positions, nan=-np.inf).max(0).values
    scaled = (positions - low) / (high - low).clamp_min(1e-9)
    cells = (scaled * grid).floor().clamp(0, grid - 1).long()
    index = torch.zeros(positions.shape[0], dtype=torch.long)
    for dim in range(positions.shape[1]):
        index = index * grid + cells[:, dim]
    return index


def label_truth_report(
    labels: Tensor,
    num_codes: int,
    actions: Tensor | None,
    positions: Tensor | None = None,
    *,
    clusters: int = 8,
    grid: int = 4,
    seed: int = 0,
) -> dict[str, Any]:
    """Perplexity, codes in use and the NMI of per-frame labels with movement (action clusters) and position.

    Rows with a NaN action or position (a clip without a side file) are left out of that NMI. The position of a
    transition ``o_{t-1} -> o_t`` is the one at frame ``t - 1``.
    """
    usable = labels >= 0
    if actions is not None:
        usable &= ~torch.isnan(actions).any(-1)
    health = ban_health(
        torch.where(usable, labels, torch.full_like(labels, -1)),
        num_codes,
        None if actions is None else torch.nan_to_num(actions),
        clusters=clusters,
        seed=seed,
    )
    report: dict[str, Any] = {**health.summary(), "position_nmi": None}
    if positions is not None:
        before = torch.cat([positions[:1], positions[:-1]])  # row t -> the position at frame t - 1
        rows = (labels >= 0) & ~torch.isnan(before).any(-1)
        if bool(rows.any()):
            cells = position_cells(before[rows], grid)
            report["position_nmi"] = normalized_mutual_information(labels[rows].numpy(), cells.numpy())
            report["position_cells"] = int(cells.unique().numel())
    return report
