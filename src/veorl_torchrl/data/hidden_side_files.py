"""Hidden side files of simulated datasets: each episode's positions (and a source clip's actions), for diagnosis.

Source clips are action-free, and training must stay so. But when a clip set is simulated the actions that made
each clip are known, and diagnosing what the behaviour abstraction network learned (do its latent behaviours
follow the hidden actions? does the plan net predict where the object goes?) needs them, and the position of
what moves, in both domains. So the source-set builder (:func:`veorl_torchrl.collection.source_set.build_source_set`)
and the target collector (:func:`veorl_torchrl.collection.collect.collect_dataset`) both write, next to the episodes::

    <out_dir>/episodes/ep_000007.npz          the episode: what training reads (unchanged by the side file)
    <out_dir>/episodes/ep_000007.json         its seeds, length and statistics
    <out_dir>/hidden/ep_000007.hidden.npz     its hidden side file (never read by training or the loaders)

A side file holds, in the DreamerV2 row alignment of the episode (row ``t`` belongs to frame ``t``, ``T + 1``
rows):

=================  ==========================  ====================================================
key                dtype, shape                row ``t``
=================  ==========================  ====================================================
``action``         float32 ``(T+1, A)``        source only: the action that led to frame ``t`` (row 0 is 0), as the
                                               env executed it (clipped); discrete actions one-hot
``reward``         float32 ``(T+1,)``          source only: the reward on arriving at frame ``t`` (row 0 is 0)
``success``        float32 ``(T+1,)``          optional: the per-step success flag, where the env reports one
``position``       float32 ``(T+1, D)``        optional: where the moving object / agent is at frame ``t`` (see
                                               ``position_name``), where the simulator has it cheaply
``scene``          str (0-d)                   the source scene's name; for a target set, the env's name
``position_name``  str (0-d)                   optional: what ``position`` is, e.g. ``"object centre (x, y) in pixels"``
=================  ==========================  ====================================================

Source side files take :data:`HIDDEN_KEYS` from the rollout, target ones :data:`TARGET_HIDDEN_KEYS` (the target
episode already holds its actions and rewards). The position comes from the env's ``hidden_position()`` hook
(:mod:`veorl_torchrl.envs.hidden_position`), recorded per frame by :class:`HiddenStateRecorder`.

Why this layout: the side files live in their own folder (``hidden/``) and end in ``.hidden.npz``, so the dataset
directory's episode listing (``episodes/*.npz``) never sees them, and the npz video loader, which searches a folder
recursively, skips them by name (:func:`is_hidden_side_file`) without counting them as skipped files. A side file
is written before its episode, so a complete episode always has its side file (except in sets written before side
files existed). Read one with :func:`read_hidden`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from veorl_torchrl.atomic_files import atomic_path

__all__ = [
    "HIDDEN_DIR",
    "HIDDEN_KEYS",
    "HIDDEN_SUFFIX",
    "TARGET_HIDDEN_KEYS",
    "HiddenStateRecorder",
    "hidden_note",
    "hidden_path",
    "is_hidden_side_file",
    "read_hidden",
    "write_hidden",
]

HIDDEN_DIR = "hidden"
"""The folder of a dataset (source or target) that holds the hidden side files."""

HIDDEN_SUFFIX = ".hidden.npz"
"""How a hidden side file's name ends (``ep_000007.hidden.npz``)."""

HIDDEN_KEYS = ("action", "reward", "success")
"""The episode arrays a source side file takes from the rollout (besides ``position``, ``scene``, ``position_name``)."""

TARGET_HIDDEN_KEYS = ("success",)
"""The episode arrays a target side file takes from the rollout (its episode file holds the actions and rewards)."""


def hidden_path(root: str | os.PathLike, index: int) -> Path:
    """Where the hidden side file of episode (clip) ``index`` of a dataset lives."""
    return Path(root) / HIDDEN_DIR / f"ep_{index:06d}{HIDDEN_SUFFIX}"


def hidden_note(keys: Sequence[str], what: str) -> dict[str, Any]:
    """The ``hidden`` entry of a dataset's ``metadata.json``: where the side files are, their keys, what they hold."""
    return {
        "files": f"{HIDDEN_DIR}/ep_{{index:06d}}{HIDDEN_SUFFIX}",
        "keys": [*keys, "position", "scene", "position_name"],
        "note": f"diagnosis only: {what}, row t = frame t; training and the loaders never open these files "
        "(veorl_torchrl.data.hidden_side_files)",
    }


