"""Bone lengths and their training statistics.

``bone_lengths`` gives ``(F, B)`` lengths (input units, mm in the library) for the
skeleton's bones ``skeleton.bones`` (parent, child), in that order.  :class:`BoneStats`
(a scikit-learn style estimator) keeps robust statistics per bone over training frames:
``median_ (B,)``, ``mad_ (B,)`` (median absolute deviation), ``spread_ (B,)`` =
``1.4826 * mad_`` (a robust standard deviation), ``q01_``/``q99_ (B,)`` quantiles,
``n_samples_ (B,)`` finite lengths used.  They are the reference when no ground truth is
given and a prior reference is asked for (``ppp score --bone-ref prior``).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError, NotFittedError
from ..skeleton import Skeleton

MAD_TO_SIGMA = 1.4826


def bone_lengths(joints3d: np.ndarray, skeleton: Skeleton) -> np.ndarray:
    """Lengths ``(F, B)`` of poses ``(F, J, 3)``; NaN where an endpoint is NaN."""
    X = np.asarray(joints3d)
    if X.ndim != 3 or X.shape[1:] != (skeleton.n_joints, 3):
        raise InputError(f"bone_lengths: expected poses of shape (F, {skeleton.n_joints}, 3), got {X.shape}")
    b = skeleton.bones
    out = np.empty((X.shape[0], len(b)))
    step = 16384  # component-major blocks that stay in the CPU cache
    for a in range(0, X.shape[0], step):
        Xc = np.ascontiguousarray(X[a : a + step].transpose(2, 1, 0), dtype=float)  # (3, J, n)
        d = Xc[:, b[:, 1]] - Xc[:, b[:, 0]]  # (3, B, n)
        out[a : a + step] = np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).T
    return out


class BoneStats:
    """Robust per-bone length statistics (see module docstring)."""

    def __init__(self, bone_names: tuple[str, ...] | None = None):
        self.bone_names = bone_names

    def fit(self, lengths: np.ndarray) -> "BoneStats":
        """Fit on lengths ``(N, B)`` (NaN ignored per bone); returns ``self``."""
        L = np.asarray(lengths, dtype=float)
        if L.ndim != 2:
            raise InputError(f"BoneStats.fit: expected lengths of shape (N, B), got {L.shape}")
        n = np.isfinite(L).sum(0)
        if np.any(n == 0):
            raise InputError("BoneStats.fit: a bone has no finite length")
        self.median_ = np.nanmedian(L, axis=0)
        self.mad_ = np.nanmedian(np.abs(L - self.median_), axis=0)
        self.spread_ = MAD_TO_SIGMA * self.mad_
        self.q01_ = np.nanquantile(L, 0.01, axis=0)
        self.q99_ = np.nanquantile(L, 0.99, axis=0)
        self.n_samples_ = n.astype(np.int64)
        return self

    def _check(self):
        if not hasattr(self, "median_"):
            raise NotFittedError("BoneStats is not fitted yet; call fit(lengths) first")

    def to_arrays(self) -> dict:
        self._check()
        d = {
            "median": self.median_,
            "mad": self.mad_,
            "spread": self.spread_,
            "q01": self.q01_,
            "q99": self.q99_,
            "n_samples": self.n_samples_,
            "units": "mm",
        }
        if self.bone_names is not None:
            d["names"] = np.array(self.bone_names)
        return d

    @classmethod
    def from_arrays(cls, d: dict, where: str = "bones") -> "BoneStats":
        try:
            names = d.get("names")
            s = cls(tuple(str(x) for x in names) if names is not None else None)
            s.median_ = np.asarray(d["median"], float)
            s.mad_ = np.asarray(d["mad"], float)
        except KeyError as e:
            raise InputError(f"{where}: missing key {e} (expected median, mad)") from None
        s.spread_ = np.asarray(d.get("spread", MAD_TO_SIGMA * s.mad_), float)
        s.q01_ = np.asarray(d.get("q01", s.median_), float)
        s.q99_ = np.asarray(d.get("q99", s.median_), float)
        s.n_samples_ = np.asarray(d.get("n_samples", np.zeros_like(s.median_)), np.int64)
        return s
