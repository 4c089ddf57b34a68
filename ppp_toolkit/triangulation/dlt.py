"""Linear (LT) and algebraic / confidence-weighted (AT) triangulation, batched.

Everything here works on arrays, vectorised over frames ``F``, views ``V`` and joints
``J``; no Python loop over frames.

Geometry
--------
A camera ``v`` maps a world point ``X`` (mm) to camera coordinates ``x_c = R_v X + t_v``.
The 2D detection, once undistorted and multiplied by ``K_v^-1``, is a *normalised* image
point ``(x̃, ỹ)`` (``x̃ = x_c / z_c`` without noise).  The DLT rows of this view, written
on normalised points, are::

    ρ1 = x̃ r3 - r1,   ρ2 = ỹ r3 - r2        (r_i = i-th row of [R_v | t_v], 4-vectors)

and ``ρ·[X; 1] = z_c (x̃ - x_c/z_c)``: the offset, in mm, of ``X`` from the back-projected
ray, measured at ``X``'s depth along the camera's x and y axes.  This is the metric
normalisation of the algebraic rows ``(u P3 - P1)``, ``(v P3 - P2)``: those equal ``fx ρ1``
and ``fy ρ2`` (no skew), so working on normalised points divides each view's rows by its
focal length.  Consequences (tested):

- rescaling pixels and intrinsics by any factor leaves every result unchanged (once the
  points are normalised the rows do not depend on ``K``);
- expressing the world in metres instead of millimetres scales the rows and the solution
  by the same factor (the DLT is linear in ``X`` and ``t``).

The homogeneous coordinate is eliminated: with ``ρ = [a; b]`` (``a (3,)``, ``b`` scalar)
the least-squares point solves the 3×3 normal system ``(Σ w² a aᵀ) X = -Σ w² a b``.
Per view ``Σ_rows a aᵀ = (x̃²+ỹ²) r3r3ᵀ - x̃ (r1r3ᵀ+r3r1ᵀ) - ỹ (r2r3ᵀ+r3r2ᵀ) + (r1r1ᵀ+r2r2ᵀ)``
(and the same for ``a b``), so with four fixed per-camera basis matrices
(:func:`camera_basis`) the normal system of every (frame, joint) is one matrix product of
the per-view coefficients ``w² [x̃²+ỹ², -x̃, -ỹ, 1]`` with the basis, followed by a
closed-form 3×3 solve (adjugate).  LT uses ``w = 1`` for every available view; AT uses
``w = confidence`` (Iskakov et al., "Learnable Triangulation of Human Pose", ICCV 2019:
algebraic triangulation with per-view confidence weights on the DLT rows).

Layouts
-------
Public functions take and return the toolkit's layout (``(F, V, J, 2)`` points,
``(F, J, 3)`` joints).  The ``*_planes`` functions work on "planes": one contiguous
array per coordinate with the joints and frames flattened, ``N = J * F`` (e.g. points
``x, y (V, N)``, normal equations ``(9, N)``, joints ``(3, N)``, ordered joint-major:
index ``j * F + f``, so that ``reshape(.., J, F)`` puts the frames last); the hot loops of
:mod:`ppp_toolkit.triangulation` use them on blocks of ~1000 frames so that temporaries
stay in the CPU cache.

Reprojection errors are reported in ideal (undistorted) pixels:
``|K_2x2 (x̃ - x_c/z_c)|`` per (frame, view, joint).
"""

from __future__ import annotations

import numpy as np

from .. import distortion as _distortion
from ..errors import InputError

# index of the 6 unique entries of a symmetric 3×3 matrix: (00, 01, 02, 11, 12, 22)
_SYM = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
#: relative determinant below which a 3×3 normal matrix counts as singular
SINGULAR_RTOL = 1e-12


# ---------------------------------------------------------------------- cameras
def camera_arrays(rig) -> dict:
    """Stack a rig's parameters: ``K (V,3,3)``, ``R (V,3,3)``, ``t (V,3)`` (rig units), ``dist (V,5)``."""
    return {
        "K": np.stack([c.K for c in rig.cameras]).astype(float),
        "R": np.stack([c.R for c in rig.cameras]).astype(float),
        "t": np.stack([c.t for c in rig.cameras]).astype(float),
        "dist": np.stack([c.dist for c in rig.cameras]).astype(float),
    }


