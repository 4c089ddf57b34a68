"""Compiled kernels of :func:`ppp_toolkit.triangulation.triangulate` (numba; default backend).

The same algorithm as the numpy backend (:mod:`.dlt`, :mod:`.holistic`, :mod:`.robust`
driven by ``triangulation.backends.numba``), reorganised so that one frame is one unit of
work: every kernel loops over the frames of its arguments and keeps a frame's views,
joints and its 51×51 holistic system in registers and the L1 cache, with the loops over
joints (or over a buffer of points) innermost and branch-free so that they run in SIMD
lanes.  The kernels release the GIL (``nogil``); the caller runs them on contiguous
slices of frames in a thread pool, one thread per core.  Each frame is computed
independently of the others, so the result does not depend on the number of threads or
on the slicing (bit for bit).  Compiled on first use and cached on disk (numba
``cache=True``; ~15 s once per installation).  The numpy backend stays the reference: the two
agree to 1e-6 mm on real data (tested), the differences being float rounding and where
each stops its conjugate-gradient iteration (below ``tol``).

Kernels (all arrays C-contiguous float64 unless said; ``F`` frames, ``V`` views, ``J`` joints):

- :func:`undistort` ``kp (F, V, J, 2)`` px -> normalised undistorted points ``x, y
  (F, V, J)`` (fixed-point start, then :data:`NEWTON_STEPS` float64 Newton steps with the
  analytic Jacobian of the OpenCV model ``[k1, k2, p1, p2, k3]``) and ``failed (F, V, J)``
  where the residual is still above ``tol`` after more steps (the caller hands those to
  the camera's own method).
- :func:`algebraic` per (frame, joint): validity, the confidence-weighted DLT on the
  basis of :func:`.dlt.camera_basis`, the depth ("angle") normalisation and the IRLS
  steps -> ``X (F, J, 3)``, final squared row weights ``w2`` and IRLS base weights
  ``base = c² · usable · depth factor`` ``(F, V, J)``, ``valid (F, V, J)``.
- :func:`holistic` per frame: the HT solves of the robust schedule (the first with AT's
  weights, then IRLS re-weighting from the HT pose), each a block-Jacobi preconditioned
  CG on ``(D_f + P) Z = b_f`` in the canonical frame (see :mod:`.holistic`), intermediate
  solves with a fixed number of steps, the last to ``tol`` (a dense Cholesky solve if it
  has not converged after ``max_iter`` steps).
- :func:`finish` per frame: reprojection errors in ideal pixels, per-camera sums, the
  poses rotated back into the world of the rig.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ..compiled import NJIT_OPTIONS

#: float64 Newton steps of the undistortion after the fixed-point start, for every point
#: (quadratic convergence: after two, < 5e-15 normalised (6e-12 px) over the whole image of
#: the Human3.6M cameras; points with a larger residual get more steps)
NEWTON_STEPS = 2
#: residual ``|distort(x) - x_d|`` (normalised units) an undistorted point must reach
#: (1e-12 ~ 1e-9 px)
UNDISTORT_RESIDUAL = 1e-12


_OPTS = NJIT_OPTIONS  # disk cache when numba can keep one (ppp_toolkit/compiled.py)


# ---------------------------------------------------------------------- undistortion
#: frames per work item of :func:`undistort`: their points of one camera are gathered into
#: a contiguous buffer so that the Newton loop runs in SIMD lanes
UNDISTORT_GROUP = 64
#: extra (scalar) Newton steps for a point whose residual is still above the tolerance
EXTRA_STEPS = 20


@njit(inline="always", **_OPTS)
def _distortion_error(x, y, xd, yd, k1, k2, p1, p2, k3):
    """``distort(x, y) - (xd, yd)`` and the terms the Jacobian shares with it
    (``xx, yy, xy, r2`` and the radial factor)."""
    xx = x * x
    yy = y * y
    xy = x * y
    r2 = xx + yy
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    ex = x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx) - xd
    ey = y * rad + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy - yd
    return ex, ey, xx, yy, xy, r2, rad


@njit(inline="always", **_OPTS)
def _newton(x, y, xd, yd, k1, k2, p1, p2, k3):
    """One Newton step of ``distort(x, y) = (xd, yd)`` (analytic Jacobian)."""
    ex, ey, xx, yy, xy, r2, rad = _distortion_error(x, y, xd, yd, k1, k2, p1, p2, k3)
    dr = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2))
    a = rad + xx * dr + 2.0 * p1 * y + 6.0 * p2 * x
    b = xy * dr + 2.0 * p1 * x + 2.0 * p2 * y
    d = rad + yy * dr + 6.0 * p1 * y + 2.0 * p2 * x
    idet = 1.0 / (a * d - b * b)
    return x - (d * ex - b * ey) * idet, y - (a * ey - b * ex) * idet


@njit(inline="always", **_OPTS)
def _distortion_residual(x, y, xd, yd, k1, k2, p1, p2, k3):
    """``max |distort(x, y) - (xd, yd)|`` (normalised units)."""
    ex, ey, _, _, _, _, _ = _distortion_error(x, y, xd, yd, k1, k2, p1, p2, k3)
    return max(abs(ex), abs(ey))


@njit(**_OPTS)
def undistort(kp, K, dist, has_dist, tol, x_out, y_out, failed):
    """Pixels ``kp (F, V, J, 2)`` -> normalised points ``x_out, y_out (F, V, J)`` (NaN stays NaN).

    ``K (V, 3, 3)``, ``dist (V, 5)`` OpenCV ``[k1, k2, p1, p2, k3]``, ``has_dist (V,)``
    bool.  Fixed-point start and :data:`NEWTON_STEPS` Newton steps for every point (a
    branch-free loop over a contiguous buffer: SIMD), then up to :data:`EXTRA_STEPS` more
    for the points whose residual ``|distort(x) - x_d|`` is still above ``tol``;
    ``failed (F, V, J)`` marks the finite points that still miss it (the caller redoes them
    with the camera's own method)."""
    F, V, J = kp.shape[0], kp.shape[1], kp.shape[2]
    G = UNDISTORT_GROUP
    n_groups = (F + G - 1) // G
    for g in range(n_groups):
        f0 = g * G
        f1 = min(F, f0 + G)
        L = (f1 - f0) * J
        xd = np.empty(L)
        yd = np.empty(L)
        xs = np.empty(L)
        ys = np.empty(L)
        es = np.empty(L)
        k1 = k2 = p1 = p2 = k3 = 0.0
        for c in range(V):
            ifx = 1.0 / K[c, 0, 0]
            sk = K[c, 0, 1]
            cx = K[c, 0, 2]
            ify = 1.0 / K[c, 1, 1]
            cy = K[c, 1, 2]
            i = 0
            for f in range(f0, f1):
                for j in range(J):
                    yv = (kp[f, c, j, 1] - cy) * ify
                    yd[i] = yv
                    xd[i] = (kp[f, c, j, 0] - cx - sk * yv) * ifx
                    i += 1
            if has_dist[c]:
                k1 = dist[c, 0]
                k2 = dist[c, 1]
                p1 = dist[c, 2]
                p2 = dist[c, 3]
                k3 = dist[c, 4]
                for i in range(L):  # SIMD
                    xv = xd[i]
                    yv = yd[i]
                    r2 = xv * xv + yv * yv
                    irad = 1.0 / (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3)))
                    x = (xv - 2.0 * p1 * xv * yv - p2 * (r2 + 2.0 * xv * xv)) * irad
                    y = (yv - p1 * (r2 + 2.0 * yv * yv) - 2.0 * p2 * xv * yv) * irad
                    for _ in range(NEWTON_STEPS):
                        x, y = _newton(x, y, xv, yv, k1, k2, p1, p2, k3)
                    xs[i] = x
                    ys[i] = y
                    es[i] = _distortion_residual(x, y, xv, yv, k1, k2, p1, p2, k3)
            else:
                for i in range(L):
                    xs[i] = xd[i]
                    ys[i] = yd[i]
                    es[i] = 0.0
            i = 0
            for f in range(f0, f1):
                for j in range(J):
                    x = xs[i]
                    y = ys[i]
                    bad = False
                    e = es[i]
                    if not (e <= tol) and math.isfinite(xd[i]) and math.isfinite(yd[i]):
                        it = 0
                        while not (e <= tol) and it < EXTRA_STEPS:
                            x, y = _newton(x, y, xd[i], yd[i], k1, k2, p1, p2, k3)
                            e = _distortion_residual(x, y, xd[i], yd[i], k1, k2, p1, p2, k3)
                            it += 1
                        bad = not (e <= tol)
                    x_out[f, c, j] = x
                    y_out[f, c, j] = y
                    failed[f, c, j] = bad
                    i += 1


