"""Build an action-free source clip set (hydra config: configs/make_source.yaml).

python examples/make_source_set.py benchmark=metaworld clips=500 workers=2
python examples/make_source_set.py import.kind=video_folder import.root=/path/to/mp4s out_dir=data/source/mine
"""

from __future__ import annotations

import hydra
from omegaconf import DictConfig, OmegaConf

from veorl_torchrl.data.source_set import SourceSetConfig, build_source_set, import_videos


@hydra.main(config_path="../configs", config_name="make_source", version_base=None)
def main(cfg: DictConfig) -> dict:
    options = OmegaConf.to_container(cfg, resolve=True)
    progress = options.pop("progress", True)
    imported = options.pop("import")
    if imported["kind"] is not None:
        loader_options = {"image_size": options["image_size"], **imported["options"]}
        metadata, report = import_videos(
            imported["kind"], imported["root"], options["out_dir"], progress=progress, **loader_options
        )
        print(report.summary())
    else:
        metadata = build_source_set(SourceSetConfig(**options), progress=progress)
    stats = metadata["statistics"]
    print(f"{stats['clips']} clips, {stats['frames']} frames in {options['out_dir']}")
    return metadata


if __name__ == "__main__":
    main()
