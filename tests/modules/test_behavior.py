"""Tests of the behaviour abstraction network (veorl_torchrl.modules.behavior)."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules import BehaviorAbstractionNet

B, T, E = 2, 5, 6


def test_identity_projection_shapes_and_pair_order():
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4, projection="identity")
    assert ban.code_dim == 2 * E
    assert ban.codebook.shape == (4, 2 * E)
    embed = torch.randn(B, T, E)
    out = ban(embed)
    assert out.batch_size == torch.Size([B, T - 1])
    for key in ("inputs", "quantized", "codes"):
        assert out[key].shape == (B, T - 1, 2 * E), key
    assert out["index"].shape == (B, T - 1)
    # pair t is [e_{t-1}, e_t] (previous frame first)
    for t in range(1, T):
        assert torch.equal(out["inputs"][:, t - 1], torch.cat([embed[:, t - 1], embed[:, t]], -1))
    assert torch.equal(ban.pair_inputs(embed), out["inputs"])


def test_mlp_projection_shapes():
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4, projection="mlp", code_dim=3, hidden_dim=8)
    assert ban.code_dim == 3
    assert ban.num_codes == 4
    out = ban(torch.randn(B, T, E))
    assert out["inputs"].shape == out["quantized"].shape == out["codes"].shape == (B, T - 1, 3)
    assert out["index"].shape == (B, T - 1)
    assert out["index"].min() >= 0 and out["index"].max() < 4


def test_mlp_projection_sees_pair_order():
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4, projection="mlp", code_dim=3, hidden_dim=8)
    embed = torch.randn(B, 2, E)
    forward = ban(embed)["inputs"]
    backward = ban(embed.flip(1))["inputs"]
    assert not torch.allclose(forward, backward)
    assert torch.allclose(forward, ban.project(torch.cat([embed[:, 0], embed[:, 1]], -1))[:, None])


def test_quantized_is_code_value_with_input_gradient():
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4, projection="mlp", code_dim=3, hidden_dim=8)
    embed = torch.randn(B, T, E, requires_grad=True)
    out = ban(embed)
    assert torch.allclose(out["quantized"], out["codes"], atol=1e-6)
    assert torch.allclose(out["codes"], ban.codebook[out["index"]])
    out["quantized"].sum().backward()
    assert embed.grad is not None and torch.count_nonzero(embed.grad) > 0


@pytest.mark.parametrize("steps", [0, 1])
def test_window_of_one_frame_raises(steps):
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4)
    with pytest.raises(ValueError, match="at least two frames"):
        ban(torch.randn(B, steps, E))
    with pytest.raises(ValueError, match="at least two frames"):
        ban.label(torch.randn(B, steps, E))


def test_wrong_embed_size_raises():
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4)
    with pytest.raises(ValueError, match=f"time, {E}"):
        ban(torch.randn(B, T, E + 1))


def test_bad_projection_raises():
    with pytest.raises(ValueError, match="identity"):
        BehaviorAbstractionNet(embed_dim=E, projection="conv")


@pytest.mark.parametrize("projection", ["identity", "mlp"])
def test_label_matches_forward_without_grad_or_tracking(projection):
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4, projection=projection, code_dim=3, hidden_dim=8)
    with torch.no_grad():  # spread the codes so several get used
        ban.codebook.copy_(torch.randn_like(ban.codebook))
    ban.train()
    embed = torch.randn(B, T, E, requires_grad=True)
    index = ban(embed)["index"]
    stats = {k: v.clone() for k, v in ban.quantizer.stats.items()}
    unused = ban.quantizer.unused_steps.clone()
    labels = ban.label(embed)
    assert torch.equal(labels, index)
    assert labels.shape == (B, T - 1)
    assert not labels.requires_grad
    assert ban.quantizer.stats.keys() == stats.keys()
    for key, value in stats.items():
        assert torch.equal(ban.quantizer.stats[key], value), key
    assert torch.equal(ban.quantizer.unused_steps, unused)
