"""Poses files (3D) and predictions files (2D, the input of ``triangulate``): reading and writing.

The types themselves (:class:`~ppp_toolkit.types.Poses`, :class:`~ppp_toolkit.types.Predictions`
and their validation) live in :mod:`ppp_toolkit.types` and are re-exported here.

Keys, shapes and units are documented in ``data_specs/poses.md`` and
``data_specs/predictions.md``.  Reading validates everything and raises
:class:`~ppp_toolkit.errors.InputError` naming the file, the key, the expected and the
actual shape / dtype / unit.  Inside the library 3D data are in millimetres.
"""

from __future__ import annotations

import numpy as np

from ..cameras import unit_scale
from ..errors import InputError
from ..skeleton import Skeleton, load_skeleton, resolve_skeleton

# the domain types live in ppp_toolkit.types; re-exported here for backward compatibility
from ..types import (  # noqa: F401  (Poses ... validate_predictions re-exported)
    Poses,
    Predictions,
    check_confidence,
    check_fps,
    check_points,
    check_world_bound,
    confidence_clipped,
    float_array,
    missing_keypoints,
    nan_min_max,
    per_frame_labels,
    validate_poses,
    validate_predictions,
)
from .rigarrays import rig_from_arrays
from .store import get_json, get_str, read_arrays, write_arrays
from .store import provenance as make_provenance

POSES_UNITS = ("mm", "m")


def skeleton_entry(sk: Skeleton) -> str:
    """The ``skeleton`` entry of a file: the built-in name, or the skeleton as JSON."""
    from ..skeleton import BUILTIN_SKELETONS

    if sk.name in BUILTIN_SKELETONS and sk.same_as(load_skeleton(sk.name)):
        return sk.name
    return sk.to_json()


def _to_mm(a: np.ndarray, units: str) -> np.ndarray:
    """``a`` in millimetres, scaled in place (``a`` is a fresh array from the file)."""
    s = unit_scale(units, "mm")
    if s != 1.0:
        a *= s
    return a


def write_poses(path, poses: Poses, units: str = "mm", prov: dict | None = None) -> None:
    """Write a poses file (atomic).  ``units`` of the written ``joints3d``: 'mm' or 'm'.

    Validates first (shape ``(F, J, 3)`` with ``J`` = the skeleton's joints, no inf,
    per-frame labels of length ``F``, ``fps > 0``); nothing is written on error.
    """
    if units not in POSES_UNITS:
        raise InputError(f"{path}: units must be one of {POSES_UNITS}, got '{units}'")
    validate_poses(poses, path)
    s = unit_scale("mm", units)
    data = {
        "joints3d": np.asarray(poses.joints3d, dtype=np.float64) * s,
        "units": units,
        "skeleton": skeleton_entry(poses.skeleton),
        "joint_names": np.array(poses.skeleton.joint_names),
        "fps": np.float64(poses.fps),
        "subject": poses.subject,
        "action": poses.action,
        "frame_index": poses.frame_index,
        "meta": poses.meta or {},
        "provenance": prov if prov is not None else (poses.provenance or make_provenance()),
    }
    for k, v in poses.extra.items():
        if k in data:
            raise InputError(f"{path}: extra key '{k}' clashes with a standard key")
        data[k] = v
    write_arrays(path, data)


def read_poses(path, skeleton: Skeleton | None = None) -> Poses:
    """Read and validate a poses file; returns millimetres."""
    return poses_from_arrays(read_arrays(path), path, skeleton)


