"""gru_gates: DreamerV2's GRU gate arithmetic as one autograd node, against the plain formula."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules.gru_gates import gru_gates
from veorl_torchrl.modules.rssm import LayerNormGRUCell


def _formula(parts, h, update_bias):
    reset, cand, update = parts.chunk(3, -1)
    cand = torch.tanh(torch.sigmoid(reset) * cand)
    update = torch.sigmoid(update + update_bias)
    return update * cand + (1.0 - update) * h


def _inputs(dtype=torch.float32, rows=(5, 3), hidden=8, seed=0):
    gen = torch.Generator().manual_seed(seed)
    parts = (3 * torch.randn(*rows, 3 * hidden, generator=gen)).to(dtype).requires_grad_(True)
    h = torch.tanh(torch.randn(*rows, hidden, generator=gen)).to(dtype).requires_grad_(True)
    return parts, h


@pytest.mark.parametrize("update_bias", [0.0, -1.0])
def test_values_and_gradients_equal_the_formula(update_bias):
    results = []
    for fn in (_formula, gru_gates):
        parts, h = _inputs()
        out = fn(parts, h, update_bias)
        grad = torch.linspace(-2, 2, out.numel()).reshape(out.shape)
        out.backward(grad)
        results.append((out.detach(), parts.grad, h.grad))
    for ours, plain in zip(results[1], results[0], strict=True):
        torch.testing.assert_close(ours, plain, atol=2e-6, rtol=1e-5)
    # every gate gets a gradient
    reset, cand, update = results[1][1].chunk(3, -1)
    assert all(g.abs().sum() > 0 for g in (reset, cand, update))


def test_gradcheck_float64():
    parts, h = _inputs(torch.float64, rows=(4,), hidden=3)
    assert torch.autograd.gradcheck(lambda p, s: gru_gates(p, s, -1.0), (parts, h))


def test_gradient_only_where_asked():
    parts, h = _inputs()
    out = gru_gates(parts.detach(), h, -1.0)
    (grad_h,) = torch.autograd.grad(out.sum(), h)
    torch.testing.assert_close(grad_h, torch.autograd.grad(_formula(parts.detach(), h, -1.0).sum(), h)[0])
    out = gru_gates(parts, h.detach(), -1.0)
    (grad_parts,) = torch.autograd.grad(out.sum(), parts)
    torch.testing.assert_close(
        grad_parts, torch.autograd.grad(_formula(parts, h.detach(), -1.0).sum(), parts)[0], atol=2e-6, rtol=1e-5
    )
    assert not gru_gates(parts.detach(), h.detach()).requires_grad


def test_inputs_left_unchanged():
    parts, h = _inputs()
    before = parts.detach().clone(), h.detach().clone()
    gru_gates(parts, h, -1.0).sum().backward()
    assert torch.equal(parts.detach(), before[0]) and torch.equal(h.detach(), before[1])


def test_mixed_dtypes_promote():
    parts, h = _inputs()
    out = gru_gates(parts.detach().bfloat16(), h.detach(), -1.0)
    assert out.dtype == torch.float32


def test_shape_mismatch_names_both_shapes():
    with pytest.raises(ValueError, match=r"parts \(5, 3, 20\) and h \(5, 3, 8\)"):
        gru_gates(torch.zeros(5, 3, 20), torch.zeros(5, 3, 8))


def test_cell_uses_the_gates():
    cell = LayerNormGRUCell(6, 8)
    x, h = torch.randn(4, 6), torch.randn(4, 8)
    parts = cell.norm(cell.linear(torch.cat([x, h], -1)))
    torch.testing.assert_close(cell(x, h), _formula(parts, h, -1.0), atol=2e-6, rtol=1e-5)


def test_second_derivatives_are_exact():
    parts, h = _inputs(torch.float64, rows=(4,), hidden=3)
    assert torch.autograd.gradgradcheck(lambda p, s: gru_gates(p, s, -1.0), (parts, h))
    # a gradient penalty through a linear map in front of the gates (a case a once-differentiable backward would
    # get silently wrong)
    weight = torch.randn(9, 9, dtype=torch.float64, generator=torch.Generator().manual_seed(2))

    def penalty_grad(fn):
        (grad,) = torch.autograd.grad(fn(parts @ weight, h, -1.0).sum(), parts, create_graph=True)
        return torch.autograd.grad((grad**2).sum(), parts)[0]

    torch.testing.assert_close(penalty_grad(gru_gates), penalty_grad(_formula))


def test_torch_func_grad_and_vmap():
    parts, h = _inputs(torch.float64, rows=(5, 4), hidden=3)
    parts, h = parts.detach(), h.detach()

    def per_sample_grads(fn):
        return torch.func.vmap(torch.func.grad(lambda p, s: fn(p, s, -1.0).sum(), argnums=(0, 1)))(parts, h)

    for ours, plain in zip(per_sample_grads(gru_gates), per_sample_grads(_formula), strict=True):
        torch.testing.assert_close(ours, plain)
