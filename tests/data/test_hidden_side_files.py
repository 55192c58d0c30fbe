"""Hidden side files of simulated source sets: written next to each clip, aligned with its frames, never read.

Tiny real source sets built by ``build_source_set`` (the path ``veorl make_source`` takes): the synthetic world and
one Meta-World scene. Alignment is checked by replaying the hidden actions in a fresh env of the clip's scene and
seed (the frames must come out identical) and, for the synthetic world, by the object's pixels. That training and
the loaders never open a side file, the source set's or the target set's (``veorl collect`` writes those:
``test_target_side_files.py``), is checked with an audit hook on every ``open`` event of the process.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from veorl_torchrl.collection.source_set import SourceSetConfig, build_source_set, import_videos  # noqa: E402
from veorl_torchrl.data.cache import load_cache  # noqa: E402
from veorl_torchrl.data.dataset_dir import episode_path, read_metadata  # noqa: E402
from veorl_torchrl.data.episodes import read_episode  # noqa: E402
from veorl_torchrl.data.hidden_side_files import (  # noqa: E402
    HIDDEN_DIR,
    hidden_path,
    is_hidden_side_file,
    read_hidden,
    write_hidden,
)
from veorl_torchrl.data.video import open_video_source  # noqa: E402
from veorl_torchrl.envs.registry import source_scenes  # noqa: E402
from veorl_torchrl.testing.synthetic import SOURCE_STYLE  # noqa: E402

SYNTHETIC_CLIPS = 4


@pytest.fixture(scope="module")
def synthetic_set(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("hidden") / "synthetic"
    build_source_set(
        SourceSetConfig(
            benchmark="synthetic", clips=SYNTHETIC_CLIPS, out_dir=str(out), clip_length=30, min_length=10, image_size=32
        ),
        progress=False,
    )
    return out


def _replay(scene_name: str, benchmark: str, env_seed: int, actions: np.ndarray, image_size: int) -> np.ndarray:
    """Frames ``(T+1, H, W, 3)`` of a fresh env of the scene, reset with ``env_seed``, stepped with ``actions[1:]``."""
    scene = next(s for s in source_scenes(benchmark, image_size=image_size) if s.name == scene_name)
    env = scene.make_env(env_seed)
    try:
        obs, _ = env.reset(seed=env_seed)
        frames = [obs["pixels"]]
        for action in actions[1:]:
            obs, *_ = env.step(action)
            frames.append(obs["pixels"])
    finally:
        env.close()
    return np.stack(frames).transpose(0, 2, 3, 1)


def _clip_stats(root: Path) -> list[dict]:
    return read_metadata(root)["clips"]


def test_synthetic_side_files_exist_with_aligned_actions_and_positions(synthetic_set):
    metadata = read_metadata(synthetic_set)
    assert metadata["hidden"]["files"] == "hidden/ep_{index:06d}.hidden.npz"
    clips = _clip_stats(synthetic_set)
    assert len(clips) == SYNTHETIC_CLIPS
    assert sorted(p.name for p in (synthetic_set / HIDDEN_DIR).iterdir()) == [
        f"ep_{c['index']:06d}.hidden.npz" for c in clips
    ]
    for clip in clips:
        frames = read_episode(episode_path(synthetic_set, clip["index"]), source=True)
        assert set(frames) == {"image", "is_first"}  # the clip itself stays action-free
        hidden = read_hidden(hidden_path(synthetic_set, clip["index"]))
        rows = frames["image"].shape[0]
        assert clip["hidden"] == f"hidden/ep_{clip['index']:06d}.hidden.npz"
        assert hidden["scene"] == clip["scene"] and hidden["position_name"] == "object centre (x, y) in pixels"
        assert hidden["action"].shape == (rows, 2) and hidden["action"].dtype == np.float32
        assert hidden["position"].shape == (rows, 2) and hidden["reward"].shape == (rows,)
        assert np.all(hidden["action"][0] == 0) and np.abs(hidden["action"]).max() <= 1.0
        assert hidden["reward"][0] == 0 and np.all(hidden["reward"][1:] < 0)
        # Row t is frame t: the disc's pixels are centred on position[t] in every frame.
        image = frames["image"].astype(np.float64)
        yellow = np.linalg.norm(image - np.asarray(SOURCE_STYLE.object_color), axis=-1) < 30
        ys, xs = np.mgrid[0:32, 0:32] + 0.5
        centres = (
            np.stack([(xs * m).sum() / m.sum() for m in yellow]),
            np.stack([(ys * m).sum() / m.sum() for m in yellow]),
        )
        np.testing.assert_allclose(np.stack(centres, -1), hidden["position"], atol=0.6)
        # Replaying the hidden actions in the clip's scene and seed gives the clip's frames exactly.
        replayed = _replay(clip["scene"], "synthetic", clip["env_seed"], hidden["action"], 32)
        np.testing.assert_array_equal(replayed, frames["image"])


def test_control_scene_set_is_selected_by_name(tmp_path):
    out = tmp_path / "control"
    metadata = build_source_set(
        SourceSetConfig(
            benchmark="synthetic",
            clips=2,
            out_dir=str(out),
            clip_length=20,
            min_length=10,
            image_size=32,
            scenes="control",
        ),
        progress=False,
    )
    assert metadata["config"]["scenes"] == ["synthetic/source/random"]
    assert {c["scene"] for c in metadata["clips"]} == {"synthetic/source/random"}
    assert read_hidden(hidden_path(out, 0))["scene"] == "synthetic/source/random"
    with pytest.raises(
        ValueError, match=r"scenes='nightly' is not a synthetic scene set \(sets: \['control', 'default'\]\)"
    ):
        build_source_set(
            SourceSetConfig(benchmark="synthetic", clips=1, out_dir=str(tmp_path / "x"), scenes="nightly"),
            progress=False,
        )


def test_metaworld_side_files_replay_to_the_clip(tmp_path):
    pytest.importorskip("metaworld")
    out = tmp_path / "metaworld"
    scene = "metaworld/reach/corner2"
    build_source_set(
        SourceSetConfig(
            benchmark="metaworld",
            clips=2,
            out_dir=str(out),
            clip_length=12,
            min_length=10,
            image_size=32,
            scenes=[scene],
        ),
        progress=False,
    )
    for clip in _clip_stats(out):
        frames = read_episode(episode_path(out, clip["index"]), source=True)["image"]
        hidden = read_hidden(hidden_path(out, clip["index"]))
        assert frames.shape[0] == 13
        assert hidden["scene"] == scene and hidden["position_name"] == "end effector xyz (m)"
        assert hidden["action"].shape == (13, 4) and hidden["position"].shape == (13, 3)
        assert np.all(hidden["action"][0] == 0) and np.abs(hidden["action"]).max() <= 1.0
        assert np.linalg.norm(np.diff(hidden["position"], axis=0), axis=-1).max() > 1e-3  # the arm moves
        replayed = _replay(scene, "metaworld", clip["env_seed"], hidden["action"], 32)
        np.testing.assert_array_equal(replayed, frames)


def test_write_hidden_refuses_misaligned_rows_and_loader_names(tmp_path):
    episode = {"image": np.zeros((5, 8, 8, 3), np.uint8), "action": np.zeros((5, 2), np.float32)}
    with pytest.raises(ValueError, match=r"field 'position' has 4 rows but the clip has 5 frames"):
        write_hidden(tmp_path / "a.hidden.npz", episode, scene="s", positions=np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"must end in \.hidden\.npz"):
        write_hidden(tmp_path / "a.npz", episode, scene="s")
    assert is_hidden_side_file("hidden/ep_000001.hidden.npz") and not is_hidden_side_file("episodes/ep_000001.npz")


def test_loaders_and_reports_ignore_side_files(synthetic_set, tmp_path):
    cache = load_cache(synthetic_set, kind="source", min_length=5, cache_dir=tmp_path / "cache", progress=False)
    assert cache.num_episodes == SYNTHETIC_CLIPS and cache.report.num_skipped == 0
    assert "hidden" not in cache.report.summary() and not cache.report.notes
    # The npz loader searches the whole set recursively, side-file folder included.
    loader = open_video_source("npz", synthetic_set, image_size=32)
    assert [loader._name(p) for p in loader.files] == [f"episodes/ep_{i:06d}.npz" for i in range(SYNTHETIC_CLIPS)]
    clips = loader.load_all()
    assert len(clips) == SYNTHETIC_CLIPS and loader.report.num_skipped == 0
    assert "hidden" not in loader.report.summary() and not loader.report.notes
    _, report = import_videos("npz", synthetic_set, tmp_path / "imported", image_size=32, progress=False)
    assert report.read == SYNTHETIC_CLIPS and report.num_skipped == 0 and "hidden" not in report.summary()
    assert not (tmp_path / "imported" / HIDDEN_DIR).exists()


class _OpenedPaths:
    """Every path the process opens while ``active`` (``open`` audit events: builtins.open, io, os.open, np.load)."""

    def __init__(self) -> None:
        self.active = False
        self.paths: list[str] = []

    def __call__(self, event: str, args: tuple) -> None:
        if self.active and event == "open" and args and isinstance(args[0], (str, bytes, os.PathLike)):
            self.paths.append(os.fsdecode(args[0]))


_OPENED = _OpenedPaths()
sys.addaudithook(_OPENED)  # audit hooks cannot be removed; it records only while active


def test_training_never_opens_a_side_file(synthetic_set, tmp_path):
    from hydra import compose, initialize_config_dir

    from veorl_torchrl.collection.collect import CollectConfig, collect_dataset
    from veorl_torchrl.config import config_dir, register_configs
    from veorl_torchrl.trainers.run import train

    target = tmp_path / "target"
    collect_dataset(
        CollectConfig(env="synthetic/reach", recipe="random", episodes=3, out_dir=str(target), image_size=32),
        progress=False,
    )
    target_side_files = sorted(p.name for p in (target / HIDDEN_DIR).iterdir())
    assert target_side_files == [f"ep_{i:06d}.hidden.npz" for i in range(3)]  # the target set has its own
    overrides = [
        "env=synthetic_reach",
        "preset=debug",
        f"data.target_dir={target}",
        f"data.source_dir={synthetic_set}",
        f"run_dir={tmp_path / 'run'}",
        "eval.record=0",
        "eval.imagined_video=false",
    ]
    register_configs()
    with initialize_config_dir(config_dir=str(config_dir()), version_base=None):
        cfg = compose("train", overrides=overrides)
    _OPENED.paths.clear()
    _OPENED.active = True
    try:
        metrics = train(cfg, progress=False)
    finally:
        _OPENED.active = False
    assert metrics["status"] == "finished"
    opened = _OPENED.paths
    assert any(str(synthetic_set / "episodes") in p for p in opened)  # the hook does see the clips being read
    assert any(str(target / "episodes") in p for p in opened)  # and the target episodes
    touched = [p for p in opened if is_hidden_side_file(p) or f"{os.sep}{HIDDEN_DIR}{os.sep}" in p]
    assert touched == []
    # The same hook catches a side file being read, so the empty list above is meaningful.
    _OPENED.paths.clear()
    _OPENED.active = True
    try:
        read_hidden(hidden_path(synthetic_set, 0))
        read_hidden(hidden_path(target, 0))
    finally:
        _OPENED.active = False
    assert [p for p in _OPENED.paths if is_hidden_side_file(p)] == [
        str(hidden_path(synthetic_set, 0)),
        str(hidden_path(target, 0)),
    ]
