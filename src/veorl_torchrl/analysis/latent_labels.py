"""The BAN's labels of a dataset's transitions, codebook usage, and the chunks of actions of constant label."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from torch import Tensor
from tqdm.auto import tqdm

from veorl_torchrl.data import keys
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.plan_net import label_window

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
    nxt, episode = _transition_rows(data)
    valid = torch.zeros(num_frames, dtype=torch.bool)
    valid[nxt] = True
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
    return _labels(data, codes[nxt], nxt, episode, int(world_model.ban.num_codes))


def _transition_rows(data: TensorDictBase) -> tuple[Tensor, Tensor]:
    """The arrival frame ``t`` of every transition ``t-1 -> t`` inside an episode (kept when frame ``t`` starts
    none: ``is_init[t]`` false and the same ``episode``), and the episode id of every frame."""
    num_frames = data.batch_size[0]
    is_init = data[keys.IS_INIT].to("cpu", torch.bool).reshape(-1)
    episode = _episode_ids(data, is_init)
    valid = torch.zeros(num_frames, dtype=torch.bool)
    if num_frames > 1:
        valid[1:] = ~is_init[1:] & (episode[1:] == episode[:-1])
    return valid.nonzero().flatten(), episode


def _labels(data: TensorDictBase, index: Tensor, nxt: Tensor, episode: Tensor, num_codes: int) -> LatentLabels:
    action = data[keys.ACTION][nxt].to("cpu").float() if keys.ACTION in data.keys() else None
    return LatentLabels(index=index, prev=nxt - 1, next=nxt, action=action, episode=episode[nxt], num_codes=num_codes)


def labels_from_frames(data: TensorDictBase, frame_codes: Tensor, num_codes: int) -> LatentLabels:
    """The :class:`LatentLabels` of stored per-frame codes, as :func:`label_dataset` would give them.

    Args:
        data: the flat dataset ``[N]`` the codes label (``is_init``; ``action`` and ``episode`` when present).
        frame_codes: ``[N]`` codes, row ``t`` the code of ``o_{t-1} -> o_t`` and ``-1`` at episode starts (the
            layout of :func:`~veorl_torchrl.trainers.label_cache.frame_labels` and of a checkpoint's
            ``ban_labels``, the labels cached when the world-model stage started).
        num_codes: the codebook size ``K`` of the BAN that made them.

    Raises:
        ValueError: the codes cover another number of frames, or a transition has no code in ``[0, K)``.
    """
    num_frames = data.batch_size[0]
    frame_codes = frame_codes.to("cpu", torch.int64).reshape(-1)
    if frame_codes.shape[0] != num_frames:
        raise ValueError(
            f"labels_from_frames: {frame_codes.shape[0]} codes for {num_frames} frames; pass the codes of this "
            "dataset (one per frame, e.g. a checkpoint's ban_labels of the data it was trained on)."
        )
    nxt, episode = _transition_rows(data)
    index = frame_codes[nxt]
    bad = (index < 0) | (index >= num_codes)
    if bad.any():
        raise ValueError(
            f"labels_from_frames: {int(bad.sum())} of {len(nxt)} transitions have a code outside [0, {num_codes - 1}] "
            f"(first at frame {int(nxt[bad][0])}: {int(index[bad][0])}); the codes do not label this dataset's "
            "transitions with a codebook of this size."
        )
    return _labels(data, index, nxt, episode, num_codes)


# ----------------------------------------------------------------------------------------------- statistics


def _as_numpy(x: ArrayLike, dtype=None) -> np.ndarray:
    array = x.detach().cpu().numpy() if isinstance(x, Tensor) else np.asarray(x)
    return array.astype(dtype, copy=False) if dtype is not None else array


def _entropy(counts: np.ndarray) -> float:
    p = counts[counts > 0] / counts.sum()
    return float(-(p * np.log(p)).sum())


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
