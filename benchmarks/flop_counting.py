"""The benchmarks' FLOP counter: torch's ``FlopCounterMode``, also counting the in-place ``addmm_``.

VeoRL's latent-conditioned first layers add their GEMM into the gathered code-table rows in place
(``veorl_torchrl.modules.actor_critic._coded_forward``); torch's counter has no formula for ``aten.addmm_`` and
would leave those multiplies out.
"""

from __future__ import annotations

import torch
from torch.utils.flop_counter import FlopCounterMode


def _addmm_flop(self_shape, a_shape, b_shape, out_shape=None, **kwargs) -> int:
    """``self += a @ b``: the product's ``2 m k n`` (the same count torch gives ``addmm``)."""
    m, k = a_shape
    return 2 * m * k * b_shape[1]


def flop_counter() -> FlopCounterMode:
    """A silent ``FlopCounterMode`` that also counts ``aten.addmm_``."""
    return FlopCounterMode(display=False, custom_mapping={torch.ops.aten.addmm_: _addmm_flop})
