"""The codebook-table fast path of stage 3: what ``TwoStreamImagination(fused=True)`` (the default) runs.

A latent behaviour is a codebook row picked by straight-through weights, ``a_bar = w @ C`` with
``w = one_hot(k) + (p - sg(p))`` and ``C`` the BAN codebook ``[K, code_dim]``. So every linear map of it is a map of
the ``K`` codes: the plan net's input projection is ``W a_bar = w @ (C W^T)``, and the first layer of the actor or
the critic on ``cat(feature, a_bar)`` is ``W_f feature + w @ (C W_l^T)``. One ``[K, units]`` table per rollout (or
per loss), its rows gathered by code index (:func:`~veorl_torchrl.modules.code_rows.code_rows`, which keeps the
product's gradients), replaces a ``code_dim``-wide product per imagined state and step (``code_dim`` is 2048 with
the paper's identity BAN projection). Besides the tables, the fused rollout keeps the actor network's outputs at
every step (:attr:`~veorl_torchrl.modules.imagined_rollout.ImaginedRollout.actor_out`), so that the actor loss
rebuilds the rollout's own distributions instead of evaluating the actor again. Same values up to float
rounding, same gradients (including the straight-through path into F_BC), same random draws as the plain
computation, which is the reference (``fused=False``; ``tests/modules/test_fused_switch.py`` compares the two).

What the fast path can serve is decided once, by :func:`supports` (a rollout) and :func:`supports_critic` (a
critic of the losses), the only checks of module types here and anywhere else:

* the actor's outputs are kept for a :class:`~veorl_torchrl.modules.actor_critic.LatentActor` whose ``forward`` is
  ``LatentActor.forward`` (``dist_from_params(dist_params(...))``); any other actor is called as
  ``actor(feature, latent)`` with the latent vectors, and the whole rollout runs the plain computation;
* the codebook tables need, besides that actor, a categorical
  :class:`~veorl_torchrl.modules.heads.BehaviorCloningHead` (its latents are exact codebook rows; the regression
  head's are not), ``TwoStreamImagination.latent_behavior`` not overridden, a plan
  :class:`~veorl_torchrl.modules.rssm.RSSM` whose ``prior_step`` is ``RSSM.prior_step`` driven by inputs of the
  codes' size, and, for an actor with ``use_latent=True``, an actor network that is a plain
  :class:`~veorl_torchrl.modules.encoders.MLP` on ``cat(feature, latent)`` (its first layer splits in two);
* a critic's table needs a :class:`~veorl_torchrl.modules.actor_critic.LatentCritic` whose ``forward`` is
  ``LatentCritic.forward`` and whose network splits the same way (a critic with ``use_latent=False`` needs none).

The rule with ``fused=True``: a part the fast path cannot serve runs the plain computation, and the reason is
recorded once, at construction: in ``TwoStreamImagination.fused_fallback`` / ``ImaginationActorLoss.fused_fallback``
(tuples of sentences, empty when everything is served) and one ``UserWarning``. A part that does not apply (no plan
stream, an actor or critic without the latent input) is no fallback and is not reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.distributions import Distribution
from torch.nn.functional import embedding

from veorl_torchrl.modules.actor_critic import LatentActor, LatentCritic
from veorl_torchrl.modules.code_rows import code_rows
from veorl_torchrl.modules.encoders import MLP
from veorl_torchrl.modules.heads import BehaviorCloningHead
from veorl_torchrl.modules.row_blocks import row_blocked
from veorl_torchrl.modules.rssm import RSSM

__all__ = [
    "CodebookSteps",
    "FastPath",
    "code_vectors",
    "coded_forward",
    "coded_values",
    "critic_values",
    "feature_weight",
    "latent_rows",
    "supports",
    "supports_critic",
]


@dataclass(frozen=True)
class FastPath:
    """What the fast path serves in one rollout (:func:`supports`).

    Attributes:
        actor_outputs: the rollout keeps the actor network's outputs (``LatentActor.dist_params``) and the loss
            rebuilds the distributions from them (``LatentActor.dist_from_params``).
        code_tables: the latents are the straight-through code weights; the plan net's input (and the actor's
            latent input, when it has one) comes from a codebook table.
        reasons: why each part that applies is not served, one sentence each (empty: everything is served).
    """

    actor_outputs: bool = False
    code_tables: bool = False
    reasons: tuple[str, ...] = ()


def _splits(module: nn.Module, feature_dim: int, code_dim: int) -> bool:
    """True if ``module.net`` is a plain :class:`MLP` on ``cat(features, latent)`` of these sizes."""
    net = getattr(module, "net", None)
    return type(net) is MLP and isinstance(net.net[0], nn.Linear) and net.in_features == feature_dim + code_dim


def supports(imagination) -> FastPath:
    """What the fast path can serve in ``imagination``'s rollout (a
    :class:`~veorl_torchrl.modules.imagination.TwoStreamImagination`), with the reason for each part it cannot."""
    from veorl_torchrl.modules.imagination import TwoStreamImagination  # here: imagination imports this module

    actor, wm = imagination.actor, imagination.world_model
    if not (isinstance(actor, LatentActor) and type(actor).forward is LatentActor.forward):
        return FastPath(
            reasons=(
                f"the actor is a {type(actor).__name__}, not a LatentActor with LatentActor.forward: the rollout "
                "calls it as actor(feature, latent) on the latent vectors and the loss evaluates it again",
            )
        )
    if imagination.plan_stream == "none":  # no latent behaviour, nothing to tabulate
        return FastPath(actor_outputs=True)
    head, plan, codebook = wm.behavior_head, wm.plan, wm.ban.codebook
    feature_dim, code_dim = wm.trunk.feature_dim, codebook.shape[-1]
    reason = None
    if type(imagination).latent_behavior is not TwoStreamImagination.latent_behavior:
        reason = f"{type(imagination).__name__} overrides latent_behavior, which the codebook tables bypass"
    elif type(head) is not BehaviorCloningHead or head.mode != "categorical":
        reason = (
            f"F_BC is a {type(head).__name__} in mode {getattr(head, 'mode', None)!r}: only a categorical "
            "BehaviorCloningHead picks exact codebook rows"
        )
    elif type(plan).prior_step is not RSSM.prior_step:
        reason = f"the plan net's {type(plan).__name__}.prior_step is not RSSM.prior_step"
    elif plan.action_dim != code_dim:
        reason = f"the plan net is driven by inputs of size {plan.action_dim}, not the codes' size {code_dim}"
    elif actor.use_latent and not (
        _splits(actor, feature_dim, code_dim) and type(actor).dist_params is LatentActor.dist_params
    ):
        reason = (
            f"the actor's network ({type(actor.net).__name__}) is not a plain MLP on cat(feature [{feature_dim}], "
            f"latent [{code_dim}]), so its first layer cannot take the latent from a table"
        )
    if reason is not None:
        return FastPath(actor_outputs=True, reasons=(f"no codebook tables: {reason}",))
    return FastPath(actor_outputs=True, code_tables=True)


def supports_critic(critic: nn.Module, feature_dim: int, code_dim: int) -> str | None:
    """None if ``critic``'s first layer can take the latent from a codebook table, else the reason it cannot. For a
    critic with the latent input (``use_latent=True``); one without has no latent half to tabulate."""
    if not (isinstance(critic, LatentCritic) and type(critic).forward is LatentCritic.forward):
        return f"the critic is a {type(critic).__name__}, not a LatentCritic with LatentCritic.forward"
    if not _splits(critic, feature_dim, code_dim):
        return (
            f"the critic's network ({type(critic.net).__name__}) is not a plain MLP on cat(feature [{feature_dim}], "
            f"latent [{code_dim}])"
        )
    return None


def latent_rows(module: nn.Module, codes: Tensor) -> Tensor:
    """``codes @ W_l^T``: the first layer's latent-half pre-activation for each row of ``codes`` ([K, units])."""
    weight = module.net.net[0].weight
    return nn.functional.linear(codes, weight[:, weight.shape[1] - codes.shape[-1] :])


