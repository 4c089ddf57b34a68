"""The numpy backend: the vectorised reference implementation of the triangulation pipeline.

Blocks of ``block_frames`` frames in a "planes" layout (one ``(V, N)`` array per quantity,
``N = J × frames`` joint-major), every step a whole-array numpy operation:

1. :func:`block_points`: pixels -> normalised (undistorted) image points and squared row
   weights (1 for LT, the squared confidence for AT/HT);
2. :func:`algebraic`: the confidence-weighted DLT, the depth ("angle") normalisation and the
   IRLS re-weighting (the ``"algebraic"`` stage of every method);
3. :func:`holistic_block`: the HT solves of the robust schedule (the ``"holistic"`` stage);
4. :func:`finish_block`: poses back in the rig's world, reprojection errors.

The compiled backend (:mod:`.numba`) runs the same steps in :mod:`..kernels` and is tested
against this one.
"""

from __future__ import annotations

import time

import numpy as np

from .. import dlt as _dlt
from .. import holistic as _ht
from ..robust import irls_weights
from .common import Cams, Outputs, Plan, YawCarry  # noqa: F401  (Cams: re-exported with the steps)


def block_points(kp, conf, cams, lt):
    """Normalised planes and weights of one block: x, y (V, N) (0 where invalid), valid, c2."""
    u, v = _dlt.pixels_to_planes(kp)
    x, y, failed = _dlt.normalize_planes(u, v, cams.K, cams.dist)
    nfail = _dlt._fix_failed(x, y, failed, u, v, cams.cameras)
    x, y, valid, c2, coef = planes_from_normalized(x, y, conf, lt)
    return x, y, valid, c2, nfail, coef


def valid_weights(x, y, c, lt):
    """Validity and base squared weights of normalised points ``x, y`` and their confidences
    ``c``, any one layout (``c`` unused with ``lt``: every view weighs 1): ``valid`` (finite point,
    confidence > 0; NaN counts as 0) and ``c2`` (c², 0 where invalid).  ``x, y`` become 0 where
    invalid and ``c`` is squared, both in place: give arrays of your own."""
    valid = np.isfinite(x)
    valid &= np.isfinite(y)
    if lt:
        c2 = valid.astype(float)
    else:
        valid &= c > 0  # NaN confidences count as 0
        c *= c
        c2 = c
        np.copyto(c2, 0.0, where=~valid)
    inval = ~valid
    np.copyto(x, 0.0, where=inval)
    np.copyto(y, 0.0, where=inval)
    return valid, c2


def planes_from_normalized(x, y, conf, lt):
    """:func:`block_points` from undistorted normalised planes ``x, y (V, N)`` (modified in
    place) and ``conf (F, V, J)`` (not modified): ``x, y, valid, c2, coef``."""
    c = None
    if not lt:
        c = _dlt.values_to_planes(conf)
        if np.may_share_memory(c, conf):  # one frame: the planes are a view of the caller's array
            c = c.copy()
    valid, c2 = valid_weights(x, y, c, lt)
    return x, y, valid, c2, _dlt.coef_planes(x, y)


def _dlt_solve(coef, w2, cams):
    """``X (3, N)`` and the normal planes ``m (9, N)`` it solves."""
    m = _dlt.normal_planes_from_coef(coef, w2, cams.basis)
    return _dlt.solve_sym3_planes(m), m


def algebraic(x, y, c2, uw, cams, normalization, robust, scale, kernel, iters, coef=None):
    """AT of a block on planes: ``X (3, N)``, final squared row weights ``w2 (V, N)``, the
    depth factor ``fw`` (``(V, N)`` or 1.0) of the angle normalisation and the normal
    planes ``m (9, N)`` of the last solve."""
    if coef is None:
        coef = _dlt.coef_planes(x, y)
    w2 = c2 * uw
    X, m = _dlt_solve(coef, w2, cams)
    fw = 1.0
    if normalization == "angle":
        fw = depth_factor(X, cams, w2 > 0)
        w2 = w2 * fw
        Xn, m = _dlt_solve(coef, w2, cams)
        X = np.where(np.isfinite(Xn), Xn, X)
    if robust and iters > 0:
        base = c2 * uw * fw
        for _ in range(iters):
            fin = np.isfinite(X).all(0)
            rx, ry, _z = _dlt.residual_planes(np.where(fin, X, 0.0), x, y, cams.R, cams.t)
            om = irls_weights(rx, ry, scale, kernel)
            np.copyto(om, 1.0, where=~fin[None])
            w2 = om * base
            Xn, m = _dlt_solve(coef, w2, cams)
            X = np.where(np.isfinite(Xn), Xn, X)
    return X, w2, fw, m


