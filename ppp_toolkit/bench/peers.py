"""Peers in the same run: aniposelib (triangulate, optim_points) and a dense-solve floor for HT.

aniposelib is optional (the ``bench`` extra) and imported only here, inside functions.

Adapter (:func:`camera_group`): one ``aniposelib.cameras.Camera`` per camera of our
:class:`~ppp_toolkit.cameras.Rig` in millimetres: ``matrix = K``, ``dist = [k1, k2, p1, p2,
k3]`` (the same OpenCV model), ``rvec`` = Rodrigues vector of our world->camera ``R``,
``tvec = t`` (mm), ``size = (w, h)``.  aniposelib has no unit of its own: 3D points come out
in the unit of ``tvec`` (mm here).  ``CameraGroup.triangulate(points, undistort=True)``
undistorts with ``cv2.undistortPoints`` (iterative) and solves the homogeneous DLT by SVD
in normalised coordinates, every view with weight 1 (no confidences);
``optim_points`` minimises reprojection error in distorted pixels (``cv2.projectPoints``,
soft-L1 beyond 15 px) + limb-length constancy + optional temporal smoothness, by
``scipy.optimize.least_squares`` with finite-difference Jacobians.  Both are fed exactly
the 2D points our methods get (NaN = missing) and the same cameras; before any number is
trusted :func:`verify` checks, on clean input, that aniposelib's projection matches ours
and its triangulation matches our LT to < 1 mm.
"""

from __future__ import annotations

import contextlib
import time
import warnings

import numpy as np

from ..errors import MissingDependencyError

VERIFY_TOL_MM = 1.0
#: aniposelib optim_points settings used here (its own defaults; smoothing on = 4, off = 0)
OPTIM_KW = {"scale_length": 2.0, "reproj_error_threshold": 15.0, "reproj_loss": "soft_l1", "n_deriv_smooth": 1}
SMOOTH_ON = 4.0
#: CameraGroup.triangulate processes points in batches of this many (each shape is compiled once by JAX)
ANI_BATCH = 100_000


def aniposelib():
    try:
        import aniposelib.cameras as ac
    except ImportError:
        raise MissingDependencyError(
            "the aniposelib peer needs the bench extra: pip install 'ppp_toolkit[bench]'"
        ) from None
    return ac


def available() -> bool:
    try:
        aniposelib()
        return True
    except MissingDependencyError:
        return False
    except Exception:  # noqa: BLE001 - a broken install (jax, cv2) counts as unavailable
        return False


