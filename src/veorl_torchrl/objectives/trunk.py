"""Trunk-net world-model loss: image and reward likelihoods and the balanced KL (paper Eq. 3)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey

from veorl_torchrl.data import keys
from veorl_torchrl.modules.heads import reward_members
from veorl_torchrl.modules.rssm import RSSM
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.functional import embedding_stats, gaussian_nll, kl_balanced
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.loss_terms import scaled_terms
from veorl_torchrl.objectives.sequence_terms import image_nll

__all__ = ["TrunkLoss"]


class TrunkLoss(KeyedLoss):
    """``-ln p(o_t | s_t) - ln p(r_t | s_t) + KL[q(z_t | h_t, e_t) || p(z_t | h_t)]`` on target sequences.

    The KL uses DreamerV2 balancing (``balance`` weights the prior-learning gradient) with free nats on the
    batch mean. The reward head is a unit-variance Gaussian; a reward ensemble
    (:class:`~veorl_torchrl.modules.heads.RewardEnsemble`) has each member regress the same targets, and the reward
    term is the members' mean NLL (so the term, and its gradient into the shared features, keeps the size of one
    head's; Adam's per-parameter step makes each member's ``1 / N`` share of it immaterial). With a discount head
    on the world model, its Bernoulli NLL on the ``discount`` key is added.

    Args:
        world_model: a :class:`~veorl_torchrl.modules.world_model.VeoRLWorldModel`; uses its ``encoder``,
            ``trunk``, ``decoder``, ``reward_head`` (and ``discount_head``).
        kl_balance: 0.8.  free_nats: 1.0.  kl_scale: 1.0 (0.1 for MineDojo).
        image_weight, reward_weight, discount_weight: 1.0 each.

    Reads (under ``("target", ...)`` by default) ``pixels`` ``[B, T, C, H, W]``, ``action`` ``[B, T, A]`` (the
    action that led to each frame), ``reward`` ``[B, T]`` and ``is_init`` ``[B, T]``. Returns
    ``loss_trunk_image``, ``loss_trunk_reward``, ``loss_trunk_kl`` (and ``loss_trunk_discount``) plus the
    unclamped ``trunk_kl`` and the encoder's health ``embed_var``, ``embed_norm`` (detached; see
    :func:`~veorl_torchrl.objectives.functional.embedding_stats`); ``out_keys`` lists them.
    """

    @dataclass
    class _AcceptedKeys:
        pixels: NestedKey = (keys.TARGET, keys.PIXELS)
        action: NestedKey = (keys.TARGET, keys.ACTION)
        reward: NestedKey = (keys.TARGET, keys.REWARD)
        is_init: NestedKey = (keys.TARGET, keys.IS_INIT)
        discount: NestedKey = (keys.TARGET, keys.DISCOUNT)

    default_keys = _AcceptedKeys
    _optional_keys = frozenset({"discount"})

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        *,
        kl_balance: float = 0.8,
        free_nats: float = 1.0,
        kl_scale: float = 1.0,
        image_weight: float = 1.0,
        reward_weight: float = 1.0,
        discount_weight: float = 1.0,
    ) -> None:
        super().__init__()
        self.world_model = world_model
        self.kl_balance, self.free_nats, self.kl_scale = kl_balance, free_nats, kl_scale
        self.image_weight, self.reward_weight, self.discount_weight = (
            image_weight,
            reward_weight,
            discount_weight,
        )
        if world_model.discount_head is not None:
            self._optional_keys = frozenset()
            self._set_in_keys()
        self.out_keys = self._declared_out_keys()

    def _declared_out_keys(self) -> list[str]:
        """What :meth:`forward` returns: the loss terms, then the diagnostics."""
        out = ["loss_trunk_image", "loss_trunk_reward", "loss_trunk_kl", "trunk_kl", "embed_var", "embed_norm"]
        return out + (["loss_trunk_discount"] if self.world_model.discount_head is not None else [])

    def observe(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, TensorDict]:
        """Encode and filter the target sequences; returns ``(embed [B, T, E], posterior TensorDict [B, T])``."""
        wm = self.world_model
        pixels = self._read(tensordict, "pixels")
        embed = wm.encoder(pixels)
        is_init = self._read(tensordict, "is_init")
        return embed, wm.trunk.observe(embed, self._read(tensordict, "action").to(embed.dtype), is_init)

    def terms(self, tensordict: TensorDictBase) -> tuple[TensorDict, torch.Tensor, TensorDict]:
        """The loss TensorDict together with the embeddings and the posterior (for reuse by composite losses)."""
        wm = self.world_model
        embed, post = self.observe(tensordict)
        features = RSSM.feature(post)
        pixels = self._read(tensordict, "pixels")
        reward = self._read(tensordict, "reward")
        if reward.shape not in (features.shape[:-1], (*features.shape[:-1], 1)):
            raise ValueError(
                f"TrunkLoss: reward of shape {tuple(reward.shape)} does not match the sequence batch "
                f"{tuple(features.shape[:-1])}; expected [B, T] or [B, T, 1]."
            )
        reward = reward.reshape(features.shape[:-1])
        kl_loss, kl = kl_balanced(
            RSSM.stats_from(post, "post", wm.trunk.stat_keys),
            RSSM.stats_from(post, "prior", wm.trunk.stat_keys),
            balance=self.kl_balance,
            free_nats=self.free_nats,
        )
        reward_nll = gaussian_nll(reward_members(wm.reward_head, features), reward, event_dims=0)  # [N, B, T]
        terms = {
            "trunk_image": image_nll(wm.decoder, features, pixels),
            "trunk_reward": reward_nll.mean(),
            "trunk_kl": kl_loss,
        }
        if wm.discount_head is not None:
            target = self._read(tensordict, "discount").reshape(features.shape[:-1]).float()
            logits = wm.discount_head(features).float()
            terms["trunk_discount"] = torch.nn.functional.binary_cross_entropy_with_logits(logits, target)
        out = TensorDict({**scaled_terms(terms, self.scales(), owner=type(self).__name__), "trunk_kl": kl})
        out["embed_var"], out["embed_norm"] = embedding_stats(embed)
        return out, embed, post

    def scales(self) -> dict[str, float]:
        """The scale of each term of the total, for this world model (the discount term only with its head)."""
        scales = {"trunk_image": self.image_weight, "trunk_reward": self.reward_weight, "trunk_kl": self.kl_scale}
        if self.world_model.discount_head is not None:
            scales["trunk_discount"] = self.discount_weight
        return scales

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.terms(tensordict)[0]
