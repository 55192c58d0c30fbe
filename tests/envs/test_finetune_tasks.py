"""The offline-to-online finetuning tasks: Meta-World soccer, highway at night, the Crafter harvest_sand/cobblestone
pair, and the FINETUNE_PAIRS table with its env yamls (veorl_torchrl.envs.finetune_pairs, configs/env/)."""

from __future__ import annotations

from pathlib import Path

import hydra
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from veorl_torchrl.config import ConfigError, register_configs, to_train_config
from veorl_torchrl.envs.finetune_pairs import FINETUNE_PAIRS, FinetunePair, finetune_pair
from veorl_torchrl.envs.registry import check_env_name

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
NEW_YAMLS = ("metaworld_soccer", "highway_night", "crafter_harvest_sand", "crafter_cobblestone")


@pytest.fixture(scope="module")
def compose():
    """``compose(*overrides)`` -> the validated TrainConfig of ``train.yaml`` with those hydra overrides."""
    register_configs()
    with hydra.initialize_config_dir(config_dir=str(CONFIG_DIR), version_base=None):
        yield lambda *overrides: to_train_config(hydra.compose("train", overrides=list(overrides)))


# ---------------------------------------------------------------- Meta-World soccer
def test_soccer_builds_steps_and_renders_non_black_frames_with_success():
    pytest.importorskip("metaworld")
    from veorl_torchrl.envs.registry import env_config, make_torchrl_env

    # the same camera, flip, rendering and horizon as the offline tasks
    assert env_config("metaworld/soccer", image_size=32) == env_config("metaworld/button-press", image_size=32)
    env = make_torchrl_env("metaworld/soccer", seed=0, image_size=32)
    try:
        torch.manual_seed(0)
        td = env.rollout(3)
    finally:
        env.close()
    pixels = td["next", "pixels"]
    assert pixels.shape == (3, 3, 32, 32) and pixels.dtype == torch.uint8
    assert pixels.float().mean() > 20 and pixels.float().std() > 5, "black or flat soccer frames"
    assert td["next", "success"].shape == (3, 1)
    assert set(td["next", "success"].flatten().tolist()) <= {0.0, 1.0}


# ---------------------------------------------------------------- highway at night
def _highway_frames(seed: int = 0, steps: int = 4, **kwargs) -> np.ndarray:
    from veorl_torchrl.envs.registry import make_gym_env

    env = make_gym_env("highway", seed=seed, image_size=32, **kwargs)
    try:
        obs, _ = env.reset()
        frames = [obs["pixels"]]
        for i in range(steps):
            obs, *_ = env.step(np.array([0.3, 0.02 * (-1) ** i], dtype=np.float32))
            frames.append(obs["pixels"])
        obs, _ = env.reset()  # an unseeded reset: the next episode
        frames.append(obs["pixels"])
    finally:
        env.close()
    return np.stack(frames)


def test_highway_day_frames_are_the_raw_highway_env_frames():
    """The default look applies no transform: the frames are highway-env's own render, as before looks existed."""
    pytest.importorskip("highway_env")
    from veorl_torchrl.envs.highway import make_highway_gym

    env = make_highway_gym(seed=0, image_size=32)
    try:
        assert env.frame_transform is None
        obs, _ = env.reset()
        for _ in range(3):
            raw = np.ascontiguousarray(env.highway.render().transpose(2, 0, 1))
            np.testing.assert_array_equal(obs["pixels"], raw)
            obs, *_ = env.step(np.array([0.3, 0.0], dtype=np.float32))
    finally:
        env.close()
    np.testing.assert_array_equal(_highway_frames(), _highway_frames(look="day"))


def test_highway_night_frames_are_darker_than_day_and_reproducible():
    pytest.importorskip("highway_env")
    from veorl_torchrl.envs.frame_transforms import night
    from veorl_torchrl.envs.highway import look_transform

    assert look_transform("night") is night  # the source scenes' night look, not a copy
    day, dark = _highway_frames(), _highway_frames(look="night")
    assert dark.shape == day.shape and dark.dtype == np.uint8
    assert dark.astype(float).mean() < 0.5 * day.astype(float).mean()
    assert (dark.reshape(len(dark), -1).mean(1) < day.reshape(len(day), -1).mean(1)).all()  # every frame
    assert dark.std() > 3, "night frames should still show the road"
    np.testing.assert_array_equal(dark, _highway_frames(look="night"))  # seeded noise
    assert not np.array_equal(dark, _highway_frames(seed=1, look="night"))


