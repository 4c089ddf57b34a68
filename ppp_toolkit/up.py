"""World up: the one place for the rules that say which way is up.

- :func:`parse_up`: a user's ``'z'``, ``'-y'``, ``'a,b,c'`` or ``'auto'``;
- :func:`camera_up`: the mean image-up direction ``-R_v[1]`` of a rig's cameras (real rigs
  mount cameras upright, roll ~ 0, so this is gravity even when the subject leans);
- :func:`rig_up` (strict, for triangulation): that direction snapped to a coordinate axis,
  or None when the cameras do not agree on one;
- :func:`estimate_rig_up` (lenient, for placing simulated poses): the same, but the unsnapped
  mean when no axis is near and +z for a degenerate rig;
- :func:`estimate_up`: from poses (median pelvis -> thorax direction), when no rig says.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import InputError

AXES = {
    "x": (1, 0, 0),
    "y": (0, 1, 0),
    "z": (0, 0, 1),
    "-x": (-1, 0, 0),
    "-y": (0, -1, 0),
    "-z": (0, 0, -1),
    "+x": (1, 0, 0),
    "+y": (0, 1, 0),
    "+z": (0, 0, 1),
}
#: the cameras agree on the world up when the mean of their image-up directions has at
#: least this length (1 = all parallel; 0.5 = spread by ~60° on average) ...
RIG_UP_MIN_AGREEMENT = 0.5
#: ... and lies within this angle of a coordinate axis
RIG_UP_SNAP_DEG = 30.0
#: a pose-based up within this angle of an axis is snapped to it
POSE_UP_SNAP_DEG = 20.0


def parse_up(up, what: str = "up") -> np.ndarray | None:
    """``'z'``/``'-y'``/... or a 3-vector -> unit ``(3,)``; ``None``/``'auto'`` -> None."""
    if up is None or (isinstance(up, str) and up.strip().lower() == "auto"):
        return None
    if isinstance(up, str):
        key = up.strip().lower()
        if key in AXES:
            return np.array(AXES[key], float)
        try:
            up = [float(x) for x in key.split(",")]
        except ValueError:
            raise InputError(f"{what}: expected x, y, z, -x, -y, -z, auto or 'a,b,c', got '{up}'") from None
    v = np.asarray(up, float).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        raise InputError(f"{what}: expected a non-zero 3-vector, got {up!r}")
    return v / np.linalg.norm(v)


def _snap(m: np.ndarray, snap_deg: float) -> np.ndarray | None:
    """The coordinate axis within ``snap_deg`` of the unit vector ``m``, or None."""
    k = int(np.argmax(np.abs(m)))
    if abs(m[k]) > math.cos(math.radians(snap_deg)):
        s = np.zeros(3)
        s[k] = np.sign(m[k])
        return s
    return None


def camera_up(rig) -> tuple[np.ndarray, float]:
    """Mean of the cameras' image-up directions ``-R_v[1]`` (world frame): ``(unit (3,), length)``
    (the length in [0, 1] says how well they agree; the unit vector is NaN when it is 0)."""
    m = np.mean([-np.asarray(c.R, float)[1] for c in rig.cameras], axis=0)
    n = float(np.linalg.norm(m))
    with np.errstate(all="ignore"):
        return m / n, n


def rig_up(rig) -> np.ndarray | None:
    """The world up ``(3,)`` from the cameras, snapped to a coordinate axis, or None when they
    do not agree on one (mean length < :data:`RIG_UP_MIN_AGREEMENT` or no axis within
    :data:`RIG_UP_SNAP_DEG`)."""
    m, n = camera_up(rig)
    if not np.isfinite(n) or n < RIG_UP_MIN_AGREEMENT:
        return None
    return _snap(m, RIG_UP_SNAP_DEG)


def estimate_rig_up(rig, snap_deg: float = RIG_UP_SNAP_DEG) -> np.ndarray:
    """World up ``(3,)`` from the cameras for placing poses: the mean image-up direction,
    axis-snapped within ``snap_deg``, else unsnapped; +z when the mean vanishes."""
    m, n = camera_up(rig)
    if not n >= 1e-9:
        return np.array([0.0, 0.0, 1.0])
    s = _snap(m, snap_deg)
    return m if s is None else s


def estimate_up(joints3d: np.ndarray, skeleton) -> np.ndarray:
    """Estimate the world up vector ``(3,)`` from poses ``(F, J, 3)``.

    The normalised median over frames of ``upper - lower`` (thorax - pelvis for h36m17),
    snapped to the nearest coordinate axis when within :data:`POSE_UP_SNAP_DEG` of it (rigs
    are usually axis aligned; snapping keeps the prior's frame exact there); +z when no
    frame has both joints.
    """
    X = np.asarray(joints3d, float)
    if X.ndim != 3 or X.shape[1:] != (skeleton.n_joints, 3):
        raise InputError(
            f"expected poses (F, {skeleton.n_joints}, 3) for skeleton '{skeleton.name}', got shape {X.shape}"
        )
    lo, hi = skeleton.fid("lower"), skeleton.fid("upper")
    v = X[:, hi] - X[:, lo]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = v / n
    u = u[np.isfinite(u).all(-1)]
    if len(u) == 0:
        return np.array([0.0, 0.0, 1.0])
    m = np.median(u, axis=0)
    m = m / np.linalg.norm(m)
    s = _snap(m, POSE_UP_SNAP_DEG)
    return m if s is None else s
