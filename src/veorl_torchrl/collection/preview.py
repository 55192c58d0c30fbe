"""A picture of a dataset or a clip set: a few episodes as rows of evenly spaced frames.

Collection and the source-set builder write ``preview.png`` into the directory they fill, so a user can see at
a glance what the data looks like (camera, orientation, colouring, whether the task gets done).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from veorl_torchrl.data.dataset_dir import list_episode_files, read_metadata
from veorl_torchrl.data.episodes import EpisodeFileError, read_episode

__all__ = ["write_preview"]


def _captions(root: Path, names: list[str]) -> dict[str, str]:
    metadata = read_metadata(root) or {}
    captions = {}
    for entry in metadata.get("episodes", []) + metadata.get("clips", []):
        parts = []
        if entry.get("scene"):
            parts.append(entry["scene"])
        if entry.get("return") is not None:
            parts.append(f"return {entry['return']:.0f}")
        if entry.get("success") is not None:
            parts.append("success" if entry["success"] else "no success")
        captions[entry.get("file", "")] = ", ".join(parts)
    return {name: captions.get(name, "") for name in names}


def write_preview(
    root: str | os.PathLike, path: str | os.PathLike | None = None, *, episodes: int = 4, frames: int = 8
) -> Path:
    """Write a PNG grid of ``episodes`` episodes x ``frames`` frames of a dataset directory.

    Args:
        root: the dataset or clip-set directory.
        path: the PNG to write (default ``<root>/preview.png``).
        episodes: how many episodes (evenly spread over the directory).
        frames: frames per episode (evenly spaced from first to last).

    Returns:
        The path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    root = Path(root)
    files = list_episode_files(root).complete
    chosen = [files[i] for i in np.linspace(0, len(files) - 1, min(episodes, len(files))).round().astype(int)]
    captions = _captions(root, [p.name for p in chosen])
    fig, axes = plt.subplots(len(chosen), frames, figsize=(1.3 * frames, 1.5 * len(chosen)), squeeze=False)
    for row, file in zip(axes, chosen, strict=True):
        try:
            images = read_episode(file, keys=("image",), source=True)["image"]
        except EpisodeFileError as err:
            row[0].set_title(f"{file.name}: unreadable ({err})", fontsize=6, loc="left")
            images = np.zeros((1, 8, 8, 3), np.uint8)
        steps = np.linspace(0, len(images) - 1, frames).round().astype(int)
        for ax, t in zip(row, steps, strict=True):
            ax.imshow(images[t])
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_xlabel(f"t={t}", fontsize=6)
        row[0].set_title(f"{file.name}  {captions[file.name]}", fontsize=7, loc="left")
    fig.tight_layout()
    out = Path(path) if path is not None else root / "preview.png"
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
