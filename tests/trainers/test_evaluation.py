"""Tests of policy evaluation and prediction videos (veorl_torchrl.trainers.evaluation), on Meta-World."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402
from torchrl.envs import ExcludeTransform, TransformedEnv  # noqa: E402
from torchrl.envs.utils import ExplorationType, set_exploration_type  # noqa: E402

from veorl_torchrl.envs.registry import make_torchrl_env  # noqa: E402
from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy  # noqa: E402
from veorl_torchrl.modules.actor_critic import LatentActor  # noqa: E402
from veorl_torchrl.testing import target_batch, tiny_world_model  # noqa: E402
from veorl_torchrl.trainers.evaluation import (  # noqa: E402
    PANEL_LABELS,
    EvalResult,
    evaluate_policy,
    imagined_rollout_frames,
)
from veorl_torchrl.trainers.video import tile_frames  # noqa: E402

STEPS = 8


def _setup(*extra_transforms):
    """A fresh seeded 32 px button-press env (8-step episodes) with a tiny, reproducible VeoRL acting policy."""
    pytest.importorskip("metaworld")
    torch.manual_seed(0)
    wm = tiny_world_model(4)
    actor = LatentActor(wm.trunk.feature_dim, wm.ban.code_dim, 4, units=16, layers=2)
    base = make_torchrl_env("metaworld/button-press", seed=0, image_size=32, max_episode_steps=STEPS)
    policy = VeoRLActingPolicy(wm, actor, action_spec=base.action_spec, sample_posterior=False)
    env = TransformedEnv(base, policy.env_transforms())
    for transform in extra_transforms:
        env.append_transform(transform)
    return env, policy


def test_evaluate_policy_on_metaworld(capsys):
    env, policy = _setup()
    result = evaluate_policy(env, policy, episodes=2, record=1, progress=True, desc="button")
    assert "button" in capsys.readouterr().err  # the progress bar
    assert len(result.returns) == 2 and all(isinstance(r, float) for r in result.returns)
    assert result.lengths == [STEPS, STEPS]
    assert result.successes is not None and all(isinstance(s, bool) for s in result.successes)
    assert len(result.frames) == 1
    frames = result.frames[0]
    assert frames.shape == (STEPS + 1, 32, 32, 3) and frames.dtype == np.uint8
    assert not np.array_equal(frames[0], frames[-1])  # the arm moved
    summary = result.summary()
    json.dumps(summary)
    assert summary["episodes"] == 2 and summary["lengths"] == [STEPS, STEPS]
    assert summary["return_mean"] == pytest.approx(np.mean(result.returns))
    assert summary["return_std"] == pytest.approx(np.std(result.returns))
    assert 0.0 <= summary["success_rate"] <= 1.0 and summary["successes"] == result.successes

    again_env, again_policy = _setup()  # same env seed and weights: same episodes
    again = evaluate_policy(again_env, again_policy, episodes=2, record=1, progress=False)
    assert again.returns == result.returns and again.successes == result.successes
    assert np.array_equal(again.frames[0], frames)
    assert capsys.readouterr().err == ""


def test_max_steps_no_success_key_and_errors():
    env, policy = _setup(ExcludeTransform("success"))
    result = evaluate_policy(env, policy, episodes=1, max_steps=3, progress=False)
    assert result.lengths == [3] and result.successes is None and result.frames == []
    summary = result.summary()
    assert summary["success_rate"] is None and summary["success_std"] is None and summary["successes"] is None
    for kwargs, message in (
        (dict(episodes=0), "episodes=0"),
        (dict(episodes=1, record=-1), "record=-1"),
        (dict(episodes=1, max_steps=0), "max_steps=0"),
    ):
        with pytest.raises(ValueError, match=message):
            evaluate_policy(env, policy, progress=False, **kwargs)


def test_eval_result_summary_statistics():
    summary = EvalResult(returns=[1.0, 3.0, 5.0], successes=[True, False, True], lengths=[4, 5, 6]).summary()
    assert summary == {
        "episodes": 3,
        "return_mean": 3.0,
        "return_std": pytest.approx(np.sqrt(8 / 3)),
        "success_rate": pytest.approx(2 / 3),
        "success_std": pytest.approx(np.sqrt(2 / 9)),
        "length_mean": 5.0,
        "returns": [1.0, 3.0, 5.0],
        "successes": [True, False, True],
        "lengths": [4, 5, 6],
    }


def test_imagined_rollout_frames():
    wm = tiny_world_model(2)
    target = target_batch(3, 7, image_size=32, seed=0)
    video = imagined_rollout_frames(wm, target, context=3, num_sequences=2)
    row = tile_frames([np.zeros((7, 32, 32, 3), np.uint8)] * 3, labels=PANEL_LABELS)
    band, gap = row.shape[1] - 32, 2
    assert video.shape == (7, 2 * (band + 32) + gap, 3 * 32 + 2 * gap, 3) and video.dtype == np.uint8
    for i in range(2):
        top = i * (band + 32 + gap) + band
        panels = [video[:, top : top + 32, x : x + 32] for x in (0, 34, 68)]
        assert np.array_equal(panels[0], target["pixels"][i].permute(0, 2, 3, 1).numpy())
        # one shared decoder: both model panels show the same posterior reconstructions, then diverge
        assert np.array_equal(panels[1][:3], panels[2][:3])
        assert not np.array_equal(panels[1][3:], panels[2][3:])
    assert np.array_equal(imagined_rollout_frames(wm, target, context=3, num_sequences=2), video)
    assert imagined_rollout_frames(wm, target, context=6, num_sequences=9).shape[1] == 3 * (band + 32) + 2 * gap
    with pytest.raises(ValueError, match=r"T=7 frames, not more than context=7"):
        imagined_rollout_frames(wm, target, context=7)
    trunk_only = imagined_rollout_frames(wm, target, context=3, num_sequences=2, plan_stream=False)
    assert trunk_only.shape[2] == 2 * 32 + gap  # ground truth | trunk, no plan-net panel
    band2 = tile_frames([np.zeros((7, 32, 32, 3), np.uint8)] * 2, labels=PANEL_LABELS[:2]).shape[1] - 32
    assert np.array_equal(trunk_only[:, band2 : band2 + 32, 34:66], video[:, band : band + 32, 34:66])


def test_predicted_returns_sum_the_model_reward_of_each_episode():
    env, policy = _setup()
    seen = []  # the rollouts evaluate_policy hands to predict_reward, one per episode

    def predict(rollout):
        seen.append(rollout)
        return policy.model_reward(rollout)

    result = evaluate_policy(env, policy, episodes=2, progress=False, predict_reward=predict)
    assert result.predicted_returns is not None and len(result.predicted_returns) == 2
    assert [len(r) for r in seen] == result.lengths
    for rollout, predicted, real in zip(seen, result.predicted_returns, result.returns, strict=True):
        assert predicted == pytest.approx(float(policy.model_reward(rollout).sum()))  # each episode, summed
        assert real == pytest.approx(float(rollout["next", "reward"].sum()))
    summary = result.summary()
    assert summary["predicted_returns"] == result.predicted_returns
    assert summary["predicted_return_mean"] == pytest.approx(np.mean(result.predicted_returns))
    assert evaluate_policy(env, policy, episodes=1, progress=False).summary().keys().isdisjoint({"predicted_returns"})

    rollout_env, rollout_policy = _setup()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = rollout_env.rollout(STEPS, rollout_policy, break_when_any_done=True)
    reward = rollout_policy.model_reward(rollout)
    assert reward.shape == (STEPS,)
    wm = rollout_policy.world_model
    chosen_on = rollout["next", "veorl_state"]  # the posterior of o_t that a_t was chosen on
    expected = wm.reward_head(torch.cat([chosen_on["stoch"], chosen_on["deter"]], -1))
    torch.testing.assert_close(reward, expected)
    before = rollout["veorl_state"]  # the state before step t: s_{t-1}
    torch.testing.assert_close(before["deter"][1:], chosen_on["deter"][:-1])
    assert not torch.allclose(reward, wm.reward_head(torch.cat([before["stoch"], before["deter"]], -1)))
    with pytest.raises(KeyError, match="model_reward: the rollout lacks"):
        rollout_policy.model_reward(rollout.exclude(("next", "veorl_state")))
