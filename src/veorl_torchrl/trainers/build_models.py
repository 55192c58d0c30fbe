"""The networks of a run, from ``cfg.model`` and the target data's action space.

:func:`build_models` makes the world model, the actor and the critic of a training run (in that order: the same
seed gives the same weights); :func:`build_world_model_run` makes the world model alone, with the action space and
the caches, for what reads a trained run's world model (``veorl analyze``); :func:`load_ban` loads the BAN of
another run's checkpoint (``init.ban_from``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import torch
from omegaconf import DictConfig
from torch import nn

from veorl_torchrl.config import ConfigError
from veorl_torchrl.data.cache import DatasetCache
from veorl_torchrl.modules import LatentActor, LatentCritic, make_world_model
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.trainers.checkpoint import load_checkpoint

__all__ = [
    "ActionSpace",
    "Models",
    "WorldModelRun",
    "actor_distribution",
    "build_models",
    "build_world_model",
    "build_world_model_run",
    "load_ban",
]

_MODEL_ONLY = (
    "actor_layers",
    "critic_layers",
    "compile",
    "compile_mode",
)  # cfg.model keys that are not make_world_model arguments


@dataclass
class ActionSpace:
    """The target data's action space: ``dim`` entries, one-hot (discrete) or a box ``[low, high]``."""

    dim: int
    discrete: bool
    low: list[float]
    high: list[float]

    @classmethod
    def from_cache(cls, cache: DatasetCache) -> ActionSpace:
        dim = cache.action_dim
        space = (cache.metadata or {}).get("action_space") or {}
        if space.get("type") == "Discrete":
            return cls(dim, True, [0.0] * dim, [1.0] * dim)
        low, high = space.get("low", -1.0), space.get("high", 1.0)
        low = [float(low)] * dim if not isinstance(low, list) else [float(v) for v in low]
        high = [float(high)] * dim if not isinstance(high, list) else [float(v) for v in high]
        return cls(dim, False, low, high)


@dataclass
class Models:
    """The three networks of a run, on its device."""

    world_model: VeoRLWorldModel
    actor: LatentActor
    critic: LatentCritic


@dataclass
class WorldModelRun:
    """The world model of a run (fresh weights: load a checkpoint's into it), its action space and its data
    caches; what :func:`build_world_model_run` builds, with no actor, critic, loss, buffer or optimizer."""

    world_model: VeoRLWorldModel
    action_space: ActionSpace
    caches: dict[str, DatasetCache] = field(default_factory=dict)


def actor_distribution(behavior: DictConfig, space: ActionSpace) -> str:
    """The actor's distribution: ``algorithm.behavior.actor_dist``, or one-hot for discrete actions and a truncated
    normal for a box when it is null; a distribution that does not fit the actions is refused."""
    dist = behavior.actor_dist or ("onehot" if space.discrete else "truncated_normal")
    if not space.discrete and dist == "onehot":
        raise ConfigError(
            "algorithm.behavior.actor_dist='onehot' but the dataset's actions are continuous; use truncated_normal "
            "(or null for the default)."
        )
    if space.discrete and dist != "onehot":
        raise ConfigError(
            f"algorithm.behavior.actor_dist={dist!r} but the dataset's actions are discrete (one-hot); use onehot."
        )
    return dist


def build_world_model(model: DictConfig, space: ActionSpace, *, image_size: int) -> VeoRLWorldModel:
    """The world model of ``cfg.model`` (all its keys but the actor's and critic's sizes) for ``space``'s actions
    and ``image_size`` frames, on the CPU (weights drawn from torch's global generator).

    ``model.decoder_kernels`` (null: the decoder's default kernels for ``image_size``) are the image decoder's
    transposed-conv kernels."""
    kwargs = {k: v for k, v in model.items() if k not in (*_MODEL_ONLY, "decoder_kernels")}
    kernels = model.get("decoder_kernels")
    kernels = None if kernels is None else [int(k) for k in kernels]
    return make_world_model(action_dim=space.dim, image_size=image_size, decoder_kernels=kernels, **kwargs)