def depth_factor(X, cams, valid):
    """``(z̄_j / z_vj)²`` for the angle normalisation, 1 where undefined."""
    fin = np.isfinite(X).all(0)
    z = cams.R[:, 2] @ np.where(fin, X, 0.0) + cams.t[:, 2:3]  # depth of X in every camera (V, N)
    ok = valid & (z > 0) & fin[None]
    zs = np.where(ok, z, 0.0)
    cnt = ok.sum(0)
    with np.errstate(all="ignore"):
        zbar = zs.sum(0) / cnt
        f = (zbar[None] / z) ** 2
    return np.where(ok & np.isfinite(f), f, 1.0)


def holistic_block(
    X,
    x,
    y,
    coef,
    m_at,
    c2,
    uw,
    w2,
    fw,
    cams,
    model,
    cs,
    sn,
    mu0,
    qcm,
    scale,
    kernel,
    it_ht,
    irls_cg_steps,
    tol,
    max_iter,
    stats,
    J,
):
    """HT for one block; returns ``Y (3, N)`` (up-aligned world) and ``used (Fb,)`` frames solved.

    ``mu0 (Fb, J, 3)`` each frame's mean pose and ``qcm (Fb, 3J)`` its prior right-hand side
    (coordinate-major): the sequence's self-calibrated prior (the pipeline's ``calib``)."""
    N = X.shape[1]
    Fb = N // J
    X3 = X.reshape(3, J, Fb)
    okj = np.isfinite(X3).all(0)  # (J, Fb)
    used = okj.any(0)
    cnt = okj.sum(0)
    with np.errstate(all="ignore"):
        mean_j = np.where(okj, X3, 0.0).sum(1) / cnt  # (3, Fb)
    x0 = np.where(okj, X3, np.where(np.isfinite(mean_j), mean_j, 0.0)[:, None, :])
    Zroot = None
    if model.rooting == "at":
        Zat = np.stack([cs * X3[0] + sn * X3[1], cs * X3[1] - sn * X3[0], X3[2]])  # (3, J, Fb)
        with np.errstate(all="ignore"):
            # fallback root: align the mean pose to the triangulated joints
            fb_root = np.where(okj, Zat - mu0.transpose(2, 1, 0), 0.0).sum(1) / cnt
        Zr = Zat[:, model.skeleton.root]
        Zroot = np.where(np.isfinite(Zr).all(0), Zr, fb_root)
        Zroot = np.where(np.isfinite(Zroot), Zroot, 0.0)
    w2h = w2
    Y = None
    q3 = qcm.reshape(Fb, 3, J).transpose(1, 2, 0)
    base = c2 * uw * fw if it_ht > 0 else None  # the IRLS weights multiply this
    for k in range(1 + it_ht):
        if k > 0:
            rx, ry, _ = _dlt.residual_planes(Y, x, y, cams.R, cams.t)
            w2h = irls_weights(rx, ry, scale, kernel)
            w2h *= base
        # the first solve uses AT's final weights: its normal planes are AT's
        m = (m_at if k == 0 else _dlt.normal_planes_from_coef(coef, w2h, cams.basis)).reshape(9, J, Fb)
        if not used.all():  # frames with no usable joint: a harmless identity system
            m[:, :, ~used] = 0.0
            m[0][:, ~used] = m[3][:, ~used] = m[5][:, ~used] = 1.0
        # the IRLS steps before the last only set weights: a few CG steps are enough there
        fixed = None if (k == it_ht or not irls_cg_steps) else irls_cg_steps
        Y3 = _ht.ht_block(
            m, cs, sn, model, Zroot, x0, tol=tol, stats=stats, fixed_iterations=fixed, q=q3, max_iter=max_iter
        )
        x0 = Y3
        Y = Y3.reshape(3, N)
    Y = Y.copy()
    Y.reshape(3, J, Fb)[:, :, ~used] = np.nan
    return Y, used


