"""The triangulation pipeline: validate -> first pass -> chunks -> backend -> summary.

:func:`triangulate` is the library entry point (``ppp triangulate`` and the workflows are thin
wrappers around it).  For one call it

1. resolves a :class:`~.config.TriangulationConfig` (defaults, the method's registry entry,
   options) and validates the predictions (shapes, cameras, at least one point);
2. HT: builds the prior's fixed model (:func:`.holistic.build_model`);
3. runs a **first pass** (robust AT, numpy, on at most 512 evenly spaced frames per sequence:
   :mod:`.calibrate`) for what is measured on the data: the robust scale, the world up when
   the cameras do not give it, each sequence's own mean shape (the self-calibrated prior) and
   the detector's confidence scale;
4. runs the backend (:mod:`.backends.numpy`, the reference, or :mod:`.backends.numba`, its
   compiled twin) chunk by chunk into the output arrays;
5. returns the poses, the per-point diagnostics and a summary of what was done.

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
and HT uses exactly AT's rows as its data term, so λ = 0 reproduces AT (with the
confidences scaled by ``confidence_gain`` so that their median c² is the reference the λ
were tuned on).  The data term is in mm² like the prior, λ is dimensionless, and the result
is unchanged when the images and intrinsics are rescaled (the rows do not depend on ``K``)
or the world is given in metres (the library converts to mm; every term scales alike).  The
IRLS weights use the angular residual, so the robust scale is unit-free too.
``normalization="metric"`` skips the depth step.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import DataError, InputError
from ..stream import release_freed_memory
from ..types import WORLD_BOUND_MM, Predictions, beyond_world_bound, nan_min_max
from ..up import rig_up
from . import calibrate as _cal
from . import dlt as _dlt
from . import holistic as _ht
from .backends.common import Cams, Outputs, Plan, YawCarry, one_blas_thread
from .backends.numba import NumbaBackend, kernel_pool, thread_scratch
from .backends.numpy import NumpyBackend, algebraic, block_points
from .config import TriangulationConfig, check_lambdas
from .methods import REGISTRY

#: sequences listed one by one in ``summary["self_calibration"]["per_sequence"]``
SELF_CALIBRATION_LISTED = 200
#: a detection farther outside its image than this many image sizes is treated as missing
#: (counted in ``summary["far_outside_image_points"]``); with an unknown image size, beyond
#: :data:`FAR_PIXELS_UNKNOWN_SIZE` px from the origin
FAR_OUTSIDE_IMAGE_SIZES = 10.0
FAR_PIXELS_UNKNOWN_SIZE = 1e6
#: the temporal stage's settings recorded in ``params["temporal"]``, and its statistics added over tasks
TEMPORAL_PARAMS = ("cutoff_hz", "order", "bone_weight", "prior_weight", "rounds", "window", "overlap", "tol", "lag")
TEMPORAL_COUNTS = ("sequences", "windows", "cg_steps_max", "cg_steps_total", "cg_unconverged", "bridged_frames")
#: frames per block of :func:`reprojection_errors` (its sums are added a block at a time)
REPROJECTION_ERRORS_BLOCK = 8192
#: median reprojection error (px, rescaled to a focal length of 1150 px) above which the summary
#: warns that the rig does not seem to match the detections
RIG_MISMATCH_PX_AT_F1150 = 50.0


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
    #: a streamed run (:func:`prepare_stream`; the arrays above are then None, they are in the
    #: file written): ``{"engine", "chunk_frames", "tasks", "gt_mpjpe_mm"}``
    stream: dict = field(default_factory=dict)


def triangulate(
    preds: Predictions,
    method: str | None = None,
    prior=None,
    *,
    config: TriangulationConfig | None = None,
    progress=None,
    **options,
) -> TriangulationResult:
    """Triangulate 2D predictions into 3D poses (BLAS limited to one thread during the call).

    Args:
        preds: :class:`~ppp_toolkit.types.Predictions` with ``keypoints2d (F, V, J, 2)`` px
            (NaN = missing), ``confidence (F, V, J)`` in [0, 1], the rig (any units),
            optional ``subject`` / ``action`` labels (one sequence = one pair).
        method: a registered method (:func:`.methods.method_names`: ``"lt"``, ``"at"``,
            ``"ht"``); None = the config's (default ``"ht"``).
        prior: HT: a :class:`~ppp_toolkit.priors.bundle.PriorBundle`, a path, or None (the
            prior shipped with the package); ignored by LT/AT.
        config: a :class:`~.config.TriangulationConfig` (None = the defaults).
        progress: callable ``progress(frames_done, frames_total)`` called after each chunk.
        **options: any field of :class:`~.config.TriangulationConfig` to override (e.g.
            ``robust=False``, ``lambdas=[0.3, 0, 0.03]``, ``backend="numpy"``,
            ``adapt=False``); None values keep the default.

    Returns:
        :class:`TriangulationResult`; ``summary`` has ``frames``, ``nan_frames`` (no
        usable view), ``filled_joints``, ``filled_per_joint``, ``mean_reproj_px_per_camera``,
        ``seconds``, ``fps``, ``undistort_fallbacks``, ``robust_scale``, HT's
        ``self_calibration``, ``borrowed_yaw_frames`` and solver stats; ``params`` every
        parameter used (the config, the prior's identity, what the first pass measured).

    Raises:
        InputError: bad shapes, fewer than 2 cameras, an unknown option or method, a prior for
            another skeleton, λ/hops mismatch, NaN or singular cameras.
        DataError: no finite 2D point at all.
    """
    cfg = TriangulationConfig.from_options(config, method=method, **options)
    with one_blas_thread(), kernel_pool(cfg.backend, cfg.threads) as (pool, n_threads):
        return run(preds, cfg, prior, progress, pool, n_threads)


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
            raise InputError(
                f"hops: the prior {prior.path or '<memory>'} has no PCA for hop {h}; available hops: {prior.hops}"
            )
    if lambdas is None:
        missing = [h for h in hops if h not in prior.lambdas]
        if missing:
            raise InputError(f"lambdas: the prior stores no default λ for hop(s) {missing}; pass --lambdas")
        lambdas = [prior.lambdas[h] for h in hops]
    lambdas = [float(x) for x in lambdas]
    if len(lambdas) != len(hops):
        raise InputError(f"lambdas: {len(lambdas)} value(s) for {len(hops)} hop(s) {hops}; give one λ per hop")
    check_lambdas(lambdas, hops)
    if dims is None:
        dims = [prior.dims.get(h, prior.pca[h].dim) for h in hops]
    dims = [int(d) for d in dims]
    if len(dims) != len(hops):
        raise InputError(f"dims: {len(dims)} value(s) for {len(hops)} hop(s) {hops}; give one D per hop")
    for h, d in zip(hops, dims):
        stored = prior.pca[h].components.shape[0]
        if d < 1 or d > stored:
            raise InputError(f"dims: hop {h}: D = {d} outside [1, {stored}] (D >= 1; components stored in the prior)")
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
        raise InputError(
            f"keypoints2d has J = {J} joints but skeleton '{preds.skeleton.name}' has {preds.skeleton.n_joints}"
        )
    conf = np.asarray(preds.confidence) if preds.confidence is not None else np.ones((F, V, J))
    if conf.shape != (F, V, J):
        raise InputError(f"confidence: expected shape {(F, V, J)}, got {conf.shape}")
    return kp, conf


@dataclass
class _Resolved:
    """What :func:`_resolve_plan` settles before the chunks: the backends' ``plan``, the
    output's ``params``, the HT ``model`` (None for LT/AT), the self-calibration ``calib``
    (``{}`` without a model) and the robust scale's ``scale_info`` (None unless from the data)."""

    plan: Plan
    params: dict
    model: object
    calib: dict
    scale_info: dict | None


def _resolve_plan(cfg: TriangulationConfig, rig, sk, V: int, prior, first_pass, adapted) -> _Resolved:
    """:func:`run`'s and :func:`prepare_stream`'s steps before the chunk loop, on ``V`` views:
    the prior model, the first pass (``first_pass(min_views, normalization, robust, scale_auto,
    scale, kernel, iters, lt)``: the robust scale, the world up, the person's shape), the up,
    the self-calibrated prior (``adapted(model, mu0, first, R_up)``), the confidence gain."""
    spec = cfg.spec
    min_views = cfg.min_views
    if min_views > V:
        raise InputError(f"min_views: {min_views} exceeds the number of views V = {V}")
    robust = cfg.robust_on
    scale_auto = isinstance(cfg.robust_scale, str)
    scale = float("nan") if scale_auto else float(cfg.robust_scale)
    kernel = cfg.robust_kernel
    it_at, it_ht = cfg.irls
    norm_eff = cfg.row_normalization
    params = {
        "method": spec.name,
        "min_views": min_views,
        "robust": robust,
        "robust_kernel": kernel if robust else None,
        "robust_scale": None,
        "robust_iters": [it_at, it_ht] if robust else None,
        "normalization": norm_eff,
    }

    # ---- prior / model
    model = mu0 = None
    if spec.needs_prior:
        from ..priors.bundle import PriorBundle, load_prior

        if not isinstance(prior, PriorBundle):
            prior = load_prior(prior)
        hops_, lams_, dims_ = _resolve_prior_params(prior, sk, cfg.hops, cfg.lambdas, cfg.dims)
        pcas = {h: prior.hop(h, D) for h, D in zip(hops_, dims_)}
        model = _ht.build_model(sk, pcas, dict(zip(hops_, lams_)), cfg.rooting, beta=cfg.ppca_beta)
        mu0 = _base_mean_pose(prior, sk)
        params.update(
            {
                "hops": hops_,
                "lambdas": lams_,
                "dims": dims_,
                "rooting": cfg.rooting,
                "ppca_beta": cfg.ppca_beta,
                "prior": prior.identity(),
            }
        )

    # ---- first pass (robust AT on a sample of every sequence's frames): the robust scale
    # from the data, the world up when the cameras do not give it, the person's shape
    first: dict = {}  # filled when a first pass runs (robust auto scale, or HT)
    scale_info = None
    if (robust and scale_auto) or model is not None:
        first = first_pass(
            min_views, norm_eff, robust, scale_auto, scale, kernel, REGISTRY["at"].irls[0], not spec.uses_confidence
        )
        if robust and scale_auto:
            scale, scale_info = first["scale"], first["scale_info"]
    if robust:
        params["robust_scale"] = scale
        params["robust_scale_source"] = "data" if scale_auto else "given"
    # ---- up (HT only): given, else the rig's (cameras agree on an axis), else from AT poses
    R_up = np.eye(3)
    if model is not None:
        if cfg.up is None:
            up_v = rig_up(rig)
            up_source = "rig"
            if up_v is None:
                from ..up import estimate_up

                up_v = estimate_up(first["X"], sk)
                up_source = "poses"
        else:
            up_v = np.asarray(cfg.up, float)
            up_source = "given"
        R_up = _ht.up_alignment(up_v)
        params["up"] = [float(a) for a in up_v]
        params["up_source"] = up_source
    # ---- the prior's right-hand side per sequence (self-calibrated means)
    calib: dict = {}
    if model is not None:
        calib = adapted(model, mu0, first, R_up)
        params["adapt"] = {
            "enabled": cfg.adapt,
            "min_frames": cfg.adapt_min_frames,
            "sequences_adapted": int(calib["adapted"].sum()),
        }
    # ---- HT: the data term's confidence scale (λ independent of the detector's score scale)
    conf_gain2 = 1.0
    if model is not None:
        med = first["c2_median"]
        if cfg.confidence_reference > 0 and spec.uses_confidence and np.isfinite(med) and med > 0:
            conf_gain2 = cfg.confidence_reference / med
        params["confidence_gain"] = conf_gain2

    plan = Plan(
        Cams(rig, R_up),
        spec,
        min_views,
        norm_eff,
        robust,
        scale,
        kernel,
        it_at,
        it_ht,
        cfg.irls_cg_steps,
        cfg.cg_tol,
        cfg.cg_max_iter,
        model,
        calib or None,
        R_up,
        conf_gain2,
        cfg.block_frames,
    )
    return _Resolved(plan, params, model, calib, scale_info)


def run(preds: Predictions, cfg: TriangulationConfig, prior=None, progress=None, pool=None, n_threads: int = 1):
    """:func:`triangulate` with a resolved config and an open kernel pool."""
    t_start = time.perf_counter()
    spec = cfg.spec
    kp, conf = _check_preds(preds)
    F, V, J, _ = kp.shape
    kp, conf, n_far = _drop_far_outside(kp, conf, preds.rig)
    sk = preds.skeleton
    from ..sequences import sequence_ids

    seq_id, seq_labels = sequence_ids(preds.subject, preds.action, F)
    # the first pass: robust AT on a sample of every sequence's frames
    first_pass = lambda *a: _first_pass(kp, conf, preds.rig, seq_id, *a)  # noqa: E731
    adapted = lambda model, mu0, first, R_up: _adapted_prior(  # noqa: E731
        model, mu0, first, R_up, seq_id, seq_labels, cfg.adapt, cfg.adapt_min_frames
    )
    rs = _resolve_plan(cfg, preds.rig, sk, V, prior, first_pass, adapted)
    plan, params, model, calib, scale_info = rs.plan, rs.params, rs.model, rs.calib, rs.scale_info
    min_views, robust, scale, kernel = plan.min_views, plan.robust, plan.scale, plan.kernel
    cf = cfg.chunk_frames
    n_views = _view_counts(kp, conf, spec.uses_confidence, cf)
    out = Outputs(np.empty((F, J, 3)), np.empty((F, V, J)), np.zeros((F, J), bool), np.zeros((2, V)))
    yaw = YawCarry(sk)
    backend = NumbaBackend(plan, yaw, pool, n_threads) if cfg.backend == "numba" else NumpyBackend(plan, yaw)
    for c0 in range(0, F, cf):
        c1 = min(F, c0 + cf)
        backend.chunk(kp[c0:c1], conf[c0:c1], out, c0)
        if progress is not None:
            progress(c1, F)

    temporal_info = None
    if "temporal" in spec.stages:
        temporal_info = _temporal_stage(
            preds, kp, conf, cfg, plan, out, seq_id, min_views, robust, scale, kernel, pool, backend
        )
        params["temporal"] = {k: v for k, v in temporal_info.items() if k in TEMPORAL_PARAMS}
    # a joint triangulated beyond the physical world bound (degenerate rays) is not a result:
    # NaN, counted (every file we write must be readable by read_poses)
    beyond = beyond_world_bound(out.poses)
    n_beyond = int(beyond.sum())
    if n_beyond:
        out.poses[beyond] = np.nan
        out.filled[beyond] = False
    seconds = time.perf_counter() - t_start
    summary = _summary(out, preds, spec.name, seconds, backend, cfg.backend, n_threads)
    summary["beyond_world_bound_joints"] = n_beyond
    warnings = []
    if n_beyond:
        warnings.append(
            f"{n_beyond} joint(s) triangulated beyond {WORLD_BOUND_MM:g} mm from the origin (degenerate rays): left NaN"
        )
    if n_far:
        summary["far_outside_image_points"] = n_far
        warnings.append(
            f"{n_far} detection(s) lie more than {FAR_OUTSIDE_IMAGE_SIZES:g} image sizes outside their image "
            f"(or beyond {FAR_PIXELS_UNKNOWN_SIZE:g} px with an unknown size): treated as missing"
        )
    clipped = int((preds.meta or {}).get("confidence_clipped", 0) or 0)
    if clipped:
        summary["confidence_clipped"] = clipped
    ortho = preds.rig.orthonormalized
    if ortho:
        summary["rig_orthonormalized"] = ortho
        params["rig_orthonormalized"] = ortho
    med = _median_reproj_at_f1150(out.reproj, preds.rig)
    summary["median_reproj_px_at_f1150"] = med
    if np.isfinite(med) and med > RIG_MISMATCH_PX_AT_F1150:
        warnings.append(
            f"median reprojection error {med:.0f} px (at f = 1150 px): the rig does not seem to match these "
            f"detections (expected a few px; check the calibration file and the camera order)"
        )
    summary["warnings"] = warnings
    stats = plan.stats
    if robust:
        summary["robust_scale"] = {
            "value": scale,
            "source": params["robust_scale_source"],
            "px_at_f1150": scale * 1150.0,
            **(scale_info or {}),
        }
    if model is not None:
        summary.update(
            {
                "up": params["up"],
                "up_source": params["up_source"],
                "borrowed_yaw_frames": yaw.borrowed,
                "cg_max_iterations": stats.iterations,
                "dense_fallback_frames": stats.dense_frames,
                "max_rel_residual": stats.max_rel_residual,
                "self_calibration": calib["summary"],
            }
        )
    if temporal_info is not None:
        summary["temporal"] = temporal_info
    return TriangulationResult(out.poses, out.filled, n_views, out.reproj, summary, params)


def _temporal_stage(
    preds, kp, conf, cfg, plan, out, seq_id, min_views, robust, scale, kernel, pool=None, backend=None
) -> dict:
    """The spatio-temporal solve (:mod:`.spatiotemporal`) over the per-frame HT poses in ``out``;
    updates ``out`` (poses, filled, reprojection errors and their per-camera sums)."""
    from . import spatiotemporal as _st

    t0 = time.perf_counter()
    opts = cfg.temporal()
    R_up = plan.R_up
    Yu = out.poses @ R_up.T  # the up-aligned world the prior and the backends use
    kernels = backend if cfg.backend == "numba" else None  # its compiled undistortion and reprojection
    setup = _st._Setup(plan, min_views, plan.spec.uses_confidence, plan.conf_gain2, cfg.backend, pool, kernels)
    Y, bridged, info = _st.refine(
        Yu,
        kp,
        conf,
        setup,
        float(preds.fps),
        seq_id,
        preds.frame_index,
        robust=robust,
        scale=scale,
        kernel=kernel,
        **opts,
    )
    out.filled |= bridged[:, None]
    where = np.isfinite(kp[..., 0] + kp[..., 1])
    if plan.spec.uses_confidence:
        where &= conf > 0
    if kernels is not None:
        kernels.reproject(Y, kp, where, out.poses, out.reproj, out.esum)
    else:
        out.poses[:] = Y @ R_up
        out.reproj[:], _ = reprojection_errors(out.poses, preds, where, keypoints2d=kp, esum_out=out.esum)
    return {**opts, **info, "seconds": time.perf_counter() - t0}


def _drop_far_outside(kp, conf, rig):
    """Detections far outside their image (:data:`FAR_OUTSIDE_IMAGE_SIZES` image sizes beyond an
    edge, or :data:`FAR_PIXELS_UNKNOWN_SIZE` px with an unknown size) become missing (NaN,
    confidence 0).  Returns ``(kp, conf, count)``; the inputs themselves when there are none.

    One vectorised pass over ``kp (F, V, J, 2)``: every coordinate against its camera's bounds
    ``lo < u < hi`` laid out as one ``(V, J, 2)`` row (so the comparison's inner loop runs over a
    whole frame); ``|u| > B`` is ``u < -B or u > B``, the same test."""
    V = kp.shape[1]
    lo = np.empty((V, 2))
    hi = np.empty((V, 2))
    m = FAR_OUTSIDE_IMAGE_SIZES
    for v, cam in enumerate(rig.cameras):
        W, H = cam.image_size
        if np.isfinite(W) and np.isfinite(H):
            lo[v] = (-m * W, -m * H)
            hi[v] = ((m + 1) * W, (m + 1) * H)
        else:
            lo[v] = -FAR_PIXELS_UNKNOWN_SIZE
            hi[v] = FAR_PIXELS_UNKNOWN_SIZE
    kp_lo, kp_hi = nan_min_max(kp)  # every coordinate within every camera's bounds: none is far (two reductions)
    if kp_lo >= lo.max() and kp_hi <= hi.min():
        return kp, conf, 0
    row = kp.shape[1:]
    with np.errstate(invalid="ignore"):
        bad = np.less(kp, np.ascontiguousarray(np.broadcast_to(lo[:, None, :], row)))
        bad |= np.greater(kp, np.ascontiguousarray(np.broadcast_to(hi[:, None, :], row)))
    if not bad.any():
        return kp, conf, 0
    far = bad[..., 0] | bad[..., 1]
    kp = kp.copy()
    kp[far] = np.nan
    conf = np.where(far, 0.0, conf)
    return kp, conf, int(np.count_nonzero(far))


def _gt_error_sum(poses: np.ndarray, gt: np.ndarray) -> tuple[float, float]:
    """The sum and count of the finite joint errors ``|poses - gt|`` mm over ``(n, J, 3)``: the
    values of ``np.linalg.norm(poses - gt, axis=-1)`` (its sum of squares ``(x² + y²) + z²``, bit
    for bit) without its slow reduction over the length-3 axis."""
    D = poses - gt
    D *= D
    d = D[..., 0] + D[..., 1]
    d += D[..., 2]
    np.sqrt(d, out=d)
    ok = np.isfinite(d)
    return float(d[ok].sum()), float(ok.sum())


def _median_reproj_at_f1150(reproj, rig, max_samples: int = 1_000_000) -> float:
    """Median of the finite reprojection errors ``(F, V, J)`` px, each rescaled to a focal length
    of 1150 px (at most ``max_samples`` evenly spaced frames' worth); NaN when there are none."""
    F = reproj.shape[0]
    if F == 0:
        return float("nan")
    return _median_of_sampled(reproj[:: _median_step(reproj.shape, max_samples)], rig)


def _median_step(shape, max_samples: int = 1_000_000) -> int:
    """The frame step of :func:`_median_reproj_at_f1150` for reprojection errors of ``shape (F, V, J)``."""
    F = int(shape[0])
    per_frame = max(1, int(np.prod(shape[1:])))
    return max(1, -(-F * per_frame // max_samples))


def _median_of_sampled(rows, rig) -> float:
    """:func:`_median_reproj_at_f1150` of the sampled frames' errors ``rows (N, V, J)``."""
    f = np.array([0.5 * (abs(c.K[0, 0]) + abs(c.K[1, 1])) for c in rig.cameras])
    e = rows * (1150.0 / f)[None, :, None]
    e = e[np.isfinite(e)]
    return float(np.median(e)) if e.size else float("nan")


def _view_counts(kp, conf, uses_confidence: bool, cf: int) -> np.ndarray:
    """Views with a point per (frame, joint) ``(F, J)``, a chunk at a time (no input-sized
    temporaries); LT counts every finite point, AT/HT drop points of confidence 0."""
    F, V, J, _ = kp.shape
    n_views = np.empty((F, J), np.int64)
    any_point = False
    for c0 in range(0, F, cf):
        c1 = min(F, c0 + cf)
        with np.errstate(all="ignore"):  # isfinite(u + v): one pass (.all(-1) over a length-2 axis is slow)
            finite = np.isfinite(kp[c0:c1, ..., 0] + kp[c0:c1, ..., 1])
        if uses_confidence:
            finite &= conf[c0:c1] > 0
        np.sum(finite, axis=1, out=n_views[c0:c1])
        any_point = any_point or bool(finite.any())
    if not any_point:
        raise DataError(
            "keypoints2d: no finite 2D point with positive confidence in any frame or view; nothing to triangulate"
        )
    return n_views


def _summary(out: Outputs, preds, method, seconds, backend, backend_name, n_threads) -> dict:
    poses, filled, esum = out.poses, out.filled, out.esum
    F, J = filled.shape
    V = esum.shape[1]
    sk = preds.skeleton
    nan_joint = np.isnan(poses[..., 0])  # a joint's coordinates are NaN together
    return {
        "method": method,
        "frames": F,
        "views": V,
        "nan_frames": int(nan_joint.all(axis=1).sum()),
        "filled_joints": int(filled.sum()),
        "filled_per_joint": {sk.joint_names[j]: int(filled[:, j].sum()) for j in range(J)},
        "nan_joints": int(nan_joint.sum()),
        **reprojection_fields(esum, preds.rig.names),
        "seconds": seconds,
        "fps": F / seconds if seconds > 0 else float("inf"),
        "seconds_at": backend.t_at,
        "seconds_ht": backend.t_ht,
        "undistort_fallbacks": backend.nfail,
        "backend": backend_name,
        "threads": n_threads,
    }


def _base_mean_pose(prior, skeleton) -> np.ndarray:
    """The base prior's mean pose ``(J, 3)`` (canonical, root-relative, mm): hop 0's mean,
    else the joints rebuilt from hop 1's mean bones (``G_1`` sums them along the tree)."""
    J = skeleton.n_joints
    if 0 in prior.pca:
        return prior.hop(0, 0).mean.reshape(J, 3).copy()
    if 1 in prior.pca:
        return skeleton.G(1) @ prior.hop(1, 0).mean.reshape(-1, 3)
    return np.zeros((J, 3))


def _first_pass(kp, conf, rig, seq_id, min_views, normalization, robust, scale_auto, scale, kernel, iters, lt):
    """Robust AT on a sample of every sequence's frames (:func:`.calibrate.sample_frames`),
    world of the rig (mm).  Returns ``{"sub": (N,) frames, "X": (N, J, 3), "usable": (N, J),
    "scale", "scale_info"}``; with ``scale_auto`` the scale is measured on a plain AT fit
    of the same frames first (:func:`.calibrate.residual_scale`)."""
    sub = _cal.sample_frames(seq_id)
    return _first_pass_sample(
        SampledFrames.of_arrays(kp, conf, sub), rig, min_views, normalization, robust, scale_auto, scale, kernel,
        iters, lt,
    )  # fmt: skip


class SampledFrames:
    """The first pass's sampled frames ``sub (N,)`` (sorted frame indices), given a block at
    a time: ``block(a, b) -> (kps (n, V, J, 2), confs (n, V, J))`` of samples ``a:b``.  Made
    :meth:`of_arrays` (the in-memory path: rows of the file's arrays) or :meth:`of_reader`
    (the streamed path: ``read(frames) -> (kps, confs)`` reads them from the file, and their
    far-outside points are dropped, as the chunks drop theirs).  So the first pass holds one
    block of sampled frames at a time, whatever the number of sequences (512 samples each)."""

    def __init__(self, sub, V: int, J: int, take) -> None:
        self.sub = np.asarray(sub, np.int64)
        self.V, self.J = int(V), int(J)
        self._take = take

    def __len__(self) -> int:
        return len(self.sub)

    @classmethod
    def of_arrays(cls, kp, conf, sub) -> SampledFrames:
        sub = np.asarray(sub, np.int64)
        return cls(sub, kp.shape[1], kp.shape[2], lambda a, b: (kp[sub[a:b]], conf[sub[a:b]]))

    @classmethod
    def of_reader(cls, read, sub, V: int, J: int, rig) -> SampledFrames:
        sub = np.asarray(sub, np.int64)

        def take(a, b):
            kps, confs = read(sub[a:b])
            kps, confs, _ = _drop_far_outside(kps, confs, rig)
            return kps, confs

        return cls(sub, V, J, take)

    def block(self, a: int, b: int):
        return self._take(a, b)

    def blocks(self) -> list:
        """``(a, b)`` of the blocks of :data:`FIRST_PASS_BLOCK` samples (one empty block when none)."""
        N = len(self.sub)
        return [(a, min(N, a + FIRST_PASS_BLOCK)) for a in range(0, N, FIRST_PASS_BLOCK)] or [(0, 0)]


#: sampled frames the first pass solves at a time (its planes and IRLS temporaries are ~20 kB a
#: frame at 4 views: 100 sequences' 51,200 sampled frames at once took ~1 GB)
FIRST_PASS_BLOCK = 8192


def _first_pass_sample(samples, rig, min_views, normalization, robust, scale_auto, scale, kernel, iters, lt):
    """:func:`_first_pass` on the sampled frames ``samples`` (:class:`SampledFrames`), solved
    :data:`FIRST_PASS_BLOCK` frames at a time, each block read when it is solved (twice with
    ``scale_auto``: once for the plain AT fit whose residuals give the robust scale, once for
    the robust solve), so that the first pass holds one block of frames whatever their
    number.  Every joint is solved on its own; the robust scale and the median squared
    confidence are medians over all the blocks' points (:mod:`ppp_toolkit.spill`: in memory up
    to its limit, in a temporary file beyond, exact either way)."""
    from ..spill import FrameValues, median

    sub = samples.sub
    J = samples.J
    cams0 = Cams(rig, np.eye(3))
    blocks = samples.blocks()

    def points(a, b):
        kps, confs = samples.block(a, b)
        x, y, valid, c2, _, coef = block_points(kps, confs, cams0, lt)
        usable = valid.sum(0) >= min_views
        return x, y, valid, c2, usable, usable[None].astype(float), coef

    info = None
    if robust and scale_auto:
        with FrameValues(1) as res:
            for a, b in blocks:
                x, y, valid, c2, usable, uw, coef = points(a, b)
                X0, _, _, _ = algebraic(x, y, c2, uw, cams0, normalization, False, 1.0, kernel, 0, coef)
                X0[:, ~usable] = np.nan
                rx, ry, _ = _dlt.residual_planes(X0, x, y, cams0.R, cams0.t)
                res.append(_cal.residual_values(rx, ry, valid.sum(0), valid & usable[None]))
            med = median(res.column()) if res.n else None
            scale, info = _cal.scale_from_median(med, res.n)
    Xs, us = [], []
    with FrameValues(1) as c2v:
        for a, b in blocks:
            x, y, valid, c2, usable, uw, coef = points(a, b)
            X, _, _, _ = algebraic(
                x, y, c2, uw, cams0, normalization, robust, scale, kernel, iters if robust else 0, coef
            )
            X[:, ~usable] = np.nan
            Xs.append(_dlt.planes_to_joints(X, b - a))
            us.append(usable.reshape(J, b - a).T)
            c2v.append(c2[valid])
        c2_median = median(c2v.column()) if c2v.n else float("nan")
    return {
        "sub": sub,
        "X": np.concatenate(Xs) if len(Xs) > 1 else Xs[0],
        "usable": np.concatenate(us) if len(us) > 1 else us[0],
        "scale": scale,
        "scale_info": info,
        "c2_median": c2_median,
    }


def _adapted_prior(model, mu0, first, R_up, seq_id, seq_labels, adapt, min_frames, counts=None, sub_ids=None):
    """The prior's right-hand side per sequence: ``{"qcm": (S, 3J) coordinate-major, "mu0":
    (S, J, 3), "row": (F,) each frame's sequence, "adapted": (S,), "summary"}``.  The streamed
    path gives ``seq_id = None``, the frame ``counts (S,)`` of every sequence and the sampled
    frames' sequences ``sub_ids (N,)`` instead (``row`` is then None: each chunk has its own)."""
    sk = model.skeleton
    J = sk.n_joints
    S = len(seq_labels)
    perm = model.coordinate_major()["perm"]
    if seq_id is not None:
        counts = np.bincount(seq_id, minlength=S)
        sub_ids = seq_id[first["sub"]]
    if adapt:
        X = first["X"] @ R_up.T  # up-aligned world, as HT sees it
        Z, own = _cal.canonical_poses(X, sk, _ht.yaw_rotations)
        ok = first["usable"] & np.isfinite(Z).all(-1) & own[:, None] & first["usable"][:, [sk.root]]
        means, adapted, from_data = _cal.person_means(Z, ok, sub_ids, S, counts, mu0, min_frames)
    else:
        means, adapted, from_data = np.broadcast_to(mu0, (S, J, 3)).copy(), np.zeros(S, bool), np.zeros((S, J), bool)
    q = np.where(adapted[:, None], model.q_for(means), model.q[None, :])
    qcm = np.ascontiguousarray(q[:, perm])
    summary = {
        "enabled": bool(adapt),
        "min_frames": int(min_frames),
        "sequences": S,
        "sequences_adapted": int(adapted.sum()),
        "frames_sampled": int(len(first["sub"])) if adapt else 0,
    }
    if adapt:
        summary["per_sequence"] = [
            _shape_summary(lbl, int(counts[i]), bool(adapted[i]), means[i], mu0, from_data[i], sk)
            for i, lbl in enumerate(seq_labels[:SELF_CALIBRATION_LISTED])
        ]
        summary["prior_mean"] = _shape_summary("prior", 0, False, mu0, mu0, np.zeros(J, bool), sk)
    return {
        "qcm": qcm,
        "mu0": means,
        "row": seq_id,
        "adapted": adapted,
        "summary": summary,
    }


def _shape_summary(label, frames, adapted, mean, base, from_data, sk) -> dict:
    """A few proportions of a mean pose ``(J, 3)`` mm for the summary (and the joints kept
    from the base prior)."""
    lh, rh = mean[sk.fid("left_hip")], mean[sk.fid("right_hip")]
    ls, rs = mean[sk.fid("left_shoulder")], mean[sk.fid("right_shoulder")]
    out = {
        "sequence": label,
        "frames": frames,
        "adapted": adapted,
        "hip_width_mm": round(float(np.linalg.norm(rh - lh)), 1),
        "shoulder_width_mm": round(float(np.linalg.norm(rs - ls)), 1),
        "pelvis_to_shoulders_mm": round(float(np.linalg.norm(0.5 * (ls + rs) - mean[sk.root])), 1),
    }
    if adapted:
        out["shift_from_prior_mm"] = round(float(np.linalg.norm(mean - base, axis=-1).mean()), 1)
        out["joints_from_prior"] = [sk.joint_names[j] for j in np.nonzero(~from_data)[0]]
        out["mean_pose_mm"] = np.round(mean, 1).tolist()
    return out


def reprojection_fields(esum: np.ndarray, camera_names) -> dict:
    """The summary's ``mean_reproj_px`` and ``mean_reproj_px_per_camera`` from the per-camera
    sums and counts ``esum (2, V)`` of the finite reprojection errors."""
    with np.errstate(all="ignore"):
        per_cam = esum[0] / esum[1]
    return {
        "mean_reproj_px": float(esum[0].sum() / esum[1].sum()) if esum[1].sum() > 0 else float("nan"),
        "mean_reproj_px_per_camera": {name: float(per_cam[v]) for v, name in enumerate(camera_names)},
    }


def reprojection_errors(
    poses, preds, where, chunk: int = REPROJECTION_ERRORS_BLOCK, keypoints2d=None, esum_out=None
) -> tuple[np.ndarray, dict]:
    """Reprojection errors of ``poses (F, J, 3)`` mm (the rig's world) against the detections of
    ``preds``, in ideal (undistorted) pixels as :func:`triangulate` reports them, at the points
    ``where (F, V, J)`` bool (NaN elsewhere and where a joint is NaN or behind a camera).

    Used to report the errors of poses changed after triangulation (e.g. smoothed), at the
    points the triangulation used (``where = isfinite(result.reproj_error)``).  Returns
    ``reproj (F, V, J)`` px and the summary fields ``mean_reproj_px`` and
    ``mean_reproj_px_per_camera``.  ``keypoints2d (F, V, J, 2)``: the detections to use
    instead of ``preds.keypoints2d`` (e.g. the pipeline's, with far-away points dropped);
    ``esum_out (2, V)``: receives the per-camera sums and counts the fields come from.
    """
    from .backends.common import Cams

    poses = np.asarray(poses, float)
    F, J = poses.shape[:2]
    cams = Cams(preds.rig, np.eye(3))
    V = cams.V
    reproj = np.full((F, V, J), np.nan, np.float64)
    esum = np.zeros((2, V)) if esum_out is None else esum_out
    esum[:] = 0.0
    for c0 in range(0, F, chunk):
        c1 = min(F, c0 + chunk)
        kp = np.asarray((preds.keypoints2d if keypoints2d is None else keypoints2d)[c0:c1], float)
        reproj[c0:c1] = reprojection_block(poses[c0:c1], kp, where[c0:c1], cams, esum)
    return reproj, reprojection_fields(esum, [c.name for c in cams.cameras])


def reprojection_block(poses, kp, where, cams, esum) -> np.ndarray:
    """One block of :func:`reprojection_errors`: errors ``(n, V, J)`` px of ``poses (n, J, 3)``
    against ``kp (n, V, J, 2)`` at ``where (n, V, J)``; adds the block's sums to ``esum (2, V)``."""
    from .backends.numpy import block_points, pixel_errors

    n, J = poses.shape[:2]
    V = cams.V
    x, y, _, _, _, _ = block_points(kp, None, cams, lt=True)
    X = _dlt.joints_to_planes(poses)
    e = pixel_errors(X, x, y, cams).reshape(V, J, n).transpose(2, 0, 1)
    e = np.where(where, e, np.nan)
    ok = np.isfinite(e)
    esum[0] += np.where(ok, e, 0.0).sum(axis=(0, 2))
    esum[1] += ok.sum(axis=(0, 2))
    return e


# ---------------------------------------------------------------------- the streamed path
#: stages that need whole sequences: streamed in a second stage of sequence-aware tasks
#: (:func:`stream_temporal`), after the per-frame stages have been streamed as for HT
WHOLE_SEQUENCE_STAGES = ("temporal",)


@dataclass
class StreamPlan:
    """Everything a chunk of a streamed triangulation needs (picklable; :func:`prepare_stream`).

    The streamed path runs :func:`run`'s steps with the whole-input ones made two-pass: the
    sequence labels and frame counts are gathered first (``labels``, ``counts``), the first pass
    runs on the sampled frames only (:func:`.calibrate.sample_frames`, read from the file), and
    each chunk (:func:`stream_chunk`) then triangulates its frames with the resolved ``plan``
    (its per-sequence prior rows looked up from the chunk's own labels); :class:`StreamTotals`
    adds the chunks' counts and sums in frame order into :func:`run`'s summary."""

    cfg: TriangulationConfig
    plan: Plan
    params: dict
    labels: list
    n_frames: int
    V: int
    J: int
    median_step: int
    scale_info: dict | None
    calib_summary: dict | None


def streamable(cfg: TriangulationConfig) -> bool:
    """Whether the method can be streamed: every per-frame method, and ``sht`` offline (its
    temporal stage by :func:`stream_temporal`); the online ``sht`` (``temporal_lag``) is not (its
    per-frame latency statistics need every frame's at once: the in-memory path runs it)."""
    return not (has_temporal(cfg) and cfg.temporal_lag is not None)


def has_temporal(cfg: TriangulationConfig) -> bool:
    """Whether the method has a whole-sequence stage (``sht``'s temporal solve)."""
    return any(st in cfg.spec.stages for st in WHOLE_SEQUENCE_STAGES)


def chunk_codes(labels: list, subject, action, n: int) -> np.ndarray:
    """The sequence id ``(n,)`` in ``[0, S)`` of a chunk's frames, by the file's sorted ``labels``."""
    from ..sequences import sequence_labels

    lab = sequence_labels(subject, action, n)
    if lab is None:
        return np.zeros(n, np.int64)
    return np.searchsorted(np.asarray(labels), lab).astype(np.int64)


def prepare_stream(rig, skeleton, n_frames, labels, counts, samples, sub_ids, cfg, prior=None) -> StreamPlan:
    """:func:`run` up to its chunk loop, from the sampled frames only.

    Args:
        rig, skeleton: the file's cameras and skeleton.
        n_frames: F; ``labels (S,)`` the sorted sequence labels and ``counts (S,)`` their frames.
        samples: the frames of :func:`.calibrate.sample_frames` over the file's sequences
            (:class:`SampledFrames`, read a block at a time when the first pass runs),
            ``sub_ids (N,)`` their sequences.
        cfg: the resolved config (a method without a whole-sequence stage); prior: HT's.
    """
    spec = cfg.spec
    if not streamable(cfg):
        raise InputError(f"method: {spec.name} with temporal_lag (online) is not streamed")
    V, J = samples.V, samples.J
    first_pass = lambda *a: _first_pass_sample(samples, rig, *a)  # noqa: E731
    adapted = lambda model, mu0, first, R_up: _adapted_prior(  # noqa: E731
        model, mu0, first, R_up, None, labels, cfg.adapt, cfg.adapt_min_frames, np.asarray(counts), sub_ids
    )
    rs = _resolve_plan(cfg, rig, skeleton, V, prior, first_pass, adapted)
    plan, params, scale_info, calib = rs.plan, rs.params, rs.scale_info, rs.calib
    return StreamPlan(
        cfg,
        plan,
        params,
        list(labels),
        int(n_frames),
        int(V),
        int(J),
        _median_step((n_frames, V, J)),
        scale_info,
        calib.get("summary") if calib else None,
    )


class _SumLog:
    """Stands in for ``Outputs.esum`` in a chunk: records every increment the backend adds (in
    order), so that :class:`StreamTotals` adds them to the file's sums exactly as :func:`run`
    does (the same floating-point additions in the same order)."""

    def __init__(self, V: int):
        self.V = V
        self.log: list = []

    def __getitem__(self, i):
        return np.zeros(self.V)

    def __setitem__(self, i, v):
        self.log.append((int(i), np.array(v, float)))

    def __iadd__(self, v):
        self.log.append((None, np.array(v, float)))
        return self


class _ChunkYaw(YawCarry):
    """:class:`.backends.common.YawCarry` for one chunk of a streamed run: starts from the yaw
    carried in (``carry``), and records whether its first call found no yaw of its own while
    nothing was carried in (``needs_carry``: the chunk must be run again with the last yaw of
    the chunks before it, as :func:`run` would have used)."""

    def __init__(self, skeleton, carry=None):
        super().__init__(skeleton)
        self.last = carry
        self.calls = 0
        self.needs_carry = False

    def __call__(self, X):
        if self.calls == 0 and self.last is None:
            _, _, own = _ht.yaw_rotations(X, self.skeleton)
            self.needs_carry = not own.any()
        self.calls += 1
        return super().__call__(X)


def _final_rows(sp: StreamPlan, preds: Predictions, c0: int, poses, filled, reproj, bound: bool = True) -> dict:
    """A chunk's output rows and the counts :class:`StreamTotals` adds: joints beyond the world
    bound set NaN (``bound``; :func:`run` does it after the last stage), then the NaN and filled
    counts, the sampled rows of the median reprojection error and the error to ``joints3d_gt``."""
    n_beyond = 0
    if bound:
        beyond = beyond_world_bound(poses)
        n_beyond = int(beyond.sum())
        if n_beyond:
            poses[beyond] = np.nan
            filled[beyond] = False
    nan_joint = np.isnan(poses[..., 0])
    nan_any = nan_joint | np.isnan(poses[..., 1])  # (np.isnan(poses).any(-1), without its slow length-3 reduction)
    nan_any |= np.isnan(poses[..., 2])
    g = c0 + np.arange(len(poses))
    gt_sum = gt_n = 0.0
    if preds.joints3d_gt is not None:
        gt_sum, gt_n = _gt_error_sum(poses, np.asarray(preds.joints3d_gt, float))
    return {
        "c0": int(c0),
        "poses": poses,
        "filled": filled,
        "reproj": reproj,
        "n_beyond": n_beyond,
        "nan_frames": int(nan_joint.all(axis=1).sum()),
        "nan_per_joint": nan_joint.sum(0).astype(np.int64),
        "nan_any_per_joint": nan_any.sum(0).astype(np.int64),
        "filled_per_joint": filled.sum(0).astype(np.int64),
        "median_rows": reproj[g % sp.median_step == 0],
        "gt_err": (gt_sum, gt_n),
    }


def stream_chunk(sp: StreamPlan, preds: Predictions, c0: int, carry=None, pool=None, n_threads: int = 1) -> dict:
    """Triangulate the frames ``c0 : c0 + len(preds)`` of a streamed run (``preds``: those
    frames, read and validated).  Returns the output rows (``poses (n, J, 3)`` mm, ``filled
    (n, J)``, ``n_views (n, J)``, ``reproj (n, V, J)`` px) and the chunk's counts and sums
    for :class:`StreamTotals` (small)."""
    cfg, plan = sp.cfg, sp.plan
    kp, conf = _check_preds(preds)
    n, V, J, _ = kp.shape
    if (V, J) != (sp.V, sp.J):
        raise InputError(f"keypoints2d: frames {c0}-{c0 + n - 1} have V = {V}, J = {J}; expected {sp.V}, {sp.J}")
    kp, conf, n_far = _drop_far_outside(kp, conf, preds.rig)
    with np.errstate(all="ignore"):
        finite = np.isfinite(kp[..., 0] + kp[..., 1])
    if cfg.spec.uses_confidence:
        finite &= conf > 0
    n_views = finite.sum(axis=1).astype(np.int64)
    any_point = bool(finite.any())
    del finite
    from dataclasses import replace

    calib = plan.calib
    if calib is not None:
        calib = {**calib, "row": chunk_codes(sp.labels, preds.subject, preds.action, n)}
    stats = _ht.SolveStats(check=plan.stats.check)
    p = replace(plan, calib=calib, stats=stats)
    yaw = _ChunkYaw(preds.skeleton, carry)
    backend = NumbaBackend(p, yaw, pool, n_threads) if cfg.backend == "numba" else NumpyBackend(p, yaw)
    log = _SumLog(V)
    out = Outputs(np.empty((n, J, 3)), np.empty((n, V, J)), np.zeros((n, J), bool), log)  # type: ignore[arg-type]
    cf = cfg.chunk_frames
    with thread_scratch(backend) if isinstance(backend, NumbaBackend) else contextlib.nullcontext():
        for a in range(0, n, cf):
            b = min(n, a + cf)
            backend.chunk(kp[a:b], conf[a:b], out, a)
    rows = _final_rows(sp, preds, c0, out.poses, out.filled, out.reproj, not has_temporal(cfg))
    return {
        **rows,
        "n_views": n_views,
        "any_point": any_point,
        "n_far": int(n_far),
        "clipped": int((preds.meta or {}).get("confidence_clipped", 0) or 0),
        "esum_log": log.log,
        "nfail": int(backend.nfail),
        "t_at": float(backend.t_at),
        "t_ht": float(backend.t_ht),
        "iterations": int(stats.iterations),
        "dense_frames": int(stats.dense_frames),
        "max_rel_residual": float(stats.max_rel_residual),
        "borrowed": int(yaw.borrowed),
        "last_yaw": yaw.last,
        "needs_carry": bool(yaw.needs_carry),
    }


class StreamTotals:
    """The chunks' counts and sums added in frame order, and :func:`run`'s summary from them."""

    def __init__(self, sp: StreamPlan):
        self.sp = sp
        V, J = sp.V, sp.J
        self.esum = np.zeros((2, V))
        self.any_point = False
        self.n_far = self.n_beyond = self.clipped = self.nan_frames = 0
        self.nan_per_joint = np.zeros(J, np.int64)
        self.nan_any_per_joint = np.zeros(J, np.int64)
        self.filled_per_joint = np.zeros(J, np.int64)
        self.median_rows: list = []
        self.nfail = 0
        self.t_at = self.t_ht = 0.0
        self.iterations = self.dense_frames = self.borrowed = 0
        self.max_rel_residual = 0.0
        self.gt_sum = self.gt_n = 0.0
        self.last_yaw = None
        self.temporal: dict | None = None  # sht: the temporal stage's settings and statistics

    def add(self, r: dict) -> None:
        for i, v in r["esum_log"]:
            if i is None:
                self.esum += v
            else:
                self.esum[i] += v
        self.any_point = self.any_point or r["any_point"]
        self.n_far += r["n_far"]
        self.clipped += r["clipped"]
        self._add_rows(r)
        self.nfail += r["nfail"]
        self.t_at += r["t_at"]
        self.t_ht += r["t_ht"]
        self.iterations = max(self.iterations, r["iterations"])
        self.dense_frames += r["dense_frames"]
        self.max_rel_residual = max(self.max_rel_residual, r["max_rel_residual"])
        self.borrowed += r["borrowed"]
        if r["last_yaw"] is not None:
            self.last_yaw = r["last_yaw"]

    def _add_rows(self, r: dict) -> None:
        """The output rows' counts of a chunk or a temporal task (:func:`_final_rows`)."""
        self.n_beyond += r["n_beyond"]
        self.nan_frames += r["nan_frames"]
        self.nan_per_joint += r["nan_per_joint"]
        self.nan_any_per_joint += r["nan_any_per_joint"]
        self.filled_per_joint += r["filled_per_joint"]
        self.median_rows.append(r["median_rows"])
        self.gt_sum += r["gt_err"][0]
        self.gt_n += r["gt_err"][1]

    # ---- sht's second stage (:func:`stream_temporal`): the output rows are those of the temporal
    # solve; the per-frame stage's solver counts stay, its row counts and error sums are redone
    def start_temporal(self, opts: dict, backend: str) -> None:
        """Before the temporal stage's first task: the row counts and the error sums restart."""
        from .backends.numba import REPROJECT_BLOCK

        J = self.sp.J
        self.n_beyond = self.nan_frames = 0
        self.nan_per_joint = np.zeros(J, np.int64)
        self.nan_any_per_joint = np.zeros(J, np.int64)
        self.filled_per_joint = np.zeros(J, np.int64)
        self.median_rows = []
        self.gt_sum = self.gt_n = 0.0
        self.esum = np.zeros((2, self.sp.V))
        self.temporal = dict(opts)
        self._info = {k: 0 for k in TEMPORAL_COUNTS}
        self._t0 = time.perf_counter()
        # :func:`_temporal_stage`'s sums: the compiled reprojection's per-frame sums in blocks of
        # REPROJECT_BLOCK frames (numba), or reprojection_errors' 8,192-frame blocks of the errors
        self._numba = backend == "numba"
        self._block = REPROJECT_BLOCK if self._numba else REPROJECTION_ERRORS_BLOCK
        self._buf: list = []
        self._have = 0

    def add_info(self, info: dict, nfail: int) -> None:
        """A temporal solve's statistics (:func:`.spatiotemporal.refine`'s ``info``) and undistortion fallbacks."""
        for k in TEMPORAL_COUNTS:
            v = int(info.get(k, 0))
            self._info[k] = max(self._info[k], v) if k == "cg_steps_max" else self._info[k] + v
        self.nfail += int(nfail)

    def add_temporal(self, r: dict) -> None:
        """The rows of a temporal task (:func:`temporal_chunk`, :func:`temporal_rows`), in frame order."""
        self._add_rows(r)
        if "info" in r:
            self.add_info(r["info"], r["nfail"])
        else:
            self.nfail += int(r["nfail"])
        rows = r["es"] if self._numba else r["reproj"]
        self._buf.append(rows)
        self._have += len(rows)
        self._flush(False)

    def _flush(self, final: bool) -> None:
        B = self._block
        while self._have >= B or (final and self._have > 0):
            allx = np.concatenate(self._buf) if len(self._buf) > 1 else self._buf[0]
            k = min(B, self._have)
            blk = np.ascontiguousarray(allx[:k])
            if self._numba:  # NumbaBackend.reproject: esum += es.sum(0) per block
                self.esum += blk.sum(0)
            else:  # reprojection_block: the errors are NaN where not used
                ok = np.isfinite(blk)
                self.esum[0] += np.where(ok, blk, 0.0).sum(axis=(0, 2))
                self.esum[1] += ok.sum(axis=(0, 2))
            self._buf = [allx[k:]] if k < self._have else []
            self._have -= k

    def end_temporal(self) -> None:
        """After the last temporal task: the last block's sums, the stage's statistics and time."""
        self._flush(True)
        assert self.temporal is not None
        self.temporal.update(self._info)
        self.temporal["seconds"] = time.perf_counter() - self._t0

    def summary(self, rig, skeleton, seconds: float, n_threads: int, meta_clipped: int | None = None) -> dict:
        """:func:`run`'s ``summary`` (same keys, same values but the timings)."""
        sp = self.sp
        if not self.any_point:
            raise DataError(
                "keypoints2d: no finite 2D point with positive confidence in any frame or view; nothing to triangulate"
            )
        F, V = sp.n_frames, sp.V
        names = skeleton.joint_names
        summary = {
            "method": sp.cfg.spec.name,
            "frames": F,
            "views": V,
            "nan_frames": self.nan_frames,
            "filled_joints": int(self.filled_per_joint.sum()),
            "filled_per_joint": {names[j]: int(self.filled_per_joint[j]) for j in range(sp.J)},
            "nan_joints": int(self.nan_per_joint.sum()),
            **reprojection_fields(self.esum, rig.names),
            "seconds": seconds,
            "fps": F / seconds if seconds > 0 else float("inf"),
            "seconds_at": self.t_at,
            "seconds_ht": self.t_ht,
            "undistort_fallbacks": self.nfail,
            "backend": sp.cfg.backend,
            "threads": n_threads,
            "beyond_world_bound_joints": self.n_beyond,
        }
        warnings = []
        if self.n_beyond:
            warnings.append(
                f"{self.n_beyond} joint(s) triangulated beyond {WORLD_BOUND_MM:g} mm from the origin (degenerate rays): "
                "left NaN"
            )
        if self.n_far:
            summary["far_outside_image_points"] = self.n_far
            warnings.append(
                f"{self.n_far} detection(s) lie more than {FAR_OUTSIDE_IMAGE_SIZES:g} image sizes outside their image "
                f"(or beyond {FAR_PIXELS_UNKNOWN_SIZE:g} px with an unknown size): treated as missing"
            )
        clipped = self.clipped if meta_clipped is None else meta_clipped
        if clipped:
            summary["confidence_clipped"] = clipped
        ortho = rig.orthonormalized
        if ortho:
            summary["rig_orthonormalized"] = ortho
        rows = np.concatenate(self.median_rows) if self.median_rows else np.zeros((0, V, sp.J))
        med = _median_of_sampled(rows, rig) if F else float("nan")
        summary["median_reproj_px_at_f1150"] = med
        if np.isfinite(med) and med > RIG_MISMATCH_PX_AT_F1150:
            warnings.append(
                f"median reprojection error {med:.0f} px (at f = 1150 px): the rig does not seem to match these "
                f"detections (expected a few px; check the calibration file and the camera order)"
            )
        summary["warnings"] = warnings
        par = sp.params
        if par["robust"]:
            scale = par["robust_scale"]
            summary["robust_scale"] = {
                "value": scale,
                "source": par["robust_scale_source"],
                "px_at_f1150": scale * 1150.0,
                **(sp.scale_info or {}),
            }
        if sp.plan.model is not None:
            summary.update(
                {
                    "up": par["up"],
                    "up_source": par["up_source"],
                    "borrowed_yaw_frames": self.borrowed,
                    "cg_max_iterations": self.iterations,
                    "dense_fallback_frames": self.dense_frames,
                    "max_rel_residual": self.max_rel_residual,
                    "self_calibration": sp.calib_summary,
                }
            )
        if self.temporal is not None:
            summary["temporal"] = dict(self.temporal)
        return summary

    def params(self, rig) -> dict:
        par = dict(self.sp.params)
        if self.temporal is not None:
            par["temporal"] = {k: v for k, v in self.temporal.items() if k in TEMPORAL_PARAMS}
        if rig.orthonormalized:
            par["rig_orthonormalized"] = rig.orthonormalized
        return par


# ---------------------------------------------------------------------- sht streamed: the temporal stage
# ``--method sht`` streams in two stages.  Stage 1 is the per-frame HT of the streamed path
# (:func:`stream_chunk`, chunks aligned as for ``ht``; joints beyond the world bound are left for
# the end, as :func:`run` does), written to a temporary file.  Stage 2 (:func:`stream_temporal`)
# cuts the file at sequence boundaries: the runs of :func:`ppp_toolkit.sequences.split_runs`
# over the whole file (:func:`temporal_runs`: label changes, and ``frame_index`` jumps by the
# median step of each labelled run, as in memory), grouped into tasks of whole runs of at most
# ``chunk`` frames (:func:`temporal_chunk`: the in-memory solve of those runs, nothing couples
# two runs).  A run longer than the chunk is one task of its own (:func:`temporal_long_run`):
# held whole up to ``PLANES_CACHE_FRAMES`` frames (65,536; the in-memory solve), longer ones
# solved window by window from the file by the same solver (its poses are held, ~1.3 kB a frame,
# for the rounds' whole-sequence statistics: median bone lengths, d̄, the filtered yaw), then
# written a chunk at a time.  The output is the in-memory path's, bit for bit (tested).


def temporal_runs(blocks) -> list[tuple[int, int]]:
    """The runs ``[(start, stop), ...]`` :func:`.spatiotemporal.refine` solves, from the file's
    labels and frame indices read in order: ``blocks`` yields ``(start, stop, labels, frame_index)``
    (``labels (n,)`` comparable values, e.g. UTF-8 bytes; ``frame_index (n,)`` or None).  Holds the
    frame indices of one labelled run at a time (its median step is :func:`~ppp_toolkit.sequences.split_runs`')."""
    from ..sequences import split_runs

    runs: list[tuple[int, int]] = []
    cur0, end, last = 0, 0, None
    fis: list = []

    def close(stop):
        n = stop - cur0
        if n > 0:
            fi = np.concatenate(fis) if fis and fis[0] is not None else None
            runs.extend((cur0 + x, cur0 + y) for x, y in split_runs(n, None, fi))

    for a, b, lab, fi in blocks:
        if b <= a:
            continue
        lab = np.asarray(lab)
        cuts = (np.flatnonzero(lab[1:] != lab[:-1]) + 1).tolist()
        if last is not None and lab[0] != last:
            cuts = [0, *cuts]
        pos = 0
        for c in cuts:
            if c > pos:
                fis.append(None if fi is None else np.asarray(fi[pos:c], np.int64))
            close(a + c)
            cur0, fis, pos = a + c, [], c
        fis.append(None if fi is None else np.asarray(fi[pos:], np.int64))
        last, end = lab[-1], b
    close(end)
    return runs


def temporal_tasks(runs, chunk: int) -> list[tuple[str, int, int, list]]:
    """The tasks of the temporal stage: ``("runs", start, stop, runs)`` consecutive whole runs of
    at most ``chunk`` frames together, or ``("long", start, stop, [run])`` one run longer than ``chunk``."""
    tasks: list = []
    cur: list | None = None
    for a, b in runs:
        if b - a > chunk:
            if cur is not None:
                tasks.append(tuple(cur))
                cur = None
            tasks.append(("long", a, b, [(a, b)]))
            continue
        if cur is not None and b - cur[1] > chunk:
            tasks.append(tuple(cur))
            cur = None
        if cur is None:
            cur = ["runs", a, b, [(a, b)]]
        else:
            cur[2] = b
            cur[3].append((a, b))
    if cur is not None:
        tasks.append(tuple(cur))
    return tasks


def _temporal_setup(sp: StreamPlan, rows: np.ndarray, pool=None, n_threads: int = 1):
    """The plan of a temporal task (its frames' prior rows ``rows (n,)``), a backend (its compiled
    undistortion and reprojection, as :func:`_temporal_stage` uses the run's) and the solver's setup."""
    from dataclasses import replace

    from . import spatiotemporal as _st

    cfg, plan = sp.cfg, sp.plan
    assert plan.calib is not None
    p = replace(
        plan, calib={**plan.calib, "row": np.asarray(rows, np.int64)}, stats=_ht.SolveStats(check=plan.stats.check)
    )
    yaw = YawCarry(p.model.skeleton)  # type: ignore[attr-defined]
    if cfg.backend == "numba":
        backend: NumbaBackend | NumpyBackend = NumbaBackend(p, yaw, pool, n_threads)
        kernels = backend
    else:
        backend, kernels = NumpyBackend(p, yaw), None
    st = _st._Setup(p, p.min_views, sp.cfg.spec.uses_confidence, p.conf_gain2, cfg.backend, pool, kernels)
    return p, backend, st


def _temporal_inputs(preds: Predictions, sp: StreamPlan, what: str):
    """A task's detections as the pipeline prepares them (checked, far-outside points dropped)."""
    kp, conf = _check_preds(preds)
    if kp.shape[1:3] != (sp.V, sp.J):
        raise InputError(f"keypoints2d: frames {what} have V, J = {kp.shape[1:3]}; expected {sp.V}, {sp.J}")
    kp, conf, _ = _drop_far_outside(kp, conf, preds.rig)
    return kp, conf


def temporal_rows(sp: StreamPlan, p: Plan, backend, preds: Predictions, kp, conf, Y, filled, c0: int) -> dict:
    """The output rows of frames ``c0 ..`` after the temporal solve: ``Y (n, J, 3)`` (up-aligned
    world) into the rig's world and their reprojection errors at the points used, as
    :func:`_temporal_stage` computes them (the compiled reprojection in blocks of
    :data:`.backends.numba.REPROJECT_BLOCK` frames, or :func:`reprojection_errors`' blocks), with
    the per-frame sums (``es (n, 2, V)``, numba) that :class:`StreamTotals` adds in the file's
    blocks; then :func:`_final_rows`."""
    from .backends.numba import REPROJECT_BLOCK

    n, V = kp.shape[:2]
    J = sp.J
    where = np.isfinite(kp[..., 0] + kp[..., 1])
    if sp.cfg.spec.uses_confidence:
        where &= conf > 0
    es_all = None
    if isinstance(backend, NumbaBackend):
        k = backend.k
        poses, reproj, es_all = np.empty((n, J, 3)), np.empty((n, V, J)), np.empty((n, 2, V))
        for b0 in range(0, n, REPROJECT_BLOCK):
            b1 = min(n, b0 + REPROJECT_BLOCK)
            x, y = backend.undistorted(kp[b0:b1])
            valid = np.ascontiguousarray(where[b0:b1] & np.isfinite(x) & np.isfinite(y))
            Yb = np.ascontiguousarray(Y[b0:b1], dtype=float)
            pb, rb, es = poses[b0:b1], reproj[b0:b1], es_all[b0:b1]
            backend._par(b1 - b0, lambda a, b: k.finish(Yb[a:b], x[a:b], y[a:b], valid[a:b], backend.R, backend.t,
                                                        backend.K, backend.R_up, backend.rotate, pb[a:b], rb[a:b],
                                                        es[a:b]))  # fmt: skip
    else:
        from .backends.common import Cams

        poses = Y @ p.R_up
        cams = Cams(preds.rig, np.eye(3))
        reproj = np.empty((n, V, J))
        scratch = np.zeros((2, V))
        for b0 in range(0, n, REPROJECTION_ERRORS_BLOCK):
            b1 = min(n, b0 + REPROJECTION_ERRORS_BLOCK)
            reproj[b0:b1] = reprojection_block(poses[b0:b1], np.asarray(kp[b0:b1], float), where[b0:b1], cams, scratch)
    r = _final_rows(sp, preds, c0, poses, filled, reproj)
    r["es"] = es_all
    return r


def temporal_chunk(sp: StreamPlan, preds: Predictions, ht_poses, ht_filled, c0: int, runs, pool=None,
                   n_threads: int = 1) -> dict:  # fmt: skip
    """A task of whole runs (frames ``c0 ..``, ``runs`` their ``(start, stop)`` in the file):
    the temporal solve of :func:`_temporal_stage` from the per-frame HT poses ``ht_poses (n, J, 3)``
    (the rig's world) and ``ht_filled (n, J)``; returns :func:`temporal_rows`' rows, the solver's
    ``info`` and the undistortion fallbacks ``nfail``."""
    from . import spatiotemporal as _st

    n = len(ht_poses)
    kp, conf = _temporal_inputs(preds, sp, f"{c0}-{c0 + n - 1}")
    p, backend, st = _temporal_setup(sp, chunk_codes(sp.labels, preds.subject, preds.action, n), pool, n_threads)
    ids = np.empty(n, np.int64)
    for i, (a, b) in enumerate(runs):
        ids[a - c0 : b - c0] = i
    Yu = np.asarray(ht_poses, float) @ p.R_up.T
    Y, bridged, info = _st.refine(Yu, kp, conf, st, float(preds.fps), ids, None, robust=p.robust, scale=p.scale,
                                  kernel=p.kernel, **sp.cfg.temporal())  # fmt: skip
    filled = np.asarray(ht_filled, bool) | bridged[:, None]
    r = temporal_rows(sp, p, backend, preds, kp, conf, Y, filled, c0)
    r["info"] = info
    r["nfail"] = int(backend.nfail)
    return r


class _FramesOf:
    """``kp`` or ``conf`` of a long run's frames for :func:`.spatiotemporal.refine`, read from the
    file when sliced (frames relative to ``f0``).  ``refine`` slices each sequence out once:
    up to ``PLANES_CACHE_FRAMES`` frames that slice is read (the sequence is then held whole, as
    in memory); a longer one is a view again (``top=False``), of which ``_offline`` slices only
    its windows and the sample of d̄ (read then).  A slice of ``kp`` reads both arrays; the same
    slice of ``conf`` then takes the other (thread-safe: the windows run on the pool)."""

    def __init__(self, read, sp, f0: int, which: int, shared: dict, top: bool = True):
        self.read, self.sp, self.f0, self.which, self.shared, self.top = read, sp, int(f0), which, shared, top

    def __getitem__(self, sel):
        import threading

        from . import spatiotemporal as _st

        if isinstance(sel, slice):
            a, b, step = sel.indices(1 << 62)
            if step != 1:
                raise ValueError("a long run's detections are sliced with step 1")
            if self.top and b - a > _st.PLANES_CACHE_FRAMES:
                return _FramesOf(self.read, self.sp, self.f0 + a, self.which, self.shared, top=False)
            g: slice | np.ndarray = slice(self.f0 + a, self.f0 + b)
            key: tuple = ("s", self.f0 + a, self.f0 + b)
            what = f"{self.f0 + a}-{self.f0 + b - 1}"
        else:
            idx = np.asarray(sel, np.int64)
            g = self.f0 + idx
            key = ("i", int(g[0]), int(g[-1]), len(idx))
            what = f"{int(g[0])}-{int(g[-1])} ({len(idx)} sampled)"
        lock = self.shared.setdefault("lock", threading.Lock())
        with lock:
            got = self.shared.pop(key, None)  # the other array of a read done for this slice
        if got is None:
            got = _temporal_inputs(self.read(g), self.sp, what)
            with lock:
                self.shared[key] = got
        return got[self.which]


def temporal_long_run(sp: StreamPlan, a: int, b: int, read, ht_poses, code: int, fps: float, pool=None,
                      n_threads: int = 1):  # fmt: skip
    """One run ``[a, b)`` longer than a task: :func:`.spatiotemporal.refine` on that run, its
    detections read from the file (``read(sel)``: the Predictions of file frames ``sel``) by
    :class:`_FramesOf`: whole up to ``PLANES_CACHE_FRAMES`` frames, a window at a time beyond.
    ``ht_poses (n, J, 3)`` the per-frame HT poses (rig's world), ``code`` the run's sequence.
    Returns ``(Y (n, J, 3)`` up-aligned, ``bridged (n,)``, ``info``, ``nfail)``."""
    from . import spatiotemporal as _st

    p, backend, st = _temporal_setup(sp, np.full(b - a, int(code), np.int64), pool, n_threads)
    Y = np.asarray(ht_poses, float) @ p.R_up.T
    shared: dict = {}
    kpv: Any = _FramesOf(read, sp, a, 0, shared)  # sliced like the (n, V, J, 2) / (n, V, J) arrays
    confv: Any = _FramesOf(read, sp, a, 1, shared)
    Y, bridged, info = _st.refine(Y, kpv, confv, st, fps, None, None, robust=p.robust, scale=p.scale,
                                  kernel=p.kernel, **sp.cfg.temporal())  # fmt: skip
    return Y, bridged, info, int(backend.nfail)


def stream_temporal(sp: StreamPlan, totals: StreamTotals, runs, read, read_ht, emit, chunk: int, fps: float,
                    pool=None, n_threads: int = 1, progress=None, run_tasks=None) -> int:  # fmt: skip
    """Stage 2 of a streamed ``sht`` (see above): every task of :func:`temporal_tasks` over the
    file's ``runs`` (:func:`temporal_runs`), in frame order.  ``read(sel)``: the validated
    Predictions of file frames ``sel`` (a slice or sorted indices); ``read_ht(start, stop)``: the
    per-frame stage's ``(poses (n, J, 3) mm, filled (n, J))``; ``emit(rows)``: writes a task's
    rows (``c0``, ``poses``, ``filled``, ``reproj``).  ``run_tasks(tasks)``: the results of the
    tasks of whole runs (``("runs", start, stop, runs)``; :func:`temporal_chunk`'s), in order, e.g.
    on an engine's workers (None = here, on ``pool``); a run longer than the chunk is solved here.
    Adds every task to ``totals``; returns the number of tasks."""
    totals.start_temporal(sp.cfg.temporal(), sp.cfg.backend)
    F = sp.n_frames
    tasks = temporal_tasks(runs, chunk)

    def here(ts):
        for _, a, b, rr in ts:
            P, Fl = read_ht(a, b)
            yield temporal_chunk(sp, read(slice(a, b)), P, Fl, a, rr, pool, n_threads)

    def done(r, upto):  # a task's rows, in frame order; its arrays dropped before memory goes back
        totals.add_temporal(r)
        emit(r)
        r.clear()
        release_freed_memory()
        if progress is not None:
            progress(upto, F)

    results = iter((run_tasks or here)(t for t in tasks if t[0] == "runs"))
    for kind, a, b, rr in tasks:
        if kind == "runs":
            done(next(results), b)
            continue
        head = read(slice(a, a + 1))
        code = int(chunk_codes(sp.labels, head.subject, head.action, 1)[0])
        P, _ = read_ht(a, b)
        Y, bridged, info, nfail = temporal_long_run(sp, a, b, read, P, code, fps, pool, n_threads)
        del P
        totals.add_info(info, nfail)
        for c0 in range(a, b, chunk):
            c1 = min(b, c0 + chunk)
            pr = read(slice(c0, c1))
            kp, conf = _temporal_inputs(pr, sp, f"{c0}-{c1 - 1}")
            _, Fl = read_ht(c0, c1)
            p, backend, _ = _temporal_setup(sp, np.full(c1 - c0, code, np.int64), pool, n_threads)
            fl = np.asarray(Fl, bool) | bridged[c0 - a : c1 - a, None]
            r = temporal_rows(sp, p, backend, pr, kp, conf, Y[c0 - a : c1 - a], fl, c0)
            r["nfail"] = int(backend.nfail)
            done(r, c1)
    totals.end_temporal()
    return len(tasks)
