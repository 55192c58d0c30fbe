"""Vector quantizer with a straight-through estimator, usage diagnostics and optional dead-code restarts.

Two restart rules (neither is in the paper or the reference code, which has no restarts):

* ``"steps"``: a code not selected for ``dead_code_steps`` consecutive training calls is re-initialised to a
  random input of the batch. With few codes in use this churns: on the synthetic world (16 codes, 20 steps)
  it restarted 300 codes in 600 updates, each restart throwing away what the code had come to mean.
* ``"ema"``: an exponential moving average of each code's share of the batch inputs; at most every
  ``restart_interval`` training calls, the codes whose average share fell below ``usage_threshold / K`` are
  re-initialised to batch inputs far from every current code (k-means++ seeding), and their average is reset
  to the uniform share ``1 / K``, so a restarted code has time to win inputs before it can be judged again.

``kmeans_init`` (either rule, or none) replaces the random codebook by k-means centres of the first training
batch's inputs, so the codes start where the inputs are instead of in a small box around 0.

Why not ``vector-quantize-pytorch``: its quantizer owns the codebook (EMA cluster-mean updates or its own
optimiser) and its losses, and brings four more dependencies; here the codebook is an ``nn.Parameter`` moved
only by the paper's VQ codebook term (Eq. 1), the losses live in :mod:`veorl_torchrl.objectives`, and only
the restart rule and the initialisation are needed, which are a few lines.

Reference: van den Oord et al., VQ-VAE (arXiv:1711.00937); VeoRL paper Section 3.1, Eq. 1; k-means++ seeding:
Arthur and Vassilvitskii (2007).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import torch
from torch import Tensor, nn

__all__ = ["RESTART_RULES", "QuantizerOutput", "VectorQuantizer", "code_counts", "kmeans_centres"]

RESTART_RULES = ("steps", "ema")


@torch.no_grad()
def code_counts(index: Tensor, num_codes: int) -> Tensor:
    """How often each of ``num_codes`` codes occurs in ``index`` (any shape, values in ``[0, num_codes)``): ``[K]``
    long. ``torch.bincount(index, minlength=K)`` without its host reads: bincount sizes its output from the data,
    which on a GPU reads the index's minimum and maximum back (two syncs), while this output size is known."""
    flat = index.reshape(-1)
    return torch.zeros(num_codes, dtype=torch.long, device=index.device).scatter_add_(0, flat, torch.ones_like(flat))


