"""Tests of the acting policy for real envs (veorl_torchrl.modules.acting_policy), on Meta-World and Crafter."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Categorical, Composite, OneHot
from torchrl.envs import SerialEnv, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from veorl_torchrl.envs.registry import make_torchrl_env
from veorl_torchrl.modules.acting_policy import VeoRLActingPolicy, make_policy_env_transforms
from veorl_torchrl.modules.actor_critic import LatentActor
from veorl_torchrl.testing.tiny_models import tiny_world_model

pytest.importorskip("metaworld")
pytest.importorskip("crafter")

STATE = ("stoch", "deter", "prev_action")


def _models(action_dim: int, distribution: str = "truncated_normal"):
    wm = tiny_world_model(action_dim)
    actor = LatentActor(
        wm.trunk.feature_dim, wm.ban.code_dim, action_dim, units=16, layers=2, distribution=distribution
    )
    return wm, actor


def _metaworld(**kwargs):
    return make_torchrl_env("metaworld/button-press", seed=0, image_size=32, **kwargs)


def _crafter(**kwargs):
    return make_torchrl_env("crafter/harvest_log", seed=0, image_size=32, **kwargs)


def _metaworld_setup(max_episode_steps: int = 500, **policy_kwargs):
    wm, actor = _models(4)
    base = _metaworld(max_episode_steps=max_episode_steps)
    policy = VeoRLActingPolicy(wm, actor, action_spec=base.action_spec, **policy_kwargs)
    return TransformedEnv(base, policy.env_transforms()), policy


def _replay(policy: VeoRLActingPolicy, pixels: torch.Tensor, is_init: torch.Tensor) -> torch.Tensor:
    """Run the policy step by step over recorded frames, carrying its state by hand."""
    state = policy.initial_state()
    actions = []
    for t in range(pixels.shape[0]):
        td = TensorDict(pixels=pixels[t], is_init=is_init[t]).update(state)
        out = policy(td)
        actions.append(out["action"])
        state = out["next"].select(policy.state_key)
    return torch.stack(actions)


def test_metaworld_rollout_carries_the_recurrent_state():
    env, policy = _metaworld_setup()
    assert all(("veorl_state", k) in env.observation_spec.keys(True, True) for k in STATE)
    with torch.no_grad():
        r = env.rollout(12, policy)
    assert r.batch_size == (12,)
    action = r["action"]
    assert action.shape == (12, 4) and action.dtype == torch.float32
    assert bool((action >= -1).all() and (action <= 1).all())
    deter = r["veorl_state", "deter"]  # root: the state *before* each step
    assert bool((deter[0] == 0).all()) and bool(r["is_init"][0]) and not bool(r["is_init"][1:].any())
    assert deter[5].abs().sum() > 0 and not torch.equal(deter[5], deter[4])
    for k in STATE:  # step_mdp moved the policy's "next" state to the following root
        assert torch.equal(r["next", "veorl_state", k][:-1], r["veorl_state", k][1:])
    assert torch.equal(r["next", "veorl_state", "prev_action"], action)
    assert not r["next", "veorl_state", "deter"].requires_grad


def test_metaworld_state_resets_at_is_init():
    env, policy = _metaworld_setup(max_episode_steps=5, sample_posterior=False)
    with torch.no_grad():
        r = env.rollout(12, policy, break_when_any_done=False)
    is_init = r["is_init"].squeeze(-1)
    assert is_init.tolist() == [True, False, False, False, False] * 2 + [True, False]
    for k in STATE:  # the primer zeroed the state at each reset
        assert bool((r["veorl_state", k][is_init] == 0).all())
    # the state after the reset is the one a fresh start on that frame gives
    fresh = policy(
        TensorDict(pixels=r["pixels"][5], is_init=torch.ones(1, dtype=torch.bool)).update(policy.initial_state())
    )
    for k in STATE:
        torch.testing.assert_close(r["next", "veorl_state", k][5], fresh["next", "veorl_state", k])
    # the policy zeroes a stale state itself where is_init is true (not only the primer does)
    stale = policy.initial_state().apply(lambda x: torch.randn_like(x) * 3)
    again = policy(TensorDict(pixels=r["pixels"][5], is_init=torch.ones(1, dtype=torch.bool)).update(stale))
    for k in STATE:
        torch.testing.assert_close(again["next", "veorl_state", k], fresh["next", "veorl_state", k])
    # the whole rollout is reproduced by replaying its frames through a hand-carried state
    torch.testing.assert_close(_replay(policy, r["pixels"], r["is_init"]), r["action"])


def test_deterministic_and_sampled_actions():
    env, policy = _metaworld_setup(sample_posterior=False)
    with torch.no_grad():
        r = env.rollout(6, policy)
    pixels, is_init = r["pixels"], r["is_init"]
    mode = _replay(policy, pixels, is_init)
    assert torch.equal(mode, _replay(policy, pixels, is_init))
    policy.deterministic = False
    first, second = _replay(policy, pixels, is_init), _replay(policy, pixels, is_init)
    assert not torch.allclose(first, second) and not torch.allclose(first, mode)
    assert bool((first.abs() <= 1).all())
    # TorchRL's exploration type overrides the constructor flag
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        assert policy.use_mode()
        assert torch.equal(_replay(policy, pixels, is_init), mode)
    policy.deterministic = True
    with set_exploration_type(ExplorationType.RANDOM):
        assert not policy.use_mode()
        assert not torch.allclose(_replay(policy, pixels, is_init), mode)
    with set_exploration_type(ExplorationType.MODE):
        assert torch.equal(_replay(policy, pixels, is_init), mode)


def test_sampled_posterior_is_seeded():
    env, policy = _metaworld_setup(sample_posterior=True)
    with torch.no_grad():
        r = env.rollout(4, policy)
    torch.manual_seed(1)
    first = _replay(policy, r["pixels"], r["is_init"])
    torch.manual_seed(1)
    assert torch.equal(first, _replay(policy, r["pixels"], r["is_init"]))
    assert not torch.equal(first, _replay(policy, r["pixels"], r["is_init"]))


@pytest.mark.parametrize("exploration", [ExplorationType.DETERMINISTIC, ExplorationType.RANDOM])
def test_crafter_one_hot_actions(exploration):
    wm, actor = _models(17, "onehot")
    base = _crafter()
    policy = VeoRLActingPolicy(wm, actor, action_spec=base.action_spec)
    env = TransformedEnv(base, policy.env_transforms())
    with torch.no_grad(), set_exploration_type(exploration):
        r = env.rollout(8, policy, break_when_any_done=False)
    action = r["action"]
    assert action.shape == (8, 17) and action.dtype == env.action_spec.dtype == torch.int64
    assert bool((action.sum(-1) == 1).all()) and bool(((action == 0) | (action == 1)).all())
    assert bool(env.action_spec.is_in(action[0]))
    prev = r["next", "veorl_state", "prev_action"]
    assert prev.dtype == torch.float32 and torch.equal(prev, action.float())


def test_discrete_action_conversions():
    wm, actor = _models(17, "onehot")
    td = TensorDict(pixels=_crafter().reset()["pixels"], is_init=torch.ones(1, dtype=torch.bool))
    td.update(VeoRLActingPolicy(wm, actor).initial_state())
    raw = VeoRLActingPolicy(wm, actor)(td.clone())["action"]  # no spec: the actor's float one-hot row
    assert raw.dtype == torch.float32 and raw.sum() == 1
    index = VeoRLActingPolicy(wm, actor, action_spec=Categorical(17))(td.clone())["action"]
    assert index.shape == () and index.dtype == torch.int64 and int(index) == int(raw.argmax())
    hot = VeoRLActingPolicy(wm, actor, action_spec=OneHot(17, dtype=torch.bool))(td.clone())["action"]
    assert hot.dtype == torch.bool and torch.equal(hot, raw.bool())


def test_batched_env_with_resets():
    wm, actor = _models(17, "onehot")
    env = TransformedEnv(SerialEnv(2, lambda: _crafter(length=4)), make_policy_env_transforms(wm))
    policy = VeoRLActingPolicy(wm, actor, sample_posterior=False, action_spec=env.action_spec)
    with torch.no_grad():
        r = env.rollout(6, policy, break_when_any_done=False)
    assert r.batch_size == (2, 6) and r["action"].shape == (2, 6, 17)
    assert r["veorl_state", "deter"].shape == (2, 6, 16)
    is_init = r["is_init"].squeeze(-1)
    assert is_init[:, 0].all() and is_init[:, 4].all() and not is_init[:, 1:4].any()
    assert bool((r["veorl_state", "deter"][is_init] == 0).all())
    assert r["veorl_state", "deter"][:, 2].abs().sum() > 0
    # per env, the batched rollout is what the unbatched policy gives on that env's frames
    for b in range(2):
        torch.testing.assert_close(_replay(policy, r["pixels"][b], r["is_init"][b]), r["action"][b])


def test_collector_yields_batches():
    def env_fn():
        return TransformedEnv(_metaworld(max_episode_steps=5), make_policy_env_transforms(wm))

    wm, actor = _models(4)
    policy = VeoRLActingPolicy(wm, actor, action_spec=_metaworld().action_spec)
    collector = Collector(env_fn, policy, frames_per_batch=8, total_frames=16)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    for batch in batches:
        assert batch.numel() == 8 and batch["action"].shape[-1] == 4
        assert bool((batch["action"].abs() <= 1).all())
        flat = batch.reshape(-1)
        is_init = flat["is_init"].squeeze(-1)
        assert bool((flat["veorl_state", "deter"][is_init] == 0).all())
        carried = ~is_init[1:]
        torch.testing.assert_close(
            flat["next", "veorl_state", "deter"][:-1][carried], flat["veorl_state", "deter"][1:][carried]
        )
        assert flat["veorl_state", "deter"][~is_init].abs().sum() > 0


def test_input_errors_name_the_key():
    wm, actor = _models(4)
    policy = VeoRLActingPolicy(wm, actor)
    good = TensorDict(pixels=torch.zeros(2, 3, 32, 32, dtype=torch.uint8), is_init=torch.ones(2, 1, dtype=torch.bool))
    good.update(policy.initial_state([2]))
    assert policy(good.clone())["action"].shape == (2, 4)
    with pytest.raises(ValueError, match=r"'pixels' has shape \(2, 3, 64, 64\).*\[\*batch, 3, 32, 32\]"):
        policy(good.clone().set("pixels", torch.zeros(2, 3, 64, 64, dtype=torch.uint8)))
    with pytest.raises(ValueError, match=r"'pixels' has shape \(2, 32, 32, 3\)"):
        policy(good.clone().set("pixels", torch.zeros(2, 32, 32, 3, dtype=torch.uint8)))
    with pytest.raises(TypeError, match=r"'pixels' has dtype torch.float32.*uint8.*\[\*batch, 3, 32, 32\]"):
        policy(good.clone().set("pixels", torch.zeros(2, 3, 32, 32)))
    with pytest.raises(KeyError, match="InitTracker"):
        policy(good.clone().exclude("is_init"))
    with pytest.raises(KeyError, match=r"\('veorl_state', 'deter'\).*env_transforms"):
        policy(good.clone().exclude(("veorl_state", "deter")))
    with pytest.raises(ValueError, match=r"'veorl_state', 'stoch'\) has shape \(2, 3\); expected \[2, 4\]"):
        policy(good.clone().set(("veorl_state", "stoch"), torch.zeros(2, 3)))
    with pytest.raises(KeyError, match=r"no .{0,3}pixels.{0,3} entry.*pixels_key="):
        policy(good.clone().exclude("pixels"))


def test_construction_errors():
    wm, actor = _models(4)
    with pytest.raises(ValueError, match="actor.action_dim=17"):
        VeoRLActingPolicy(wm, _models(17, "onehot")[1])
    with pytest.raises(ValueError, match="actor's input size"):
        VeoRLActingPolicy(wm, LatentActor(7, wm.ban.code_dim, 4, units=8, layers=1))
    with pytest.raises(TypeError, match="continuous actor.*OneHot"):
        VeoRLActingPolicy(wm, actor, action_spec=OneHot(4))
    with pytest.raises(ValueError, match="action_spec has 6 actions but actor.action_dim=5"):
        VeoRLActingPolicy(*_models(5, "onehot"), action_spec=OneHot(6))
    with pytest.raises(TypeError, match="Composite"):
        VeoRLActingPolicy(wm, actor, action_spec=Composite(action=OneHot(4)))
