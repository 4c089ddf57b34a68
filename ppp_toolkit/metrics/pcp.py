"""Percentage of correct parts (PCP) of 3D limbs, as used on Shelf / Campus.

A limb ``(a, b)`` (``skeleton.limbs_pcp``) is correct in a frame when *both* predicted
endpoints lie within ``alpha`` (default 0.5) times the ground-truth limb length of their
ground-truth positions: ``|p_a - g_a| <= alpha L`` and ``|p_b - g_b| <= alpha L`` with
``L = |g_a - g_b|``.

Shapes: ``pred``/``gt`` ``(F, J, 3)`` mm, ``limbs`` ``(L, 2)`` joint indices.  Output
``correct (F, L)`` float: 1.0 / 0.0 (a NaN prediction is incorrect), NaN where the ground
truth of the limb is missing (not counted).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError


def correct_parts(
    pred: np.ndarray, gt: np.ndarray, limbs, alpha: float = 0.5, errors: np.ndarray | None = None
) -> np.ndarray:
    """``correct (F, L)``; ``errors (F, J)`` = ``|pred - gt|`` per joint when already computed."""
    p, g = np.asarray(pred, dtype=float), np.asarray(gt, dtype=float)
    if p.shape != g.shape or p.ndim != 3 or p.shape[-1] != 3:
        raise InputError(f"pred and gt must both be (F, J, 3); got {p.shape} and {g.shape}")
    if not alpha > 0:
        raise InputError(f"PCP alpha must be > 0, got {alpha}")
    lb = np.asarray(limbs, dtype=int).reshape(-1, 2)
    a, b = lb[:, 0], lb[:, 1]
    from .mpjpe import _norm3

    e = _norm3(p - g) if errors is None else np.asarray(errors, dtype=float)  # (F, J) endpoint errors
    L = _norm3(g[:, a] - g[:, b])  # (F, L) GT limb lengths
    with np.errstate(invalid="ignore"):
        ok = (e[:, a] <= alpha * L) & (e[:, b] <= alpha * L)  # False where NaN
    return np.where(np.isfinite(L), ok.astype(float), np.nan)


def pcp(correct: np.ndarray) -> float:
    c = np.asarray(correct, dtype=float)
    f = np.isfinite(c)
    return float(c[f].mean()) if f.any() else float("nan")
