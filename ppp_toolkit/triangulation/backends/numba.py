"""The numba backend: the pipeline on the compiled kernels of :mod:`..kernels` (all cores).

The kernels are serial and release the GIL; :meth:`NumbaBackend._par` runs them on slices of
frames in a thread pool (slices cut at multiples of the 64-frame HT group, so the result does
not depend on the number of threads).  :func:`kernel_pool` makes the pool for one call.
"""

from __future__ import annotations

import contextlib
import os
import threading
import time

import numpy as np

from ...errors import MissingDependencyError
from .. import dlt as _dlt
from .. import holistic as _ht
from .common import Outputs, Plan, YawCarry

#: the robust kernels' codes in :mod:`..kernels`
KERNEL_CODES = {"cauchy": 0, "huber": 1}
#: per thread: the work arrays of the last backend :func:`thread_scratch` lent them to
_THREAD_SCRATCH = threading.local()


@contextlib.contextmanager
def thread_scratch(backend):
    """Lend this thread's kept work arrays (:meth:`NumbaBackend._scratch`) to ``backend`` for
    the block, and keep its own (the larger, or of other views x joints) after it: a streamed
    command's tasks run one backend each, and without this each task's work arrays (~65 MB at
    20k frames, 4 views) were fresh memory, faulted in again.  Taken, not shared: a backend
    made inside the block allocates its own.  Every work array is written before it is read."""
    backend._buf = getattr(_THREAD_SCRATCH, "buf", None)
    _THREAD_SCRATCH.buf = None
    try:
        yield backend
    finally:
        _THREAD_SCRATCH.buf = getattr(backend, "_buf", None)


#: the compiled backend gives each thread slices of at least this many frames
MIN_FRAMES_PER_SLICE = 256
#: frames per block of :meth:`NumbaBackend.reproject` (the spatio-temporal stage's final errors)
REPROJECT_BLOCK = 65536


