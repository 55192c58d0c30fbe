"""Collect an offline target dataset with a scripted behaviour policy.

``collect_dataset`` writes one directory::

    <out_dir>/metadata.json                recipe, seeds, env config, package versions, statistics
    <out_dir>/preview.png                  a few episodes as rows of frames
    <out_dir>/episodes/ep_000000.npz       one compressed episode per file (veorl_torchrl.data.episodes)
    <out_dir>/episodes/ep_000000.json      that episode's seeds, return, success and policy parameters
    <out_dir>/hidden/ep_000000.hidden.npz  its hidden side file: the position of what moves at each frame (and
                                           the success flags), for diagnosis only (veorl_torchrl.data.hidden_side_files)

The side file is written before the episode and never read by training or the loaders; the episode file is
the same with or without it. Collection resumes: an episode whose ``.npz`` exists is complete (files are renamed
into place when written) and is not collected again; anything else is (re)collected. Running again with a larger
``episodes`` extends the dataset; a smaller ``episodes`` than the folder holds is refused (the extra episodes
would stay and be trained on). A directory collected with another env, recipe, seed or image size is refused,
naming the fields that differ, so two datasets are never mixed; one that holds a ``metadata.json`` but no episode
yet (a collection that failed at its start) is started afresh. Every check (types, the folder, ``env_kwargs`` and
``policy_kwargs`` against the factories' signatures) runs before anything is written.
"""

from __future__ import annotations

import inspect
import json
import multiprocessing
import typing
import warnings
from dataclasses import asdict, dataclass, field, fields
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from veorl_torchrl.collection.job_pool import run_jobs
from veorl_torchrl.collection.preview import write_preview
from veorl_torchrl.collection.rollout import episode_seeds, run_episode
from veorl_torchrl.config import ConfigError
from veorl_torchrl.config_overrides import option_error, type_words, value_matches
from veorl_torchrl.data.dataset_dir import (
    complete_episode_indices,
    episode_path,
    read_metadata,
    write_json_atomic,
    write_metadata,
)
from veorl_torchrl.data.episodes import write_episode
from veorl_torchrl.data.hidden_side_files import (
    TARGET_HIDDEN_KEYS,
    HiddenStateRecorder,
    hidden_note,
    hidden_path,
    write_hidden,
)
from veorl_torchrl.envs.hidden_position import with_target_position
from veorl_torchrl.envs.registry import RECIPES, benchmark_of, env_config, make_behavior_policy, make_gym_env

__all__ = [
    "CollectConfig",
    "check_count",
    "check_out_dir",
    "check_same_settings",
    "collect_dataset",
    "dataset_statistics",
    "package_versions",
    "quiet_worker_warnings",
]

_PACKAGES = (
    "veorl-torchrl",
    "numpy",
    "torch",
    "torchrl",
    "tensordict",
    "gymnasium",
    "metaworld",
    "mujoco",
    "highway-env",
    "crafter",
    "gymnasium-robotics",
)
# Fields that define a dataset; a resumed collection must match them.
_IDENTITY = ("env", "recipe", "seed", "image_size", "max_steps", "env_kwargs", "policy_kwargs")


@dataclass
class CollectConfig:
    """What to collect.

    Attributes:
        env: env name, e.g. ``"metaworld/button-press"``, ``"highway"``, ``"crafter/collect_wood"``.
        recipe: behaviour policy recipe: ``"expert"``, ``"medium"`` or ``"random"``.
        episodes: number of episodes the dataset should hold.
        out_dir: the dataset directory.
        seed: base seed; episode ``i`` uses seeds derived from ``(seed, i)``.
        workers: collection processes (1 runs in-process).
        image_size: frame side in pixels.
        max_steps: cap on steps per episode (None: the env's own limit).
        env_kwargs, policy_kwargs: extra arguments of the env and policy factories.
    """

    env: str
    recipe: str
    episodes: int
    out_dir: str
    seed: int = 0
    workers: int = 1
    image_size: int = 64
    max_steps: int | None = None
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    policy_kwargs: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> None:
        wrong = option_error({f.name: getattr(self, f.name) for f in fields(self)}, CollectConfig)
        if wrong is not None:
            raise ConfigError(wrong)
        benchmark_of(self.env)
        if self.recipe not in RECIPES:
            raise ValueError(f"recipe={self.recipe!r}; expected one of {list(RECIPES)}.")
        for name in ("episodes", "workers", "image_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name}={getattr(self, name)}; expected >= 1.")
        if self.image_size < 16:
            raise ValueError(f"image_size={self.image_size}; expected >= 16 pixels.")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps={self.max_steps}; expected >= 1 or None.")


