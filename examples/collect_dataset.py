"""Collect an offline target dataset (hydra config: configs/commands/collect.yaml); the same as ``veorl collect``.

python examples/collect_dataset.py env=metaworld/button-press recipe=medium episodes=200 workers=2
python examples/collect_dataset.py env=highway recipe=medium episodes=50 env_kwargs.action_repeat=1
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from veorl_torchrl.commands import collect


@hydra.main(config_path="../configs/commands", config_name="collect", version_base=None)
def main(cfg: DictConfig) -> dict:
    return collect(cfg)


if __name__ == "__main__":
    main()
