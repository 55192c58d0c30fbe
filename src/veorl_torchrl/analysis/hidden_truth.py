"""Do the latent behaviours follow movement or position? NMI against the hidden truth of the data.

For the diagnosis only: the target data's actions are in the dataset and its positions in the target set's side
files (written by collection), the source clips' hidden actions and positions in theirs
(:mod:`veorl_torchrl.data.hidden_side_files`, never read by training). Given the per-frame BAN labels of a
dataset (``-1`` at episode starts, as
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

__all__ = ["hidden_source_truth", "hidden_target_positions", "label_truth_report", "position_cells"]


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
    sides, lengths, missing = _side_files(
        source_root, files, episode_starts, num_frames, "hidden_source_truth", "clip", "rebuild the source set"
    )
    actions = [_rows(side, "action", n) for side, n in zip(sides, lengths, strict=True)]
    positions = [_rows(side, "position", n) for side, n in zip(sides, lengths, strict=True)]
    return _stack(actions, lengths), _stack(positions, lengths), missing


def hidden_target_positions(
    target_root: str | os.PathLike, files: list[str], episode_starts: list[int], num_frames: int
) -> tuple[Tensor | None, int]:
    """The hidden positions ``[N, D]`` of a target cache, from the target set's side files (written by collection).

    Matched to the cache's rows as :func:`hidden_source_truth` matches a source cache (arguments alike).

    Returns:
        ``(positions, missing)``: the positions over the cache's rows (None when no episode has them: a set
        collected before side files existed, or an env without a position) and the number of episodes without a
        side file (their rows are NaN).

    Raises:
        ValueError: a side file shorter than its episode in the cache.
    """
    fix = "re-collect the target set"
    sides, lengths, missing = _side_files(
        target_root, files, episode_starts, num_frames, "hidden_target_positions", "episode", fix
    )
    positions = [_rows(side, "position", n) for side, n in zip(sides, lengths, strict=True)]
    return _stack(positions, lengths), missing


def _side_files(root, files, episode_starts, num_frames, caller: str, unit: str, fix: str):
    """``(side files or None, cache rows, missing)`` per episode of a cache, in its order; checks their lengths."""
    ends = [*episode_starts[1:], num_frames]
    sides: list[dict[str, Any] | None] = []
    lengths, missing = [], 0
    for name, start, end in zip(files, episode_starts, ends, strict=True):
        path = Path(root) / HIDDEN_DIR / (Path(name).stem + HIDDEN_SUFFIX)
        length = end - start
        lengths.append(length)
        if not path.is_file():
            missing += 1
            sides.append(None)
            continue
        hidden = read_hidden(path)
        rows = min((v.shape[0] for v in hidden.values() if isinstance(v, np.ndarray) and v.ndim), default=length)
        if rows < length:
            raise ValueError(
                f"{caller}: {path} has {rows} rows but its {unit} {name} has {length} frames in the cache; the side "
                f"file does not belong to this {unit} ({fix})."
            )
        sides.append(hidden)
    return sides, lengths, missing


def _rows(side: dict[str, Any] | None, key: str, length: int) -> np.ndarray | None:
    return side[key][:length] if side is not None and key in side else None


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
