"""Shared fixtures of the trainer tests: real tiny Meta-World data (3 episodes of 30 steps, 3 source clips)."""

from __future__ import annotations

from pathlib import Path

import hydra
import pytest

from veorl_torchrl.collection.collect import CollectConfig, collect_dataset
from veorl_torchrl.collection.source_set import SourceSetConfig, build_source_set
from veorl_torchrl.config import register_configs, to_train_config

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


@pytest.fixture
def compose():
    """``compose(*overrides)`` -> the validated TrainConfig of ``train.yaml`` with those hydra overrides."""
    register_configs()
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        yield lambda *overrides: to_train_config(hydra.compose("train", overrides=list(overrides)))


@pytest.fixture(scope="session")
def synthetic(tmp_path_factory) -> dict[str, Path]:
    """A tiny synthetic target set (random policy, 6 episodes) and source set (6 clips), 32 px."""
    root = tmp_path_factory.mktemp("synthetic")
    collect_dataset(
        CollectConfig(env="synthetic/reach", recipe="random", episodes=6, out_dir=str(root / "t"), image_size=32),
        progress=False,
    )
    build_source_set(
        SourceSetConfig(benchmark="synthetic", clips=6, out_dir=str(root / "s"), image_size=32), progress=False
    )
    return {"target": root / "t", "source": root / "s", "root": root}


@pytest.fixture(scope="session")
def data(tmp_path_factory) -> dict[str, Path]:
    pytest.importorskip("metaworld")
    root = tmp_path_factory.mktemp("pipeline")
    target, source = root / "target", root / "source"
    collect_dataset(
        CollectConfig(
            env="metaworld/button-press", recipe="medium", episodes=3, out_dir=str(target), image_size=32, max_steps=30
        ),
        progress=False,
    )
    build_source_set(
        SourceSetConfig(
            benchmark="metaworld",
            clips=3,
            out_dir=str(source),
            clip_length=20,
            min_length=10,
            image_size=32,
            scenes=["metaworld/reach/corner2", "metaworld/push/corner3"],
        ),
        progress=False,
    )
    return {"target": target, "source": source, "root": root}


@pytest.fixture
def train_debug(data):
    """``train_debug(run_dir, *overrides)``: ``veorl train preset=debug`` on the `data` fixture's sets; exit code."""
    from veorl_torchrl.cli import main

    def run(run_dir: Path, *extra: str) -> int:
        args = [f"data.target_dir={data['target']}", f"data.source_dir={data['source']}", f"run_dir={run_dir}"]
        return main(["train", "preset=debug", *args, *extra])

    return run
