"""Multi-view triangulation: LT, AT and Holistic Triangulation (HT).

``triangulate(preds, method="ht")`` is the library entry point (``ppp triangulate`` is a
thin wrapper).  Methods:

- ``lt``: per-joint DLT, every available view with weight 1;
- ``at``: confidence-weighted DLT (Iskakov et al. 2019);
- ``ht``: the holistic solve of the paper (:mod:`.holistic`): AT's data term plus the
  multi-hop KCS/PCA prior, rotated into each frame's orientation (from the AT pose).

All three undistort the 2D points first and use metric-normalised DLT rows
(:mod:`.dlt`); ``robust=True`` adds Cauchy IRLS view down-weighting (:mod:`.robust`) to
AT and HT.  The lower-level array functions (``dlt.dlt``, ``dlt.dlt_pixels``,
``holistic.build_model``, ``holistic.ht_block``, ``holistic.ht_direct``) are public for the
refine layer and the benchmarks.

Normalisation of the DLT rows (what λ means)
---------------------------------------------
:mod:`.dlt` writes each view's rows on normalised image points, i.e. the algebraic rows
``(u P3 - P1)``, ``(v P3 - P2)`` divided by the focal length: the residual is the offset
of the point from the ray at its depth, in mm ("metric").  With
``normalization="angle"`` (default for AT and HT) a first metric DLT gives each joint's
depth ``z_vj`` in every camera, and each view's two rows are then multiplied by
``z̄_j / z_vj`` (``z̄_j`` = the mean of those depths over the views that see the joint):
a view's residual becomes its angular reprojection error (``|x̃ - x_c/z_c|``, i.e.
pixels / focal length) times a common per-joint depth -- millimetres at the subject,
with every view weighted by its angular error as a detector's noise is.  AT is the
confidence-weighted DLT on these rows (the per-joint factor ``z̄_j`` does not change AT),
and HT uses exactly AT's rows as its data term, so λ = 0 reproduces AT.  The data term is
in mm² like the prior, λ is dimensionless, and the result is unchanged when the images and
intrinsics are rescaled (the rows do not depend on ``K``) or the world is given in metres
(the library converts to mm; every term scales alike).  The IRLS weights use the angular
residual, so the robust scale is unit-free too.  ``normalization="metric"`` skips the
depth step.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError, InputError, MissingDependencyError
from ..io.formats import Predictions
from . import dlt as _dlt
from . import holistic as _ht
from .robust import irls_weights
from ..up import rig_up  # noqa: F401  (public here for callers of triangulation.rig_up)

METHODS = ("lt", "at", "ht")
#: CG steps of the intermediate IRLS solves of robust HT (the last solve runs to ``cg_tol``)
IRLS_CG_STEPS = 3
NORMALIZATIONS = ("angle", "metric")

#: every hyper-parameter of triangulate() with its default (written into every output)
DEFAULTS = {
    "method": "ht",
    "min_views": 2,
    "robust": {"lt": False, "at": False, "ht": True},
    "rooting": "self",
    "normalization": "angle",
    "robust_kernel": "cauchy",
    # "auto": calibrate.SCALE_FACTOR × the median first-pass residual, within
    # calibrate.SCALE_BOUNDS (8.7 mrad = 10 px at f = 1150 on the simulated `typical` preset);
    # a number: that fixed scale in normalised units (rad)
    "robust_scale": "auto",
    # HT: replace the prior's mean by each sequence's own mean shape from a first-pass robust
    # AT (calibrate.person_means) when the sequence has at least adapt_min_frames frames
    # (measured on subject 03 cut into sequences of N frames: a gain from N = 10 on, a loss
    # at N = 5 with 2 views; 20 leaves a margin for noisier real detections)
    "adapt": True,
    "adapt_min_frames": 20,
    # HT: probabilistic-PCA penalty inside each hop's subspace, β σ²/e_k per component
    # (holistic.build_model); keeps joints that no view sees near the (adapted) mean
    "ppca_beta": 1.0,
    # HT: scale the data term's squared confidences so that their median over the call is
    # this value (calibrate.confidence_gain): λ then means the same for a detector whose
    # scores run lower (OpenPose: median c² 0.41 on the Pose2Sim demo) as for the simulator's
    # `typical` preset the λ were tuned on (median c² 0.81); 0 = off (raw confidences)
    "confidence_reference": 0.81,
    # IRLS steps (on AT, on HT) per method: AT alone converges in ~6 steps; for HT one AT
    # step then 4 HT steps (the prior makes HT's residuals the better outlier test).  Subject
    # 03 typical, 4 / 2 views, mm: (1, 3) 19.78 / 40.02, (1, 4) 19.72 / 39.98, (1, 6) 19.68 /
    # 39.94, (2, 3) 19.85 / 40.32; each HT step costs ~10% of robust HT's time
    "robust_iters": {"at": (6, 0), "ht": (1, 4)},
    "cg_tol": 1e-7,      # mm (see holistic.solve_system); 1e-8 costs 2 more CG steps
    "block_frames": 1024,
    "chunk_frames": 20480,  # a multiple of kernels.HT_GROUP
    # "numba": the compiled per-frame kernels of .kernels (all cores); "numpy": the
    # vectorised reference implementation (same algorithm, agrees to 1e-6 mm)
    "backend": "numba",
    "threads": 0,        # threads of the compiled kernels; 0 = every core (available_cores())
}
BACKENDS = ("numba", "numpy")


@dataclass
class TriangulationResult:
    """Output of :func:`triangulate`.

    Attributes:
        poses: ``(F, J, 3)`` mm, world frame of the rig (NaN = not triangulated).
        filled: ``(F, J)`` bool, joint seen in fewer than ``min_views`` views and filled
            from the prior (HT only; always False for LT/AT).
        n_views: ``(F, J)`` int, views with a finite 2D point.
        reproj_error: ``(F, V, J)`` reprojection error in ideal (undistorted) pixels of
            every view's point against the output pose (NaN where either is missing).
        summary: counts and timings (see :func:`triangulate`).
        params: every parameter used (method, λ, hops, dims, prior identity, ...).
    """

    poses: np.ndarray
    filled: np.ndarray
    n_views: np.ndarray
    reproj_error: np.ndarray
    summary: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)


# ---------------------------------------------------------------------- validation
def _resolve_prior_params(prior, skeleton, hops, lambdas, dims):
    if not prior.skeleton.same_as(skeleton):
        raise InputError(
            f"prior {prior.path or '<memory>'}: fitted for skeleton '{prior.skeleton.name}' "
            f"({prior.skeleton.n_joints} joints), but the predictions use '{skeleton.name}' ({skeleton.n_joints} joints)"
        )
    if hops is None:
        hops = sorted(prior.lambdas) if prior.lambdas else prior.hops
        if lambdas is not None and len(lambdas) != len(hops) and len(lambdas) == len(prior.hops):
            hops = prior.hops
    hops = [int(h) for h in hops]
    if len(set(hops)) != len(hops) or not hops:
        raise InputError(f"hops: give each hop once, e.g. 0,1,2; got {hops}")
    for h in hops:
        if h not in prior.pca:
            raise InputError(f"hops: the prior {prior.path or '<memory>'} has no PCA for hop {h}; available hops: {prior.hops}")
    if lambdas is None:
        missing = [h for h in hops if h not in prior.lambdas]
        if missing:
            raise InputError(f"lambdas: the prior stores no default λ for hop(s) {missing}; pass --lambdas")
        lambdas = [prior.lambdas[h] for h in hops]
    lambdas = [float(x) for x in lambdas]
    if len(lambdas) != len(hops):
        raise InputError(f"lambdas: {len(lambdas)} value(s) for {len(hops)} hop(s) {hops}; give one λ per hop")
    for h, l in zip(hops, lambdas):
        if not np.isfinite(l) or l < 0:
            raise InputError(f"lambdas: hop {h}: expected a finite value >= 0, got {l}")
    if dims is None:
        dims = [prior.dims.get(h, prior.pca[h].dim) for h in hops]
    dims = [int(d) for d in dims]
    if len(dims) != len(hops):
        raise InputError(f"dims: {len(dims)} value(s) for {len(hops)} hop(s) {hops}; give one D per hop")
    for h, d in zip(hops, dims):
        stored = prior.pca[h].components.shape[0]
        if d < 0 or d > stored:
            raise InputError(f"dims: hop {h}: D = {d} outside [0, {stored}] (components stored in the prior)")
    return hops, lambdas, dims


def _check_preds(preds: Predictions):
    kp = np.asarray(preds.keypoints2d)
    if kp.ndim != 4 or kp.shape[-1] != 2:
        raise InputError(f"keypoints2d: expected shape (F, V, J, 2), got {kp.shape}")
    F, V, J, _ = kp.shape
    if V < 2:
        raise InputError(f"keypoints2d: need at least 2 views (cameras) to triangulate, got V = {V}")
    if len(preds.rig) != V:
        raise InputError(f"keypoints2d has V = {V} views but the rig has {len(preds.rig)} cameras")
    if preds.skeleton.n_joints != J:
        raise InputError(f"keypoints2d has J = {J} joints but skeleton '{preds.skeleton.name}' has {preds.skeleton.n_joints}")
    conf = np.asarray(preds.confidence) if preds.confidence is not None else np.ones((F, V, J))
    if conf.shape != (F, V, J):
        raise InputError(f"confidence: expected shape {(F, V, J)}, got {conf.shape}")
    return kp, conf


# ---------------------------------------------------------------------- the pipeline
class _Cams:
    def __init__(self, rig, R_up):
        rig = rig.in_units("mm")
        ca = _dlt.camera_arrays(rig)
        _dlt.check_cameras(ca["K"], ca["R"], ca["t"])
        self.cameras = rig.cameras
        self.K = ca["K"]
        self.dist = ca["dist"] if np.any(ca["dist"] != 0) else None
        self.R = ca["R"] @ R_up.T  # cameras of the up-aligned world X' = R_up X
        self.t = ca["t"]
        self.basis = _dlt.camera_basis(self.R, self.t)
        self.V = len(rig)


def _block_points(kp, conf, cams, lt):
    """Normalised planes and weights of one block: x, y (V, N) (0 where invalid), valid, c2."""
    u, v = _dlt.pixels_to_planes(kp)
    x, y, failed = _dlt.normalize_planes(u, v, cams.K, cams.dist)
    nfail = _dlt._fix_failed(x, y, failed, u, v, cams.cameras)
    valid = np.isfinite(x)
    valid &= np.isfinite(y)
    if lt:
        c2 = valid.astype(float)
    else:
        c = _dlt.values_to_planes(conf)
        valid &= c > 0  # NaN confidences count as 0
        c *= c
        c2 = c
        np.copyto(c2, 0.0, where=~valid)
    inval = ~valid
    np.copyto(x, 0.0, where=inval)
    np.copyto(y, 0.0, where=inval)
    return x, y, valid, c2, nfail, _dlt.coef_planes(x, y)


def _dlt_solve(coef, w2, cams):
    """``X (3, N)`` and the normal planes ``m (9, N)`` it solves."""
    m = _dlt.normal_planes_from_coef(coef, w2, cams.basis)
    return _dlt.solve_sym3_planes(m), m


def _at(x, y, c2, uw, cams, normalization, robust, scale, kernel, iters, coef=None):
    """AT of a block on planes: ``X (3, N)``, final squared row weights ``w2 (V, N)``, the
    depth factor ``fw`` (``(V, N)`` or 1.0) of the angle normalisation and the normal
    planes ``m (9, N)`` of the last solve."""
    if coef is None:
        coef = _dlt.coef_planes(x, y)
    w2 = c2 * uw
    X, m = _dlt_solve(coef, w2, cams)
    fw = 1.0
    if normalization == "angle":
        fw = _depth_factor(X, cams, w2 > 0)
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


def _depth_factor(X, cams, valid):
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


def _one_blas_thread():
    """Limit BLAS to one thread for the call: the GEMMs here are small (51×51 by ~1000
    frames), and OpenBLAS's threads make them several times slower (measured: 4× on a
    busy 2-core machine).  ``threadpoolctl`` ships with scikit-learn, a dependency."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1, user_api="blas")


