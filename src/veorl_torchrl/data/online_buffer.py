"""Target replay buffers that grow: the offline rows (or none) plus the episodes collected online.

:class:`GrowingTargetData` holds one TorchRL ``LazyTensorStorage`` of rows in the cache layout (``pixels``,
``action``, ``reward``, ``discount``, ``is_init``, ``episode``; :func:`~veorl_torchrl.data.cache.episode_rows`)
and hands out ``TensorDictReplayBuffer`` views of it with their own ``SliceSampler``, slice length and generator
(the target batches and the stage-2 target windows of a run share it, as they share the offline cache).
:meth:`~GrowingTargetData.append` adds a whole episode; the samplers read the episode boundaries from the storage
at every sample (``cache_values=False``), so a new episode is sampled from the next batch on. Episodes shorter
than a view's slice are never drawn by it (``strict_length=True``).

With ``online_fraction`` > 0 (balanced sampling), the online episodes are also kept in a storage of their own, and
a view draws that share of each batch's slices from them alone (:class:`MixedView`) once one is long enough: the
few online episodes are not drowned in the offline rows.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.data.replay_buffers.writers import ImmutableDatasetWriter

from veorl_torchrl.data import keys
from veorl_torchrl.data.cache import episode_rows

__all__ = ["GrowingTargetData", "MixedView", "rows_of_episode"]

EPISODE = "episode"


def rows_of_episode(episode: Mapping[str, np.ndarray], episode_id: int) -> TensorDict:
    """The cache rows of one episode (the layout of :mod:`veorl_torchrl.data.episodes`), tagged ``episode_id``."""
    arrays = episode_rows(dict(episode), "target")
    rows = TensorDict({k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in arrays.items()}, batch_size=[])
    rows.batch_size = [rows[keys.PIXELS].shape[0]]
    rows[EPISODE] = torch.full((rows.batch_size[0],), episode_id, dtype=torch.int64)
    return rows


class GrowingTargetData:
    """A storage of target rows that episodes are appended to, and replay-buffer views of it.

    Args:
        capacity: the most rows it may hold (the offline rows plus every online episode's); an append beyond it
            is refused, never written over old rows.
        offline: the offline rows to start from (a cache's ``data``), or None to start empty.
        online_fraction: the share of each batch's slices its views draw from the online episodes alone, once one
            is long enough (0: every slice from all rows alike).
    """

    def __init__(self, capacity: int, offline: TensorDictBase | None = None, *, online_fraction: float = 0.0) -> None:
        if capacity < 1:
            raise ValueError(f"GrowingTargetData: capacity={capacity}; expected >= 1.")
        if not 0.0 <= online_fraction < 1.0:
            raise ValueError(f"GrowingTargetData: online_fraction={online_fraction}; expected 0 <= it < 1.")
        self.capacity, self.online_fraction = capacity, online_fraction
        self.storage = LazyTensorStorage(capacity)
        self.online_storage = LazyTensorStorage(capacity) if online_fraction > 0 else None
        self.online_rows = 0
        self.longest_online = 0  # rows of the longest online episode (a view samples them once it fits a slice)
        self.rows = 0
        self.episodes = 0  # the next episode id
        self.appended = 0  # episodes appended after the offline rows
        if offline is not None and offline.shape[0]:
            offline = offline.select(*_ROW_KEYS, strict=False)
            self._write(offline)  # copied into the storage (a memory-mapped cache stays as it is)
            self.episodes = int(offline[EPISODE].max()) + 1

    def view(
        self,
        num_slices: int,
        slice_len: int,
        generator: torch.Generator | None = None,
        online_generator: torch.Generator | None = None,
    ):
        """A buffer sampling ``[num_slices, slice_len]`` same-episode slices of the rows (now and appended later);
        with ``online_fraction`` a :class:`MixedView` (``online_generator`` draws its online slices)."""
        full = _slice_buffer(self.storage, num_slices, slice_len, generator)
        if self.online_storage is None:
            return full
        online = max(1, min(num_slices - 1, round(self.online_fraction * num_slices)))
        online_buffer = _slice_buffer(self.online_storage, online, slice_len, online_generator)
        return MixedView(self, full, online_buffer, slice_len=slice_len, num_slices=num_slices, online_slices=online)

    def append(self, episode: Mapping[str, np.ndarray]) -> int:
        """Add one episode (the episode-file layout); returns the number of rows added (its frames)."""
        rows = rows_of_episode(episode, self.episodes)
        self._write(rows)
        if self.online_storage is not None:
            n = rows.shape[0]
            self.online_storage.set(torch.arange(self.online_rows, self.online_rows + n), rows)
            self.online_rows += n
            self.longest_online = max(self.longest_online, n)
        self.episodes += 1
        self.appended += 1
        return rows.shape[0]

    def _write(self, rows: TensorDictBase) -> None:
        n = rows.shape[0]
        if self.rows + n > self.capacity:
            raise ValueError(
                f"the online target buffer is full: {self.rows} of {self.capacity} rows used and an episode of {n} "
                "rows to add; raise online.max_steps (the capacity is the offline rows plus online.rounds x "
                "online.episodes_per_round x (online.max_steps + 1)) or collect fewer episodes."
            )
        self.storage.set(torch.arange(self.rows, self.rows + n), rows)
        self.rows += n

    def __len__(self) -> int:
        return self.rows


def _slice_buffer(storage, num_slices: int, slice_len: int, generator) -> TensorDictReplayBuffer:
    sampler = SliceSampler(
        slice_len=slice_len, traj_key=EPISODE, cache_values=False, strict_length=True, output_layout="batch_time"
    )
    return TensorDictReplayBuffer(
        storage=storage,
        writer=ImmutableDatasetWriter(),
        sampler=sampler,
        batch_size=num_slices * slice_len,
        generator=generator,
    )


class MixedView:
    """Balanced sampling: a batch of ``full``'s slices (all rows) of which ``online``'s share (its batch size)
    comes from the online episodes alone, once one of them is at least ``slice_len`` frames; before that, every
    slice from all rows. ``sample()`` returns ``[num_slices, slice_len]`` as the plain view does."""

    def __init__(
        self,
        data: GrowingTargetData,
        full: TensorDictReplayBuffer,
        online: TensorDictReplayBuffer,
        *,
        slice_len: int,
        num_slices: int,
        online_slices: int,
    ) -> None:
        self.data, self.full, self.online = data, full, online
        self.slice_len, self.num_slices, self.online_slices = slice_len, num_slices, online_slices

    def sample(self) -> TensorDictBase:
        if self.data.longest_online < self.slice_len:
            return self.full.sample()
        rest = self.full.sample(batch_size=(self.num_slices - self.online_slices) * self.slice_len)
        return torch.cat([rest, self.online.sample()], dim=0)

    def __len__(self) -> int:
        return len(self.full)


_ROW_KEYS = (keys.PIXELS, keys.ACTION, keys.REWARD, keys.DISCOUNT, keys.IS_INIT, EPISODE)
