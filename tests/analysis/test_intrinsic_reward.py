"""The intrinsic reward's dependence on the action: hand-made cases of the action / sampling decomposition."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from veorl_torchrl.analysis import intrinsic_action_dependence, plot_intrinsic_action_dependence
from veorl_torchrl.testing import tiny_world_model

ACTION_DIM = 3
KINDS = {"gaussian": {}, "categorical": {"stoch_type": "categorical", "discount_head": True}}


def world_model(kind: str, seed: int = 0):
    torch.manual_seed(seed)
    return tiny_world_model(ACTION_DIM, **KINDS[kind])


def start_states(wm, n: int, seed: int = 1) -> TensorDict:
    """``n`` trunk states of the model's own kind: three prior steps from zero under random actions."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        out = wm.trunk.imagine(torch.rand(n, 3, ACTION_DIM, generator=g) * 2 - 1, wm.trunk.initial_state((n,)))
    return out[:, -1].select("stoch", "deter")


def random_actions(count: int, seed: int = 2) -> torch.Tensor:
    return torch.rand(count, ACTION_DIM, generator=torch.Generator().manual_seed(seed)) * 2 - 1


@pytest.mark.parametrize("kind", list(KINDS))
def test_action_blind_trunk_has_no_action_signal(kind):
    wm = world_model(kind)
    with torch.no_grad():
        wm.trunk.input_action.weight.zero_()
    result = intrinsic_action_dependence(wm, start_states(wm, 6), actions=random_actions(5), reduce="mean")
    assert torch.equal(result.action_variance, torch.zeros(6))
    assert (result.task_action_std < 1e-6).all()  # the reward head's batched rows may round apart (~1e-9)
    assert result.summary()["signal_to_noise"] != result.summary()["signal_to_noise"]  # nan: neither signal nor noise


@pytest.mark.parametrize("kind", list(KINDS))
def test_mean_form_has_no_sampling_noise_sample_form_has(kind):
    wm = world_model(kind)
    starts, actions = start_states(wm, 8), random_actions(4)
    mean = intrinsic_action_dependence(wm, starts, actions=actions, reduce="mean")
    again = intrinsic_action_dependence(wm, starts, actions=actions, reduce="mean")
    assert mean.intrinsic.shape == (8, 4, 1) and mean.samples == 1
    assert torch.equal(mean.sample_variance, torch.zeros(8)) and torch.equal(mean.intrinsic, again.intrinsic)
    assert (mean.action_variance > 0).all() and math.isinf(mean.summary()["signal_to_noise"])
    sampled = intrinsic_action_dependence(
        wm, starts, actions=actions, samples=16, generator=torch.Generator().manual_seed(0)
    )
    assert sampled.intrinsic.shape == (8, 4, 16) and sampled.samples == 16
    assert sampled.summary()["sample_variance"] > 0
    summary = sampled.summary()
    assert summary["signal_to_noise"] == pytest.approx(summary["action_variance"] / summary["sample_variance"])
    beyond = summary["action_variance"] - summary["sample_variance"] / 16
    assert summary["action_variance_beyond_noise"] == pytest.approx(beyond)
    assert mean.summary()["action_variance_beyond_noise"] == mean.summary()["action_variance"]
    assert torch.allclose(sampled.signal_to_noise, sampled.action_variance / sampled.sample_variance)