def pixel_errors(X, x, y, cams):
    """Reprojection errors ``(V, N)`` in ideal (undistorted) pixels of joint planes ``X (3, N)``
    mm against the normalised planes ``x, y (V, N)`` (NaN where ``X`` is NaN or behind a camera)."""
    rx, ry, _ = _dlt.residual_planes(X, x, y, cams.R, cams.t)
    K = cams.K
    du = K[:, 0, 0, None] * rx
    if np.any(K[:, 0, 1] != 0):
        du += K[:, 0, 1, None] * ry
    dv = K[:, 1, 1, None] * ry
    du *= du
    dv *= dv
    du += dv
    return np.sqrt(du, out=du)


def finish_block(poses, reproj, b0, b1, X, x, y, valid, cams, R_up, J, esum):
    """Write a block's poses (world frame) and reprojection errors (px); accumulate per-camera sums."""
    fb = b1 - b0
    e = pixel_errors(X, x, y, cams)
    np.copyto(e, np.nan, where=~valid)
    ok = np.isfinite(e)
    esum[1] += ok.sum(1)
    esum[0] += np.where(ok, e, 0.0).sum(1)
    V = e.shape[0]
    reproj[b0:b1] = e.reshape(V, J, fb).transpose(2, 0, 1)
    if np.array_equal(R_up, np.eye(3)):
        poses[b0:b1] = X.reshape(3, J, fb).transpose(2, 1, 0)
    else:
        poses[b0:b1] = _dlt.planes_to_joints(X, fb) @ R_up


class NumpyBackend:
    """The pipeline on numpy, a chunk at a time (:func:`ppp_toolkit.triangulation.pipeline.run`)."""

    def __init__(self, plan: Plan, yaw: YawCarry):
        self.p = plan
        self.yaw = yaw
        self.nfail = 0
        self.t_at = 0.0
        self.t_ht = 0.0

    def chunk(self, kp, conf, out: Outputs, c0: int) -> None:
        """Triangulate frames ``c0 : c0 + len(kp)`` of the call (``kp (Fc, V, J, 2)``,
        ``conf (Fc, V, J)``) into ``out``."""
        p = self.p
        cams = p.cams
        J = kp.shape[2]
        c1 = c0 + kp.shape[0]
        bf = p.block_frames
        blocks = []
        for b0 in range(c0, c1, bf):
            b1 = min(c1, b0 + bf)
            ta = time.perf_counter()
            x, y, valid, c2, nf, coef = block_points(
                kp[b0 - c0 : b1 - c0], conf[b0 - c0 : b1 - c0], cams, not p.spec.uses_confidence
            )
            self.nfail += nf
            usable = valid.sum(0) >= p.min_views
            uw = usable[None].astype(float)
            if p.conf_gain2 != 1.0:
                c2 *= p.conf_gain2
            X, w2, fw, m_at = algebraic(x, y, c2, uw, cams, p.normalization, p.robust, p.scale, p.kernel, p.it_at, coef)
            X[:, ~usable] = np.nan
            self.t_at += time.perf_counter() - ta
            blocks.append((b0, b1, x, y, valid, c2, uw, usable, X, w2, fw, coef, m_at))
        if p.model is None:
            for b0, b1, x, y, valid, c2, uw, usable, X, w2, fw, coef, m_at in blocks:
                finish_block(out.poses, out.reproj, b0, b1, X, x, y, valid, cams, p.R_up, J, out.esum)
            return
        th = time.perf_counter()
        cs, sn = self.yaw(np.concatenate([_dlt.planes_to_joints(blk[8], blk[1] - blk[0]) for blk in blocks]))
        for b0, b1, x, y, valid, c2, uw, usable, X, w2, fw, coef, m_at in blocks:
            sl = slice(b0 - c0, b1 - c0)
            rows = p.calib["row"][b0:b1]
            Y, used = holistic_block(
                X,
                x,
                y,
                coef,
                m_at,
                c2,
                uw,
                w2,
                fw,
                cams,
                p.model,
                cs[sl],
                sn[sl],
                p.calib["mu0"][rows],
                p.calib["qcm"][rows],
                p.scale,
                p.kernel,
                p.it_ht,
                p.irls_cg_steps,
                p.tol,
                p.max_iter,
                p.stats,
                J,
            )
            finish_block(out.poses, out.reproj, b0, b1, Y, x, y, valid, cams, p.R_up, J, out.esum)
            fb = b1 - b0
            out.filled[b0:b1] = (~usable.reshape(J, fb).T) & used[:, None]
        self.t_ht += time.perf_counter() - th
