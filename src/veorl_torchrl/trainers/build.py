"""Build everything a training run needs from a validated :class:`~veorl_torchrl.config.TrainConfig`.

:func:`check_inputs` opens the datasets and the env before anything trains, so a wrong path, an image size or
an action space that does not match fails first, with the fix in the message. :func:`build_run` then composes the
builders, each on its own config node: the world model, the actor and critic (:mod:`.build_models`), the replay
buffers, one seeded generator each (:mod:`.build_buffers`), the losses and the slow critic
(:mod:`.build_losses`), the three :class:`~veorl_torchrl.trainers.stages.Stage` objects, the schedule and the named
hand-over steps (:mod:`.build_stages`) and the optimizers (:mod:`.build_optimizers`). The builders' names are
re-exported here.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from torch import nn

from veorl_torchrl.config import ConfigError
from veorl_torchrl.data.cache import REWARD_WARN_BOUND, CacheDirError, DatasetCache, describe_skips, load_cache
from veorl_torchrl.data.dataset_dir import collected_env, list_episode_files
from veorl_torchrl.data.episodes import EpisodeFileError, episode_length
from veorl_torchrl.data.online_buffer import GrowingTargetData
from veorl_torchrl.modules import LatentActor, LatentCritic
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.trainers.build_buffers import build_buffers, growing_target, sequence_buffer, source_subset
from veorl_torchrl.trainers.build_losses import (
    Losses,
    SlowCriticState,
    build_losses,
    check_loss_options,
    entropy_default,
    is_baseline,
    omega_default,
)
from veorl_torchrl.trainers.build_models import (
    ActionSpace,
    Models,
    WorldModelRun,
    build_models,
    build_world_model,
    build_world_model_run,
    load_ban,
)
from veorl_torchrl.trainers.build_optimizers import build_optimizers
from veorl_torchrl.trainers.build_stages import (
    BAN_GATE,
    add_online_rounds,
    build_handovers,
    build_schedule,
    build_stages,
    copy_weights,
)
from veorl_torchrl.trainers.label_cache import BanLabelCache
from veorl_torchrl.trainers.pretrained import load_pretrained
from veorl_torchrl.trainers.stages import HandOver, Phase, Stage

__all__ = [
    "BAN_GATE",
    "ActionSpace",
    "Losses",
    "Models",
    "Run",
    "SlowCriticState",
    "WorldModelRun",
    "build_buffers",
    "build_handovers",
    "build_losses",
    "build_models",
    "build_optimizers",
    "build_run",
    "build_schedule",
    "build_stages",
    "build_world_model",
    "build_world_model_run",
    "check_env_actions",
    "check_inputs",
    "check_loss_options",
    "copy_weights",
    "data_notes",
    "entropy_default",
    "is_baseline",
    "load_ban",
    "omega_default",
    "sequence_buffer",
    "source_subset",
]


@dataclass
class Run:
    """The built pieces of a training run."""

    world_model: VeoRLWorldModel
    actor: LatentActor
    critic: LatentCritic
    slow_critic: SlowCriticState  # target params + updater (the updater steps after each policy update)
    stages: dict[str, Stage]
    schedule: list[Phase]
    handovers: list[HandOver]
    buffers: dict[str, Any]
    generators: dict[str, torch.Generator]
    optimizers: dict[str, torch.optim.Optimizer]
    action_space: ActionSpace
    caches: dict[str, DatasetCache] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    # other state a checkpoint holds: the actor loss's return scale S (algorithm.behavior.return_norm /
    # entropy_scale) and the BAN labels of the data ("ban_labels", algorithm.world_model.cached_labels), when kept
    stateful: dict[str, nn.Module] = field(default_factory=dict)
    # the online phase (cfg.online): the growing target data its episodes join, and where each round starts
    online_data: GrowingTargetData | None = None
    online_round_starts: list[int] = field(default_factory=list)

    @property
    def label_cache(self) -> BanLabelCache | None:
        """The BAN labels computed once when the world-model stage starts (``cached_labels``), or None."""
        return self.stateful.get("ban_labels")

    def modules(self) -> dict[str, Any]:
        parts = {"world_model": self.world_model, "actor": self.actor, "critic": self.critic, "slow": self.slow_critic}
        return {**parts, **self.stateful}

    def pretrained_modules(self) -> dict[str, Any]:
        """What ``init.from_run`` loads: every module but the BAN labels of the other run's data."""
        return {name: module for name, module in self.modules().items() if name != "ban_labels"}


