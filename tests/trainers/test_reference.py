"""Tests of the scripted reference policies (``veorl reference``, veorl_torchrl.trainers.reference) on the cheap
synthetic world: the zero policy's returns are a hand rollout's, and a reference sees the evaluation episodes of a
training run with the same seed."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest
import torch
from torchrl.data import Bounded, Categorical, OneHot, Unbounded

from veorl_torchrl.benchmarking import collect_results
from veorl_torchrl.cli import main
from veorl_torchrl.collection.collect import CollectConfig, collect_dataset
from veorl_torchrl.collection.source_set import SourceSetConfig, build_source_set
from veorl_torchrl.config import ConfigError
from veorl_torchrl.envs.registry import make_gym_env
from veorl_torchrl.trainers import hooks
from veorl_torchrl.trainers.reference import POLICIES, ScriptedPolicy, evaluate_reference, noop_action
from veorl_torchrl.trainers.run import EVAL_SEED_OFFSET

SYNTHETIC = ("env=synthetic_reach_sparse", "env.image_size=32", "logger.progress=false", "eval.record=0")


def _hand_rollout(env_name: str, seed: int, episodes: int, max_steps: int | None):
    """Returns, successes, lengths and first frames of zero-action episodes of the gym env seeded as evaluation."""
    env = make_gym_env(env_name, seed=seed + EVAL_SEED_OFFSET, image_size=32)
    returns, successes, lengths, firsts = [], [], [], []
    for _ in range(episodes):
        obs, _ = env.reset()
        firsts.append(obs["pixels"])
        total, success, steps, done = 0.0, False, 0, False
        while not done and (max_steps is None or steps < max_steps):
            obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
            total, success, steps = total + reward, success or info["success"] > 0, steps + 1
            done = terminated or truncated
        returns.append(total)
        successes.append(bool(success))
        lengths.append(steps)
    return returns, successes, lengths, firsts


@pytest.fixture
def first_frames(monkeypatch):
    """Every evaluation's first frame of each episode (the evaluation function records them all)."""
    seen: list[list[np.ndarray]] = []
    real = hooks.evaluate_policy

    def spy(env, policy, **kwargs):
        result = real(env, policy, **{**kwargs, "record": kwargs["episodes"]})
        seen.append([frames[0] for frames in result.frames])
        result.frames = []  # no video
        return result

    monkeypatch.setattr(hooks, "evaluate_policy", spy)
    return seen


@pytest.mark.parametrize(("env", "name"), [("synthetic_reach_sparse", "synthetic/reach-sparse"),
                                           ("synthetic_reach", "synthetic/reach")])  # fmt: skip
def test_zero_policy_returns_are_a_hand_rollout_of_zero_actions(compose, tmp_path, first_frames, env, name):
    for seed, max_steps in ((0, None), (3, 7)):
        run_dir = tmp_path / f"{env}-{seed}"
        cfg = compose(*SYNTHETIC, f"env={env}", f"seed={seed}", f"run_dir={run_dir}", "eval.episodes=4",
                      f"eval.max_steps={'null' if max_steps is None else max_steps}")  # fmt: skip
        metrics = evaluate_reference(cfg, "zero", progress=False)
        returns, successes, lengths, firsts = _hand_rollout(name, seed, 4, max_steps)
        episodes = metrics["final_eval_episodes"]
        assert episodes["returns"] == pytest.approx(returns) and episodes["successes"] == successes
        assert episodes["lengths"] == lengths == [max_steps or 50] * 4
        for frame, first in zip(first_frames[-1], firsts, strict=True):  # the same episodes, frame for frame
            np.testing.assert_array_equal(frame, first.transpose(1, 2, 0))
        assert json.loads((run_dir / "metrics.json").read_text()) == json.loads(json.dumps(metrics))
    if name == "synthetic/reach":  # dense reward: the returns are not all zero
        assert all(r < 0 for r in returns)