def triangulate(preds: Predictions, method: str = "ht", prior=None, lambdas=None, hops=None, dims=None,
                min_views: int = 2, robust: bool | None = None, rooting: str | None = None, progress=None,
                *, up=None, normalization: str | None = None, robust_scale: float | None = None,
                robust_kernel: str | None = None, robust_iters: tuple[int, int] | None = None,
                block_frames: int | None = None, chunk_frames: int | None = None, tol: float | None = None,
                backend: str | None = None, threads: int | None = None, adapt: bool | None = None,
                adapt_min_frames: int | None = None, ppca_beta: float | None = None,
                confidence_reference: float | None = None) -> TriangulationResult:
    """Triangulate 2D predictions into 3D poses (BLAS limited to one thread during the call).

    Args:
        preds: :class:`~ppp_toolkit.io.formats.Predictions` with ``keypoints2d (F, V, J, 2)``
            px (NaN = missing), ``confidence (F, V, J)``, the rig (any units).
        method: ``"lt"``, ``"at"`` or ``"ht"`` (default).
        prior: a :class:`~ppp_toolkit.priors.bundle.PriorBundle`, a path, or None (HT: the
            default prior shipped with the package; ignored by LT/AT).
        lambdas: ``λ_s`` per hop (list aligned with ``hops``); None = the prior's tuned
            defaults.  ``hops``: which of the prior's hops to use (None = the prior's).
            ``dims``: ``D_s`` per hop (None = the prior's defaults).
        min_views: a joint needs at least this many views with a point (>= 2); LT/AT give
            NaN below it, HT fills the joint from the prior and marks ``filled``.
        robust: IRLS view down-weighting (None = on for HT, off for LT/AT; ignored by LT).
        rooting: HT prior rooting, ``"self"`` (default) or ``"at"`` (the paper's).
        progress: callable ``progress(frames_done, frames_total)`` called after each chunk.
        up: the world's up vector for HT (None = the rig's, :func:`rig_up`, when the
            cameras agree on an axis; else estimated once per call from the AT poses with
            :func:`~ppp_toolkit.priors.canonical.estimate_up`).  ``params["up_source"]`` /
            ``summary["up_source"]`` say which: ``"given"``, ``"rig"`` or ``"poses"``.
        robust_scale: the Cauchy scale in normalised image units (rad), or ``"auto"`` /
            None (default): measured from the data (:func:`.calibrate.residual_scale`);
            ``params["robust_scale_source"]`` says which (``"data"`` or ``"given"``).
        adapt: HT only: self-calibrate the prior's mean per sequence (a sequence = one
            (subject, action); :mod:`.calibrate`) when it has at least ``adapt_min_frames``
            frames (default on, 30); ``summary["self_calibration"]`` records what was adapted.
        ppca_beta: HT only: weight of the probabilistic-PCA penalty inside the prior's
            subspaces (:func:`.holistic.build_model`; 0 = the paper's subspace-only prior).
        confidence_reference: HT only: the median squared confidence the data term is
            scaled to (default 0.81; 0 = raw confidences); ``params["confidence_gain"]``.
        normalization, robust_kernel, robust_iters (AT, HT), block_frames,
        chunk_frames, tol: advanced knobs, defaults in :data:`DEFAULTS`.
        backend: ``"numba"`` (default: the compiled per-frame kernels of :mod:`.kernels`,
            on ``threads`` cores) or ``"numpy"`` (the vectorised reference); the same
            algorithm, results equal to 1e-6 mm.
        threads: threads running the compiled kernels (None/0 = every core this process
            may use); the result does not depend on it.

    Returns:
        :class:`TriangulationResult`; ``summary`` has ``frames``, ``nan_frames`` (no
        usable view), ``filled_joints``, ``filled_per_joint``, ``mean_reproj_px_per_camera``,
        ``seconds``, ``fps``, ``undistort_fallbacks``, ``borrowed_yaw_frames``, solver stats.

    Raises:
        InputError: bad shapes, fewer than 2 cameras, a prior for another skeleton, λ/hops
            mismatch, NaN or singular cameras.
        DataError: no finite 2D point at all.
    """
    backend = backend or DEFAULTS["backend"]
    if backend not in BACKENDS:
        raise InputError(f"backend: expected one of {', '.join(BACKENDS)}, got '{backend}'")
    threads = int(threads if threads is not None else DEFAULTS["threads"])
    if threads < 0:
        raise InputError(f"threads: expected >= 0 (0 = all cores), got {threads}")
    with _one_blas_thread(), _kernel_pool(backend, threads) as (pool, n_threads):
        return _triangulate(preds, method, prior, lambdas, hops, dims, min_views, robust, rooting, progress, up,
                            normalization, robust_scale, robust_kernel, robust_iters, block_frames, chunk_frames, tol,
                            backend, n_threads, pool, adapt, adapt_min_frames, ppca_beta, confidence_reference)


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - macOS / Windows
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def _kernel_pool(backend, threads):
    """A thread pool for the compiled kernels (None for one thread or the numpy backend);
    yields ``(pool, n_threads)``."""
    if backend != "numba":
        yield None, 1
        return
    import importlib.util

    if importlib.util.find_spec("numba") is None:  # a declared dependency; only a broken install lands here
        raise MissingDependencyError("backend numba: numba is not installed; reinstall ppp_toolkit or use --backend numpy")
    n = available_cores() if threads == 0 else threads
    if n == 1:
        yield None, 1
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="ppp-triangulate") as pool:
        yield pool, n


