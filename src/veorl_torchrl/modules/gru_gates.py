"""The gate arithmetic of DreamerV2's GRU cell as one autograd node.

Given the (normalised) gate pre-activations ``parts = [reset, cand, update]`` (``[*, 3H]``) and the previous state
``h`` (``[*, H]``)::

    c  = tanh(sigmoid(reset) * cand)
    u  = sigmoid(update + update_bias)
    h' = u * c + (1 - u) * h            (= lerp(h, c, u))

Autograd on these ops records about ten nodes per step; their backward runs about fifteen kernels, each over a
fresh tensor, and a ``cat`` that reassembles the three gate gradients. Here the backward writes the three gate
gradients straight into one ``[*, 3H]`` tensor from what the forward kept (``sigmoid(reset)``, ``cand``, ``c``,
``u`` and ``c - h``), in about half the kernels. ``tanh(y)`` is evaluated as ``2 sigmoid(2y) - 1``: the same
function (absolute difference below 1e-6 in float32), which torch's CPU kernels compute several times faster than
``tanh``. Imagination runs two GRU cells per step (trunk and plan net), so this is on the behaviour update's hot
path as well as the world model's.
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.autograd.function import once_differentiable

__all__ = ["gru_gates"]


def _tanh(y: Tensor) -> Tensor:
    """``tanh(y) = 2 sigmoid(2y) - 1``, in a new tensor."""
    return torch.sigmoid(y * 2.0).mul_(2.0).sub_(1.0)


class _GRUGates(torch.autograd.Function):
    @staticmethod
    def forward(ctx, parts: Tensor, h: Tensor, update_bias: float) -> Tensor:
        reset, cand, update = parts.chunk(3, -1)
        gate = torch.sigmoid(reset)
        c = _tanh(gate * cand)
        u = torch.sigmoid(update + update_bias) if update_bias else torch.sigmoid(update)
        diff = c - h
        ctx.save_for_backward(gate, cand, c, u, diff)
        return torch.addcmul(h, u, diff)  # h + u * (c - h)

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: Tensor):
        gate, cand, c, u, diff = ctx.saved_tensors
        grad_parts = grad_h = None
        grad_c = grad * u
        if ctx.needs_input_grad[1]:
            grad_h = grad - grad_c
        if ctx.needs_input_grad[0]:
            grad_parts = torch.empty(*grad.shape[:-1], 3 * grad.shape[-1], dtype=grad.dtype, device=grad.device)
            d_reset, d_cand, d_update = grad_parts.chunk(3, -1)
            d_y = torch.ops.aten.tanh_backward(grad_c, c)  # dL/d(gate * cand)
            torch.mul(d_y, gate, out=d_cand)
            torch.ops.aten.sigmoid_backward.grad_input(d_y.mul_(cand), gate, grad_input=d_reset)
            torch.ops.aten.sigmoid_backward.grad_input(grad.mul(diff), u, grad_input=d_update)
        return grad_parts, grad_h, None


def gru_gates(parts: Tensor, h: Tensor, update_bias: float = 0.0) -> Tensor:
    """``h' = u * tanh(sigmoid(reset) * cand) + (1 - u) * h`` with ``u = sigmoid(update + update_bias)``, for
    ``parts = [reset, cand, update]`` of shape ``[*, 3H]`` and ``h`` of shape ``[*, H]``. Returns ``[*, H]`` in
    the promoted dtype of the two (under bf16 autocast the gates may be bf16 and the state float32)."""
    if parts.shape[-1] != 3 * h.shape[-1] or parts.shape[:-1] != h.shape[:-1]:
        raise ValueError(
            f"gru_gates: parts {tuple(parts.shape)} and h {tuple(h.shape)} do not match; expected parts [*, 3H] "
            "and h [*, H] with the same leading dims."
        )
    dtype = torch.promote_types(parts.dtype, h.dtype)
    return _GRUGates.apply(parts.to(dtype), h.to(dtype), float(update_bias))
