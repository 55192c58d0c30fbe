"""The checked composition of a loss's total: named terms times named scales, each name on both sides.

Every VeoRL loss returns its optimised terms as ``loss_<name>`` entries (the trainer sums them) and declares, for
its options, the scale of each term it computes (:meth:`scales`). :func:`scaled_terms` multiplies them and
refuses a term computed but not scaled, or scaled but not computed: a forgotten weight or a term silently left out
of the total is an error at the first forward, not a quiet change of the objective.
"""

from __future__ import annotations

from collections.abc import Mapping

from torch import Tensor

__all__ = ["scaled_terms"]


def scaled_terms(terms: Mapping[str, Tensor], scales: Mapping[str, float], *, owner: str) -> dict[str, Tensor]:
    """``{"loss_<name>": scales[name] * terms[name]}`` for every name.

    Args:
        terms: the unscaled terms the loss computed, by name (without the ``loss_`` prefix).
        scales: the scale of every term the loss declares for its options.
        owner: the loss's name, for the error message.

    Raises:
        KeyError: a term without a scale, or a scale without a term (naming both lists).
    """
    unscaled, missing = sorted(set(terms) - set(scales)), sorted(set(scales) - set(terms))
    if unscaled or missing:
        raise KeyError(
            f"{owner}: terms computed without a scale: {unscaled}; scales declared for terms not computed: {missing}. "
            f"Every term of the total needs exactly one scale (declared terms: {sorted(scales)})."
        )
    for name in terms:
        if name.startswith("loss_"):
            raise KeyError(f"{owner}: term {name!r} already carries the 'loss_' prefix; name it {name[5:]!r}.")
    return {f"loss_{name}": scales[name] * value for name, value in terms.items()}