# ---------------------------------------------------------------------- 3×3 helpers
@njit(inline="always", **_OPTS)
def _residual(X0, X1, X2, R, t, v, xv, yv):
    """Normalised residual ``(x̃ - x_c/z_c, ỹ - y_c/z_c)`` of a point in view ``v`` (NaN behind the camera)."""
    xc = R[v, 0, 0] * X0 + R[v, 0, 1] * X1 + R[v, 0, 2] * X2 + t[v, 0]
    yc = R[v, 1, 0] * X0 + R[v, 1, 1] * X1 + R[v, 1, 2] * X2 + t[v, 1]
    zc = R[v, 2, 0] * X0 + R[v, 2, 1] * X1 + R[v, 2, 2] * X2 + t[v, 2]
    if zc > 0:
        iz = 1.0 / zc
        return xv - xc * iz, yv - yc * iz
    return np.nan, np.nan


# ---------------------------------------------------------------------- AT
@njit(inline="always", **_OPTS)
def _normals_j(xc, yc, w2, basis, V, J, M9):
    """Normal equations of every joint of a frame: ``M9 (9, J)`` = Σ_v w2[v, j] (coef · basis_v).

    ``xc, yc, w2 (V, J)`` with finite points (0 where missing; their weight is 0)."""
    for i in range(9):
        for j in range(J):
            M9[i, j] = 0.0
    for v in range(V):
        b00, b01, b02, b03, b04, b05, b06, b07, b08 = (
            basis[v, 0, 0],
            basis[v, 0, 1],
            basis[v, 0, 2],
            basis[v, 0, 3],
            basis[v, 0, 4],
            basis[v, 0, 5],
            basis[v, 0, 6],
            basis[v, 0, 7],
            basis[v, 0, 8],
        )
        b10, b11, b12, b13, b14, b15, b16, b17, b18 = (
            basis[v, 1, 0],
            basis[v, 1, 1],
            basis[v, 1, 2],
            basis[v, 1, 3],
            basis[v, 1, 4],
            basis[v, 1, 5],
            basis[v, 1, 6],
            basis[v, 1, 7],
            basis[v, 1, 8],
        )
        b20, b21, b22, b23, b24, b25, b26, b27, b28 = (
            basis[v, 2, 0],
            basis[v, 2, 1],
            basis[v, 2, 2],
            basis[v, 2, 3],
            basis[v, 2, 4],
            basis[v, 2, 5],
            basis[v, 2, 6],
            basis[v, 2, 7],
            basis[v, 2, 8],
        )
        b30, b31, b32, b33, b34, b35, b36, b37, b38 = (
            basis[v, 3, 0],
            basis[v, 3, 1],
            basis[v, 3, 2],
            basis[v, 3, 3],
            basis[v, 3, 4],
            basis[v, 3, 5],
            basis[v, 3, 6],
            basis[v, 3, 7],
            basis[v, 3, 8],
        )
        for j in range(J):  # SIMD over joints
            w = w2[v, j]
            xv = xc[v, j]
            yv = yc[v, j]
            c0 = w * (xv * xv + yv * yv)
            c1 = -w * xv
            c2 = -w * yv
            M9[0, j] += c0 * b00 + c1 * b10 + c2 * b20 + w * b30
            M9[1, j] += c0 * b01 + c1 * b11 + c2 * b21 + w * b31
            M9[2, j] += c0 * b02 + c1 * b12 + c2 * b22 + w * b32
            M9[3, j] += c0 * b03 + c1 * b13 + c2 * b23 + w * b33
            M9[4, j] += c0 * b04 + c1 * b14 + c2 * b24 + w * b34
            M9[5, j] += c0 * b05 + c1 * b15 + c2 * b25 + w * b35
            M9[6, j] += c0 * b06 + c1 * b16 + c2 * b26 + w * b36
            M9[7, j] += c0 * b07 + c1 * b17 + c2 * b27 + w * b37
            M9[8, j] += c0 * b08 + c1 * b18 + c2 * b28 + w * b38


@njit(inline="always", **_OPTS)
def _adj_sym3(a, b, c, d, e, f):
    """Adjugate (unique entries 00, 01, 02, 11, 12, 22) and determinant of the symmetric
    3×3 ``[[a, b, c], [b, d, e], [c, e, f]]``."""
    A00 = d * f - e * e
    A01 = c * e - b * f
    A02 = b * e - c * d
    return A00, A01, A02, a * f - c * c, b * c - a * e, a * d - b * b, a * A00 + b * A01 + c * A02