def _triangulate(preds, method, prior, lambdas, hops, dims, min_views, robust, rooting, progress, up,
                 normalization, robust_scale, robust_kernel, robust_iters, block_frames, chunk_frames, tol,
                 backend="numpy", n_threads=1, pool=None, adapt=None, adapt_min_frames=None, ppca_beta=None,
                 confidence_reference=None):
    t_start = time.perf_counter()
    if method not in METHODS:
        raise InputError(f"method: expected one of {', '.join(METHODS)}, got '{method}'")
    kp, conf = _check_preds(preds)
    F, V, J, _ = kp.shape
    sk = preds.skeleton
    min_views = int(min_views)
    if min_views < 2:
        raise InputError(f"min_views: expected >= 2 (a 3D point needs two rays), got {min_views}")
    if min_views > V:
        raise InputError(f"min_views: {min_views} exceeds the number of views V = {V}")
    if robust is None:
        robust = DEFAULTS["robust"][method]
    robust = bool(robust) and method != "lt"
    normalization = normalization or DEFAULTS["normalization"]
    if normalization not in NORMALIZATIONS:
        raise InputError(f"normalization: expected one of {', '.join(NORMALIZATIONS)}, got '{normalization}'")
    scale_req = robust_scale if robust_scale is not None else DEFAULTS["robust_scale"]
    scale_auto = isinstance(scale_req, str)
    if scale_auto and scale_req != "auto":
        raise InputError(f"robust_scale: expected a number > 0 or 'auto', got '{scale_req}'")
    scale = float("nan") if scale_auto else float(scale_req)
    if not scale_auto and not (np.isfinite(scale) and scale > 0):
        raise InputError(f"robust_scale: expected a finite number > 0 (normalised image units) or 'auto', got {scale}")
    adapt = DEFAULTS["adapt"] if adapt is None else bool(adapt)
    adapt_min_frames = int(DEFAULTS["adapt_min_frames"] if adapt_min_frames is None else adapt_min_frames)
    if adapt_min_frames < 1:
        raise InputError(f"adapt_min_frames: expected >= 1, got {adapt_min_frames}")
    ppca_beta = float(DEFAULTS["ppca_beta"] if ppca_beta is None else ppca_beta)
    kernel = robust_kernel or DEFAULTS["robust_kernel"]
    it_at, it_ht = robust_iters if robust_iters is not None else DEFAULTS["robust_iters"].get(method, (0, 0))
    if not robust:
        it_at = it_ht = 0
    bf = int(block_frames or DEFAULTS["block_frames"])
    cf = max(bf, int(chunk_frames or DEFAULTS["chunk_frames"]))
    tol = float(tol if tol is not None else DEFAULTS["cg_tol"])

    # views with a point per (frame, joint), a chunk at a time (no input-sized temporaries)
    n_views = np.empty((F, J), np.int64)
    any_point = False
    for c0 in range(0, F, cf):
        c1 = min(F, c0 + cf)
        with np.errstate(all="ignore"):  # isfinite(u + v): one pass (.all(-1) over a length-2 axis is slow)
            finite = np.isfinite(kp[c0:c1, ..., 0] + kp[c0:c1, ..., 1])
        if method != "lt":  # LT ignores the confidences; AT/HT drop points of confidence 0
            finite &= conf[c0:c1] > 0
        np.sum(finite, axis=1, out=n_views[c0:c1])
        any_point = any_point or bool(finite.any())
    if not any_point:
        raise DataError("keypoints2d: no finite 2D point with positive confidence in any frame or view; nothing to triangulate")

    norm_eff = normalization if method != "lt" else "metric"
    params = {"method": method, "min_views": min_views, "robust": robust,
              "robust_kernel": kernel if robust else None, "robust_scale": None,
              "robust_iters": [it_at, it_ht] if robust else None, "normalization": norm_eff}

    # ---- prior / model
    model = None
    if method == "ht":
        from ..priors.bundle import PriorBundle, load_prior

        if not isinstance(prior, PriorBundle):
            prior = load_prior(prior)
        hops_, lams_, dims_ = _resolve_prior_params(prior, sk, hops, lambdas, dims)
        rooting = rooting or DEFAULTS["rooting"]
        if rooting not in _ht.ROOTINGS:
            raise InputError(f"rooting: expected one of {', '.join(_ht.ROOTINGS)}, got '{rooting}'")
        pcas = {h: prior.hop(h, D) for h, D in zip(hops_, dims_)}
        model = _ht.build_model(sk, pcas, dict(zip(hops_, lams_)), rooting, beta=ppca_beta)
        mu0 = _base_mean_pose(prior, sk)
        params.update({"hops": hops_, "lambdas": lams_, "dims": dims_, "rooting": rooting, "ppca_beta": ppca_beta,
                       "prior": prior.identity()})

    # ---- first pass (robust AT on a sample of every sequence's frames): the robust scale
    # from the data, the world up when the cameras do not give it, the person's shape
    seq_id, seq_labels = _sequence_ids(preds, F)
    first = None
    scale_info = None
    if (robust and scale_auto) or model is not None:
        first = _first_pass(kp, conf, preds.rig, seq_id, min_views, norm_eff, robust, scale_auto, scale, kernel,
                            DEFAULTS["robust_iters"]["at"][0], method == "lt")
        if robust and scale_auto:
            scale, scale_info = first["scale"], first["scale_info"]
    if robust:
        params["robust_scale"] = scale
        params["robust_scale_source"] = "data" if scale_auto else "given"
    # ---- up (HT only): given, else the rig's (cameras agree on an axis), else from AT poses
    R_up = np.eye(3)
    up_source = None
    if model is not None:
        if up is None:
            up_v = rig_up(preds.rig)
            up_source = "rig"
            if up_v is None:
                from ..up import estimate_up

                up_v = estimate_up(first["X"], sk)
                up_source = "poses"
        else:
            up_v = np.asarray(up, float).reshape(3)
            if not np.all(np.isfinite(up_v)) or np.linalg.norm(up_v) == 0:
                raise InputError(f"up: expected a finite non-zero 3-vector, got {up_v.tolist()}")
            up_v = up_v / np.linalg.norm(up_v)
            up_source = "given"
        R_up = _ht.up_alignment(up_v)
        params["up"] = [float(a) for a in up_v]
        params["up_source"] = up_source
    # ---- the prior's right-hand side per sequence (self-calibrated means)
    calib = None
    if model is not None:
        calib = _adapted_prior(model, mu0, first, R_up, seq_id, seq_labels, min_views, adapt, adapt_min_frames)
        params["adapt"] = {"enabled": adapt, "min_frames": adapt_min_frames, "sequences_adapted": int(calib["adapted"].sum())}
    # ---- HT: the data term's confidence scale (λ independent of the detector's score scale)
    conf_gain2 = 1.0
    if model is not None:
        ref = float(DEFAULTS["confidence_reference"] if confidence_reference is None else confidence_reference)
        if not np.isfinite(ref) or ref < 0:
            raise InputError(f"confidence_reference: expected a finite value >= 0 (0 = raw confidences), got {ref}")
        med = first["c2_median"]
        if ref > 0 and method != "lt" and np.isfinite(med) and med > 0:
            conf_gain2 = ref / med
        params["confidence_gain"] = conf_gain2
    cams = _Cams(preds.rig, R_up)

    poses = np.empty((F, J, 3))       # every block writes all its entries
    filled = np.zeros((F, J), bool)
    reproj = np.empty((F, V, J))
    stats = _ht.SolveStats()
    esum = np.zeros((2, V))  # per camera: sum and count of finite reprojection errors
    nfail_total = 0
    yaw = _YawCarry(sk)
    t_at = t_ht = 0.0

    fast = None
    if backend == "numba":
        fast = _Compiled(cams, method, norm_eff, min_views, robust, scale, kernel,
                         it_at, it_ht, tol, model, calib, R_up, yaw, pool, n_threads, np.sqrt(conf_gain2))
    numpy_chunks = range(0, F, cf) if fast is None else range(0)  # the numpy backend's loop
    for c0 in numpy_chunks:
        c1 = min(F, c0 + cf)
        blocks = []
        for b0 in range(c0, c1, bf):
            b1 = min(c1, b0 + bf)
            ta = time.perf_counter()
            x, y, valid, c2, nf, coef = _block_points(kp[b0:b1], conf[b0:b1], cams, method == "lt")
            nfail_total += nf
            usable = valid.sum(0) >= min_views
            uw = usable[None].astype(float)
            if conf_gain2 != 1.0:
                c2 *= conf_gain2
            X, w2, fw, m_at = _at(x, y, c2, uw, cams, norm_eff, robust, scale, kernel, it_at, coef)
            X[:, ~usable] = np.nan
            t_at += time.perf_counter() - ta
            blocks.append((b0, b1, x, y, valid, c2, uw, usable, X, w2, fw, coef, m_at))
        if model is None:
            for b0, b1, x, y, valid, c2, uw, usable, X, w2, fw, coef, m_at in blocks:
                _finish_block(poses, reproj, b0, b1, X, x, y, valid, cams, R_up, J, esum)
        else:
            th = time.perf_counter()
            cs, sn = yaw(np.concatenate([_dlt.planes_to_joints(blk[8], blk[1] - blk[0]) for blk in blocks]))
            for b0, b1, x, y, valid, c2, uw, usable, X, w2, fw, coef, m_at in blocks:
                sl = slice(b0 - c0, b1 - c0)
                rows = calib["row"][b0:b1]
                Y, used = _ht_block(X, x, y, coef, m_at, c2, uw, w2, fw, cams, model, cs[sl], sn[sl],
                                    calib["mu0"][rows], calib["qcm"][rows], robust, scale, kernel, it_ht, tol, stats, J)
                _finish_block(poses, reproj, b0, b1, Y, x, y, valid, cams, R_up, J, esum)
                fb = b1 - b0
                filled[b0:b1] = (~usable.reshape(J, fb).T) & used[:, None]
            t_ht += time.perf_counter() - th
        if progress is not None:
            progress(c1, F)
    if fast is not None:
        for c0 in range(0, F, cf):
            c1 = min(F, c0 + cf)
            fast.chunk(kp[c0:c1], conf[c0:c1], poses[c0:c1], reproj[c0:c1], filled[c0:c1], esum, stats, c0)
            if progress is not None:
                progress(c1, F)
        nfail_total, t_at, t_ht = fast.nfail, fast.t_at, fast.t_ht

    seconds = time.perf_counter() - t_start
    nan_joint = np.isnan(poses[..., 0])  # a joint's coordinates are NaN together
    nan_frames = int(nan_joint.all(axis=1).sum())
    with np.errstate(all="ignore"):
        per_cam = esum[0] / esum[1]
    summary = {
        "method": method,
        "frames": F,
        "views": V,
        "nan_frames": nan_frames,
        "filled_joints": int(filled.sum()),
        "filled_per_joint": {sk.joint_names[j]: int(filled[:, j].sum()) for j in range(J)},
        "nan_joints": int(nan_joint.sum()),
        "mean_reproj_px": float(esum[0].sum() / esum[1].sum()) if esum[1].sum() > 0 else float("nan"),
        "mean_reproj_px_per_camera": {preds.rig.cameras[v].name: float(per_cam[v]) for v in range(V)},
        "seconds": seconds,
        "fps": F / seconds if seconds > 0 else float("inf"),
        "seconds_at": t_at,
        "seconds_ht": t_ht,
        "undistort_fallbacks": nfail_total,
        "backend": backend,
        "threads": n_threads,
    }
    if robust:
        summary["robust_scale"] = {"value": scale, "source": params["robust_scale_source"],
                                   "px_at_f1150": scale * 1150.0, **(scale_info or {})}
    if model is not None:
        summary.update({"up": params["up"], "up_source": params["up_source"], "borrowed_yaw_frames": yaw.borrowed, "cg_max_iterations": stats.iterations,
                        "dense_fallback_frames": stats.dense_frames, "max_rel_residual": stats.max_rel_residual,
                        "self_calibration": calib["summary"]})
    return TriangulationResult(poses, filled, n_views, reproj, summary, params)


