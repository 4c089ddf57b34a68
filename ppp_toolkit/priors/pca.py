"""PCA of KCS hop features, fitted by streaming moments.

Features (Wan et al.'s multi-hop KCS): for a canonical pose ``Y (J, 3)`` (root-relative,
yaw-normalised, mm; see :mod:`ppp_toolkit.priors.canonical`) the hop-``s`` feature is
``V_s = kron(C_s, I3) @ vec(Y)`` where ``vec`` flattens ``(J, 3)`` row-major to
``[x0, y0, z0, x1, ...]``; equivalently ``(C_s @ Y)`` of shape ``(K_s, 3)`` flattened the
same way.  Hop 0 = joint positions, hop 1 = bone vectors (child - parent), hop 2 = vectors
between joints two bones apart.

Fitting streams: :class:`MomentAccumulator` keeps ``n``, ``sum(x - shift)`` and
``sum((x - shift)(x - shift)^T)`` in float64 (``shift`` = the first chunk's mean, which
keeps the sums well conditioned), so memory is ``O((3K)^2)`` whatever the number of
frames.  :func:`pca_from_moments` eigendecomposes the sample covariance (``ddof = 1``, as
``numpy.cov`` and scikit-learn) and keeps *all* ``3K_s`` components, sorted by decreasing
variance, each signed so that its dot product with a fixed generic vector is positive
(a deterministic sign, stable under re-fitting).
"""

from __future__ import annotations

import numpy as np

from ..errors import DataError, InputError
from ..skeleton import Skeleton
from .bundle import HopPCA


def hop_features(canonical: np.ndarray, skeleton: Skeleton, hop: int) -> np.ndarray:
    """Canonical poses ``(F, J, 3)`` mm -> hop features ``(F, 3K_s)`` mm (``kron(C_s, I3) vec(Y)``)."""
    Y = np.asarray(canonical, dtype=float)
    if Y.ndim != 3 or Y.shape[1:] != (skeleton.n_joints, 3):
        raise InputError(f"hop_features: expected poses (F, {skeleton.n_joints}, 3), got {Y.shape}")
    C = skeleton.C(hop)
    return np.einsum("kj,fjc->fkc", C, Y).reshape(len(Y), -1)


def feature_size(skeleton: Skeleton, hop: int) -> int:
    """``3 K_s``: the length of the hop-``s`` feature vector."""
    return 3 * skeleton.C(hop).shape[0]


def centred_sums(X: np.ndarray, shift: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """``(N, sum(Z), Z^T Z)`` of features ``X (N, D)`` about ``shift (D,)`` (``Z = X - shift``):
    what :meth:`MomentAccumulator.update` adds, computed where the chunk is."""
    Z = np.asarray(X, dtype=np.float64) - shift
    return len(Z), Z.sum(0), Z.T @ Z


class MomentAccumulator:
    """Streaming first and second moments of feature vectors ``(N, D)`` in float64."""

    def __init__(self, dim: int):
        self.dim = int(dim)
        self.n = 0
        self.shift: np.ndarray | None = None
        self.s1 = np.zeros(self.dim)
        self.s2 = np.zeros((self.dim, self.dim))

    def update(self, X: np.ndarray) -> None:
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.dim:
            raise InputError(f"MomentAccumulator: expected (N, {self.dim}) features, got {X.shape}")
        if len(X) == 0:
            return
        if self.shift is None:
            self.shift = X.mean(0)
        self.add_sums(self.shift, *centred_sums(X, self.shift))

    def add_sums(self, shift: np.ndarray, n: int, s1: np.ndarray, s2: np.ndarray) -> None:
        """Add the sums :func:`centred_sums` computed (elsewhere, e.g. in a worker) about
        ``shift``, which must be this accumulator's shift (or becomes it when it has none):
        adding the sums of the chunks in order gives bit for bit what :meth:`update` gives."""
        if n == 0:
            return
        if self.shift is None:
            self.shift = np.asarray(shift, dtype=np.float64)
        elif shift is not self.shift and not np.array_equal(shift, self.shift):
            raise InputError("MomentAccumulator.add_sums: the sums were taken about another shift (use merge)")
        self.n += int(n)
        self.s1 += s1
        self.s2 += s2

    def merge(self, other: "MomentAccumulator") -> None:
        """Add another accumulator's moments (e.g. from a parallel worker)."""
        if other.n == 0:
            return
        if self.n == 0:
            self.n, self.shift, self.s1, self.s2 = other.n, other.shift.copy(), other.s1.copy(), other.s2.copy()
            return
        d = other.shift - self.shift  # re-express other's sums about self.shift
        s1 = other.s1 + other.n * d
        s2 = other.s2 + np.outer(other.s1, d) + np.outer(d, other.s1) + other.n * np.outer(d, d)
        self.n += other.n
        self.s1 += s1
        self.s2 += s2

    def mean(self) -> np.ndarray:
        if self.n == 0:
            raise DataError("no samples accumulated")
        return self.shift + self.s1 / self.n

    def covariance(self, ddof: int = 1) -> np.ndarray:
        if self.n == 0:
            raise DataError("no samples accumulated")
        m = self.s1 / self.n
        denom = max(self.n - ddof, 1)
        C = (self.s2 - self.n * np.outer(m, m)) / denom
        return 0.5 * (C + C.T)


def pca_from_moments(acc: MomentAccumulator, hop: int) -> HopPCA:
    """Full PCA (all ``3K`` components) from accumulated moments."""
    cov = acc.covariance(ddof=1)
    w, U = np.linalg.eigh(cov)
    order = np.argsort(w)[::-1]
    w = np.clip(w[order], 0.0, None)
    comps = U[:, order].T  # (D, 3K) orthonormal rows
    signs = np.sign(comps @ _sign_probe(comps.shape[1]))
    signs[signs == 0] = 1.0
    comps = comps * signs[:, None]
    total = float(np.trace(cov))
    ratio = w / total if total > 0 else np.zeros_like(w)
    return HopPCA(
        hop=hop,
        mean=acc.mean(),
        components=comps,
        explained_variance=w,
        explained_variance_ratio=ratio,
        total_variance=total,
        n_samples=int(acc.n),
    )


def _sign_probe(n: int) -> np.ndarray:
    """Fixed generic vector: each component is signed so that its dot product with it is > 0.

    (Largest-entry-positive is ambiguous for mirror-symmetric data, whose components have
    entries of equal magnitude and opposite sign.)
    """
    i = np.arange(n, dtype=float)
    return 1.0 + 0.5 * np.sin(1.7 * i + 0.3) + i / (3.0 * max(n, 1))


def fit_pca(X: np.ndarray, hop: int = 0) -> HopPCA:
    """One-shot PCA of features ``(N, D)`` (same result as streaming; for tests and small data)."""
    X = np.asarray(X, dtype=float)
    acc = MomentAccumulator(X.shape[1])
    acc.update(X)
    return pca_from_moments(acc, hop)


def project(h: HopPCA, X: np.ndarray, D: int | None = None) -> np.ndarray:
    """Features ``(N, 3K)`` -> reconstruction from the top ``D`` components ``(N, 3K)``."""
    M = h.components[: (D if D is not None else h.dim)]
    Z = (np.asarray(X, float) - h.mean) @ M.T
    return h.mean + Z @ M
