"""Workflows: file in -> file out, what the CLI and a Python caller both run.

Each function reads its inputs, validates them against each other, calls the library and
writes its outputs atomically; it returns a result object and never prints.  A CLI command
parses its options, calls one of these and prints what it returns.

- :func:`triangulate_file`: predictions (a file or OpenPose JSON folders) -> 3D poses file
  (npz / h5 / TRC / CSV), with optional temporal smoothing (``ppp triangulate``);
- :func:`~ppp_toolkit.metrics.workflow.score_files`, :func:`~ppp_toolkit.metrics.workflow.check_file`,
  :func:`~ppp_toolkit.metrics.workflow.leaderboard_files`: ``ppp score`` / ``check`` / ``leaderboard``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError
from .metrics.workflow import check_file, leaderboard_files, score_files  # the score workflows live with the metrics
from .triangulation import TriangulationConfig, TriangulationResult, triangulate
from .types import Poses, Predictions

__all__ = ["TriangulateRun", "triangulate_file", "triangulate_points", "score_files", "check_file", "leaderboard_files"]


@dataclass
class TriangulateRun:
    """What :func:`triangulate_file` did: the triangulation ``result`` (poses before
    smoothing are not kept), the ``predictions`` read, the ``poses`` written (with their
    ``meta``), ``smooth`` (the smoothing record, ``{}`` when off), the output path and format."""

    result: TriangulationResult
    predictions: Predictions
    poses: Poses
    out: Path
    fmt: str
    units: str
    smooth: dict = field(default_factory=dict)


def _triangulation_io(inputs, out, rig, prior, fmt, units):
    """The checks every triangulating workflow makes before reading: inputs exist, ``out`` is
    not one of them, the output format and units.  Returns ``(paths, out, fmt, units)``."""
    from .io.export import format_from_path
    from .io.paths import check_input_files, check_outputs

    paths = [Path(p) for p in (inputs if isinstance(inputs, (list, tuple)) else [inputs])]
    out = Path(out)
    prior_path = prior if isinstance(prior, (str, Path)) else None
    check_input_files({"rig": rig, "prior": prior_path})
    check_outputs({"out": out}, [*paths, rig, prior_path])
    fmt = format_from_path(out, fmt)
    units = units or ("m" if fmt == "trc" else "mm")
    if units not in ("mm", "m"):
        raise InputError(f"units: expected mm or m, got '{units}'")
    return paths, out, fmt, units


def triangulate_file(
    inputs,
    out,
    config: TriangulationConfig | None = None,
    *,
    prior=None,
    rig=None,
    keypoints=None,
    skeleton="h36m17",
    fps: float = 30.0,
    source: str = "auto",
    joint_map=None,
    smooth: float = 0.0,
    smooth_order: int = 4,
    units: str | None = None,
    fmt: str | None = None,
    progress=None,
    before_run=None,
) -> TriangulateRun:
    """Triangulate a predictions file (or one detector output per camera) into a poses file.

    Args:
        inputs: a predictions file (``.npz``/``.h5``) or one detector output per camera
            (OpenPose JSON folders, MMPose JSON, DeepLabCut ``.h5``/``.csv``, SLEAP ``.slp``).
        out: output path; the format comes from its suffix unless ``fmt`` is given (``npz``,
            ``h5``, ``trc``, ``csv``).
        config: the :class:`~ppp_toolkit.triangulation.TriangulationConfig` (None = defaults).
        prior: HT's prior bundle or path (None = the shipped prior).
        rig, keypoints, skeleton, fps, source, joint_map: detector input only (the
            calibration, the detector layout, the target skeleton, the frame rate, the source
            and the body-part map; see :func:`ppp_toolkit.io.openpose.load_predictions_any`).
        smooth: zero-phase Butterworth cut-off in Hz (0 = off), per sequence; smooth_order.
        units: of the written joints (``mm`` or ``m``; default ``m`` for TRC, else ``mm``).
        progress: ``progress(frames_done, frames_total)`` after each chunk.
        before_run: ``before_run(predictions, config)`` called once the inputs are read and
            checked, just before triangulating (the CLI announces a kernel compilation there).

    Returns:
        :class:`TriangulateRun`.  The file is written atomically (nothing on error).
    """
    from .io.export import write_poses_as
    from .io.openpose import load_predictions_any
    from .io.store import provenance

    cfg = config if config is not None else TriangulationConfig()
    paths, out, fmt, units = _triangulation_io(inputs, out, rig, prior, fmt, units)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps: expected a frame rate > 0, got {fps:g}")
    p = load_predictions_any(
        paths, rig=rig, keypoints=keypoints, skeleton=skeleton, fps=fps, source=source, joint_map=joint_map
    )
    if int(smooth_order) != smooth_order or smooth_order < 1:
        raise InputError(f"smooth_order: expected an integer >= 1, got {smooth_order}")
    if smooth != 0 and not 0 < smooth < p.fps / 2:
        raise InputError(f"smooth: expected a cutoff 0 < HZ < fps/2 = {p.fps / 2:g} Hz (or 0 = off), got {smooth:g}")
    bundle = None
    if cfg.spec.needs_prior:
        from .priors.bundle import load_prior

        bundle = load_prior(prior)
    if before_run is not None:
        before_run(p, cfg)
    res = triangulate(p, prior=bundle, config=cfg, progress=progress)
    sm_meta = {}
    if smooth > 0:
        from .sequences import sequence_labels
        from .triangulation.temporal import smooth_poses

        # a sequence = one (subject, action): never filter across either boundary
        seq = sequence_labels(p.subject, p.action, p.keypoints2d.shape[0])
        sm, info = smooth_poses(
            res.poses, p.fps, smooth, sequences=seq, frame_index=p.frame_index, order=smooth_order, return_info=True
        )
        res.poses = sm
        # the errors printed and stored are those of the poses written: recompute them at the
        # points the triangulation used
        from .triangulation.pipeline import reprojection_errors

        res.reproj_error, fields = reprojection_errors(sm, p, np.isfinite(res.reproj_error))
        res.summary.update(fields)
        sm_meta = {
            "method": "butterworth",
            "cutoff_hz": float(smooth),
            "order": int(smooth_order),
            "fps": float(p.fps),
            "robust": True,
            **info,
        }
    meta = dict(res.params)
    meta["smooth"] = sm_meta
    meta["summary"] = {k: v for k, v in res.summary.items() if k not in ("seconds_at", "seconds_ht")}
    meta["per_joint"] = {
        "filled": res.summary["filled_per_joint"],
        "nan": {n: int(c) for n, c in zip(p.skeleton.joint_names, (~(res.poses == res.poses).all(-1)).sum(0))},
    }
    meta["source"] = ", ".join(str(x) for x in paths)
    extra = {
        "filled": res.filled,
        "n_views": res.n_views.astype("int16"),
        "reproj_error": res.reproj_error.astype("float32"),
    }
    poses = Poses(res.poses, p.skeleton, p.fps, p.subject, p.action, p.frame_index, extra=extra, meta=meta)
    used = [*paths, *([Path(rig)] if rig is not None else [])] + (
        [Path(bundle.path)] if bundle is not None and bundle.path else []
    )
    write_poses_as(
        out,
        poses,
        fmt,
        units,
        res.params["method"],
        prov=provenance(inputs=used, params={**res.params, "smooth": sm_meta, "config": cfg.to_dict()}),
    )
    return TriangulateRun(res, p, poses, out, fmt, units, sm_meta)


@dataclass
class PeopleRun:
    """What :func:`triangulate_people_file` did: the tracks' ``poses`` (rows = (person, frame)),
    the stacked ``result``, the association/tracking ``info``, the ``people`` read, the output."""

    poses: object
    result: object
    info: dict
    people: object
    out: Path
    format: str


def triangulate_people_file(
    inputs,
    out,
    config: TriangulationConfig | None = None,
    *,
    prior=None,
    rig=None,
    keypoints=None,
    skeleton="h36m17",
    fps: float = 30.0,
    units: str | None = None,
    fmt: str | None = None,
    association=None,
    tracking=None,
) -> PeopleRun:
    """Several people: a people file (``data_specs/people.md``) or OpenPose JSON folders with any
    number of people per file -> cross-view association, tracking and one HT (or STHT) per
    person (:func:`ppp_toolkit.people.reconstruct_people`) -> a poses file with one row per
    (person, frame) and a ``person`` column.  Atomic; ``out`` may not be an input."""
    from .io.export import write_poses_as
    from .io.people import is_people_file, read_openpose_multi, read_people
    from .io.store import provenance
    from .people import reconstruct_people

    cfg = config if config is not None else TriangulationConfig()
    paths, out, fmt, units = _triangulation_io(inputs, out, rig, prior, fmt, units)
    missing = [p for p in paths if not p.exists()]
    if missing:
        raise InputError(f"{missing[0]}: no such file or folder")
    if len(paths) == 1 and paths[0].is_file():
        if not is_people_file(paths[0]):
            raise InputError(
                f"{paths[0]}: not a multi-person detections file (key 'people': 'multi'; data_specs/people.md)"
            )
        if rig is not None:
            raise InputError(f"{paths[0]}: --rig is for detector outputs; a people file carries its own cameras")
        people = read_people(paths[0])
    else:
        if rig is None:
            raise InputError(f"{paths[0]}: OpenPose folders need the calibration: pass --rig")
        people = read_openpose_multi(paths, rig, keypoints or "body25b", skeleton, fps=fps)
    bundle = None
    if cfg.spec.needs_prior:
        from .priors.bundle import load_prior

        bundle = load_prior(prior)
    poses, res, info = reconstruct_people(people, bundle, config=cfg, association=association, tracking=tracking)
    used = [*paths, *([Path(rig)] if rig is not None else [])] + (
        [Path(bundle.path)] if bundle is not None and bundle.path else []
    )
    from dataclasses import asdict

    params = {**res.params, "config": cfg.to_dict()}
    params["association"] = asdict(association) if association is not None else "defaults"
    params["tracking"] = asdict(tracking) if tracking is not None else "defaults"
    write_poses_as(out, poses, fmt, units, res.params["method"], prov=provenance(inputs=used, params=params))
    return PeopleRun(poses, res, info, people, out, fmt)


def triangulate_points(
    points: np.ndarray,
    cameras,
    confidence: np.ndarray | None = None,
    *,
    skeleton="h36m17",
    method: str | None = None,
    prior=None,
    config: TriangulationConfig | None = None,
    fps: float = 30.0,
    **options,
) -> TriangulationResult:
    """Numpy in, numpy out: 2D points of every camera -> 3D joints.

    Args:
        points: ``(F, V, J, 2)`` pixels (NaN = missing) or ``(V, J, 2)`` for one frame.
        cameras: a :class:`~ppp_toolkit.cameras.Rig`, or a list of
            :class:`~ppp_toolkit.cameras.Camera` (world unit mm).
        confidence: ``(F, V, J)`` in [0, 1] (or ``(V, J)``); None = 1 for every finite point.
        skeleton: the joints' skeleton (a name such as ``"h36m17"``, or a
            :class:`~ppp_toolkit.skeleton.Skeleton`); HT needs the prior's.
        method, prior, config, **options: as :func:`ppp_toolkit.triangulation.triangulate`.

    Returns:
        :class:`~ppp_toolkit.triangulation.TriangulationResult`: ``poses (F, J, 3)`` mm in the
        cameras' world (``(1, J, 3)`` for one frame), ``reproj_error (F, V, J)`` px, ...
    """
    from .cameras import Rig
    from .skeleton import Skeleton, load_skeleton

    kp = np.asarray(points, float)
    if kp.ndim == 3:
        kp = kp[None]
    if kp.ndim != 4 or kp.shape[-1] != 2:
        raise InputError(f"points: expected (F, V, J, 2) or (V, J, 2) pixels, got shape {np.shape(points)}")
    F, V, J, _ = kp.shape
    rig = cameras if isinstance(cameras, Rig) else Rig(tuple(cameras), "mm")
    sk = skeleton if isinstance(skeleton, Skeleton) else load_skeleton(skeleton)
    if confidence is None:
        conf = np.isfinite(kp).all(-1).astype(float)
    else:
        conf = np.asarray(confidence, float)
        if conf.ndim == 2:
            conf = conf[None]
        if conf.shape != (F, V, J):
            raise InputError(f"confidence: expected shape {(F, V, J)}, got {np.shape(confidence)}")
    preds = Predictions(keypoints2d=kp, confidence=conf, rig=rig, skeleton=sk, fps=fps)
    return triangulate(preds, method=method, prior=prior, config=config, **options)
