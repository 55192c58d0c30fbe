"""Real data end to end: a collected Meta-World dataset and a simulated source set feed the stage-2 loss."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("metaworld")

from veorl_torchrl.collection.collect import CollectConfig, collect_dataset  # noqa: E402
from veorl_torchrl.collection.source_set import SourceSetConfig, build_source_set  # noqa: E402
from veorl_torchrl.data import keys  # noqa: E402
from veorl_torchrl.data.dataset_dir import read_metadata  # noqa: E402
from veorl_torchrl.data.episodes import read_episode  # noqa: E402
from veorl_torchrl.data.replay import VeoRLBatchSampler  # noqa: E402
from veorl_torchrl.objectives import TwoStreamWorldModelLoss  # noqa: E402
from veorl_torchrl.testing.tiny_models import tiny_world_model  # noqa: E402

SIZE = 32


@pytest.fixture(scope="module")
def data_dirs(tmp_path_factory):
    root = tmp_path_factory.mktemp("pipeline")
    collect_dataset(
        CollectConfig(
            env="metaworld/button-press",
            recipe="medium",
            episodes=2,
            out_dir=str(root / "target"),
            max_steps=30,
            image_size=SIZE,
        ),
        progress=False,
    )
    build_source_set(
        SourceSetConfig(
            benchmark="metaworld", clips=3, out_dir=str(root / "source"), clip_length=15, min_length=10, image_size=SIZE
        ),
        progress=False,
    )
    return root


def test_source_set_is_action_free_and_out_of_domain(data_dirs):
    metadata = read_metadata(data_dirs / "source")
    assert metadata["kind"] == "source" and metadata["statistics"]["clips"] == 3
    scenes = {clip["scene"] for clip in metadata["clips"]}
    assert len(scenes) == 3 and not any("button-press" in scene for scene in scenes)
    for clip in metadata["clips"]:
        episode = read_episode(data_dirs / "source" / "episodes" / clip["file"], source=True)
        assert set(episode) == {"image", "is_first"} and episode["image"].shape == (16, SIZE, SIZE, 3)


def test_sampled_batches_train_the_two_stream_world_model(data_dirs):
    sampler = VeoRLBatchSampler.from_directories(
        data_dirs / "target",
        data_dirs / "source",
        num_slices=2,
        slice_len=8,
        source_slice_len=6,
        window_len=20,
        seed=0,
        progress=False,
    )
    batch = sampler.sample()
    assert batch[keys.TARGET, keys.PIXELS].shape == (2, 8, 3, SIZE, SIZE)
    assert batch[keys.TARGET, keys.ACTION].shape == (2, 8, 4)
    wm = tiny_world_model(4)
    loss = TwoStreamWorldModelLoss(wm)
    out = loss(batch)
    total = sum(v for k, v in out.items() if k.startswith("loss_"))
    assert torch.isfinite(total)
    total.backward()
    assert wm.encoder.parameters().__next__().grad is not None
