"""Loaders of action-free source videos: folders of videos or images, BridgeData-V2, nuScenes, npz, LeRobot.

Every loader streams :class:`VideoClip` objects (``uint8`` frames ``(T, H, W, 3)``, their origin and fps)
and keeps a :class:`LoadReport` of what it read, skipped and did not read at all (symlink loops, ...). They share
the options ``image_size``, ``frame_stride``, ``min_length``, ``max_length`` and ``on_size_change`` (see
:class:`ClipLoader`); :func:`open_video_source` checks the kind and the options first (``ConfigError``)::

    loader = open_video_source("video_folder", "my_videos/", frame_stride=2, min_length=26, max_length=500)
    clips = loader.load_all()
    print(loader.report.summary())
"""

from veorl_torchrl.data.load_report import LoadReport
from veorl_torchrl.data.natural_sort import natural_sort_key
from veorl_torchrl.data.video.clip import VideoClip
from veorl_torchrl.data.video.clip_builder import ClipBuilder
from veorl_torchrl.data.video.frames import center_crop_box, resize_frames, resize_image, validate_frames
from veorl_torchrl.data.video.image_folders import (
    IMAGE_EXTENSIONS,
    BridgeRawLoader,
    ImageFolderLoader,
    NuScenesLoader,
)
from veorl_torchrl.data.video.lerobot import LeRobotLoader
from veorl_torchrl.data.video.loader import ClipLoader
from veorl_torchrl.data.video.npz_clips import IMAGE_KEYS, LABEL_KEYS, NpzClipLoader
from veorl_torchrl.data.video.options import ClipOptions, ImageSize, SizeChangePolicy, normalize_image_size
from veorl_torchrl.data.video.registry import LOADERS, check_video_source, open_video_source
from veorl_torchrl.data.video.tree_walk import walk_tree
from veorl_torchrl.data.video.video_decoder import VideoDecodeError, VideoReader
from veorl_torchrl.data.video.video_folder import VIDEO_EXTENSIONS, VideoFolderLoader

__all__ = [
    "IMAGE_EXTENSIONS",
    "IMAGE_KEYS",
    "LABEL_KEYS",
    "LOADERS",
    "VIDEO_EXTENSIONS",
    "BridgeRawLoader",
    "ClipBuilder",
    "ClipLoader",
    "ClipOptions",
    "ImageFolderLoader",
    "ImageSize",
    "LeRobotLoader",
    "LoadReport",
    "NpzClipLoader",
    "NuScenesLoader",
    "SizeChangePolicy",
    "VideoClip",
    "VideoDecodeError",
    "VideoFolderLoader",
    "VideoReader",
    "center_crop_box",
    "check_video_source",
    "natural_sort_key",
    "normalize_image_size",
    "open_video_source",
    "resize_frames",
    "resize_image",
    "validate_frames",
    "walk_tree",
]
