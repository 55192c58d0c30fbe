"""A Normal truncated to box bounds, independent over the last dim: the continuous actor's distribution.

The same distribution as ``torchrl.modules.TruncatedNormal(loc, scale, low=..., high=..., tanh_loc=False)`` (same
formulas, same clamping constant, same uniform draw in ``rsample``, so the same samples under the same seed; a test
compares them), built for the imagination loop, which creates one per imagined step: it computes only what the
method called needs (``rsample`` needs ``Phi(alpha)`` and the mass ``Z``, ``entropy`` also the densities at the
bounds), and it never reads tensor values back to Python (TorchRL's version checks its bounds element by element
at construction, a device sync on GPU). About a third less time for the actor's distributions of one update on
CPU (``benchmarks/behavior_kernels.py``).

With ``alpha = (low - loc) / scale``, ``beta = (high - loc) / scale``, ``phi`` / ``Phi`` the standard Normal
density / CDF and ``Z = Phi(beta) - Phi(alpha)``:

* ``rsample``: ``loc + scale * Phi^-1(Phi(alpha) + u Z)``, ``u ~ U(eps, 1 - eps)``, clipped to the bounds in value
  only (the gradient is that of the unclipped sample, as TorchRL's);
* ``log_prob(x) = sum_i [-log(sqrt(2 pi)) - log Z - xi^2 / 2 - log scale]``, ``xi = (x - loc) / scale``, with
  ``x`` clamped ``eps`` inside the bounds and ``-inf`` for an ``x`` outside them;
* ``entropy = sum_i [log(sqrt(2 pi e)) + log Z - (beta phi(beta) - alpha phi(alpha)) / (2 Z) + log scale]``.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor
from torch.distributions import Distribution, constraints

from veorl_torchrl.sharding import shard_uniform

__all__ = ["TruncatedNormal"]

_EPS = 1e-6
_INV_SQRT_2 = 1.0 / math.sqrt(2.0)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_LOG_INV_SQRT_2PI = math.log(_INV_SQRT_2PI)
_LOG_SQRT_2PI_E = 0.5 * math.log(2.0 * math.pi * math.e)


def _cdf(x: Tensor) -> Tensor:
    return (0.5 * (1.0 + (x * _INV_SQRT_2).erf())).clamp(_EPS, 1.0 - _EPS)


def _density(x: Tensor) -> Tensor:
    return (-0.5 * x.square()).exp() * _INV_SQRT_2PI


class TruncatedNormal(Distribution):
    """``Normal(loc, scale)`` truncated to ``[low, high]`` per dimension; event dim 1 (the action vector).

    Args:
        loc, scale: ``[*, A]`` (``scale`` is floored at 1e-6).
        low, high: bounds, broadcastable to ``loc`` (``low < high``; the actor checks it once at construction).

    Computed in ``loc``'s dtype, which must be float32 or float64 (else ``TypeError``): in bfloat16 (or float16) the
    clamp ``1 - 1e-6`` rounds to 1, and a sample far in a tail is then infinite
    (:class:`~veorl_torchrl.modules.actor_critic.LatentActor` builds its distributions in float32 for a bf16 net).
    """

    arg_constraints = {"loc": constraints.real, "scale": constraints.positive}
    has_rsample = True

    def __init__(self, loc: Tensor, scale: Tensor, low: Tensor | float, high: Tensor | float) -> None:
        if loc.dtype not in (torch.float32, torch.float64):
            raise TypeError(
                f"TruncatedNormal: loc has dtype {loc.dtype}; it needs float32 or float64 (in lower precision the "
                "clamp 1 - 1e-6 rounds to 1 and samples can be infinite). Pass loc.float(), scale.float()."
            )
        self.loc, self.scale = loc, scale.clamp_min(_EPS)
        self.low = torch.as_tensor(low, dtype=loc.dtype, device=loc.device)
        self.high = torch.as_tensor(high, dtype=loc.dtype, device=loc.device)
        self._alpha = (self.low - loc) / self.scale
        self._beta = (self.high - loc) / self.scale
        self._cache: dict[str, Tensor] = {}
        super().__init__(batch_shape=loc.shape[:-1], event_shape=loc.shape[-1:], validate_args=False)

    def _get(self, name: str) -> Tensor:
        # Nothing computed without a graph (``sample``, no_grad or inference mode) is kept for later differentiable
        # calls: ``d.log_prob(d.sample())`` must still differentiate log Z.
        graph = torch.is_grad_enabled() and not torch.is_inference_mode_enabled()
        cache = self._cache if graph or not (self.loc.requires_grad or self.scale.requires_grad) else {}
        if name not in cache:
            if name == "cdf_alpha":
                cache[name] = _cdf(self._alpha)
            elif name == "mass":  # Z
                cache[name] = (_cdf(self._beta) - self._get("cdf_alpha")).clamp(_EPS, 1.0 - _EPS)
            elif name == "log_mass":
                cache[name] = self._get("mass").log()
            elif name == "density_alpha":
                cache[name] = _density(self._alpha)
            elif name == "density_beta":
                cache[name] = _density(self._beta)
        return cache[name]

    @property
    def mean(self) -> Tensor:
        offset = (self._get("density_alpha") - self._get("density_beta")) / self._get("mass")
        return self.loc + self.scale * offset

    @property
    def variance(self) -> Tensor:
        mass = self._get("mass")
        alpha = torch.nan_to_num(self._alpha, nan=math.nan)
        beta = torch.nan_to_num(self._beta, nan=math.nan)
        spread = (self._get("density_beta") * beta - self._get("density_alpha") * alpha) / mass
        shift = (self._get("density_alpha") - self._get("density_beta")) / mass
        return self.scale.square() * (1.0 - spread - shift.square())

    @property
    def deterministic_sample(self) -> Tensor:
        return self.mean

    @constraints.dependent_property
    def support(self):
        return constraints.independent(constraints.interval(self.low, self.high), 1)

    @property
    def mode(self) -> Tensor:
        return torch.maximum(torch.minimum(self.loc, self.high - _EPS), self.low + _EPS)

    def rsample(self, sample_shape: torch.Size | tuple = ()) -> Tensor:
        shape = self._extended_shape(torch.Size(sample_shape))
        u = shard_uniform(self._alpha, shape, _EPS, 1.0 - _EPS)  # sharded: the global batch's draw
        y = (self._get("cdf_alpha") + u * self._get("mass")).clamp(_EPS, 1.0 - _EPS)
        sample = math.sqrt(2.0) * (2.0 * y - 1.0).erfinv() * self.scale + self.loc
        clipped = torch.maximum(torch.minimum(sample.detach(), self.high), self.low)
        # exactly the clipped value (sample - sg(sample) is exactly 0), with the unclipped sample's gradient
        return (sample - sample.detach()) + clipped

    def sample(self, sample_shape: torch.Size | tuple = ()) -> Tensor:
        with torch.no_grad():
            return self.rsample(sample_shape)

    def log_prob(self, value: Tensor) -> Tensor:
        outside = ((value < self.low) | (value > self.high)).any(-1)
        inside = torch.maximum(torch.minimum(value, self.high - _EPS), self.low + _EPS)
        xi = (inside - self.loc) / self.scale
        per_dim = _LOG_INV_SQRT_2PI - self._get("log_mass") - 0.5 * xi.square() - self.scale.log()
        return per_dim.sum(-1).masked_fill(outside, -math.inf)

    def entropy(self) -> Tensor:
        # infinite bounds: phi(+-inf) * (+-inf) is 0 (nan_to_num turns inf into the largest float, as TorchRL does)
        alpha_term = self._get("density_alpha") * torch.nan_to_num(self._alpha, nan=math.nan)
        beta_term = self._get("density_beta") * torch.nan_to_num(self._beta, nan=math.nan)
        per_dim = (
            _LOG_SQRT_2PI_E
            + self._get("log_mass")
            - 0.5 * (beta_term - alpha_term) / self._get("mass")
            + self.scale.log()
        )
        return per_dim.sum(-1)
