"""Behaviour abstraction network (BAN): frame-pair embeddings -> discrete latent behaviours.

Reference: VeoRL paper Section 3.1 ("Latent Behavior Abstraction") and Figure 2a.
"""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict
from torch import Tensor, nn

from veorl_torchrl.modules.quantizer import VectorQuantizer

__all__ = ["BAN_INPUTS", "BehaviorAbstractionNet"]

BAN_INPUTS = ("pair", "difference")


class BehaviorAbstractionNet(nn.Module):
    """Quantize the transition between consecutive frame embeddings into one of ``K`` latent behaviours.

    For a sequence of embeddings ``e_0..e_N`` the pair ``[e_{k}, e_{k+1}]`` is projected and quantized, giving
    the latent behaviour ``a_bar_k`` of the transition ``o_k -> o_{k+1}`` (``N`` transitions).

    ``inputs="difference"`` pairs ``[e_{k}, e_{k+1} - e_{k}]`` instead: the same information, but the change
    between the frames has its own coordinates, so a projection can weight it apart from the state. With the
    identity projection the plain pair is dominated by where the object is (both halves say it), and nearest-code
    assignment becomes k-means on states.

    Args:
        embed_dim: size of one frame embedding ``E``.
        num_codes: number of latent behaviours ``K`` (50).
        projection: ``"identity"`` (the paper: quantize the concatenation ``[e_{t-1}, e_t]`` itself, codes of
            size ``2E``) or ``"mlp"`` (the reference code: ``Linear(2E -> hidden)``, ReLU,
            ``Linear(hidden -> code_dim)``).
        code_dim: code size for ``projection="mlp"`` (8); ignored for ``"identity"``.
        hidden_dim: MLP width for ``projection="mlp"`` (128).
        inputs: ``"pair"`` (the paper and the reference code: ``[e_{t-1}, e_t]``) or ``"difference"`` (ours:
            ``[e_{t-1}, e_t - e_{t-1}]``).
        dead_code_steps: passed to :class:`VectorQuantizer` (0 disables dead-code restarts).
        quantizer_kwargs: further :class:`VectorQuantizer` arguments (``restart``, ``usage_decay``,
            ``usage_threshold``, ``restart_interval``, ``kmeans_init``).

    Examples:
        >>> ban = BehaviorAbstractionNet(embed_dim=16, num_codes=5, projection="mlp")
        >>> out = ban(torch.randn(2, 6, 16))
        >>> out["quantized"].shape, out["index"].shape
        (torch.Size([2, 5, 8]), torch.Size([2, 5]))
    """

    def __init__(
        self,
        *,
        embed_dim: int,
        num_codes: int = 50,
        projection: Literal["identity", "mlp"] = "identity",
        code_dim: int = 8,
        hidden_dim: int = 128,
        inputs: Literal["pair", "difference"] = "pair",
        dead_code_steps: int = 0,
        **quantizer_kwargs,
    ) -> None:
        super().__init__()
        if inputs not in BAN_INPUTS:
            raise ValueError(f"BehaviorAbstractionNet: inputs={inputs!r}; expected one of {list(BAN_INPUTS)}.")
        if projection == "identity":
            self.project: nn.Module = nn.Identity()
            dim = 2 * embed_dim
        elif projection == "mlp":
            self.project = nn.Sequential(
                nn.Linear(2 * embed_dim, hidden_dim), nn.ReLU(), nn.Linear(hidden_dim, code_dim)
            )
            dim = code_dim
        else:
            raise ValueError(f"BehaviorAbstractionNet: projection={projection!r}; expected one of ['identity', 'mlp'].")
        self.embed_dim, self.projection, self.inputs = embed_dim, projection, inputs
        self.quantizer = VectorQuantizer(
            num_codes=num_codes, code_dim=dim, dead_code_steps=dead_code_steps, **quantizer_kwargs
        )

    @property
    def code_dim(self) -> int:
        """Size of a latent-behaviour vector (the plan net's action size)."""
        return self.quantizer.code_dim

    @property
    def num_codes(self) -> int:
        return self.quantizer.num_codes

    @property
    def codebook(self) -> Tensor:
        return self.quantizer.codebook

    def pair_inputs(self, embed: Tensor) -> Tensor:
        """``[*, T, E] -> [*, T-1, 2E]`` concatenations ``[e_{t-1}, e_t]`` (``inputs="pair"``) or
        ``[e_{t-1}, e_t - e_{t-1}]`` (``inputs="difference"``)."""
        if embed.dim() < 2 or embed.shape[-1] != self.embed_dim:
            raise ValueError(
                f"BehaviorAbstractionNet: expected embeddings [*, time, {self.embed_dim}], got {tuple(embed.shape)}."
            )
        if embed.shape[-2] < 2:
            raise ValueError(
                f"BehaviorAbstractionNet: a latent behaviour needs a window of at least two frames, got "
                f"{embed.shape[-2]} along the time dim (shape {tuple(embed.shape)})."
            )
        before, after = embed[..., :-1, :], embed[..., 1:, :]
        return torch.cat([before, after - before if self.inputs == "difference" else after], -1)

    @torch.no_grad()
    def label(self, embed: Tensor) -> Tensor:
        """Code indices ``[*, T-1]`` of all transitions, without gradients or usage tracking (for labelling)."""
        return self.quantizer.nearest(self.project(self.pair_inputs(embed)))

    def forward(self, embed: Tensor) -> TensorDict:
        """Latent behaviours of all transitions of an embedding sequence ``[B, T, E]``.

        Returns a TensorDict ``[B, T-1]`` with ``inputs`` (``z_e``), ``quantized`` (straight-through ``z_q``),
        ``codes`` (``c_i`` with codebook gradient) and ``index``.
        """
        inputs = self.project(self.pair_inputs(embed))
        out = self.quantizer(inputs)
        return TensorDict(
            inputs=inputs,
            quantized=out.quantized,
            codes=out.codes,
            index=out.index,
            batch_size=inputs.shape[:-1],
        )
