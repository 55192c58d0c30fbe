"""Build action-free source clip sets: from simulated out-of-domain scenes, or from a user's videos.

Both write a dataset directory in the episode format (``metadata.json`` + ``episodes/ep_{i:06d}.npz``) whose
files hold ``image`` and ``is_first`` only: no actions, no rewards. ``build_source_set`` rolls the benchmark's
:class:`~veorl_torchrl.envs.behavior.SourceScene` s (another embodiment, camera, layout, colouring; never the
target task), cycling through them clip by clip; it resumes like dataset collection. ``import_videos`` converts
anything a :mod:`veorl_torchrl.data.video` loader reads (video folders, BridgeData, NuScenes, npz, LeRobot).

A simulated set also gets one hidden side file per clip, ``hidden/ep_{i:06d}.hidden.npz``: the actions that made
the clip (and, where the simulator has it cheaply, the position of what moves), for diagnosis only; training and
the loaders never open them (layout: :mod:`veorl_torchrl.data.hidden_side_files`).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from tqdm.auto import tqdm

from veorl_torchrl.collection.collect import (
    check_count,
    check_out_dir,
    check_same_settings,
    package_versions,
    quiet_worker_warnings,
)
from veorl_torchrl.collection.job_pool import run_jobs
from veorl_torchrl.collection.preview import write_preview
from veorl_torchrl.collection.rollout import episode_seeds, run_episode
from veorl_torchrl.config import ConfigError
from veorl_torchrl.config_overrides import option_error
from veorl_torchrl.data.dataset_dir import (
    complete_episode_indices,
    episode_path,
    read_metadata,
    write_json_atomic,
    write_metadata,
)
from veorl_torchrl.data.episodes import write_episode
from veorl_torchrl.data.hidden_side_files import (
    HIDDEN_DIR,
    HIDDEN_KEYS,
    HiddenStateRecorder,
    hidden_note,
    hidden_path,
    write_hidden,
)
from veorl_torchrl.data.load_report import LoadReport
from veorl_torchrl.data.video import open_video_source
from veorl_torchrl.data.video.registry import check_video_source
from veorl_torchrl.envs.registry import BENCHMARKS, source_scenes

__all__ = ["SourceSetConfig", "build_source_set", "import_videos"]

_IDENTITY = ("benchmark", "seed", "image_size", "clip_length", "min_length", "scenes")


@dataclass
class SourceSetConfig:
    """What source clips to simulate.

    Attributes:
        benchmark: ``"metaworld"``, ``"highway"`` or ``"crafter"`` (whose source scenes are used).
        clips: number of clips the set should hold.
        out_dir: the clip-set directory.
        clip_length: steps per clip (a clip has ``clip_length + 1`` frames unless its episode ends first).
        min_length: clips with fewer frames (episode ended early) are skipped and counted.
        max_length: only for imported videos (``import.kind``); must stay ``None`` here, where ``clip_length``
            bounds every clip.
        seed: base seed; clip ``i`` uses seeds derived from ``(seed, i)``.
        workers: processes (1 runs in-process).
        image_size: frame side in pixels.
        scenes: which scenes to use: None (the benchmark's ``default`` scene set: all of its scenes except
            opt-in sets such as controls), the name of a scene set (``"control"``: the scenes whose
            ``info["scene_set"]`` is that), or a list of scene names (any set).
    """

    benchmark: str
    clips: int
    out_dir: str
    clip_length: int = 100
    min_length: int = 26
    seed: int = 0
    workers: int = 1
    image_size: int = 64
    scenes: list[str] | str | None = None
    max_length: int | None = None

    def validate(self) -> None:
        wrong = option_error({f.name: getattr(self, f.name) for f in fields(self)}, SourceSetConfig)
        if wrong is not None:
            raise ConfigError(wrong)
        if self.benchmark not in BENCHMARKS:
            raise ValueError(f"benchmark={self.benchmark!r}; expected one of {list(BENCHMARKS)}.")
        for name in ("clips", "clip_length", "min_length", "workers", "image_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}; expected >= 1.")
        if self.min_length > self.clip_length + 1:
            raise ValueError(
                f"min_length={self.min_length} exceeds clip_length + 1 = {self.clip_length + 1}: every clip would be "
                "skipped. Lower min_length or raise clip_length."
            )
        if self.max_length is not None:
            raise ValueError(
                f"max_length={self.max_length} applies to imported videos only (import.kind); a simulated clip has "
                f"at most clip_length + 1 = {self.clip_length + 1} frames. Set clip_length instead, or max_length=null."
            )


_DEFAULT_SET = "default"


def _scene_set(scene) -> str:
    return str(scene.info.get("scene_set", _DEFAULT_SET))


def _select_scenes(cfg: dict[str, Any]):
    scenes = source_scenes(cfg["benchmark"], image_size=cfg["image_size"])
    wanted = _DEFAULT_SET if cfg["scenes"] is None else cfg["scenes"]
    by_name = {scene.name: scene for scene in scenes}
    if isinstance(wanted, str):
        chosen = [scene for scene in scenes if _scene_set(scene) == wanted]
        if not chosen:
            sets = sorted({_scene_set(scene) for scene in scenes})
            raise ValueError(
                f"scenes={wanted!r} is not a {cfg['benchmark']} scene set (sets: {sets}); pass a set name or a list "
                f"of scene names from {sorted(by_name)}."
            )
        return chosen
    unknown = [name for name in wanted if name not in by_name]
    if unknown:
        raise ValueError(f"scenes={unknown} are not {cfg['benchmark']} source scenes; available: {sorted(by_name)}.")
    return [by_name[name] for name in wanted]


_WORKER: dict[str, Any] = {}


def _init_worker(cfg: dict[str, Any]) -> None:
    quiet_worker_warnings()
    _WORKER.update(cfg=cfg, scenes=_select_scenes(cfg), envs={})


def _clip_one(index: int) -> dict[str, Any]:
    cfg, scenes, envs = _WORKER["cfg"], _WORKER["scenes"], _WORKER["envs"]
    # A seeded permutation, so that even a small set mixes scenes instead of taking the first few.
    order = np.random.default_rng(cfg["seed"]).permutation(len(scenes))
    scene = scenes[order[index % len(scenes)]]
    env_seed, rng = episode_seeds(cfg["seed"], index)
    if scene.name not in envs:
        envs[scene.name] = HiddenStateRecorder(scene.make_env(env_seed))
    env = envs[scene.name]
    # Labels are recorded for the hidden side file only; the clip keeps image and is_first.
    episode, stats = run_episode(
        env,
        scene.make_policy(),
        env_seed=env_seed,
        rng=rng,
        max_steps=cfg["clip_length"],
        frame_transform=scene.frame_transform,
        labels=True,
        origin=f"source scene {scene.name} clip {index}",
    )
    path = episode_path(cfg["out_dir"], index)
    frames = episode["image"].shape[0]
    stats = {"index": index, "file": path.name, "scene": scene.name, "frames": frames, "env_seed": env_seed}
    if frames < cfg["min_length"]:
        stats["skipped"] = f"too short (<{cfg['min_length']} frames)"
    else:
        hidden = hidden_path(cfg["out_dir"], index)
        write_hidden(hidden, episode, scene=scene.name, positions=env.positions, position_name=env.position_name)
        stats["hidden"] = f"{HIDDEN_DIR}/{hidden.name}"
        write_json_atomic(path.with_suffix(".json"), stats)
        write_episode(path, {"image": episode["image"], "is_first": episode["is_first"]}, source=True)
    return stats


def _close_worker_envs() -> None:
    for env in _WORKER.get("envs", {}).values():
        env.close()
    _WORKER.clear()


_HIDDEN_NOTE = hidden_note(HIDDEN_KEYS, "the hidden actions (and positions) of each clip")


def build_source_set(cfg: SourceSetConfig, *, progress: bool = True) -> dict[str, Any]:
    """Simulate (or resume) a source clip set; returns the metadata written to ``metadata.json``.

    Each written clip gets its hidden side file first (``hidden/ep_{i:06d}.hidden.npz``, see
    :mod:`veorl_torchrl.data.hidden_side_files`). Clips whose episode ends before ``min_length`` frames are not
    written; they are counted in the metadata
    (``skipped``) and collection continues with further indices until ``clips`` clips exist, within a budget of
    ``4 * clips`` attempts (then it stops and says so).
    """
    cfg.validate()
    out_dir = Path(cfg.out_dir)
    check_out_dir(out_dir)
    config = asdict(cfg)
    config.pop("workers")
    config.pop("max_length")  # None: validate() refuses anything else
    scene_names = [s.name for s in _select_scenes(config)]
    config["scenes"] = scene_names
    existing = read_metadata(out_dir) if out_dir.is_dir() else None
    existing = check_same_settings(existing, config, _IDENTITY, out_dir)  # None: nothing to resume
    check_count(out_dir, cfg.clips, "clips", by_index=False)
    base = {"kind": "source", "config": config, "packages": package_versions(), "hidden": _HIDDEN_NOTE}
    write_metadata(out_dir, {**base, "status": "incomplete"})
    skipped: dict[str, str] = dict((existing or {}).get("skipped", {}))
    attempts = 0
    while True:
        missing = cfg.clips - len(complete_episode_indices(out_dir))
        if missing <= 0 or attempts >= 4 * cfg.clips:
            break
        todo, index = [], 0
        while len(todo) < missing:
            if not episode_path(out_dir, index).exists() and str(index) not in skipped:
                todo.append(index)
            index += 1
        attempts += len(todo)
        try:
            for _, stats in run_jobs(
                _init_worker,
                ({**config, "out_dir": str(out_dir)},),
                _clip_one,
                todo,
                workers=cfg.workers,
                desc=f"source clips ({cfg.benchmark})",
                unit="clip",
                progress=progress,
            ):
                if "skipped" in stats:
                    skipped[str(stats["index"])] = stats["skipped"]
        finally:
            _close_worker_envs()
    clips = []
    for path in sorted((out_dir / "episodes").glob("ep_*.json")):
        with open(path) as f:
            clips.append(json.load(f))
    clips = [c for c in clips if episode_path(out_dir, c["index"]).exists()]
    status = "complete" if len(clips) >= cfg.clips else "incomplete"
    frames = [c["frames"] for c in clips]
    metadata = {
        **base,
        "status": status,
        "statistics": {
            "clips": len(clips),
            "frames": int(np.sum(frames)) if frames else 0,
            "per_scene": {name: sum(c["scene"] == name for c in clips) for name in scene_names},
            "skipped": len(skipped),
        },
        "skipped": skipped,
        "clips": clips,
    }
    if status != "complete":
        metadata["note"] = (
            f"only {len(clips)} of {cfg.clips} clips after {attempts} attempts: too many episodes ended before "
            f"min_length={cfg.min_length} frames; lower min_length or clip_length."
        )
    write_metadata(out_dir, metadata)
    if clips:
        write_preview(out_dir)
    return read_metadata(out_dir)


def import_videos(
    kind: str,
    root: str | os.PathLike,
    out_dir: str | os.PathLike,
    *,
    progress: bool = True,
    **loader_kwargs: Any,
) -> tuple[dict[str, Any], LoadReport]:
    """Convert a user's videos into a source clip set directory.

    Args:
        kind: a loader of :func:`veorl_torchrl.data.video.open_video_source` (``"video_folder"``,
            ``"image_folders"``, ``"bridge"``, ``"nuscenes"``, ``"npz"``, ``"lerobot"``).
        root: where the videos are.
        out_dir: the clip-set directory to write (must not hold another set).
        loader_kwargs: ``image_size``, ``frame_stride``, ``min_length``, ``max_length``, ``on_size_change`` and the
            loader's own options; ``veorl make-source`` passes its top-level ``image_size``, ``min_length`` and
            ``max_length`` here (through ``import.options`` in ``configs/commands/make_source.yaml``, where
            ``import.options`` may override them).

    Returns:
        ``(metadata, report)``; the report lists what was read, what was skipped and why, and the paths that were
        not read at all (``report.ignored``: symlink loops, broken links).

    Raises:
        ConfigError: If ``kind`` is unknown, ``root`` is not set, or an option is not one of that loader's, has the
            wrong type or an invalid value; checked before anything is read or written.
    """
    check_video_source(kind, loader_kwargs, where="", kind_field="import.kind", option_prefix="import.options.")
    if root is None or str(root) == "":
        raise ConfigError(f"import.root is not set (import.kind={kind!r}); fix: pass import.root=<folder>")
    out_dir = Path(out_dir)
    check_out_dir(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise FileExistsError(f"{out_dir} is not empty; choose a new out_dir for the imported clips.")
    loader = open_video_source(kind, root, **loader_kwargs)
    clips = []
    for index, clip in enumerate(tqdm(loader, desc=f"importing {kind}", unit="clip", disable=not progress)):
        frames = clip.frames
        is_first = np.zeros(frames.shape[0], dtype=bool)
        is_first[0] = True
        path = episode_path(out_dir, index)
        write_episode(path, {"image": frames, "is_first": is_first}, source=True)
        clips.append({"index": index, "file": path.name, "origin": clip.origin, "frames": int(frames.shape[0])})
    report = loader.report
    metadata = {
        "kind": "source",
        "config": {"importer": kind, "root": str(root), **{k: v for k, v in loader_kwargs.items()}},
        "packages": package_versions(),
        "status": "complete",
        "statistics": {"clips": len(clips), "frames": int(sum(c["frames"] for c in clips))},
        "report": report.summary(),
        "clips": clips,
    }
    write_metadata(out_dir, metadata)
    if clips:
        write_preview(out_dir)
    return read_metadata(out_dir), report
