"""One line for a bad override: a value of the wrong type names the key and the expected type
(``data.batch_size='abc': expected an int``), an unknown key the close matches among the keys of its group.

The keys are :class:`TrainConfig`'s, or those of another command's config (``collect``, ``make-source``: the key
tree of its yaml file, :func:`override_error_message`'s ``keys``); :func:`option_error` checks a plain mapping of
options against a dataclass's annotations (the configs without a hydra schema)."""

from __future__ import annotations

import dataclasses
import difflib
import numbers
import re
import types
import typing
from collections.abc import Mapping
from typing import Any

from omegaconf.errors import ConfigAttributeError, ConfigKeyError, ValidationError

from veorl_torchrl.config_schema import TrainConfig

__all__ = ["option_error", "override_error_message", "type_mismatch", "type_words", "value_matches"]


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


def type_words(tp: Any) -> str:
    """How an error message names a type annotation: ``"an int"``, ``"a number or null"``, ``"a mapping"``."""
    return _type_words(tp)


def value_matches(value: Any, tp: Any) -> bool:
    """Whether ``value`` (as yaml, hydra or a caller gives it) is of the annotated type ``tp``: an int (numpy's
    too) is not a bool, a number is an int or a float, a list may be a tuple, ``X | None`` also takes None; a type
    this check does not know takes anything."""
    if tp is Any:
        return True
    if _is_union(tp):
        return any(value_matches(value, arg) for arg in typing.get_args(tp))
    if tp is type(None):
        return value is None
    origin = typing.get_origin(tp)
    if origin is list or tp is list:
        (item,) = typing.get_args(tp) or (Any,)
        return isinstance(value, list | tuple) and all(value_matches(v, item) for v in value)
    if origin is dict or tp is dict:
        return isinstance(value, dict)
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool)
    if isinstance(tp, type) and origin is None:
        return isinstance(value, tp)
    return True


def option_error(options: Mapping[str, Any], schema: type, prefix: str = "") -> str | None:
    """The one-line message for the first option of ``options`` that is not a field of the dataclass ``schema``
    (with close matches) or whose value does not match the field's annotation (``episodes='abc': expected an
    int.``), or None when every option fits. ``prefix`` is put before the keys (``"collect."`` in demo)."""
    hints = typing.get_type_hints(schema)
    names = [f.name for f in dataclasses.fields(schema)]
    for key, value in options.items():
        if key not in hints:
            close = difflib.get_close_matches(str(key), names, n=3)
            if close:
                return f"{prefix}{key}: no such key; did you mean {', '.join(prefix + c for c in close)}?"
            return f"{prefix}{key}: no such key; the keys are {', '.join(prefix + n for n in names)}."
        if not value_matches(value, hints[key]):
            message = f"{prefix}{key}={value!r}: expected {_type_words(hints[key])}."
            if isinstance(value, int | float) and not isinstance(value, bool) and value_matches("text", hints[key]):
                message += f" Quote it to pass it as a string: \"{prefix}{key}='{value}'\"."
            return message
    return None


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


def override_error_message(err: BaseException, keys: Mapping[str, Any] | None = None) -> str | None:
    """One line for a wrong-type override (``data.batch_size='abc': expected an int``) or an override of an
    unknown key (``data.batch_sise: no such key; did you mean data.batch_size?``), or None when ``err`` is
    neither on a key of :class:`TrainConfig`.

    ``keys``: the key tree (a nested mapping) of another command's config, e.g. ``collect.yaml``'s; an unknown key
    is then looked up there instead of in :class:`TrainConfig` (those configs have no schema, so no wrong type
    reaches here)."""
    if keys is not None:
        return _unknown_key_message(err, keys)
    mismatch = type_mismatch(err)
    if mismatch is not None:
        key, value, expected = mismatch
        return f"{key}={value!r}: expected {expected}."
    return _unknown_key_message(err)


def _unknown_key_message(err: BaseException | None, keys: Mapping[str, Any] | None = None) -> str | None:
    """``data.foo: no such key; ...`` with close matches among the keys of its group (or all of them); with
    ``keys``, the groups are those of that key tree."""
    while err is not None and not isinstance(err, ConfigAttributeError | ConfigKeyError):
        err = err.__cause__
    key = getattr(err, "full_key", None)
    if not key:
        return None
    parent, _, name = key.rpartition(".")
    if keys is not None:
        node: Any = keys
        for part in parent.split(".") if parent else ():
            node = node.get(part) if isinstance(node, Mapping) else None
        if not isinstance(node, Mapping):
            return None
        if not node:  # a free mapping such as env_kwargs: its keys are added with +
            return f"{key}: no such key ({parent or 'the config'} is empty); add it with +{key}=<value>."
        names = [str(n) for n in node]
    else:
        group = _without_none(_schema_type(parent)) if parent else TrainConfig
        if not dataclasses.is_dataclass(group):
            return None
        names = [f.name for f in dataclasses.fields(group)]
    prefix = f"{parent}." if parent else ""
    close = difflib.get_close_matches(name, names, n=3)
    if close:
        return f"{key}: no such key; did you mean {', '.join(prefix + c for c in close)}?"
    return f"{key}: no such key; the keys of {parent or 'the config'} are {', '.join(names)}."
