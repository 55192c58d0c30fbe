"""One line for a bad override: a value of the wrong type names the key and the expected type
(``data.batch_size='abc': expected an int``), an unknown key the close matches among the keys of its group."""

from __future__ import annotations

import dataclasses
import difflib
import re
import types
import typing
from typing import Any

from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError

from veorl_torchrl.config_schema import TrainConfig

__all__ = ["override_error_message", "type_mismatch"]


_TYPE_WORDS = {int: "an int", float: "a number", bool: "a bool (true or false)", str: "a string"}
_PLURALS = {int: "ints", float: "numbers", bool: "bools", str: "strings"}


def _schema_type(path: str) -> Any:
    """The annotated type of a dotted key of :class:`TrainConfig` (``"data.batch_size"`` -> ``int``; a list
    element ``"model.decoder_kernels[0]"`` -> ``int``), or None for a key the schema does not type."""
    node: Any = TrainConfig
    for part in re.findall(r"\[\d+\]|[^.\[\]]+", path):
        node = _without_none(node)
        if part.startswith("["):
            node = typing.get_args(node)[0] if typing.get_origin(node) is list else None
        elif dataclasses.is_dataclass(node):
            node = typing.get_type_hints(node).get(part)
        else:
            node = None
        if node is None:
            return None
    return node


def _without_none(tp: Any) -> Any:
    """``X`` for ``X | None`` (one other type), else ``tp``."""
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    return args[0] if _is_union(tp) and len(args) == 1 else tp


def _is_union(tp: Any) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def _type_words(tp: Any) -> str:
    """How an error message names a schema type: ``"an int"``, ``"a list of ints or null"``, ``"a mapping"``."""
    if _is_union(tp):
        args = typing.get_args(tp)
        words = " or ".join(_type_words(a) for a in args if a is not type(None))
        return words + (" or null" if type(None) in args else "")
    origin = typing.get_origin(tp)
    if origin is list:
        (item,) = typing.get_args(tp) or (Any,)
        return f"a list of {_PLURALS.get(item, 'values')}"
    if origin is dict or tp is dict:
        return "a mapping (key: value)"
    if dataclasses.is_dataclass(tp):
        return f"a group of keys ({tp.__name__})"
    return _TYPE_WORDS.get(tp, getattr(tp, "__name__", str(tp)))


def type_mismatch(err: BaseException) -> tuple[str, Any, str] | None:
    """``(key, value given, expected type in words)`` of an OmegaConf validation error (``err`` or one of its
    causes, as hydra wraps it) on a key of :class:`TrainConfig`; None for other errors."""
    while err is not None and not isinstance(err, ValidationError):
        err = err.__cause__
    key = getattr(err, "full_key", None)
    expected = _schema_type(key) if key else None
    if expected is None:
        return None
    return key, err.value, _type_words(expected)


def override_error_message(err: BaseException) -> str | None:
    """One line for a wrong-type override (``data.batch_size='abc': expected an int``) or an override of an
    unknown key (``data.batch_sise: no such key; did you mean data.batch_size?``), or None when ``err`` is
    neither on a key of :class:`TrainConfig`."""
    mismatch = type_mismatch(err)
    if mismatch is not None:
        key, value, expected = mismatch
        return f"{key}={value!r}: expected {expected}."
    return _unknown_key_message(err)


def _unknown_key_message(err: BaseException | None) -> str | None:
    """``data.foo: no such key; ...`` with close matches among the keys of its group (or all of them)."""
    while err is not None and not isinstance(err, ConfigAttributeError | ConfigKeyError):
        err = err.__cause__
    key = getattr(err, "full_key", None)
    if not key:
        return None
    parent, _, name = key.rpartition(".")
    group = _without_none(_schema_type(parent)) if parent else TrainConfig
    if not dataclasses.is_dataclass(group):
        return None
    names = [f.name for f in dataclasses.fields(group)]
    prefix = f"{parent}." if parent else ""
    close = difflib.get_close_matches(name, names, n=3)
    if close:
        return f"{key}: no such key; did you mean {', '.join(prefix + c for c in close)}?"
    return f"{key}: no such key; the keys of {parent or 'the config'} are {', '.join(names)}."