def _uses_source(cfg: DictConfig) -> bool:
    return cfg.algorithm.world_model.use_source or cfg.algorithm.ban.mmd_weight > 0


def _path(cfg_value: str | None, field_name: str, what: str) -> Path:
    path = Path(cfg_value)
    if not path.is_dir():
        raise FileNotFoundError(
            f"{field_name}={cfg_value!r}: no such directory. {what} Pass {field_name}=<folder> on the command line."
        )
    return path


@contextmanager
def _data_errors(key: str, folder: Path, cache_dir: str | None, hint: str = "") -> Iterator[None]:
    """Re-raise what opening a dataset raises as one-line :class:`ConfigError` naming the config key: the folder's
    (``key``) for its files, ``data.cache_dir`` for a cache folder that cannot be written. ``hint`` is added to
    errors about too-short episodes (which config value set the length)."""
    try:
        yield
    except ConfigError:
        raise
    except CacheDirError as err:
        raise ConfigError(f"data.cache_dir={cache_dir!r}: {err}") from err
    except (NotADirectoryError, FileExistsError) as err:  # a file where a folder is expected
        path = Path(err.filename) if err.filename is not None else None
        in_cache = cache_dir is not None and path is not None and Path(cache_dir) in (path, *path.parents)
        where = f"data.cache_dir={cache_dir!r}" if in_cache else f"{key}={str(folder)!r}"
        fix = "point data.cache_dir to a folder" if in_cache else f"point {key} to a folder"
        files = [p for p in (path, *path.parents) if p.exists() and not p.is_dir()] if path is not None else []
        what = f"{files[0]} is a file where a folder is needed" if files else f"{err.strerror or err}: {path}"
        raise ConfigError(f"{where}: {what}; {fix}, or move the file.") from err
    except (PermissionError, ValueError) as err:
        extra = f" {hint}" if hint and "too short" in str(err) else ""
        raise ConfigError(f"{key}={str(folder)!r}: {err}{extra}") from err


def _episode_lengths(folder: Path) -> dict[str, int]:
    """Frames of each episode file of a dataset folder, from the npz headers alone (no array is decompressed).

    Files whose header cannot be read are left out here: the cache build reports them by name.
    """
    lengths = {}
    for path in list_episode_files(folder).complete:
        try:
            lengths[path.name] = episode_length(path)
        except EpisodeFileError:
            continue
    return lengths


def _check_lengths_fit(lengths: dict[str, int], needed: dict[str, int | None], key: str, folder: Path) -> None:
    """Refuse sequence lengths (``{"data.batch_length": 50, ...}``) that no episode of the folder is long enough
    for, before any cache or buffer is allocated (TorchRL's SliceSampler cannot draw them)."""
    if not lengths:
        return  # nothing readable: the cache build says why, file by file
    longest_name = max(lengths, key=lengths.__getitem__)
    longest = lengths[longest_name]
    over = {name: value for name, value in needed.items() if value is not None and value > longest}
    if not over:
        return
    what = "clip" if key == "data.source_dir" else "episode"
    shortest_need = min(over.values())
    settings = ", ".join(f"{name}={value}" for name, value in over.items())
    fixes = " and ".join(f"{name}<={longest}" for name in over)
    raise ConfigError(
        f"{settings} {'is' if len(over) == 1 else 'are'} longer than every {what} in {key}={str(folder)!r}: the "
        f"longest, {longest_name}, has {longest} frames (all {len(lengths)} readable {what} files are shorter than "
        f"{shortest_need} frames), so no such sequence can be sampled. Fix: set {fixes}, or point {key} to a set "
        f"with longer {what}s."
    )