def _base_mean_pose(prior, skeleton) -> np.ndarray:
    """The base prior's mean pose ``(J, 3)`` (canonical, root-relative, mm): hop 0's mean,
    else the joints rebuilt from hop 1's mean bones (``G_1`` sums them along the tree)."""
    J = skeleton.n_joints
    if 0 in prior.pca:
        return prior.hop(0, 0).mean.reshape(J, 3).copy()
    if 1 in prior.pca:
        return skeleton.G(1) @ prior.hop(1, 0).mean.reshape(-1, 3)
    return np.zeros((J, 3))


def _sequence_ids(preds, F):
    """``(F,)`` int sequence of every frame and the labels: one sequence = one (subject,
    action) of the predictions (:func:`.temporal.sequence_labels`), in any frame order."""
    from ..sequences import sequence_ids

    return sequence_ids(preds.subject, preds.action, F)


def _first_pass(kp, conf, rig, seq_id, min_views, normalization, robust, scale_auto, scale, kernel, iters, lt):
    """Robust AT on a sample of every sequence's frames (:func:`.calibrate.sample_frames`),
    world of the rig (mm).  Returns ``{"sub": (N,) frames, "X": (N, J, 3), "usable": (N, J),
    "scale", "scale_info"}``; with ``scale_auto`` the scale is measured on a plain AT fit
    of the same frames first (:func:`.calibrate.residual_scale`)."""
    from . import calibrate as _cal

    sub = _cal.sample_frames(seq_id)
    N = len(sub)
    cams0 = _Cams(rig, np.eye(3))
    x, y, valid, c2, _, coef = _block_points(kp[sub], conf[sub], cams0, lt)
    nv = valid.sum(0)
    usable = nv >= min_views
    uw = usable[None].astype(float)
    info = None
    if robust and scale_auto:
        X0, w2, _, _ = _at(x, y, c2, uw, cams0, normalization, False, 1.0, kernel, 0, coef)
        X0[:, ~usable] = np.nan
        rx, ry, _ = _dlt.residual_planes(X0, x, y, cams0.R, cams0.t)
        scale, info = _cal.residual_scale(rx, ry, nv, valid & usable[None])
    X, _, _, _ = _at(x, y, c2, uw, cams0, normalization, robust, scale, kernel, iters if robust else 0, coef)
    X[:, ~usable] = np.nan
    J = kp.shape[2]
    c2_median = float(np.median(c2[valid])) if valid.any() else float("nan")
    return {"sub": sub, "X": _dlt.planes_to_joints(X, N), "usable": usable.reshape(J, N).T, "scale": scale,
            "scale_info": info, "c2_median": c2_median}


