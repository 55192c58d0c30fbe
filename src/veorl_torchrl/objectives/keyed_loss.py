"""Base class of VeoRL's losses: TorchRL ``LossModule`` plumbing for configurable keys and clear key errors."""

from __future__ import annotations

import dataclasses

from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives import LossModule

__all__ = ["KeyedLoss"]


class KeyedLoss(LossModule):
    """A ``LossModule`` whose inputs are all declared in ``_AcceptedKeys`` and read through :meth:`_read`.

    ``in_keys`` follow ``set_keys``; a missing key raises a ``KeyError`` that names the key, the loss and the
    ``set_keys`` field to change. Subclasses list in ``_optional_keys`` the fields they may skip.
    """

    _optional_keys: frozenset[str] = frozenset()

    def __init__(self) -> None:
        super().__init__()
        self._set_in_keys()

    def _set_in_keys(self) -> None:
        keys = dataclasses.asdict(self.tensor_keys)
        self.in_keys = [v for k, v in keys.items() if k not in self._optional_keys]
        self.out_keys = []

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        """After ``set_keys``: the new ``in_keys``, and the ``out_keys`` the loss declares for them."""
        self._set_in_keys()
        self.out_keys = self._declared_out_keys()

    def _declared_out_keys(self) -> list[NestedKey]:
        """What :meth:`forward` returns for the loss's options (each loss declares its own; none here)."""
        return []

    def _read(self, tensordict: TensorDictBase, field: str) -> Tensor:
        key: NestedKey = getattr(self.tensor_keys, field)
        value = tensordict.get(key, None)
        if value is None:
            raise KeyError(
                f"{type(self).__name__}: the input TensorDict has no {key!r} (the '{field}' input). Put it in the "
                f"batch or point the loss at another key with loss.set_keys({field}=...). "
                f"Keys present: {sorted(map(str, tensordict.keys(include_nested=True, leaves_only=True)))}."
            )
        return value

    def _check_one_episode(self, tensordict: TensorDictBase, field: str) -> None:
        """Raise if the optional ``is_init`` of a frame sequence marks an episode start after its first frame.

        Frame pairs across an episode boundary are not transitions; sample windows within episodes.
        """
        is_init = tensordict.get(getattr(self.tensor_keys, field), None)
        if is_init is not None and is_init.reshape(*is_init.shape[:2], -1)[:, 1:].any():
            raise ValueError(
                f"{type(self).__name__}: {getattr(self.tensor_keys, field)!r} marks an episode start inside a "
                "sequence; the behaviour abstraction and the plan net need windows within one episode (sample "
                "slices that do not cross episode ends)."
            )