def _target_lengths(cfg: DictConfig) -> dict[str, int | None]:
    """The target sequence lengths the run samples: ``data.batch_length`` and (but for the baseline) the stage-2
    ``data.window_length``; the target cache keeps the episodes at least as long as the longer one."""
    window = None if is_baseline(cfg) else cfg.data.window_length  # the baseline refines no shortcut windows
    return {"data.batch_length": cfg.data.batch_length, "data.window_length": window}


def _min_length_hint(needed: dict[str, int | None]) -> str:
    name, value = max(((k, v) for k, v in needed.items() if v is not None), key=lambda item: item[1])
    return f"(The length episodes need here is {name}={value}: lower it, or use longer episodes.)"


def check_inputs(cfg: DictConfig, *, progress: bool = True) -> dict[str, DatasetCache]:
    """Open (build if needed) the caches of the target dataset and the source clips, and check them against the
    config and the env; returns ``{"target": cache, "source": cache}`` (source absent when unused).

    Before any cache is built, the sequence lengths (``data.batch_length``, ``data.window_length``,
    ``data.source_length``) are checked against the episode lengths in the npz headers.

    Raises:
        FileNotFoundError: a missing folder.
        ConfigError: no usable episodes (the counts by reason), an empty folder, sequences longer than every
            episode, an unreadable file or an unwritable ``data.cache_dir``, another image size or action space;
            each names the config key, the value and the fix.
    """
    data = cfg.data
    target_dir = _path(
        data.target_dir,
        "data.target_dir",
        "Collect a target dataset first (veorl collect env=... out_dir=...) or point to yours.",
    )
    check_loss_options(cfg)
    needed = {"target": _target_lengths(cfg)}
    dirs = {"target": target_dir}
    if _uses_source(cfg):
        dirs["source"] = _path(
            data.source_dir,
            "data.source_dir",
            "Build a source clip set first (veorl make-source benchmark=... out_dir=...) or point to yours.",
        )
        needed["source"] = {"data.source_length": data.source_length}
    for name, folder in dirs.items():  # every length check before the first (long) cache build
        key = f"data.{name}_dir"
        with _data_errors(key, folder, data.cache_dir):
            _check_lengths_fit(_episode_lengths(folder), needed[name], key, folder)
    bound = data.get("reward_warn_bound", REWARD_WARN_BOUND)
    caches = {}
    for name, folder in dirs.items():
        lengths = needed[name]
        with _data_errors(f"data.{name}_dir", folder, data.cache_dir, _min_length_hint(lengths)):
            caches[name] = load_cache(
                folder,
                kind=name,
                min_length=max(v for v in lengths.values() if v is not None),
                cache_dir=data.cache_dir,
                progress=progress,
                reward_warn_bound=bound,
            )
    size = cfg.env.image_size
    for name, cache in caches.items():
        shape = cache.image_shape
        if shape[-1] != size or shape[-2] != size:
            raise ConfigError(
                f"data.{name}_dir={getattr(data, name + '_dir')!r} holds "
                f"{shape[-2]}x{shape[-1]} frames but env.image_size={size}; set env.image_size={shape[-1]} or use "
                f"data of {size}x{size} frames."
            )
    return caches


def data_notes(caches: dict[str, DatasetCache], *, max_names: int = 3) -> list[str]:
    """One line per cache that skipped files, for ``metrics.json`` (``run.notes``), e.g. ``"target data: 2 of 50
    episode files skipped (1 too short (<50 frames), 1 corrupt or unreadable), e.g. ep_000003.npz (7); ..."``.

    Caches that skipped nothing give no line.
    """
    notes = []
    for name, cache in caches.items():
        report = cache.report
        counts = describe_skips(report)
        if not counts:
            continue
        names = [entry for entries in report.skipped.values() for entry in entries]
        more = f", ... and {len(names) - max_names} more" if len(names) > max_names else ""
        shown = ", ".join(names[:max_names]) + more
        fix = report.fix_hint()
        notes.append(
            f"{name} data: {counts}, e.g. {shown}; every name is in the load warning and in "
            f"{cache.path / 'cache_info.json'}{'. Fix: ' + fix if fix else ''}."
        )
    return notes


