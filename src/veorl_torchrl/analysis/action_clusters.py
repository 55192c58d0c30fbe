"""Comparing latent behaviours with real actions: normalized mutual information, k-means, t-SNE."""

from __future__ import annotations

import numpy as np

from veorl_torchrl.analysis.latent_labels import ArrayLike, _as_numpy, _entropy

_MIN_TSNE_POINTS = 4


def normalized_mutual_information(codes: ArrayLike, clusters: ArrayLike) -> float:
    """NMI of two labelings of the same items, ``I(U; V) / ((H(U) + H(V)) / 2)`` (natural log).

    The arithmetic-mean normalisation of ``sklearn.metrics.normalized_mutual_info_score``'s default, with its
    conventions: two labelings with one class each give 1.0, zero mutual information gives 0.0. Label values
    are arbitrary (only equality matters).
    """
    u = _as_numpy(codes).reshape(-1)
    v = _as_numpy(clusters).reshape(-1)
    if u.shape != v.shape:
        raise ValueError(
            f"normalized_mutual_information: codes has {u.size} items but clusters has {v.size}; pass one label "
            "per item in both."
        )
    if u.size == 0:
        raise ValueError("normalized_mutual_information: no items to compare (both labelings are empty).")
    u_classes, u_index = np.unique(u, return_inverse=True)
    v_classes, v_index = np.unique(v, return_inverse=True)
    if len(u_classes) == len(v_classes) == 1:
        return 1.0
    table = np.zeros((len(u_classes), len(v_classes)), dtype=np.float64)
    np.add.at(table, (u_index.reshape(-1), v_index.reshape(-1)), 1.0)
    total = table.sum()
    rows, cols = table.sum(1), table.sum(0)
    nz = table > 0
    joint = table[nz] / total
    outer = (rows[:, None] * cols[None, :])[nz] / (total * total)
    mutual = float((joint * (np.log(joint) - np.log(outer))).sum())
    if mutual <= 0.0:
        return 0.0
    normalizer = max(0.5 * (_entropy(rows) + _entropy(cols)), np.finfo(np.float64).eps)
    return float(min(mutual / normalizer, 1.0))


def cluster_actions(chunks: ArrayLike, k: int, seed: int = 0, *, iterations: int = 50) -> np.ndarray:
    """Seeded k-means (k-means++ initialisation, at most ``iterations`` Lloyd steps) of ``chunks`` ``[C, D]``.

    Returns the cluster of each chunk, int64 ``[C]`` in ``0..k-1``. A cluster that loses all its points keeps
    its centre; the steps stop early once no assignment changes (the result of the fixed count, sooner).
    """
    x = _as_numpy(chunks, np.float64)
    if x.ndim != 2:
        raise ValueError(f"cluster_actions: chunks must be [num_chunks, features], got shape {x.shape}.")
    num = x.shape[0]
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= num:
        raise ValueError(f"cluster_actions: k={k!r}; expected an int in [1, {num}] (at most one cluster per chunk).")
    if iterations < 1:
        raise ValueError(f"cluster_actions: iterations={iterations!r}; expected >= 1.")
    rng = np.random.default_rng(seed)
    centers = np.empty((k, x.shape[1]), dtype=np.float64)
    centers[0] = x[rng.integers(num)]
    closest = ((x - centers[0]) ** 2).sum(1)
    for j in range(1, k):
        total = closest.sum()
        pick = rng.choice(num, p=closest / total) if total > 0 else rng.integers(num)
        centers[j] = x[pick]
        closest = np.minimum(closest, ((x - centers[j]) ** 2).sum(1))
    squared = (x * x).sum(1, keepdims=True)
    assign = np.full(num, -1, dtype=np.int64)
    for _ in range(iterations):
        dist = squared - 2.0 * x @ centers.T + (centers * centers).sum(1)[None]
        new = dist.argmin(1).astype(np.int64)
        if np.array_equal(new, assign):
            break
        assign = new
        sums = np.zeros_like(centers)
        np.add.at(sums, assign, x)
        sizes = np.bincount(assign, minlength=k)
        filled = sizes > 0
        centers[filled] = sums[filled] / sizes[filled, None]
    return assign


def _tsne_perplexity(perplexity: float, num_points: int) -> float:
    return min(float(perplexity), (num_points - 1) / 3.0)


def tsne_2d(
    x: ArrayLike, seed: int = 0, perplexity: float = 30.0, *, max_points: int = 2000
) -> tuple[np.ndarray, np.ndarray]:
    """2-D t-SNE (``sklearn.manifold.TSNE(init="pca", random_state=seed)``) of at most ``max_points`` rows of ``x``.

    Rows beyond ``max_points`` are left out by a seeded draw. The perplexity is capped at ``(n - 1) / 3`` for
    small ``n`` (t-SNE needs it below the number of points). It runs single-threaded: the result does not
    depend on the machine's thread count, and on a loaded machine it is several times faster than threaded
    (2000 points: a few seconds).

    Returns:
        ``(embedding [n, 2], rows [n])``: the 2-D points and which rows of ``x`` they are (sorted).

    Raises:
        ModuleNotFoundError: scikit-learn is not installed (``pip install scikit-learn``).
    """
    try:
        from sklearn.manifold import TSNE
        from threadpoolctl import threadpool_limits  # a scikit-learn dependency
    except ImportError as err:
        raise ModuleNotFoundError(
            "tsne_2d needs scikit-learn for the t-SNE of the action chunks; install it with `pip install scikit-learn`."
        ) from err
    data = _as_numpy(x, np.float64)
    if data.ndim != 2:
        raise ValueError(f"tsne_2d: x must be [points, features], got shape {data.shape}.")
    if max_points < _MIN_TSNE_POINTS:
        raise ValueError(f"tsne_2d: max_points={max_points!r}; expected >= {_MIN_TSNE_POINTS}.")
    if data.shape[0] < _MIN_TSNE_POINTS:
        raise ValueError(
            f"tsne_2d: {data.shape[0]} point(s); a t-SNE needs at least {_MIN_TSNE_POINTS}. Use more data or a "
            "shorter chunk length (more constant-code chunks): --chunk-length of veorl analyze, chunk_length= in "
            "Python."
        )
    if perplexity <= 0:
        raise ValueError(f"tsne_2d: perplexity={perplexity!r}; expected > 0 (t-SNE's default is 30).")
    rng = np.random.default_rng(seed)
    rows = np.arange(data.shape[0])
    if data.shape[0] > max_points:
        rows = np.sort(rng.choice(data.shape[0], size=max_points, replace=False))
    points = data[rows]
    if points.shape[1] < 2:  # PCA initialisation needs two features
        points = np.concatenate([points, np.zeros((len(points), 2 - points.shape[1]))], 1)
    spread = np.ptp(points, axis=0)
    init = "pca" if spread.max() > 0 else "random"  # PCA init divides by the spread of the first component
    tsne = TSNE(n_components=2, perplexity=_tsne_perplexity(perplexity, len(points)), init=init, random_state=seed)
    with threadpool_limits(limits=1):
        embedding = tsne.fit_transform(points)
    return np.asarray(embedding, dtype=np.float64), rows


# ----------------------------------------------------------------------------------------------- report
