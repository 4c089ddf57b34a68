"""3D joint-position errors: MPJPE, root-relative, Procrustes (PA) and scale-normalised (N).

Pure functions over arrays; shapes ``pred``/``gt`` ``(F, J, 3)`` in mm, outputs ``(F, J)``
per-joint Euclidean errors in mm (NaN where the prediction or the ground truth of that
joint is NaN, or where an alignment is undefined).  Means over frames and joints are taken
in :mod:`ppp_toolkit.metrics.report`, which also counts the NaNs.

- ``joint_errors``: absolute error ``|pred - gt|`` (MPJPE).
- ``root_relative_errors``: both poses translated so that their root joint is at the
  origin (frames whose root is NaN in either get NaN).
- ``procrustes_errors`` (PA-MPJPE): per frame, the similarity transform (rotation,
  translation and, by default, a scale) minimising the squared error over the finite
  joints (Umeyama 1991, vectorised batched SVD, reflections excluded) is applied to the
  prediction; frames with fewer than 3 finite joints get NaN.
- ``scaled_errors`` (N-MPJPE, Rhodin et al. 2018): root-relative poses, the prediction
  scaled by ``s = <pred, gt> / <pred, pred>`` (least squares over the finite joints).
- ``pck`` / ``auc``: share of finite joint errors ``<=`` a threshold; AUC is the mean PCK
  over the thresholds (default 0, 5, ..., 150 mm as in Mehta et al. 2017).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError

BLOCK = 32768  # frames per block: temporaries stay in the CPU cache


def _check(pred, gt):
    p, g = np.asarray(pred, dtype=float), np.asarray(gt, dtype=float)
    if p.ndim != 3 or p.shape[-1] != 3 or p.shape != g.shape:
        raise InputError(f"pred and gt must both be (F, J, 3); got {p.shape} and {g.shape}")
    return p, g


def _norm3(d):
    """Euclidean norm over the last axis of length 3 (faster than a reduction)."""
    return np.sqrt(d[..., 0] * d[..., 0] + d[..., 1] * d[..., 1] + d[..., 2] * d[..., 2])


def _blocked(fn, p, g, *args):
    out = np.empty(p.shape[:2])
    for a in range(0, len(p), BLOCK):
        out[a : a + BLOCK] = fn(p[a : a + BLOCK], g[a : a + BLOCK], *args)
    return out


def joint_errors(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-joint Euclidean errors ``(F, J)`` mm."""
    p, g = _check(pred, gt)
    return _blocked(lambda a, b: _norm3(a - b), p, g)


def root_relative_errors(pred: np.ndarray, gt: np.ndarray, root: int = 0) -> np.ndarray:
    """Errors ``(F, J)`` after moving each pose's root joint to the origin."""
    p, g = _check(pred, gt)
    return _blocked(lambda a, b: _norm3((a - a[:, root : root + 1]) - (b - b[:, root : root + 1])), p, g)


def _procrustes_block(p, g, scale):
    w = np.isfinite(p[..., 0] + p[..., 1] + p[..., 2] + g[..., 0] + g[..., 1] + g[..., 2])  # (n, J)
    n = w.sum(1)
    ok = n >= 3
    wf = w.astype(float)[..., None]
    n_safe = np.where(ok, n, 1.0)[:, None]
    p0, g0 = np.where(w[..., None], p, 0.0), np.where(w[..., None], g, 0.0)
    mp = p0.sum(1) / n_safe
    mg = g0.sum(1) / n_safe
    P = (p0 - mp[:, None]) * wf
    G = (g0 - mg[:, None]) * wf
    H = P.transpose(0, 2, 1) @ G  # sum_j p_j g_j^T  (n, 3, 3)
    U, S, Vt = np.linalg.svd(H)
    V = Vt.transpose(0, 2, 1)
    d = np.sign(np.linalg.det(V @ U.transpose(0, 2, 1)))  # det(V U^T): -1 would be a reflection
    d = np.where(d == 0, 1.0, d)
    D = np.ones((len(p), 3))
    D[:, 2] = d
    R = (V * D[:, None, :]) @ U.transpose(0, 2, 1)  # V diag(D) U^T
    if scale:
        var_p = (P * P).sum((1, 2))
        s = np.where(var_p > 0, (S * D).sum(1) / np.where(var_p > 0, var_p, 1.0), np.nan)
    else:
        s = np.ones(len(p))
    out = s[:, None, None] * ((p - mp[:, None]) @ R.transpose(0, 2, 1)) + mg[:, None]
    out[~ok] = np.nan
    return out


def procrustes_align(pred: np.ndarray, gt: np.ndarray, scale: bool = True) -> np.ndarray:
    """``pred`` aligned onto ``gt`` per frame by a similarity (or rigid) transform ``(F, J, 3)``.

    Uses only joints finite in both; NaN for frames with < 3 such joints.
    """
    p, g = _check(pred, gt)
    out = np.empty_like(p)
    with np.errstate(invalid="ignore"):
        for a in range(0, len(p), BLOCK):
            out[a : a + BLOCK] = _procrustes_block(p[a : a + BLOCK], g[a : a + BLOCK], scale)
    return out


def procrustes_errors(pred: np.ndarray, gt: np.ndarray, scale: bool = True) -> np.ndarray:
    """PA-MPJPE per joint ``(F, J)`` mm (see :func:`procrustes_align`)."""
    p, g = _check(pred, gt)
    with np.errstate(invalid="ignore"):
        return _blocked(lambda a, b: _norm3(_procrustes_block(a, b, scale) - b), p, g)


def _scaled_block(p, g, root):
    p = p - p[:, root : root + 1]
    g = g - g[:, root : root + 1]
    w = np.isfinite(p[..., 0] + p[..., 1] + p[..., 2] + g[..., 0] + g[..., 1] + g[..., 2])[..., None]
    p0, g0 = np.where(w, p, 0.0), np.where(w, g, 0.0)
    num = (p0 * g0).sum((1, 2))
    den = (p0 * p0).sum((1, 2))
    s = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
    return _norm3(s[:, None, None] * p - g)


def scaled_errors(pred: np.ndarray, gt: np.ndarray, root: int = 0) -> np.ndarray:
    """N-MPJPE per joint ``(F, J)`` mm: root-relative, prediction scaled by least squares."""
    p, g = _check(pred, gt)
    return _blocked(_scaled_block, p, g, root)


def pck(errors: np.ndarray, threshold: float = 150.0) -> float:
    """Share of finite entries of ``errors`` that are ``<= threshold`` (NaN if none)."""
    e = np.asarray(errors, dtype=float)
    f = np.isfinite(e)
    n = int(f.sum())
    return float((e[f] <= threshold).sum() / n) if n else float("nan")


def auc(errors: np.ndarray, thresholds=tuple(range(0, 151, 5))) -> float:
    """Mean of :func:`pck` over ``thresholds`` (NaN if no finite error)."""
    e = np.asarray(errors, dtype=float)
    e = e[np.isfinite(e)]
    if e.size == 0:
        return float("nan")
    return float(np.mean([(e <= t).mean() for t in thresholds]))
