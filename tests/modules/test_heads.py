"""Tests of the reward, discount and behaviour-cloning heads (veorl_torchrl.modules.heads)."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules import BehaviorCloningHead, DiscountHead, RewardHead

F, K, D = 10, 5, 3


def test_reward_and_discount_heads_squeeze_last_dim():
    x = torch.randn(2, 4, F)
    assert RewardHead(F, hidden=8).forward(x).shape == (2, 4)
    assert DiscountHead(F, hidden=8).forward(x).shape == (2, 4)


def test_categorical_latent_behavior_is_codebook_of_argmax():
    head = BehaviorCloningHead(F, num_codes=K, code_dim=D, mode="categorical")
    codebook = torch.randn(K, D)
    features = torch.randn(2, 4, F)
    assert head(features).shape == (2, 4, K)
    vector, index = head.latent_behavior(features, codebook)
    assert vector.shape == (2, 4, D) and index.shape == (2, 4)
    assert torch.equal(index, head(features).argmax(-1))
    assert torch.allclose(vector, codebook[index], atol=1e-6)


def test_categorical_latent_behavior_trains_the_head():
    head = BehaviorCloningHead(F, num_codes=K, code_dim=D, mode="categorical", hidden=8)
    codebook = torch.randn(K, D)
    vector, _ = head.latent_behavior(torch.randn(3, F), codebook)
    (vector * torch.randn_like(vector)).sum().backward()
    for name, p in head.named_parameters():
        assert p.grad is not None and torch.count_nonzero(p.grad) > 0, name


def test_regression_latent_behavior_snaps_to_nearest_code():
    head = BehaviorCloningHead(F, num_codes=K, code_dim=D, mode="regression", hidden=8)
    codebook = torch.randn(K, D)
    features = torch.randn(2, 4, F)
    pred = head(features)
    assert pred.shape == (2, 4, D)
    vector, index = head.latent_behavior(features, codebook)
    brute = ((pred.detach()[..., None, :] - codebook) ** 2).sum(-1).argmin(-1)
    assert torch.equal(index, brute)
    assert torch.allclose(vector, codebook[brute], atol=1e-6)
    # straight-through: the head still gets a gradient
    (vector * torch.randn_like(vector)).sum().backward()
    assert all(p.grad is not None and torch.count_nonzero(p.grad) > 0 for p in head.parameters())


def test_default_hidden_is_half_the_features():
    head = BehaviorCloningHead(F, num_codes=K, code_dim=D)
    assert head.net[0].out_features == F // 2


def test_bad_mode_raises():
    with pytest.raises(ValueError, match="categorical"):
        BehaviorCloningHead(F, num_codes=K, code_dim=D, mode="softmax")
