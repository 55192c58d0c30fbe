"""Videos and the resolved config through the TorchRL logger (``log_video``, ``log_hparams``), as well as the
run folder: the helpers on a ``CSVLogger`` in ``tmp_path``, then a real debug run."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
import torch
from torchrl.record.loggers import CSVLogger

from veorl_torchrl.trainers.report import flat_config, log_config
from veorl_torchrl.trainers.video import log_video, logger_video


def _frames(steps=5, height=6, width=8) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, size=(steps, height, width, 3), dtype=np.uint8)


@pytest.mark.parametrize("layout", ["channels_last", "channels_first"])
def test_log_video_writes_a_batched_uint8_tchw_video(tmp_path, layout):
    frames = _frames()
    given = frames if layout == "channels_last" else frames.transpose(0, 3, 1, 2)
    logger = CSVLogger("exp", log_dir=str(tmp_path))
    log_video(logger, "eval/video", given, step=7)
    saved = torch.load(tmp_path / "exp" / "videos" / "eval" / "video_7.pt", weights_only=True)
    assert saved.dtype == torch.uint8 and saved.shape == (1, 5, 3, 6, 8)
    assert torch.equal(saved[0].permute(0, 2, 3, 1), torch.from_numpy(frames))


def test_log_video_without_a_logger_does_nothing_and_bad_frames_name_the_tag(tmp_path):
    log_video(None, "eval/video", _frames(), step=0)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match=r"imagined/video has dtype float32; expected uint8"):
        logger_video(np.zeros((2, 4, 4, 3), dtype=np.float32), name="imagined/video")


def test_log_config_writes_the_flat_resolved_config(tmp_path):
    config = {"seed": 3, "optim": {"lr": 1e-3, "grad_clip": 100.0}, "data": {"window_length": None, "dims": [1, 2]}}
    assert flat_config(config) == {
        "seed": 3,
        "optim.lr": 1e-3,
        "optim.grad_clip": 100.0,
        "data.window_length": "None",
        "data.dims": "[1, 2]",
    }
    logger = CSVLogger("exp", log_dir=str(tmp_path))
    log_config(logger, config)
    log_config(None, config)  # no logger: nothing
    text = (tmp_path / "exp" / "texts" / "hparams0.txt").read_text()
    assert text.splitlines() == [
        "data.dims: [1, 2]",
        "data.window_length: None",
        "optim.grad_clip: 100.0",
        "optim.lr: 0.001",
        "seed: 3",
    ]


def test_a_training_run_logs_its_config_and_videos(train_debug, tmp_path):
    pytest.importorskip("av")
    run_dir = tmp_path / "run"
    assert train_debug(run_dir) == 0
    logs = run_dir / "logs" / "veorl"
    hparams = (logs / "texts" / "hparams0.txt").read_text().splitlines()
    assert "seed: 0" in hparams and any(line.startswith("eval.record: ") for line in hparams)
    # one logged video per evaluation file (at the trainer's update), and the imagined rollout at the end
    evaluations = sorted(p.name for p in (run_dir / "videos").glob("eval_*.mp4"))
    logged = sorted((logs / "videos" / "eval").glob("video_*"))
    imagined = sorted((logs / "videos" / "imagined").glob("video_*"))
    assert len(logged) == len(evaluations) >= 1 and len(imagined) == 1
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert {int(re.findall(r"\d+", p.name)[0]) for p in logged} == {e["update"] for e in metrics["evaluations"]}
    assert imagined[0].stem == f"video_{metrics['updates']}"
    for path in [*logged, *imagined]:
        assert path.stat().st_size > 0
        if path.suffix == ".pt":  # without torchcodec the CSV logger saves the tensor itself
            video = torch.load(path, weights_only=True)
            assert video.dtype == torch.uint8 and video.ndim == 5 and video.shape[0] == 1 and video.shape[2] == 3
