"""``torchrl.data.datasets.load_dataset("veorl:<directory>")``: a dataset directory as a replay buffer.

Importing :mod:`veorl_torchrl.data` registers the ``veorl`` prefix, so TorchRL code can open this package's
datasets like its own::

    from torchrl.data.datasets import load_dataset
    import veorl_torchrl.data  # registers "veorl"
    buffer = load_dataset("veorl:data/metaworld/button-press/medium", num_slices=16, slice_len=50)
    batch = buffer.sample()  # [16, 50]: pixels, action, reward, discount, is_init, episode
"""

from __future__ import annotations

from typing import Literal

from torchrl.data import TensorDictReplayBuffer

from veorl_torchrl.data.replay import make_source_buffer, make_target_buffer

__all__ = ["open_dataset", "register"]

PREFIX = "veorl"


def open_dataset(
    dataset_id: str,
    *,
    kind: Literal["target", "source"] = "target",
    num_slices: int = 16,
    slice_len: int = 50,
    **kwargs,
) -> TensorDictReplayBuffer:
    """The replay buffer of the dataset directory ``dataset_id`` (target, or ``kind="source"`` for clip sets)."""
    if kind == "target":
        return make_target_buffer(dataset_id, num_slices=num_slices, slice_len=slice_len, **kwargs)
    if kind == "source":
        return make_source_buffer(dataset_id, num_slices=num_slices, slice_len=slice_len, **kwargs)
    raise ValueError(f"kind={kind!r}; expected 'target' or 'source'.")


def register() -> None:
    """Register the ``veorl`` prefix with TorchRL's dataset registry (idempotent)."""
    from torchrl.data.datasets import register_dataset

    register_dataset(PREFIX, f"{__name__}:open_dataset", replace=True)