def feature_weight(net: MLP, feature_dim: int) -> Tensor:
    """The first layer's feature half ``W_f`` (a slice of its weight). A loop that calls :func:`coded_forward`
    at every step takes it once: each slice costs a weight-sized zero-fill and add in the backward pass."""
    return net.net[0].weight[:, :feature_dim]


def coded_forward(
    net: MLP,
    features: Tensor,
    index: Tensor,
    table: Tensor,
    weights: Tensor | None = None,
    feature_weight: Tensor | None = None,
) -> Tensor:
    """``net(cat(features, latent))`` for latents that are rows of a code table: ``table`` holds the first layer's
    latent-half pre-activation per code (``[K, units]``, :func:`latent_rows`) and ``index`` (``[*]``) picks one
    per row of ``features`` (``[*, F]``). With straight-through ``weights`` (``[*, K]``) the rows are gathered with
    the gradients of ``weights @ table`` (:func:`~veorl_torchrl.modules.code_rows.code_rows`); without, it is a
    plain gather (its gradient reaches ``table`` only). ``feature_weight``: the feature half of the first layer's
    weight (:func:`feature_weight`), if at hand.

    The first layer is one ``addmm_`` per row block, in place (out of place under autocast):
    ``(table + b)[index] + features @ W_f^T``. The features are flattened to rows first (on a non-contiguous
    ``[N, T, F]`` slice that requires grad, torch's matmul would run ``N`` small GEMMs against an expanded weight),
    and many rows on CPU run in blocks (:func:`~veorl_torchrl.modules.row_blocks.row_blocked`), as :class:`MLP` does."""
    layers = list(net.net)
    first = layers[0]
    if feature_weight is None:
        feature_weight = net.net[0].weight[:, : features.shape[-1]]
    if first.bias is not None:
        table = table + first.bias

    def stack(rows: Tensor, codes: Tensor, *straight_through: Tensor) -> Tensor:
        codes = codes.reshape(-1)
        if straight_through:
            weights = straight_through[0]
            hidden = code_rows(weights.reshape(codes.shape[0], weights.shape[-1]), codes, table)
        else:
            hidden = embedding(codes, table)
        flat = rows.reshape(-1, rows.shape[-1])
        if torch.is_autocast_enabled(flat.device.type):  # in-place ops are not autocast
            x = torch.addmm(hidden, flat, feature_weight.t())
        else:  # in place on the gathered rows; addmm would first copy them into a new output
            x = hidden.addmm_(flat, feature_weight.t())
        for layer in layers[1:]:  # on the flat rows: an in-place activation on a view would clone in the backward
            x = layer(x)
        return x.view(*rows.shape[:-1], x.shape[-1])

    inputs = (features, index.unsqueeze(-1)) + (() if weights is None else (weights,))
    return row_blocked(stack, *inputs)


