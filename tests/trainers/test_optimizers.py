"""The trainer's optimizer: Adam, fused where torch has a kernel, with the same update as the default one."""

from __future__ import annotations

import torch
from torch import nn

from veorl_torchrl.trainers.optimizers import adam


def _fused(opt: torch.optim.Optimizer) -> bool:
    return bool(opt.param_groups[0]["fused"])


def test_adam_is_fused_on_cpu_and_steps_like_the_default_adam():
    torch.manual_seed(0)
    a = nn.Sequential(nn.Linear(6, 5), nn.ELU(), nn.Linear(5, 3))
    b = nn.Sequential(nn.Linear(6, 5), nn.ELU(), nn.Linear(5, 3))
    b.load_state_dict(a.state_dict())
    fused, default = adam(a.parameters(), 1e-2, eps=1e-5), torch.optim.Adam(b.parameters(), lr=1e-2, eps=1e-5)
    assert _fused(fused) and not default.param_groups[0]["fused"]
    assert fused.param_groups[0]["lr"] == 1e-2 and fused.param_groups[0]["eps"] == 1e-5
    x = torch.randn(8, 6)
    for _ in range(5):
        for net, opt in ((a, fused), (b, default)):
            opt.zero_grad()
            net(x).square().mean().backward()
            opt.step()
    torch.manual_seed(0)
    before = nn.Sequential(nn.Linear(6, 5), nn.ELU(), nn.Linear(5, 3))
    for p, q, r in zip(a.parameters(), b.parameters(), before.parameters(), strict=True):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
        assert not torch.equal(p, r)  # it did step


def test_adam_falls_back_to_the_default_where_there_is_no_fused_kernel():
    params = [nn.Parameter(torch.zeros(3, device="meta"))]
    assert not _fused(adam(params, 1e-3))
    assert not _fused(adam([nn.Parameter(torch.zeros(2)), nn.Parameter(torch.zeros(2, device="meta"))], 1e-3))