def test_a_reference_sees_the_evaluation_episodes_of_a_training_run(tmp_path, first_frames):
    """A real tiny training run (preset=debug) on synthetic data and the references with its seed and eval settings
    start from the same first observations in every episode; the metrics have a finished run's layout."""
    target, source = tmp_path / "target", tmp_path / "source"
    collect_dataset(CollectConfig(env="synthetic/reach-sparse", recipe="random", episodes=2, out_dir=str(target),
                                  image_size=32, max_steps=20), progress=False)  # fmt: skip
    build_source_set(SourceSetConfig(benchmark="synthetic", clips=2, out_dir=str(source), clip_length=12,
                                     min_length=8, image_size=32), progress=False)  # fmt: skip
    common = ["preset=debug", "env=synthetic_reach_sparse", "seed=4", "eval.record=0", "eval.episodes=3"]
    train_dir = tmp_path / "runs" / "veorl" / "reach" / "seed4"
    args = [f"data.target_dir={target}", f"data.source_dir={source}", "eval.imagined_video=false"]
    assert main(["train", *common, *args, f"run_dir={train_dir}"]) == 0
    trained = json.loads((train_dir / "metrics.json").read_text())
    assert len(first_frames) == len(trained["evaluations"]) >= 2
    for policy, name in (("zero", "zero_action"), ("random", "random_action")):
        run_dir = tmp_path / "runs" / name / "reach" / "seed4"
        # the model's, the data's and the algorithm's overrides are accepted and change nothing; no dataset is read
        extra = ["algorithm=dreamerv2", "model=small", "data.target_dir=/nowhere", "threads=1"]
        assert main(["reference", f"policy={policy}", *common, *extra, f"run_dir={run_dir}"]) == 0
        for training, reference in zip(first_frames[0], first_frames[-1], strict=True):
            np.testing.assert_array_equal(training, reference)
        metrics = json.loads((run_dir / "metrics.json").read_text())
        assert (metrics["status"], metrics["reference"], metrics["seed"]) == ("finished", policy, 4)
        assert metrics["final_eval_episodes"]["lengths"] == trained["final_eval_episodes"]["lengths"] == [20] * 3
        assert set(metrics["final_eval"]) == set(trained["final_eval"]) - {"predicted_return_mean"}
        assert [e["policy_updates"] for e in metrics["evaluations"]] == [0]
    rows = {r["algorithm"]: r for r in collect_results(tmp_path)}
    assert list(rows) == ["veorl", "zero_action", "random_action"]
    assert rows["zero_action"]["reference"] == "zero" and rows["zero_action"]["dataset"] == {}
    assert rows["veorl"]["reference"] is None and rows["veorl"]["dataset"]["episodes"] == 2


def test_random_policy_is_seeded_and_within_the_bounds():
    spec = Bounded(low=torch.tensor([-1.0, 0.0]), high=torch.tensor([1.0, 0.5]), shape=(2,))
    policies = [ScriptedPolicy("random", spec, seed=s) for s in (1, 1, 2)]
    draws = [torch.stack([policy.action() for _ in range(200)]) for policy in policies]
    assert torch.equal(draws[0], draws[1]) and not torch.equal(draws[0], draws[2])
    assert bool(spec.is_in(draws[0][0])) and (draws[0].min(0).values >= spec.space.low).all()
    assert (draws[0].max(0).values <= spec.space.high).all() and draws[0][:, 1].max() > 0.4
    assert ScriptedPolicy("zero", spec).action().tolist() == [0.0, 0.0]
    one_hot = ScriptedPolicy("random", OneHot(5), seed=0).action()
    assert one_hot.shape == (5,) and int(one_hot.sum()) == 1
    assert 0 <= int(ScriptedPolicy("random", Categorical(5), seed=0).action()) < 5


def test_discrete_zero_needs_a_noop_and_bad_policies_are_refused():
    with pytest.raises(ConfigError, match="no no-op action.*policy=random"):
        ScriptedPolicy("zero", OneHot(4), env_name="env.name='x'")
    noop = ScriptedPolicy("zero", OneHot(4), noop=2).action()
    assert noop.tolist() == [False, False, True, False] or noop.tolist() == [0, 0, 1, 0]
    with pytest.raises(ConfigError, match="unbounded actions"):
        ScriptedPolicy("random", Unbounded((2,)))
    with pytest.raises(ConfigError, match="exclude the zero action"):
        ScriptedPolicy("zero", Bounded(low=0.5, high=1.0, shape=(2,)))
    with pytest.raises(ConfigError, match="policy='walk'.*zero, random"):
        ScriptedPolicy("walk", Unbounded((2,)))
    assert noop_action("synthetic/reach") is None and POLICIES == ("zero", "random")
    if importlib.util.find_spec("crafter") is not None:
        from veorl_torchrl.envs.crafter import CRAFTER_ACTIONS

        assert CRAFTER_ACTIONS[noop_action("crafter/harvest_log")] == "noop"


def test_reference_command_line_errors(tmp_path, capsys):
    assert main(["reference", *SYNTHETIC, f"run_dir={tmp_path}"]) == 1
    assert "policy=None; expected one of zero, random" in capsys.readouterr().err
    assert main(["reference", "policy=zero", *SYNTHETIC, "eval.episodes=0", f"run_dir={tmp_path}"]) == 1
    assert "eval.episodes" in capsys.readouterr().err
    assert not (tmp_path / "metrics.json").exists()
    (tmp_path / "checkpoint.pt").write_bytes(b"")  # a training run's folder (the default run_dir is the same)
    assert main(["reference", "policy=zero", *SYNTHETIC, f"run_dir={tmp_path}"]) == 1
    assert "holds a training run" in capsys.readouterr().err and not (tmp_path / "metrics.json").exists()