@njit(inline="always", **_OPTS)
def _solve_j(M9, rtol, J, Xs, keep):
    """Solve every joint's ``A X = -g`` (adjugate) into ``Xs (3, J)``; singular systems
    (``det A <= rtol (tr A / 3)³``) give NaN, or keep the old value where ``keep``."""
    nan = np.nan
    inf = np.inf
    for j in range(J):  # SIMD over joints
        a = M9[0, j]
        b = M9[1, j]
        c = M9[2, j]
        d = M9[3, j]
        e = M9[4, j]
        f = M9[5, j]
        A00, A01, A02, A11, A12, A22, det = _adj_sym3(a, b, c, d, e, f)
        tr = (a + d + f) * (1.0 / 3.0)
        inv = -1.0 / det
        g0 = M9[6, j]
        g1 = M9[7, j]
        g2 = M9[8, j]
        x0 = (A00 * g0 + A01 * g1 + A02 * g2) * inv
        x1 = (A01 * g0 + A11 * g1 + A12 * g2) * inv
        x2 = (A02 * g0 + A12 * g1 + A22 * g2) * inv
        ok = (det > rtol * tr * tr * tr) & (abs(x0) < inf) & (abs(x1) < inf) & (abs(x2) < inf)
        if keep:
            Xs[0, j] = x0 if ok else Xs[0, j]
            Xs[1, j] = x1 if ok else Xs[1, j]
            Xs[2, j] = x2 if ok else Xs[2, j]
        else:
            Xs[0, j] = x0 if ok else nan
            Xs[1, j] = x1 if ok else nan
            Xs[2, j] = x2 if ok else nan


@njit(inline="always", **_OPTS)
def _irls_j(Xs, xc, yc, base, R, t, scale, kernel, V, J, w2):
    """IRLS weights of every (view, joint) of a frame from the poses ``Xs (3, J)`` (NaN
    joints: weight 1): ``w2 = ω · base``."""
    inv_s2 = 1.0 / (scale * scale)
    inf = np.inf
    for v in range(V):
        r00, r01, r02, t0 = R[v, 0, 0], R[v, 0, 1], R[v, 0, 2], t[v, 0]
        r10, r11, r12, t1 = R[v, 1, 0], R[v, 1, 1], R[v, 1, 2], t[v, 1]
        r20, r21, r22, t2 = R[v, 2, 0], R[v, 2, 1], R[v, 2, 2], t[v, 2]
        for j in range(J):  # SIMD over joints
            X0 = Xs[0, j]
            X1 = Xs[1, j]
            X2 = Xs[2, j]
            zc = r20 * X0 + r21 * X1 + r22 * X2 + t2
            iz = 1.0 / zc
            rx = xc[v, j] - (r00 * X0 + r01 * X1 + r02 * X2 + t0) * iz
            ry = yc[v, j] - (r10 * X0 + r11 * X1 + r12 * X2 + t1) * iz
            e2 = rx * rx + ry * ry
            if kernel == 0:
                om = 1.0 / (1.0 + e2 * inv_s2)
            else:
                om = min(1.0, scale / math.sqrt(e2))
            om = om if (zc > 0) & (abs(om) < inf) else 1.0
            w2[v, j] = om * base[v, j]


@njit(**_OPTS)
def algebraic(
    x,
    y,
    conf,
    use_conf,
    min_views,
    R,
    t,
    basis,
    angle,
    n_irls,
    scale,
    kernel,
    rtol,
    X,
    w2_out,
    base_out,
    valid_out,
    usable_out,
):
    """LT / AT of every (frame, joint); see the module docstring.

    ``x, y (F, V, J)`` normalised points (NaN = missing), ``conf (F, V, J)`` (ignored when
    ``use_conf`` is False: LT), ``R (V, 3, 3)``, ``t (V, 3)``, ``basis (V, 4, 9)`` of the
    cameras; ``angle``: depth normalisation; ``n_irls`` IRLS steps (0 = plain).  Writes
    ``X (F, J, 3)`` (NaN below ``min_views`` or singular), ``w2_out``, ``base_out``,
    ``valid_out (F, V, J)`` and ``usable_out (F, J)``.  Loops over joints are innermost
    and branch-free (SIMD)."""
    F, V, J = x.shape
    inf = np.inf
    for f in range(F):
        xc = np.empty((V, J))
        yc = np.empty((V, J))
        w2 = np.empty((V, J))
        base = np.empty((V, J))
        zz = np.empty((V, J))
        M9 = np.empty((9, J))
        Xs = np.empty((3, J))
        cnt = np.zeros(J, np.int64)
        zsum = np.empty(J)
        nz = np.empty(J)
        for v in range(V):
            for j in range(J):
                xv = x[f, v, j]
                yv = y[f, v, j]
                cf = conf[f, v, j] if use_conf else 1.0
                ok = (abs(xv) < inf) & (abs(yv) < inf) & (cf > 0)
                xc[v, j] = xv if ok else 0.0
                yc[v, j] = yv if ok else 0.0
                c2 = cf * cf
                w2[v, j] = c2 if ok else 0.0
                valid_out[f, v, j] = ok
                cnt[j] += ok
        for j in range(J):
            usable_out[f, j] = cnt[j] >= min_views
        for v in range(V):
            for j in range(J):
                w2[v, j] = w2[v, j] if cnt[j] >= min_views else 0.0
                base[v, j] = w2[v, j]
        _normals_j(xc, yc, w2, basis, V, J, M9)
        _solve_j(M9, rtol, J, Xs, False)
        if angle:
            for j in range(J):
                zsum[j] = 0.0
                nz[j] = 0.0
            for v in range(V):
                r20, r21, r22, t2 = R[v, 2, 0], R[v, 2, 1], R[v, 2, 2], t[v, 2]
                for j in range(J):
                    z = r20 * Xs[0, j] + r21 * Xs[1, j] + r22 * Xs[2, j] + t2  # NaN for NaN joints
                    ok = (w2[v, j] > 0) & (z > 0)
                    zz[v, j] = z if ok else np.nan
                    zsum[j] += z if ok else 0.0
                    nz[j] += 1.0 if ok else 0.0
            for v in range(V):
                for j in range(J):
                    q = zsum[j] / nz[j] / zz[v, j]
                    q = q * q
                    fw = q if abs(q) < inf else 1.0  # NaN where undefined -> 1
                    w2[v, j] *= fw
                    base[v, j] *= fw
            _normals_j(xc, yc, w2, basis, V, J, M9)
            _solve_j(M9, rtol, J, Xs, True)
        for _ in range(n_irls):
            _irls_j(Xs, xc, yc, base, R, t, scale, kernel, V, J, w2)
            _normals_j(xc, yc, w2, basis, V, J, M9)
            _solve_j(M9, rtol, J, Xs, True)
        for j in range(J):
            ok = cnt[j] >= min_views
            X[f, j, 0] = Xs[0, j] if ok else np.nan
            X[f, j, 1] = Xs[1, j] if ok else np.nan
            X[f, j, 2] = Xs[2, j] if ok else np.nan
        for v in range(V):
            for j in range(J):
                w2_out[f, v, j] = w2[v, j]
                base_out[f, v, j] = base[v, j]


# ---------------------------------------------------------------------- HT
#: frames solved together by :func:`holistic`: the prior product of a CG step is one
#: ``(3J × 3J) @ (3J × HT_GROUP)`` BLAS GEMM (4-5× faster per frame than a matrix-vector
#: product); every other step is per frame (vectorised over the group), so a frame's result
#: does not depend on the other frames of its group
HT_GROUP = 64