def code_vectors(weights: Tensor, codebook: Tensor, dtype: torch.dtype) -> Tensor:
    """The latent-behaviour vectors ``w @ C`` of straight-through weights ``[*, K]`` (in float32, outside autocast,
    as ``BehaviorCloningHead.latent_behavior`` computes them), cast to ``dtype``."""
    with torch.autocast(weights.device.type, enabled=False):
        vectors = weights @ codebook.float()
    return vectors.to(dtype)


def critic_values(
    critic: nn.Module,
    index: Tensor,
    weights: Tensor,
    codebook: Tensor,
    rows: slice,
    detach_input: bool,
    feature: Tensor,
) -> Tensor:
    """``critic(feature, latent[:, rows], detach_input=...)`` for the latents ``weights @ codebook`` of a fused
    rollout (``weights`` ``[N, H + 1, K]``, ``index`` ``[N, H + 1]`` their codes, ``feature`` the states of
    ``rows``), via the codebook table of the critic's first layer. ``critic`` must pass :func:`supports_critic`."""
    if detach_input:  # a plain gather: no gradient into the states, the weights or the codebook
        feature, codebook, weights = feature.detach(), codebook.detach(), None
    else:
        weights = weights[:, rows]
    table = latent_rows(critic, codebook)
    return coded_forward(critic.net, feature, index[:, rows], table, weights=weights).squeeze(-1)


