"""Per-episode permutation tests between benchmark rows: is a difference larger than the evaluation episodes'
own noise? (:func:`permutation_test` on per-seed strata, :func:`permutation_tests` over every two rows of a task.)"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

__all__ = ["permutation_test", "permutation_tests"]


def _check_count(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}={value!r}; expected an integer >= 1.")


def permutation_test(
    a: Sequence[Sequence[float]], b: Sequence[Sequence[float]], *, n_permutations: int = 10000, seed: int = 0
) -> tuple[float, float, bool]:
    """Two-sided permutation test of ``mean(A) - mean(B)`` over the pooled values, stratified by seed.

    ``a[i]`` and ``b[i]`` are the per-episode values of stratum ``i`` (one training seed: its evaluation episodes
    share env seeds); a relabelling shuffles the A/B labels of the values within each stratum, keeping each
    stratum's counts. When there are at most ``n_permutations`` distinct relabellings they are all enumerated and
    ``p`` is the exact share with ``|difference| >= |observed|``; otherwise ``n_permutations`` random ones are
    drawn with ``numpy.random.default_rng(seed)`` and ``p = (1 + count) / (1 + n_permutations)``.

    Returns ``(observed difference, p, exact)``.

    Raises:
        ValueError: no strata, a stratum with an empty side, different stratum counts, or a bad ``n_permutations``.
    """
    _check_count("n_permutations", n_permutations)
    if not a or len(a) != len(b) or any(len(x) == 0 for x in (*a, *b)):
        raise ValueError("permutation_test: expected the same number (>= 1) of strata on both sides, none empty.")
    strata = [(np.asarray([*x, *y], dtype=np.float64), len(x)) for x, y in zip(a, b, strict=True)]
    n_a, n_b = sum(len(x) for x in a), sum(len(y) for y in b)
    total = float(sum(values.sum() for values, _ in strata))

    def difference(sum_a: np.ndarray | float) -> np.ndarray | float:
        return sum_a / n_a - (total - sum_a) / n_b

    observed = difference(float(sum(np.sum(x) for x in a)))
    count = math.prod(math.comb(len(values), k) for values, k in strata)
    exact = count <= n_permutations
    if exact:  # every relabelling: per stratum the A-sums of its label choices, then all their combinations
        sums = np.zeros(1)
        for values, k in strata:
            choices = np.array([values[list(c)].sum() for c in itertools.combinations(range(len(values)), k)])
            sums = (sums[:, None] + choices[None, :]).ravel()
    else:
        rng = np.random.default_rng(seed)
        sums = np.zeros(n_permutations)
        for values, k in strata:
            sums += rng.permuted(np.tile(values, (n_permutations, 1)), axis=1)[:, :k].sum(axis=1)
    scale = max(1.0, max(float(np.abs(values).max()) for values, _ in strata))
    extreme = int(np.sum(np.abs(difference(sums)) >= abs(observed) - 1e-9 * scale))  # float ties count as equal
    p = extreme / len(sums) if exact else (1 + extreme) / (1 + n_permutations)
    return float(observed), float(min(1.0, p)), exact


def permutation_tests(
    rows: Sequence[dict[str, Any]], *, n_permutations: int = 10000, seed: int = 0
) -> list[dict[str, Any]]:
    """For each task and each two (algorithm) rows A, B of it with seeds in common (A before B in first-seen order),
    :func:`permutation_test` of the per-episode return and success over the shared seeds' episodes (a fresh
    generator seeded with ``seed`` for each test).

    Each entry: ``task``, ``a``, ``b``, ``seeds`` (shared), ``episodes_a``, ``episodes_b``, ``return_diff``,
    ``return_p``, ``success_diff``, ``success_p`` (None unless every shared run of both has success flags) and
    ``exact`` (every relabelling enumerated).
    """
    runs: dict[tuple[str, str], dict[int, dict[str, Any]]] = {}
    for row in rows:
        if row.get("returns"):
            runs.setdefault((row["task"], row["algorithm"]), {})[row["seed"]] = row
    tests = []
    for task in dict.fromkeys(row["task"] for row in rows):
        names = [algorithm for (t, algorithm) in runs if t == task]
        for first, second in itertools.combinations(names, 2):
            a, b = runs[task, first], runs[task, second]
            seeds = [s for s in a if s in b]
            if not seeds:
                continue
            entry = {"task": task, "a": first, "b": second, "seeds": seeds,
                     "episodes_a": sum(len(a[s]["returns"]) for s in seeds),
                     "episodes_b": sum(len(b[s]["returns"]) for s in seeds)}  # fmt: skip
            diff, p, exact = permutation_test([a[s]["returns"] for s in seeds], [b[s]["returns"] for s in seeds],
                                              n_permutations=n_permutations, seed=seed)  # fmt: skip
            entry.update(return_diff=diff, return_p=p, success_diff=None, success_p=None, exact=exact)
            flags = [r[s].get("successes") for r in (a, b) for s in seeds]
            if all(f is not None and len(f) > 0 for f in flags):
                diff, p, _ = permutation_test([[float(v) for v in a[s]["successes"]] for s in seeds],
                                              [[float(v) for v in b[s]["successes"]] for s in seeds],
                                              n_permutations=n_permutations, seed=seed)  # fmt: skip
                entry.update(success_diff=diff, success_p=p)
            tests.append(entry)
    return tests
