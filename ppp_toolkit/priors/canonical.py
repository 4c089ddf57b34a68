"""Orientation normalisation: the canonical body frame used by every prior.

Canonical frame (right-handed, millimetres, origin at the root joint):

- ``z`` = the world's *up* direction (``up``, default ``+z``; for a rig whose world is
  not z-up pass the up vector or estimate it with :func:`estimate_up`);
- ``x`` = the body's left-to-right direction projected on the ground plane: the sum of
  ``right_hip - left_hip`` and ``right_shoulder - left_shoulder`` (the skeleton's
  ``frame`` roles), so a noisy hip pair alone does not flip the yaw;
- ``y = z × x`` = the facing direction (forward).

Only the yaw about ``up`` is removed, so the prior still sees body lean.  The rotation
``R (F, 3, 3)`` has the canonical axes as rows: ``x_canon = R @ (x - x_root)``, i.e.
``canon = (X - X_root) @ R.transpose(0, 2, 1)`` on ``(F, J, 3)`` arrays.
Frames where the across-body vector is undefined (NaN joints or vertical) get NaN rows.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..skeleton import Skeleton
from ..up import estimate_up  # noqa: F401  (the pose-based up lives in ppp_toolkit.up)


def _unit_up(up) -> np.ndarray:
    z = np.asarray(up, dtype=float).reshape(-1)
    n = float(np.linalg.norm(z)) if z.shape == (3,) else 0.0
    if z.shape != (3,) or not np.isfinite(n) or n < 1e-12:
        raise InputError(f"up: expected a non-zero, finite 3-vector, got {np.asarray(up).tolist()}")
    return z / n


def _poses(joints3d, skeleton: Skeleton) -> np.ndarray:
    X = np.asarray(joints3d, dtype=float)
    if X.ndim != 3 or X.shape[1:] != (skeleton.n_joints, 3):
        raise InputError(
            f"expected poses (F, {skeleton.n_joints}, 3) for skeleton '{skeleton.name}', got shape {X.shape}"
        )
    return X


def canonical_rotations(joints3d: np.ndarray, skeleton: Skeleton, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """World -> canonical rotations ``(F, 3, 3)`` for poses ``(F, J, 3)`` (see module doc)."""
    X = _poses(joints3d, skeleton)
    z = _unit_up(up)
    across = (X[:, skeleton.fid("right_hip")] - X[:, skeleton.fid("left_hip")]) + (
        X[:, skeleton.fid("right_shoulder")] - X[:, skeleton.fid("left_shoulder")]
    )
    across = across - (across @ z)[:, None] * z
    n = np.linalg.norm(across, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = across / n
    x = np.where(n > 1e-9, x, np.nan)
    y = np.cross(np.broadcast_to(z, x.shape), x)
    zz = np.broadcast_to(z, x.shape)
    return np.stack([x, y, zz], axis=1)


def to_canonical(joints3d: np.ndarray, skeleton: Skeleton, up=(0.0, 0.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """Root-relative, yaw-normalised poses ``(F, J, 3)`` and the rotations ``(F, 3, 3)``."""
    joints3d = _poses(joints3d, skeleton)
    R = canonical_rotations(joints3d, skeleton, up)
    rel = joints3d - joints3d[:, skeleton.root : skeleton.root + 1]
    return np.einsum("fij,fkj->fki", R, rel), R