def build_models(
    model: DictConfig, behavior: DictConfig, space: ActionSpace, *, image_size: int, device: torch.device | str
) -> Models:
    """The world model, the actor and the critic (drawn in that order), moved to ``device``.

    Args:
        model: ``cfg.model`` (the world model's sizes, ``units``, ``actor_layers``, ``critic_layers``).
        behavior: ``cfg.algorithm.behavior`` (``actor_dist``, ``use_latent``: whether the actor and critic read
            the latent behaviour).
        space: the target data's actions (:meth:`ActionSpace.from_cache`).
        image_size: ``cfg.env.image_size``.
    """
    dist = actor_distribution(behavior, space)
    world_model = build_world_model(model, space, image_size=image_size)
    feature_dim, code_dim = world_model.trunk.feature_dim, world_model.ban.code_dim
    bounds = {} if space.discrete else {"low": torch.tensor(space.low), "high": torch.tensor(space.high)}
    actor = LatentActor(
        feature_dim,
        code_dim,
        space.dim,
        distribution=dist,
        layers=model.actor_layers,
        units=model.units,
        use_latent=behavior.use_latent,
        **bounds,
    )
    critic = LatentCritic(
        feature_dim, code_dim, layers=model.critic_layers, units=model.units, use_latent=behavior.use_latent
    )
    device = torch.device(device)
    world_model.to(device)
    actor.to(device)
    critic.to(device)
    if model.get("compile", False):
        compile_hot_paths(world_model, actor, critic, mode=model.get("compile_mode", "default"))
    return Models(world_model, actor, critic)


def compile_hot_paths(
    world_model: nn.Module, actor: nn.Module | None = None, critic: nn.Module | None = None, *, mode: str = "default"
) -> list[str]:
    """``model.compile=true``: ``nn.Module.compile()`` (in place, so checkpoints keep their keys) of every RSSM's
    recurrent cell and of the actor's and critic's MLPs (those given: the world-model benchmark has neither), in
    torch.compile's ``mode`` (``model.compile_mode``; ``reduce-overhead`` records CUDA graphs on a GPU); returns the
    compiled modules' names."""
    options = {} if mode == "default" else {"mode": mode}
    from veorl_torchrl.modules.rssm import RSSM

    names = []
    for name, module in world_model.named_modules():
        if isinstance(module, RSSM):
            module.cell.compile(**options)
            names.append(f"world_model.{name}.cell")
    for prefix, head in (("actor", actor), ("critic", critic)):
        if head is None:
            continue
        head.net.compile(**options)
        names.append(f"{prefix}.net")
    return names


def build_world_model_run(cfg: DictConfig, caches: dict[str, DatasetCache]) -> WorldModelRun:
    """The world model of a run's config on ``cfg.device``, with the action space of ``caches["target"]`` and the
    caches (from :func:`~veorl_torchrl.trainers.build.check_inputs`); nothing else of the run is built and
    ``init.ban_from`` is not loaded (load the run's checkpoint into the world model)."""
    space = ActionSpace.from_cache(caches["target"])
    world_model = build_world_model(cfg.model, space, image_size=cfg.env.image_size).to(torch.device(cfg.device))
    return WorldModelRun(world_model, space, caches)


def load_ban(world_model: VeoRLWorldModel, source: str) -> str:
    """Load the BAN (its network and codebook, and the encoder it reads) of another run's checkpoint.

    With the paper's shared encoder the BAN's input embeddings come from the trunk encoder, so that encoder is
    loaded too (as the starting point of the trunk's encoder); with a separate BAN encoder only that one is.
    """
    path = Path(source)
    path = path / "checkpoint.pt" if path.is_dir() else path
    if not path.is_file():
        raise FileNotFoundError(f"init.ban_from={source!r}: no checkpoint there (expected a run folder or a .pt file).")
    state = load_checkpoint(path)["modules"]["world_model"]
    shared = world_model.ban_encoder is world_model.encoder
    prefixes = ("ban.", "encoder.") if shared else ("ban.", "ban_encoder.")
    subset = {k: v for k, v in state.items() if k.startswith(prefixes)}
    own = world_model.state_dict()
    for key, value in subset.items():
        if key not in own or own[key].shape != value.shape:
            raise ConfigError(
                f"init.ban_from={source!r}: its {key} has shape {tuple(value.shape)}, this model's "
                f"{tuple(own[key].shape) if key in own else 'has no such entry'}; build the model with the same "
                "model.* sizes (num_codes, ban_projection, code_dim, cnn_depth, image size)."
            )
    world_model.load_state_dict({**own, **subset})
    return f"loaded {len(subset)} BAN{' and encoder' if shared else ''} tensors from {path}"
