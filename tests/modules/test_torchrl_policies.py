"""The latent actor as a TorchRL ProbabilisticActor and the critic as a ValueOperator: same parameters, same
distributions, TorchRL's exploration types."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import ProbabilisticActor, ValueOperator

from veorl_torchrl.modules import make_latent_actor_policy, make_latent_value_operator
from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic

STOCH, DETER, CODE, ACTIONS = 2, 3, 4, 2
DISTRIBUTIONS = ["truncated_normal", "normal", "onehot"]


def _batch(seed: int = 0, n: int = 6) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    return TensorDict(
        stoch=torch.randn(n, STOCH, generator=gen),
        deter=torch.randn(n, DETER, generator=gen),
        latent_behavior=torch.randn(n, CODE, generator=gen),
        batch_size=[n],
    )


def _actor(distribution: str, **kwargs) -> LatentActor:
    torch.manual_seed(0)
    bounds = {} if distribution == "onehot" else {"low": torch.tensor([-2.0, 0.0]), "high": torch.tensor([1.0, 0.5])}
    return LatentActor(STOCH + DETER, CODE, ACTIONS, distribution=distribution, units=8, layers=2, **bounds, **kwargs)


def _raw_dist(actor: LatentActor, td: TensorDict):
    return actor(torch.cat([td["stoch"], td["deter"]], -1), td["latent_behavior"])


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
def test_policy_is_a_probabilistic_actor_sharing_the_actor_parameters(distribution):
    actor = _actor(distribution)
    policy = make_latent_actor_policy(actor)
    assert isinstance(policy, ProbabilisticActor)
    assert {id(p) for p in policy.parameters()} == {id(p) for p in actor.parameters()}
    assert policy.in_keys == ["stoch", "deter", "latent_behavior"]
    td, param = _batch(), "logits" if distribution == "onehot" else "loc"
    before = policy(td.clone())[param]
    with torch.no_grad():
        actor.net.net[-1].weight.neg_()  # the policy sees the actor's weights, not a copy
    after = policy(td.clone())[param]
    assert (before - after).abs().min() > 0


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
def test_deterministic_gives_the_actor_mode(distribution):
    actor = _actor(distribution)
    policy = make_latent_actor_policy(actor)
    td = _batch()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        first, second = policy(td.clone()), policy(td.clone())
    expected = actor.mode(_raw_dist(actor, td))
    torch.testing.assert_close(first["action"], expected, rtol=0, atol=0)
    torch.testing.assert_close(second["action"], first["action"], rtol=0, atol=0)


@pytest.mark.parametrize("distribution", DISTRIBUTIONS)
def test_random_samples_and_writes_the_log_prob(distribution):
    actor = _actor(distribution)
    policy = make_latent_actor_policy(actor)
    td = _batch(n=64)
    with set_exploration_type(ExplorationType.RANDOM):
        out = policy(td.clone())
        again = policy(td.clone())
    action = out["action"]
    assert action.dtype == torch.float32 and action.shape == (64, ACTIONS)
    assert not torch.equal(action, again["action"])  # a draw, not the mode
    dist = _raw_dist(actor, td)
    torch.testing.assert_close(out[policy.log_prob_key], dist.log_prob(action))
    if distribution == "truncated_normal":
        assert (action >= actor.low).all() and (action <= actor.high).all()
    if distribution == "onehot":
        torch.testing.assert_close(action.detach(), torch.nn.functional.one_hot(action.argmax(-1), ACTIONS).float())
    action.sum().backward()  # reparameterised (straight-through for one-hot): the actor gets a gradient
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in actor.parameters())


@pytest.mark.parametrize("distribution", ["truncated_normal", "normal"])
def test_get_dist_is_the_actor_distribution(distribution):
    actor = _actor(distribution)
    policy = make_latent_actor_policy(actor)
    td = _batch()
    ours, raw = policy.get_dist(td.clone()), _raw_dist(actor, td)
    torch.testing.assert_close(ours.mean, raw.mean)
    torch.testing.assert_close(ours.variance, raw.variance)
    with set_exploration_type(ExplorationType.MEAN):  # MEAN stays the distribution's own mean
        torch.testing.assert_close(policy(td.clone())["action"], raw.mean)


def test_policy_on_features_and_without_latent():
    actor = _actor("truncated_normal", use_latent=False)
    policy = make_latent_actor_policy(actor, state_keys="feature", latent_key=None, action_key=("next", "act"))
    assert policy.in_keys == ["feature"]
    features = torch.randn(5, STOCH + DETER)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy(TensorDict(feature=features, batch_size=[5]))
    torch.testing.assert_close(out["next", "act"], actor.mode(actor(features)), rtol=0, atol=0)
    with pytest.raises(ValueError, match="latent_key=None but the module was built with use_latent=True"):
        make_latent_actor_policy(_actor("normal"), latent_key=None)
    with pytest.raises(ValueError, match=r"state_keys=\[\]"):
        make_latent_actor_policy(actor, state_keys=[])


def test_value_operator_shares_the_critic_and_writes_state_value():
    torch.manual_seed(0)
    critic = LatentCritic(STOCH + DETER, CODE, units=8, layers=2)
    value = make_latent_value_operator(critic)
    assert isinstance(value, ValueOperator)
    assert {id(p) for p in value.parameters()} == {id(p) for p in critic.parameters()}
    td = _batch()
    out = value(td.clone())["state_value"]
    assert out.shape == (6, 1)
    expected = critic(torch.cat([td["stoch"], td["deter"]], -1), td["latent_behavior"])
    torch.testing.assert_close(out.squeeze(-1), expected, rtol=0, atol=0)
    with torch.no_grad():
        critic.net.net[-1].bias.add_(1.0)
    torch.testing.assert_close(value(td.clone())["state_value"], out + 1.0)
    plain = LatentCritic(STOCH + DETER, CODE, units=8, layers=2, use_latent=False)
    only_state = make_latent_value_operator(plain, latent_key=None, out_key="v")
    assert only_state.in_keys == ["stoch", "deter"] and only_state(td.clone())["v"].shape == (6, 1)
