"""Train VeoRL's three stages, evaluate and write a report (hydra config: configs/train.yaml); as ``veorl train``.

python examples/train.py preset=cpu_small env=metaworld_drawer_open data.target_dir=data/metaworld/drawer-open/medium
python examples/train.py preset=debug data.target_dir=... data.source_dir=... run_dir=runs/debug
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from veorl_torchrl.commands import train_run
from veorl_torchrl.config import register_configs

register_configs()


@hydra.main(config_path="../configs", config_name="train", version_base=None)
def main(cfg: DictConfig) -> dict:
    return train_run(cfg)


if __name__ == "__main__":
    main()