def _adapted_prior(model, mu0, first, R_up, seq_id, seq_labels, min_views, adapt, min_frames):
    """The prior's right-hand side per sequence: ``{"qcm": (S, 3J) coordinate-major, "mu0":
    (S, J, 3), "row": (F,) each frame's sequence, "adapted": (S,), "summary"}`` (also under the
    names the compiled backend uses, ``qcm_table`` / ``mu0_table``)."""
    from . import calibrate as _cal

    sk = model.skeleton
    J = sk.n_joints
    S = len(seq_labels)
    perm = model._cm()["perm"]
    counts = np.bincount(seq_id, minlength=S)
    if adapt:
        X = first["X"] @ R_up.T  # up-aligned world, as HT sees it
        Z, own = _cal.canonical_poses(X, sk, _ht.yaw_rotations)
        ok = first["usable"] & np.isfinite(Z).all(-1) & own[:, None] & first["usable"][:, [sk.root]]
        means, adapted, from_data = _cal.person_means(Z, ok, seq_id[first["sub"]], S, counts, mu0, min_frames)
    else:
        means, adapted, from_data = np.broadcast_to(mu0, (S, J, 3)).copy(), np.zeros(S, bool), np.zeros((S, J), bool)
    q = np.where(adapted[:, None], means.reshape(S, -1) @ model.P.T, model.q[None, :])  # q_for(Z̄) = P vec(Z̄)
    qcm = np.ascontiguousarray(q[:, perm])
    summary = {"enabled": bool(adapt), "min_frames": int(min_frames), "sequences": S,
               "sequences_adapted": int(adapted.sum()), "frames_sampled": int(len(first["sub"])) if adapt else 0}
    if adapt:
        summary["per_sequence"] = [_shape_summary(lbl, int(counts[i]), bool(adapted[i]), means[i], mu0, from_data[i], sk)
                                   for i, lbl in enumerate(seq_labels[:SELF_CALIBRATION_LISTED])]
        summary["prior_mean"] = _shape_summary("prior", 0, False, mu0, mu0, np.zeros(J, bool), sk)
    return {"qcm": qcm, "mu0": means, "qcm_table": qcm, "mu0_table": means, "row": seq_id, "adapted": adapted,
            "summary": summary}


