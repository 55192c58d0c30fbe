"""``VideoClip``: the one output type of every source-video loader."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["VideoClip"]


@dataclass(frozen=True)
class VideoClip:
    """An action-free clip of consecutive frames from one source video, trajectory or episode.

    Attributes:
        frames: ``uint8`` array of shape ``(T, H, W, 3)``, RGB, height-width-channel (the DreamerV2 / V-D4RL
            npz ``image`` layout). Consecutive rows are consecutive kept frames: loaders never leave holes.
        origin: Where the frames came from: a file or folder path, followed by ``#...`` suffixes that
            name the part of it (``#episode_000003`` for one LeRobot episode, ``#seg002`` for the third
            chunk of a source that was longer than ``max_length``).
        fps: Frame rate of ``frames`` (the source rate divided by the frame stride), or ``None`` when the
            source does not say.
    """

    frames: np.ndarray
    origin: str
    fps: float | None = None

    def __post_init__(self) -> None:
        frames = self.frames
        if not isinstance(frames, np.ndarray) or frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[-1] != 3:
            described = (
                f"{type(frames).__name__} {getattr(frames, 'dtype', '?')} {getattr(frames, 'shape', '?')}"
                if isinstance(frames, np.ndarray)
                else type(frames).__name__
            )
            raise ValueError(
                f"VideoClip from {self.origin!r}: frames must be a uint8 numpy array of shape (T, H, W, 3), "
                f"got {described}; convert with veorl_torchrl.data.video.validate_frames first"
            )

    def __len__(self) -> int:
        """Number of frames ``T``."""
        return int(self.frames.shape[0])
