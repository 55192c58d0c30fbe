"""Tests of the vector quantizer (veorl_torchrl.modules.quantizer)."""

from __future__ import annotations

import math

import pytest
import torch

from veorl_torchrl.modules import VectorQuantizer


def test_index_is_the_brute_force_nearest_code():
    vq = VectorQuantizer(num_codes=7, code_dim=3, init_scale=1.0)
    inputs = torch.randn(2, 5, 3)
    out = vq(inputs)
    assert out.index.shape == (2, 5) and out.index.dtype == torch.long
    dist = ((inputs[..., None, :] - vq.codebook.detach()) ** 2).sum(-1)  # [2, 5, K]
    assert torch.equal(out.index, dist.argmin(-1))
    assert torch.equal(vq.nearest(inputs), out.index)
    assert torch.equal(out.codes, vq.codebook[out.index])


def test_straight_through_output():
    vq = VectorQuantizer(num_codes=5, code_dim=4, init_scale=1.0)
    inputs = torch.randn(6, 4, requires_grad=True)
    out = vq(inputs)
    assert torch.allclose(out.quantized, out.codes, atol=1e-6)
    (grad,) = torch.autograd.grad(out.quantized.sum(), inputs)
    assert torch.equal(grad, torch.ones_like(inputs))
    # the quantized output carries no gradient to the codebook; the codes do
    (book_grad,) = torch.autograd.grad(out.quantized.sum(), vq.codebook, allow_unused=True)
    assert book_grad is None or torch.count_nonzero(book_grad) == 0
    (book_grad,) = torch.autograd.grad(out.codes.sum(), vq.codebook)
    assert torch.count_nonzero(book_grad) > 0


def test_default_init_scale_is_one_over_num_codes():
    vq = VectorQuantizer(num_codes=50, code_dim=8)
    assert vq.codebook.abs().max().item() <= 1.0 / 50


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match="at least 2"):
        VectorQuantizer(num_codes=1, code_dim=3)
    with pytest.raises(ValueError, match="code_dim"):
        VectorQuantizer(num_codes=4, code_dim=0)
    with pytest.raises(ValueError, match="dead_code_steps"):
        VectorQuantizer(num_codes=4, code_dim=2, dead_code_steps=-1)
    with pytest.raises(ValueError, match="size 3"):
        VectorQuantizer(num_codes=4, code_dim=3)(torch.zeros(2, 4))


def test_usage_stats_perplexity():
    vq = VectorQuantizer(num_codes=6, code_dim=2)
    uniform = vq.usage_stats(torch.arange(6).repeat(3))
    assert uniform["perplexity"].item() == pytest.approx(6.0, rel=1e-5)
    assert uniform["codes_in_use"].item() == 6
    single = vq.usage_stats(torch.full((10,), 2))
    assert single["perplexity"].item() == pytest.approx(1.0, rel=1e-6)
    assert single["codes_in_use"].item() == 1
    half = vq.usage_stats(torch.tensor([0, 1, 0, 1]))
    assert half["perplexity"].item() == pytest.approx(2.0, rel=1e-5)
    assert math.isfinite(vq.usage_stats(torch.zeros(0, dtype=torch.long))["perplexity"].item())


def test_training_call_records_stats_eval_call_does_not():
    vq = VectorQuantizer(num_codes=4, code_dim=2, init_scale=1.0)
    vq.eval()
    vq(torch.randn(8, 2))
    assert vq.stats == {}
    vq.train()
    vq(torch.randn(8, 2))
    assert set(vq.stats) == {"perplexity", "codes_in_use", "dead_codes", "restarts"}


def _far_code_quantizer(dead_code_steps):
    vq = VectorQuantizer(num_codes=3, code_dim=2, dead_code_steps=dead_code_steps)
    with torch.no_grad():
        vq.codebook.copy_(torch.tensor([[0.0, 0.0], [1.0, 1.0], [100.0, 100.0]]))
    return vq


def _near_inputs():
    # half the inputs near code 0, half near code 1: code 2 is never the nearest
    noise = 0.05 * torch.randn(16, 2)
    return torch.cat([noise[:8], noise[8:] + 1.0])


def test_dead_code_is_restarted_after_dead_code_steps_training_calls():
    vq = _far_code_quantizer(dead_code_steps=2)
    vq.train()
    inputs = _near_inputs()
    far = torch.tensor([100.0, 100.0])
    for call in range(2):
        out = vq(inputs)
        assert not (out.index == 2).any()
        assert (out.index == 0).any() and (out.index == 1).any()
        assert torch.equal(vq.codebook.detach()[2], far), call  # not yet dead
        assert vq.restarts.item() == 0
    assert vq.unused_steps[2].item() == 2
    assert vq.stats["dead_codes"].item() == 1
    vq(inputs)  # unused for two calls: re-initialised from the batch at the start of this call
    assert not torch.equal(vq.codebook.detach()[2], far)
    assert vq.codebook.detach()[2].abs().max().item() < 2.0  # now near the inputs
    assert vq.restarts.item() == 1
    assert vq.stats["restarts"].item() == 1


def test_no_restarts_in_eval_mode_or_when_disabled():
    vq = _far_code_quantizer(dead_code_steps=2)
    vq.eval()
    inputs = _near_inputs()
    before = vq.codebook.detach().clone()
    for _ in range(5):
        vq(inputs)
    assert torch.equal(vq.codebook.detach(), before)
    assert vq.restarts.item() == 0
    assert vq.unused_steps.eq(0).all()

    off = _far_code_quantizer(dead_code_steps=0)
    off.train()
    before = off.codebook.detach().clone()
    for _ in range(5):
        off(inputs)
    assert torch.equal(off.codebook.detach(), before)
    assert off.restarts.item() == 0
    assert off.stats["dead_codes"].item() == 1  # reported, never restarted


def test_quantized_value_is_exactly_the_code_under_bf16():
    vq = VectorQuantizer(num_codes=4, code_dim=64)
    inputs = (torch.rand(10, 64) * 8).bfloat16().requires_grad_()
    out = vq(inputs)
    assert torch.equal(out.quantized, vq.codebook.detach()[out.index].bfloat16())
    out.quantized.float().sum().backward()
    assert torch.equal(inputs.grad, torch.ones_like(inputs.grad))
