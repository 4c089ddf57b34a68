"""The OpenCV lens-distortion model ``[k1, k2, p1, p2, k3]`` (the one numpy implementation).

On normalised image coordinates ``(x, y) = x_cam[:2] / z`` with ``r² = x² + y²``::

    radial = 1 + k1 r² + k2 r⁴ + k3 r⁶
    x_d = x radial + 2 p1 x y + p2 (r² + 2 x²)
    y_d = y radial + p1 (r² + 2 y²) + 2 p2 x y

Everything that distorts or undistorts points calls this module: :class:`~ppp_toolkit.cameras.Camera`
(``distort_normalized``, ``undistort_normalized``) and the triangulation's fast path
(:func:`ppp_toolkit.triangulation.dlt.normalize_planes` -> :func:`undistort_fast`).
Twins, tested against this reference:

- compiled (numba): ``ppp_toolkit.triangulation.kernels._distortion_error`` /
  ``_newton`` / ``undistort`` (twins of :func:`distortion_terms`, :func:`newton_step`,
  :func:`undistort`);
- torch (differentiable): ``ppp_toolkit.refine.geometry.distort_normalized`` /
  ``distort_jacobian`` / ``undistort_normalized`` (twins of :func:`distort`,
  :func:`jacobian`, :func:`undistort`).

Shapes: points ``(..., 2)`` (or separate coordinate arrays ``x, y (...)``), ``dist (5,)``
for one camera.  All functions are elementwise, work in the dtype of their inputs (the
fast path runs its first steps in float32) and keep NaN as NaN.
"""

from __future__ import annotations

import numpy as np

#: last (chord) step, normalised units, below which :func:`undistort_fast` counts a point
#: as converged (the error left after it is ~|step| times the Jacobian's relative change,
#: < 1e-10; ~1e-7 px)
UNDISTORT_TOL = 1e-7
#: pixels: a point :func:`undistort` leaves further than this from inverting the model is NaN
UNDISTORT_FAIL_PX = 1e-3
#: fixed-point iterations of :func:`undistort` before its Newton refinement
FIXED_POINT_STEPS = 20


def coefficients(dist) -> tuple[float, float, float, float, float]:
    """``dist (5,)`` (fewer values are padded with zeros) -> ``(k1, k2, p1, p2, k3)``."""
    d = np.zeros(5)
    a = np.asarray(dist, dtype=float).reshape(-1)
    d[: a.size] = a
    return tuple(float(q) for q in d)


def radial(r2, k1, k2, k3):
    """Radial factor ``1 + k1 r² + k2 r⁴ + k3 r⁶`` of ``r2 (...)`` (Horner, a new array in
    the dtype of ``r2``)."""
    rad = r2 * k3
    rad += k2
    rad *= r2
    rad += k1
    rad *= r2
    rad += 1
    return rad


def distortion_terms(x, y, k):
    """The model at ``x, y (...)`` with the terms its Jacobian shares.

    ``k = (k1, k2, p1, p2, k3)``.  Returns ``xd, yd, xx, yy, xy, r2, rad`` (each ``(...)``,
    dtype of ``x``): the distorted point and ``x², y², x y, r², radial``.
    """
    k1, k2, p1, p2, k3 = k
    xx = x * x
    yy = y * y
    xy = x * y
    r2 = xx + yy
    rad = radial(r2, k1, k2, k3)
    xd = x * rad
    xd += xy * (2 * p1)
    xd += p2 * (r2 + 2 * xx)
    yd = y * rad
    yd += p1 * (r2 + 2 * yy)
    yd += xy * (2 * p2)
    return xd, yd, xx, yy, xy, r2, rad


def distort(xy, dist) -> np.ndarray:
    """Apply the model to normalised coordinates ``xy (..., 2)`` -> ``(..., 2)``."""
    xy = np.asarray(xy, dtype=float)
    xd, yd = distortion_terms(xy[..., 0], xy[..., 1], coefficients(dist))[:2]
    return np.stack([xd, yd], axis=-1)


def jacobian_terms(x, y, k, terms=None):
    """Analytic Jacobian ``(a, b, d)`` of the model, ``[[a, b], [b, d]]`` (it is symmetric),
    each ``(...)``: ``a = dxd/dx``, ``b = dxd/dy = dyd/dx``, ``d = dyd/dy``.

    ``terms``: the ``xx, yy, xy, r2, rad`` of :func:`distortion_terms` if already computed.
    """
    k1, k2, p1, p2, k3 = k
    if terms is None:
        terms = distortion_terms(x, y, k)[2:]
    xx, yy, xy, r2, rad = terms
    dr = r2 * (3 * k3)  # 2 d(radial)/d(r²)
    dr += 2 * k2
    dr *= r2
    dr += k1
    dr += dr
    a = xx * dr
    a += rad
    a += (2 * p1) * y
    a += (6 * p2) * x
    b = xy * dr
    b += (2 * p1) * x
    b += (2 * p2) * y
    d = yy * dr
    d += rad
    d += (6 * p1) * y
    d += (2 * p2) * x
    return a, b, d


def jacobian(xy, dist) -> np.ndarray:
    """Jacobian of :func:`distort` at ``xy (..., 2)`` -> ``(..., 2, 2)``."""
    xy = np.asarray(xy, dtype=float)
    a, b, d = jacobian_terms(xy[..., 0], xy[..., 1], coefficients(dist))
    return np.stack([np.stack([a, b], -1), np.stack([b, d], -1)], -2)