def package_versions() -> dict[str, str]:
    """Installed versions of the packages a dataset's content depends on."""
    versions = {}
    for name in _PACKAGES:
        try:
            versions[name] = importlib_metadata.version(name)
        except importlib_metadata.PackageNotFoundError:
            continue
    return versions


def _space_dict(space: gym.Space) -> dict[str, Any]:
    if isinstance(space, gym.spaces.Box):
        return {"type": "Box", "shape": list(space.shape), "low": space.low.tolist(), "high": space.high.tolist()}
    if isinstance(space, gym.spaces.Discrete):
        # Stored one-hot: bounds of the one-hot encoding.
        return {"type": "Discrete", "n": int(space.n), "encoding": "one-hot", "low": 0.0, "high": 1.0}
    return {"type": type(space).__name__}


# ------------------------------------------------------------------ worker side (module-level, picklable)
_WORKER: dict[str, Any] = {}


def quiet_worker_warnings() -> None:
    """In a spawned worker process only: silence simulator warnings (the caller's filters stay untouched)."""
    if multiprocessing.parent_process() is not None:
        warnings.filterwarnings("ignore")


def _init_worker(cfg: dict[str, Any]) -> None:
    quiet_worker_warnings()
    env = make_gym_env(cfg["env"], seed=cfg["seed"], image_size=cfg["image_size"], **cfg["env_kwargs"])
    # Records the position per frame for the hidden side file; the episode itself is unchanged.
    env = HiddenStateRecorder(with_target_position(env, benchmark_of(cfg["env"])))
    policy = make_behavior_policy(cfg["env"], cfg["recipe"], **cfg["policy_kwargs"])
    _WORKER.update(cfg=cfg, env=env, policy=policy)


def _collect_one(index: int) -> dict[str, Any]:
    cfg, env, policy = _WORKER["cfg"], _WORKER["env"], _WORKER["policy"]
    env_seed, rng = episode_seeds(cfg["seed"], index)
    path = episode_path(cfg["out_dir"], index)
    episode, stats = run_episode(
        env, policy, env_seed=env_seed, rng=rng, max_steps=cfg["max_steps"], origin=f"{cfg['env']} episode {index}"
    )
    stats = {"index": index, "file": path.name, **stats}
    write_hidden(
        hidden_path(cfg["out_dir"], index),
        episode,
        scene=cfg["env"],
        positions=env.positions,
        position_name=env.position_name,
        keys=TARGET_HIDDEN_KEYS,
    )
    write_json_atomic(path.with_suffix(".json"), stats)
    write_episode(path, episode)
    return stats


# ------------------------------------------------------------------ driver side
_HIDDEN_NOTE = hidden_note(TARGET_HIDDEN_KEYS, "the position of what moves in each episode, where the env has it")