@njit(**_OPTS)
def _gmatvec(A6, P, p, out, J, G):
    """``out[:, g] = (blockdiag(A6[..., g]) + P) p[:, g]``; ``p, out (3J, G)``, ``A6 (6, J, G)``."""
    np.dot(P, p, out)
    for j in range(J):
        for g in range(G):  # SIMD over frames
            p0 = p[j, g]
            p1 = p[J + j, g]
            p2 = p[2 * J + j, g]
            out[j, g] += A6[0, j, g] * p0 + A6[1, j, g] * p1 + A6[2, j, g] * p2
            out[J + j, g] += A6[1, j, g] * p0 + A6[3, j, g] * p1 + A6[4, j, g] * p2
            out[2 * J + j, g] += A6[2, j, g] * p0 + A6[4, j, g] * p1 + A6[5, j, g] * p2


@njit(**_OPTS)
def _gprecond(B6, r, out, J, G):
    """``out[:, g] = blockdiag(B6[..., g]) r[:, g]`` (the inverse 3×3 diagonal blocks)."""
    for j in range(J):
        for g in range(G):
            r0 = r[j, g]
            r1 = r[J + j, g]
            r2 = r[2 * J + j, g]
            out[j, g] = B6[0, j, g] * r0 + B6[1, j, g] * r1 + B6[2, j, g] * r2
            out[J + j, g] = B6[1, j, g] * r0 + B6[3, j, g] * r1 + B6[4, j, g] * r2
            out[2 * J + j, g] = B6[2, j, g] * r0 + B6[4, j, g] * r1 + B6[5, j, g] * r2


@njit(**_OPTS)
def _gdot(a, b, out, n, G):
    """``out[g] = Σ_i a[i, g] b[i, g]`` (summed in the order of ``i`` for every frame)."""
    for g in range(G):
        out[g] = 0.0
    for i in range(n):
        for g in range(G):
            out[g] += a[i, g] * b[i, g]


@njit(inline="always", **_OPTS)
def _gdirection(B6, r, z, p, rz, tmp, beta, n, J, G):
    """The next search directions: ``z = M⁻¹ r``, ``β = (r·z) / rz``, ``p = z + β p``;
    ``rz`` becomes ``r·z``."""
    _gprecond(B6, r, z, J, G)
    _gdot(r, z, tmp, n, G)
    for g in range(G):
        beta[g] = tmp[g] / rz[g] if rz[g] > 0 else 0.0
        rz[g] = tmp[g]
    for i in range(n):
        for g in range(G):
            p[i, g] = z[i, g] + beta[g] * p[i, g]


@njit(**_OPTS)
def _gcg(A6, B6, P, rhs, xs, n, J, G, fixed, tol, max_iter, ws, vs, active, its, dense, M, b1, o1):
    """PCG on ``(blockdiag(A6) + P) xs[:, g] = rhs[:, g]`` for the ``G`` frames of a group,
    from ``xs``.  ``fixed > 0``: exactly that many steps (no test); else each frame until
    ``|r| <= tol · tr(D+P)/n`` (it then stops changing) or ``max_iter`` steps, and a dense
    Cholesky solve for the frames not converged by then.  Scratch ``ws (4, n, G)`` (r, z,
    p, q), ``vs (6, G)``; writes ``its (G,)`` steps and ``dense (G,)``."""
    r = ws[0]
    z = ws[1]
    p = ws[2]
    q = ws[3]
    rz = vs[0]
    pq = vs[1]
    rr = vs[2]
    thr = vs[3]
    alpha = vs[4]
    beta = vs[5]
    _gmatvec(A6, P, xs, q, J, G)
    for i in range(n):
        for g in range(G):
            r[i, g] = rhs[i, g] - q[i, g]
    _gprecond(B6, r, z, J, G)
    for i in range(n):
        for g in range(G):
            p[i, g] = z[i, g]
    _gdot(r, z, rz, n, G)
    for g in range(G):
        dense[g] = False
    if fixed > 0:
        for it in range(1, fixed + 1):
            _gmatvec(A6, P, p, q, J, G)
            _gdot(p, q, pq, n, G)
            for g in range(G):
                alpha[g] = rz[g] / pq[g] if pq[g] > 0 else 0.0
            for i in range(n):
                for g in range(G):
                    xs[i, g] += alpha[g] * p[i, g]
            if it == fixed:
                break
            for i in range(n):
                for g in range(G):
                    r[i, g] -= alpha[g] * q[i, g]
            _gdirection(B6, r, z, p, rz, pq, beta, n, J, G)
        for g in range(G):
            its[g] = fixed
        return
    for g in range(G):
        tr = 0.0
        for i in range(n):
            tr += P[i, i]
        for j in range(J):
            tr += A6[0, j, g] + A6[3, j, g] + A6[5, j, g]
        dbar = tr / n
        thr[g] = tol * tol * (dbar * dbar if dbar > 0 else 1.0)
        its[g] = 0
    _gdot(r, r, rr, n, G)
    n_active = 0
    for g in range(G):
        active[g] = rr[g] > thr[g]
        n_active += active[g]
    it = 0
    while n_active > 0 and it < max_iter:
        it += 1
        _gmatvec(A6, P, p, q, J, G)
        _gdot(p, q, pq, n, G)
        for g in range(G):  # a converged frame stops changing (alpha = 0)
            alpha[g] = rz[g] / pq[g] if (pq[g] > 0) & active[g] else 0.0
        for i in range(n):
            for g in range(G):
                xs[i, g] += alpha[g] * p[i, g]
                r[i, g] -= alpha[g] * q[i, g]
        _gdot(r, r, rr, n, G)
        n_active = 0
        for g in range(G):
            its[g] += active[g]
            active[g] = active[g] & (rr[g] > thr[g])
            n_active += active[g]
        if n_active == 0:
            break
        _gdirection(B6, r, z, p, rz, pq, beta, n, J, G)
    for g in range(G):  # not converged: a dense solve of the same system
        if not active[g]:
            continue
        dense[g] = True
        for a in range(n):
            for b in range(n):
                M[a, b] = P[a, b]
        for j in range(J):
            M[j, j] += A6[0, j, g]
            M[j, J + j] += A6[1, j, g]
            M[J + j, j] += A6[1, j, g]
            M[j, 2 * J + j] += A6[2, j, g]
            M[2 * J + j, j] += A6[2, j, g]
            M[J + j, J + j] += A6[3, j, g]
            M[J + j, 2 * J + j] += A6[4, j, g]
            M[2 * J + j, J + j] += A6[4, j, g]
            M[2 * J + j, 2 * J + j] += A6[5, j, g]
        for i in range(n):
            b1[i] = rhs[i, g]
        if _cholesky_solve(M, b1, o1, n):
            for i in range(n):
                xs[i, g] = o1[i]
        else:
            for i in range(n):
                xs[i, g] = np.nan