def newton_step(xd, yd, x, y, k):
    """One Newton step of ``distort(x, y) = (xd, yd)`` (analytic Jacobian, dtype of ``x``).

    Returns the new ``x, y`` and ``(a, b, d, 1 / det J)`` of the Jacobian at the old point
    (reused by the chord step of :func:`undistort_fast`).
    """
    ex, ey, xx, yy, xy, r2, rad = distortion_terms(x, y, k)
    ex -= xd
    ey -= yd
    a, b, d = jacobian_terms(x, y, k, (xx, yy, xy, r2, rad))
    idet = a * d
    idet -= b * b
    np.divide(1, idet, out=idet)
    sx = d * ex
    sx -= b * ey
    sx *= idet
    sy = a * ey
    sy -= b * ex
    sy *= idet
    return x - sx, y - sy, (a, b, d, idet)


def fixed_point_step(xd, yd, x, y, k):
    """OpenCV's ``undistortPoints`` iteration: ``x <- (x_d - tangential(x)) / radial(x)``."""
    k1, k2, p1, p2, k3 = k
    r2 = x * x
    r2 += y * y
    rad = radial(r2, k1, k2, k3)
    xy2 = x * y
    xy2 += xy2
    xn = xd - p1 * xy2 - p2 * (r2 + 2 * x * x)
    xn /= rad
    yn = yd - p1 * (r2 + 2 * y * y) - p2 * xy2
    yn /= rad
    return xn, yn, rad


def undistort(xd, dist, iterations: int = 50, tol: float = 1e-12, focal: float = 1.0) -> np.ndarray:
    """Distorted normalised coordinates ``xd (..., 2)`` -> ideal normalised ``(..., 2)``.

    The reference inversion: :data:`FIXED_POINT_STEPS` fixed-point steps (as OpenCV's
    ``undistortPoints``) to get close, then Newton steps with the analytic Jacobian until
    ``|distort(x) - xd| <= tol`` (at most ``iterations``).  Points where the model cannot be
    inverted (residual times ``focal`` above :data:`UNDISTORT_FAIL_PX`; ``focal`` = the
    camera's largest focal length in px) become NaN, as do NaN inputs.
    """
    xd = np.asarray(xd, dtype=float)
    k = coefficients(dist)
    if not any(k):
        return xd.copy()
    u, v = xd[..., 0], xd[..., 1]
    x, y = u.copy(), v.copy()
    with np.errstate(all="ignore"):
        for _ in range(FIXED_POINT_STEPS):  # fixed point, gets close
            xn, yn, _ = fixed_point_step(u, v, x, y, k)
            # a diverging fixed point (far outside the image) restarts Newton from xd
            x, y = np.where(np.isfinite(xn), xn, u), np.where(np.isfinite(yn), yn, v)
        for _ in range(iterations):  # Newton refinement
            ex, ey = distortion_terms(x, y, k)[:2]
            if not (np.any(np.abs(ex - u) > tol) or np.any(np.abs(ey - v) > tol)):
                break
            x, y, _ = newton_step(u, v, x, y, k)
        ex, ey = distortion_terms(x, y, k)[:2]
        res = np.maximum(np.abs(ex - u), np.abs(ey - v)) * focal
    bad = ~(res <= UNDISTORT_FAIL_PX)
    return np.where(bad[..., None], np.nan, np.stack([x, y], axis=-1))


def undistort_fast(xd, yd, k):
    """Fast inversion of the model for ``xd, yd (N,)`` float64 -> ``x, y (N,)`` and ``failed (N,)``.

    Fixed-point start and one Newton step in float32 (cheap: it only has to land within
    ~1e-7 of the root), then one chord step in float64: the exact float64 residual times
    the float32 inverse Jacobian of that Newton step (the correction is ~1e-7, so the
    Jacobian's float32 rounding and its offset from the root leave < 1e-11, ~1e-8 px, in
    the image of the Human3.6M cameras).  Points whose chord step exceeds
    :data:`UNDISTORT_TOL` are flagged in ``failed`` (the caller redoes them with
    :func:`undistort`).  ``k = (k1, k2, p1, p2, k3)``.
    """
    f32 = np.float32
    k32 = tuple(f32(q) for q in k)
    with np.errstate(all="ignore"):
        xs = xd.astype(f32)
        ys = yd.astype(f32)
        x0, y0, rad = fixed_point_step(xs, ys, xs, ys, k32)
        bad = ~(np.isfinite(x0) & np.isfinite(y0) & (rad > 0))
        if np.any(bad):
            x0[bad], y0[bad] = xs[bad], ys[bad]
        x1, y1, (a, b, d, idet) = newton_step(xs, ys, x0, y0, k32)
        x = x1.astype(np.float64)
        y = y1.astype(np.float64)
        ex, ey = distortion_terms(x, y, k)[:2]
        ex -= xd
        ey -= yd
        sx = d * ex
        sx -= b * ey
        sx *= idet
        sy = a * ey
        sy -= b * ex
        sy *= idet
        x -= sx
        y -= sy
        failed = ~((np.abs(sx) <= UNDISTORT_TOL) & (np.abs(sy) <= UNDISTORT_TOL)) & np.isfinite(xd) & np.isfinite(yd)
    return x, y, failed
