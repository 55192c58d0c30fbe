"""Vector quantizer with a straight-through estimator, usage diagnostics and optional dead-code restarts.

Reference: van den Oord et al., VQ-VAE (arXiv:1711.00937); VeoRL paper Section 3.1, Eq. 1.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
from torch import Tensor, nn

__all__ = ["QuantizerOutput", "VectorQuantizer"]


class QuantizerOutput(NamedTuple):
    """Result of :class:`VectorQuantizer`; tensors share the input's leading dims ``[*]``.

    Attributes:
        quantized: straight-through output ``sg(c_i) + z_e - sg(z_e)``, ``[*, D]``: exactly the value of ``c_i``
            (also under bf16) with the gradient of ``z_e``.
        codes: the selected codebook vectors ``c_i`` (gradient flows to the codebook), ``[*, D]``.
        index: the selected code indices ``i``, ``[*]`` (long).
    """

    quantized: Tensor
    codes: Tensor
    index: Tensor


class VectorQuantizer(nn.Module):
    """Nearest-neighbour vector quantizer over a learnable codebook of ``num_codes`` vectors of ``code_dim``.

    Args:
        num_codes: codebook size ``K`` (50 latent behaviours in the paper); at least 2.
        code_dim: size ``D`` of each code vector.
        init_scale: codes start uniform in ``[-init_scale, init_scale]``; None gives the reference code's
            ``1 / K``.
        dead_code_steps: if > 0, in training mode a code not selected for this many consecutive forward calls
            is re-initialised to a random input of the current batch (plus small noise). 0 disables restarts.

    Diagnostics from the last training-mode call are kept in :attr:`stats` (perplexity, codes in use, dead
    codes, restarts so far); :meth:`usage_stats` computes them for any index tensor.

    Examples:
        >>> vq = VectorQuantizer(num_codes=4, code_dim=3)
        >>> out = vq(torch.randn(10, 3, requires_grad=True))
        >>> out.quantized.shape, out.index.shape
        (torch.Size([10, 3]), torch.Size([10]))
    """

    def __init__(
        self,
        *,
        num_codes: int = 50,
        code_dim: int,
        init_scale: float | None = None,
        dead_code_steps: int = 0,
    ) -> None:
        super().__init__()
        if num_codes < 2:
            raise ValueError(
                f"VectorQuantizer: num_codes={num_codes}; a latent behaviour space needs at least 2 codes "
                "(the paper uses 50)."
            )
        if code_dim < 1:
            raise ValueError(f"VectorQuantizer: code_dim={code_dim}; expected a positive size.")
        if dead_code_steps < 0:
            raise ValueError(f"VectorQuantizer: dead_code_steps={dead_code_steps}; expected >= 0 (0 disables).")
        self.num_codes, self.code_dim = num_codes, code_dim
        scale = 1.0 / num_codes if init_scale is None else init_scale
        self.codebook = nn.Parameter(torch.empty(num_codes, code_dim).uniform_(-scale, scale))
        self.dead_code_steps = dead_code_steps
        self.register_buffer("unused_steps", torch.zeros(num_codes, dtype=torch.long))
        self.register_buffer("restarts", torch.zeros((), dtype=torch.long))
        self.stats: dict[str, Tensor] = {}

    def nearest(self, inputs: Tensor) -> Tensor:
        """Index of the nearest code (squared L2) for each ``[*, D]`` input; no gradient."""
        flat = inputs.detach().reshape(-1, self.code_dim).float()
        book = self.codebook.detach().float()
        with torch.autocast(flat.device.type, enabled=False):  # distances in fp32 even under autocast
            dist = flat.pow(2).sum(1, keepdim=True) - 2.0 * flat @ book.t() + book.pow(2).sum(1)[None]
        return dist.argmin(1).reshape(inputs.shape[:-1])

    def lookup(self, index: Tensor) -> Tensor:
        """Code vectors ``[*, D]`` for an index tensor ``[*]`` (differentiable in the codebook)."""
        return nn.functional.embedding(index, self.codebook)

    def forward(self, inputs: Tensor) -> QuantizerOutput:
        if inputs.shape[-1] != self.code_dim:
            raise ValueError(
                f"VectorQuantizer: expected inputs of size {self.code_dim} in the last dim, got {tuple(inputs.shape)}."
            )
        if self.training and self.dead_code_steps > 0:
            self._restart_dead_codes(inputs)
        index = self.nearest(inputs)
        codes = self.lookup(index).to(inputs.dtype)
        quantized = codes.detach() + (inputs - inputs.detach())  # exact code value, identity gradient to z_e
        if self.training:
            self._track_usage(index)
        return QuantizerOutput(quantized, codes, index)

    def usage_stats(self, index: Tensor) -> dict[str, Tensor]:
        """Perplexity ``exp(H(usage))`` and number of distinct codes used in an index tensor."""
        counts = torch.bincount(index.reshape(-1), minlength=self.num_codes).float()
        probs = counts / counts.sum().clamp_min(1.0)
        entropy = -(probs * probs.clamp_min(1e-12).log()).sum()
        return {"perplexity": entropy.exp(), "codes_in_use": (counts > 0).sum()}

    @torch.no_grad()
    def _track_usage(self, index: Tensor) -> None:
        used = torch.bincount(index.reshape(-1), minlength=self.num_codes) > 0
        self.unused_steps.add_(1).masked_fill_(used, 0)
        stats = self.usage_stats(index)
        limit = self.dead_code_steps if self.dead_code_steps > 0 else 1
        stats["dead_codes"] = (self.unused_steps >= limit).sum()
        stats["restarts"] = self.restarts.clone()
        self.stats = stats

    @torch.no_grad()
    def _restart_dead_codes(self, inputs: Tensor) -> None:
        dead = (self.unused_steps >= self.dead_code_steps).nonzero().flatten()
        if dead.numel() == 0 or inputs.numel() == 0:
            return
        flat = inputs.detach().reshape(-1, self.code_dim)
        pick = torch.randint(flat.shape[0], (dead.numel(),), device=flat.device)
        noise = 0.01 * flat.std().clamp_min(1e-6) * torch.randn(dead.numel(), self.code_dim, device=flat.device)
        self.codebook.data[dead] = (flat[pick] + noise).to(self.codebook.dtype)
        self.unused_steps[dead] = 0
        self.restarts.add_(dead.numel())
