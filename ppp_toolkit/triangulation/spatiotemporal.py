"""Spatio-temporal holistic triangulation (``method="sht"``): one robust solve per sequence.

Per-frame HT (:mod:`.holistic`) solves every frame alone.  STHT solves all the frames of a
sequence together, minimising

    Σ_t [ |A_t Y_t + B_t|² + γ Σ_s λ_s |H_s R_t (Y_t - Y_t,root) - c_s,t|² ]
      + μ Σ_t |Δ^k Y_t|²  +  β Σ_t Σ_b |(Y_c - Y_p)_t - ℓ_b u_b,t|²

over ``Y (F, J, 3)`` (an up-aligned world, mm): the per-frame HT objective exactly as the HT
method builds it (confidence-weighted, depth-normalised DLT rows with robust IRLS weights; the
rotated, self-calibrated prior), a temporal term on the ``k``-th finite difference along the
frames of the sequence, and a bone term holding every bone ``b`` at the sequence's own length
``ℓ_b`` (the median over the sequence of the current solution's length) along its current
direction ``u_b,t``.  ``u``, ``ℓ``, the IRLS weights and the yaw ``R_t`` of the prior are
re-linearised at every round (:data:`DEFAULTS` ``rounds``), so each solve is one linear system.

Weights that transfer
---------------------
``μ`` and ``β`` are given dimensionless: both are multiplied by ``d̄``, the median curvature of
the data term per joint coordinate (``tr(A_j)/3`` over the sequence's weighted joints), so
they mean the same in mm and m and for any number of views or confidence scale (like λ).
``μ`` is set from an equivalent cut-off ``f_c`` in Hz: for a joint whose data curvature is
``d̄``, minimising ``d̄|y - x|² + μ|Δ^k y|²`` is a zero-phase low-pass with gain
``1 / (1 + κ (2 sin(π f / fps))^{2k})`` (``μ = κ d̄``), and ``κ = (2 sin(π f_c / fps))^{-2k}``
puts its half-gain point at ``f_c`` at any frame rate.  The prior and the views add to the
data curvature, so the effective smoothing is weaker where the data are strong and stronger
where they are weak (a missed joint is carried by its neighbours in time).  ``γ``
(``prior_weight``) scales the prior's λ in the joint solve: pooled over time, the data's noise
shrinks while a prior's bias for a given person does not, so the joint solve wants less of it
than one frame does (default 0.2, chosen on CMU 03 at 30 and 120 fps; the per-frame start keeps
HT's full λ).

Solver
------
The system is block-banded in time (blocks of ``3J`` unknowns, band ``k`` blocks).  It is
solved in the canonical (yaw-normalised) frame of every frame by preconditioned conjugate
gradients over the whole window at once (frames on the last axis: every step is a few
``(3J × 3J) @ (3J × n)`` GEMMs and vectorised shifts along time, O(n) per step).  The
preconditioner is exact for the time-invariant part of the system: the mean per-frame matrix
``M̄ = mean_t D_t + P + β CᵀC`` is diagonalised once (``M̄ = Q Λ Qᵀ``); the CG runs in that
eigenbasis, where the time-invariant part is ``Λ_c + μ (Δ^k)ᵀΔ^k`` per channel ``c`` (free ends),
banded in time and inverted exactly by a banded LDLᵀ per channel (:class:`_Precond`), so a step
is two GEMMs (to the joints and back), one pass of the per-frame terms and one banded solve
(:func:`solve_window`).  Early rounds only re-linearise and stop early (:data:`EARLY_TOL_FACTOR`,
:data:`EARLY_MAX_ITER`).  Steps are counted in the summary; the residual tolerance is in mm
(:data:`DEFAULTS` ``tol``).

Sequences, gaps, windows
------------------------
A sequence is the toolkit's one rule (:func:`ppp_toolkit.sequences.split_runs`: the
(subject, action) label changes or ``frame_index`` jumps); nothing couples two sequences.
Inside a sequence, frames without any usable joint are bridged by the temporal term (filled,
``filled`` True); frames without data before the first or after the last frame with data stay
NaN.  Long sequences are solved in overlapping windows (``window`` frames, of which
``overlap`` on each side are context and discarded); the result equals the whole-sequence
solve to well below 0.1 mm (tested) and memory does not grow with the sequence length.

The numpy path (``backend="numpy"``: numpy and LAPACK) is the reference; with ``numba`` the
per-frame terms, the banded solves, the CG updates, the undistortion and the final reprojection
run on the compiled twins in :mod:`.kernels` (tested to agree).  Independent sequences, or the
windows of one sequence, run on the pipeline's thread pool.
"""

