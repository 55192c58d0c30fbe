"""Plan-net loss on shortcut-refined sequences of target and source data (paper Eq. 4, Algorithm 1 line 9)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor

from veorl_torchrl.data import keys
from veorl_torchrl.modules.world_model import VeoRLWorldModel
from veorl_torchrl.objectives.functional import RefinedShortcuts, mask_index, refine_shortcuts
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.loss_terms import scaled_terms
from veorl_torchrl.objectives.sequence_terms import PlanSequence, plan_sequence_terms, shift_left

__all__ = ["PlanNetLoss", "build_shortcut_sequence", "label_window"]

_FORMS = ("paper", "reference")


@torch.no_grad()
def label_window(
    world_model: VeoRLWorldModel, pixels: Tensor, *, max_length: int | None = None, chunk: int = 50
) -> Tensor:
    """BAN code indices of a window's transitions, labelled chunk by chunk without gradients.

    With ``max_length`` set, labelling stops after the first chunk where every row has at least
    ``max_length + 1`` behaviour changes: the refined sequence, capped at ``max_length`` positions, only
    depends on that prefix (in both shortcut forms), so the rest of the window need not be encoded. Without it
    the whole window is labelled.

    Args:
        pixels: ``[B, N + 1, C, H, W]``.
        max_length: the cap the refined sequence will get, or None.
        chunk: frames encoded per step (bounds the temporary memory of the pass).

    Returns:
        ``[B, n]`` indices of the transitions ``0..n-1`` for some ``n <= N``; ``n = N`` without ``max_length``.
    """
    wm = world_model
    steps = pixels.shape[1]
    labels: list[Tensor] = []
    previous = None
    for start in range(0, steps, chunk):
        embed = wm.ban_encoder(pixels[:, start : start + chunk])
        if previous is not None:
            embed = torch.cat([previous, embed], 1)
        if embed.shape[1] >= 2:
            labels.append(wm.ban.label(embed))
        previous = embed[:, -1:]
        if max_length is not None and labels:
            index = torch.cat(labels, 1)
            changes = 1 + (index[:, 1:] != index[:, :-1]).sum(1)
            if int(changes.min()) >= max_length + 1:
                return index
    return torch.cat(labels, 1)


def build_shortcut_sequence(
    world_model: VeoRLWorldModel,
    pixels: Tensor,
    *,
    form: Literal["paper", "reference"] = "paper",
    max_length: int | None = None,
    labels: Tensor | None = None,
) -> tuple[PlanSequence, RefinedShortcuts, Tensor]:
    """Label a frame window with the (frozen) BAN, refine it into shortcuts and gather the plan net's inputs.

    The BAN labels the window under ``torch.no_grad()`` (only as far as the capped sequence needs, see
    :func:`label_window`); only the kept frames are encoded with gradients (by ``world_model.encoder``), so a
    200-frame window costs at most one forward pass for labelling plus the encoder on at most ``max_length``
    frames per row. With a cap, ``refined.dropped`` counts the positions cut within the labelled prefix. The
    behaviour vectors are the codebook's (detached: the BAN is not trained by this loss).

    Args:
        pixels: ``[B, N + 1, C, H, W]`` frame windows.
        labels: the window's transitions already labelled, ``[B, N]`` code indices (e.g. the ``ban_label``
            entries of :class:`~veorl_torchrl.trainers.label_cache.BanLabelCache` without the slice's first
            row); None labels them here with the BAN.

    Returns:
        ``(sequence, refined, valid_embed)``: the :class:`PlanSequence`, the index plan, and the embeddings of
        the real (unpadded) positions ``[num_valid, E]``.
    """
    wm = world_model
    if pixels.dim() < 3 or pixels.shape[1] < 2:
        raise ValueError(
            f"build_shortcut_sequence: pixels must be [batch, time >= 2, ...] frame windows, got {tuple(pixels.shape)}."
        )
    if labels is None:
        labels = label_window(wm, pixels, max_length=max_length)
    elif labels.shape != pixels.shape[:1] + (pixels.shape[1] - 1,):
        raise ValueError(
            f"build_shortcut_sequence: labels have shape {tuple(labels.shape)}; expected one code per transition "
            f"of the {tuple(pixels.shape[:2])} window, i.e. {(pixels.shape[0], pixels.shape[1] - 1)}."
        )
    refined = refine_shortcuts(labels, form=form, max_length=max_length)
    rows = torch.arange(pixels.shape[0], device=pixels.device)[:, None]
    frames = pixels[rows, refined.frame_index]
    kept = mask_index(refined.mask)  # one host read serves the encoder's input and the scatter back
    valid_embed = wm.encoder(frames.flatten(0, 1)[kept])
    embed = valid_embed.new_zeros(refined.mask.numel(), valid_embed.shape[-1]).index_copy(0, kept, valid_embed)
    embed = embed.view(*refined.mask.shape, -1)
    codebook = wm.ban.codebook.detach()
    action_codes = labels.gather(1, refined.action_index)
    behavior = codebook[action_codes] * refined.action_valid[..., None].to(codebook.dtype)
    next_index = shift_left(action_codes, 0)
    seq = PlanSequence(
        embed=embed,
        behavior=behavior.to(embed.dtype),
        pixels=frames,
        mask=refined.mask,
        next_index=next_index,
        next_codes=codebook[next_index],
        next_mask=shift_left(refined.mask & refined.action_valid, False),
    )
    return seq, refined, valid_embed


class PlanNetLoss(KeyedLoss):
    """Plan-net image NLL + balanced KL + behaviour cloning on shortcut-refined target and source sequences.

    Each domain's window is labelled by the BAN, refined by
    :func:`~veorl_torchrl.objectives.functional.refine_shortcuts` and fed to the plan RSSM (see
    :func:`build_shortcut_sequence`). The F_BC head learns to predict the next latent behaviour from the plan
    state (``-ln p`` over the codes, or MSE onto the code vector for the regression head).

    Args:
        world_model: uses ``ban_encoder`` and ``ban`` (labels only: no gradient reaches them here; with the
            default shared encoder the labels still follow the encoder as it trains), ``encoder``, ``plan``,
            ``plan_decoder`` and ``behavior_head``.
        form: shortcut form, ``"paper"`` or ``"reference"``.
        target_max_length: positions kept per target sequence (50, the reference code's cap); None keeps all.
        source_max_length: the same for source clips (None).
        use_source: train on the source clips too (True); False is the "no source videos" ablation.
        kl_balance, free_nats, kl_scale: KL settings (0.8, 1.0, 1.0).
        image_weight, bc_weight: term weights (1.0).
        mask_kl: mask the KL over padding (True); False is the reference code's unmasked KL.
        bc_detach_input: stop the behaviour-cloning gradient at F_BC's input (reference code).

    Reads ``target_pixels`` (``("target_window", "pixels")``, ``[B, N + 1, C, H, W]``) and ``source_pixels``
    (``("source", "pixels")``), and, when present, their cached transition codes ``target_labels`` /
    ``source_labels`` (``ban_label`` ``[B, N + 1]`` next to the pixels, written by
    :class:`~veorl_torchrl.trainers.label_cache.BanLabelCache`), which replace the BAN's labelling pass.
    Returns ``loss_plan_{target,source}_{image,kl,bc}`` and diagnostics ``plan_{domain}_kl``,
    ``plan_{domain}_bc_accuracy``, ``plan_{domain}_length`` (mean kept positions) and
    ``plan_{domain}_dropped`` (mean positions cut by the length cap); ``out_keys`` lists them.
    """

    @dataclass
    class _AcceptedKeys:
        target_pixels: NestedKey = (keys.TARGET_WINDOW, keys.PIXELS)
        source_pixels: NestedKey = (keys.SOURCE, keys.PIXELS)
        target_is_init: NestedKey = (keys.TARGET_WINDOW, keys.IS_INIT)
        source_is_init: NestedKey = (keys.SOURCE, keys.IS_INIT)
        target_labels: NestedKey = (keys.TARGET_WINDOW, keys.BAN_LABEL)
        source_labels: NestedKey = (keys.SOURCE, keys.BAN_LABEL)

    default_keys = _AcceptedKeys

    def __init__(
        self,
        world_model: VeoRLWorldModel,
        *,
        form: Literal["paper", "reference"] = "paper",
        target_max_length: int | None = 50,
        source_max_length: int | None = None,
        use_source: bool = True,
        kl_balance: float = 0.8,
        free_nats: float = 1.0,
        kl_scale: float = 1.0,
        image_weight: float = 1.0,
        bc_weight: float = 1.0,
        mask_kl: bool = True,
        bc_detach_input: bool = False,
    ) -> None:
        if form not in _FORMS:
            raise ValueError(f"PlanNetLoss: form={form!r}; expected one of {sorted(_FORMS)}.")
        optional = {"target_is_init", "source_is_init", "target_labels", "source_labels"}
        self._optional_keys = frozenset(optional if use_source else optional | {"source_pixels"})
        super().__init__()
        self.world_model = world_model
        self.form, self.use_source = form, use_source
        self.max_length = {"target": target_max_length, "source": source_max_length}
        self.kl_balance, self.free_nats, self.kl_scale = kl_balance, free_nats, kl_scale
        self.image_weight, self.bc_weight = image_weight, bc_weight
        self.mask_kl, self.bc_detach_input = mask_kl, bc_detach_input
        self.out_keys = self._declared_out_keys()

    def _declared_out_keys(self) -> list[str]:
        """What :meth:`forward` returns: :meth:`domain_terms`'s entries for the target, then the source domain."""
        names = ("loss_plan_{}_image", "loss_plan_{}_kl", "loss_plan_{}_bc", "plan_{}_kl", "plan_{}_bc_accuracy")
        names += ("plan_{}_length", "plan_{}_dropped")
        domains = ("target", "source") if self.use_source else ("target",)
        return [name.format(domain) for domain in domains for name in names]

    def scales(self, domain: str) -> dict[str, float]:
        """The scale of each of one domain's terms of the total (image, KL, behaviour cloning)."""
        weights = {"image": self.image_weight, "kl": self.kl_scale, "bc": self.bc_weight}
        return {f"plan_{domain}_{name}": weight for name, weight in weights.items()}

    def domain_terms(self, pixels: Tensor, domain: str, labels: Tensor | None = None) -> tuple[TensorDict, Tensor]:
        """Loss terms of one domain and the embeddings of its real positions (for MMD); ``labels`` ``[B, N]``
        are the window's transition codes when cached (None: the BAN labels the window)."""
        wm = self.world_model
        seq, refined, valid_embed = build_shortcut_sequence(
            wm, pixels, form=self.form, max_length=self.max_length[domain], labels=labels
        )
        terms = plan_sequence_terms(
            wm.plan,
            wm.plan_decoder,
            wm.behavior_head,
            seq,
            wm.ban.codebook,
            kl_balance=self.kl_balance,
            free_nats=self.free_nats,
            mask_kl=self.mask_kl,
            bc_detach_input=self.bc_detach_input,
        )
        unscaled = {
            f"plan_{domain}_{name}": v for name, v in (("image", terms.image), ("kl", terms.kl_loss), ("bc", terms.bc))
        }
        out = TensorDict(
            {
                **scaled_terms(unscaled, self.scales(domain), owner=type(self).__name__),
                f"plan_{domain}_kl": terms.kl,
                f"plan_{domain}_bc_accuracy": terms.bc_accuracy,
                f"plan_{domain}_length": refined.length.float().mean(),
                f"plan_{domain}_dropped": refined.dropped.float().mean(),
            }
        )
        return out, valid_embed

    def terms(self, tensordict: TensorDictBase) -> tuple[TensorDict, Tensor | None]:
        """All loss terms and the source embeddings of the real positions (None without source data)."""
        self._check_one_episode(tensordict, "target_is_init")
        target = self._read(tensordict, "target_pixels")
        out, _ = self.domain_terms(target, "target", self._cached_labels(tensordict, "target_labels"))
        source_embed = None
        if self.use_source:
            self._check_one_episode(tensordict, "source_is_init")
            source = self._read(tensordict, "source_pixels")
            labels = self._cached_labels(tensordict, "source_labels")
            source_out, source_embed = self.domain_terms(source, "source", labels)
            out.update(source_out)
        return out, source_embed

    def _cached_labels(self, tensordict: TensorDictBase, field: str) -> Tensor | None:
        """The window's transition codes ``[B, N]`` from a cached ``ban_label`` entry ``[B, N + 1]``, or None."""
        key = getattr(self.tensor_keys, field)
        labels = tensordict.get(key, None)
        if labels is None:
            return None
        labels = labels[:, 1:]  # row 0 is the transition into the slice's first frame, outside the window
        if bool((labels < 0).any()):
            raise ValueError(
                f"PlanNetLoss: {key!r} holds {int((labels < 0).sum())} missing labels (-1) inside the windows; "
                "a window must lie inside one episode, and the label cache must cover the data the buffer samples."
            )
        return labels

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self.terms(tensordict)[0]
