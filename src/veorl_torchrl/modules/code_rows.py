"""Rows of a per-code table picked by straight-through one-hot weights, as a gather (not public API).

A latent behaviour is a codebook row picked by straight-through weights ``w = one_hot(index) + (p - sg(p))``, so
any linear map of it is a row of a per-code table ``T`` (``[K, units]``): ``w @ T``. In value ``w`` is exactly the
one-hot of ``index`` (``p - sg(p)`` is exactly zero), so the product is the gather ``T[index]``; its gradients are
those of the product: ``dL/dw = g @ T^T`` (the straight-through path into the probabilities) and
``dL/dT = one_hot^T @ g`` (an index-add). The gather skips a ``[rows, K] x [K, units]`` GEMM with a thin inner
dimension (``K`` = 50 codes), which is slow per FLOP on CPU.
"""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["code_rows"]


class _CodeRows(torch.autograd.Function):
    @staticmethod
    def forward(weights: Tensor, index: Tensor, table: Tensor) -> Tensor:
        return torch.nn.functional.embedding(index, table)

    @staticmethod
    def setup_context(ctx, inputs, output) -> None:
        _, index, table = inputs
        ctx.save_for_backward(index, table)

    @staticmethod
    def backward(ctx, grad: Tensor):
        index, table = ctx.saved_tensors
        grad_weights = grad_table = None
        if ctx.needs_input_grad[0]:
            grad_weights = grad @ table.t().to(grad.dtype)
        if ctx.needs_input_grad[2]:
            flat = grad.reshape(-1, grad.shape[-1]).to(table.dtype)
            grad_table = torch.zeros_like(table).index_add_(0, index.reshape(-1), flat)
        return grad_weights, None, grad_table


def code_rows(weights: Tensor, index: Tensor, table: Tensor) -> Tensor:
    """``weights @ table`` for straight-through one-hot ``weights`` (``[*, K]``, in value exactly
    ``one_hot(index, K)``), computed as ``table[index]`` with the product's gradients. Returns ``[*, units]``."""
    if weights.shape[:-1] != index.shape or weights.shape[-1] != table.shape[0]:
        raise ValueError(
            f"code_rows: weights {tuple(weights.shape)}, index {tuple(index.shape)} and table {tuple(table.shape)} "
            "do not match; expected weights [*, K], index [*] and table [K, units]."
        )
    return _CodeRows.apply(weights, index, table)
