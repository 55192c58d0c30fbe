"""The paper's offline-to-online experiment: per benchmark, the offline pretraining task(s) and the unseen, harder
task finetuned online (paper, "offline-to-online finetuning on novel tasks", Figure ``fig:offline_to_online``).

=========  =====================================  ===========================  ======================================
benchmark  pretrain (offline data)                finetune (online)            paper
=========  =====================================  ===========================  ======================================
metaworld  the six offline tasks (button-press,   ``metaworld/soccer``         Meta-World: the six tasks -> Soccer
           drawer-open, handle-pull, handle-
           press, plate-slide, coffee-push)
highway    ``highway`` (day look)                 ``highway`` ``look=night``   CARLA: Day-mode data -> Night mode
crafter    ``crafter/harvest_sand``               ``crafter/cobblestone``      MineDojo: harvest sand -> harvest
                                                                               cobblestone with a wooden pickaxe
=========  =====================================  ===========================  ======================================

The table only names envs and config yamls (``configs/env/<yaml>.yaml``, used as ``env=<yaml>``); it imports no
simulator. The synthetic benchmark has no pair.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from veorl_torchrl.config import ConfigError

__all__ = ["FINETUNE_PAIRS", "FinetunePair", "finetune_pair"]


@dataclass(frozen=True)
class FinetunePair:
    """One benchmark's offline-to-online pair.

    Attributes:
        benchmark: ``metaworld``, ``highway`` or ``crafter``.
        pretrain_envs: Env names of the offline pretraining task(s) (``make_torchrl_env`` names).
        pretrain_yamls: Their env yamls (``configs/env/<name>.yaml``), in the same order.
        finetune_env: Env name of the online finetuning task.
        finetune_env_kwargs: Env keyword arguments of the finetuning task (``env.kwargs`` of its yaml).
        finetune_yaml: Its env yaml.
        paper: The paper's pretraining and finetuning tasks this stands in for.
        note: Why this pair (from the paper).
    """

    benchmark: str
    pretrain_envs: tuple[str, ...]
    pretrain_yamls: tuple[str, ...]
    finetune_env: str
    finetune_env_kwargs: Mapping[str, Any]
    finetune_yaml: str
    paper: str
    note: str

    @property
    def yamls(self) -> tuple[str, ...]:
        """Every env yaml of the pair: the pretraining ones, then the finetuning one."""
        return (*self.pretrain_yamls, self.finetune_yaml)


_METAWORLD_TASKS = ("button-press", "drawer-open", "handle-pull", "handle-press", "plate-slide", "coffee-push")
# (veorl_torchrl.envs.metaworld.PAPER_TASKS, spelled out here so that the table imports no simulator)

FINETUNE_PAIRS: dict[str, FinetunePair] = {
    "metaworld": FinetunePair(
        benchmark="metaworld",
        pretrain_envs=tuple(f"metaworld/{task}" for task in _METAWORLD_TASKS),
        pretrain_yamls=tuple(f"metaworld_{task.replace('-', '_')}" for task in _METAWORLD_TASKS),
        finetune_env="metaworld/soccer",
        finetune_env_kwargs=MappingProxyType({}),
        finetune_yaml="metaworld_soccer",
        paper="Meta-World: the six offline tasks -> Soccer",
        note="Soccer is unseen in the offline data and harder: two stages, first fetch the ball, then push it to the "
        "goal.",
    ),
    "highway": FinetunePair(
        benchmark="highway",
        pretrain_envs=("highway",),
        pretrain_yamls=("highway",),
        finetune_env="highway",
        finetune_env_kwargs=MappingProxyType({"look": "night"}),
        finetune_yaml="highway_night",
        paper="CARLA: Day-mode dataset -> Night-mode driving",
        note="Pretrained on day-mode data, finetuned in night-mode driving: the same road and dynamics, seen in dark, "
        "tinted, noisy frames (highway-env stands in for CARLA).",
    ),
    "crafter": FinetunePair(
        benchmark="crafter",
        pretrain_envs=("crafter/harvest_sand",),
        pretrain_yamls=("crafter_harvest_sand",),
        finetune_env="crafter/cobblestone",
        finetune_env_kwargs=MappingProxyType({}),
        finetune_yaml="crafter_cobblestone",
        paper="MineDojo: Harvest sand -> Harvest cobblestone with a wooden pickaxe",
        note="Pretrained on a fixed harvest-sand dataset (collect_sapling: by hand, no tool), finetuned on cobblestone "
        "(collect_stone), which needs a tool: wood -> table -> wooden pickaxe -> stone (Crafter stands in for "
        "MineDojo).",
    ),
}
"""The offline-to-online pair of each benchmark, keyed by benchmark (see the module docstring)."""


def finetune_pair(benchmark: str) -> FinetunePair:
    """The offline-to-online pair of ``benchmark`` (``metaworld``, ``highway`` or ``crafter``).

    Raises:
        ConfigError: An unknown benchmark (or one without a pair, such as ``synthetic``), listing the known ones.
    """
    if benchmark not in FINETUNE_PAIRS:
        raise ConfigError(
            f"benchmark={benchmark!r}: no offline-to-online finetuning pair; expected one of {sorted(FINETUNE_PAIRS)}."
        )
    return FINETUNE_PAIRS[benchmark]