def coded_values(critic: nn.Module, feature: Tensor, codebook: Tensor, index: Tensor) -> Tensor:
    """``critic(feature, codebook[index])`` (detached inputs) for a critic with the latent input, the latent half of
    the first layer once per code where :func:`supports_critic` allows it."""
    if supports_critic(critic, feature.shape[-1], codebook.shape[-1]) is None:
        return coded_forward(critic.net, feature.detach(), index, latent_rows(critic, codebook)).squeeze(-1)
    return critic(feature, codebook[index])


class CodebookSteps:
    """One fused rollout's tables and the step computations that read them (built by the rollout when
    :attr:`FastPath.code_tables`): the plan net's input table ``C W^T`` and, for an actor with the latent input,
    the actor's first-layer table ``sg(C) W_l^T`` and the feature half of its weight (each made once per rollout).
    """

    def __init__(self, imagination, feature_dim: int) -> None:
        wm, actor = imagination.world_model, imagination.actor
        self.head, self.plan, self.actor = wm.behavior_head, wm.plan, actor
        codebook = wm.ban.codebook
        self.plan_table = nn.functional.linear(codebook, self.plan.input_action.weight)  # [K, hidden]
        self.actor_table = self.actor_weight = None
        if actor.use_latent:
            self.actor_table = latent_rows(actor, codebook.detach())  # the actor's input is detached
            self.actor_weight = feature_weight(actor.net, feature_dim)

    def behavior(self, features: Tensor) -> tuple[Tensor, Tensor]:
        """``(index, w)``: ``BehaviorCloningHead.latent_behavior`` (categorical mode) without the vector, ``w`` the
        straight-through one-hot weights of the code (``vector = w @ C``, :func:`code_vectors`)."""
        head = self.head
        probs = head.net(features).float().softmax(-1)
        index = probs.argmax(-1)
        weights = nn.functional.one_hot(index, head.num_codes).to(probs.dtype) + (probs - probs.detach())
        return index, weights

    def plan_step(
        self, state: tuple[Tensor, Tensor], index: Tensor, weights: Tensor, sample: bool
    ) -> tuple[tuple[Tensor, ...], tuple[Tensor, Tensor]]:
        """``plan.prior_step(state, w @ C)``, its input projection ``w @ (C W^T)`` gathered from the table (the
        layer's bias, if any, added outside the weights)."""
        plan = self.plan
        projected = code_rows(weights, index, self.plan_table)
        bias = plan.input_action.bias
        action_proj = projected if bias is None else projected + bias
        stoch, deter = state
        deter = plan.recurrent(stoch, deter, action_proj)
        stats = plan.prior_stats(deter)
        return stats, (plan.sample(stats, sample=sample), deter)

    def act(self, feature: Tensor, index: Tensor) -> tuple[Distribution, Tensor]:
        """``(actor's distribution, the network's output)`` at ``feature`` with the latent of code ``index``:
        the actor's input is detached, so its latent half is a plain gather of its table rows."""
        actor = self.actor
        if self.actor_table is None:  # an actor without the latent input
            out = actor.dist_params(feature, None)
        else:
            out = coded_forward(actor.net, feature.detach(), index, self.actor_table, feature_weight=self.actor_weight)
        return actor.dist_from_params(out), out
