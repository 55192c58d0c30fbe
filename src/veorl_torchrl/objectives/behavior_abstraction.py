"""Stage-1 loss: the behaviour abstraction network trained through one-step plan-net prediction, plus MMD.

``l_BAN = l_VQ + alpha * l_plan`` (paper Section 3.1), with ``l_MMD`` aligning source and target embeddings
(Algorithm 1, lines 4-5).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

from veorl_torchrl.data import keys
from veorl_torchrl.modules.quantizer import code_counts
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.functional import embedding_stats
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.loss_terms import scaled_terms
from veorl_torchrl.objectives.mmd import _KINDS, MMDKind, mmd
from veorl_torchrl.objectives.sequence_terms import PlanSequence, plan_sequence_terms, shift_left
from veorl_torchrl.objectives.vq import _DISTANCES, vq_terms

__all__ = ["BehaviorAbstractionLoss"]


MMD_ON = ("embedding", "behavior_input")


class BehaviorAbstractionLoss(KeyedLoss):
    """VQ loss + ``alpha`` x one-step plan-net loss (+ ``mmd_weight`` x MMD) on target frame sequences.

    The BAN labels every transition ``o_{t-1} -> o_t`` of a target sequence; its straight-through vector
    drives the plan RSSM, which observes ``o_t`` (the one-step plan sequence: every position is a behaviour
    change). The plan net's image and KL gradients (and the behaviour-cloning gradient, unless detached) reach
    the BAN and the encoder through the straight-through estimator; the codebook moves only through the VQ
    codebook term.

    Args:
        world_model: uses ``ban_encoder``, ``ban``, ``plan``, ``plan_decoder``, ``behavior_head``.
        alpha: weight of the plan loss (1.0).
        beta: commitment weight (1.0).
        vq_distance: ``"l2"`` (paper) or ``"squared"`` (reference code).
        mmd_weight: MMD weight (5.0, the reference code's; the paper gives none); 0 disables MMD and makes the
            source key optional.
        mmd_kind: ``"linear"`` (paper), ``"kernel"``, ``"linear_normalized"`` or ``"kernel_normalized"`` (ours: no
            gradient towards smaller embeddings; see :func:`~veorl_torchrl.objectives.mmd.mmd`).
        mmd_on: what MMD aligns: ``"embedding"`` (the paper: the image embeddings of both domains' frames) or
            ``"behavior_input"`` (ours: the BAN's projected transition inputs ``z_e`` of both domains' frame pairs,
            what the quantizer assigns codes by, so aligning them asks for codes the domains share).
        behavior_cloning: include F_BC's ``-ln p(a_bar_t | s_bar_t)`` in ``l_plan`` (paper); False as the
            reference code, which has no behaviour cloning in this stage.
        bc_weight: behaviour-cloning weight inside ``l_plan`` (1.0).
        bc_detach_input: stop the behaviour-cloning gradient at F_BC's input.
        prior_image_weight: ours (0.0: the paper's and the reference code's ``l_plan``): add ``alpha`` x this x
            the image NLL of each frame decoded from the plan prior that the previous posterior and the latent
            behaviour reach before the frame is seen (``loss_plan_prior_image``; see
            :func:`~veorl_torchrl.objectives.sequence_terms.plan_sequence_terms`). The posterior terms see the
            frame the code should explain, so nothing in them needs the code; this term does.
        kl_balance, free_nats, kl_scale: plan-net KL settings (0.8, 1.0, 1.0).

    Reads ``target_pixels`` ``[B, T, C, H, W]`` (``("target", "pixels")``) and ``source_pixels``
    (``("source", "pixels")``). Returns ``loss_vq_codebook``, ``loss_vq_commitment``, ``loss_plan_image``,
    ``loss_plan_kl``, ``loss_plan_bc``, ``loss_mmd`` (``loss_plan_prior_image`` when ``prior_image_weight >
    0``) and diagnostics ``perplexity``, ``codes_in_use``, ``plan_kl``, ``plan_bc_accuracy``, ``mmd``, the
    encoder's health ``embed_var`` and ``embed_norm`` (of the target embeddings; ``source_embed_var`` and
    ``source_embed_norm`` with MMD; see :func:`~veorl_torchrl.objectives.functional.embedding_stats`), and the
    codebook's health: ``restarts`` (the quantizer's restarts so far) and, when the batch has source pixels
    (with or without MMD), ``source_codes_in_use`` (distinct codes the BAN gives the source transitions,
    labelled without gradient) and ``codes_shared`` (codes used by both the target and the source batch);
    ``out_keys`` lists what a batch with the required keys gets. If
    ``target_is_init`` (optional) marks an episode start after the first frame, it raises: frame pairs across
    episodes are not transitions.
    """

    @dataclass
    class _AcceptedKeys:
        target_pixels: NestedKey = (keys.TARGET, keys.PIXELS)
        source_pixels: NestedKey = (keys.SOURCE, keys.PIXELS)
        target_is_init: NestedKey = (keys.TARGET, keys.IS_INIT)

    default_keys = _AcceptedKeys

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        *,
        alpha: float = 1.0,
        beta: float = 1.0,
        vq_distance: Literal["l2", "squared"] = "l2",
        mmd_weight: float = 5.0,
        mmd_kind: MMDKind = "linear",
        mmd_on: Literal["embedding", "behavior_input"] = "embedding",
        behavior_cloning: bool = True,
        bc_weight: float = 1.0,
        bc_detach_input: bool = False,
        prior_image_weight: float = 0.0,
        kl_balance: float = 0.8,
        free_nats: float = 1.0,
        kl_scale: float = 1.0,
    ) -> None:
        if vq_distance not in _DISTANCES:
            raise ValueError(
                f"BehaviorAbstractionLoss: vq_distance={vq_distance!r}; expected one of {sorted(_DISTANCES)}."
            )
        if mmd_kind not in _KINDS:
            raise ValueError(f"BehaviorAbstractionLoss: mmd_kind={mmd_kind!r}; expected one of {sorted(_KINDS)}.")
        if mmd_on not in MMD_ON:
            raise ValueError(f"BehaviorAbstractionLoss: mmd_on={mmd_on!r}; expected one of {list(MMD_ON)}.")
        if prior_image_weight < 0:
            raise ValueError(
                f"BehaviorAbstractionLoss: prior_image_weight={prior_image_weight}; expected >= 0 (0 is the "
                "paper's plan loss)."
            )
        self._optional_keys = frozenset({"target_is_init"} if mmd_weight > 0 else {"source_pixels", "target_is_init"})
        super().__init__()
        self.world_model = world_model
        self.alpha, self.beta, self.vq_distance = alpha, beta, vq_distance
        self.mmd_weight, self.mmd_kind, self.mmd_on = mmd_weight, mmd_kind, mmd_on
        self.behavior_cloning, self.bc_weight, self.bc_detach_input = (
            behavior_cloning,
            bc_weight,
            bc_detach_input,
        )
        self.kl_balance, self.free_nats, self.kl_scale = kl_balance, free_nats, kl_scale
        self.prior_image_weight = prior_image_weight
        self.out_keys = self._declared_out_keys()

    def _declared_out_keys(self) -> list[str]:
        """What :meth:`forward` returns, in its order. With ``mmd_weight=0`` the source is optional: a batch that
        has source pixels also gets ``source_codes_in_use`` and ``codes_shared`` (not declared)."""
        out = ["loss_vq_codebook", "loss_vq_commitment", "perplexity", "codes_in_use", "loss_plan_image"]
        out += ["loss_plan_kl"] + (["loss_plan_bc"] if self.behavior_cloning else [])
        out += ["loss_plan_prior_image"] if self.prior_image_weight > 0 else []
        out += ["plan_kl", "plan_bc_accuracy", "embed_var", "embed_norm", "restarts"]
        if self.mmd_weight > 0:
            out += ["loss_mmd", "mmd", "source_embed_var", "source_embed_norm", "source_codes_in_use", "codes_shared"]
        return out

    def scales(self) -> dict[str, float]:
        """The scale of each plan and MMD term of the total, for the loss's options (VQ's are ``vq_terms``')."""
        scales = {"plan_image": self.alpha, "plan_kl": self.alpha * self.kl_scale}
        if self.behavior_cloning:
            scales["plan_bc"] = self.alpha * self.bc_weight
        if self.prior_image_weight > 0:
            scales["plan_prior_image"] = self.alpha * self.prior_image_weight
        if self.mmd_weight > 0:
            scales["mmd"] = self.mmd_weight
        return scales

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        wm = self.world_model
        pixels = self._read(tensordict, "target_pixels")
        self._check_one_episode(tensordict, "target_is_init")
        embed = wm.ban_encoder(pixels)
        ban_out, out = vq_terms(wm.ban, embed, beta=self.beta, distance=self.vq_distance)
        index = ban_out["index"]
        mask = torch.ones_like(index, dtype=torch.bool)
        next_index = shift_left(index, 0)
        seq = PlanSequence(
            embed=embed[:, 1:],
            behavior=ban_out["quantized"],
            pixels=pixels[:, 1:],
            mask=mask,
            next_index=next_index,
            next_codes=wm.ban.codebook.detach()[next_index],
            next_mask=shift_left(mask, False),
        )
        terms = plan_sequence_terms(
            wm.plan,
            wm.plan_decoder,
            wm.behavior_head,
            seq,
            wm.ban.codebook,
            kl_balance=self.kl_balance,
            free_nats=self.free_nats,
            bc_detach_input=self.bc_detach_input,
            prior_image=self.prior_image_weight > 0,
        )
        unscaled = {"plan_image": terms.image, "plan_kl": terms.kl_loss}
        if self.behavior_cloning:
            unscaled["plan_bc"] = terms.bc
        if terms.prior_image is not None:
            unscaled["plan_prior_image"] = terms.prior_image
        source = None
        if self.mmd_weight > 0:
            source = wm.ban_encoder(self._read(tensordict, "source_pixels"))
            if self.mmd_on == "embedding":
                value = mmd(source, embed, self.mmd_kind)
            else:  # the quantizer's inputs z_e of both domains (no quantizer call: no usage tracking or restarts)
                value = mmd(wm.ban.project(wm.ban.pair_inputs(source)), ban_out["inputs"], self.mmd_kind)
            unscaled["mmd"] = value
        out.update(scaled_terms(unscaled, self.scales(), owner=type(self).__name__))
        out["plan_kl"] = terms.kl
        out["plan_bc_accuracy"] = terms.bc_accuracy
        out["embed_var"], out["embed_norm"] = embedding_stats(embed)
        out["restarts"] = wm.ban.quantizer.restarts.detach().float()
        if self.mmd_weight > 0:
            out["mmd"] = value.detach()
            out["source_embed_var"], out["source_embed_norm"] = embedding_stats(source)
        elif tensordict.get(self.tensor_keys.source_pixels, None) is not None:
            with torch.no_grad():
                source = wm.ban_encoder(self._read(tensordict, "source_pixels"))
        if source is not None:
            out.update(_shared_codes(wm, index, source))
        return out


@torch.no_grad()
def _shared_codes(wm: VeoRLWorldModel, target_index: torch.Tensor, source_embed: torch.Tensor) -> dict:
    """``source_codes_in_use`` and ``codes_shared`` (used by both batches) as float scalars, no gradient."""
    num_codes = wm.ban.num_codes
    source_used = code_counts(wm.ban.label(source_embed), num_codes) > 0
    target_used = code_counts(target_index, num_codes) > 0
    return {
        "source_codes_in_use": source_used.sum().float(),
        "codes_shared": (source_used & target_used).sum().float(),
    }