#: sequences listed one by one in ``summary["self_calibration"]["per_sequence"]``
SELF_CALIBRATION_LISTED = 200


def _shape_summary(label, frames, adapted, mean, base, from_data, sk) -> dict:
    """A few proportions of a mean pose ``(J, 3)`` mm for the summary (and the joints kept
    from the base prior)."""
    lh, rh = mean[sk.fid("left_hip")], mean[sk.fid("right_hip")]
    ls, rs = mean[sk.fid("left_shoulder")], mean[sk.fid("right_shoulder")]
    out = {"sequence": label, "frames": frames, "adapted": adapted,
           "hip_width_mm": round(float(np.linalg.norm(rh - lh)), 1),
           "shoulder_width_mm": round(float(np.linalg.norm(rs - ls)), 1),
           "pelvis_to_shoulders_mm": round(float(np.linalg.norm(0.5 * (ls + rs) - mean[sk.root])), 1)}
    if adapted:
        out["shift_from_prior_mm"] = round(float(np.linalg.norm(mean - base, axis=-1).mean()), 1)
        out["joints_from_prior"] = [sk.joint_names[j] for j in np.nonzero(~from_data)[0]]
        out["mean_pose_mm"] = np.round(mean, 1).tolist()
    return out


class _YawCarry:
    """Each chunk's yaw (:func:`.holistic.yaw_rotations`), carried across chunks: a chunk
    with no frame that has hips or shoulders takes the last yaw of the chunk before it.
    ``borrowed`` counts the frames that took another frame's yaw."""

    def __init__(self, skeleton):
        self.skeleton = skeleton
        self.borrowed = 0
        self.last = None

    def __call__(self, X):
        """``cos, sin (F,)`` of the chunk's poses ``X (F, J, 3)`` (up-aligned world)."""
        cs, sn, own = _ht.yaw_rotations(X, self.skeleton)
        if not own.all():
            self.borrowed += int((~own).sum())
            if not own.any() and self.last is not None:
                cs[:], sn[:] = self.last
        if own.any():
            i = np.nonzero(own)[0][-1]
            self.last = (cs[i], sn[i])
        return cs, sn


