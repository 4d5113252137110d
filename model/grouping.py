"""Adaptive grouping of the time-shared base weights (post-processing, official-sm4rt.md §5.1).

The frame-0 weight vectors ``w(u) in Delta^{N-1}`` are clustered with HDBSCAN; every cluster's
pixels then share the cluster's *mean* weight vector, so they share one blended twist
``Xi_t = sum_i wbar_i xi_i,t`` and move exactly rigidly (piecewise-rigid motion):

1. HDBSCAN on the H*W weight vectors with the released "Small" preset:
   ``cluster_selection_epsilon=0.005``, ``min_samples=50``, ``min_cluster_size=500``,
   ``allow_single_cluster=False`` (``PRESETS`` has the released alternatives).
2. Noise points (label -1) take the label of their nearest non-noise point in weight space
   (1-NN, Euclidean); if every point is noise, all labels become 0.
3. Each cluster's weights are replaced by the cluster mean.
4. Optional revert (``revert_threshold``, released ``filter_large_diff`` with 0.05): points
   whose L1 change ``sum_i |w_new - w_old|`` exceeds the threshold keep their original weights.

Back ends: scikit-learn's ``HDBSCAN`` (CPU, default) or cuML's when importable
(``backend="auto"`` prefers cuML, ``"sklearn"`` / ``"cuml"`` force one). The two may label tied
points differently (cuML's docs say so), so never compare exact labels across back ends.

``fit_points`` (default None = exact, as released) clusters a random subset of that many points
and gives the rest the label of their nearest subset point (the noise rule of step 2), with
``min_samples`` / ``min_cluster_size`` scaled by the subset fraction so the density thresholds
keep their meaning. This is for CPU runs at 518 px (150-270 k points), where sklearn's exact
HDBSCAN takes minutes; it is a deviation from the released code and is reported as such.

scikit-learn 1.9 with NumPy 2.4 raises a TypeError inside the epsilon merge whenever that merge
is needed (scikit-learn#33219, fix pending). Then the clustering is redone with epsilon 0 and the
clusters whose closest points are nearer than epsilon are united (``merge_close_clusters``), with a
RuntimeWarning; the backend is reported as ``sklearn-eps-merge``.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch

# Released presets (cluster_selection_epsilon, min_samples, min_cluster_size); "small" is used.
PRESETS = {
    "tiny": (0.0001, 10, 50),
    "small": (0.005, 50, 500),
    "medium": (0.01, 100, 500),
    "large": (0.06, 100, 500),
}
DEFAULT_REVERT = 0.05  # the released filter_large_diff threshold (L1 change)


@dataclass
class GroupingResult:
    weights: torch.Tensor | np.ndarray  # same type, shape and dtype as the input weights
    labels: np.ndarray  # (..., H, W) or (P,) int64 cluster ids >= 0
    reverted: np.ndarray  # bool, points that kept their original weights
    num_clusters: list[int]  # per batch element
    noise_fraction: list[float]  # HDBSCAN noise share before the 1-NN assignment
    backend: str


def _cuml_hdbscan():
    try:
        from cuml.cluster import HDBSCAN  # type: ignore[import-not-found]
    except Exception:  # cuML missing or its CUDA runtime unusable: fall back to sklearn
        return None
    return HDBSCAN


def hdbscan_labels(x: np.ndarray, eps: float, min_samples: int, min_cluster_size: int,
                   allow_single_cluster: bool = False, backend: str = "auto") -> tuple[np.ndarray, str]:
    """HDBSCAN labels (-1 = noise) of points x (P, D)."""
    cuml_cls = _cuml_hdbscan() if backend in ("auto", "cuml") else None
    if backend == "cuml" and cuml_cls is None:
        raise ImportError("backend='cuml' but cuml.cluster.HDBSCAN cannot be imported")
    if backend not in ("auto", "cuml", "sklearn"):
        raise ValueError(f"unknown backend {backend!r}: auto, sklearn or cuml")
    if x.shape[0] < 2:
        return np.full(x.shape[0], -1, np.int64), "none"
    min_samples = int(min(min_samples, x.shape[0] - 1))
    min_cluster_size = int(max(2, min_cluster_size))
    if cuml_cls is not None:
        model = cuml_cls(cluster_selection_epsilon=eps, min_samples=min_samples,
                         min_cluster_size=min_cluster_size, allow_single_cluster=allow_single_cluster)
        labels = model.fit_predict(x.astype(np.float32))
        labels = labels.get() if hasattr(labels, "get") else np.asarray(labels)  # cupy -> numpy
        return labels.astype(np.int64), "cuml"
    from sklearn.cluster import HDBSCAN

    def fit(epsilon):
        return HDBSCAN(cluster_selection_epsilon=epsilon, min_samples=min_samples, min_cluster_size=min_cluster_size,
                       allow_single_cluster=allow_single_cluster, copy=True).fit_predict(x).astype(np.int64)

    try:
        return fit(eps), "sklearn"
    except TypeError as exc:
        # scikit-learn#33219: with NumPy >= 2.x the epsilon merge (traverse_upwards) raises
        # "only 0-dimensional arrays can be converted to Python scalars" whenever it is needed.
        if eps <= 0 or "0-dimensional" not in str(exc):
            raise
        warnings.warn("sklearn HDBSCAN's cluster_selection_epsilon path fails on this NumPy "
                      "(scikit-learn#33219); clustering with epsilon 0 and merging clusters closer "
                      f"than {eps} (single linkage) instead", RuntimeWarning, stacklevel=2)
        return merge_close_clusters(x, fit(0.0), eps), "sklearn-eps-merge"


def merge_close_clusters(x: np.ndarray, labels: np.ndarray, eps: float) -> np.ndarray:
    """Union of clusters whose closest points are nearer than ``eps`` (the fallback for the
    epsilon merge: HDBSCAN(eps) does not split clusters below distance eps). Noise stays -1."""
    from sklearn.neighbors import NearestNeighbors

    ids = [k for k in np.unique(labels) if k >= 0]
    parent = {k: k for k in ids}

    def root(k):
        while parent[k] != k:
            parent[k] = parent[parent[k]]
            k = parent[k]
        return k

    for i, a in enumerate(ids[:-1]):
        nn = NearestNeighbors(n_neighbors=1).fit(x[labels == a])
        for b in ids[i + 1:]:
            if root(a) != root(b) and nn.kneighbors(x[labels == b])[0].min() < eps:
                parent[root(b)] = root(a)
    out = labels.copy()
    for k in ids:
        out[labels == k] = root(k)
    return out


def _nearest_labels(query: np.ndarray, ref: np.ndarray, ref_labels: np.ndarray) -> np.ndarray:
    from sklearn.neighbors import NearestNeighbors

    nn = NearestNeighbors(n_neighbors=1).fit(ref)
    return ref_labels[nn.kneighbors(query, return_distance=False)[:, 0]]


def group_points(x: np.ndarray, *, eps: float = 0.005, min_samples: int = 50, min_cluster_size: int = 500,
                 allow_single_cluster: bool = False, revert_threshold: float | None = None,
                 backend: str = "auto", fit_points: int | None = None, seed: int = 0):
    """Grouping of one set of weight vectors x (P, N) -> new x, labels, reverted, noise share, backend."""
    x = np.asarray(x, np.float64)
    p = x.shape[0]
    fit_idx = np.arange(p)
    ms, mcs = min_samples, min_cluster_size
    if fit_points is not None and p > fit_points:
        fit_idx = np.sort(np.random.default_rng(seed).choice(p, int(fit_points), replace=False))
        frac = fit_points / p
        ms, mcs = max(2, round(min_samples * frac)), max(5, round(min_cluster_size * frac))
    raw, used = hdbscan_labels(x[fit_idx], eps, ms, mcs, allow_single_cluster, backend)
    labels = np.full(p, -1, np.int64)
    labels[fit_idx] = raw
    noise = labels < 0
    noise_fraction = float(np.mean(raw < 0)) if raw.size else 1.0
    if noise.all():
        labels[:] = 0  # released rule: everything noise -> one group
    elif noise.any():
        labels[noise] = _nearest_labels(x[noise], x[~noise], labels[~noise])
    # Compact ids 0..K-1 (HDBSCAN's own ids may skip values once noise is re-assigned).
    _, labels = np.unique(labels, return_inverse=True)
    k = int(labels.max()) + 1
    sums = np.zeros((k, x.shape[1]))
    np.add.at(sums, labels, x)
    means = sums / np.bincount(labels, minlength=k)[:, None]
    new = means[labels]
    reverted = np.zeros(p, bool)
    if revert_threshold is not None:
        reverted = np.abs(new - x).sum(axis=1) > revert_threshold
        new[reverted] = x[reverted]
    return new, labels, reverted, noise_fraction, used


def adaptive_grouping(weights, *, preset: str | None = None, eps: float = 0.005, min_samples: int = 50,
                      min_cluster_size: int = 500, allow_single_cluster: bool = False,
                      revert_threshold: float | None = None, backend: str = "auto",
                      fit_points: int | None = None, seed: int = 0) -> GroupingResult:
    """Adaptive grouping of weights (B, H, W, N), (H, W, N) or (P, N), torch or numpy.

    ``preset`` ('tiny', 'small', 'medium', 'large') overrides eps / min_samples /
    min_cluster_size with the released values. ``revert_threshold=0.05`` is the released
    ``filter_large_diff``. Returns a :class:`GroupingResult`; the new weights have the input's
    type, shape, dtype and device, labels have the input's leading shape.
    """
    if preset is not None:
        eps, min_samples, min_cluster_size = PRESETS[preset]
    is_torch = isinstance(weights, torch.Tensor)
    arr = weights.detach().float().cpu().numpy() if is_torch else np.asarray(weights)
    lead, n = arr.shape[:-1], arr.shape[-1]
    batched = arr.ndim == 4
    flat = arr.reshape((lead[0] if batched else 1), -1, n)
    out_w, out_l, out_r, clusters, noise, used = [], [], [], [], [], "none"
    for b in range(flat.shape[0]):
        w, lab, rev, nf, used = group_points(
            flat[b], eps=eps, min_samples=min_samples, min_cluster_size=min_cluster_size,
            allow_single_cluster=allow_single_cluster, revert_threshold=revert_threshold,
            backend=backend, fit_points=fit_points, seed=seed)
        out_w.append(w), out_l.append(lab), out_r.append(rev)
        clusters.append(int(lab.max()) + 1), noise.append(nf)
    new = np.stack(out_w).reshape(arr.shape)
    labels = np.stack(out_l).reshape(lead)
    reverted = np.stack(out_r).reshape(lead)
    if is_torch:
        new_w = torch.as_tensor(new, dtype=weights.dtype, device=weights.device)
    else:
        new_w = new.astype(arr.dtype if np.issubdtype(arr.dtype, np.floating) else np.float64)
    return GroupingResult(new_w, labels, reverted, clusters, noise, used)