def poses_from_arrays(d: dict, path, skeleton: Skeleton | None = None) -> Poses:
    """:func:`read_poses` on arrays already read (``d``: key -> array; e.g. a frame range of an
    h5 file, :mod:`ppp_toolkit.stream`); ``path`` names them in messages."""
    j = float_array(d, "joints3d", (None, None, 3), path)
    F, J, _ = j.shape
    units = get_str(d, "units", path)
    if units is None:
        raise InputError(f"{path}: missing key 'units' (expected 'mm' or 'm')")
    if units not in POSES_UNITS:
        raise InputError(f"{path}: key 'units': expected 'mm' or 'm', got '{units}'")
    sk = resolve_skeleton(get_str(d, "skeleton", path), d.get("joint_names"), source=str(path))
    if sk.n_joints != J:
        raise InputError(f"{path}: key 'joints3d': skeleton '{sk.name}' has {sk.n_joints} joints, got J = {J}")
    if skeleton is not None and not skeleton.same_as(sk):
        raise InputError(f"{path}: skeleton '{sk.name}' differs from the expected '{skeleton.name}'")
    fps = check_fps(d, path)
    j = _to_mm(j, units)
    check_world_bound(path, "joints3d", j, sk.joint_names, units=units)
    standard = {
        "joints3d",
        "units",
        "skeleton",
        "joint_names",
        "fps",
        "subject",
        "action",
        "frame_index",
        "meta",
        "provenance",
    }
    extra = {k: v for k, v in d.items() if k not in standard}
    return Poses(
        j,
        sk,
        fps,
        per_frame_labels(d, "subject", F, path, "str"),
        per_frame_labels(d, "action", F, path, "str"),
        per_frame_labels(d, "frame_index", F, path, "int"),
        extra,
        get_json(d, "meta", path, {}),
        get_json(d, "provenance", path, {}),
    )


def write_predictions(path, p: Predictions, prov: dict | None = None) -> None:
    """Write a predictions file (atomic).  ``joints3d_gt`` is written in the rig's units.

    Validates first (as :func:`read_predictions` would); nothing is written on error.
    """
    conf = validate_predictions(p, path)
    s = unit_scale("mm", p.rig.units)
    data = dict(p.rig.to_arrays())
    data.update(
        {
            "keypoints2d": np.asarray(p.keypoints2d, dtype=np.float64),
            "confidence": conf,
            "skeleton": skeleton_entry(p.skeleton),
            "joint_names": np.array(p.skeleton.joint_names),
            "fps": np.float64(p.fps),
            "joints3d_gt": None if p.joints3d_gt is None else np.asarray(p.joints3d_gt, dtype=np.float64) * s,
            "keypoints2d_gt": p.keypoints2d_gt,
            "subject": p.subject,
            "action": p.action,
            "frame_index": p.frame_index,
            "meta": p.meta or {},
            "provenance": prov if prov is not None else (p.provenance or make_provenance()),
        }
    )
    for k, v in p.extra.items():
        if k in data:
            raise InputError(f"{path}: extra key '{k}' clashes with a standard key")
        data[k] = v
    write_arrays(path, data)


def read_predictions(path) -> Predictions:
    """Read and validate a predictions file (see ``data_specs/predictions.md``)."""
    return predictions_from_arrays(read_arrays(path), path)


#: the keys :func:`read_ground_truth` reads of a predictions file (the 2D keys are not)
GROUND_TRUTH_KEYS = (
    "joints3d_gt",
    "K",
    "R",
    "t",
    "dist",
    "image_size",
    "camera_names",
    "units",
    "skeleton",
    "joint_names",
    "fps",
    "subject",
    "action",
    "frame_index",
    "meta",
    "provenance",
)


def no_ground_truth(path) -> InputError:
    """The error for a predictions file given as ground truth without ``joints3d_gt``."""
    return InputError(
        f"{path}: a predictions file without key 'joints3d_gt'; give a poses file or the output of `ppp simulate`"
    )


def read_ground_truth(path) -> Poses:
    """The ground truth of a predictions file (the output of ``ppp simulate``): its
    ``joints3d_gt (F, J, 3)`` in mm as :class:`Poses`, with the labels, frame indices and frame
    rate, validated as :func:`read_predictions` validates them (the rig for its units).  The 2D
    keys (``keypoints2d``, ``confidence``, ``keypoints2d_gt``) are not read: scoring against the
    file does not use them."""
    return ground_truth_from_arrays(read_arrays(path, keys=list(GROUND_TRUTH_KEYS)), path)