from __future__ import annotations

import functools

import numpy as np

from ..errors import InputError
from ..priors.bones import bone_lengths
from ..sequences import split_runs
from . import dlt as _dlt
from . import holistic as _ht
from .robust import irls_weights

#: defaults of the STHT-specific settings (the HT ones come from the config as for ``ht``);
#: ``cutoff_hz``, ``order``, ``bone_weight`` and ``prior_weight`` tuned on CMU subject 03 only
#: (imported at 30 and at 120 fps; typical and hard noise; reports/sht.md)
DEFAULTS = {
    "cutoff_hz": 4.0,
    "order": 2,
    "bone_weight": 0.2,
    "prior_weight": 0.2,
    "rounds": 3,
    "window": 2048,
    "overlap": 96,
    "tol": 1e-3,
    "max_iter": 500,
}


def kappa(cutoff_hz: float, fps: float, order: int) -> float:
    """The dimensionless temporal weight whose low-pass has half gain at ``cutoff_hz``."""
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps: the temporal term needs the frame rate (> 0), got {fps}")
    if not (np.isfinite(cutoff_hz) and 0 < cutoff_hz < fps / 2):
        raise InputError(
            f"temporal_cutoff: expected an equivalent cut-off 0 < HZ < fps/2 = {fps / 2:g} Hz, got {cutoff_hz:g}"
        )
    return float((2.0 * np.sin(np.pi * cutoff_hz / fps)) ** (-2 * int(order)))


def lowpass_gain(freq_hz, fps: float, cutoff_hz: float, order: int):
    """Gain of the temporal term alone on a joint of data curvature ``d̄`` (module doc)."""
    k = kappa(cutoff_hz, fps, order)
    return 1.0 / (1.0 + k * (2.0 * np.sin(np.pi * np.asarray(freq_hz, float) / fps)) ** (2 * order))


# ---------------------------------------------------------------------- temporal operator
def _diff_t(d: np.ndarray) -> np.ndarray:
    """Adjoint of the forward difference along the last axis (``np.diff``): ``(..., m) -> (..., m + 1)``."""
    out = np.zeros(d.shape[:-1] + (d.shape[-1] + 1,), d.dtype)
    out[..., :-1] -= d
    out[..., 1:] += d
    return out


def temporal_op(Y: np.ndarray, order: int) -> np.ndarray:
    """``(Δ^k)ᵀ Δ^k Y`` along the last axis (free ends)."""
    if Y.shape[-1] <= order:
        return np.zeros_like(Y)
    d = np.diff(Y, n=order, axis=-1)
    for _ in range(order):
        d = _diff_t(d)
    return d


def ltl_bands(n: int, order: int) -> np.ndarray:
    """The bands of ``K = (Δ^k)ᵀ Δ^k`` (free ends) for ``n`` frames: ``(k+1, n)`` with
    ``bands[j, s] = K[s, s+j]`` (0 past the end)."""
    w = np.array([1.0, -1.0]) if order == 1 else np.array([1.0, -2.0, 1.0])
    out = np.zeros((order + 1, n))
    rows = n - len(w) + 1  # rows of Δ^k; row i touches frames i .. i+k
    if rows <= 0:
        return out
    for j in range(order + 1):
        for a in range(len(w) - j):  # K[s, s+j] += w[a] w[a+j] for s = i + a
            out[j, a : a + rows] += w[a] * w[a + j]
    return out


def banded_factor_reference(lam: np.ndarray, mu: float, bands: np.ndarray) -> np.ndarray:
    """The numpy (LAPACK) reference of the preconditioner's factorisation: the banded
    Cholesky factors of ``λ_c I + μ K`` for every channel, ``(N, k+1, n)`` (lower form)."""
    from scipy.linalg import cholesky_banded

    ab = np.repeat((mu * bands)[None], len(lam), axis=0)
    ab[:, 0] += lam[:, None]
    return np.stack([cholesky_banded(a, lower=True) for a in ab])  # per channel (N = 3J calls)