def kmeans_centres(
    points: Tensor,
    k: int,
    *,
    iterations: int = 10,
    generator: torch.Generator | None = None,
    avoid: Tensor | None = None,
) -> Tensor:
    """``k`` centres ``[k, D]`` of ``points`` ``[N, D]``: k-means++ seeding, then ``iterations`` Lloyd steps.

    Seeding draws each next centre with probability proportional to its squared distance to the nearest centre
    chosen so far (and to the rows of ``avoid`` ``[M, D]``, centres that exist already), so the centres spread
    over the points and away from ``avoid``. A Lloyd step moves each centre to the mean of its points; one that
    has none keeps its place. ``iterations=0`` returns the seeds (points themselves). Computed in fp32.
    """
    x = points.detach().float().reshape(-1, points.shape[-1])
    if x.shape[0] == 0:
        raise ValueError("kmeans_centres: no points to place centres on.")
    device = x.device
    closest = torch.full((x.shape[0],), float("inf"), device=device)
    if avoid is not None and avoid.numel() > 0:
        closest = torch.cdist(x, avoid.detach().float().reshape(-1, x.shape[1])).pow(2).min(1).values
    centres = torch.empty(k, x.shape[1], device=device)
    for j in range(k):
        weights = closest if torch.isfinite(closest).all() and closest.sum() > 0 else torch.ones_like(closest)
        pick = torch.multinomial(weights.cpu(), 1, generator=generator).item()
        centres[j] = x[pick]
        closest = torch.minimum(closest, (x - x[pick]).pow(2).sum(1))
    for _ in range(iterations):
        assign = torch.cdist(x, centres).argmin(1)
        sums = torch.zeros_like(centres).index_add_(0, assign, x)
        sizes = code_counts(assign, k)
        filled = sizes > 0
        centres[filled] = sums[filled] / sizes[filled, None].float()
    return centres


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
        dead_code_steps: for ``restart="steps"``: if > 0, in training mode a code not selected for this many
            consecutive forward calls is re-initialised to a random input of the current batch (plus small
            noise). 0 disables restarts. Ignored by ``restart="ema"``.
        restart: ``"steps"`` (the rule above) or ``"ema"`` (usage-average restarts, see the module docstring).
        usage_decay: ``restart="ema"``: decay of the usage average per training call, in ``[0, 1)`` (0.99).
        usage_threshold: ``restart="ema"``: a code is dead when its average share of the inputs is below
            ``usage_threshold / num_codes`` (0.05: a twentieth of the uniform share); in ``(0, 1)``.
        restart_interval: ``restart="ema"``: restart dead codes at most every this many training calls (50);
            at least 1.
        kmeans_init: set the codebook to k-means centres of the first training batch's inputs (False).

    Diagnostics from the last training-mode call are kept in :attr:`stats` (perplexity, codes in use, dead
    codes, restarts so far); :meth:`usage_stats` computes them for any index tensor. ``restart="ema"`` adds
    the buffers ``usage_ema`` and ``calls`` (training calls so far) and ``kmeans_init`` the buffer
    ``initialised`` to the state dict, so a resumed run restarts where an uninterrupted one would (the default
    settings keep the state dict of ``codebook``, ``unused_steps`` and ``restarts`` alone).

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
        restart: Literal["steps", "ema"] = "steps",
        usage_decay: float = 0.99,
        usage_threshold: float = 0.05,
        restart_interval: int = 50,
        kmeans_init: bool = False,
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
        if restart not in RESTART_RULES:
            raise ValueError(f"VectorQuantizer: restart={restart!r}; expected one of {list(RESTART_RULES)}.")
        if not 0.0 <= usage_decay < 1.0:
            raise ValueError(f"VectorQuantizer: usage_decay={usage_decay}; expected a value in [0, 1) (e.g. 0.99).")
        if not 0.0 < usage_threshold < 1.0:
            raise ValueError(
                f"VectorQuantizer: usage_threshold={usage_threshold}; expected a share of the uniform usage in "
                "(0, 1) (e.g. 0.05)."
            )
        if restart_interval < 1:
            raise ValueError(f"VectorQuantizer: restart_interval={restart_interval}; expected >= 1 (e.g. 50).")
        self.num_codes, self.code_dim = num_codes, code_dim
        scale = 1.0 / num_codes if init_scale is None else init_scale
        self.codebook = nn.Parameter(torch.empty(num_codes, code_dim).uniform_(-scale, scale))
        self.dead_code_steps = dead_code_steps
        self.register_buffer("unused_steps", torch.zeros(num_codes, dtype=torch.long))
        self.register_buffer("restarts", torch.zeros((), dtype=torch.long))
        self.restart, self.usage_decay, self.usage_threshold = restart, usage_decay, usage_threshold
        self.restart_interval, self.kmeans_init = restart_interval, kmeans_init
        if restart == "ema":
            # every code starts at the uniform share: none can be judged dead before it had a chance
            self.register_buffer("usage_ema", torch.full((num_codes,), 1.0 / num_codes))
            self.register_buffer("calls", torch.zeros((), dtype=torch.long))  # the restart_interval clock
        if kmeans_init:
            self.register_buffer("initialised", torch.zeros((), dtype=torch.bool))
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
        if self.training and self.kmeans_init and not bool(self.initialised):
            self._kmeans_init(inputs)
        if self.training and self.restart == "steps" and self.dead_code_steps > 0:
            self._restart_dead_codes(inputs)
        if self.training and self.restart == "ema":
            self.calls.add_(1)
            if int(self.calls) % self.restart_interval == 0:
                self._restart_rare_codes(inputs)
        index = self.nearest(inputs)
        codes = self.lookup(index).to(inputs.dtype)
        quantized = codes.detach() + (inputs - inputs.detach())  # exact code value, identity gradient to z_e
        if self.training:
            self._track_usage(index)
        return QuantizerOutput(quantized, codes, index)

    def usage_stats(self, index: Tensor) -> dict[str, Tensor]:
        """Perplexity ``exp(H(usage))`` and number of distinct codes used in an index tensor."""
        counts = code_counts(index, self.num_codes).float()
        probs = counts / counts.sum().clamp_min(1.0)
        entropy = -(probs * probs.clamp_min(1e-12).log()).sum()
        return {"perplexity": entropy.exp(), "codes_in_use": (counts > 0).sum()}

    def dead_codes(self) -> Tensor:
        """Boolean ``[K]``: the codes the restart rule counts as dead now (unused for ``dead_code_steps`` calls
        (at least 1) under ``"steps"``; average share below ``usage_threshold / K`` under ``"ema"``)."""
        if self.restart == "ema":
            return self.usage_ema < self.usage_threshold / self.num_codes
        return self.unused_steps >= max(self.dead_code_steps, 1)

    @torch.no_grad()
    def _track_usage(self, index: Tensor) -> None:
        counts = code_counts(index, self.num_codes)
        self.unused_steps.add_(1).masked_fill_(counts > 0, 0)
        if self.restart == "ema" and index.numel() > 0:
            share = counts.to(self.usage_ema.dtype) / index.numel()
            self.usage_ema.mul_(self.usage_decay).add_((1.0 - self.usage_decay) * share)
        stats = self.usage_stats(index)
        stats["dead_codes"] = self.dead_codes().sum()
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

    @torch.no_grad()
    def _restart_rare_codes(self, inputs: Tensor) -> None:
        """``restart="ema"``: re-seed the codes whose usage average is below the threshold on batch inputs far
        from the live codes (k-means++ seeding against them), and reset their average to ``1 / K``."""
        dead = self.dead_codes().nonzero().flatten()
        flat = inputs.detach().reshape(-1, self.code_dim)
        if dead.numel() == 0 or flat.shape[0] == 0:
            return
        alive = self.dead_codes().logical_not().nonzero().flatten()
        seeds = kmeans_centres(flat, dead.numel(), iterations=0, avoid=self.codebook.detach()[alive])
        self.codebook.data[dead] = seeds.to(self.codebook.dtype)
        self.usage_ema[dead] = 1.0 / self.num_codes
        self.unused_steps[dead] = 0
        self.restarts.add_(dead.numel())

    @torch.no_grad()
    def _kmeans_init(self, inputs: Tensor) -> None:
        """Set the codebook to k-means centres of the batch inputs (once; ``initialised`` records it)."""
        flat = inputs.detach().reshape(-1, self.code_dim)
        if flat.shape[0] == 0:
            return
        self.codebook.data.copy_(kmeans_centres(flat, self.num_codes).to(self.codebook.dtype))
        self.initialised.fill_(True)