def available_cores() -> int:
    """CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):  # pragma: no cover - macOS / Windows
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def kernel_pool(backend: str, threads: int):
    """A thread pool for the compiled kernels (None for one thread or the numpy backend);
    yields ``(pool, n_threads)``."""
    if backend != "numba":
        yield None, 1
        return
    import importlib.util

    if importlib.util.find_spec("numba") is None:  # a declared dependency; only a broken install lands here
        raise MissingDependencyError(
            "backend numba: numba is not installed; reinstall ppp_toolkit or use --backend numpy"
        )
    n = available_cores() if threads == 0 else threads
    if n == 1:
        yield None, 1
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max_workers=n, thread_name_prefix="ppp-triangulate") as pool:
        yield pool, n


class NumbaBackend:
    """The pipeline on the compiled kernels of :mod:`..kernels`, a chunk at a time.

    Same steps as :class:`.numpy.NumpyBackend` (undistortion with the camera's own method for
    the points that do not converge, AT, the chunk's yaw with borrowing across chunks, HT,
    reprojection errors), on the natural ``(F, V, J)`` layout; slices of frames run on a
    thread pool (``pool``, ``n_threads``)."""

    def __init__(self, plan: Plan, yaw: YawCarry, pool=None, n_threads: int = 1):
        from .. import kernels as _k

        p = plan
        cams, model, calib, R_up = p.cams, p.model, p.calib, p.R_up
        self.k = _k
        self.p = p
        self.pool = pool
        self.n_threads = int(n_threads)
        self.cams = cams
        self.use_conf = p.spec.uses_confidence
        self.angle = p.normalization == "angle"
        self.min_views = int(p.min_views)
        self.n_irls = int(p.it_at) if p.robust else 0
        self.n_solves = 1 + (int(p.it_ht) if p.robust else 0)
        self.scale = float(p.scale)
        self.kernel = KERNEL_CODES[p.kernel]
        self.tol = float(p.tol)
        self.max_iter = int(p.max_iter)
        self.cg_steps = int(p.irls_cg_steps)  # 0: to tolerance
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
            self.qtab = np.ascontiguousarray(calib["qcm"], dtype=float)  # (S, 3J)
            self.Proot = np.ascontiguousarray(cm["Proot"].reshape(3 * J, 3))
            self.mu0tab = np.ascontiguousarray(calib["mu0"], dtype=float)  # (S, J, 3)
            self.row = np.ascontiguousarray(calib["row"], dtype=np.int64)  # (F,)
        self.yaw = yaw
        self.conf_gain = float(np.sqrt(p.conf_gain2))  # confidences are multiplied by this (HT's data-term scale)
        self.nfail = 0
        self.t_at = 0.0
        self.t_ht = 0.0

    def _scratch(self, Fc, V, J):
        """The per-chunk work arrays, allocated once for the largest chunk and reused (a fresh
        allocation of this size is fresh memory every chunk: ~60 MB of page faults per 20k
        frames); views of the first ``Fc`` frames (contiguous).  A streamed command's tasks (one
        backend each) borrow them from the one before on their thread: :func:`thread_scratch`."""
        buf = getattr(self, "_buf", None)
        if buf is None or buf[0].shape[0] < Fc or buf[0].shape[1:] != (V, J):
            f = lambda *shape: np.empty(shape)  # noqa: E731
            b = lambda *shape: np.empty(shape, np.bool_)  # noqa: E731
            self._buf = (
                f(Fc, V, J),
                f(Fc, V, J),
                b(Fc, V, J),
                f(Fc, J, 3),
                f(Fc, V, J),
                f(Fc, V, J),
                b(Fc, V, J),
                b(Fc, J),
                f(Fc, J, 3),
                b(Fc),
                np.empty(Fc, np.int64),
                b(Fc),
                f(Fc, 2, V),
            )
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

    def undistorted(self, kp, parallel: bool = True):
        """Normalised undistorted points ``x, y (F, V, J)`` of pixels ``kp (F, V, J, 2)`` (the
        chunk's undistortion, for the spatio-temporal stage; NaN stays NaN).  ``parallel=False``
        from inside a task of the pool itself (a nested wait on the same pool would deadlock)."""
        kp = np.ascontiguousarray(kp, dtype=float)
        F, V, J, _ = kp.shape
        x, y, failed = np.empty((F, V, J)), np.empty((F, V, J)), np.empty((F, V, J), np.bool_)
        self._undistort_into(kp, x, y, failed, parallel)
        return x, y

    def _undistort_into(self, kp, x, y, failed, parallel: bool = True) -> None:
        """The compiled undistortion of ``kp (F, V, J, 2)`` (contiguous) into ``x, y, failed
        (F, V, J)``; the points it flags go to the camera's own method."""
        k = self.k
        tol_u = k.UNDISTORT_RESIDUAL
        fn = lambda a, b: k.undistort(kp[a:b], self.K, self.dist, self.has_dist, tol_u, x[a:b], y[a:b], failed[a:b])  # noqa: E731
        if parallel:
            self._par(len(kp), fn)
        else:
            fn(0, len(kp))
        if failed.any():
            self.nfail += _fix_failed_fvj(x, y, failed, kp, self.cams.cameras)

    def reproject(self, Y, kp, where, poses, reproj, esum) -> None:
        """Poses ``Y (F, J, 3)`` of the up-aligned world into ``poses`` (the rig's world) and
        their reprojection errors at ``where (F, V, J)`` into ``reproj`` (ideal pixels, as
        :meth:`chunk` reports them); ``esum (2, V)`` receives the per-camera sums and counts."""
        k = self.k
        F, V = kp.shape[:2]
        esum[:] = 0.0
        for c0 in range(0, F, REPROJECT_BLOCK):  # blocks of frames: working memory independent of F
            c1 = min(F, c0 + REPROJECT_BLOCK)
            x, y = self.undistorted(kp[c0:c1])
            valid = np.ascontiguousarray(where[c0:c1] & np.isfinite(x) & np.isfinite(y))
            Yb = np.ascontiguousarray(Y[c0:c1], dtype=float)
            es = np.empty((c1 - c0, 2, V))
            pb, rb = poses[c0:c1], reproj[c0:c1]
            self._par(c1 - c0, lambda a, b: k.finish(Yb[a:b], x[a:b], y[a:b], valid[a:b], self.R, self.t, self.K,
                                                     self.R_up, self.rotate, pb[a:b], rb[a:b], es[a:b]))  # fmt: skip
            esum += es.sum(0)

    def chunk(self, kp, conf, out: Outputs, c0: int) -> None:
        """Triangulate frames ``c0 : c0 + len(kp)`` of the call (``kp (Fc, V, J, 2)``,
        ``conf (Fc, V, J)``) into ``out``."""
        k = self.k
        ta = time.perf_counter()
        poses = out.poses[c0 : c0 + len(kp)]
        reproj = out.reproj[c0 : c0 + len(kp)]
        kp = np.ascontiguousarray(kp, dtype=float)
        conf = np.ascontiguousarray(conf, dtype=float)
        if self.conf_gain != 1.0:
            conf = conf * self.conf_gain
        Fc, V, J, _ = kp.shape
        x, y, failed, X, w2, base, valid, usable, Y, used, iters, dense, es = self._scratch(Fc, V, J)
        self._undistort_into(kp, x, y, failed)
        self._par(
            Fc,
            lambda a, b: k.algebraic(
                x[a:b],
                y[a:b],
                conf[a:b],
                self.use_conf,
                self.min_views,
                self.R,
                self.t,
                self.basis,
                self.angle,
                self.n_irls,
                self.scale,
                self.kernel,
                _dlt.SINGULAR_RTOL,
                X[a:b],
                w2[a:b],
                base[a:b],
                valid[a:b],
                usable[a:b],
            ),
        )
        self.t_at += time.perf_counter() - ta
        if self.model is not None:
            th = time.perf_counter()
            cs, sn = self.yaw(X)
            cs = np.ascontiguousarray(cs, dtype=float)
            sn = np.ascontiguousarray(sn, dtype=float)
            at_root = self.model.rooting == "at"
            root = self.model.skeleton.root
            row = self.row[c0 : c0 + Fc]
            self._par(
                Fc,
                lambda a, b: k.holistic(
                    x[a:b],
                    y[a:b],
                    w2[a:b],
                    base[a:b],
                    X[a:b],
                    cs[a:b],
                    sn[a:b],
                    self.P,
                    self.Pblk,
                    self.qtab,
                    self.Proot,
                    at_root,
                    root,
                    self.mu0tab,
                    row[a:b],
                    self.R,
                    self.t,
                    self.basis,
                    self.n_solves,
                    self.cg_steps,
                    self.tol,
                    self.max_iter,
                    self.scale,
                    self.kernel,
                    Y[a:b],
                    used[a:b],
                    iters[a:b],
                    dense[a:b],
                ),
            )
            stats = self.p.stats
            stats.iterations = max(stats.iterations, int(iters.max(initial=0)))
            stats.dense_frames += int(dense.sum())
            out.filled[c0 : c0 + Fc] = ~usable & used[:, None]
            X = Y
            self.t_ht += time.perf_counter() - th
        self._par(
            Fc,
            lambda a, b: k.finish(
                X[a:b],
                x[a:b],
                y[a:b],
                valid[a:b],
                self.R,
                self.t,
                self.K,
                self.R_up,
                self.rotate,
                poses[a:b],
                reproj[a:b],
                es[a:b],
            ),
        )
        out.esum += es.sum(0)


def _fix_failed_fvj(x, y, failed, kp, cameras) -> int:
    """Redo the points flagged by :func:`.kernels.undistort` (``(F, V, J)`` layout) with the camera's own method."""
    n = int(failed.sum())
    for c in np.nonzero(failed.any(axis=(0, 2)))[0]:
        sel = failed[:, c, :]
        x[:, c, :][sel], y[:, c, :][sel] = _dlt.camera_normalized(cameras[c], kp[:, c, :, :][sel])
    return n
