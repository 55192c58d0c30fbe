"""The gate after the BAN stage: is the codebook degenerate on the data, before two more stages build on it?

A BAN whose codes collapse to one or two (perplexity near 1) or carry nothing of the actions that produced the
transitions (NMI with the action clusters near 0) gives the plan net no behaviours to model, and stages 2-3
then spend their updates on a mechanism that is switched off. :func:`ban_health` measures both on the labels of
the target data (whose actions are known); :func:`gate_verdict` compares them with the configured bounds
(``algorithm.ban_gate``), and the trainer stops after stage 1 with the verdict when they fail.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from torch import Tensor

from veorl_torchrl.analysis.action_clusters import cluster_actions, normalized_mutual_information
from veorl_torchrl.analysis.latent_labels import codebook_usage

__all__ = ["BanHealth", "ban_health", "gate_verdict"]


@dataclass(frozen=True)
class BanHealth:
    """Codebook health on a labelled dataset: ``perplexity`` and ``codes_in_use`` of the labels, and
    ``action_nmi``, their NMI with ``action_clusters`` k-means clusters of the actions (None without actions)."""

    perplexity: float
    codes_in_use: int
    action_nmi: float | None
    transitions: int
    action_clusters: int

    def summary(self) -> dict[str, float | int | None]:
        return dict(self.__dict__)


def ban_health(
    labels: Tensor, num_codes: int, actions: Tensor | None = None, *, clusters: int = 8, seed: int = 0
) -> BanHealth:
    """Health of per-frame labels ``[N]`` (``-1`` where no transition arrives, as the label cache writes them).

    Args:
        labels: code index of the transition into each frame, ``-1`` at episode starts.
        num_codes: the codebook size.
        actions: ``[N, A]`` actions in the same layout (row ``t`` holds ``a_{t-1}``, the action of the
            transition the label names), one-hot rows for discrete actions; None skips the NMI.
        clusters: k of the k-means over continuous actions (discrete actions are their own clusters).
        seed: the k-means seed.
    """
    valid = labels >= 0
    if not bool(valid.any()):
        raise ValueError("ban_health: no labelled transitions (every label is -1); label some data first.")
    index = labels[valid].cpu().numpy()
    usage = codebook_usage(index, num_codes)
    nmi, k = None, 0
    if actions is not None:
        if actions.shape[0] != labels.shape[0]:
            raise ValueError(
                f"ban_health: actions has {actions.shape[0]} rows, labels {labels.shape[0]}; pass one action "
                "row per frame (the dataset's 'action' entry)."
            )
        act = actions[valid].reshape(int(valid.sum()), -1).float().cpu().numpy()
        is_one_hot = bool(np.isin(act, (0.0, 1.0)).all() and (act.sum(1) == 1).all())
        if is_one_hot:
            groups = act.argmax(1)
        else:
            k = min(clusters, len(np.unique(act, axis=0)))
            groups = cluster_actions(act, k, seed=seed)
        k = int(len(np.unique(groups)))
        nmi = normalized_mutual_information(index, groups)
    return BanHealth(
        perplexity=float(usage["perplexity"]),
        codes_in_use=int(usage["codes_in_use"]),
        action_nmi=nmi,
        transitions=int(valid.sum()),
        action_clusters=k,
    )


def gate_verdict(health: BanHealth, *, min_perplexity: float, min_action_nmi: float) -> tuple[bool, str]:
    """``(passed, one line)``: the BAN passes when its perplexity and action NMI reach the bounds."""
    failures = []
    if health.perplexity < min_perplexity:
        failures.append(f"perplexity {health.perplexity:.2f} < min_perplexity {min_perplexity:g}")
    if health.action_nmi is not None and health.action_nmi < min_action_nmi:
        failures.append(f"action NMI {health.action_nmi:.3f} < min_action_nmi {min_action_nmi:g}")
    nmi = "n/a" if health.action_nmi is None else f"{health.action_nmi:.3f}"
    measured = (
        f"perplexity {health.perplexity:.2f}, {health.codes_in_use} codes in use, NMI with {health.action_clusters} "
        f"action clusters {nmi}, over {health.transitions} target transitions"
    )
    if failures:
        return False, f"BAN gate failed ({'; '.join(failures)}): {measured}"
    return True, f"BAN gate passed: {measured}"
