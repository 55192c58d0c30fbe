"""The replay buffers of a run, from ``cfg.data``, the data caches and the run seed: one sequence buffer per batch
member (``target``, ``source``, ``target_window``), each with its own seeded generator."""

from __future__ import annotations

import math
from typing import Any

import torch
from omegaconf import DictConfig

from veorl_torchrl.config import online_max_steps
from veorl_torchrl.data.cache import DatasetCache
from veorl_torchrl.data.online_buffer import GrowingTargetData
from veorl_torchrl.data.replay import make_sequence_buffer

__all__ = ["BUFFER_SEED_OFFSETS", "build_buffers", "growing_target", "sequence_buffer", "source_subset"]

BUFFER_SEED_OFFSETS = {"target": 1, "source": 2, "target_window": 3, "target_online": 4, "target_window_online": 5}
"""Each buffer's generator is seeded with the run seed plus its offset."""


def sequence_buffer(cache: DatasetCache, num_slices: int, slice_len: int, seed: int) -> tuple[Any, torch.Generator]:
    """A buffer of ``num_slices`` sequences of ``slice_len`` frames (within episodes) of ``cache``, and the
    generator (seeded with ``seed``) it samples them with."""
    generator = torch.Generator().manual_seed(seed)
    return make_sequence_buffer(cache, num_slices=num_slices, slice_len=slice_len, generator=generator), generator


def source_subset(cache: DatasetCache, fraction: float):
    """The first ``ceil(fraction * clips)`` clips of a cache (in its file order; all of them for 1.0)."""
    if fraction >= 1.0:
        return cache
    keep = max(1, math.ceil(fraction * cache.num_episodes))
    if keep >= cache.num_episodes:
        return cache
    return cache.data[: cache.episode_starts[keep]]


def build_buffers(
    data: DictConfig,
    caches: dict[str, DatasetCache],
    seed: int,
    *,
    baseline: bool = False,
    growing: GrowingTargetData | None = None,
) -> tuple[dict[str, Any], dict[str, torch.Generator]]:
    """``(buffers, generators)``, both keyed by member name.

    Args:
        data: ``cfg.data``: ``batch_size`` x ``batch_length`` target sequences; ``source_batch_size`` (or
            ``batch_size``) x ``source_length`` source clips of the first ``source_fraction`` of them, when
            ``caches`` holds a source; ``batch_size`` x ``window_length`` target windows when that is set.
        caches: ``{"target": cache}`` and optionally ``"source"`` (:func:`~veorl_torchrl.trainers.build.check_inputs`).
        seed: the run seed; see :data:`BUFFER_SEED_OFFSETS`.
        baseline: the offline DreamerV2 baseline, which refines no shortcut windows (no ``target_window``).
        growing: the online phase's growing target data (:func:`growing_target`): the target and target-window
            buffers sample it instead of the offline cache (with the same seeds).
    """
    buffers, generators = {}, {}
    offset = BUFFER_SEED_OFFSETS

    def target_buffer(member: str, slice_len: int):
        if growing is None:
            return sequence_buffer(caches["target"], data.batch_size, slice_len, seed + offset[member])
        generator = torch.Generator().manual_seed(seed + offset[member])
        if growing.online_storage is None:
            return growing.view(data.batch_size, slice_len, generator), generator
        online = generators[f"{member}_online"] = torch.Generator().manual_seed(seed + offset[f"{member}_online"])
        return growing.view(data.batch_size, slice_len, generator, online), generator

    buffers["target"], generators["target"] = target_buffer("target", data.batch_length)
    if "source" in caches:
        buffers["source"], generators["source"] = sequence_buffer(
            source_subset(caches["source"], data.source_fraction),
            data.source_batch_size or data.batch_size,
            data.source_length,
            seed + offset["source"],
        )
    if data.window_length is not None and not baseline:
        buffers["target_window"], generators["target_window"] = target_buffer("target_window", data.window_length)
    return buffers, generators


def growing_target(cfg: DictConfig, cache: DatasetCache) -> GrowingTargetData | None:
    """The growing target data of ``cfg.online`` (None unless ``online.enabled``): the offline rows of ``cache``
    (``online.buffer_start=offline``) or none (``empty``), with room for every online episode."""
    online = cfg.online
    if not online.enabled:
        return None
    max_steps = online_max_steps(cfg)
    offline = cache.data if online.buffer_start == "offline" else None
    rows = 0 if offline is None else offline.shape[0]
    fraction = online.online_fraction if offline is not None else 0.0
    capacity = rows + online.rounds * online.episodes_per_round * (max_steps + 1)
    return GrowingTargetData(capacity, offline, online_fraction=fraction)