@contextlib.contextmanager
def _quiet():
    """aniposelib's numba object-mode fall-backs warn on every call; silence them here only."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def camera_group(rig):
    """aniposelib ``CameraGroup`` from our rig (converted to mm)."""
    from ..cameras import matrix_to_rodrigues

    ac = aniposelib()
    rig = rig.in_units("mm")
    cams = [
        ac.Camera(
            matrix=np.asarray(c.K, float),
            dist=np.asarray(c.dist, float),
            size=tuple(float(s) for s in c.image_size),
            rvec=np.asarray(matrix_to_rodrigues(c.R), float).ravel(),
            tvec=np.asarray(c.t, float).ravel(),
            name=c.name,
        )
        for c in rig.cameras
    ]
    return ac.CameraGroup(cams)


def to_views(kp: np.ndarray, conf: np.ndarray | None = None) -> np.ndarray:
    """Our ``(F, V, J, 2)`` (NaN / confidence 0 = missing) -> aniposelib ``(V, F, J, 2)``."""
    a = np.array(np.transpose(kp, (1, 0, 2, 3)), dtype=float)
    if conf is not None:
        a[np.transpose(conf, (1, 0, 2)) <= 0] = np.nan
    return a


def _group_cached(rig, cache):
    if cache is None:
        return camera_group(rig)
    key = ("cg", id(rig))
    if key not in cache:
        cache[key] = (camera_group(rig), rig)  # keep rig alive so its id stays unique
    return cache[key][0]


def anipose_triangulate(pred, cache: dict | None = None, warm: bool = True) -> tuple[np.ndarray, float]:
    """``CameraGroup.triangulate`` of every frame -> ``(poses (F, J, 3) mm, seconds)``.

    ``warm``: first run untimed on just enough points to compile every batch shape of this
    input, so that JAX's compilation (~1-2 s per shape) is not counted.
    """
    cg = _group_cached(pred.rig, cache)
    F, V, J, _ = pred.keypoints2d.shape
    pts = to_views(pred.keypoints2d, pred.confidence).reshape(V, F * J, 2)
    with _quiet():
        if warm:  # compile every batch shape this call will use (aniposelib batches 100k points)
            n = pts.shape[1]
            cg.triangulate(pts[:, : (n if n <= ANI_BATCH else ANI_BATCH + n % ANI_BATCH)], undistort=True)
        t = time.perf_counter()
        X = cg.triangulate(pts, undistort=True)
        dt = time.perf_counter() - t
    return np.asarray(X, float).reshape(F, J, 3), dt


def anipose_optim(pred, frames: np.ndarray, smooth: bool, init: np.ndarray | None = None) -> tuple[np.ndarray, float]:
    """``CameraGroup.optim_points`` on the contiguous ``frames`` (limb-length constraints on
    every bone, confidences as ``scores``; temporal smoothing on = ``scale_smooth`` 4, off = 0).

    ``init``: the starting 3D points ``(len(frames), J, 3)`` (default: aniposelib's
    triangulate, as anipose does; not counted in the time).  Returns ``(poses, seconds)``.
    """
    cg = camera_group(pred.rig)
    sub_kp = pred.keypoints2d[frames]
    sub_c = pred.confidence[frames]
    pts = to_views(sub_kp, sub_c)
    V, n, J, _ = pts.shape
    with _quiet():
        if init is None:
            init = np.asarray(cg.triangulate(pts.reshape(V, n * J, 2), undistort=True)).reshape(n, J, 3)
        cons = [[int(a), int(b)] for a, b in pred.skeleton.bones]
        scores = np.transpose(sub_c, (1, 0, 2)).astype(float)
        t = time.perf_counter()
        Y = cg.optim_points(
            pts, init, constraints=cons, scale_smooth=SMOOTH_ON if smooth else 0.0, scores=scores, **OPTIM_KW
        )
        dt = time.perf_counter() - t
    return np.asarray(Y, float).reshape(n, J, 3), dt


def verify(pred_clean, our_lt: np.ndarray) -> dict:
    """Check the adapter on clean input: projections and triangulation against ours.

    Returns ``{"projection_max_px", "triangulation_max_mm", "triangulation_mean_mm",
    "mpjpe_vs_gt_mm", "ok"}``; ``ok`` when the triangulation differs from our LT by less
    than :data:`VERIFY_TOL_MM` everywhere.
    """
    cg = camera_group(pred_clean.rig)
    gt = pred_clean.joints3d_gt
    F, V, J, _ = pred_clean.keypoints2d.shape
    sub = np.arange(0, F, max(1, F // 500))
    with _quiet():
        proj = np.asarray(cg.project(gt[sub].reshape(-1, 3)))  # (V, N, 2)
    ours = pred_clean.rig.in_units("mm").project(gt[sub])  # (F, V, J, 2)
    ours = np.transpose(ours, (1, 0, 2, 3)).reshape(V, -1, 2)
    dproj = np.abs(proj - ours)
    X, _ = anipose_triangulate(pred_clean, warm=False)
    d = np.linalg.norm(X - our_lt, axis=-1)
    e = np.linalg.norm(X - gt, axis=-1)
    fin = np.isfinite(d)
    out = {
        "frames": int(F),
        "projection_max_px": float(np.nanmax(dproj)),
        "triangulation_max_mm": float(np.nanmax(d)) if fin.any() else None,
        "triangulation_mean_mm": float(np.nanmean(d)) if fin.any() else None,
        "mpjpe_vs_gt_mm": float(np.nanmean(e)) if np.isfinite(e).any() else None,
        "nan_mismatch": int((np.isnan(X).any(-1) != np.isnan(our_lt).any(-1)).sum()),
    }
    out["ok"] = bool(fin.any() and out["triangulation_max_mm"] < VERIFY_TOL_MM and out["nan_mismatch"] == 0)
    return out


# ----------------------------------------------------------------------------- dense-solve floor
def ht_systems(pred, prior, n_frames: int):
    """The HT linear systems of ``n_frames`` frames (real frames tiled), dense.

    Builds, with the public lower-level functions, exactly the per-frame system HT solves
    for ``robust=False, normalization="metric", up=+z`` with the prior's default hops, λ and
    D: ``(D_f + P) Z = b_f`` (``D_f`` the block-diagonal confidence²-weighted DLT normal
    matrices rotated into the frame's yaw, ``P`` the fixed prior Hessian).  Returns
    ``(M (F, 3J, 3J), rhs (F, 3J), cs, sn, pred_tiled)``.
    """
    from dataclasses import replace

    from ..triangulation import dlt as D
    from ..triangulation import holistic as H
    from ..triangulation.backends.numpy import Cams, block_points
    from .common import tile_frames

    kp = tile_frames(pred.keypoints2d, n_frames)
    conf = tile_frames(pred.confidence, n_frames)
    big = replace(
        pred,
        keypoints2d=kp,
        confidence=conf,
        joints3d_gt=None,
        keypoints2d_gt=None,
        subject=None,
        action=None,
        frame_index=None,
        extra={},
    )
    F, V, J, _ = kp.shape
    cams = Cams(pred.rig, np.eye(3))
    x, y, valid, c2, _, _ = block_points(kp, conf, cams, False)  # the pipeline's own first step (numpy)
    usable = valid.sum(0) >= 2
    w2 = c2 * usable[None]
    m = D.normal_planes(x, y, w2, cams.basis)  # (9, N), N = J * F joint-major
    X = D.solve_sym3_planes(m)
    Xat = D.planes_to_joints(X, F)
    cs, sn, _ = H.yaw_rotations(Xat, pred.skeleton)
    m = m.reshape(9, J, F)  # the layout of holistic.ht_block: frames on the last axis
    hops = sorted(prior.lambdas) if prior.lambdas else prior.hops
    model = H.build_model(
        pred.skeleton, {h: prior.hop(h) for h in hops}, {h: prior.lambdas.get(h, 0.0) for h in hops}, "self"
    )
    cm = model.coordinate_major()
    mz = H.rotate_sym_planes(m, cs, sn)
    M = H.dense_matrix(mz[:6], cm["P"])  # (F, 3J, 3J) coordinate-major
    rhs = np.ascontiguousarray((cm["q"][:, :, None] - mz[6:9]).transpose(2, 0, 1)).reshape(F, 3 * J)
    return M, rhs, cs, sn, big


def dense_floor(pred, prior, n_frames: int, repeats: int = 3) -> dict:
    """Time a bare batched ``numpy.linalg.solve`` of the HT systems (the speed floor).

    Also checks that the dense solution is HT's (``triangulate(..., robust=False,
    normalization="metric", up=+z)``): ``max_diff_mm``.
    """
    from ..triangulation import triangulate

    t = time.perf_counter()
    M, rhs, cs, sn, big = ht_systems(pred, prior, n_frames)
    t_build = time.perf_counter() - t
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        Z = np.linalg.solve(M, rhs[..., None])[..., 0]
        ts.append(time.perf_counter() - t)
    F = M.shape[0]
    J = pred.skeleton.n_joints
    Zc = Z.reshape(F, 3, J)  # coordinate-major
    Y = np.empty((F, J, 3))
    Y[..., 0] = cs[:, None] * Zc[:, 0] - sn[:, None] * Zc[:, 1]
    Y[..., 1] = sn[:, None] * Zc[:, 0] + cs[:, None] * Zc[:, 1]
    Y[..., 2] = Zc[:, 2]
    check = None
    try:
        r = triangulate(
            big,
            method="ht",
            prior=prior,
            robust=False,
            normalization="metric",
            up=(0.0, 0.0, 1.0),
            adapt=False,
            ppca_beta=0.0,
            confidence_reference=0.0,
        )  # the paper's system, as built above
        d = np.linalg.norm(Y - r.poses, axis=-1)
        check = float(np.nanmax(d)) if np.isfinite(d).any() else None
    except Exception as e:  # noqa: BLE001 - the check is informative only
        check = f"check failed: {e}"
    med = float(np.median(ts))
    return {
        "frames": int(F),
        "system_size": int(M.shape[1]),
        "solve_seconds": ts,
        "solve_median_s": med,
        "fps": F / med if med > 0 else None,
        "build_seconds": t_build,
        "max_diff_vs_ht_mm": check,
        "bytes": int(M.nbytes),
    }
