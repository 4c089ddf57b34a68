"""Several people at once: the multi-person detections type and the reconstruction of tracks.

``reconstruct_people`` runs, on :class:`PeoplePredictions` (every person of every view, no
identity):

1. **association per frame** (:func:`ppp_toolkit.association.associate`): the 2D people of
   all views are grouped into 3D people;
2. **tracking** (:func:`ppp_toolkit.association.track`): groups are linked over frames into
   tracks with persistent ids;
3. **per-person HT**: every track is one sequence (subject label ``person_<id>``) of one
   :class:`~ppp_toolkit.types.Predictions` handed to :func:`ppp_toolkit.triangulation.triangulate`,
   so each person gets its own self-calibrated prior (the toolkit's sequence rule) and, with
   ``method="sht"``, its own temporal solve.

The result is a :class:`~ppp_toolkit.types.Poses` with one row per (person, frame), rows
sorted by person then frame, ``subject = person_<id>``, ``frame_index``, and extra arrays
``person (R,)``, ``n_views (R, J)``, ``reproj_error (R, V, J)``, ``filled (R, J)``;
``meta["people"]`` has the per-track summary and the number of people per frame.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cameras import Rig
from .errors import InputError
from .skeleton import Skeleton
from .types import Poses, Predictions, check_array, check_confidence, check_fps


@dataclass
class PeoplePredictions:
    """Multi-person 2D detections: ``keypoints2d (F, V, P, J, 2)`` px (NaN padding; person order
    in a view carries no identity), ``confidence (F, V, P, J)`` in [0, 1], the rig, the skeleton.

    Ground truth (simulation): ``joints3d_gt (F, G, J, 3)`` mm (NaN where a person is absent),
    ``gt_ids (G,)``, ``gt_person (F, V, P)`` (the true person of each detection; -1 = none).
    """

    keypoints2d: np.ndarray
    confidence: np.ndarray
    rig: Rig
    skeleton: Skeleton
    fps: float = 30.0
    frame_index: np.ndarray | None = None
    subject: np.ndarray | None = None
    action: np.ndarray | None = None
    joints3d_gt: np.ndarray | None = None
    gt_ids: np.ndarray | None = None
    gt_person: np.ndarray | None = None
    meta: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.keypoints2d.shape[0]

    def validate(self, path="<people>") -> None:
        kp = check_array(path, "keypoints2d", self.keypoints2d, (None, None, None, None, 2))
        F, V, P, J, _ = kp.shape
        if len(self.rig) != V:
            raise InputError(f"{path}: key 'K': rig has {len(self.rig)} cameras but keypoints2d has V = {V} views")
        if self.skeleton.n_joints != J:
            raise InputError(
                f"{path}: key 'keypoints2d': skeleton '{self.skeleton.name}' has {self.skeleton.n_joints} joints, got J = {J}"
            )
        check_confidence(path, check_array(path, "confidence", self.confidence, (F, V, P, J)), kp)
        check_fps({"fps": np.float64(self.fps)}, path)
        if self.joints3d_gt is not None:
            check_array(path, "joints3d_gt", self.joints3d_gt, (F, None, J, 3))
        if self.gt_person is not None and np.shape(self.gt_person) != (F, V, P):
            raise InputError(f"{path}: key 'gt_person': expected shape {(F, V, P)}, got {np.shape(self.gt_person)}")


def reconstruct_people(
    people: PeoplePredictions,
    prior=None,
    *,
    config=None,
    association=None,
    tracking=None,
    **options,
):
    """Association + tracking + per-person triangulation (module doc).

    ``config`` / ``**options``: the :class:`~ppp_toolkit.triangulation.TriangulationConfig`
    of the per-person solve (default HT); ``association`` / ``tracking``: the parameter
    objects of :mod:`ppp_toolkit.association` (None = defaults).  Returns
    ``(poses, result, info)``: the tracks' :class:`Poses` (rows = (person, frame)), the
    :class:`~ppp_toolkit.triangulation.pipeline.TriangulationResult` of the stacked rows, and
    the association / tracking statistics.
    """
    import time

    from .association import AssociationParams, TrackingParams, associate, track
    from .triangulation import triangulate

    t0 = time.perf_counter()
    people.validate()
    ap = association or AssociationParams()
    if ap.reference_bones_mm is None and prior is not None and not isinstance(prior, (str, bytes)):
        from dataclasses import replace

        from .association import prior_bones

        ap = replace(ap, reference_bones_mm=prior_bones(prior))  # the anatomy of the prior in use
    tp = tracking or TrackingParams()
    groups = associate(people, ap)  # (frame, view -> person slot) of every 3D person found
    t1 = time.perf_counter()
    tracks = track(groups, people, tp)  # track id of every group
    t2 = time.perf_counter()
    F, V, P, J, _ = people.keypoints2d.shape
    real = tracks >= 0  # groups of spurious short tracks are dropped (counted)
    short = int((~real).sum())
    gf, gsl, tracks = groups["frame"][real], groups["slot"][real], tracks[real]  # (N,), (N, V) slot or -1
    order = np.lexsort((gf, tracks))  # rows sorted by person, then frame
    gf, gsl, tid = gf[order], gsl[order], tracks[order]
    N = len(gf)
    if N == 0:
        raise InputError("no person could be reconstructed: no 2D person is seen consistently by two cameras")
    vi = np.arange(V)[None, :]
    s0 = np.maximum(gsl, 0)
    kp = np.where((gsl >= 0)[..., None, None], people.keypoints2d[gf[:, None], vi, s0], np.nan)  # (N, V, J, 2)
    cf = np.where((gsl >= 0)[..., None], people.confidence[gf[:, None], vi, s0], 0.0)
    fi = people.frame_index[gf] if people.frame_index is not None else gf.astype(np.int64)
    labels = np.array([f"person_{int(k)}" for k in tid])
    action = people.action[gf] if people.action is not None else None
    preds = Predictions(
        kp, cf, people.rig, people.skeleton, subject=labels, action=action, frame_index=fi, fps=people.fps
    )
    res = triangulate(preds, prior=prior, config=config, **options)
    t3 = time.perf_counter()
    info = _summary(people, gf, fi, tid, res, groups, (t1 - t0, t2 - t1, t3 - t2))
    info["short_track_groups"] = short
    extra = {
        "person": tid.astype(np.int32),
        "n_views": res.n_views.astype("int16"),
        "reproj_error": res.reproj_error.astype("float32"),
        "filled": res.filled,
    }
    meta = {**res.params, "people": info}
    poses = Poses(res.poses, people.skeleton, people.fps, labels, action, fi, extra=extra, meta=meta)
    return poses, res, info


def _summary(people, gf, fi, tid, res, groups, seconds) -> dict:
    """``gf (R,)`` the rows' frames (positions), ``fi (R,)`` their frame_index, ``tid (R,)`` track ids."""
    F = people.n_frames
    per_frame = np.bincount(gf, minlength=F)
    per_track = []
    for k in np.unique(tid):
        m = tid == k
        e = res.reproj_error[m]
        per_track.append(
            {
                "person": int(k),
                "frames": int(m.sum()),
                "first_frame": int(fi[m].min()),
                "last_frame": int(fi[m].max()),
                "mean_views": float(np.mean(res.n_views[m])),
                "mean_reproj_px": float(np.nanmean(e)) if np.isfinite(e).any() else float("nan"),
            }
        )
    total = sum(seconds)
    return {
        "frames": int(F),
        "people": len(per_track),
        "people_per_frame": {"mean": float(per_frame.mean()), "max": int(per_frame.max(initial=0))},
        "people_per_frame_counts": per_frame.astype(int).tolist(),
        "groups": int(len(groups["frame"])),
        "rejected_groups": int(groups.get("rejected", 0)),
        "unassigned_detections": int(groups.get("unassigned", 0)),
        "tracks": per_track,
        "seconds": {"association": seconds[0], "tracking": seconds[1], "triangulation": seconds[2]},
        "fps": F / total if total > 0 else float("inf"),
    }
