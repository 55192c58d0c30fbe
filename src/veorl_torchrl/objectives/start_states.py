"""The start states of stage-3 imagination: detached trunk posteriors of a target batch."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from veorl_torchrl.data import keys
from veorl_torchrl.modules.world_model import VeoRLWorldModel

__all__ = ["start_states"]


_START_FIELDS = {"pixels": keys.PIXELS, "action": keys.ACTION, "is_init": keys.IS_INIT}


def _start_keys(in_keys) -> dict[str, NestedKey]:
    """The ``pixels`` / ``action`` / ``is_init`` keys of :func:`start_states` from its ``in_keys`` argument."""
    if in_keys is None:
        return dict(_START_FIELDS)
    if isinstance(in_keys, dict):
        unknown = set(in_keys) - set(_START_FIELDS)
        if unknown:
            raise ValueError(
                f"start_states: in_keys has unknown field(s) {sorted(unknown)}; expected some of "
                f"{list(_START_FIELDS)}, e.g. in_keys={{'pixels': ('target', 'obs')}}."
            )
        return {**_START_FIELDS, **in_keys}
    missing = [name for name in _START_FIELDS if not hasattr(in_keys, name)]
    if missing:
        raise TypeError(
            f"start_states: in_keys={in_keys!r} has no field(s) {missing}; pass a dict with some of "
            f"{list(_START_FIELDS)} or the tensor_keys of a loss that reads them (TrunkLoss, "
            "TwoStreamWorldModelLoss)."
        )
    return {name: getattr(in_keys, name) for name in _START_FIELDS}


@torch.no_grad()
def start_states(world_model: VeoRLWorldModel, target: TensorDictBase, in_keys=None) -> TensorDict:
    """Detached trunk posteriors of a target batch ``[B, T]`` (pixels, action, is_init), flattened to ``[B * T]``.

    ``in_keys`` says where the three inputs are: None (``pixels``, ``action``, ``is_init`` of ``target``, the
    row layout of :mod:`veorl_torchrl.data.keys`), a dict with some of ``"pixels"``, ``"action"``, ``"is_init"``
    (the others keep those names), or the ``tensor_keys`` of the world-model loss the batch trained (a
    :class:`~veorl_torchrl.objectives.trunk.TrunkLoss` or ``TwoStreamWorldModelLoss``: its keys are nested under
    ``("target", ...)``, so pass it the whole batch), so the start states read what the loss was configured to
    read. ``is_init`` is optional in the batch (absent: reset at ``t = 0`` only).
    """
    names = _start_keys(in_keys)
    for field in ("pixels", "action"):
        if target.get(names[field], None) is None:
            raise KeyError(
                f"start_states: the batch has no {names[field]!r} (the {field!r} input). Pass "
                f"in_keys={{'{field}': <key>}} or the world-model loss's tensor_keys. Keys present: "
                f"{sorted(map(str, target.keys(include_nested=True, leaves_only=True)))}."
            )
    embed = world_model.encoder(target.get(names["pixels"]))
    action = target.get(names["action"]).to(embed.dtype)
    post = world_model.trunk.observe(embed, action, target.get(names["is_init"], None))
    return TensorDict(
        stoch=post["stoch"].reshape(-1, post["stoch"].shape[-1]),
        deter=post["deter"].reshape(-1, post["deter"].shape[-1]),
        batch_size=[post.numel()],
    )
