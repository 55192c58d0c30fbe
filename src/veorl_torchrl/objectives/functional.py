"""Pure tensor maths of VeoRL's world-model objectives.

Every function here is stateless and differentiable, so it can be tested alone and reused outside the
loss modules. Shapes use ``*`` for any number of leading (batch, time) dimensions.

Reference: Pan et al., "Video-Enhanced Offline Reinforcement Learning: A Model-Based Approach", ICML 2025
(Section 3.1 Eq. 1 for the VQ loss and the MMD loss, Section 3.2 for the shortcut refinement and the KL term).
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import torch
from torch import Tensor

from veorl_torchrl.modules.functorch_state import functorch_active
from veorl_torchrl.sharding import active as sharding_active
from veorl_torchrl.sharding import gather_rows, global_max, global_mean

__all__ = [
    "RefinedShortcuts",
    "categorical_kl",
    "embedding_stats",
    "feature_distance",
    "gaussian_kl",
    "gaussian_nll",
    "kl_balanced",
    "lambda_return",
    "mask_index",
    "masked_mean",
    "mmd_kernel",
    "mmd_linear",
    "pooled_scale_normalize",
    "refine_shortcuts",
    "vq_losses",
]

_LOG_2PI = math.log(2.0 * math.pi)


def mask_index(mask: Tensor) -> Tensor:
    """The flat indices ``[N]`` of the true positions of a boolean ``mask`` (row-major, as ``x[mask]`` orders them).

    ``x.flatten(0, mask.dim() - 1)[mask_index(mask)]`` equals ``x[mask]``; computing the index once serves several
    tensors with one host read of the count (a GPU sync) instead of one per boolean-mask indexing.
    """
    return mask.reshape(-1).nonzero().squeeze(1)


def masked_mean(value: Tensor, mask: Tensor | None = None) -> Tensor:
    """Mean of ``value`` over the positions where ``mask`` is true (all positions if ``mask`` is None).

    Args:
        value: tensor of shape ``[*]``.
        mask: boolean tensor with ``value``'s number of dims (size-1 dims broadcast; one extra trailing
            singleton dim is allowed), or None.

    Returns:
        A scalar. With an all-false mask the result is 0 (not NaN), so padded batches stay finite.
    """
    if mask is None:
        # sharded (several ranks): the mean over the global batch (veorl_torchrl.sharding); else value.mean()
        return global_mean(value.sum(), value.numel()) if sharding_active() else value.mean()
    if mask.dim() == value.dim() + 1 and mask.shape[-1] == 1:
        mask = mask.squeeze(-1)
    if mask.dim() != value.dim():
        raise ValueError(
            f"masked_mean: mask of shape {tuple(mask.shape)} does not match value {tuple(value.shape)}; give the "
            "mask the same number of dims (size-1 dims broadcast)."
        )
    mask = mask.to(value.dtype).expand_as(value)
    if sharding_active():  # the count differs between the ranks' shares: the global sum over the global count
        return global_mean((value * mask).sum(), mask.sum().detach(), min_count=1.0)
    return (value * mask).sum() / mask.sum().clamp_min(1.0)


def vq_losses(inputs: Tensor, codes: Tensor, *, distance: Literal["l2", "squared"] = "l2") -> tuple[Tensor, Tensor]:
    """Codebook and commitment terms of the VQ loss (paper Eq. 1).

    Args:
        inputs: encoder outputs ``z_e`` to be quantized, shape ``[*, D]``.
        codes: the selected codebook vectors ``c_i`` (not the straight-through output), shape ``[*, D]``.
        distance: ``"l2"`` for the paper's Euclidean norm ``||sg(z_e) - c||_2`` averaged over ``*``;
            ``"squared"`` for the reference code's mean over ``D`` of the squared error, averaged over ``*``.

    Returns:
        ``(codebook_loss, commitment_loss)``, two scalars. The codebook term has gradient only with respect to
        ``codes``; the commitment term only with respect to ``inputs``. Computed in float32.
    """
    if inputs.shape != codes.shape:
        raise ValueError(f"vq_losses: inputs {tuple(inputs.shape)} and codes {tuple(codes.shape)} must match.")
    inputs, codes = inputs.float(), codes.float()
    if distance == "l2":
        codebook = _safe_norm(inputs.detach() - codes).mean()
        commitment = _safe_norm(inputs - codes.detach()).mean()
    elif distance == "squared":
        codebook = (inputs.detach() - codes).pow(2).mean()
        commitment = (inputs - codes.detach()).pow(2).mean()
    else:
        raise ValueError(f"vq_losses: distance={distance!r}; expected one of ['l2', 'squared'].")
    return codebook, commitment


def _safe_norm(x: Tensor, eps: float = 1e-8) -> Tensor:
    # the gradient of ||x|| is x/||x||, undefined at 0: add eps inside the root
    return (x.pow(2).sum(-1) + eps).sqrt()


def mmd_linear(source: Tensor, target: Tensor) -> Tensor:
    """Linear-kernel MMD: the squared distance between the mean embeddings (paper Section 3.1).

    ``||E[e_src] - E[e_tar]||_2^2``, computed in float32 whatever the input dtype.

    Args:
        source: source-domain embeddings, shape ``[N, D]`` (any leading dims are flattened).
        target: target-domain embeddings, shape ``[M, D]``.

    Returns:
        A scalar, 0 for identical batches.
    """
    source, target = _flat_pair(source, target, "mmd_linear")
    if sharding_active():  # the means over the global batch (a squared distance of means is not a mean)
        source, target = source.float(), target.float()
        delta = global_mean(source.sum(0), source.shape[0]) - global_mean(target.sum(0), target.shape[0])
        return delta.pow(2).sum()
    delta = source.float().mean(0) - target.float().mean(0)
    return delta.pow(2).sum()


def mmd_kernel(source: Tensor, target: Tensor, *, bandwidths: tuple[float, ...] | None = None) -> Tensor:
    """Gaussian-kernel MMD^2 (biased V-statistic) with a sum of kernels of several bandwidths.

    Args:
        source: ``[N, D]``; target: ``[M, D]`` (leading dims flattened).
        bandwidths: kernel widths ``sigma``; if None, the median pairwise distance times (0.5, 1, 2).

    Returns:
        A non-negative scalar, 0 for identical batches.
    """
    source, target = _flat_pair(source, target, "mmd_kernel")
    source, target = gather_rows(source.float()), gather_rows(target.float())  # sharded: every pair of the batch
    joint = torch.cat([source, target], 0)
    sq = torch.cdist(joint, joint).pow(2)
    if bandwidths is None:
        median = sq.detach()[sq.detach() > 0].median().sqrt() if (sq.detach() > 0).any() else sq.new_ones(())
        sigmas = [median * f for f in (0.5, 1.0, 2.0)]
    else:
        sigmas = [torch.as_tensor(b, dtype=sq.dtype, device=sq.device) for b in bandwidths]
    kernel = sum(torch.exp(-sq / (2.0 * s.pow(2))) for s in sigmas)
    n = source.shape[0]
    return (kernel[:n, :n].mean() + kernel[n:, n:].mean() - 2.0 * kernel[:n, n:].mean()).clamp_min(0.0)


def pooled_scale_normalize(source: Tensor, target: Tensor, *, eps: float = 1e-6) -> tuple[Tensor, Tensor]:
    """Both domains' embeddings divided by their pooled spread, so that no MMD of them rewards shrinking.

    ``s = sqrt(mean_d Var_n([e_src; e_tar])_d + eps)`` over all ``N + M`` frames of both domains (population
    variance), and ``(e_src / s, e_tar / s)``. ``s`` is **not** detached: the result is invariant to a common
    rescaling of the embeddings (up to ``eps``), so an MMD of it gives an encoder no gradient towards smaller
    embeddings, while the MMD of raw embeddings is satisfied by shrinking them all (the linear MMD scales with
    ``s^2``). Our addition; the paper's MMD is on the raw embeddings. Computed in float32.

    Args:
        source: ``[N, D]``; target: ``[M, D]`` (leading dims flattened).
        eps: added to the pooled variance (a constant encoder gives ``s = sqrt(eps)``, not a division by 0).
    """
    source, target = _flat_pair(source, target, "pooled_scale_normalize")
    source, target = source.float(), target.float()
    scale = (torch.cat([source, target], 0).var(0, correction=0).mean() + eps).sqrt()
    return source / scale, target / scale


def _flat_pair(source: Tensor, target: Tensor, name: str) -> tuple[Tensor, Tensor]:
    if source.shape[-1] != target.shape[-1]:
        raise ValueError(
            f"{name}: source embedding size {source.shape[-1]} != target embedding size {target.shape[-1]}; "
            "both domains must go through the same encoder."
        )
    return source.reshape(-1, source.shape[-1]), target.reshape(-1, target.shape[-1])


def embedding_stats(embed: Tensor) -> tuple[Tensor, Tensor]:
    """Encoder-health diagnostics of image embeddings: ``(variance, norm)``, detached, in float32.

    ``variance``: the mean over embedding dims of each dim's (population) variance across all ``N`` frames,
    ``mean_d (1/N) sum_n (e_nd - mean_n e_nd)^2``; ``norm``: the mean L2 norm of an embedding,
    ``(1/N) sum_n ||e_n||_2``. An encoder that satisfies VQ commitment or MMD by shrinking every embedding shows
    both falling towards 0. No gradient (computed under ``torch.no_grad``).

    Args:
        embed: embeddings ``[*, D]`` (leading dims, e.g. batch and time, are flattened into the ``N`` frames).
    """
    with torch.no_grad():
        flat = embed.detach().reshape(-1, embed.shape[-1]).float()
        return flat.var(0, correction=0).mean(), flat.norm(dim=-1).mean()


def gaussian_kl(q_loc: Tensor, q_scale: Tensor, p_loc: Tensor, p_scale: Tensor) -> Tensor:
    """KL(q || p) between diagonal Gaussians, summed over the last dim. Shapes ``[*, S]`` -> ``[*]``."""
    var_ratio = (q_scale / p_scale).pow(2)
    mean_term = ((q_loc - p_loc) / p_scale).pow(2)
    return 0.5 * (var_ratio + mean_term - 1.0 - var_ratio.log()).sum(-1)


def categorical_kl(q_logits: Tensor, p_logits: Tensor) -> Tensor:
    """KL(q || p) between independent categoricals, summed over groups and classes.

    Shapes ``[*, G, C]`` -> ``[*]`` (G groups of C classes).
    """
    q_log = q_logits.log_softmax(-1)
    p_log = p_logits.log_softmax(-1)
    return (q_log.exp() * (q_log - p_log)).sum((-1, -2))


def kl_balanced(
    posterior: tuple[Tensor, ...],
    prior: tuple[Tensor, ...],
    *,
    balance: float = 0.8,
    free_nats: float = 1.0,
    mask: Tensor | None = None,
    free_average: bool = True,
) -> tuple[Tensor, Tensor]:
    """DreamerV2 KL balancing with free nats.

    ``loss = (1 - balance) * max(mean KL(q || sg p), free) + balance * max(mean KL(sg q || p), free)``.
    The two KL values are equal; they differ only in where the gradient goes: ``balance`` weights the
    gradient that moves the prior toward the posterior.

    Args:
        posterior: ``(loc, scale)`` of a diagonal Gaussian, shapes ``[*, S]``, or ``(logits,)`` of
            categoricals, shape ``[*, G, C]``.
        prior: the same structure as ``posterior``.
        balance: weight of the prior-learning term (DreamerV2: 0.8).
        free_nats: lower clamp of each term (1.0 nat).
        mask: boolean ``[*]``; only true positions count (None: all positions).
        free_average: True (DreamerV2, reference code) clamps the masked batch mean of the KL;
            False clamps every position's KL before averaging.

    Returns:
        ``(loss, kl)``: the scalar loss and the unclamped mean KL (a diagnostic, no gradient needed).
    """
    if len(posterior) != len(prior) or len(posterior) not in (1, 2):
        raise ValueError(
            "kl_balanced: posterior and prior must both be (loc, scale) or both be (logits,); "
            f"got {len(posterior)} and {len(prior)} tensors."
        )
    kl_fn = gaussian_kl if len(posterior) == 2 else categorical_kl
    posterior, prior = tuple(t.float() for t in posterior), tuple(t.float() for t in prior)
    detached_post = tuple(t.detach() for t in posterior)
    detached_prior = tuple(t.detach() for t in prior)
    kl_lhs = kl_fn(*posterior, *detached_prior)  # trains the posterior
    kl_rhs = kl_fn(*detached_post, *prior)  # trains the prior
    if free_average:
        lhs = masked_mean(kl_lhs, mask).clamp_min(free_nats)
        rhs = masked_mean(kl_rhs, mask).clamp_min(free_nats)
    else:
        lhs = masked_mean(kl_lhs.clamp_min(free_nats), mask)
        rhs = masked_mean(kl_rhs.clamp_min(free_nats), mask)
    loss = (1.0 - balance) * lhs + balance * rhs
    return loss, masked_mean(kl_rhs.detach(), mask)


def gaussian_nll(pred: Tensor, target: Tensor, *, event_dims: int) -> Tensor:
    """Negative log-likelihood of ``target`` under ``Normal(pred, 1)``, summed over the last ``event_dims``.

    Shapes ``[*, *event]`` -> ``[*]``. Computed in float32.
    """
    err = 0.5 * (target.float() - pred.float()).pow(2) + 0.5 * _LOG_2PI
    return err.sum(tuple(range(-event_dims, 0))) if event_dims else err


class RefinedShortcuts(NamedTuple):
    """Index plan of the shortcut-refined sequences produced by :func:`refine_shortcuts`.

    All fields have shape ``[B, L]``. Positions ``>= length`` are padding (``mask`` false, indices 0).

    Attributes:
        frame_index: index of the frame the plan net observes at each position (into ``o_0..o_N``).
        action_index: index of the transition whose latent behaviour drives each position
            (into ``a_0..a_{N-1}``); meaningless where ``action_valid`` is false.
        action_valid: true where the position has a behaviour input (false at the start position of the
            paper form, whose input is the zero vector, and on padding).
        mask: true on real (non-padding) positions.
        length: ``[B]`` number of real positions per row (after truncation).
        dropped: ``[B]`` number of real positions cut off by ``max_length``.
    """

    frame_index: Tensor
    action_index: Tensor
    action_valid: Tensor
    mask: Tensor
    length: Tensor
    dropped: Tensor


def refine_shortcuts(
    indices: Tensor,
    *,
    form: Literal["paper", "reference"] = "paper",
    max_length: int | None = None,
) -> RefinedShortcuts:
    """Build the plan net's "shortcut" training sequences from BAN code indices (paper Section 3.2).

    ``indices[b, k]`` is the latent behaviour of the transition from frame ``o_k`` to ``o_{k+1}``,
    ``k = 0..N-1`` over a window of ``N + 1`` frames. The change points are
    ``C = {0} U {k : indices[k] != indices[k-1]}`` (in increasing order ``c_1 < c_2 < ...``).

    * ``form="paper"`` keeps the pairs ``(a_k, o_{k+1})`` for ``k`` in ``C`` after the first frame ``o_0``:
      position 0 observes ``o_0`` with no behaviour input, position ``i >= 1`` is driven by ``a_{c_i}`` and
      observes ``o_{c_i + 1}``. Length ``1 + |C|``.
    * ``form="reference"`` (the authors' code): the first frame is not observed; position ``i`` is driven by
      the behaviour ``a_{c_i}`` that starts a constant segment and observes the frame where that segment
      ends, ``o_{c_{i+1}}`` (``o_N`` for the last segment). Length ``|C|``.

    Vectorised over the batch (a stable sort compacts the kept positions to the left; no Python loop).

    Args:
        indices: integer tensor ``[B, N]``, ``N >= 1``.
        form: ``"paper"`` or ``"reference"``.
        max_length: truncate to this many positions (the reference code keeps 50); None keeps all.

    Returns:
        A :class:`RefinedShortcuts` of ``[B, L]`` index tensors with ``L = min(max_length, max length)``.

    Examples:
        >>> r = refine_shortcuts(torch.tensor([[3, 3, 5, 5, 5, 2]]))
        >>> r.frame_index.tolist(), r.action_index.tolist()
        ([[0, 1, 3, 6]], [[0, 0, 2, 5]])
    """
    if indices.dim() != 2:
        raise ValueError(f"refine_shortcuts: indices must be [batch, transitions], got shape {tuple(indices.shape)}.")
    batch, num_transitions = indices.shape
    if batch < 1:
        raise ValueError("refine_shortcuts: the batch is empty (0 rows); pass at least one window.")
    if num_transitions < 1:
        raise ValueError("refine_shortcuts: a window needs at least two frames (one transition); got 0 transitions.")
    if form not in ("paper", "reference"):
        raise ValueError(f"refine_shortcuts: form={form!r}; expected one of ['paper', 'reference'].")
    if max_length is not None and max_length < 1:
        raise ValueError(f"refine_shortcuts: max_length={max_length}; expected a positive int or None.")
    device = indices.device
    change = torch.ones_like(indices, dtype=torch.bool)
    change[:, 1:] = indices[:, 1:] != indices[:, :-1]
    num_changes = change.sum(1)
    # stable sort puts the change points first, in time order
    order = torch.sort((~change).to(torch.uint8), dim=1, stable=True).indices
    steps = torch.arange(num_transitions, device=device).expand(batch, -1)
    kept = steps < num_changes[:, None]
    change_pos = torch.where(kept, order, 0)  # c_1..c_|C|, padded with 0

    if form == "paper":
        zeros = torch.zeros(batch, 1, dtype=torch.long, device=device)
        action_index = torch.cat([zeros, change_pos], 1)
        frame_index = torch.cat([zeros, torch.where(kept, change_pos + 1, 0)], 1)
        action_valid = torch.cat([torch.zeros_like(zeros, dtype=torch.bool), kept], 1)
        mask = torch.cat([torch.ones_like(zeros, dtype=torch.bool), kept], 1)
        length = num_changes + 1
    else:
        next_change = torch.full_like(change_pos, num_transitions)
        next_change[:, :-1] = change_pos[:, 1:]
        # the segment of the last change point ends at the window's last frame o_N
        is_last = steps == (num_changes[:, None] - 1)
        frame_index = torch.where(is_last, num_transitions, next_change)
        frame_index = torch.where(kept, frame_index, 0)
        action_index = change_pos
        action_valid = kept.clone()
        mask = kept.clone()
        length = num_changes
    full = mask.shape[1]
    limit = min(full, max_length) if max_length is not None else full
    limit = min(limit, global_max(int(length.max())))  # sharded: the same padded length on every rank
    truncated_length = length.clamp_max(limit)
    return RefinedShortcuts(
        frame_index=frame_index[:, :limit],
        action_index=action_index[:, :limit],
        action_valid=action_valid[:, :limit],
        mask=mask[:, :limit],
        length=truncated_length,
        dropped=length - truncated_length,
    )


class _FeatureDistance(torch.autograd.Function):
    """``||a - b||_2`` over the last dim. The backward scales the forward's ``a - b`` by ``+-g / n``; under
    ``create_graph=True`` it recomputes ``a - b`` from the inputs instead, so that higher derivatives stay exact."""

    @staticmethod
    def forward(ctx, a: Tensor, b: Tensor) -> Tensor:
        diff = a - b
        norm = torch.linalg.vector_norm(diff, dim=-1)
        ctx.save_for_backward(a, b, norm, diff)
        return norm

    @staticmethod
    def backward(ctx, grad: Tensor):
        a, b, norm, diff = ctx.saved_tensors
        if torch.is_grad_enabled():  # create_graph: a - b with its graph
            diff = a - b
        scale = torch.where(norm > 0, grad / norm, torch.zeros_like(norm)).unsqueeze(-1)
        grad_a = diff * scale if ctx.needs_input_grad[0] else None
        grad_b = diff * -scale if ctx.needs_input_grad[1] else None
        return grad_a, grad_b


def feature_distance(a: Tensor, b: Tensor) -> Tensor:
    """The Euclidean distance ``||a - b||_2`` over the last dim, ``[*, F] -> [*]`` (VeoRL's intrinsic reward is
    its negative, between trunk and plan-net features).

    Same values and gradients as ``torch.linalg.vector_norm(a - b, dim=-1)`` (gradient 0 where ``a == b``), with
    a backward of two passes over ``[*, F]`` (the forward's difference times ``g / n`` and ``-g / n``) instead of
    five.
    """
    if a.shape != b.shape:
        raise ValueError(f"feature_distance: a {tuple(a.shape)} and b {tuple(b.shape)} must have the same shape.")
    if functorch_active():  # torch.func (grad, vmap, ...): the plain differentiable ops
        return torch.linalg.vector_norm(a - b, dim=-1)
    return _FeatureDistance.apply(a, b)


def lambda_return(reward: Tensor, value: Tensor, discount: Tensor, lmbda: float = 0.95) -> Tensor:
    """TD(lambda) targets in time order (paper Eq. for ``V_lambda``; DreamerV2's estimator).

    ``V_t = r_t + gamma_t * ((1 - lambda) * v_{t+1} + lambda * V_{t+1})`` for ``t = 0 .. T-1``, with
    ``V_T = v_T`` (the bootstrap). Equivalent to TorchRL's ``td_lambda_return_estimate`` with a per-step gamma
    and no done flags (a test checks it).

    Args:
        reward: ``[*, T]``; ``reward[..., t]`` is the reward of the transition ``s_t -> s_{t+1}``.
        value: ``[*, T + 1]``; ``value[..., t] = v(s_t)``; the last entry is the bootstrap.
        discount: ``[*, T]``; ``discount[..., t]`` is ``gamma`` times the continuation probability after ``s_t``.
        lmbda: ``lambda`` in ``[0, 1]`` (0: one-step TD targets, 1: discounted returns plus bootstrap).

    Returns:
        ``[*, T]``: ``V_0 .. V_{T-1}`` (index ``t`` is the target of ``v(s_t)``).
    """
    if (
        reward.shape != discount.shape
        or value.shape[:-1] != reward.shape[:-1]
        or value.shape[-1] != reward.shape[-1] + 1
    ):
        raise ValueError(
            f"lambda_return: expected reward and discount [*, T] and value [*, T + 1], got reward "
            f"{tuple(reward.shape)}, discount {tuple(discount.shape)}, value {tuple(value.shape)}."
        )
    if not 0.0 <= lmbda <= 1.0:
        raise ValueError(f"lambda_return: lmbda={lmbda}; expected a value in [0, 1].")
    next_values = value[..., 1:]
    inputs = reward + discount * next_values * (1.0 - lmbda)
    targets = []
    last = value[..., -1]
    for t in range(reward.shape[-1] - 1, -1, -1):
        last = inputs[..., t] + discount[..., t] * lmbda * last
        targets.append(last)
    return torch.stack(targets[::-1], -1)
