"""Replay buffers over the memory-mapped caches, and the sampler of VeoRL's nested batches.

Each buffer is a stock ``TensorDictReplayBuffer`` over ``TensorStorage(cache)`` with an
``ImmutableDatasetWriter`` and TorchRL's ``SliceSampler`` in ``batch_time`` layout: a sample is a
``[num_slices, slice_len]`` TensorDict of contiguous frames from one episode each, with ``is_init`` true at
every slice start (the sampler ORs slice starts into the stored episode starts), so the RSSM state is reset at
each window as the reference code does. Episodes shorter than the slice are never sampled (the cache skips and
counts them when built with ``min_length=slice_len``).

Target and source data live in two buffers, never one: a shared buffer would zero-fill the source rows'
missing ``action`` and ``reward``. :class:`VeoRLBatchSampler` draws from both (and a long target window for
stage 2) and returns ``{"target": ..., "source": ..., "target_window": ...}``.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import SliceSampler, TensorDictReplayBuffer, TensorStorage
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from veorl_torchrl.data import keys
from veorl_torchrl.data.cache import DatasetCache, load_cache

__all__ = ["VeoRLBatchSampler", "make_sequence_buffer", "make_source_buffer", "make_target_buffer"]

_BOOKKEEPING = ("index", "collector")


def make_sequence_buffer(
    cache: DatasetCache | TensorDictBase,
    *,
    num_slices: int,
    slice_len: int,
    generator: torch.Generator | None = None,
    prefetch: int | None = None,
) -> TensorDictReplayBuffer:
    """A ``TensorDictReplayBuffer`` sampling ``[num_slices, slice_len]`` same-episode slices from a cache."""
    data = cache.data if isinstance(cache, DatasetCache) else cache
    if num_slices < 1 or slice_len < 1:
        raise ValueError(f"num_slices={num_slices}, slice_len={slice_len}; both must be >= 1.")
    starts = data[keys.IS_INIT].nonzero().flatten()
    ends = torch.cat([starts[1:], torch.tensor([data.shape[0]])])
    lengths = ends - starts
    longest = int(lengths.max())
    short = int((lengths < slice_len).sum())
    if short and longest >= slice_len:
        warnings.warn(
            f"{short} of {len(lengths)} episodes are shorter than slice_len={slice_len} and are never sampled by "
            "this buffer.",
            stacklevel=2,
        )
    if longest < slice_len:
        raise ValueError(
            f"slice_len={slice_len} is longer than every episode in the buffer (longest {longest} frames); "
            "lower slice_len (batch_length) or use longer episodes."
        )
    sampler = SliceSampler(
        slice_len=slice_len,
        traj_key="episode",
        cache_values=True,
        strict_length=True,
        output_layout="batch_time",
    )
    buffer = TensorDictReplayBuffer(
        storage=TensorStorage(data),
        writer=ImmutableDatasetWriter(),
        sampler=sampler,
        batch_size=num_slices * slice_len,
        prefetch=prefetch,
        generator=generator,
    )
    return buffer


def make_target_buffer(
    root: str | os.PathLike,
    *,
    num_slices: int = 16,
    slice_len: int = 50,
    cache_dir: str | os.PathLike | None = None,
    generator: torch.Generator | None = None,
    **cache_kwargs,
) -> TensorDictReplayBuffer:
    """Target-domain buffer (``pixels``, ``action``, ``reward``, ``discount``, ``is_init``) of a dataset dir."""
    cache = load_cache(root, kind="target", min_length=slice_len, cache_dir=cache_dir, **cache_kwargs)
    return make_sequence_buffer(cache, num_slices=num_slices, slice_len=slice_len, generator=generator)


def make_source_buffer(
    root: str | os.PathLike,
    *,
    num_slices: int = 16,
    slice_len: int = 25,
    cache_dir: str | os.PathLike | None = None,
    generator: torch.Generator | None = None,
    **cache_kwargs,
) -> TensorDictReplayBuffer:
    """Action-free source buffer (``pixels``, ``is_init`` only) of a source clip directory."""
    cache = load_cache(root, kind="source", min_length=slice_len, cache_dir=cache_dir, **cache_kwargs)
    return make_sequence_buffer(cache, num_slices=num_slices, slice_len=slice_len, generator=generator)


def _clean(batch: TensorDictBase, drop: Sequence[str]) -> TensorDictBase:
    return batch.exclude(*drop)


class VeoRLBatchSampler:
    """Samples VeoRL's nested world-model batch from a target and a source buffer.

    Args:
        target: the target buffer (``[B, T]`` slices with actions and rewards).
        source: the source buffer (``[B_s, T_s]`` action-free clips); None for target-only variants.
        target_window: a buffer over the same target storage with long slices (200 frames by default in
            stage 2) from which the plan net's shortcut sequences are refined; None when not needed.
        keep_bookkeeping: keep the sampler's ``index`` and ``("collector", "slice_end")`` entries.

    ``sample()`` returns ``TensorDict({"target": ..., "source": ..., "target_window": ...}, batch_size=[])``
    (absent members omitted); each member keeps its own ``[batch, time]`` shape.
    """

    def __init__(
        self,
        target: TensorDictReplayBuffer,
        source: TensorDictReplayBuffer | None = None,
        target_window: TensorDictReplayBuffer | None = None,
        *,
        keep_bookkeeping: bool = False,
    ) -> None:
        self.buffers = {keys.TARGET: target, keys.SOURCE: source, keys.TARGET_WINDOW: target_window}
        self._drop = () if keep_bookkeeping else _BOOKKEEPING

    def sample(self) -> TensorDict:
        members = {name: _clean(buf.sample(), self._drop) for name, buf in self.buffers.items() if buf is not None}
        return TensorDict(members, batch_size=[])

    def __iter__(self):
        while True:
            yield self.sample()

    @classmethod
    def from_directories(
        cls,
        target_dir: str | os.PathLike,
        source_dir: str | os.PathLike | None = None,
        *,
        num_slices: int = 16,
        slice_len: int = 50,
        source_num_slices: int | None = None,
        source_slice_len: int = 25,
        window_len: int | None = 200,
        window_num_slices: int | None = None,
        cache_dir: str | os.PathLike | None = None,
        seed: int | None = None,
        progress: bool = True,
    ) -> VeoRLBatchSampler:
        """Build the caches and the buffers of a target dataset and a source clip set in one call.

        The target window buffer shares the target cache; its episodes must be at least ``window_len`` long
        (``window_len=None`` skips it). ``seed`` seeds one generator per buffer.
        """
        generators = [None] * 3 if seed is None else [torch.Generator().manual_seed(seed + i) for i in range(3)]
        target_cache = load_cache(
            target_dir, kind="target", min_length=slice_len, cache_dir=cache_dir, progress=progress
        )
        target = make_sequence_buffer(target_cache, num_slices=num_slices, slice_len=slice_len, generator=generators[0])
        source = None
        if source_dir is not None:
            source_cache = load_cache(
                source_dir, kind="source", min_length=source_slice_len, cache_dir=cache_dir, progress=progress
            )
            source = make_sequence_buffer(
                source_cache,
                num_slices=source_num_slices or num_slices,
                slice_len=source_slice_len,
                generator=generators[1],
            )
        window = None
        if window_len is not None:
            window = make_sequence_buffer(
                target_cache, num_slices=window_num_slices or num_slices, slice_len=window_len, generator=generators[2]
            )
        return cls(target, source, window)
