"""Collect an offline target dataset (hydra config: configs/collect.yaml).

python examples/collect_dataset.py env=metaworld/button-press recipe=medium episodes=200 workers=2
python examples/collect_dataset.py env=highway recipe=medium episodes=50 env_kwargs.action_repeat=1
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf

from veorl_torchrl.data.collect import CollectConfig, collect_dataset


@hydra.main(config_path="../configs", config_name="collect", version_base=None)
def main(cfg: DictConfig) -> dict:
    options = OmegaConf.to_container(cfg, resolve=True)
    progress = options.pop("progress", True)
    metadata = collect_dataset(CollectConfig(**options), progress=progress)
    stats = metadata["statistics"]
    success = "n/a" if stats["success_rate"] is None else f"{stats['success_rate']:.2f}"
    print(
        f"{stats['episodes']} episodes, {stats['steps']} steps in {options['out_dir']}: success rate {success}, "
        f"return {stats['return_mean']:.1f} +- {stats['return_std']:.1f}"
    )
    return metadata


if __name__ == "__main__":
    main()