@njit(**_OPTS)
def _cholesky_solve(M, b, out, n):
    """Solve ``M out = b`` for a symmetric positive definite ``M (n, n)`` (overwritten by its
    Cholesky factor); False when ``M`` is not positive definite (or not finite)."""
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= M[j, k] * M[j, k]
        if not (s > 0):
            return False
        d = math.sqrt(s)
        M[j, j] = d
        for i in range(j + 1, n):
            s = M[i, j]
            for k in range(j):
                s -= M[i, k] * M[j, k]
            M[i, j] = s / d
    for i in range(n):  # L z = b
        s = b[i]
        for k in range(i):
            s -= M[i, k] * out[k]
        out[i] = s / M[i, i]
    for i in range(n - 1, -1, -1):  # Lᵀ x = z
        s = out[i]
        for k in range(i + 1, n):
            s -= M[k, i] * out[k]
        out[i] = s / M[i, i]
    return True


@njit(**_OPTS)
def _frame_start(X_at, f, J, root, mu0, c, s, rooting_at, x0, zr):
    """A frame's start pose ``x0 (3, J)`` (AT joints; missing ones at the mean of the
    others) and canonical root ``zr (3,)`` for the AT rooting; returns the number of
    triangulated joints (0: the frame is not solved)."""
    cnt = 0
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    for j in range(J):
        if math.isfinite(X_at[f, j, 0]) and math.isfinite(X_at[f, j, 1]) and math.isfinite(X_at[f, j, 2]):
            cnt += 1
            m0 += X_at[f, j, 0]
            m1 += X_at[f, j, 1]
            m2 += X_at[f, j, 2]
    zr[0] = zr[1] = zr[2] = 0.0
    if cnt == 0:
        return 0
    m0 /= cnt
    m1 /= cnt
    m2 /= cnt
    for j in range(J):
        if math.isfinite(X_at[f, j, 0]) and math.isfinite(X_at[f, j, 1]) and math.isfinite(X_at[f, j, 2]):
            x0[0, j], x0[1, j], x0[2, j] = X_at[f, j, 0], X_at[f, j, 1], X_at[f, j, 2]
        else:
            x0[0, j], x0[1, j], x0[2, j] = m0, m1, m2
    if rooting_at:
        X0, X1, X2 = X_at[f, root, 0], X_at[f, root, 1], X_at[f, root, 2]
        if math.isfinite(X0) and math.isfinite(X1) and math.isfinite(X2):
            zr[0], zr[1], zr[2] = c * X0 + s * X1, c * X1 - s * X0, X2
        else:  # align the mean pose to the triangulated joints
            for j in range(J):
                X0, X1, X2 = X_at[f, j, 0], X_at[f, j, 1], X_at[f, j, 2]
                if math.isfinite(X0) and math.isfinite(X1) and math.isfinite(X2):
                    zr[0] += c * X0 + s * X1 - mu0[j, 0]
                    zr[1] += c * X1 - s * X0 - mu0[j, 1]
                    zr[2] += X2 - mu0[j, 2]
            zr[0] /= cnt
            zr[1] /= cnt
            zr[2] /= cnt
        if not (math.isfinite(zr[0]) and math.isfinite(zr[1]) and math.isfinite(zr[2])):
            zr[0] = zr[1] = zr[2] = 0.0
    return cnt


@njit(inline="always", **_OPTS)
def _inv_sym3(a, b, c, d, e, f):
    """Inverse of the symmetric 3×3 ``[[a, b, c], [b, d, e], [c, e, f]]``: its six unique
    entries (00, 01, 02, 11, 12, 22)."""
    A00, A01, A02, A11, A12, A22, det = _adj_sym3(a, b, c, d, e, f)
    inv = 1.0 / det
    return A00 * inv, A01 * inv, A02 * inv, A11 * inv, A12 * inv, A22 * inv


@njit(**_OPTS)
def _frame_system(xc, yc, w2, x0, zr, c, s, basis, Pblk, qcm, Proot, J, V, M9, A6, B6, rhs, xs, g):
    """Write frame ``g``'s rotated data term ``A6[..., g]``, preconditioner ``B6[..., g]``,
    right-hand side ``rhs[:, g]`` and canonical start ``xs[:, g]`` from its points
    ``xc, yc (V, J)``, squared row weights ``w2 (V, J)``, pose ``x0 (3, J)`` and root ``zr``."""
    _normals_j(xc, yc, w2, basis, V, J, M9)
    C2 = c * c
    S2 = s * s
    CS = c * s
    for j in range(J):  # SIMD over joints
        a_ = M9[0, j]
        b_ = M9[1, j]
        c_ = M9[2, j]
        d_ = M9[3, j]
        e_ = M9[4, j]
        f_ = M9[5, j]
        # A' = R A Rᵀ, g' = R g with R = [[c, s, 0], [-s, c, 0], [0, 0, 1]]
        a2 = C2 * a_ + 2 * CS * b_ + S2 * d_
        b2 = CS * (d_ - a_) + (C2 - S2) * b_
        c2 = c * c_ + s * e_
        d2 = S2 * a_ - 2 * CS * b_ + C2 * d_
        e2 = c * e_ - s * c_
        A6[0, j, g] = a2
        A6[1, j, g] = b2
        A6[2, j, g] = c2
        A6[3, j, g] = d2
        A6[4, j, g] = e2
        A6[5, j, g] = f_
        g0 = c * M9[6, j] + s * M9[7, j]
        g1 = c * M9[7, j] - s * M9[6, j]
        g2 = M9[8, j]
        rhs[j, g] = qcm[j] - g0 + Proot[j, 0] * zr[0] + Proot[j, 1] * zr[1] + Proot[j, 2] * zr[2]
        rhs[J + j, g] = qcm[J + j] - g1 + Proot[J + j, 0] * zr[0] + Proot[J + j, 1] * zr[1] + Proot[J + j, 2] * zr[2]
        rhs[2 * J + j, g] = (
            qcm[2 * J + j]
            - g2
            + Proot[2 * J + j, 0] * zr[0]
            + Proot[2 * J + j, 1] * zr[1]
            + Proot[2 * J + j, 2] * zr[2]
        )
        # inverse of the diagonal block A' + P_jj
        B6[0, j, g], B6[1, j, g], B6[2, j, g], B6[3, j, g], B6[4, j, g], B6[5, j, g] = _inv_sym3(
            a2 + Pblk[0, j], b2 + Pblk[1, j], c2 + Pblk[2, j], d2 + Pblk[3, j], e2 + Pblk[4, j], f_ + Pblk[5, j]
        )
        # start: the current pose in the canonical frame
        xs[j, g] = c * x0[0, j] + s * x0[1, j]
        xs[J + j, g] = c * x0[1, j] - s * x0[0, j]
        xs[2 * J + j, g] = x0[2, j]


