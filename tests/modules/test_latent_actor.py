"""The latent-conditioned actor's action distributions, recomputed from its network's raw outputs."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic


@pytest.mark.parametrize("distribution", ["truncated_normal", "normal"])
def test_continuous_actor_mean_and_std_follow_the_reference_formula_on_the_bounds(distribution):
    """mean = low + (high - low) / 2 * (tanh(m) + 1), std = (high - low) / 2 * (2 sigmoid(s / 2) + min_std)."""
    low, high = torch.tensor([-2.0, 0.0]), torch.tensor([3.0, 0.5])
    actor = LatentActor(5, 3, 2, distribution=distribution, low=low, high=high, units=8, layers=2, min_std=0.2)
    features, latent = torch.randn(4, 5), torch.randn(4, 3)
    raw = actor.net(torch.cat([features, latent], -1))
    m, s = raw[:, :2], raw[:, 2:]
    half = (high - low) / 2
    mean = low + half * (torch.tanh(m) + 1)
    std = half * (2 * torch.sigmoid(s / 2) + 0.2)
    dist = actor(features, latent)
    loc, scale = (dist.base_dist.loc, dist.base_dist.scale) if distribution == "normal" else (dist.loc, dist.scale)
    torch.testing.assert_close(loc, mean)
    torch.testing.assert_close(scale, std)
    torch.testing.assert_close(actor.mode(dist), mean)
    if distribution == "truncated_normal":
        sample = dist.rsample((200,))
        assert (sample >= low).all() and (sample <= high).all()


def test_discrete_actor_logits_are_the_raw_outputs():
    actor = LatentActor(5, 3, 4, distribution="onehot", units=8, layers=2)
    features, latent = torch.randn(6, 5), torch.randn(6, 3)
    raw = actor.net(torch.cat([features, latent], -1))
    dist = actor(features, latent)
    torch.testing.assert_close(dist.logits, raw.log_softmax(-1))
    mode = actor.mode(dist)
    torch.testing.assert_close(mode.argmax(-1), raw.argmax(-1))


def test_actor_and_critic_read_features_then_latent_and_detach_them():
    actor = LatentActor(5, 3, 2, units=8, layers=2)
    critic = LatentCritic(5, 3, units=8, layers=2)
    features = torch.randn(4, 5, requires_grad=True)
    latent = torch.randn(4, 3, requires_grad=True)
    torch.testing.assert_close(critic(features, latent), critic.net(torch.cat([features, latent], -1)).squeeze(-1))
    value = critic(features, latent).sum() + actor(features, latent).rsample().sum()
    assert all(g is None for g in torch.autograd.grad(value, [features, latent], allow_unused=True))
    attached = critic(features, latent, detach_input=False).sum()
    grads = torch.autograd.grad(attached, [features, latent])
    assert all(g.abs().sum() > 0 for g in grads)