def ground_truth_from_arrays(d: dict, path) -> Poses:
    """:func:`read_ground_truth` on arrays already read (``d``: key -> array, e.g. a frame range
    of an h5 file); ``path`` names them in messages."""
    if "joints3d_gt" not in d:
        raise no_ground_truth(path)
    gt = float_array(d, "joints3d_gt", (None, None, 3), path)
    F, J, _ = gt.shape
    V = int(np.shape(d["K"])[0]) if "K" in d and np.ndim(d["K"]) == 3 else 0
    rig = rig_from_arrays(d, path, V, what="K")
    sk = resolve_skeleton(get_str(d, "skeleton", path), d.get("joint_names"), source=str(path))
    if sk.n_joints != J:
        raise InputError(f"{path}: key 'joints3d_gt': skeleton '{sk.name}' has {sk.n_joints} joints, got J = {J}")
    gt3 = _to_mm(gt, rig.units)
    check_world_bound(path, "joints3d_gt", gt3, sk.joint_names, units=rig.units)
    return Poses(
        gt3,
        sk,
        check_fps(d, path),
        per_frame_labels(d, "subject", F, path, "str"),
        per_frame_labels(d, "action", F, path, "str"),
        per_frame_labels(d, "frame_index", F, path, "int"),
        meta=get_json(d, "meta", path, {}),
        provenance=get_json(d, "provenance", path, {}),
    )


def predictions_from_arrays(d: dict, path, compiled: bool = False) -> Predictions:
    """:func:`read_predictions` on arrays already read (``d``: key -> array; e.g. a frame range
    of an h5 file, :mod:`ppp_toolkit.stream`); ``path`` names them in messages.  ``compiled``:
    the points' checks by the numba twin (:func:`~ppp_toolkit.types.check_points`; the same
    result)."""
    kp = float_array(d, "keypoints2d", (None, None, None, 2), path, check_values=False)  # values: check_points
    F, V, J, _ = kp.shape
    if V < 2:
        raise InputError(f"{path}: key 'keypoints2d': need at least 2 views (cameras), got V = {V}")
    conf = float_array(d, "confidence", (F, V, J), path, check_values=False) if "confidence" in d else None
    # kp and conf are fresh arrays of this read (or float64 copies of them): fixed in place
    kp, conf, n_clipped = check_points(path, kp, conf, compiled)
    rig = rig_from_arrays(d, path, V)
    units = rig.units
    sk = resolve_skeleton(get_str(d, "skeleton", path), d.get("joint_names"), source=str(path))
    if sk.n_joints != J:
        raise InputError(f"{path}: key 'keypoints2d': skeleton '{sk.name}' has {sk.n_joints} joints, got J = {J}")
    gt3 = None
    if "joints3d_gt" in d:
        r3: list = []  # its range, from the infinity check (a positive scale keeps the order)
        gt3 = _to_mm(float_array(d, "joints3d_gt", (F, J, 3), path, value_range=r3), units)
        s3 = unit_scale(units, "mm")
        check_world_bound(path, "joints3d_gt", gt3, sk.joint_names, units=units, value_range=(r3[0] * s3, r3[1] * s3))
    meta = get_json(d, "meta", path, {})
    if n_clipped:
        meta = {**meta, "confidence_clipped": n_clipped}
    gt2 = float_array(d, "keypoints2d_gt", (F, V, J, 2), path) if "keypoints2d_gt" in d else None
    standard = {"keypoints2d", "confidence", "keypoints2d_gt", *GROUND_TRUTH_KEYS}
    extra = {k: v for k, v in d.items() if k not in standard}
    return Predictions(
        kp,
        conf,
        rig,
        sk,
        gt3,
        gt2,
        per_frame_labels(d, "subject", F, path, "str"),
        per_frame_labels(d, "action", F, path, "str"),
        per_frame_labels(d, "frame_index", F, path, "int"),
        check_fps(d, path),
        extra,
        meta,
        get_json(d, "provenance", path, {}),
    )
