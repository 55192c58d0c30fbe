"""Prediction heads on model features: reward, discount, and the behaviour-cloning head F_BC.

Reference: VeoRL paper Section 3.2, Eq. 2 (reward head of the trunk net, F_BC of the plan net).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn

from veorl_torchrl.modules.encoders import MLP

__all__ = ["BehaviorCloningHead", "DiscountHead", "RewardHead"]


class RewardHead(MLP):
    """Mean of a unit-variance Gaussian reward: ``[*, F] -> [*]`` (2 x 400 ELU layers by default)."""

    def __init__(self, in_features: int, *, hidden: int = 400, num_layers: int = 2) -> None:
        super().__init__(in_features, 1, hidden=hidden, num_layers=num_layers)

    def forward(self, features: Tensor) -> Tensor:
        return super().forward(features).squeeze(-1)


class DiscountHead(MLP):
    """Bernoulli logits of the discount (continuation) flag: ``[*, F] -> [*]`` (3 x 400 ELU layers)."""

    def __init__(self, in_features: int, *, hidden: int = 400, num_layers: int = 3) -> None:
        super().__init__(in_features, 1, hidden=hidden, num_layers=num_layers)

    def forward(self, features: Tensor) -> Tensor:
        return super().forward(features).squeeze(-1)


class BehaviorCloningHead(nn.Module):
    """F_BC: predicts the latent behaviour from a plan-net state (paper Eq. 2, ``a_bar_t = F_BC(s_bar_t)``).

    Args:
        in_features: size of the model features.
        num_codes: number of latent behaviours ``K``.
        code_dim: size of a latent-behaviour vector.
        mode: ``"categorical"`` (the paper: logits over the ``K`` codes, trained with ``-ln p``) or
            ``"regression"`` (the reference code: regress the code vector with MSE, then snap to the nearest
            code).
        hidden: hidden width; None gives the reference code's ``in_features // 2``.

    The network is ``Linear(F -> hidden)``, ReLU, ``Linear(hidden -> K or code_dim)``.
    """

    def __init__(
        self,
        in_features: int,
        *,
        num_codes: int,
        code_dim: int,
        mode: Literal["categorical", "regression"] = "categorical",
        hidden: int | None = None,
    ) -> None:
        super().__init__()
        if mode not in ("categorical", "regression"):
            raise ValueError(f"BehaviorCloningHead: mode={mode!r}; expected one of ['categorical', 'regression'].")
        self.mode, self.num_codes, self.code_dim = mode, num_codes, code_dim
        hidden = max(in_features // 2, 1) if hidden is None else hidden
        out = num_codes if mode == "categorical" else code_dim
        self.net = nn.Sequential(nn.Linear(in_features, hidden), nn.ReLU(), nn.Linear(hidden, out))

    def forward(self, features: Tensor) -> Tensor:
        """Logits ``[*, K]`` (categorical) or a predicted code vector ``[*, code_dim]`` (regression)."""
        return self.net(features)

    def latent_behavior(self, features: Tensor, codebook: Tensor) -> tuple[Tensor, Tensor]:
        """Latent behaviour for acting and imagination: ``(vector [*, code_dim], index [*])``.

        Categorical: the most likely code, with straight-through gradients through the softmax.
        Regression: the code nearest to the prediction, with straight-through gradients.
        """
        out = self.net(features)
        if self.mode == "categorical":
            probs = out.float().softmax(-1)
            index = probs.argmax(-1)
            one_hot = nn.functional.one_hot(index, self.num_codes).to(probs.dtype)
            weights = one_hot + (probs - probs.detach())
            with torch.autocast(features.device.type, enabled=False):
                vectors = weights @ codebook.float()
            return vectors.to(features.dtype), index
        flat = out.reshape(-1, self.code_dim).float()
        with torch.autocast(flat.device.type, enabled=False):
            dist = torch.cdist(flat, codebook.float())
        index = dist.argmin(-1).reshape(out.shape[:-1])
        codes = nn.functional.embedding(index, codebook).to(out.dtype)
        return out + (codes - out).detach(), index
