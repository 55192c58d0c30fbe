"""Build an action-free source clip set (configs/commands/make_source.yaml); the same as ``veorl make-source``.

python examples/make_source_set.py benchmark=metaworld clips=500 workers=2
python examples/make_source_set.py import.kind=video_folder import.root=/path/to/mp4s out_dir=data/source/mine
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig

from veorl_torchrl.commands import make_source


@hydra.main(config_path="../configs/commands", config_name="make_source", version_base=None)
def main(cfg: DictConfig) -> dict:
    return make_source(cfg)


if __name__ == "__main__":
    main()