@pytest.mark.parametrize("kind", list(KINDS))
def test_mean_form_matches_a_hand_computed_step(kind):
    wm = world_model(kind)
    starts, actions = start_states(wm, 1), random_actions(2)
    result = intrinsic_action_dependence(wm, starts, actions=actions, reduce="mean")
    trunk, plan = wm.trunk, wm.plan
    state = (starts["stoch"], starts["deter"])

    def mean_feature(rssm, stats, deter):
        if rssm.stoch_type == "gaussian":
            z = stats[0]  # loc
        else:
            z = stats[0].softmax(-1).flatten(-2)  # class probabilities
        return torch.cat([z, deter], -1)

    with torch.no_grad():
        feature = torch.cat(state, -1)
        code = wm.behavior_head.net(feature).argmax(-1)
        latent = wm.ban.codebook[code]  # a_bar = quantize(F_BC(s))
        plan_stats, (_, plan_deter) = plan.prior_step(state, latent)
        predicted = mean_feature(plan, plan_stats, plan_deter)
        for j in range(2):
            stats, (_, deter) = trunk.prior_step(state, actions[j : j + 1])
            nxt = mean_feature(trunk, stats, deter)
            expected = -torch.linalg.vector_norm(nxt - predicted, dim=-1)
            assert torch.allclose(result.intrinsic[0, j, 0], expected[0], atol=1e-5)
            assert torch.allclose(result.task_reward[0, j, 0], wm.reward_head(nxt)[0], atol=1e-5)
    values = result.intrinsic[0, :, 0]
    assert result.action_variance[0] == pytest.approx(float(values.var()), abs=1e-7)
    assert result.mean_intrinsic[0] == pytest.approx(float(values.mean()), abs=1e-6)


def test_leaves_inputs_parameters_and_generators_unchanged():
    wm = world_model("gaussian")
    starts = start_states(wm, 4)
    before = starts.clone()
    params = {k: v.clone() for k, v in wm.state_dict().items()}
    actions = random_actions(3)
    actions_before = actions.clone()
    rng = torch.get_rng_state()
    results = [
        intrinsic_action_dependence(wm, starts, actions=actions, generator=torch.Generator().manual_seed(5))
        for _ in range(2)
    ]
    assert torch.equal(torch.get_rng_state(), rng)  # a generator's draws leave the global generator alone
    assert torch.equal(results[0].intrinsic, results[1].intrinsic)  # and are reproducible
    assert (starts == before).all() and torch.equal(actions, actions_before)
    assert all(torch.equal(v, params[k]) for k, v in wm.state_dict().items())
    assert all(p.grad is None for p in wm.parameters()) and wm.training
    assert not results[0].intrinsic.requires_grad and not results[0].task_reward.requires_grad


def test_bad_input_names_the_argument_value_and_fix():
    wm = world_model("gaussian")
    starts = start_states(wm, 2)
    call = intrinsic_action_dependence
    with pytest.raises(ValueError, match=r"actions has shape \(4, 2\); expected \[A, 3\]"):
        call(wm, starts, actions=torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"actions has shape \(1, 3\); .*A >= 2"):
        call(wm, starts, actions=torch.zeros(1, 3))
    with pytest.raises(ValueError, match=r"starts has batch size \(0,\); pass at least one start state"):
        call(wm, starts[:0], actions=random_actions(2))
    with pytest.raises(ValueError, match=r"starts has stoch .*expected last dims"):
        call(
            wm, TensorDict(stoch=torch.zeros(2, 5), deter=torch.zeros(2, 16), batch_size=[2]), actions=random_actions(2)
        )
    with pytest.raises(ValueError, match=r"starts=Tensor; expected a TensorDict"):
        call(wm, torch.zeros(2, 20), actions=random_actions(2))
    with pytest.raises(ValueError, match=r"reduce='x'; expected 'sample' .* or 'mean'"):
        call(wm, starts, actions=random_actions(2), reduce="x")
    with pytest.raises(ValueError, match=r"samples=1; .*pass samples >= 2"):
        call(wm, starts, actions=random_actions(2), samples=1)


def test_figure(tmp_path):
    wm = world_model("gaussian")
    starts, actions = start_states(wm, 5), random_actions(3)
    results = {
        "sampled": intrinsic_action_dependence(wm, starts, actions=actions, samples=4),
        "prior means": intrinsic_action_dependence(wm, starts, actions=actions, reduce="mean"),
    }
    path = plot_intrinsic_action_dependence(results, tmp_path / "dependence.png", max_starts=3)
    assert path == tmp_path / "dependence.png" and path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(ValueError, match=r"results=\{\}; pass at least one named result"):
        plot_intrinsic_action_dependence({}, tmp_path / "empty.png")