def env_notes(env_name: str, caches: dict[str, DatasetCache]) -> list[str]:
    """A note (and a warning) when the target data was collected in another env than ``env.name``, the env the
    run evaluates in: on purpose for a finetuning on another task, a mistake otherwise (same action size, so
    nothing else catches it)."""
    cache = caches.get("target")
    collected = collected_env(cache.metadata) if cache is not None else None
    if collected is None or collected == env_name:
        return []
    note = (
        f"the target data (data.target_dir) was collected in {collected!r}, but the run "
        f"evaluates in env.name={env_name!r}: intended for a finetuning on another task; otherwise point "
        "data.target_dir to data of that env."
    )
    warnings.warn(note, stacklevel=2)
    return [note]


def check_env_actions(env, space: ActionSpace, env_name: str) -> None:
    """Refuse an env whose action size differs from the dataset's."""
    shape = env.action_spec.shape
    dim = int(shape[-1]) if len(shape) else 1
    if space.discrete and hasattr(env.action_spec, "n"):
        dim = int(env.action_spec.n)
    if dim != space.dim:
        raise ConfigError(
            f"env.name={env_name!r} has {dim}-d actions but the target dataset has {space.dim}-d actions; "
            "evaluate in the env the dataset was collected in."
        )


def build_run(cfg: DictConfig, caches: dict[str, DatasetCache], *, load_init: bool = True) -> Run:
    """Make the models, losses, stages, schedule, buffers and optimizers of a run (torch seeded by the caller).

    Each part comes from its builder and its config node, in this order (the order the weights and the buffers'
    generators are drawn in): :func:`build_models` (``cfg.model``), :func:`build_buffers` (``cfg.data``),
    :func:`build_losses` (``cfg.algorithm``), :func:`build_stages`, ``init.ban_from``, :func:`build_schedule`
    (``cfg.schedule``), :func:`build_handovers` and :func:`build_optimizers` (``cfg.optim``).

    ``load_init=False`` skips loading ``init.ban_from`` (a resumed run restores those weights from its own
    checkpoint, so the source run may have moved).
    """
    space = ActionSpace.from_cache(caches["target"])
    device = torch.device(cfg.device)
    baseline = is_baseline(cfg)
    models = build_models(cfg.model, cfg.algorithm.behavior, space, image_size=cfg.env.image_size, device=device)
    growing = growing_target(cfg, caches["target"])
    buffers, generators = build_buffers(cfg.data, caches, cfg.seed, baseline=baseline, growing=growing)
    losses = build_losses(
        cfg.algorithm,
        models,
        space,
        omega=omega_default(cfg),
        batch_length=cfg.data.batch_length,
        window_length=cfg.data.window_length,
        device=device,
    )
    stages = build_stages(cfg.algorithm, cfg.data, models, losses)
    notes = data_notes(caches) + env_notes(cfg.env.name, caches)
    if cfg.init.ban_from is not None and load_init:
        notes.append(load_ban(models.world_model, cfg.init.ban_from))
    schedule, round_starts = add_online_rounds(build_schedule(cfg.schedule, cfg.init, baseline=baseline), cfg.online)
    handovers, label_cache = build_handovers(cfg, models.world_model, caches, schedule)
    stateful: dict[str, nn.Module] = {}
    if losses.actor.return_scale is not None:
        stateful["return_scale"] = losses.actor.return_scale
    if label_cache is not None:
        stateful["ban_labels"] = label_cache
    run = Run(
        world_model=models.world_model,
        actor=models.actor,
        critic=models.critic,
        slow_critic=losses.slow_critic,
        stages=stages,
        schedule=schedule,
        handovers=handovers,
        buffers=buffers,
        generators=generators,
        optimizers=build_optimizers(cfg.optim, models),
        action_space=space,
        caches=caches,
        notes=notes,
        stateful=stateful,
        online_data=growing,
        online_round_starts=round_starts,
    )
    if cfg.init.get("from_run") is not None and load_init:
        run.notes.append(load_pretrained(run.pretrained_modules(), cfg.init.from_run))
    return run
