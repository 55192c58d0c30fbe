"""``LOADERS`` and ``open_video_source``: pick a source-video loader by name (for configs and scripts)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from veorl_torchrl.data.video.image_folders import BridgeRawLoader, ImageFolderLoader, NuScenesLoader
from veorl_torchrl.data.video.lerobot import LeRobotLoader
from veorl_torchrl.data.video.loader import ClipLoader
from veorl_torchrl.data.video.npz_clips import NpzClipLoader
from veorl_torchrl.data.video.video_folder import VideoFolderLoader

__all__ = ["LOADERS", "open_video_source"]

#: Loader classes by their ``kind``.
LOADERS: dict[str, type[ClipLoader]] = {
    cls.kind: cls
    for cls in (VideoFolderLoader, ImageFolderLoader, BridgeRawLoader, NuScenesLoader, NpzClipLoader, LeRobotLoader)
}


def open_video_source(kind: str, root: str | Path, **kwargs: Any) -> ClipLoader:
    """Build the loader registered as ``kind`` for ``root``.

    Args:
        kind: One of ``"video_folder"``, ``"image_folders"``, ``"bridge"``, ``"nuscenes"``, ``"npz"``,
            ``"lerobot"``.
        root: The folder to read.
        **kwargs: Options of that loader (``image_size``, ``frame_stride``, ``min_length``, ``max_length`` and
            the loader's own, e.g. ``camera`` or ``video_key``).

    Returns:
        The loader; iterate it to stream clips, then read its ``report``.

    Raises:
        ValueError: If ``kind`` is unknown.
        TypeError: If a keyword is not an option of that loader.
    """
    try:
        cls = LOADERS[kind]
    except KeyError:
        raise ValueError(
            f"open_video_source: unknown kind {kind!r}; choose one of {', '.join(sorted(LOADERS))}"
        ) from None
    try:
        return cls(root, **kwargs)
    except TypeError as error:
        if "unexpected keyword argument" not in str(error):
            raise
        raise TypeError(f"open_video_source(kind={kind!r}): {error}; see help({cls.__name__})") from error