def is_hidden_side_file(path: str | os.PathLike) -> bool:
    """True for a hidden side file's name (``*.hidden.npz``), which no clip loader may read."""
    return Path(path).name.endswith(HIDDEN_SUFFIX)


class HiddenStateRecorder(gym.Wrapper):
    """Records the position of what moves after ``reset`` and after every ``step`` (one row per frame).

    The position comes from a ``hidden_position()`` method anywhere in the wrapped env's chain
    (:mod:`veorl_torchrl.envs.hidden_position`); envs without one record nothing (:attr:`positions` is None).
    Observations, rewards and infos pass through unchanged.
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        try:
            self._probe = env.get_wrapper_attr("hidden_position")
        except AttributeError:
            self._probe = None
        try:
            self.position_name: str | None = env.get_wrapper_attr("hidden_position_name")
        except AttributeError:
            self.position_name = None
        self._positions: list[np.ndarray] = []

    @property
    def positions(self) -> np.ndarray | None:
        """The positions recorded since the last reset, float32 ``(frames, D)``; None without a probe."""
        if self._probe is None or not self._positions:
            return None
        return np.stack(self._positions).astype(np.float32)

    def _record(self) -> None:
        if self._probe is not None:
            self._positions.append(np.asarray(self._probe(), dtype=np.float32).reshape(-1))

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._positions = []
        self._record()
        return obs, info

    def step(self, action: Any):
        out = self.env.step(action)
        self._record()
        return out


def write_hidden(
    path: str | os.PathLike,
    episode: Mapping[str, np.ndarray],
    *,
    scene: str,
    positions: np.ndarray | None = None,
    position_name: str | None = None,
    keys: Sequence[str] = HIDDEN_KEYS,
) -> Path:
    """Write an episode's hidden side file atomically (the ``keys`` of a labelled rollout, plus positions).

    Args:
        path: From :func:`hidden_path`.
        episode: The rollout with labels (``run_episode(..., labels=True)``): ``image`` and the ``keys``.
        scene: The source scene's name (a target set: the env's name).
        positions: ``(T+1, D)`` positions, one per frame, or None.
        position_name: What the positions are.
        keys: The rollout arrays to keep: :data:`HIDDEN_KEYS` (source clips) or :data:`TARGET_HIDDEN_KEYS`
            (target episodes); those the rollout lacks are left out, except ``action`` when asked for.

    Raises:
        ValueError: A name that does not end in ``.hidden.npz``, ``action`` asked for but not recorded, or rows
            that do not match the episode's frames (the field and both counts are named).
    """
    path = Path(path)
    if not is_hidden_side_file(path):
        raise ValueError(f"hidden side file {path} must end in {HIDDEN_SUFFIX} (so no clip loader reads it)")
    if "action" in keys and "action" not in episode:
        raise ValueError(f"{path}: the rollout has no 'action'; record it with run_episode(..., labels=True)")
    rows = int(np.asarray(episode["image"]).shape[0])
    arrays: dict[str, np.ndarray] = {k: np.asarray(episode[k]) for k in keys if k in episode}
    if positions is not None:
        arrays["position"] = np.asarray(positions, dtype=np.float32)
    for key, value in arrays.items():
        if value.shape[0] != rows:
            raise ValueError(
                f"{path}: field {key!r} has {value.shape[0]} rows but the clip has {rows} frames; the side file needs "
                "one row per frame (row 0 = the first frame)"
            )
    arrays["scene"] = np.asarray(str(scene))
    if position_name is not None and positions is not None:
        arrays["position_name"] = np.asarray(str(position_name))
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez_compressed(f, **arrays)
    return path


def read_hidden(path: str | os.PathLike) -> dict[str, Any]:
    """Read a hidden side file (diagnosis only): arrays as numpy, ``scene`` and ``position_name`` as ``str``."""
    with np.load(Path(path), allow_pickle=False) as data:
        out: dict[str, Any] = {k: data[k] for k in data.files}
    for key in ("scene", "position_name"):
        if key in out:
            out[key] = str(out[key])
    return out
