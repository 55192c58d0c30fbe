"""Start a run from every trained module of another run (``init.from_run``): the pretrained agent an online
finetuning (or any further training) begins with.

The world model, actor, critic, slow critic and the actor loss's return scale are loaded from the other run's
checkpoint (weights only); the optimizers, the position in the schedule and the history start fresh. Every tensor
must match in name and shape; a mismatch is refused naming the module, the entry, both shapes and the config keys
that decide them.
"""

from __future__ import annotations

from pathlib import Path

from torch import nn

from veorl_torchrl.config import ConfigError
from veorl_torchrl.trainers.checkpoint import load_checkpoint

__all__ = ["load_pretrained", "pretrained_checkpoint"]

_SIZES_HINT = {
    "world_model": "model.* (cnn_depth, deter_dim, stoch_dim, num_codes, code_dim, units, ...) and env.image_size",
    "actor": "model.units / actor_layers, algorithm.behavior.actor_dist and the env's action size",
    "critic": "model.units / critic_layers",
    "slow": "model.units / critic_layers",
}


def pretrained_checkpoint(source: str) -> Path:
    """The checkpoint file of ``init.from_run`` (a run folder or a ``.pt`` file)."""
    path = Path(source)
    path = path / "checkpoint.pt" if path.is_dir() else path
    if not path.is_file():
        raise FileNotFoundError(
            f"init.from_run={source!r}: no checkpoint there (expected a run folder holding checkpoint.pt, or a .pt "
            "file); train the pretrained run first, or fix the path."
        )
    return path


def load_pretrained(modules: dict[str, nn.Module], source: str) -> str:
    """Load ``modules`` (``{name: module}``, as ``Run.modules()``) from the run at ``source``; the line for the
    run's notes. Modules the checkpoint lacks are refused, unless they hold no state."""
    path = pretrained_checkpoint(source)
    saved = load_checkpoint(path)["modules"]
    loaded = 0
    for name, module in modules.items():
        own = module.state_dict()
        if not own:
            continue
        if name not in saved:
            raise ConfigError(
                f"init.from_run={source!r}: {path} holds no {name!r} module (it has {sorted(saved)}); pretrain with "
                "the same algorithm.* settings (e.g. algorithm.behavior.return_norm) or start without init.from_run."
            )
        state = saved[name]
        for key, value in own.items():
            theirs = state.get(key)
            if theirs is None or tuple(theirs.shape) != tuple(value.shape):
                found = "no such entry" if theirs is None else f"shape {tuple(theirs.shape)}"
                raise ConfigError(
                    f"init.from_run={source!r}: {name}.{key} has {found} there and shape {tuple(value.shape)} here; "
                    f"build this run with the pretrained run's sizes ({_SIZES_HINT.get(name, 'model.*')})."
                )
        extra = sorted(set(state) - set(own))
        if extra:
            raise ConfigError(
                f"init.from_run={source!r}: {name} there has entries this model lacks ({', '.join(extra[:5])}"
                f"{', ...' if len(extra) > 5 else ''}); build this run with the pretrained run's model.* settings."
            )
        module.load_state_dict(state)
        loaded += len(own)
    return f"loaded {loaded} tensors of {', '.join(n for n, m in modules.items() if m.state_dict())} from {path}"