def _ht_block(X, x, y, coef, m_at, c2, uw, w2, fw, cams, model, cs, sn, mu0, qcm, robust, scale, kernel, it_ht, tol, stats, J):
    """HT for one block; returns ``Y (3, N)`` (up-aligned world) and ``used (Fb,)`` frames solved.

    ``mu0 (Fb, J, 3)`` each frame's mean pose and ``qcm (Fb, 3J)`` its prior right-hand side
    (coordinate-major): the sequence's self-calibrated prior (:func:`_adapted_prior`)."""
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
        fixed = None if k == it_ht else IRLS_CG_STEPS
        Y3 = _ht.ht_block(m, cs, sn, model, Zroot, x0, tol=tol, stats=stats, fixed_iterations=fixed, q=q3)
        x0 = Y3
        Y = Y3.reshape(3, N)
    Y = Y.copy()
    Y.reshape(3, J, Fb)[:, :, ~used] = np.nan
    return Y, used


def _finish_block(poses, reproj, b0, b1, X, x, y, valid, cams, R_up, J, esum):
    """Write a block's poses (world frame) and reprojection errors (px); accumulate per-camera sums."""
    fb = b1 - b0
    rx, ry, _ = _dlt.residual_planes(X, x, y, cams.R, cams.t)
    K = cams.K
    du = K[:, 0, 0, None] * rx
    if np.any(K[:, 0, 1] != 0):
        du += K[:, 0, 1, None] * ry
    dv = K[:, 1, 1, None] * ry
    du *= du
    dv *= dv
    du += dv
    e = np.sqrt(du, out=du)
    np.copyto(e, np.nan, where=~valid)
    ok = np.isfinite(e)
    esum[1] += ok.sum(1)
    np.copyto(dv, e)
    np.copyto(dv, 0.0, where=~ok)
    esum[0] += dv.sum(1)
    V = e.shape[0]
    reproj[b0:b1] = e.reshape(V, J, fb).transpose(2, 0, 1)
    if np.array_equal(R_up, np.eye(3)):
        poses[b0:b1] = X.reshape(3, J, fb).transpose(2, 1, 0)
    else:
        poses[b0:b1] = _dlt.planes_to_joints(X, fb) @ R_up


