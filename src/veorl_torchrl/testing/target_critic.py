"""The actor loss's slow critic read from outside the loss, for hand computations in tests."""

from __future__ import annotations

import torch

__all__ = ["TargetCritic"]


class TargetCritic:
    """``loss.critic`` run on ``loss.target_critic_params`` by ``torch.func.functional_call`` (not the loss's own
    parameter swap), with those params by name in :attr:`params` (the same tensors, not copies)."""

    def __init__(self, loss) -> None:
        self.critic, self.params = loss.critic, dict(loss.target_critic_params.flatten_keys(".").items())

    def __call__(self, *args, **kwargs):
        return torch.func.functional_call(self.critic, self.params, args, kwargs)
