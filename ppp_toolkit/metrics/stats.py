"""Additive statistics: sums of per-frame arrays per group, and safe ratios.

The building blocks of every metric's accumulate and derive steps (TrackEval's pattern):
a metric is a ratio of sums, so sums over sequences combine by addition.
"""

from __future__ import annotations

import math

import numpy as np


class Grouper:
    """Sums of ``(F, ...)`` arrays per group code (one slice per group of the frames sorted by code).

    Args:
        codes: ``(F,)`` int group of each frame, in ``[0, n_groups)``.
        n_groups: G.
    """

    def __init__(self, codes: np.ndarray, n_groups: int):
        self.n = n_groups
        self.codes = codes
        self.counts = np.bincount(codes, minlength=n_groups)
        if len(codes) < 2 or np.all(codes[1:] >= codes[:-1]):
            self.order = None  # already grouped (frames sorted by sequence): no copy
        else:
            self.order = np.argsort(codes, kind="stable")
        ends = np.cumsum(self.counts)
        self.slices = [slice(int(e - c), int(e)) for c, e in zip(self.counts, ends)]

    def sum(self, X: np.ndarray) -> np.ndarray:
        """``(F, ...) -> (G, ...)``; bool arrays are counted (int64)."""
        X = np.asarray(X)
        Xs = X if self.order is None else X[self.order]
        if X.dtype == bool:
            return np.stack([np.count_nonzero(Xs[s], axis=0) for s in self.slices]).astype(np.int64)
        return np.stack([Xs[s].sum(0) for s in self.slices])


def fin_sum(E: np.ndarray, g: Grouper) -> tuple[np.ndarray, np.ndarray]:
    """Sum and count of the finite entries of ``E (F, ...)`` per group: two ``(G, ...)`` arrays."""
    f = np.isfinite(E)
    return g.sum(np.where(f, E, 0.0)), g.sum(f)


def ratio(a, b) -> np.ndarray:
    """``a / b`` elementwise, NaN where ``b == 0``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(b > 0, a / np.where(b > 0, b, 1), np.nan)


def num(x) -> float | None:
    """A JSON number: float, or None when not finite."""
    x = float(x)
    return None if not math.isfinite(x) else x
