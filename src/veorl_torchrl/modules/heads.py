"""Prediction heads on model features: reward (one head or an ensemble), discount, and the behaviour-cloning head
F_BC.

Reference: VeoRL paper Section 3.2, Eq. 2 (reward head of the trunk net, F_BC of the plan net). The reward
ensemble is ours (the uncertainty penalty of MOPO, Yu et al. 2020, and MOReL, Kidambi et al. 2020).
"""

from __future__ import annotations

from typing import Literal

import torch
from torch import Tensor, nn

from veorl_torchrl.modules.encoders import MLP

__all__ = ["BehaviorCloningHead", "DiscountHead", "RewardEnsemble", "RewardHead", "reward_members"]


class RewardHead(MLP):
    """Mean of a unit-variance Gaussian reward: ``[*, F] -> [*]`` (2 x 400 ELU layers by default)."""

    def __init__(self, in_features: int, *, hidden: int = 400, num_layers: int = 2) -> None:
        super().__init__(in_features, 1, hidden=hidden, num_layers=num_layers)

    def forward(self, features: Tensor) -> Tensor:
        return super().forward(features).squeeze(-1)

    def members(self, features: Tensor) -> Tensor:
        """The one member's prediction, ``[1, *]`` (the form of :meth:`RewardEnsemble.members`)."""
        return self(features).unsqueeze(0)


class RewardEnsemble(nn.Module):
    """``num_heads`` independently initialised :class:`RewardHead` s on the same features: ``[*, F] -> [*]``.

    Each member is trained on the same reward targets (the trunk loss averages their likelihoods); they differ only
    by their random initialisation, so where the data pins the reward down they agree, and away from it (the
    states an actor exploiting the model drives imagination into) they disagree. ``forward`` returns the members'
    mean, so every caller of ``world_model.reward_head(features)`` (acting, evaluation, analysis) keeps working;
    :meth:`members` gives the per-member predictions, from which the rollout forms the pessimistic reward
    ``mean - kappa * std`` (:class:`~veorl_torchrl.modules.imagination.TwoStreamImagination`'s ``pessimism``).

    Args:
        in_features: size of the model features.
        num_heads: ensemble size ``N >= 2`` (one head is a plain :class:`RewardHead`).
        hidden, num_layers: each member's MLP (as :class:`RewardHead`).
    """

    def __init__(self, in_features: int, *, num_heads: int, hidden: int = 400, num_layers: int = 2) -> None:
        super().__init__()
        if isinstance(num_heads, bool) or not isinstance(num_heads, int) or num_heads < 2:
            raise ValueError(
                f"RewardEnsemble: num_heads={num_heads!r}; expected an int >= 2 (use RewardHead for one head)."
            )
        self.heads = nn.ModuleList(
            RewardHead(in_features, hidden=hidden, num_layers=num_layers) for _ in range(num_heads)
        )
        self.num_heads, self.in_features = num_heads, in_features

    def members(self, features: Tensor) -> Tensor:
        """Every member's predicted reward mean, stacked: ``[N, *]``."""
        return torch.stack([head(features) for head in self.heads], 0)

    def forward(self, features: Tensor) -> Tensor:
        """The ensemble's mean prediction ``[*]``."""
        return self.members(features).mean(0)


def reward_members(head: nn.Module, features: Tensor) -> Tensor:
    """``head.members(features)`` (``[N, *]``), or ``head(features)`` as one member for a head without it."""
    members = getattr(head, "members", None)
    return members(features) if callable(members) else head(features).unsqueeze(0)


def ensemble_reward(head: nn.Module, features: Tensor, pessimism: float = 0.0) -> tuple[Tensor, Tensor]:
    """A reward ensemble's prediction ``[*]`` and its members' std ``[*]``: the members' mean, less ``pessimism``
    times their std when ``pessimism`` is non-zero (the MOPO-style penalty of the imagined rewards)."""
    members = reward_members(head, features)
    mean, std = members.mean(0), members.std(0)
    return (mean - pessimism * std if pessimism else mean), std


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
