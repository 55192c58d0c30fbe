"""Which config fields a resume may change, and the difference between a checkpoint's config and the current one.

A field added to the schema after a checkpoint was written is absent from its saved config; it counts as
unchanged when the current value is the schema's default (a new key keeps the old behaviour by default).
"""

from __future__ import annotations

import dataclasses
from typing import Any

__all__ = ["RESUMABLE_FIELDS", "config_diff", "schema_defaults"]


# Config fields a resume may change (every other difference is refused): bookkeeping, where things live (threads and
# device may change float rounding, nothing else), the learning rates (applied to the resumed optimizers), the
# divergence guard, the evaluation's interval and videos, and the online phase's worker count.
RESUMABLE_FIELDS = (
    "logger",
    "checkpoint",
    "stop_after",
    "data.cache_dir",
    "data.target_dir",  # where the data lives may change (moved, or the same folder spelled otherwise): the
    "data.source_dir",  # data fingerprint in the checkpoint checks that the files are the same
    "eval.record",
    "eval.interval",
    "eval.imagined_video",
    "threads",
    "device",
    "data.pin_memory",  # how a batch is copied to the GPU, not what it holds
    "online.workers",  # the online episodes are the same for any number of workers
    "run_dir",
    "optim.model_lr",
    "optim.actor_lr",
    "optim.value_lr",
    "optim.guard",
)


def _flatten(node: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(node, dict) and node:
        out: dict[str, Any] = {}
        for key, value in node.items():
            out.update(_flatten(value, f"{prefix}{key}."))
        return out
    return {prefix[:-1]: node}


ABSENT = "<absent>"


def schema_defaults() -> dict[str, Any]:
    """The default value of every key of :class:`~veorl_torchrl.config_schema.TrainConfig`, as nested dicts."""
    from veorl_torchrl.config_schema import TrainConfig

    return dataclasses.asdict(TrainConfig())


def config_diff(
    saved: dict, current: dict, *, ignore: tuple[str, ...] = RESUMABLE_FIELDS, defaults: dict | None = None
) -> dict[str, tuple]:
    """``{field: (saved value, current value)}`` of the dotted fields that differ, except under ``ignore``.

    ``defaults`` (e.g. :func:`schema_defaults`): a field absent from ``saved`` (added to the schema since) whose
    current value is its default does not count as a difference.
    """
    flat_saved, flat_current = _flatten(saved), _flatten(current)
    flat_defaults = _flatten(defaults) if defaults is not None else {}
    diff = {}
    for key in sorted(set(flat_saved) | set(flat_current)):
        if any(key == i or key.startswith(i + ".") for i in ignore):
            continue
        a, b = flat_saved.get(key, ABSENT), flat_current.get(key, ABSENT)
        if a == ABSENT and key in flat_defaults and flat_defaults[key] == b:
            continue
        if a != b:
            diff[key] = (a, b)
    return diff