def test_highway_night_is_reachable_through_the_registry_and_rejects_bad_looks():
    pytest.importorskip("highway_env")
    from veorl_torchrl.envs.registry import env_config, make_torchrl_env

    assert env_config("highway")["look"] == "day"
    env = make_torchrl_env("highway", seed=0, image_size=32, look="night")
    try:
        td = env.rollout(2, policy=lambda td: td.set("action", torch.zeros(2)))
    finally:
        env.close()
    assert td["pixels"].shape == (2, 3, 32, 32) and td["next", "crashed"].shape == (2, 1)
    with pytest.raises(ValueError, match=r"look must be one of \('day', 'night'\)"):
        make_torchrl_env("highway", seed=0, image_size=32, look="dusk")


# ---------------------------------------------------------------- Crafter pair
def test_crafter_pair_yamls_compose_with_the_crafter_settings(compose):
    pair = (("crafter_harvest_sand", "crafter/harvest_sand"), ("crafter_cobblestone", "crafter/cobblestone"))
    for yaml, name in pair:
        cfg = compose(f"env={yaml}")
        assert (cfg.env.name, cfg.env.benchmark) == (name, "crafter")
        assert cfg.model.stoch_type == "categorical" and cfg.model.discount_head is True
        assert cfg.data.window_length is None and cfg.algorithm.behavior.entropy_coef == 3.0e-4


def test_crafter_pair_maps_to_the_documented_achievements():
    pytest.importorskip("crafter")
    from veorl_torchrl.envs.crafter import CRAFTER_TASKS

    assert CRAFTER_TASKS["harvest_sand"].achievement == "collect_sapling"
    assert CRAFTER_TASKS["cobblestone"].achievement == "collect_stone"  # needs a wooden pickaxe
    for yaml, words in (("crafter_harvest_sand", "collect_sapling"), ("crafter_cobblestone", "wooden pickaxe")):
        assert words in (CONFIG_DIR / "env" / f"{yaml}.yaml").read_text()


# ---------------------------------------------------------------- FINETUNE_PAIRS
def test_finetune_pairs_cover_the_paper_benchmarks():
    assert sorted(FINETUNE_PAIRS) == ["crafter", "highway", "metaworld"]
    for benchmark, pair in FINETUNE_PAIRS.items():
        assert isinstance(pair, FinetunePair) and pair.benchmark == benchmark
        assert finetune_pair(benchmark) is pair
        assert len(pair.pretrain_envs) == len(pair.pretrain_yamls) >= 1 and pair.note and pair.paper
        assert pair.yamls == (*pair.pretrain_yamls, pair.finetune_yaml)
        for name in (*pair.pretrain_envs, pair.finetune_env):
            assert check_env_name(name) == benchmark
        # the finetuning task is new: another task, or the same env with other env kwargs
        assert pair.finetune_env not in pair.pretrain_envs or dict(pair.finetune_env_kwargs)
    assert finetune_pair("metaworld").finetune_env == "metaworld/soccer"
    assert finetune_pair("highway").finetune_env_kwargs == {"look": "night"}
    assert finetune_pair("crafter").pretrain_envs == ("crafter/harvest_sand",)
    assert finetune_pair("crafter").finetune_env == "crafter/cobblestone"


def test_metaworld_pretraining_tasks_are_the_paper_tasks():
    pytest.importorskip("metaworld")
    from veorl_torchrl.envs.metaworld import PAPER_TASKS

    assert finetune_pair("metaworld").pretrain_envs == tuple(f"metaworld/{task}" for task in PAPER_TASKS)


def test_unknown_benchmark_lists_the_known_ones():
    with pytest.raises(ConfigError, match=r"benchmark='synthetic'.*\['crafter', 'highway', 'metaworld'\]"):
        finetune_pair("synthetic")
    with pytest.raises(ConfigError, match="carla"):
        finetune_pair("carla")


def test_every_finetune_pair_yaml_exists_and_composes_to_its_env(compose):
    yamls = {yaml for pair in FINETUNE_PAIRS.values() for yaml in pair.yamls}
    assert set(NEW_YAMLS) <= yamls
    for pair in FINETUNE_PAIRS.values():
        envs = [(name, {}) for name in pair.pretrain_envs] + [(pair.finetune_env, dict(pair.finetune_env_kwargs))]
        for yaml, (name, kwargs) in zip(pair.yamls, envs, strict=True):
            assert (CONFIG_DIR / "env" / f"{yaml}.yaml").is_file(), yaml
            cfg = compose(f"env={yaml}")
            assert (cfg.env.name, cfg.env.benchmark) == (name, pair.benchmark), yaml
            assert OmegaConf.to_container(cfg.env.kwargs) == kwargs, yaml