def dataset_statistics(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Count, success rate and return/length statistics of per-episode stats dicts."""
    returns = np.asarray([e["return"] for e in episodes], dtype=np.float64)
    lengths = np.asarray([e["length"] for e in episodes], dtype=np.float64)
    successes = [e["success"] for e in episodes if e.get("success") is not None]
    out: dict[str, Any] = {
        "episodes": len(episodes),
        "steps": int(lengths.sum()),
        "success_rate": float(np.mean(successes)) if successes else None,
        "return_mean": float(returns.mean()) if len(returns) else None,
        "return_std": float(returns.std()) if len(returns) else None,
        "return_min": float(returns.min()) if len(returns) else None,
        "return_max": float(returns.max()) if len(returns) else None,
        "length_mean": float(lengths.mean()) if len(lengths) else None,
        "terminated": int(sum(bool(e.get("terminated")) for e in episodes)),
    }
    if any("crashed" in e for e in episodes):
        out["crash_rate"] = float(np.mean([bool(e.get("crashed")) for e in episodes]))
    return out


def check_out_dir(out_dir: str | Path, key: str = "out_dir") -> None:
    """Refuse an ``out_dir`` that is a file, or lies under one (a ConfigError naming ``key``, the value and the fix),
    before anything is written."""
    out_dir = Path(out_dir)
    for path in (out_dir, *out_dir.parents):
        if path.exists():
            if not path.is_dir():
                where = "is a file" if path == out_dir else f"lies under the file {path}"
                raise ConfigError(
                    f"{key}={str(out_dir)!r} {where}, but {key} must be a folder (a new one, or a dataset folder to "
                    f"resume); choose another {key}."
                )
            return


def check_same_settings(
    existing: dict[str, Any] | None, config: dict[str, Any], fields: tuple[str, ...], out_dir: Path
) -> dict[str, Any] | None:
    """Refuse to resume into ``out_dir`` when it was written with other ``fields`` (or has episodes but no metadata);
    returns the metadata to resume from, None to start afresh: a folder with a ``metadata.json`` but no complete
    episode yet (a collection that failed at its start) has nothing to keep, whatever its settings.

    ``config`` is compared after a JSON round trip, as it is stored (tuples become lists).
    """
    on_disk = complete_episode_indices(out_dir)
    if existing is None:
        if on_disk:
            raise ValueError(
                f"{out_dir} holds episode files but no metadata.json, so its settings are unknown; use another "
                "out_dir, or restore metadata.json to resume it."
            )
        return None
    if not on_disk:
        return None
    current = json.loads(json.dumps(config, default=str))
    previous = existing.get("config", {})
    differ = {k: (previous.get(k), current.get(k)) for k in fields if previous.get(k) != current.get(k)}
    if differ:
        listing = ", ".join(f"{k}: {old!r} on disk vs {new!r} now" for k, (old, new) in differ.items())
        raise ValueError(
            f"{out_dir} holds data written with other settings ({listing}). Use another out_dir, or the same "
            "settings to resume or extend it."
        )
    return existing


def check_count(out_dir: Path, wanted: int, key: str = "episodes", *, by_index: bool = True) -> None:
    """Refuse to collect fewer episodes (``key=wanted``) than ``out_dir`` holds, before anything is written: the
    extra files would stay and be read by training, while the metadata would list ``wanted``. ``by_index``: episode
    ``i`` is ``ep_{i:06d}.npz`` (a target dataset), so any index ``>= wanted`` is one too many; else (source clips,
    whose skipped indices leave gaps) the count is compared."""
    on_disk = complete_episode_indices(out_dir)
    needed = (max(on_disk) + 1 if by_index else len(on_disk)) if on_disk else 0
    if needed > wanted:
        raise ConfigError(
            f"out_dir={str(out_dir)!r} holds {len(on_disk)} {key} but {key}={wanted}: the extra ones would stay "
            f"and be read by training. Pass {key}={needed} (or more) to resume or extend this dataset, or choose "
            f"another out_dir for a dataset of {wanted}."
        )


def _factory_kwargs_error(factory: Any, kwargs: dict[str, Any], key: str, reserved: tuple[str, ...] = ()) -> str | None:
    """The message for a keyword of ``kwargs`` (``key``: ``env_kwargs`` or ``policy_kwargs``) that ``factory``
    does not take (or that ``reserved`` top-level keys set), or whose value is not of the type its annotation says;
    None when all fit."""
    taken = sorted(set(kwargs) & set(reserved))
    if taken:
        return f"{key} {taken} are set by the top-level key(s) of the same name; pass {taken[0]}=<value> instead."
    try:
        parameters = inspect.signature(factory).parameters
    except (TypeError, ValueError):
        return None
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        accepted = None
    else:
        accepted = [
            k
            for k, p in parameters.items()
            if k not in reserved
            and (
                p.kind is inspect.Parameter.KEYWORD_ONLY
                or (p.kind is inspect.Parameter.POSITIONAL_OR_KEYWORD and p.default is not inspect.Parameter.empty)
            )
        ]
        unknown = sorted(set(kwargs) - set(accepted))
        if unknown:
            takes = f"it accepts {accepted}" if accepted else "it takes none"
            return f"{key} {unknown} are not arguments of {factory.__name__}; {takes}."
    try:
        hints = typing.get_type_hints(factory)
    except Exception:  # noqa: BLE001 - an annotation that cannot be resolved: no type check
        return None
    for name, value in kwargs.items():
        if name in hints and not value_matches(value, hints[name]):
            return f"{key}.{name}={value!r}: expected {type_words(hints[name])} (an argument of {factory.__name__})."
    return None


def _check_factory_kwargs(cfg: CollectConfig) -> None:
    """``env_kwargs`` and ``policy_kwargs`` against the env's and the behaviour policy's factories, before the
    first write (a bad one is a ConfigError naming the key, the value and what the factory accepts)."""
    from veorl_torchrl.envs import registry

    _, spec, _ = registry._parse(cfg.env)
    factories = (
        (
            registry._load(spec.module, spec.gym_factory, spec.extra),
            cfg.env_kwargs,
            "env_kwargs",
            ("seed", "image_size"),
        ),
        (registry._load(spec.policy_module, spec.policy_factory, spec.extra), cfg.policy_kwargs, "policy_kwargs", ()),
    )
    for factory, kwargs, key, reserved in factories:
        message = _factory_kwargs_error(factory, kwargs, key, reserved)
        if message is not None:
            raise ConfigError(message)


def _read_stats(out_dir: Path, index: int) -> dict[str, Any]:
    sidecar = episode_path(out_dir, index).with_suffix(".json")
    with open(sidecar) as f:
        return json.load(f)


def collect_dataset(cfg: CollectConfig, *, progress: bool = True) -> dict[str, Any]:
    """Collect (or resume) a dataset; returns the metadata written to ``metadata.json``."""
    cfg.validate()
    out_dir = Path(cfg.out_dir)
    check_out_dir(out_dir)
    config = asdict(cfg)
    config.pop("workers")
    config["out_dir"] = str(out_dir)
    existing = read_metadata(out_dir) if out_dir.is_dir() else None
    check_same_settings(existing, config, _IDENTITY, out_dir)
    check_count(out_dir, cfg.episodes)
    _check_factory_kwargs(cfg)

    env_settings = env_config(cfg.env, image_size=cfg.image_size, **cfg.env_kwargs)
    probe = make_gym_env(cfg.env, seed=cfg.seed, image_size=cfg.image_size, **cfg.env_kwargs)
    try:
        action_space = _space_dict(probe.action_space)
    finally:
        probe.close()
    base = {
        "kind": "target",
        "config": config,
        "action_space": action_space,
        "env_config": env_settings,
        "packages": package_versions(),
        "hidden": _HIDDEN_NOTE,
    }
    write_metadata(out_dir, {**base, "status": "incomplete"})

    done = {i for i in complete_episode_indices(out_dir) if i < cfg.episodes}
    todo = [i for i in range(cfg.episodes) if i not in done]
    worker_cfg = {**config, "out_dir": str(out_dir)}
    successes: list[bool] = []

    def postfix(stats: dict[str, Any]) -> dict[str, Any]:
        if stats.get("success") is not None:
            successes.append(bool(stats["success"]))
        shown = {"return": f"{stats['return']:.1f}"}
        if successes:
            shown["success"] = f"{np.mean(successes):.2f}"
        return shown

    jobs = run_jobs(
        _init_worker,
        (worker_cfg,),
        _collect_one,
        todo,
        workers=cfg.workers,
        desc=f"collecting {cfg.env} ({cfg.recipe})" + (f", {len(done)} already done" if done else ""),
        unit="ep",
        progress=progress,
        postfix=postfix,
    )
    try:
        for _ in jobs:
            pass
    finally:
        if _WORKER:  # the in-process worker (workers=1)
            _WORKER["env"].close()
            _WORKER.clear()

    episodes = [_read_stats(out_dir, i) for i in range(cfg.episodes)]
    metadata = {**base, "status": "complete", "statistics": dataset_statistics(episodes), "episodes": episodes}
    write_metadata(out_dir, metadata)
    write_preview(out_dir)
    return read_metadata(out_dir)
