"""Whether a ``torch.func`` transform (``grad``, ``vmap``, ``jacrev``, ...) is running.

VeoRL's hand-written autograd Functions (the GRU gates, the intrinsic-reward distance) are fast paths for plain
autograd. Under a ``torch.func`` transform they step aside and the same maths runs as plain differentiable ops,
which every transform supports.
"""

from __future__ import annotations

import torch

__all__ = ["functorch_active"]

# torch's own check (private; present in torch 2.x). Without it, assume no transform: a custom Function under a
# transform then fails loudly rather than computing something wrong.
_ACTIVE = getattr(torch._C, "_are_functorch_transforms_active", None)


def functorch_active() -> bool:
    """True while a ``torch.func`` transform is active."""
    return bool(_ACTIVE()) if _ACTIVE is not None else False
