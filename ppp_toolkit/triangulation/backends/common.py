"""What both backends share: prepared cameras, the plan of a call, the yaw carried across chunks."""

from __future__ import annotations

import contextlib
import threading
from dataclasses import dataclass, field

import numpy as np

from .. import dlt as _dlt
from .. import holistic as _ht


class Cams:
    """A rig's arrays in mm for the pipeline: ``K (V, 3, 3)``, ``dist (V, 5)`` or None (no
    distortion at all), ``R (V, 3, 3)`` of the up-aligned world ``X' = R_up X``, ``t (V, 3)``,
    the DLT ``basis`` and the cameras themselves (for the undistortion fallback)."""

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


@dataclass
class Plan:
    """Everything a backend needs for one call, resolved by the pipeline.

    ``spec``: the method's registry entry; ``normalization``: the rows' normalisation;
    ``robust``, ``scale`` (rad), ``kernel``, ``it_at``, ``it_ht``: the IRLS schedule;
    ``irls_cg_steps``, ``tol`` (mm), ``max_iter``: the HT solver; ``model``: the
    :class:`~..holistic.HolisticModel` (None for LT/AT); ``calib``: the per-sequence prior
    right-hand sides (``qcm (S, 3J)``, ``mu0 (S, J, 3)``, ``row (F,)``); ``R_up``; the squared
    confidence gain ``conf_gain2``; ``block_frames`` (numpy blocks)."""

    cams: Cams
    spec: object
    min_views: int
    normalization: str
    robust: bool
    scale: float
    kernel: str
    it_at: int
    it_ht: int
    irls_cg_steps: int
    tol: float
    max_iter: int
    model: object | None
    calib: dict | None
    R_up: np.ndarray
    conf_gain2: float = 1.0
    block_frames: int = 1024
    stats: _ht.SolveStats = field(default_factory=_ht.SolveStats)


@dataclass
class Outputs:
    """The call's output arrays, written chunk by chunk: ``poses (F, J, 3)`` mm (world),
    ``reproj (F, V, J)`` px, ``filled (F, J)``, ``esum (2, V)`` per-camera sum and count of
    the finite reprojection errors."""

    poses: np.ndarray
    reproj: np.ndarray
    filled: np.ndarray
    esum: np.ndarray


class YawCarry:
    """Each chunk's yaw (:func:`..holistic.yaw_rotations`), carried across chunks: a chunk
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


_BLAS_LOCK = threading.Lock()
_BLAS_USERS = [0, None]  # [calls inside, the limits to restore when the last leaves]


@contextlib.contextmanager
def one_blas_thread():
    """Limit BLAS to one thread for the call: the GEMMs here are small (51×51 by ~1000
    frames), and OpenBLAS's threads make them several times slower on a busy machine.
    ``threadpoolctl`` ships with scikit-learn, a dependency.  BLAS's thread count is global to
    the process, so calls on several threads at once (the local engine's tasks) share one
    limit: the first in sets it, the last out restores it."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover
        yield
        return
    with _BLAS_LOCK:
        if _BLAS_USERS[0] == 0:
            _BLAS_USERS[1] = threadpool_limits(limits=1, user_api="blas")
        _BLAS_USERS[0] += 1
    try:
        yield
    finally:
        with _BLAS_LOCK:
            _BLAS_USERS[0] -= 1
            if _BLAS_USERS[0] == 0:
                _BLAS_USERS[1].restore_original_limits()
                _BLAS_USERS[1] = None
