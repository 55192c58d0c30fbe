"""VQ loss of the behaviour abstraction network (paper Eq. 1)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from veorl_torchrl.data import keys
from veorl_torchrl.modules.behavior import BehaviorAbstractionNet
from veorl_torchrl.objectives.functional import vq_losses
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.loss_terms import scaled_terms

__all__ = ["VQLoss", "vq_terms"]

_DISTANCES = ("l2", "squared")


def vq_terms(
    ban: BehaviorAbstractionNet, embed: torch.Tensor, *, beta: float, distance: str
) -> tuple[TensorDict, TensorDict]:
    """Run the BAN on ``[B, T, E]`` embeddings; return its outputs and the VQ loss terms with diagnostics."""
    out = ban(embed)
    codebook, commitment = vq_losses(out["inputs"], out["codes"], distance=distance)
    usage = ban.quantizer.usage_stats(out["index"])
    scaled = scaled_terms(
        {"vq_codebook": codebook, "vq_commitment": commitment}, {"vq_codebook": 1.0, "vq_commitment": beta}, owner="VQ"
    )
    terms = TensorDict({**scaled, "perplexity": usage["perplexity"], "codes_in_use": usage["codes_in_use"].float()})
    return out, terms


class VQLoss(KeyedLoss):
    """Codebook + ``beta`` x commitment loss of the BAN on a batch of frame sequences.

    ``l_VQ = ||sg(z_e) - c_i|| + beta * ||z_e - sg(c_i)||`` (paper Eq. 1, ``beta = 1``). The codebook term
    moves only the codebook; the commitment term moves the encoder (and the BAN projection).

    Args:
        encoder: the image encoder whose frame embeddings are paired (``VeoRLWorldModel.ban_encoder``).
        ban: the :class:`BehaviorAbstractionNet`.
        beta: commitment weight (1.0).
        distance: ``"l2"`` (paper) or ``"squared"`` (reference code); see
            :func:`~veorl_torchrl.objectives.functional.vq_losses`.

    Reads ``pixels`` ``[B, T, C, H, W]`` (default key ``("target", "pixels")``). Returns ``loss_vq_codebook``,
    ``loss_vq_commitment``, ``perplexity`` and ``codes_in_use``.
    """

    @dataclass
    class _AcceptedKeys:
        pixels: NestedKey = (keys.TARGET, keys.PIXELS)

    default_keys = _AcceptedKeys

    def __init__(
        self,
        encoder: nn.Module,
        ban: BehaviorAbstractionNet,
        *,
        beta: float = 1.0,
        distance: Literal["l2", "squared"] = "l2",
    ) -> None:
        if distance not in _DISTANCES:
            raise ValueError(f"VQLoss: distance={distance!r}; expected one of {sorted(_DISTANCES)}.")
        super().__init__()
        self.encoder, self.ban = encoder, ban
        self.beta, self.distance = beta, distance
        self.out_keys = self._declared_out_keys()

    def _declared_out_keys(self) -> list[str]:
        return ["loss_vq_codebook", "loss_vq_commitment", "perplexity", "codes_in_use"]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        embed = self.encoder(self._read(tensordict, "pixels"))
        return vq_terms(self.ban, embed, beta=self.beta, distance=self.distance)[1]