@njit(**_OPTS)
def holistic(
    x,
    y,
    w2_at,
    base,
    X_at,
    cs,
    sn,
    P,
    Pblk,
    qcm,
    Proot,
    rooting_at,
    root,
    mu0,
    seq,
    R,
    t,
    basis,
    n_solves,
    cg_steps,
    tol,
    max_iter,
    scale,
    kernel,
    Y,
    used_out,
    iters,
    dense,
):
    """HT of every frame (see the module docstring), :data:`HT_GROUP` frames at a time.

    ``x, y (F, V, J)`` normalised points, ``w2_at, base (F, V, J)`` from :func:`algebraic`,
    ``X_at (F, J, 3)`` AT poses (up-aligned world), ``cs, sn (F,)`` yaw, ``P (3J, 3J)``,
    ``Pblk (6, J)``, ``qcm (S, 3J)``, ``Proot (3J, 3)`` the model in coordinate-major order
    (one prior right-hand side per sequence: the self-calibrated means), ``mu0 (S, J, 3)``
    mean pose per sequence (AT-rooting fallback), ``seq (F,)`` each frame's row of ``qcm``
    and ``mu0``, ``R, t, basis`` of the up-aligned
    cameras; ``n_solves`` = 1 + IRLS steps; intermediate solves run ``cg_steps`` steps (0: to
    ``tol``).  Writes ``Y (F, J, 3)`` (NaN for unused frames), ``used_out (F,)``, ``iters
    (F,)`` CG steps of the last solve and ``dense (F,)``.  The groups start at frame 0 of
    the arguments: a caller that slices the frames at multiples of :data:`HT_GROUP` gets
    the same result for any slicing."""
    F, V, J = x.shape
    n = 3 * J
    G = HT_GROUP
    A6 = np.empty((6, J, G))
    B6 = np.empty((6, J, G))
    rhs = np.empty((n, G))
    xs = np.empty((n, G))
    ws = np.empty((4, n, G))
    vs = np.empty((6, G))
    active = np.empty(G, np.bool_)
    its = np.empty(G, np.int64)
    dn = np.empty(G, np.bool_)
    M = np.empty((n, n))
    b1 = np.empty(n)
    o1 = np.empty(n)
    x0 = np.empty((G, 3, J))  # current poses (world, up-aligned)
    zr = np.empty((G, 3))
    xc = np.empty((G, V, J))
    yc = np.empty((G, V, J))
    bl = np.empty((G, V, J))
    w2 = np.empty((V, J))
    M9 = np.empty((9, J))
    ok = np.empty(G, np.bool_)
    dB6 = np.empty((6, J))  # padding / unused frames: identity data term, a trivially solved system
    for j in range(J):
        dB6[0, j], dB6[1, j], dB6[2, j], dB6[3, j], dB6[4, j], dB6[5, j] = _inv_sym3(
            1.0 + Pblk[0, j], Pblk[1, j], Pblk[2, j], 1.0 + Pblk[3, j], Pblk[4, j], 1.0 + Pblk[5, j]
        )
    for f0 in range(0, F, G):
        m = min(G, F - f0)
        for g in range(G):
            ok[g] = False
            if g < m:
                f = f0 + g
                ok[g] = _frame_start(X_at, f, J, root, mu0[seq[f]], cs[f], sn[f], rooting_at, x0[g], zr[g]) > 0
                for v in range(V):  # the frame's points (0 where missing: their weight is 0)
                    for j in range(J):
                        b = base[f, v, j]
                        xc[g, v, j] = x[f, v, j] if b > 0 else 0.0
                        yc[g, v, j] = y[f, v, j] if b > 0 else 0.0
                        bl[g, v, j] = b
        for k in range(n_solves):
            for g in range(G):
                if not ok[g]:
                    for j in range(J):
                        A6[0, j, g] = A6[3, j, g] = A6[5, j, g] = 1.0
                        A6[1, j, g] = A6[2, j, g] = A6[4, j, g] = 0.0
                        for i in range(6):
                            B6[i, j, g] = dB6[i, j]
                    for i in range(n):
                        rhs[i, g] = 0.0
                        xs[i, g] = 0.0
                    continue
                f = f0 + g
                if k == 0:  # AT's final weights
                    for v in range(V):
                        for j in range(J):
                            w2[v, j] = w2_at[f, v, j] if bl[g, v, j] > 0 else 0.0
                else:  # IRLS weights from the current HT pose
                    _irls_j(x0[g], xc[g], yc[g], bl[g], R, t, scale, kernel, V, J, w2)
                _frame_system(
                    xc[g],
                    yc[g],
                    w2,
                    x0[g],
                    zr[g],
                    cs[f],
                    sn[f],
                    basis,
                    Pblk,
                    qcm[seq[f]],
                    Proot,
                    J,
                    V,
                    M9,
                    A6,
                    B6,
                    rhs,
                    xs,
                    g,
                )
            last = k == n_solves - 1
            _gcg(
                A6, B6, P, rhs, xs, n, J, G, 0 if last else cg_steps, tol, max_iter, ws, vs, active, its, dn, M, b1, o1
            )
            for g in range(G):  # back to the world: Y = Rᵀ Z
                if not ok[g]:
                    continue
                c = cs[f0 + g]
                s = sn[f0 + g]
                for j in range(J):
                    z0 = xs[j, g]
                    z1 = xs[J + j, g]
                    x0[g, 0, j] = c * z0 - s * z1
                    x0[g, 1, j] = s * z0 + c * z1
                    x0[g, 2, j] = xs[2 * J + j, g]
        for g in range(m):
            f = f0 + g
            used_out[f] = ok[g]
            iters[f] = its[g] if ok[g] else 0
            dense[f] = dn[g] and ok[g]
            for j in range(J):
                if ok[g]:
                    Y[f, j, 0], Y[f, j, 1], Y[f, j, 2] = x0[g, 0, j], x0[g, 1, j], x0[g, 2, j]
                else:
                    Y[f, j, 0] = Y[f, j, 1] = Y[f, j, 2] = np.nan


# ---------------------------------------------------------------------- output
@njit(**_OPTS)
def finish(X, x, y, valid, R, t, K, R_up, rotate, poses, reproj, esum):
    """Reprojection errors and world poses of every frame.

    ``X (F, J, 3)`` poses in the up-aligned world, ``x, y, valid (F, V, J)``, ``R, t`` the
    up-aligned cameras, ``K (V, 3, 3)``; writes ``poses (F, J, 3)`` (``X R_up`` when
    ``rotate``), ``reproj (F, V, J)`` ideal pixels (NaN where the point or the pose is
    missing) and ``esum (F, 2, V)`` per-frame sums and counts of the finite errors."""
    F, V, J = x.shape
    for f in range(F):
        for v in range(V):
            esum[f, 0, v] = 0.0
            esum[f, 1, v] = 0.0
        for j in range(J):
            X0, X1, X2 = X[f, j, 0], X[f, j, 1], X[f, j, 2]
            for v in range(V):
                e = np.nan
                if valid[f, v, j]:
                    rx, ry = _residual(X0, X1, X2, R, t, v, x[f, v, j], y[f, v, j])
                    du = K[v, 0, 0] * rx + K[v, 0, 1] * ry
                    dv = K[v, 1, 1] * ry
                    e = math.sqrt(du * du + dv * dv)
                    if math.isfinite(e):
                        esum[f, 0, v] += e
                        esum[f, 1, v] += 1.0
                reproj[f, v, j] = e
            if rotate:
                for a in range(3):
                    poses[f, j, a] = X0 * R_up[0, a] + X1 * R_up[1, a] + X2 * R_up[2, a]
            else:
                poses[f, j, 0], poses[f, j, 1], poses[f, j, 2] = X0, X1, X2


