"""Row-blocked evaluation: the same values and gradients as one pass, in blocks only where it applies."""

from __future__ import annotations

import pytest
import torch

from veorl_torchrl.modules import MLP
from veorl_torchrl.modules.row_blocks import row_blocked


def _grads(net, x):
    net.zero_grad()
    x.grad = None
    out = net(x)
    (out * torch.linspace(-1, 1, out.numel()).reshape(out.shape)).sum().backward()
    return out.detach(), x.grad.clone(), [p.grad.clone() for p in net.parameters()]


def test_blocked_mlp_matches_one_pass_in_values_and_gradients(monkeypatch):
    import veorl_torchrl.modules.row_blocks as row_blocks

    torch.manual_seed(0)
    net = MLP(6, 2, hidden=16, num_layers=3)
    x = torch.randn(5, 23, 6, requires_grad=True)  # 115 rows
    monkeypatch.setattr(row_blocks, "CPU_ROW_BLOCK", 10**9)
    whole = _grads(net, x)
    calls = []
    monkeypatch.setattr(row_blocks, "CPU_ROW_BLOCK", 16)
    handle = net.net[0].register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    blocked = _grads(net, x)
    handle.remove()
    assert calls == [16] * 7 + [3]  # 115 rows in blocks of 16, not one pass
    torch.testing.assert_close(blocked[0], whole[0])
    torch.testing.assert_close(blocked[1], whole[1])
    for a, b in zip(blocked[2], whole[2], strict=True):
        torch.testing.assert_close(a, b)


def test_row_blocked_passes_through_small_inputs_and_mismatched_batches():
    seen = []

    def fn(*xs):
        seen.append(tuple(x.shape for x in xs))
        return xs[0][..., :1] * 2

    x = torch.randn(3, 4, 5)
    out = row_blocked(fn, x, block=8)  # 12 rows < 2 * 8: one call, shape kept
    assert seen == [((3, 4, 5),)] and out.shape == (3, 4, 1)
    seen.clear()
    row_blocked(fn, torch.randn(40, 5), torch.randn(5), block=8)  # the second input broadcasts: not blocked
    assert seen == [((40, 5), (5,))]
    seen.clear()
    out = row_blocked(fn, torch.randn(2, 20, 5), torch.randn(2, 20, 3), block=8)
    assert [s[0][0] for s in seen] == [8, 8, 8, 8, 8] and out.shape == (2, 20, 1)


@pytest.mark.parametrize(
    ("activation", "inplace"),
    [(torch.nn.ELU, True), (torch.nn.ReLU, True), (torch.nn.SiLU, False), (torch.nn.Tanh, None)],
)
def test_mlp_builds_elu_and_relu_in_place_and_nothing_else(activation, inplace):
    net = MLP(4, 1, hidden=8, num_layers=2, activation=activation)
    acts = [m for m in net.modules() if isinstance(m, activation)]
    assert len(acts) == 2
    assert all(getattr(a, "inplace", None) is inplace for a in acts)
    x = torch.randn(10, 4, requires_grad=True)
    net(x).sum().backward()  # in place on the Linear outputs is legal for autograd
    assert x.grad is not None
