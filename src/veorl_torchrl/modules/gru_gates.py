"""The gate arithmetic of DreamerV2's GRU cell as one autograd node.

Given the (normalised) gate pre-activations ``parts = [reset, cand, update]`` (``[*, 3H]``) and the previous state
``h`` (``[*, H]``)::

    c  = tanh(sigmoid(reset) * cand)
    u  = sigmoid(update + update_bias)
    h' = u * c + (1 - u) * h            (= lerp(h, c, u))

Autograd on these ops records about ten nodes per step; their backward runs about fifteen kernels, each over a
fresh tensor, and a ``cat`` that reassembles the three gate gradients. Here the backward writes the three gate
gradients straight into one ``[*, 3H]`` tensor from what the forward kept (``sigmoid(reset)``, ``c``, ``u`` and
``c - h``), in about half the kernels. ``tanh(y)`` is evaluated as ``2 sigmoid(2y) - 1``: the same function
(absolute difference below 1e-6 in float32), which torch's CPU kernels compute about 1.8x faster than ``tanh`` on
``[800, 200]``. Under ``create_graph=True`` the backward recomputes the forward with plain differentiable ops, so
higher derivatives are exact; under ``torch.func`` transforms (``grad``, ``vmap``) the plain ops run instead.
Imagination runs two GRU cells per step (trunk and plan net), so this is on the behaviour update's hot path as well
as the world model's.
"""

from __future__ import annotations

import torch
from torch import Tensor

from veorl_torchrl.modules.functorch_state import functorch_active

__all__ = ["gru_gates"]


def _tanh(y: Tensor) -> Tensor:
    """``tanh(y) = 2 sigmoid(2y) - 1``, in a new tensor (not differentiable: sigmoid's output is changed in place)."""
    return torch.sigmoid(y * 2.0).mul_(2.0).sub_(1.0)


def _formula(parts: Tensor, h: Tensor, update_bias: float) -> tuple[Tensor, ...]:
    """The forward: ``h'`` and what the backward reads (``sigmoid(reset)``, ``c``, ``u``, ``c - h``)."""
    reset, cand, update = parts.chunk(3, -1)
    gate = torch.sigmoid(reset)
    y = gate * cand
    c = _tanh(y) if not torch.is_grad_enabled() else 2.0 * torch.sigmoid(2.0 * y) - 1.0
    u = torch.sigmoid(update + update_bias)
    diff = c - h
    return torch.addcmul(h, u, diff), gate, c, u, diff  # h' = h + u * (c - h)


class _GRUGates(torch.autograd.Function):
    @staticmethod
    def forward(ctx, parts: Tensor, h: Tensor, update_bias: float) -> Tensor:
        out, *kept = _formula(parts, h, update_bias)  # grad mode is off here: the fast tanh
        ctx.update_bias = update_bias
        ctx.save_for_backward(parts, h, *kept)
        return out

    @staticmethod
    def backward(ctx, grad: Tensor):
        parts, h, gate, c, u, diff = ctx.saved_tensors
        fused = not torch.is_grad_enabled()
        if not fused:  # create_graph: the same formulas on a recomputed forward, to any order
            _, gate, c, u, diff = _formula(parts, h, ctx.update_bias)
        return (*_backward(grad, parts, gate, c, u, diff, ctx.needs_input_grad, fused=fused), None)


def _backward(grad, parts, gate, c, u, diff, needs_input_grad, fused: bool) -> tuple[Tensor | None, Tensor | None]:
    """Gradients into ``parts`` and ``h``. ``fused``: write the three gate gradients straight into one tensor and
    reuse temporaries in place (not differentiable); otherwise plain differentiable ops."""
    cand = parts.chunk(3, -1)[1]
    grad_c = grad * u
    grad_h = grad - grad_c if needs_input_grad[1] else None
    if not needs_input_grad[0]:
        return None, grad_h
    if not fused:
        d_y = grad_c * (1.0 - c * c)  # dL/d(gate * cand)
        d_reset = d_y * cand * gate * (1.0 - gate)
        d_update = grad * diff * u * (1.0 - u)
        return torch.cat([d_reset, d_y * gate, d_update], -1), grad_h
    grad_parts = torch.empty(*grad.shape[:-1], 3 * grad.shape[-1], dtype=grad.dtype, device=grad.device)
    d_reset, d_cand, d_update = grad_parts.chunk(3, -1)
    d_y = torch.ops.aten.tanh_backward(grad_c, c)
    torch.mul(d_y, gate, out=d_cand)
    torch.ops.aten.sigmoid_backward.grad_input(d_y.mul_(cand), gate, grad_input=d_reset)
    torch.ops.aten.sigmoid_backward.grad_input(grad.mul(diff), u, grad_input=d_update)
    return grad_parts, grad_h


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
    parts, h = parts.to(dtype), h.to(dtype)
    if functorch_active():  # torch.func (grad, vmap, ...): the plain differentiable ops
        return _formula(parts, h, float(update_bias))[0]
    return _GRUGates.apply(parts, h, float(update_bias))
