"""Natural ("human") sort order for file names: ``im_2.jpg`` before ``im_10.jpg``."""

from __future__ import annotations

import re
from pathlib import PurePath

__all__ = ["natural_sort_key"]

_DIGITS = re.compile(r"(\d+)")


def natural_sort_key(path: str | PurePath) -> tuple[tuple[tuple[int, int | str], ...], ...]:
    """Sort key that compares each path component piecewise, numbers by value and text case-insensitively.

    Args:
        path: A file name or a (relative) path; components are compared one after another, so every file of
            ``a/`` sorts before ``a2/``.

    Returns:
        A tuple usable as ``sorted(paths, key=natural_sort_key)``.
    """
    parts = PurePath(path).parts
    return tuple(
        tuple((0, int(piece)) if piece.isdigit() else (1, piece.lower()) for piece in _DIGITS.split(part) if piece)
        for part in parts
    )