def camera_basis(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Per-camera basis of the DLT normal equations, ``(V, 4, 9)``.

    ``R (V, 3, 3)`` world->camera, ``t (V, 3)`` (mm).  For term ``k`` in
    ``[r3r3ᵀ, r1r3ᵀ+r3r1ᵀ, r2r3ᵀ+r3r2ᵀ, r1r1ᵀ+r2r2ᵀ]`` (4×4 matrices built from the rows
    of ``[R | t]``) entry ``[v, k, :6]`` holds the 6 unique entries of the upper-left 3×3
    block (order 00, 01, 02, 11, 12, 22) and ``[v, k, 6:]`` its last column ``[:3, 3]``.
    """
    R = np.asarray(R, float)
    t = np.asarray(t, float)
    Rt = np.concatenate([R, t[:, :, None]], axis=2)  # (V, 3, 4)
    r1, r2, r3 = Rt[:, 0], Rt[:, 1], Rt[:, 2]
    o = lambda a, b: a[:, :, None] * b[:, None, :]  # noqa: E731  (V, 4, 4)
    terms = np.stack([o(r3, r3), o(r1, r3) + o(r3, r1), o(r2, r3) + o(r3, r2), o(r1, r1) + o(r2, r2)], axis=1)
    out = np.empty(R.shape[:1] + (4, 9))
    for i, (a, b) in enumerate(_SYM):
        out[..., i] = terms[..., a, b]
    out[..., 6:] = terms[..., :3, 3]
    return out


def decompose_projection(P: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``P (V, 3, 4)`` -> ``K (V,3,3)`` (positive diagonal, ``K[2,2] = 1``), ``R (V,3,3)``, ``t (V,3)``.

    RQ decomposition of ``P[:, :3]``; ``P`` is defined up to scale, the sign is fixed so
    that ``det R = +1``.
    """
    P = np.asarray(P, float)
    V = P.shape[0]
    K = np.empty((V, 3, 3))
    R = np.empty((V, 3, 3))
    t = np.empty((V, 3))
    flip = np.eye(3)[::-1]
    for v in range(V):
        M = P[v, :, :3]
        s = np.sign(np.linalg.det(M)) or 1.0
        M = M * s
        q, r = np.linalg.qr((flip @ M).T)
        k = flip @ r.T @ flip
        rot = flip @ q.T
        d = np.diag(np.sign(np.diag(k)))
        k, rot = k @ d, d @ rot
        scale = k[2, 2]
        K[v] = k / scale
        R[v] = rot
        t[v] = np.linalg.solve(k, P[v, :, 3] * s)
    return K, R, t


# ---------------------------------------------------------------------- points
def pixels_to_planes(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(F, V, J, 2)`` -> ``u, v`` planes ``(V, N)``, ``N = J*F`` ordered joint-major
    (index ``j * F + f``, so ``.reshape(V, J, F)`` recovers the axes); contiguous copies."""
    F, V, J, _ = uv.shape
    p = np.ascontiguousarray(np.transpose(uv, (1, 3, 2, 0))).reshape(V, 2, J * F)
    return p[:, 0], p[:, 1]


def values_to_planes(a: np.ndarray) -> np.ndarray:
    """``(F, V, J)`` -> ``(V, N)`` in the order of :func:`pixels_to_planes`."""
    F, V, J = a.shape
    return np.ascontiguousarray(np.transpose(a, (1, 2, 0))).reshape(V, J * F)


def joints_to_planes(X: np.ndarray) -> np.ndarray:
    """Joints ``(F, J, 3)`` -> joint planes ``(3, J*F)`` (joint-major, as :func:`pixels_to_planes`)."""
    return np.ascontiguousarray(np.asarray(X).transpose(2, 1, 0)).reshape(3, -1)


def planes_to_joints(X: np.ndarray, F: int) -> np.ndarray:
    """Joint planes ``(3, N)`` (or ``(3, J, F)``) -> ``(F, J, 3)``."""
    return np.ascontiguousarray(X.reshape(3, -1, F).transpose(2, 1, 0))


def normalize_planes(
    u: np.ndarray, v: np.ndarray, K: np.ndarray, dist: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel planes ``u, v (V, N)`` -> undistorted normalised planes ``x, y (V, N)`` and ``failed (V, N)``.

    The OpenCV distortion ``[k1, k2, p1, p2, k3]`` (``dist (V, 5)``) is inverted by
    :func:`ppp_toolkit.distortion.undistort_fast` (one fixed-point step and one Newton step
    with the analytic Jacobian in float32, then one float64 chord step; inside the image
    of the Human3.6M cameras the error is < 1e-11, ~1e-8 px).  A point
    whose last Newton step exceeds :data:`~ppp_toolkit.distortion.UNDISTORT_TOL` is flagged in ``failed`` (the
    caller hands it to the camera's own method, :func:`camera_normalized`).  NaN stays NaN.
    """
    V = u.shape[0]
    x = np.empty_like(u)
    y = np.empty_like(v)
    failed = np.zeros(u.shape, bool)
    for c in range(V):
        fx, s, cx = K[c, 0, 0], K[c, 0, 1], K[c, 0, 2]
        fy, cy = K[c, 1, 1], K[c, 1, 2]
        yd = (v[c] - cy) * (1.0 / fy)
        xd = (u[c] - cx - s * yd) * (1.0 / fx)
        if dist is None or not np.any(dist[c] != 0):
            x[c], y[c] = xd, yd
            continue
        k = tuple(float(q) for q in dist[c])
        for s0 in range(0, xd.shape[0], _SEG):  # cache-sized segments
            sl = slice(s0, s0 + _SEG)
            x[c, sl], y[c, sl], failed[c, sl] = _distortion.undistort_fast(xd[sl], yd[sl], k)
    return x, y, failed


_SEG = 32768


def normalize_points(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None = None, cameras=None) -> np.ndarray:
    """Pixels ``(F, V, J, 2)`` -> undistorted normalised image points ``(F, V, J, 2)``.

    ``K (V, 3, 3)``, ``dist (V, 5)`` OpenCV ``[k1, k2, p1, p2, k3]`` (None = none).  Same
    result as ``rig.undistort`` followed by ``K⁻¹`` (tested to 1e-9 px), an order of
    magnitude faster (see :func:`normalize_planes`).  Points that do not converge are
    handed to the camera's own method (:func:`camera_normalized`) when ``cameras`` is given,
    else become NaN.
    """
    uv = np.asarray(uv, float)
    F, V, J, _ = uv.shape
    u, v = pixels_to_planes(uv)
    x, y, failed = normalize_planes(u, v, np.asarray(K, float), None if dist is None else np.asarray(dist, float))
    _fix_failed(x, y, failed, u, v, cameras)
    out = np.stack([x, y], axis=1).reshape(V, 2, J, F)
    return np.ascontiguousarray(np.transpose(out, (3, 0, 2, 1)))


def _fix_failed(x, y, failed, u, v, cameras) -> int:
    """Redo the points flagged by :func:`normalize_planes` with the camera's own method."""
    n = int(failed.sum())
    if n == 0:
        return 0
    for c in np.nonzero(failed.any(axis=1))[0]:
        sel = failed[c]
        if cameras is None:
            x[c, sel] = np.nan
            y[c, sel] = np.nan
            continue
        x[c, sel], y[c, sel] = camera_normalized(cameras[c], np.stack([u[c, sel], v[c, sel]], -1))
    return n


def camera_normalized(cam, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels ``uv (N, 2)`` -> undistorted normalised ``x, y (N,)`` by the camera's own
    :meth:`~ppp_toolkit.cameras.Camera.undistort_normalized` (the fallback of the fast paths)."""
    xy = cam.undistort_normalized(cam.pixel_to_normalized(uv))
    return xy[:, 0], xy[:, 1]


# ---------------------------------------------------------------------- normal equations
def coef_planes(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Unweighted per-view coefficients ``(V, 4, N)`` = ``[x²+y², -x, -y, 1]`` of the basis
    terms (see :func:`camera_basis`); ``x, y (V, N)`` finite (0 where missing)."""
    V, N = x.shape
    coef = np.empty((V, 4, N))
    np.multiply(x, x, out=coef[:, 0])
    coef[:, 0] += y * y
    np.negative(x, out=coef[:, 1])
    np.negative(y, out=coef[:, 2])
    coef[:, 3] = 1.0
    return coef


def normal_planes_from_coef(coef: np.ndarray, w2: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """Normal planes ``(9, N)`` from :func:`coef_planes` ``(V, 4, N)``, squared weights ``w2 (V, N)``."""
    V, _, N = coef.shape
    wc = coef * w2[:, None, :]
    return basis.reshape(V * 4, 9).T @ wc.reshape(V * 4, N)


def normal_planes(x: np.ndarray, y: np.ndarray, w2: np.ndarray, basis: np.ndarray) -> np.ndarray:
    """DLT normal equations on planes: ``x, y (V, N)`` (finite), ``w2 (V, N)`` squared row
    weights (0 drops a view), ``basis (V, 4, 9)`` -> ``(9, N)``: rows 0-5 the unique
    entries of ``A = Σ_v w² a aᵀ``, rows 6-8 ``g = Σ_v w² a b`` (the point is ``-A⁻¹ g``)."""
    return normal_planes_from_coef(coef_planes(x, y), w2, basis)


def adjugate_sym3(a, b, c, d, e, f):
    """Adjugate (unique entries 00, 01, 02, 11, 12, 22) and determinant of the symmetric
    3×3 matrices ``[[a, b, c], [b, d, e], [c, e, f]]`` (arrays of any shape, elementwise)."""
    A00 = d * f - e * e
    A01 = c * e - b * f
    A02 = b * e - c * d
    return A00, A01, A02, a * f - c * c, b * c - a * e, a * d - b * b, a * A00 + b * A01 + c * A02


def solve_sym3_planes(m: np.ndarray, rtol: float = SINGULAR_RTOL) -> np.ndarray:
    """Solve ``A X = -g`` from normal planes ``m (9, N)`` in closed form -> ``X (3, N)``.

    Adjugate (Cramer's rule) of the symmetric 3×3 ``A``; NaN where
    ``det A <= rtol (tr A / 3)³`` (fewer than 2 independent rays, or no view).
    """
    a, b, c, d, e, f, g0, g1, g2 = m
    A00, A01, A02, A11, A12, A22, det = adjugate_sym3(a, b, c, d, e, f)
    tr = (a + d + f) * (1.0 / 3.0)
    with np.errstate(all="ignore"):
        inv = np.where(det > rtol * tr * tr * tr, -1.0 / det, np.nan)
    out = np.empty((3,) + a.shape)
    out[0] = (A00 * g0 + A01 * g1 + A02 * g2) * inv
    out[1] = (A01 * g0 + A11 * g1 + A12 * g2) * inv
    out[2] = (A02 * g0 + A12 * g1 + A22 * g2) * inv
    return out


def residual_planes(X: np.ndarray, x: np.ndarray, y: np.ndarray, R: np.ndarray, t: np.ndarray):
    """Normalised residuals ``rx, ry (V, N)`` (``x̃ - x_c/z_c``) and depths ``z (V, N)`` for
    joints ``X (3, N)`` (mm); NaN where ``X`` is NaN, the point is missing or behind the camera."""
    V = R.shape[0]
    xc = (R.reshape(3 * V, 3) @ X).reshape(V, 3, -1)
    xc += t[:, :, None]
    z = xc[:, 2]
    with np.errstate(all="ignore"):
        iz = np.where(z > 0, 1.0 / z, np.nan)
        rx = x - xc[:, 0] * iz
        ry = y - xc[:, 1] * iz
    return rx, ry, z


def sym3_to_full(m: np.ndarray) -> np.ndarray:
    """``(..., 6)`` unique entries (00, 01, 02, 11, 12, 22) -> ``(..., 3, 3)``."""
    a, b, c, d, e, f = (m[..., i] for i in range(6))
    return np.stack([np.stack([a, b, c], -1), np.stack([b, d, e], -1), np.stack([c, e, f], -1)], -2)


# ---------------------------------------------------------------------- public array API
def prepare_weights(xn: np.ndarray, w: np.ndarray | None) -> np.ndarray:
    """Row weights ``(F, V, J)``: ``w`` (1 if None) where the point is finite, else 0."""
    ok = np.isfinite(xn).all(-1)
    if w is None:
        return ok.astype(float)
    w = np.asarray(w, float)
    return np.where(ok & (w > 0), w, 0.0)


def normal_equations(xn: np.ndarray, w: np.ndarray | None, basis: np.ndarray) -> np.ndarray:
    """Normal equations of every (frame, joint) ``(F, J, 9)`` (see :func:`normal_planes`).

    ``xn (F, V, J, 2)`` normalised points (NaN = missing), ``w (F, V, J)`` row weights or
    None (= 1), ``basis (V, 4, 9)``.  ``[..., :6]`` = unique entries of ``A``,
    ``[..., 6:]`` = ``g``; the point is ``X = -A⁻¹ g``.
    """
    F, V, J, _ = xn.shape
    wt = prepare_weights(xn, w)
    x, y = pixels_to_planes(np.where(wt[..., None] > 0, xn, 0.0))
    w2 = values_to_planes(wt) ** 2
    return np.ascontiguousarray(normal_planes(x, y, w2, basis).reshape(9, J, F).transpose(2, 1, 0))


def dlt(xn: np.ndarray, w: np.ndarray | None, basis: np.ndarray, min_views: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Weighted DLT of every (frame, joint) on normalised points.

    ``xn (F, V, J, 2)`` normalised undistorted points (NaN = missing), ``w (F, V, J)`` row
    weights (None = 1, i.e. LT; confidences = AT), ``basis (V, 4, 9)`` from
    :func:`camera_basis`.  Returns ``X (F, J, 3)`` (world units of ``basis``, NaN where
    fewer than ``min_views`` views have a finite point and positive weight, or the rays are
    degenerate) and ``n_views (F, J)``.
    """
    F, V, J, _ = xn.shape
    n = (prepare_weights(xn, w) > 0).sum(axis=1)
    ne = normal_equations(xn, w, basis)
    X = np.moveaxis(solve_sym3_planes(np.moveaxis(ne, -1, 0)), 0, -1)
    X[n < min_views] = np.nan
    return X, n


def dlt_pixels(
    uv: np.ndarray, P: np.ndarray, w: np.ndarray | None = None, min_views: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """DLT on *undistorted* pixels ``uv (F, V, J, 2)`` with projection matrices ``P (V, 3, 4)``.

    Same rows as :func:`dlt` (each view's algebraic rows divided by its focal length);
    ``w (F, V, J)`` row weights (None = LT).  Returns ``X (F, J, 3)``, ``n_views (F, J)``.
    """
    K, R, t = decompose_projection(P)
    xn = normalize_points(uv, K, None)
    return dlt(xn, w, camera_basis(R, t), min_views)


def residuals(X: np.ndarray, xn: np.ndarray, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised residuals ``(F, V, J, 2)`` (``x̃ - x_c/z_c``) and depths ``(F, V, J)``.

    ``X (F, J, 3)`` (mm), ``xn (F, V, J, 2)``, ``R (V,3,3)``, ``t (V,3)``.  NaN where the
    point is missing or behind the camera.
    """
    xc = np.einsum("vab,fjb->fvja", R, X) + t[None, :, None, :]
    z = xc[..., 2]
    with np.errstate(all="ignore"):
        proj = xc[..., :2] / z[..., None]
    r = xn - proj
    r[~(z > 0)] = np.nan
    return r, z


def reprojection_error_px(res: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Normalised residuals ``(F, V, J, 2)`` -> error in ideal pixels ``(F, V, J)`` (``K (V,3,3)``)."""
    du = K[None, :, None, 0, 0] * res[..., 0] + K[None, :, None, 0, 1] * res[..., 1]
    dv = K[None, :, None, 1, 1] * res[..., 1]
    return np.sqrt(du * du + dv * dv)


def check_cameras(K, R, t, what: str = "rig") -> None:
    """Raise :class:`InputError` for NaN or singular cameras (``K (V,3,3)``, ``R (V,3,3)``, ``t (V,3)``)."""
    for name, a in (("K", K), ("R", R), ("t", t)):
        a = np.asarray(a, float)
        if not np.all(np.isfinite(a)):
            v = int(np.nonzero(~np.isfinite(a).reshape(len(a), -1).all(1))[0][0])
            raise InputError(f"{what}: camera {v}: {name} has NaN or infinite values")
    dets = np.linalg.det(K)
    bad = np.nonzero(~(np.abs(dets) > 1e-12))[0]
    if len(bad):
        raise InputError(f"{what}: camera {int(bad[0])}: K is singular (det K = {dets[bad[0]]:.3g})")
    dr = np.linalg.det(R)
    bad = np.nonzero(np.abs(dr - 1) > 1e-6)[0]
    if len(bad):
        raise InputError(f"{what}: camera {int(bad[0])}: R is not a rotation (det R = {dr[bad[0]]:.6f})")