def banded_solve_reference(cb: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Solve with the factors of :func:`banded_factor_reference`: ``r (n, N)`` -> ``(n, N)``."""
    from scipy.linalg import cho_solve_banded

    return np.stack([cho_solve_banded((cb[c], True), r[:, c]) for c in range(r.shape[1])], axis=1)


class _Precond:
    """``(λ_c I + μ K)⁻¹`` per eigen-channel over the frames of a window (the exact inverse of
    the time-invariant part of the system in the eigenbasis of ``M̄``), numba or numpy."""

    def __init__(self, lam, mu, order, n, backend):
        self.bands = bands = ltl_bands(n, order)  # (k+1, n), also the compiled matvec's
        self.numba = backend == "numba"
        if self.numba:
            from . import kernels as _k

            N = len(lam)
            self.dinv = np.empty((n, N))
            self.low = np.empty((order, n, N))
            _k.banded_ldl(lam, float(mu), bands, self.dinv, self.low)
            self._solve = _k.banded_solve
        else:
            self.cb = banded_factor_reference(lam, mu, bands)

    def __call__(self, u: np.ndarray) -> np.ndarray:
        """``u (n, N)`` C-contiguous, solved in place (numba) or anew (numpy)."""
        if self.numba:
            self._solve(self.dinv, self.low, u)
            return u
        return banded_solve_reference(self.cb, u)


def solve_window(A6, rhs, Pp, mu, order, c, s, Z0, tol=1e-3, max_iter=200, backend="numba"):
    """Solve one window's system in the canonical frames, frames on the last axis.

    ``A6 (6, J, n)`` the data term's 3×3 blocks (canonical), ``rhs (3, J, n)``, ``Pp (3J, 3J)``
    the fixed per-frame matrix (prior + bones, coordinate-major), ``mu`` the temporal weight,
    ``order`` k, ``c, s (n,)`` each frame's yaw, ``Z0 (3, J, n)`` the start.  Returns
    ``(Z (3, J, n), steps)``; stops when the residual's RMS over the frames is below ``tol``
    mm-equivalents.

    Preconditioned CG in the eigenbasis ``Q`` of the mean per-frame matrix ``M̄ = Ā + Pp =
    Q Λ Qᵀ``: there the system is ``(Λ + μK) + Qᵀ E Q`` with ``E = (A_t − Ā) + μ(T_yaw − K)``
    the per-frame deviations (block diagonal in the joints) and the yaw's effect on the
    temporal term, and the preconditioner ``(Λ + μK)⁻¹`` is exact banded solves per channel.
    Each step is two ``(3J × 3J) @ (3J × n)`` GEMMs (to the joints and back), one pass of the
    per-frame terms and one banded solve.  ``backend``: ``numba`` (the compiled per-frame terms,
    banded solves and CG updates) or ``numpy`` (the reference: numpy and LAPACK per channel).
    """
    _, J, n = rhs.shape
    N = 3 * J
    Abar = A6.mean(axis=2, keepdims=True)
    M0 = _ht.dense_matrix(Abar, Pp)[0]
    lam, Q = np.linalg.eigh(0.5 * (M0 + M0.T))
    lam = np.maximum(lam, 1e-9 * max(1.0, float(lam.max())))  # a direction no term holds (no data in the window)
    pre = _Precond(lam, mu, order, n, backend)
    A6d = np.ascontiguousarray(A6 - Abar)  # the per-frame deviations from the mean blocks
    numba = backend == "numba"
    if numba:
        from . import kernels as _k

        bands = pre.bands
        wk = np.empty((3, J, n))
    else:
        A33d = A6d[_ht._FULL]

    def to_joints(v):  # (n, N) eigen-coordinates -> (3, J, n)
        return (Q @ v.T).reshape(3, J, n)

    def to_eigen(y):  # (3, J, n) -> (n, N)
        return y.reshape(N, n).T @ Q

    def matvec(pe):  # the system on eigen-coordinates (n, N)
        y = to_joints(pe)
        if numba:
            e = np.zeros((3, J, n))
            _k.st_local_matvec(A6d, c, s, float(mu), bands, y, wk, e)
        else:
            e = np.einsum("abjf,bjf->ajf", A33d, y)
            if mu > 0:
                e += mu * _ht.yaw_rotate(temporal_op(_ht.yaw_rotate(y, c, s, inverse=True), order), c, s)
        q = to_eigen(e)
        q += lam * pe
        return q

    dbar = max(float(np.trace(M0)) / N, 1e-300)
    x = to_eigen(Z0)
    r = to_eigen(rhs) - matvec(x)
    z = pre(r.copy())
    p = z.copy()
    rz = float(np.vdot(r, z))
    rr = float(np.vdot(r, r))
    steps = 0
    for steps in range(1, max_iter + 1):
        if np.sqrt(rr / n) <= tol * dbar:  # RMS over the frames, mm-equivalents (Q is orthogonal)
            steps -= 1
            break
        q = matvec(p)
        pq = float(np.vdot(p, q))
        if not pq > 0:
            break
        alpha = rz / pq
        if numba:
            rr = _k.cg_update(x, r, p, q, alpha)
        else:
            x += alpha * p
            r -= alpha * q
            rr = float(np.vdot(r, r))
        z = pre(r.copy())
        rz_new = float(np.vdot(r, z))
        if numba and rz > 0:
            _k.cg_direction(z, p, rz_new / rz)
        else:
            p = z + (rz_new / rz) * p if rz > 0 else z
        rz = rz_new
    return np.ascontiguousarray(to_joints(x)), steps


# ---------------------------------------------------------------------- the method
class _Setup:
    """What the refinement needs from the pipeline's plan (see :func:`refine`)."""

    def __init__(self, plan, min_views, uses_confidence, conf_gain2, backend="numba", pool=None, kernels=None):
        self.plan = plan
        self.backend = backend  # "numba" (compiled preconditioner) or "numpy" (the reference)
        self.pool = pool  # a thread pool for independent sequences / windows (None: serial)
        self.kernels = kernels  # the pipeline's NumbaBackend (its undistortion), None for numpy
        self.cams = plan.cams
        self.model = plan.model
        self.calib = plan.calib
        self.min_views = min_views
        self.lt = not uses_confidence
        self.gain2 = conf_gain2
        self.prior_scale = 1.0  # the prior's weight in the joint solve (refine sets it)


class _FrameViews:
    """The views' rows of a run of frames on the compiled path, frame-major: normalised
    undistorted points ``x, y (n, V, J)`` (0 where missing), ``valid (n, V, J)`` and the base
    squared weights ``c2 (n, V, J)`` (confidence², the gain, 0 where the joint has too few
    views).  The numpy path keeps :func:`_planes`' joint-major planes instead."""

    __slots__ = ("x", "y", "valid", "c2")

    def __init__(self, x, y, valid, c2):
        self.x, self.y, self.valid, self.c2 = x, y, valid, c2

    def take(self, frames) -> "_FrameViews":
        """Frames ``frames`` (a slice or an index array) of these rows, contiguous."""
        return _FrameViews(*(np.ascontiguousarray(a[frames]) for a in (self.x, self.y, self.valid, self.c2)))


def _planes(kp, conf, st: _Setup):
    """The views' rows of frames ``kp (n, V, J, 2)``, ``conf (n, V, J)``: on the compiled
    kernels (``st.kernels``) a :class:`_FrameViews`; on numpy the normalised planes x, y, valid,
    base weights, coef (joint-major ``(V, J*n)``)."""
    from .backends.numpy import block_points, valid_weights

    if st.kernels is not None:
        # serial: this may run inside a task of the pool
        xs, ys = st.kernels.undistorted(kp, parallel=False)
        valid, c2 = valid_weights(xs, ys, None if st.lt else np.array(conf, dtype=float), st.lt)
        usable = valid.sum(1) >= st.min_views  # (n, J)
        c2 *= st.gain2
        c2 *= usable[:, None, :]
        valid &= usable[:, None, :]
        return _FrameViews(xs, ys, valid, c2)
    x, y, valid, c2, _, coef = block_points(kp, conf, st.cams, st.lt)
    usable = valid.sum(0) >= st.min_views
    c2 = c2 * st.gain2 * usable[None]
    return x, y, valid & usable[None], c2, coef


def _fixed_matrix(cm: dict, beta: float, CtC: np.ndarray, g: float = 1.0) -> np.ndarray:
    """The per-frame fixed matrix: the prior's ``P`` (× the prior weight ``g``) plus the bone
    term ``β kron(I3, CᵀC)`` (coordinate-major)."""
    return g * cm["P"] + beta * np.kron(np.eye(3), CtC)


def _curvature(planes, st: _Setup) -> np.ndarray:
    """The data term's curvature per joint coordinate, ``tr(A_j) / 3`` of every (joint, frame)
    ``(J*n,)`` joint-major, at the base weights of ``planes`` (:func:`_planes`)."""
    if isinstance(planes, _FrameViews):
        from . import kernels as _k

        n, V, J = planes.x.shape
        A6, g3 = np.empty((6, J, n)), np.empty((3, J, n))
        one, zero = np.ones(n), np.zeros(n)
        cams = st.cams
        _k.st_linearise(planes.x, planes.y, planes.c2, planes.valid, np.zeros((n, J, 3)), cams.R, cams.t,
                        cams.basis, False, False, 1.0, 0, one, zero, A6, g3)  # fmt: skip
        return ((A6[0] + A6[3] + A6[5]) / 3.0).reshape(J * n)
    m = _dlt.normal_planes_from_coef(planes[4], planes[3], st.cams.basis)
    return (m[0] + m[3] + m[5]) / 3.0


def _median_curvature(tr: np.ndarray) -> float:
    """``d̄``: the median curvature of the weighted joints (1 when none)."""
    pos = tr[tr > 0]
    return float(np.median(pos)) if pos.size else 1.0


@functools.lru_cache(maxsize=16)
def _yaw_filter(cutoff_hz: float, fps: float):
    from scipy.signal import butter

    return butter(2, min(cutoff_hz, 0.45 * fps) / (fps / 2), output="sos")


def _smooth_yaw(c, s, fps: float, cutoff_hz: float):
    """The prior's canonical frames follow a low-passed yaw (zero-phase Butterworth, order 2,
    at the temporal term's cut-off): the per-frame yaw of a noisy pose jitters, and the temporal
    term couples the frames in the world, so jittery frames would only slow the solve."""
    n = len(c)
    if n < 10:
        return c, s
    from scipy.signal import sosfiltfilt

    th = np.unwrap(np.arctan2(s, c))
    th = sosfiltfilt(_yaw_filter(float(cutoff_hz), float(fps)), th, padlen=min(n - 1, 9))
    return np.cos(th), np.sin(th)


def _depth_weights(Y, valid, st: _Setup):
    """The angle normalisation's ``(z̄/z)²`` of every row at the current joints (as AT's)."""
    from .backends.numpy import depth_factor

    if st.plan.normalization != "angle":
        return 1.0
    return depth_factor(_dlt.joints_to_planes(Y), st.cams, valid)


def refine(
    Y0: np.ndarray,
    kp: np.ndarray,
    conf: np.ndarray,
    st: _Setup,
    fps: float,
    sequences,
    frame_index,
    *,
    cutoff_hz: float,
    order: int,
    bone_weight: float,
    rounds: int,
    window: int,
    overlap: int,
    tol: float,
    max_iter: int,
    robust: bool,
    scale: float,
    kernel: str,
    lag: int | None = None,
    prior_weight: float = DEFAULTS["prior_weight"],
):
    """STHT from the per-frame HT poses.

    ``Y0 (F, J, 3)`` mm, the per-frame HT poses in the up-aligned world (NaN for frames with
    no usable joint), ``kp (F, V, J, 2)`` px and ``conf (F, V, J)`` as the pipeline prepared
    them, ``st`` the pipeline's plan, ``fps``, the sequence labels and ``frame_index``.
    ``Y0`` is solved in place and returned as ``Y``.
    Returns ``(Y (F, J, 3), bridged (F,) bool, info)``: the poses (up-aligned world), the
    frames filled by the temporal term, and solver/sequence statistics.

    ``lag``: the online (causal, fixed-lag) variant: frame ``t`` is solved from frames
    ``t - overlap .. t + lag`` only (one window solve per frame, warm-started from the previous
    frame's solve; bone lengths, d̄ and the yaw filter from that window; bridged frames start
    from the last frame seen).  Its per-frame latency is ``info["latency_ms"]``.
    """
    if order not in (1, 2):
        raise InputError(f"temporal_order: expected 1 or 2 (the finite difference), got {order}")
    if not (np.isfinite(bone_weight) and bone_weight >= 0):
        raise InputError(f"bone_weight: expected a finite value >= 0 (dimensionless), got {bone_weight}")
    if window < 16 or not 0 <= overlap < window // 2:
        raise InputError(
            f"temporal_window, temporal_overlap: expected window >= 16 and 0 <= overlap < window/2, got {window}, {overlap}"
        )
    model = st.model
    if model.rooting != "self":
        raise InputError("rooting: the spatio-temporal method needs rooting 'self' (the per-frame 'at' root is AT's)")
    F, J, _ = Y0.shape
    kap = kappa(cutoff_hz, fps, order)
    sk = model.skeleton
    C = sk.C(1)  # bones x joints: +1 child, -1 parent (the hop-1 KCS matrix)
    CtC = C.T @ C
    cm = model._cm()
    st.prior_scale = float(prior_weight)  # the prior's weight in the joint solves (× λ)
    Y = Y0  # solved in place (the pipeline hands a fresh array): no second copy of the poses
    bridged = np.zeros(F, bool)
    has = np.isfinite(Y0).all(-1).any(-1)  # frames the per-frame solve could place
    info = {
        "sequences": 0,
        "windows": 0,
        "cg_steps_max": 0,
        "cg_steps_total": 0,
        "cg_unconverged": 0,  # window solves stopped by max_iter before the tolerance
        "bridged_frames": 0,
    }
    runs = split_runs(F, sequences, frame_index, what="sht: sequences")
    jobs = []
    for a, b in runs:
        idx = np.flatnonzero(has[a:b])
        if len(idx) == 0:
            continue
        a, b = a + int(idx[0]), a + int(idx[-1]) + 1  # NaN ends stay NaN
        info["sequences"] += 1
        seg = Y[a:b]
        gap = ~has[a:b]
        if gap.any():  # start the bridged frames on the line between their neighbours
            from .temporal import _fill_linear

            flat = seg.reshape(b - a, -1)
            if lag is None:
                seg[:] = _fill_linear(flat, np.isfinite(flat)).reshape(seg.shape)
            else:  # causal: hold the last frame seen
                last = np.maximum.accumulate(np.where(~gap, np.arange(b - a), 0))
                seg[:] = seg[last]
            bridged[a:b] = gap
        if lag is not None:
            Y[a:b] = _online(seg, kp[a:b], conf[a:b], st, a, int(lag), int(overlap), kap, bone_weight, C, CtC, cm,
                             order, robust, scale, kernel, tol, max_iter, float(fps), float(cutoff_hz), info)  # fmt: skip
            continue
        jobs.append((a, b))
    opts = dict(kap=kap, bone_weight=bone_weight, C=C, CtC=CtC, cm=cm, order=order, rounds=int(rounds),
                window=int(window), overlap=int(overlap), robust=robust, scale=scale, kernel=kernel, tol=tol,
                max_iter=max_iter, fps=float(fps), cutoff_hz=float(cutoff_hz))  # fmt: skip
    pool = st.pool if len(jobs) > 1 else None  # many sequences: one per thread; one: its windows in parallel
    seq_pool = None if pool is not None else st.pool
    fn = lambda ab: _offline(Y[ab[0] : ab[1]], kp[ab[0] : ab[1]], conf[ab[0] : ab[1]], st, ab[0], seq_pool, **opts)  # noqa: E731
    for (a, b), (seg, stats) in zip(jobs, pool.map(fn, jobs) if pool is not None else map(fn, jobs)):
        Y[a:b] = seg
        for k, v in stats.items():
            info[k] = max(info[k], v) if k == "cg_steps_max" else info[k] + v
    info["bridged_frames"] = int(bridged.sum())
    if "latency_ms" in info:  # online: the per-frame cost of a live update
        la = np.asarray(info.pop("latency_ms"))
        info["latency_ms"] = {
            "median": float(np.median(la)),
            "p95": float(np.percentile(la, 95)),
            "max": float(la.max()),
        }
    return Y, bridged, info


#: early rounds (all but the last) stop at this multiple of ``tol``: they only re-linearise the
#: weights, yaw, bone lengths and directions for the next round (the last round is solved to ``tol``)
EARLY_TOL_FACTOR = 100.0
#: ... and after at most this many CG steps (the first round starts from the per-frame poses,
#: whose outliers a temporal solve takes many steps to move; the next rounds go on from there)
EARLY_MAX_ITER = 20
#: sequences up to this many frames keep their views' planes between windows and rounds
#: (~3 kB per frame for 4 views of 17 joints); longer ones recompute them per window and round
PLANES_CACHE_FRAMES = 65536


def _count_solve(stats: dict, steps: int, max_iter: int) -> None:
    """One window solve into the solver statistics (``windows``, ``cg_steps_*``, ``cg_unconverged``:
    stopped by ``max_iter`` before the tolerance)."""
    stats["windows"] += 1
    stats["cg_steps_max"] = max(stats["cg_steps_max"], steps)
    stats["cg_steps_total"] += steps
    stats["cg_unconverged"] += int(steps >= max_iter)


def _offline(seg, kp, conf, st, f0, pool, *, kap, bone_weight, C, CtC, cm, order, rounds, window, overlap, robust,
             scale, kernel, tol, max_iter, fps, cutoff_hz):  # fmt: skip
    """The offline solve of one sequence ``seg (n, J, 3)`` (frames ``f0 ..`` of the call) in
    overlapping windows, ``rounds`` times; windows of a round are independent (run on ``pool``
    when given).  Returns the new poses and the solver statistics."""
    sk = st.model.skeleton
    n = len(seg)
    stats = {"windows": 0, "cg_steps_max": 0, "cg_steps_total": 0, "cg_unconverged": 0}
    J = seg.shape[1]
    # the views' planes of the whole sequence, kept for every window and round when it is short
    allp = _planes(kp, conf, st) if n <= PLANES_CACHE_FRAMES else None
    # the data curvature d̄ of this sequence (base weights; a subsample of its frames)
    step = max(1, n // 4096)
    sub = np.arange(0, n, step)
    sp = _slice_planes(allp, J, sub) if allp is not None else _planes(kp[sub], conf[sub], st)
    dbar = _median_curvature(_curvature(sp, st))
    mu = kap * dbar
    beta = float(bone_weight) * dbar
    Pp = _fixed_matrix(cm, beta, CtC, st.prior_scale)
    core = window - 2 * overlap
    spans = []
    for c0 in range(0, n, core):
        c1 = min(n, c0 + core)
        spans.append((c0, c1, max(0, c0 - overlap), min(n, c1 + overlap)))
    for rnd in range(rounds):
        L = np.nanmedian(bone_lengths(seg, sk), axis=0)  # (B,) the sequence's own lengths
        # the canonical frames of the whole sequence (filtered once, not per window)
        cs, sn = _smooth_yaw(*_ht.yaw_rotations(seg, sk)[:2], fps=fps, cutoff_hz=cutoff_hz)
        last = rnd == rounds - 1
        tol_r = tol if last else EARLY_TOL_FACTOR * tol
        iter_r = max_iter if last else min(max_iter, EARLY_MAX_ITER)

        def one(span, seg=seg, L=L, cs=cs, sn=sn, tol_r=tol_r, iter_r=iter_r):
            c0, c1, w0, w1 = span
            planes = _planes(kp[w0:w1], conf[w0:w1], st) if allp is None else _slice_planes(allp, J, slice(w0, w1))
            return _solve_span(seg[w0:w1], planes, st, f0 + w0, L, C, Pp, mu, beta, order, robust, scale, kernel,
                               tol_r, iter_r, cs[w0:w1], sn[w0:w1])  # fmt: skip

        new = seg.copy()
        for (c0, c1, w0, w1), (Zw, steps) in zip(spans, pool.map(one, spans) if pool is not None else map(one, spans)):
            new[c0:c1] = Zw[c0 - w0 : c1 - w0]
            _count_solve(stats, steps, max_iter)
        seg = new
    return seg, stats


def _online(seg, kp, conf, st, f0, lag, past, kap, bone_weight, C, CtC, cm, order, robust, scale, kernel, tol,
            max_iter, fps, cutoff_hz, info):  # fmt: skip
    """The causal fixed-lag variant of one sequence (see :func:`refine`): one window solve per
    frame, frame ``t`` from frames ``t - past .. t + lag``.  A loop over frames by nature (live
    capture delivers one frame at a time); each step is the vectorised window solve."""
    import time

    sk = st.model.skeleton
    n, J, _ = seg.shape
    planes = _planes(kp, conf, st)  # each frame's rows once (live: when the frame arrives)
    tr = _curvature(planes, st).reshape(J, n)
    cur = seg.copy()  # the running estimates (the fixed-lag smoother's iterate)
    out = seg.copy()
    lat = []
    for t in range(n):
        t0 = time.perf_counter()
        w0, w1 = max(0, t - past), min(n, t + lag + 1)
        Yw = cur[w0:w1]
        dbar = _median_curvature(tr[:, w0:w1])
        beta = float(bone_weight) * dbar
        Pp = _fixed_matrix(cm, beta, CtC, st.prior_scale)
        L = np.nanmedian(bone_lengths(Yw, sk), axis=0)
        cs, sn = _smooth_yaw(*_ht.yaw_rotations(Yw, sk)[:2], fps=fps, cutoff_hz=cutoff_hz)
        Zw, steps = _solve_span(Yw, _slice_planes(planes, J, slice(w0, w1)), st, f0 + w0, L, C, Pp, kap * dbar, beta,
                                order, robust, scale, kernel, tol, max_iter, cs, sn)  # fmt: skip
        cur[w0:w1] = Zw
        out[t] = Zw[t - w0]
        lat.append(time.perf_counter() - t0)
        _count_solve(info, steps, max_iter)
    info["lag_frames"] = lag
    info.setdefault("latency_ms", [])
    info["latency_ms"].extend(1e3 * np.asarray(lat))
    return out


def _slice_planes(planes, J, frames):
    """Frames ``frames`` (a slice or an index array) of planes computed for a whole sequence
    (joint-major ``(..., J*n)``, or a :class:`_FrameViews`)."""
    if isinstance(planes, _FrameViews):
        return planes.take(frames)
    out = []
    for a in planes:
        n = a.shape[-1] // J
        out.append(np.ascontiguousarray(a.reshape(a.shape[:-1] + (J, n))[..., frames]).reshape(a.shape[:-1] + (-1,)))
    return tuple(out)


def _solve_span(Yw, planes, st, f0, L, C, Pp, mu, beta, order, robust, scale, kernel, tol, max_iter, cs, sn):
    """One window: IRLS weights and linearisations at ``Yw (n, J, 3)`` with the window's views'
    ``planes`` (:func:`_planes`) and canonical yaw ``cs, sn (n,)``, then the solve.  Returns the
    new poses ``(n, J, 3)`` (up-aligned world) and the CG steps."""
    n, J, _ = Yw.shape
    cams = st.cams
    if isinstance(planes, _FrameViews):  # the compiled linearisation (same terms as below)
        from . import kernels as _k
        from .backends.numba import KERNEL_CODES

        A6, g3 = np.empty((6, J, n)), np.empty((3, J, n))
        _k.st_linearise(planes.x, planes.y, planes.c2, planes.valid, np.ascontiguousarray(Yw), cams.R, cams.t,
                        cams.basis, st.plan.normalization == "angle", bool(robust),
                        float(scale) if robust else 1.0, KERNEL_CODES[kernel] if robust else 0, np.ascontiguousarray(cs, dtype=float),
                        np.ascontiguousarray(sn, dtype=float), A6, g3)  # fmt: skip
    else:
        x, y, valid, c2, coef = planes
        X = _dlt.joints_to_planes(Yw)
        base = c2 * _depth_weights(Yw, valid, st)
        if robust:
            rx, ry, _ = _dlt.residual_planes(X, x, y, cams.R, cams.t)
            om = irls_weights(rx, ry, scale, kernel)
            np.copyto(om, 1.0, where=~np.isfinite(om))
            w2 = om * base
        else:
            w2 = base
        m = _dlt.normal_planes_from_coef(coef, w2, cams.basis).reshape(9, J, n)
        mz = _ht.rotate_sym_planes(m, cs, sn)
        A6, g3 = mz[:6], mz[6:9]
    rows = st.calib["row"][f0 : f0 + n]
    q3 = st.calib["qcm"][rows].reshape(n, 3, J).transpose(1, 2, 0)
    if st.prior_scale != 1.0:
        q3 = st.prior_scale * q3
    bones = Yw[:, st.model.skeleton.bones[:, 1]] - Yw[:, st.model.skeleton.bones[:, 0]]  # (n, B, 3)
    with np.errstate(all="ignore"):
        u = bones / np.linalg.norm(bones, axis=-1, keepdims=True)
    u = np.where(np.isfinite(u), u, 0.0)
    target = _ht.yaw_rotate(
        np.ascontiguousarray((u * L[None, :, None]).transpose(2, 1, 0)), cs, sn
    )  # (3, B, n) canonical
    rhs = q3 - g3 + beta * np.matmul(C.T, target)  # (J, B) @ (3, B, n)
    Z0 = _ht.yaw_rotate(np.ascontiguousarray(Yw.transpose(2, 1, 0)), cs, sn)
    Z, steps = solve_window(A6, rhs, Pp, mu, order, cs, sn, Z0, tol=tol, max_iter=max_iter, backend=st.backend)
    return _ht.yaw_rotate(Z, cs, sn, inverse=True).transpose(2, 1, 0), steps