def cache_ready() -> bool | None:
    """True when numba's disk cache holds every kernel compiled from the current source (the
    next call loads them in ~0.5 s), False when the first call will compile them (~15 s),
    None when this cannot be told (no disk cache, or another numba version's internals)."""
    try:
        return all(bool(fn._cache._cache_file._load_index()) for fn in (undistort, algebraic, holistic, finish))
    except Exception:
        return None


def warm_up() -> None:
    """Load (or, on a first run, compile) every kernel with the argument types
    :func:`ppp_toolkit.triangulation.triangulate` uses, on a one-frame problem, so that a
    timed call afterwards measures triangulation only."""
    F, V, J = 1, 2, 1
    n = 3 * J
    K = np.tile(np.array([[1000.0, 0.0, 500.0], [0.0, 1000.0, 500.0], [0.0, 0.0, 1.0]]), (V, 1, 1))
    R = np.tile(np.eye(3), (V, 1, 1))
    t = np.array([[0.0, 0.0, 3000.0], [-500.0, 0.0, 3000.0]])
    basis = np.zeros((V, 4, 9))
    kp = np.full((F, V, J, 2), 500.0)
    x, y, conf, w2, base = (np.zeros((F, V, J)) for _ in range(5))
    failed, valid = np.zeros((F, V, J), np.bool_), np.zeros((F, V, J), np.bool_)
    undistort(kp, K, np.zeros((V, 5)), np.ones(V, np.bool_), UNDISTORT_RESIDUAL, x, y, failed)
    X = np.empty((F, J, 3))
    algebraic(x, y, conf, True, 2, R, t, basis, True, 1, 0.01, 0, 1e-12, X, w2, base, valid, np.empty((F, J), np.bool_))
    Y = np.empty((F, J, 3))
    holistic(
        x,
        y,
        w2,
        base,
        X,
        np.ones(F),
        np.zeros(F),
        np.eye(n),
        np.zeros((6, J)),
        np.zeros((1, n)),
        np.zeros((n, 3)),
        False,
        0,
        np.zeros((1, J, 3)),
        np.zeros(F, np.int64),
        R,
        t,
        basis,
        2,
        3,
        1e-7,
        40,
        0.01,
        0,
        Y,
        np.empty(F, np.bool_),
        np.empty(F, np.int64),
        np.empty(F, np.bool_),
    )
    finish(X, x, y, valid, R, t, K, np.eye(3), False, np.empty((F, J, 3)), np.empty((F, V, J)), np.empty((F, 2, V)))


# ---------------------------------------------------------------------- spatio-temporal
# The preconditioner of the spatio-temporal window solve (:func:`.spatiotemporal.solve_window`):
# ``N`` independent symmetric banded systems ``(λ_c I + μ K) x_c = r_c`` over the ``n`` frames of
# a window, ``K = (Δ^k)ᵀ Δ^k`` (bandwidth ``k``), one per eigen-channel ``c`` of the mean
# per-frame matrix.  Frames outer (the recursion), channels inner and contiguous (SIMD lanes).
# The numpy reference is :func:`.spatiotemporal.banded_factor_reference` (LAPACK, per channel).


@njit(**_OPTS)
def banded_ldl(lam, mu, bands, dinv, low):
    """LDLᵀ of ``λ_c I + μ K`` for every channel: ``lam (N,)``, ``bands (k+1, n)`` with
    ``bands[j, s] = K[s, s+j]``; writes ``dinv (n, N)`` = 1/D and ``low (k, n, N)`` with
    ``low[j-1, t, c] = L[t, t-j]`` (unit lower triangular factor)."""
    k = bands.shape[0] - 1
    n = bands.shape[1]
    N = lam.shape[0]
    d = np.empty((n, N))
    for t in range(n):
        for j in range(k, 0, -1):
            if t - j < 0:
                for c in range(N):
                    low[j - 1, t, c] = 0.0
                continue
            tj = mu * bands[j, t - j]
            for c in range(N):
                s = tj
                for m in range(j + 1, k + 1):
                    if t - m >= 0:
                        s -= low[m - 1, t, c] * low[m - j - 1, t - j, c] * d[t - m, c]
                low[j - 1, t, c] = s / d[t - j, c]
        t0 = mu * bands[0, t]
        for c in range(N):
            s = lam[c] + t0
            for j in range(1, k + 1):
                if t - j >= 0:
                    lv = low[j - 1, t, c]
                    s -= lv * lv * d[t - j, c]
            d[t, c] = s
            dinv[t, c] = 1.0 / s


@njit(**_OPTS)
def banded_solve(dinv, low, x):
    """Solve the factored systems of :func:`banded_ldl` in place: ``x (n, N)``."""
    k = low.shape[0]
    n, N = x.shape
    for t in range(1, n):
        for j in range(1, k + 1):
            if t - j >= 0:
                for c in range(N):
                    x[t, c] -= low[j - 1, t, c] * x[t - j, c]
    for t in range(n):
        for c in range(N):
            x[t, c] *= dinv[t, c]
    for t in range(n - 2, -1, -1):
        for j in range(1, k + 1):
            if t + j < n:
                for c in range(N):
                    x[t, c] -= low[j - 1, t + j, c] * x[t + j, c]


