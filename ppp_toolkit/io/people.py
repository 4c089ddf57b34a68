"""Multi-person 2D detections (``data_specs/people.md``): read/write, and OpenPose folders.

A people file is a predictions file with a person axis: ``keypoints2d (F, V, P, J, 2)`` px
(NaN padding: ``P`` is the most people any view has in a frame), ``confidence (F, V, P, J)``
in [0, 1], the cameras as in a predictions file, ``people: "multi"``.  Person order in a
view carries no identity.  Optional ground truth (from ``ppp simulate`` with several poses
files): ``joints3d_gt (F, G, J, 3)`` (rig units; NaN where person ``g`` is absent),
``gt_ids (G,)`` and ``gt_person (F, V, P)`` (the true person of every detection, -1 for a
false positive or an empty slot).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..cameras import unit_scale
from ..errors import InputError
from ..people import PeoplePredictions
from ..skeleton import resolve_skeleton
from ..types import (
    check_confidence,
    check_fps,
    check_world_bound,
    confidence_clipped,
    float_array,
    per_frame_labels,
)
from .formats import skeleton_entry
from .rigarrays import rig_from_arrays
from .store import get_json, get_str, read_arrays, write_arrays
from .store import provenance as make_provenance

MARKER = "multi"


def is_people_file(path) -> bool:
    """True when ``path`` is an npz/h5 file holding multi-person detections (``people: multi``)."""
    p = Path(path)
    if not p.is_file() or p.suffix.lower() not in (".npz", ".h5", ".hdf5"):
        return False
    try:
        d = read_arrays(p, keys=("people",))  # one small key: the rest of the file is not read
    except InputError:
        return False
    return get_str(d, "people", p) == MARKER if "people" in d else False


def write_people(path, p: PeoplePredictions, prov: dict | None = None) -> None:
    """Write a people file (atomic; validated first: nothing is written on error)."""
    p.validate(str(path))
    s = unit_scale("mm", p.rig.units)
    data = dict(p.rig.to_arrays())
    data.update(
        {
            "people": MARKER,
            "keypoints2d": np.asarray(p.keypoints2d, np.float64),
            "confidence": np.asarray(p.confidence, np.float64),
            "skeleton": skeleton_entry(p.skeleton),
            "joint_names": np.array(p.skeleton.joint_names),
            "fps": np.float64(p.fps),
            "frame_index": p.frame_index,
            "subject": p.subject,
            "action": p.action,
            "joints3d_gt": None if p.joints3d_gt is None else np.asarray(p.joints3d_gt, np.float64) * s,
            "gt_ids": None if p.gt_ids is None else np.asarray(p.gt_ids).astype(str),
            "gt_person": None if p.gt_person is None else np.asarray(p.gt_person, np.int32),
            "meta": p.meta or {},
            "provenance": prov if prov is not None else (p.provenance or make_provenance()),
        }
    )
    write_arrays(path, data)


def read_people(path) -> PeoplePredictions:
    """Read and validate a people file; errors name the file, the key and what was expected."""
    d = read_arrays(path)
    if get_str(d, "people", path) != MARKER:
        raise InputError(f"{path}: key 'people': expected '{MARKER}' (a multi-person detections file)")
    kp = float_array(d, "keypoints2d", (None, None, None, None, 2), path)
    F, V, P, J, _ = kp.shape
    if V < 2:
        raise InputError(f"{path}: key 'keypoints2d': need at least 2 views (cameras), got V = {V}")
    conf = float_array(d, "confidence", (F, V, P, J), path) if "confidence" in d else np.ones((F, V, P, J))
    n_clipped = confidence_clipped(conf)
    conf = check_confidence(path, conf, kp)
    kp = np.where(np.isnan(kp).any(-1)[..., None], np.nan, kp)
    rig = rig_from_arrays(d, path, V)
    units = rig.units
    sk = resolve_skeleton(get_str(d, "skeleton", path), d.get("joint_names"), source=str(path))
    if sk.n_joints != J:
        raise InputError(f"{path}: key 'keypoints2d': skeleton '{sk.name}' has {sk.n_joints} joints, got J = {J}")
    gt = None
    if "joints3d_gt" in d:
        gt = float_array(d, "joints3d_gt", (F, None, J, 3), path) * unit_scale(units, "mm")
        check_world_bound(path, "joints3d_gt", gt.reshape(-1, J, 3), sk.joint_names, units=units)
    G = None if gt is None else gt.shape[1]
    gt_ids = None
    if "gt_ids" in d:
        gt_ids = np.asarray(d["gt_ids"]).astype(str)
        if G is None or gt_ids.shape != (G,):
            raise InputError(f"{path}: key 'gt_ids': expected shape ({G},) (one id per ground-truth person)")
    gt_person = None
    if "gt_person" in d:
        gp = np.asarray(d["gt_person"])
        if gp.shape != (F, V, P) or not np.issubdtype(gp.dtype, np.integer):
            raise InputError(
                f"{path}: key 'gt_person': expected integers of shape {(F, V, P)}, got {gp.dtype} {gp.shape}"
            )
        if G is not None and (gp.min(initial=-1) < -1 or gp.max(initial=-1) >= G):
            raise InputError(f"{path}: key 'gt_person': expected values in [-1, {G - 1}]")
        gt_person = gp.astype(np.int64)
    meta = get_json(d, "meta", path, {})
    if n_clipped:
        meta = {**meta, "confidence_clipped": n_clipped}
    return PeoplePredictions(
        kp,
        conf,
        rig,
        sk,
        fps=check_fps(d, path),
        frame_index=per_frame_labels(d, "frame_index", F, path, "int"),
        subject=per_frame_labels(d, "subject", F, path, "str"),
        action=per_frame_labels(d, "action", F, path, "str"),
        joints3d_gt=gt,
        gt_ids=gt_ids,
        gt_person=gt_person,
        meta=meta,
        provenance=get_json(d, "provenance", path, {}),
    )


def read_openpose_multi(dirs, rig, keypoints="body25b", skeleton="h36m17", min_confidence=0.0, fps=30.0):
    """OpenPose JSON folders (one per camera, any number of people per file) -> :class:`PeoplePredictions`
    (every person of every view kept, mapped onto ``skeleton`` point by point)."""
    from .openpose import read_people_folders

    r = read_people_folders(dirs, rig, keypoints, skeleton, min_confidence, fps)
    kp, conf = r.layout.map(r.people, r.scores, skeleton)
    meta = {"source": "openpose-json", "layout": r.layout.name, "frame_rule": r.rule, "files_read": int(r.n_files)}
    if r.stats.get("confidence_clipped"):
        meta["confidence_clipped"] = r.stats["confidence_clipped"]
    prov = make_provenance(
        inputs=[*r.cam_dirs, *([r.rig_path] if r.rig_path else [])],
        params={
            "keypoints": r.layout.name,
            "skeleton": r.skeleton.name,
            "min_confidence": float(min_confidence),
            "fps": fps,
        },
    )
    return PeoplePredictions(
        kp, conf, r.rig, r.skeleton, fps=float(fps), frame_index=r.frames, meta=meta, provenance=prov
    )
