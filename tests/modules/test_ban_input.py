"""The BAN's frame-pair input (BehaviorAbstractionNet ``inputs``, ``make_world_model(ban_input=...)``)."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules import BehaviorAbstractionNet
from veorl_torchrl.testing.tiny_models import tiny_world_model

B, T, E = 2, 5, 6


def test_pair_is_the_default_and_the_concatenation():
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4)
    assert ban.inputs == "pair"
    embed = torch.randn(B, T, E)
    got = ban.pair_inputs(embed)
    for t in range(1, T):
        torch.testing.assert_close(got[:, t - 1], torch.cat([embed[:, t - 1], embed[:, t]], -1), rtol=0, atol=0)


def test_difference_input_is_the_previous_embedding_then_the_change():
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4, inputs="difference")
    embed = torch.randn(B, T, E)
    got = ban.pair_inputs(embed)
    assert got.shape == (B, T - 1, 2 * E)
    for t in range(1, T):
        expected = torch.cat([embed[:, t - 1], embed[:, t] - embed[:, t - 1]], -1)
        torch.testing.assert_close(got[:, t - 1], expected, rtol=0, atol=0)
    # a still transition has a zero second half; the pair form would repeat e_{t-1} there
    still = embed[:, :1].expand(B, T, E)
    assert torch.count_nonzero(ban.pair_inputs(still)[..., E:]) == 0


@pytest.mark.parametrize("projection", ["identity", "mlp"])
def test_difference_reaches_the_quantizer_and_the_labels(projection):
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4, projection=projection, code_dim=3, inputs="difference")
    ban.quantizer.codebook.data.normal_()
    embed = torch.randn(B, T, E)
    out = ban(embed)
    torch.testing.assert_close(out["inputs"], ban.project(ban.pair_inputs(embed)), rtol=0, atol=0)
    assert torch.equal(ban.label(embed), out["index"])
    pair = BehaviorAbstractionNet(embed_dim=E, num_codes=4, projection=projection, code_dim=3)
    pair.load_state_dict(ban.state_dict())  # same weights: only the input form differs
    assert not torch.allclose(pair(embed)["inputs"], out["inputs"])


def test_gradient_of_the_difference_input_reaches_both_frames():
    ban = BehaviorAbstractionNet(embed_dim=E, num_codes=4, projection="mlp", code_dim=3, inputs="difference")
    embed = torch.randn(1, 2, E, requires_grad=True)
    (grad,) = torch.autograd.grad(ban(embed)["quantized"].pow(2).sum(), embed)
    assert torch.count_nonzero(grad[0, 0]) > 0 and torch.count_nonzero(grad[0, 1]) > 0


def test_bad_input_form_names_the_value_and_the_choices():
    with pytest.raises(ValueError, match=r"inputs='delta'; expected one of \['pair', 'difference'\]"):
        BehaviorAbstractionNet(embed_dim=E, num_codes=4, inputs="delta")


def test_make_world_model_passes_the_input_form_and_restart_settings():
    wm = tiny_world_model(2, ban_input="difference", code_restart="ema", code_usage_decay=0.9,
                          code_usage_threshold=0.2, code_restart_interval=7, codebook_kmeans_init=True)  # fmt: skip
    assert wm.ban.inputs == "difference"
    vq = wm.ban.quantizer
    assert (vq.restart, vq.usage_decay, vq.usage_threshold, vq.restart_interval, vq.kmeans_init) == (
        "ema",
        0.9,
        0.2,
        7,
        True,
    )
    default = tiny_world_model(2)
    assert default.ban.inputs == "pair" and default.ban.quantizer.restart == "steps"
    assert not default.ban.quantizer.kmeans_init
