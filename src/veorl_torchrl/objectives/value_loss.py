"""The stage-3 critic loss: the latent-conditioned critic regressed onto the actor loss's imagined targets."""

from __future__ import annotations

from dataclasses import dataclass

from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor
from torchrl.objectives.utils import ValueEstimators

from veorl_torchrl.modules.actor_critic import LatentCritic
from veorl_torchrl.modules.codebook_tables import coded_values
from veorl_torchrl.objectives.keyed_loss import KeyedLoss
from veorl_torchrl.objectives.loss_terms import scaled_terms
from veorl_torchrl.objectives.value_estimators import no_hyperparams

__all__ = ["ImaginationValueLoss", "imagination_latents"]


def imagination_latents(out: TensorDictBase) -> Tensor | None:
    """The latent behaviours ``[N, H, code_dim]`` of an ``ImaginationActorLoss`` output, whichever form it gives
    them in (``("imagination", "latent")`` or ``latent_codebook[("imagination", "latent_index")]``); None for a
    rollout without latent behaviours (offline DreamerV2)."""
    latent = out.get(("imagination", "latent"), None)
    if latent is None and "latent_codebook" in out.keys():
        latent = out["latent_codebook"][out["imagination", "latent_index"]]
    return latent


class ImaginationValueLoss(KeyedLoss):
    """``1/2 mean_t w_t (v(s_t, a_bar_t) - sg V_t)^2`` on the trajectory ``ImaginationActorLoss`` returned.

    Keys: ``("imagination", "feature" | "latent" | "target" | "weight")`` (``latent`` only for a critic with
    ``use_latent=True``). In place of ``latent``, the actor loss's output gives, for a fused rollout with the
    codebook tables, ``latent_codebook`` (``[K, code_dim]``, at the root) with ``("imagination", "latent_index")``:
    the latents are then ``latent_codebook[latent_index]``, and the critic's first layer takes its latent half once
    per code (:func:`~veorl_torchrl.modules.codebook_tables.coded_values`; a critic the table cannot serve gets the
    gathered rows). The loss reads whichever form it is given: the actor loss's ``fused`` switch decides it.

    Total: ``loss_value``, the term ``value`` (the weighted mean squared error) times its scale 1/2
    (:meth:`scales`, :func:`~veorl_torchrl.objectives.loss_terms.scaled_terms`).
    """

    @dataclass
    class _AcceptedKeys:
        feature: NestedKey = ("imagination", "feature")
        latent: NestedKey = ("imagination", "latent")
        target: NestedKey = ("imagination", "target")
        weight: NestedKey = ("imagination", "weight")
        latent_index: NestedKey = ("imagination", "latent_index")
        latent_codebook: NestedKey = "latent_codebook"

    default_keys = _AcceptedKeys
    _optional_keys = frozenset({"latent_index", "latent_codebook"})
    OUT_KEYS = ("loss_value", "value_mean")

    def __init__(self, critic: LatentCritic) -> None:
        if not getattr(critic, "use_latent", True):
            self._optional_keys = frozenset({"latent_index", "latent", "latent_codebook"})
        super().__init__()
        self.critic = critic
        self.out_keys = self._declared_out_keys()

    def _declared_out_keys(self) -> list[NestedKey]:
        return list(self.OUT_KEYS)

    def scales(self) -> dict[str, float]:
        """The scale of each term of the total: the squared error's 1/2."""
        return {"value": 0.5}

    def make_value_estimator(self, value_type: ValueEstimators | str | None = None, **hyperparams):
        """The value loss computes no targets: it regresses on ``("imagination", "target")``, which
        ``ImaginationActorLoss`` computes, so its estimator is chosen there
        (``ImaginationActorLoss.make_value_estimator``). ``None`` (the default) is accepted and changes nothing."""
        if value_type is not None:
            raise NotImplementedError(
                f"{type(self).__name__}.make_value_estimator({value_type!r}): the value loss takes its targets from "
                "ImaginationActorLoss's output; call make_value_estimator on the ImaginationActorLoss."
            )
        no_hyperparams(self, hyperparams)
        return self

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        feature = self._read(tensordict, "feature")
        if "latent" in self._optional_keys:  # a critic without the latent input
            value = self.critic(feature)
        elif tensordict.get(self.tensor_keys.latent, None) is None and (
            tensordict.get(self.tensor_keys.latent_codebook, None) is not None
        ):
            index = self._read(tensordict, "latent_index")
            value = self._coded_values(feature, self._read(tensordict, "latent_codebook").detach(), index)
        else:
            value = self.critic(feature, self._read(tensordict, "latent"))
        target = self._read(tensordict, "target").detach()
        weight = self._read(tensordict, "weight").detach()
        terms = {"value": (weight * (value - target) ** 2).mean()}
        out = scaled_terms(terms, self.scales(), owner=type(self).__name__)
        return TensorDict({**out, "value_mean": value.detach().mean()}, batch_size=[])

    def _coded_values(self, feature: Tensor, codebook: Tensor, index: Tensor) -> Tensor:
        """``critic(feature, codebook[index])``, with the latent half of the first layer once per code if possible."""
        if index.is_floating_point() or index.shape != feature.shape[:-1]:
            raise ValueError(
                f"{type(self).__name__}: latent_index is {index.dtype} of shape {tuple(index.shape)}; expected integer "
                f"codebook indices of the features' batch shape {tuple(feature.shape[:-1])}."
            )
        return coded_values(self.critic, feature, codebook, index)
