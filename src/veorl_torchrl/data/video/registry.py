"""``LOADERS`` and ``open_video_source``: pick a source-video loader by name (for configs and scripts).

The kind and the options are checked before any file is touched, against the loader's own signature: an unknown
kind, an option the loader does not take, a value of the wrong type or an invalid shared option raises
:class:`~veorl_torchrl.config.ConfigError` with one line naming the kind or option, the value and what is allowed.
"""

from __future__ import annotations

import inspect
import numbers
import types
import typing
from collections.abc import Collection, Iterable, Sequence
from pathlib import Path
from typing import Any, Literal, Union

from veorl_torchrl.config import ConfigError
from veorl_torchrl.data.video.image_folders import BridgeRawLoader, ImageFolderLoader, NuScenesLoader
from veorl_torchrl.data.video.lerobot import LeRobotLoader
from veorl_torchrl.data.video.loader import ClipLoader
from veorl_torchrl.data.video.npz_clips import NpzClipLoader
from veorl_torchrl.data.video.options import ClipOptions
from veorl_torchrl.data.video.video_folder import VideoFolderLoader

__all__ = ["LOADERS", "check_video_source", "loader_options", "open_video_source"]

#: Loader classes by their ``kind``.
LOADERS: dict[str, type[ClipLoader]] = {
    cls.kind: cls
    for cls in (VideoFolderLoader, ImageFolderLoader, BridgeRawLoader, NuScenesLoader, NpzClipLoader, LeRobotLoader)
}


#: The options every loader takes (those of :class:`ClipOptions`).
SHARED_OPTIONS: tuple[str, ...] = ("image_size", "frame_stride", "min_length", "max_length", "on_size_change")


def _lead(where: str) -> str:
    return f"{where}: " if where else ""


def _loader_class(kind: object, where: str, kind_field: str = "kind") -> type[ClipLoader]:
    try:
        return LOADERS[kind]  # type: ignore[index]
    except (KeyError, TypeError):
        raise ConfigError(
            f"{_lead(where)}unknown {kind_field} {kind!r}; choose one of {', '.join(sorted(LOADERS))}; fix: set "
            f"{kind_field} to one of them"
        ) from None


def loader_options(kind: str) -> dict[str, Any]:
    """The options of the loader ``kind``: name -> type hint (``root`` excluded).

    Raises:
        ConfigError: If ``kind`` is unknown.
    """
    cls = _loader_class(kind, "loader_options")
    hints = typing.get_type_hints(cls.__init__)
    parameters = inspect.signature(cls.__init__).parameters
    return {name: hints.get(name, Any) for name, p in parameters.items() if p.kind is p.KEYWORD_ONLY}


def _describe_hint(hint: Any) -> str:
    """A type hint in words: ``int | tuple[int, int]`` -> ``"int or [int, int]"``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is type(None):
        return "null"
    if origin is Literal:
        return "one of " + ", ".join(repr(arg) for arg in args)
    if origin in (Union, types.UnionType):
        return " or ".join(_describe_hint(arg) for arg in args)
    if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
        return "[" + ", ".join(_describe_hint(arg) for arg in args) + "]"
    if origin in (tuple, list, Sequence, Iterable):
        return f"a list of {_describe_hint(args[0]) if args else 'values'}"
    return getattr(hint, "__name__", str(hint))


def _matches(value: Any, hint: Any) -> bool:
    """Whether ``value`` (plain config data: lists for sequences) fits ``hint``; unknown hints accept anything."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is Any:
        return True
    if hint is type(None):
        return value is None
    if origin is Literal:
        return value in args
    if origin in (Union, types.UnionType):
        return any(_matches(value, arg) for arg in args)
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool)
    if origin in (tuple, list, Sequence, Iterable):
        return _matches_items(value, origin, args)
    if isinstance(hint, type):
        return isinstance(value, hint)
    return True


def _matches_items(value: Any, origin: Any, args: tuple[Any, ...]) -> bool:
    """:func:`_matches` for tuples, lists, sequences and iterables (never a string); a one-shot iterator passes
    for an ``Iterable`` unchecked, so that checking does not use it up."""
    if isinstance(value, str | bytes):
        return False
    if origin is tuple and not (len(args) == 2 and args[1] is Ellipsis):
        fits = isinstance(value, list | tuple) and len(value) == len(args)
        return fits and all(_matches(item, arg) for item, arg in zip(value, args, strict=True))
    if origin is Iterable and not isinstance(value, Collection):
        return isinstance(value, Iterable)
    containers = Collection if origin is Iterable else (list, tuple, range)
    if not isinstance(value, containers):
        return False
    return not args or all(_matches(item, args[0]) for item in value)


def check_video_source(
    kind: object,
    options: dict[str, Any],
    *,
    where: str = "open_video_source",
    kind_field: str = "kind",
    option_prefix: str = "",
) -> None:
    """Check a loader kind and its options without touching any file.

    Args:
        kind: The loader's name.
        options: The keyword options for it.
        where: How the caller is named at the start of the message (``""``: not at all).
        kind_field: How the kind is named in the message (e.g. ``"import.kind"``).
        option_prefix: Put before each option's name in the message (e.g. ``"import.options."``).

    Raises:
        ConfigError: For an unknown kind, an option the loader does not take, a value of the wrong type, or an
            invalid shared option (see :class:`ClipOptions`); the one-line message names the kind or option, the
            value and what is allowed.
    """
    cls = _loader_class(kind, where, kind_field)
    accepted = loader_options(kind)  # type: ignore[arg-type]
    for name, value in options.items():
        field = f"{option_prefix}{name}"
        if name not in accepted:
            raise ConfigError(
                f"{_lead(where)}{field} is not an option of the {kind!r} loader ({cls.__name__}); its options are "
                f"{', '.join(sorted(accepted))}; fix: remove {field} or use one of those"
            )
        if not _matches(value, accepted[name]):
            expected = _describe_hint(accepted[name])
            raise ConfigError(
                f"{_lead(where)}{field}={value!r} ({type(value).__name__}) is not accepted by the {kind!r} loader; "
                f"expected {expected}; fix: give {field} a value that is {expected}"
            )
    shared = {name: options[name] for name in SHARED_OPTIONS if name in options}
    try:
        ClipOptions(**shared)
    except ValueError as error:
        raise ConfigError(f"{_lead(where)}{option_prefix}{error}") from None


def open_video_source(kind: str, root: str | Path, **kwargs: Any) -> ClipLoader:
    """Build the loader registered as ``kind`` for ``root``.

    Args:
        kind: One of ``"video_folder"``, ``"image_folders"``, ``"bridge"``, ``"nuscenes"``, ``"npz"``,
            ``"lerobot"``.
        root: The folder to read.
        **kwargs: Options of that loader (``image_size``, ``frame_stride``, ``min_length``, ``max_length``,
            ``on_size_change`` and the loader's own, e.g. ``camera`` or ``video_key``).

    Returns:
        The loader; iterate it to stream clips, then read its ``report``.

    Raises:
        ConfigError: (a ``ValueError``) If ``kind`` is unknown, or an option is not one of that loader's, has the
            wrong type or an invalid value (see :func:`check_video_source`).
    """
    check_video_source(kind, kwargs)
    return LOADERS[kind](root, **kwargs)
