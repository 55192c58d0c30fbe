"""code_rows: a gather with the gradients of the straight-through product ``w @ T``."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules.code_rows import code_rows


def _straight_through(seed=0, shape=(6, 5), codes=7):
    gen = torch.Generator().manual_seed(seed)
    logits = torch.randn(*shape, codes, generator=gen, requires_grad=True)
    probs = logits.softmax(-1)
    index = probs.argmax(-1)
    weights = torch.nn.functional.one_hot(index, codes).float() + (probs - probs.detach())
    return logits, weights, index


def test_values_and_gradients_equal_the_product():
    results = []
    for fn in (lambda w, i, t: w @ t, code_rows):
        logits, weights, index = _straight_through()
        table = torch.randn(7, 4, generator=torch.Generator().manual_seed(1), requires_grad=True)
        out = fn(weights, index, table)
        (out * torch.linspace(-2, 2, out.numel()).reshape(out.shape)).sum().backward()
        results.append((out.detach(), logits.grad, table.grad))
    for a, b in zip(*results, strict=True):
        torch.testing.assert_close(a, b)
    assert results[1][1].abs().sum() > 0  # the straight-through path reaches the logits


def test_no_gradient_where_none_is_asked():
    _, weights, index = _straight_through()
    table = torch.randn(7, 4)
    out = code_rows(weights.detach(), index, table)
    assert not out.requires_grad
    torch.testing.assert_close(out, table[index])


def test_mismatched_shapes_name_all_three():
    _, weights, index = _straight_through()
    with pytest.raises(ValueError, match=r"weights \(6, 5, 7\), index \(6, 5\) and table \(8, 4\)"):
        code_rows(weights, index, torch.randn(8, 4))


def test_result_may_be_modified_in_place():
    # _coded_forward adds its first layer's GEMM into these rows in place
    _, weights, index = _straight_through(shape=(2, 3))
    table = torch.randn(7, 4, requires_grad=True)
    out = code_rows(weights, index, table)
    out.add_(1.0).sum().backward()
    counts = torch.nn.functional.one_hot(index, 7).float().sum((0, 1))
    torch.testing.assert_close(table.grad, counts[:, None].expand(7, 4))