# ---------------------------------------------------------------------- compiled backend
class _Compiled:
    """The numba backend of :func:`triangulate`: the kernels of :mod:`.kernels` on chunks of frames.

    Same steps as the numpy path above (undistortion with the camera's own method for the
    points that do not converge, AT, the chunk's yaw with borrowing across chunks, HT,
    reprojection errors), on the natural ``(F, V, J)`` layout."""

    def __init__(self, cams, method, normalization, min_views, robust, scale, kernel, it_at, it_ht, tol, model, calib, R_up,
                 yaw, pool=None, n_threads=1, conf_gain=1.0):
        from . import kernels as _k

        self.k = _k
        self.pool = pool
        self.n_threads = int(n_threads)
        self.cams = cams
        self.method = method
        self.angle = normalization == "angle"
        self.min_views = int(min_views)
        self.n_irls = int(it_at) if robust else 0
        self.n_solves = 1 + (int(it_ht) if robust else 0)
        self.scale = float(scale)
        if robust:  # the numpy path's checks and messages for the scale and the kernel
            irls_weights(np.zeros(1), np.zeros(1), scale, kernel)
        self.kernel = {"cauchy": 0, "huber": 1}.get(kernel, 0)
        self.tol = float(tol)
        self.model = model
        self.R = np.ascontiguousarray(cams.R, dtype=float)
        self.t = np.ascontiguousarray(cams.t, dtype=float)
        self.basis = np.ascontiguousarray(cams.basis, dtype=float)
        self.K = np.ascontiguousarray(cams.K, dtype=float)
        V = cams.V
        self.dist = np.zeros((V, 5)) if cams.dist is None else np.ascontiguousarray(cams.dist, dtype=float)
        self.has_dist = np.any(self.dist != 0, axis=1)
        self.R_up = np.ascontiguousarray(R_up, dtype=float)
        self.rotate = not np.array_equal(R_up, np.eye(3))
        if model is not None:
            cm = model._cm()
            J = model.skeleton.n_joints
            self.P = np.ascontiguousarray(cm["P"])
            self.Pblk = np.ascontiguousarray(_ht._pblocks(cm["P"], J))
            self.qtab = np.ascontiguousarray(calib["qcm_table"], dtype=float)  # (S, 3J)
            self.Proot = np.ascontiguousarray(cm["Proot"].reshape(3 * J, 3))
            self.mu0tab = np.ascontiguousarray(calib["mu0_table"], dtype=float)  # (S, J, 3)
            self.row = np.ascontiguousarray(calib["row"], dtype=np.int64)  # (F,)
        self.yaw = yaw
        self.conf_gain = float(conf_gain)  # confidences are multiplied by this (HT's data-term scale)
        self.nfail = 0
        self.t_at = 0.0
        self.t_ht = 0.0

    def _scratch(self, Fc, V, J):
        """The per-chunk work arrays, allocated once for the largest chunk and reused (a fresh
        allocation of this size is fresh memory every chunk: ~60 MB of page faults per 20k
        frames); views of the first ``Fc`` frames (contiguous)."""
        if getattr(self, "_buf", None) is None or self._buf[0].shape[0] < Fc:
            f = lambda *shape: np.empty(shape)  # noqa: E731
            b = lambda *shape: np.empty(shape, np.bool_)  # noqa: E731
            self._buf = (f(Fc, V, J), f(Fc, V, J), b(Fc, V, J), f(Fc, J, 3), f(Fc, V, J), f(Fc, V, J), b(Fc, V, J),
                         b(Fc, J), f(Fc, J, 3), b(Fc), np.empty(Fc, np.int64), b(Fc), f(Fc, 2, V))
        return tuple(a[:Fc] for a in self._buf)

    def _par(self, F, fn):
        """Run ``fn(f0, f1)`` on contiguous slices of ``F`` frames (2 per thread, for balance),
        cut at multiples of :data:`.kernels.HT_GROUP` so that HT groups the same frames
        together whatever the number of threads."""
        n = 1 if self.pool is None else min(2 * self.n_threads, max(1, F // MIN_FRAMES_PER_SLICE))
        if n <= 1:
            fn(0, F)
            return
        G = self.k.HT_GROUP
        b = np.unique(np.concatenate([[0], np.minimum(F, np.round(np.linspace(0, F, n + 1) / G).astype(int) * G), [F]]))
        if len(b) <= 2:
            fn(0, F)
            return
        for fut in [self.pool.submit(fn, int(b0), int(b1)) for b0, b1 in zip(b[:-1], b[1:]) if b1 > b0]:
            fut.result()

    def chunk(self, kp, conf, poses, reproj, filled, esum, stats, c0=0):
        """Triangulate frames ``kp (Fc, V, J, 2)``, ``conf (Fc, V, J)`` (frames ``c0:c0+Fc``
        of the call) into the output slices."""
        k = self.k
        ta = time.perf_counter()
        kp = np.ascontiguousarray(kp, dtype=float)
        conf = np.ascontiguousarray(conf, dtype=float)
        if self.conf_gain != 1.0:
            conf = conf * self.conf_gain
        Fc, V, J, _ = kp.shape
        x, y, failed, X, w2, base, valid, usable, Y, used, iters, dense, es = self._scratch(Fc, V, J)
        tol_u = k.UNDISTORT_RESIDUAL
        self._par(Fc, lambda a, b: k.undistort(kp[a:b], self.K, self.dist, self.has_dist, tol_u, x[a:b], y[a:b], failed[a:b]))
        if failed.any():
            self.nfail += _fix_failed_fvj(x, y, failed, kp, self.cams.cameras)
        use_conf = self.method != "lt"
        self._par(Fc, lambda a, b: k.algebraic(
            x[a:b], y[a:b], conf[a:b], use_conf, self.min_views, self.R, self.t, self.basis, self.angle, self.n_irls,
            self.scale, self.kernel, _dlt.SINGULAR_RTOL, X[a:b], w2[a:b], base[a:b], valid[a:b], usable[a:b]))
        self.t_at += time.perf_counter() - ta
        if self.model is not None:
            th = time.perf_counter()
            cs, sn = self.yaw(X)
            cs = np.ascontiguousarray(cs, dtype=float)
            sn = np.ascontiguousarray(sn, dtype=float)
            steps = int(IRLS_CG_STEPS or 0)
            at_root = self.model.rooting == "at"
            root = self.model.skeleton.root
            row = self.row[c0:c0 + Fc]
            self._par(Fc, lambda a, b: k.holistic(
                x[a:b], y[a:b], w2[a:b], base[a:b], X[a:b], cs[a:b], sn[a:b], self.P, self.Pblk, self.qtab, self.Proot,
                at_root, root, self.mu0tab, row[a:b], self.R, self.t, self.basis, self.n_solves, steps, self.tol, 40, self.scale,
                self.kernel, Y[a:b], used[a:b], iters[a:b], dense[a:b]))
            stats.iterations = max(stats.iterations, int(iters.max(initial=0)))
            stats.dense_frames += int(dense.sum())
            filled[:] = ~usable & used[:, None]
            X = Y
            self.t_ht += time.perf_counter() - th
        self._par(Fc, lambda a, b: k.finish(X[a:b], x[a:b], y[a:b], valid[a:b], self.R, self.t, self.K, self.R_up, self.rotate,
                                            poses[a:b], reproj[a:b], es[a:b]))
        esum += es.sum(0)


#: the compiled backend gives each thread slices of at least this many frames
MIN_FRAMES_PER_SLICE = 256


def _fix_failed_fvj(x, y, failed, kp, cameras) -> int:
    """Redo the points flagged by :func:`.kernels.undistort` (``(F, V, J)`` layout) with the camera's own method."""
    n = int(failed.sum())
    for c in np.nonzero(failed.any(axis=(0, 2)))[0]:
        sel = failed[:, c, :]
        x[:, c, :][sel], y[:, c, :][sel] = _dlt.camera_normalized(cameras[c], kp[:, c, :, :][sel])
    return n
