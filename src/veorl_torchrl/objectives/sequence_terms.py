"""Loss terms shared by the world-model losses: masked image NLL, and the plan net's sequence terms.

Both the BAN stage (one-step plan sequences) and the world-model stage (shortcut-refined plan sequences) train
the plan net with the same three terms on a sequence of (behaviour, frame) pairs; :func:`plan_sequence_terms`
computes them once for both.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

from veorl_torchrl.modules.encoders import preprocess_pixels
from veorl_torchrl.modules.heads import BehaviorCloningHead
from veorl_torchrl.modules.rssm import RSSM
from veorl_torchrl.objectives.functional import gaussian_nll, kl_balanced, mask_index, masked_mean
from veorl_torchrl.sharding import active as sharding_active
from veorl_torchrl.sharding import global_mean

__all__ = ["PlanSequence", "PlanTerms", "image_nll", "plan_sequence_terms", "shift_left"]


def shift_left(x: Tensor, fill) -> Tensor:
    """``[B, L, ...] -> [B, L, ...]`` with position ``i`` holding position ``i + 1``; the last gets ``fill``."""
    return torch.cat([x[:, 1:], torch.full_like(x[:, :1], fill)], 1)


def image_nll(decoder: nn.Module, features: Tensor, pixels: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean NLL of frames under ``Normal(decoder(features), 1)``, summed over pixels, over masked positions.

    Only the masked positions are decoded (padding costs no decoder time).

    Args:
        decoder: features ``[N, F]`` -> images ``[N, C, H, W]``.
        features: ``[*, F]``.
        pixels: target frames ``[*, C, H, W]``: uint8, or float in the decoder's ``pixel_range`` (``[-0.5, 0.5]``
            unless the decoder says ``"unit"``).
        mask: boolean ``[*]`` or None.
    """
    if mask is not None and (features.shape[: mask.dim()] != mask.shape or pixels.shape[: mask.dim()] != mask.shape):
        raise ValueError(
            f"image_nll: mask {tuple(mask.shape)} must match the leading dimensions of features "
            f"{tuple(features.shape)} and pixels {tuple(pixels.shape)}."
        )
    if mask is not None:  # one index for both tensors: one host read
        index = mask_index(mask)
        features, pixels = features.flatten(0, mask.dim() - 1)[index], pixels.flatten(0, mask.dim() - 1)[index]
        if features.shape[0] == 0:
            # sharded: this rank's share has no position, the others may (every rank joins the global mean)
            return global_mean(features.sum() * 0.0, 0, min_count=1.0) if sharding_active() else features.sum() * 0.0
    pred = decoder(features)
    target = preprocess_pixels(pixels, float_range=getattr(decoder, "pixel_range", "centered"))
    nll = gaussian_nll(pred, target, event_dims=target.dim() - features.dim() + 1)
    if mask is not None and sharding_active():  # a mean over the kept positions of the global batch
        return global_mean(nll.sum(), nll.numel(), min_count=1.0)
    return nll.mean()


class PlanSequence(NamedTuple):
    """One batch of plan-net training sequences, all ``[B, L, ...]``.

    Attributes:
        embed: frame embeddings ``[B, L, E]`` (padding rows may hold anything).
        behavior: latent-behaviour vector driving each position ``[B, L, D]`` (zero where there is none).
        pixels: the frames observed at each position ``[B, L, C, H, W]`` (reconstruction targets).
        mask: true on real positions ``[B, L]``.
        next_index: code index of the behaviour at the next position ``[B, L]`` (F_BC target).
        next_codes: the code vector of that behaviour ``[B, L, D]`` (F_BC regression target).
        next_mask: true where a next behaviour exists ``[B, L]``.
    """

    embed: Tensor
    behavior: Tensor
    pixels: Tensor
    mask: Tensor
    next_index: Tensor
    next_codes: Tensor
    next_mask: Tensor


class PlanTerms(NamedTuple):
    """The plan net's terms on one batch (scalars); ``prior_image`` is None unless it was asked for."""

    image: Tensor
    kl_loss: Tensor
    kl: Tensor
    bc: Tensor
    bc_accuracy: Tensor
    prior_image: Tensor | None = None


def plan_sequence_terms(
    plan: RSSM,
    decoder: nn.Module,
    behavior_head: BehaviorCloningHead,
    seq: PlanSequence,
    codebook: Tensor,
    *,
    kl_balance: float,
    free_nats: float,
    mask_kl: bool = True,
    bc_detach_input: bool = False,
    prior_image: bool = False,
) -> PlanTerms:
    """Image NLL, balanced KL and behaviour cloning of the plan net on ``seq`` (paper Eq. 4).

    The plan RSSM starts from the zero state at position 0. F_BC reads the posterior features at position
    ``i`` (after observing that position's frame) and predicts the behaviour of position ``i + 1``;
    ``codebook`` ``[K, D]`` is used only to score the regression form's accuracy.

    Args:
        mask_kl: average the KL over real positions only (True) or over all positions, padding included (the
            reference code).
        bc_detach_input: stop F_BC's gradient at its input (the reference code), so behaviour cloning does not
            shape the plan net or the BAN.
        prior_image: also return the image NLL of each frame decoded from the plan *prior* that reaches it:
            features ``cat(z, h_i)`` with ``h_i`` from the posterior at ``i - 1`` and the behaviour of position
            ``i``, and ``z`` a reparameterised (Gaussian) or straight-through (categorical) sample of
            ``p(z_i | h_i)``. Only the behaviour tells this state what the frame will be, so its gradient asks the
            behaviour to carry the change. Positions ``1..`` only (real ones): position 0 starts from the zero
            state, where a prior would have to draw the whole frame from the behaviour alone.
    """
    batch, length = seq.mask.shape
    is_init = torch.zeros(batch, length, dtype=torch.bool, device=seq.mask.device)
    is_init[:, 0] = True
    post = plan.observe(seq.embed, seq.behavior, is_init)
    features = RSSM.feature(post)
    image = image_nll(decoder, features, seq.pixels, seq.mask)
    prior_term = None
    if prior_image:
        prior_stoch = plan.sample(RSSM.stats_from(post, "prior", plan.stat_keys))
        prior_features = RSSM.feature((prior_stoch, post["deter"]))
        prior_term = image_nll(decoder, prior_features, seq.pixels, seq.mask & ~is_init)
    kl_loss, kl = kl_balanced(
        RSSM.stats_from(post, "post", plan.stat_keys),
        RSSM.stats_from(post, "prior", plan.stat_keys),
        balance=kl_balance,
        free_nats=free_nats,
        mask=seq.mask if mask_kl else None,
    )
    bc_in = features.detach() if bc_detach_input else features
    pred = behavior_head(bc_in)
    if behavior_head.mode == "categorical":
        nll = nn.functional.cross_entropy(pred.flatten(0, -2).float(), seq.next_index.flatten(), reduction="none")
        bc = masked_mean(nll.view(batch, length), seq.next_mask)
        correct = (pred.argmax(-1) == seq.next_index).float()
    else:
        err = (pred.float() - seq.next_codes.float()).pow(2).mean(-1)
        bc = masked_mean(err, seq.next_mask)
        nearest = torch.cdist(pred.detach().flatten(0, -2).float(), codebook.detach().float()).argmin(-1)
        correct = (nearest.view(batch, length) == seq.next_index).float()
    return PlanTerms(image, kl_loss, kl, bc, masked_mean(correct.detach(), seq.next_mask), prior_term)