@njit(**_OPTS)
def st_local_matvec(A6, c, s, mu, bands, p, w, out):
    """``out += A_t p_t + μ R_t (K (R_uᵀ p_u))_t`` for a window, in place: ``A6 (6, J, n)`` the
    data term's 3×3 blocks (entries 00 01 02 11 12 22), ``c, s (n,)`` each frame's yaw
    (canonical = ``R_t`` world), ``bands (k+1, n)`` of ``K`` (:func:`banded_ldl`), ``p, out
    (3, J, n)`` canonical, ``w (3, J, n)`` scratch (``p`` in the world).  The per-frame fixed
    matrix is the caller's GEMM."""
    J = p.shape[1]
    n = p.shape[2]
    k = bands.shape[0] - 1
    for j in range(J):
        for t in range(n):
            w[0, j, t] = c[t] * p[0, j, t] - s[t] * p[1, j, t]
            w[1, j, t] = s[t] * p[0, j, t] + c[t] * p[1, j, t]
            w[2, j, t] = p[2, j, t]
    for j in range(J):
        for t in range(n):
            p0 = p[0, j, t]
            p1 = p[1, j, t]
            p2 = p[2, j, t]
            a00 = A6[0, j, t]
            a01 = A6[1, j, t]
            a02 = A6[2, j, t]
            a11 = A6[3, j, t]
            a12 = A6[4, j, t]
            a22 = A6[5, j, t]
            b0 = bands[0, t]
            v0 = b0 * w[0, j, t]
            v1 = b0 * w[1, j, t]
            v2 = b0 * w[2, j, t]
            for q in range(1, k + 1):
                if t + q < n:
                    g = bands[q, t]
                    v0 += g * w[0, j, t + q]
                    v1 += g * w[1, j, t + q]
                    v2 += g * w[2, j, t + q]
                if t - q >= 0:
                    g = bands[q, t - q]
                    v0 += g * w[0, j, t - q]
                    v1 += g * w[1, j, t - q]
                    v2 += g * w[2, j, t - q]
            out[0, j, t] += a00 * p0 + a01 * p1 + a02 * p2 + mu * (c[t] * v0 + s[t] * v1)
            out[1, j, t] += a01 * p0 + a11 * p1 + a12 * p2 + mu * (c[t] * v1 - s[t] * v0)
            out[2, j, t] += a02 * p0 + a12 * p1 + a22 * p2 + mu * v2


@njit(**_OPTS)
def cg_update(x, r, p, q, alpha):
    """``x += α p``, ``r -= α q`` (flat, in place); returns ``r·r``."""
    x1 = x.ravel()
    r1 = r.ravel()
    p1 = p.ravel()
    q1 = q.ravel()
    acc = 0.0
    for i in range(x1.shape[0]):
        x1[i] += alpha * p1[i]
        v = r1[i] - alpha * q1[i]
        r1[i] = v
        acc += v * v
    return acc


@njit(**_OPTS)
def cg_direction(z, p, beta):
    """``p = z + β p`` (flat, in place)."""
    z1 = z.ravel()
    p1 = p.ravel()
    for i in range(z1.shape[0]):
        p1[i] = z1[i] + beta * p1[i]


@njit(**_OPTS)
def st_linearise(xs, ys, c2, valid, Y, R, t, basis, angle, robust, scale, kernel, cs, sn, A6, g3):
    """The data term of a spatio-temporal window at the current joints, canonical: per frame
    ``f`` the depth factor ``(z̄/z)²`` of the angle normalisation (``angle``), the IRLS weights
    (``robust``; ``kernel`` 0 Cauchy, 1 Huber; NaN joints or a point behind a camera: 1), the
    normal equations and their rotation by the frame's yaw ``cs, sn (n,)``.

    ``xs, ys, c2 (n, V, J)`` the views' normalised points (0 where missing) and base squared
    weights, ``valid (n, V, J)``, ``Y (n, J, 3)`` mm (up-aligned world), ``R, t, basis`` the
    cameras'.  Writes ``A6 (6, J, n)`` (entries 00 01 02 11 12 22) and ``g3 (3, J, n)``: the
    numpy reference is :func:`.spatiotemporal._solve_span`'s planes path (``depth_factor``,
    ``residual_planes``, ``irls_weights``, ``normal_planes_from_coef``, ``rotate_sym_planes``)."""
    n, V, J = xs.shape
    M9 = np.empty((9, J))
    w2 = np.empty((V, J))
    z = np.empty((V, J))
    zs = np.empty(J)
    cnt = np.empty(J)
    X = np.empty((3, J))
    fin = np.empty(J, np.bool_)
    inv_s2 = 1.0 / (scale * scale) if scale > 0 else 0.0
    inf = np.inf
    for f in range(n):
        for j in range(J):  # SIMD over joints: branch-free selects from here on
            X0 = Y[f, j, 0]
            X1 = Y[f, j, 1]
            X2 = Y[f, j, 2]
            ok = (abs(X0) < inf) & (abs(X1) < inf) & (abs(X2) < inf)
            fin[j] = ok
            X[0, j] = X0 if ok else 0.0
            X[1, j] = X1 if ok else 0.0
            X[2, j] = X2 if ok else 0.0
            zs[j] = 0.0
            cnt[j] = 0.0
        for v in range(V):
            r20, r21, r22, t2 = R[v, 2, 0], R[v, 2, 1], R[v, 2, 2], t[v, 2]
            for j in range(J):
                zv = r20 * X[0, j] + r21 * X[1, j] + r22 * X[2, j] + t2
                z[v, j] = zv
                ok = valid[f, v, j] & (zv > 0) & fin[j]
                zs[j] += zv if ok else 0.0
                cnt[j] += 1.0 if ok else 0.0
        for v in range(V):
            r00, r01, r02, t0 = R[v, 0, 0], R[v, 0, 1], R[v, 0, 2], t[v, 0]
            r10, r11, r12, t1 = R[v, 1, 0], R[v, 1, 1], R[v, 1, 2], t[v, 1]
            for j in range(J):
                zv = z[v, j]
                front = (zv > 0) & fin[j]
                ok = valid[f, v, j] & front
                q = (zs[j] / cnt[j]) / zv
                q = q * q
                fw = q if (angle & ok & (abs(q) < inf)) else 1.0
                iz = 1.0 / zv
                rx = xs[f, v, j] - (r00 * X[0, j] + r01 * X[1, j] + r02 * X[2, j] + t0) * iz
                ry = ys[f, v, j] - (r10 * X[0, j] + r11 * X[1, j] + r12 * X[2, j] + t1) * iz
                e2 = rx * rx + ry * ry
                if kernel == 0:
                    om = 1.0 / (1.0 + e2 * inv_s2)
                else:
                    om = min(1.0, scale / math.sqrt(e2))
                om = om if (robust & front & (abs(om) < inf)) else 1.0
                w2[v, j] = c2[f, v, j] * fw * om
        _normals_j(xs[f], ys[f], w2, basis, V, J, M9)
        c = cs[f]
        s = sn[f]
        C2 = c * c
        S2 = s * s
        CS = c * s
        for j in range(J):
            a = M9[0, j]
            b = M9[1, j]
            cc = M9[2, j]
            d = M9[3, j]
            e = M9[4, j]
            A6[0, j, f] = C2 * a + 2 * CS * b + S2 * d
            A6[1, j, f] = CS * (d - a) + (C2 - S2) * b
            A6[2, j, f] = c * cc + s * e
            A6[3, j, f] = S2 * a - 2 * CS * b + C2 * d
            A6[4, j, f] = c * e - s * cc
            A6[5, j, f] = M9[5, j]
            g3[0, j, f] = c * M9[6, j] + s * M9[7, j]
            g3[1, j, f] = c * M9[7, j] - s * M9[6, j]
            g3[2, j, f] = M9[8, j]
