"""Compiled twin (numba) of :mod:`ppp_toolkit.types`' read checks of 2D keypoints and
confidences: one pass over the points instead of numpy's dozen (the streamed ``ppp
triangulate`` reads its chunks with it; :func:`ppp_toolkit.types.check_points` is the entry and
its numpy path the reference, tested equal bit for bit in tests/test_types_kernels.py)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .compiled import NJIT_OPTIONS


@njit(**NJIT_OPTIONS)
def scan_fix_points(kp, conf):  # pragma: no cover (compiled; its Python twin is checked in the tests)
    """One pass over ``kp (P, 2)`` and ``conf (P,)`` (float64, C-contiguous, written in place):
    returns ``(kp_inf, lo, hi, n_over_1)`` of the values as they were (``kp_inf``: a coordinate
    is +-inf; ``lo, hi``: min / max of ``conf`` ignoring NaN, NaN when every value is NaN;
    ``n_over_1``: confidences > 1), and fixes them as :func:`ppp_toolkit.types.check_points`'
    numpy path does: a point with a NaN coordinate gets both NaN and confidence 0, a NaN
    confidence 0, confidences above 1 clipped to 1 (only used when the checks pass: else the
    caller raises and drops the arrays)."""
    P = kp.shape[0]
    kp_inf = False
    lo = np.inf
    hi = -np.inf
    seen = False
    n_over = 0
    for p in range(P):
        x = kp[p, 0]
        y = kp[p, 1]
        c = conf[p]
        if math.isinf(x) or math.isinf(y):
            kp_inf = True
        if c == c:
            seen = True
            if c < lo:
                lo = c
            if c > hi:
                hi = c
            if c > 1.0:
                n_over += 1
                c = 1.0
        else:
            c = 0.0
        if x != x or y != y:
            kp[p, 0] = np.nan
            kp[p, 1] = np.nan
            c = 0.0
        conf[p] = c
    if not seen:
        lo = np.nan
        hi = np.nan
    return kp_inf, lo, hi, n_over
