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
    chunk_frames: int | None = None,
    engine=None,
    batch: dict | None = None,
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
            checked, just before triangulating (the CLI announces a kernel compilation there;
            a streamed run on the local engine calls it as its first tasks start reading).
        chunk_frames: an ``.h5`` predictions file written to ``.h5`` / ``.trc`` / ``.csv`` with a
            per-frame method or offline ``sht`` is **streamed** (:func:`stream_eligible`; ``smooth``
            one sequence at a time, ``sht``'s temporal stage whole sequences a task): read,
            triangulated and written this many frames at a time (None =
            :func:`ppp_toolkit.stream.default_chunk` of the frames' views x joints, split between
            the tasks the local engine runs at once (:func:`_local_tasks`) in ranges that end
            together (:func:`ppp_toolkit.stream.balanced_ranges`); rounded up to a
            multiple of the config's ``chunk_frames``; 0 = read it whole), memory independent of its length,
            results identical to the in-memory path; ``result``'s arrays are then None (they
            are in the file) and ``result.stream`` says how it ran.
        engine: where the chunks run (:func:`ppp_toolkit.engine.get_engine`: a name or an
            engine; None = ``"local"``).
        batch: the record of a batch this input is one task of (``batch.triangulate_many``:
            ``{"engine", "inputs"}``), written into the provenance as ``params.batch``.

    Returns:
        :class:`TriangulateRun`.  The file is written atomically (nothing on error).
    """
    from .io.export import write_poses_as
    from .io.openpose import load_predictions_any
    from .io.store import provenance
    from .stream import check_chunk_option, chunk_is_default

    default_chunk = chunk_is_default(chunk_frames)  # the chunk is ours to pick
    chunk_frames = check_chunk_option(chunk_frames)
    cfg = config if config is not None else TriangulationConfig()
    paths, out, fmt, units = _triangulation_io(inputs, out, rig, prior, fmt, units)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"fps: expected a frame rate > 0, got {fps:g}")
    if int(smooth_order) != smooth_order or smooth_order < 1:
        raise InputError(f"smooth_order: expected an integer >= 1, got {smooth_order}")
    if stream_eligible(paths, fmt, cfg, smooth, chunk_frames, rig, source):
        bundle = None
        if cfg.spec.needs_prior:
            from .priors.bundle import load_prior

            bundle = load_prior(prior)
        used = [*paths] + ([Path(bundle.path)] if bundle is not None and bundle.path else [])
        return _triangulate_stream(
            paths[0],
            out,
            cfg,
            bundle,
            fmt,
            units,
            None if default_chunk else chunk_frames,
            engine,
            progress,
            before_run,
            used,
            smooth,
            smooth_order,
            batch,
        )
    from .engine import refuse_distributed

    refuse_distributed(engine, f"{paths[0]} is triangulated (not a streamed run)",
                       "the chunks of a streamed triangulation (stream_eligible) or the inputs of a batch")  # fmt: skip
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
        prov=provenance(
            inputs=used,
            params={**res.params, "smooth": sm_meta, "config": cfg.to_dict(), **({"batch": batch} if batch else {})},
        ),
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


# ---------------------------------------------------------------------- streamed triangulation
#: contexts of the streamed runs of this process (token -> StreamPlan), so that the local
#: engine does not read the context file back; a worker process loads it from the file
_STREAM_CONTEXTS: dict = {}


def _stream_context(task: dict):
    sp = _STREAM_CONTEXTS.get(task["token"])
    if sp is None:
        import pickle

        with open(task["context"], "rb") as f:
            sp = pickle.load(f)
        _STREAM_CONTEXTS.clear()  # one run at a time per worker
        _STREAM_CONTEXTS[task["token"]] = sp
    return sp


#: per-frame keys of a predictions file a streamed triangulate does not read (stream.FrameSource's skip)
UNUSED_BY_TRIANGULATE = ("keypoints2d_gt",)


def _local_tasks(engine, cfg, chunk_frames, default: int | None = None) -> tuple[int, int, int | None]:
    """How a streamed triangulate runs its tasks on the local engine: ``(at_once, threads,
    chunk)``.  Each task's single-threaded steps (reading and validating its frames, the
    per-chunk numpy steps, its rows' counts) take one core, so with C cores the tasks run
    ``min(C, stream.MAX_LOCAL_TASKS)`` at once on threads (:func:`~ppp_toolkit.stream.run_ahead`),
    the config's kernel threads shared out between them, while this thread writes the rows in
    order.  The default chunk (``default``: :func:`~ppp_toolkit.stream.default_chunk` of the
    frames' points; else :data:`~ppp_toolkit.stream.DEFAULT_CHUNK_FRAMES`) is split between the
    tasks at once (the frames held stay about one default chunk); a given ``chunk_frames`` is
    each task's.  ``(1, threads, None)`` on
    another engine (a worker runs its tasks) or the numpy backend.  The outputs do not depend
    on any of it."""
    from .engine import is_local
    from .stream import DEFAULT_CHUNK_FRAMES, local_at_once
    from .triangulation.backends.numba import available_cores

    threads = available_cores() if cfg.threads == 0 else int(cfg.threads)
    if not is_local(engine) or cfg.backend != "numba":  # the numpy backend is the one-thread reference
        return 1, cfg.threads, None
    at_once = local_at_once(threads)
    chunk = None if chunk_frames is not None else max(1, (default or DEFAULT_CHUNK_FRAMES) // at_once)
    return at_once, max(1, threads // at_once), chunk


def read_chunk(task: dict, compiled: bool = False):
    """The validated :class:`~ppp_toolkit.types.Predictions` of a streamed triangulate's task
    (frames ``task["c0"]:task["c1"]`` of ``task["path"]``, without the keys it does not use);
    ``compiled``: its points checked by the numba twin (the numba backend's runs)."""
    from .stream import read_predictions_frames, task_source

    src = task_source(task["path"], "predictions", skip=UNUSED_BY_TRIANGULATE)
    return read_predictions_frames(src, slice(int(task["c0"]), int(task["c1"])), compiled)


def triangulate_chunk(task: dict) -> dict:
    """One task of a streamed ``ppp triangulate`` (a top-level, picklable function for
    :func:`ppp_toolkit.engine.get_engine`'s ``map``): reads frames ``task["c0"]:task["c1"]``
    of ``task["path"]`` (validated as :func:`~ppp_toolkit.io.formats.read_predictions` does),
    triangulates them with the run's plan (``task["context"]``, written by
    :func:`triangulate_file`) and returns the output rows and the chunk's counts
    (:func:`ppp_toolkit.triangulation.pipeline.stream_chunk`).  ``task["threads"]``: its kernel
    threads (default: the config's); the local engine runs several tasks at once on threads
    (:func:`_local_tasks`)."""
    from .triangulation.backends.common import one_blas_thread
    from .triangulation.backends.numba import kernel_pool
    from .triangulation.pipeline import stream_chunk

    sp = _stream_context(task)
    c0 = int(task["c0"])
    p = read_chunk(task, compiled=sp.cfg.backend == "numba")
    with one_blas_thread(), kernel_pool(sp.cfg.backend, task.get("threads", sp.cfg.threads)) as (pool, n_threads):
        r = stream_chunk(sp, p, c0, task.get("carry"), pool, n_threads)
    r["threads"] = n_threads
    r["labels"] = {"subject": p.subject, "action": p.action, "frame_index": p.frame_index}
    # the dtypes the output stores, converted here (on the task's thread or worker, not by the writer)
    r["n_views"] = r["n_views"].astype(np.int16)
    r["reproj"] = r["reproj"].astype(np.float32)
    if "threads" not in task:  # a worker's task (the local engine's: run_ahead trims after each)
        from .stream import release_freed_memory

        del p
        release_freed_memory()
    return r


def _has_point(blocks, uses_confidence: bool) -> bool:
    """Whether any of ``blocks`` (an iterable of ``(kps (n, V, J, 2), confs (n, V, J))``, read
    lazily: it stops at the first block that has one) has a finite 2D point, with positive
    confidence when the method uses it."""
    for kps, confs in blocks:
        with np.errstate(all="ignore"):
            fin = np.isfinite(kps[..., 0] + kps[..., 1])
        if uses_confidence:
            fin &= confs > 0
        if fin.any():
            return True
    return False


#: label runs kept by :func:`_sequence_counts` (more: a second pass over the labels finds the samples)
MAX_LABEL_RUNS = 1_000_000


def _sequence_counts(src, chunk: int):
    """Two passes over the labels of a predictions / poses h5 file: the sorted sequence labels,
    their frame counts, and the frames :func:`~ppp_toolkit.triangulation.calibrate.sample_frames`
    takes (with their sequences), never holding more than one chunk of labels."""
    from .sequences import ALL, sequence_labels
    from .stream import label_chunks
    from .triangulation.calibrate import SAMPLE_FRAMES

    F = src.n_frames
    if "subject" not in src.frame_keys and "action" not in src.frame_keys:
        take = min(F, SAMPLE_FRAMES)
        sub = (np.arange(take, dtype=np.int64) * F) // take
        return [ALL], np.array([F], np.int64), sub, np.zeros(len(sub), np.int64)
    from .io.store import FEW_RUNS, value_runs
    from .stream import sequence_label_bytes

    tally: dict = {}
    runs: list | None = []  # [start, stop, label] while the runs stay few (then no second pass)
    for a, b, lab in sequence_label_bytes(src, chunk):  # UTF-8 bytes: decoded once per distinct label
        starts, lengths = value_runs(lab)
        if FEW_RUNS * len(starts) <= len(lab):  # a few runs of one label (sequences): counted by their lengths
            names, inv = np.unique(lab[starts], return_inverse=True)
            cnt = np.bincount(inv.ravel(), weights=lengths).astype(np.int64)
        else:
            names, cnt = np.unique(lab, return_counts=True)
        names = np.char.decode(names, "utf-8")
        for n_, c_ in zip(names.tolist(), cnt.tolist()):
            tally[n_] = tally.get(n_, 0) + c_
        if runs is not None:
            cut = [*starts.tolist(), b - a]
            for i, j in zip(cut[:-1], cut[1:]):
                name = lab[i].decode("utf-8")
                if runs and runs[-1][2] == name and runs[-1][1] == a + i:
                    runs[-1][1] = a + j
                else:
                    runs.append([a + i, a + j, name])
            if len(runs) > MAX_LABEL_RUNS:
                runs = None
    labels = sorted(tally)
    counts = np.array([tally[n_] for n_ in labels], np.int64)
    take = np.minimum(counts, SAMPLE_FRAMES)
    if runs is not None:  # the k-th sample of a sequence = its (k * count // take)-th frame, found in its runs
        code = {n_: i for i, n_ in enumerate(labels)}
        by_seq: list = [[] for _ in labels]
        for r0, r1, n_ in runs:
            by_seq[code[n_]].append((r0, r1))
        picks, pick_ids = [], []
        for s, (c, t) in enumerate(zip(counts, take)):
            rank = (np.arange(t) * c) // t
            starts = np.array([r[0] for r in by_seq[s]], np.int64)
            lens = np.array([r[1] - r[0] for r in by_seq[s]], np.int64)
            before = np.cumsum(lens) - lens  # frames of the sequence before each run
            k = np.searchsorted(before, rank, side="right") - 1
            picks.append(starts[k] + rank - before[k])
            pick_ids.append(np.full(int(t), s, np.int64))
        sub = np.concatenate(picks)
        ids = np.concatenate(pick_ids)
        order = np.argsort(sub, kind="stable")
        return labels, counts, sub[order], ids[order]
    wanted = [np.zeros(c + 1, bool) for c in counts]  # occurrence ranks sampled, per sequence
    for s, (c, t) in enumerate(zip(counts, take)):
        wanted[s][(np.arange(t) * c) // t] = True
    seen = np.zeros(len(labels), np.int64)
    picks, pick_ids = [], []
    lab_arr = np.asarray(labels)
    for a, b, subj, act in label_chunks(src, chunk):
        lab = sequence_labels(subj, act, b - a)
        assert lab is not None
        codes = np.searchsorted(lab_arr, lab)
        for s in np.unique(codes):
            idx = np.flatnonzero(codes == s)
            rank = seen[s] + np.arange(len(idx))
            keep = wanted[s][rank]
            picks.append(a + idx[keep])
            pick_ids.append(np.full(int(keep.sum()), s, np.int64))
            seen[s] += len(idx)
    sub = np.concatenate(picks) if picks else np.zeros(0, np.int64)
    ids = np.concatenate(pick_ids) if pick_ids else np.zeros(0, np.int64)
    order = np.argsort(sub, kind="stable")
    return labels, counts, sub[order], ids[order]


def _any_point(src, chunk: int, uses_confidence: bool) -> bool:
    """:func:`_has_point` of every frame of ``src``, a chunk at a time."""
    from .stream import read_predictions_frames

    ps = (read_predictions_frames(src, slice(a, b)) for a, b in _ranges(src.n_frames, chunk))
    return _has_point(((p.keypoints2d, p.confidence) for p in ps), uses_confidence)


def _ranges(n, chunk, multiple=1):
    from .stream import frame_ranges

    return frame_ranges(n, chunk, multiple)


def stream_eligible(
    inputs, fmt: str, cfg: TriangulationConfig, smooth: float, chunk_frames, rig=None, source: str = "auto"
) -> bool:
    """Whether :func:`triangulate_file` streams: one ``.h5`` predictions file (no ``rig``), an
    h5 / TRC / CSV output, a per-frame method or offline ``sht`` (its temporal stage a task of whole
    sequences at a time; not with ``smooth`` or ``temporal_lag``) and ``chunk_frames != 0``
    (``smooth`` is streamed a sequence at a time)."""
    from .stream import is_h5
    from .triangulation.pipeline import has_temporal, streamable

    paths = [Path(p) for p in (inputs if isinstance(inputs, (list, tuple)) else [inputs])]
    if not (chunk_frames != 0 and len(paths) == 1 and rig is None and source in ("auto", "predictions")):
        return False
    if not (fmt in ("h5", "trc", "csv") and streamable(cfg) and is_h5(paths[0])):
        return False
    if smooth and has_temporal(cfg):  # sht + --smooth: the in-memory path
        return False
    from .io.store import array_names
    from .stream import frame_count

    # an empty file goes the in-memory way (its messages)
    return "keypoints2d" in array_names(paths[0]) and frame_count(paths[0], "keypoints2d") > 0


def _triangulate_stream(
    path, out, cfg, bundle, fmt, units, chunk_frames, engine, progress, before_run, used, smooth=0.0, smooth_order=4,
    batch=None,
):  # fmt: skip
    """The streamed :func:`triangulate_file` (see :func:`stream_eligible`); with ``smooth``, the
    triangulation goes to a temporary h5 first and each sequence (a run of one label) is then
    smoothed whole, its reprojection errors recomputed in the in-memory path's 8,192-frame blocks."""
    import pickle
    import shutil
    import tempfile
    import time
    import uuid

    from .engine import is_local
    from .io.export import PosesStreamWriter
    from .io.store import _hash_in_background, provenance
    from .stream import (
        FrameSource,
        check_chunk_frames,
        default_chunk,
        engine_for,
        read_predictions_frames,
        release_freed_memory,
        run_ahead,
    )
    from .triangulation.pipeline import SampledFrames, StreamTotals, has_temporal, prepare_stream

    t0 = time.perf_counter()
    path = Path(path)
    if chunk_frames is not None:
        check_chunk_frames(chunk_frames)
    src = FrameSource(path, "predictions", skip=UNUSED_BY_TRIANGULATE)
    _hash_in_background(path, path.stat())
    F = src.n_frames
    head = read_predictions_frames(src, slice(0, 1))
    rig, sk = head.rig, head.skeleton
    if smooth != 0 and not 0 < smooth < head.fps / 2:
        raise InputError(f"smooth: expected a cutoff 0 < HZ < fps/2 = {head.fps / 2:g} Hz (or 0 = off), got {smooth:g}")
    V, J = head.keypoints2d.shape[1:3]
    own_chunk = default_chunk(V * J)  # fewer frames a chunk for many views
    chunk = own_chunk if chunk_frames is None else int(chunk_frames)
    labels, counts, sub, sub_ids = _sequence_counts(src, chunk)
    spec = cfg.spec
    robust_auto = cfg.robust_on and isinstance(cfg.robust_scale, str)
    if robust_auto or spec.needs_prior:  # the first pass reads its sampled frames a block at a time

        def read_sampled(sel):
            ps = read_predictions_frames(src, sel, cfg.backend == "numba")
            return ps.keypoints2d, ps.confidence

        samples = SampledFrames.of_reader(read_sampled, sub, V, J, rig)
        sampled = (read_sampled(sub[a:b]) for a, b in samples.blocks() if b > a)  # as read: far points kept
        if not _has_point(sampled, spec.uses_confidence) and not _any_point(src, chunk, spec.uses_confidence):
            from .errors import DataError

            raise DataError(
                "keypoints2d: no finite 2D point with positive confidence in any frame or view; nothing to triangulate"
            )
    else:
        samples = SampledFrames.of_arrays(np.zeros((0, V, J, 2)), np.zeros((0, V, J)), sub[:0])
    if before_run is not None and not is_local(engine):  # (local: while the first tasks read, below)
        before_run(head, cfg)
    sp = prepare_stream(rig, sk, F, labels, counts, samples, sub_ids, cfg, bundle)
    del samples
    totals = StreamTotals(sp)
    at_once, task_threads, task_chunk = _local_tasks(engine, cfg, chunk_frames, own_chunk)
    if task_chunk is not None:  # the default split: ranges that end together on the threads
        from .stream import balanced_ranges

        ranges = balanced_ranges(F, task_chunk, cfg.chunk_frames, at_once)
    else:
        ranges = _ranges(F, chunk, cfg.chunk_frames)
    task_at = {a: i for i, (a, _) in enumerate(ranges)}
    token = uuid.uuid4().hex
    tmpdir = Path(tempfile.mkdtemp(prefix=".ppp-stream-", dir=out.parent if out.parent.exists() else None))
    n_threads = 1
    reruns = 0
    eng = None  # made here from a name: closed here (a given Engine is the caller's)
    try:
        ctx = tmpdir / "context.pkl"
        with open(ctx, "wb") as f:
            pickle.dump(sp, f, protocol=pickle.HIGHEST_PROTOCOL)
        _STREAM_CONTEXTS[token] = sp
        tasks = [{"token": token, "context": str(ctx), "path": str(path), "c0": a, "c1": b} for a, b in ranges]
        if task_chunk is not None or at_once > 1:  # local: the tasks' share of the kernel threads
            tasks = [{**t, "threads": task_threads} for t in tasks]
        eng = engine_for(engine)
        smoothing = smooth > 0
        temporal = has_temporal(cfg)  # sht: per-frame HT to raw.h5 first, then the temporal stage
        raw = tmpdir / "raw.h5"
        first = (raw, "h5", "mm") if smoothing or temporal else (out, fmt, units)
        with PosesStreamWriter(
            first[0], first[1], F, sk, head.fps, first[2], spec.name, labels_from=src.frame_keys
        ) as w:
            local = is_local(eng)

            def meanwhile():  # this thread, while the first tasks read their frames (h5py releases the GIL)
                if before_run is not None:
                    before_run(head, cfg)
                if cfg.backend == "numba":  # numba's compiler set up here, not after the reads
                    from .types import load_point_checks

                    load_point_checks()

            if local:
                chunks = run_ahead(triangulate_chunk, tasks, at_once, meanwhile)
            else:
                chunks = eng.map(triangulate_chunk, tasks)
            for r in chunks:
                if r["needs_carry"] and totals.last_yaw is not None:  # as run() would: the yaw before
                    r = triangulate_chunk({**tasks[task_at[r["c0"]]], "carry": totals.last_yaw})
                    reruns += 1
                totals.add(r)
                n_threads = r["threads"] * (at_once if local else 1)
                n = len(r["poses"])
                w.rows(
                    r["c0"],
                    r["poses"],
                    r["labels"],
                    {
                        "filled": r["filled"],
                        "n_views": r["n_views"],  # (int16 / float32: converted by triangulate_chunk)
                        "reproj_error": r["reproj"],
                    },
                    checked=not temporal,  # finite or NaN: beyond_world_bound ran on them (_final_rows)
                )
                if progress is not None:
                    progress(r["c0"] + n, F)
                if not local:  # the rows a worker sent (run_ahead hands the local ones back itself)
                    release_freed_memory()
            seconds = time.perf_counter() - t0
            summary = totals.summary(rig, sk, seconds, n_threads)
            params = totals.params(rig)
            stream_info = {
                "engine": eng.describe(),
                "chunk_frames": int(ranges[0][1] - ranges[0][0]),
                "tasks": len(ranges),
            }

            def finish(wr, sm_meta, nan_any):
                meta = dict(params)
                meta["smooth"] = sm_meta
                meta["summary"] = {k: v for k, v in summary.items() if k not in ("seconds_at", "seconds_ht")}
                meta["per_joint"] = {
                    "filled": summary["filled_per_joint"],
                    "nan": {n_: int(c) for n_, c in zip(sk.joint_names, nan_any)},
                }
                meta["source"] = str(path)
                prov = provenance(
                    inputs=used,
                    params={**params, "smooth": sm_meta, "config": cfg.to_dict(), "stream": stream_info,
                            **({"batch": batch} if batch else {})},
                )  # fmt: skip
                wr.finish(meta, prov)
                return meta

            if smoothing or temporal:
                w.finish({}, {})
            else:
                meta = finish(w, {}, totals.nan_any_per_joint)
        sm_meta: dict = {}
        if temporal:

            def settle(n_tasks):  # the run's summary and params after the temporal stage (finish reads these)
                stream_info["temporal_tasks"] = n_tasks
                summary.clear()
                summary.update(totals.summary(rig, sk, time.perf_counter() - t0, n_threads))
                params.clear()
                params.update(totals.params(rig))

            task0 = {"token": token, "context": str(ctx), "path": str(path), "raw": str(raw)}
            meta = _temporal_stream(
                src, raw, out, fmt, units, sp, totals, head, chunk, progress, finish, settle, eng, task0
            )
        if smoothing:
            gt = _smooth_stream(src, raw, out, fmt, units, spec.name, head, smooth, smooth_order, summary, progress,
                                finish)  # fmt: skip
            totals.gt_sum, totals.gt_n = gt["gt"]
            sm_meta, meta = gt["smooth"], gt["meta"]
    finally:
        _STREAM_CONTEXTS.pop(token, None)
        shutil.rmtree(tmpdir, ignore_errors=True)
        if eng is not None and eng is not engine:
            eng.close()
    stream_info["gt_mpjpe_mm"] = totals.gt_sum / totals.gt_n if totals.gt_n else None
    stream_info["reruns"] = reruns
    res = TriangulationResult(None, None, None, None, summary, params, stream_info)  # type: ignore[arg-type]
    poses = Poses(np.zeros((0, J, 3)), sk, head.fps, meta=meta)
    return TriangulateRun(res, head, poses, out, fmt, units, sm_meta)


#: frames per block of the reprojection errors of smoothed poses (pipeline.reprojection_errors' default)
SMOOTH_REPROJ_BLOCK = 8192


def _smooth_stream(src, raw_path, out, fmt, units, method, head, smooth, order, summary, progress, finish) -> dict:
    """Stage 2 of a streamed ``--smooth``: each sequence of the raw streamed triangulation
    ``raw_path`` (a run of one label; what :func:`~ppp_toolkit.triangulation.temporal.smooth_poses`
    never crosses) smoothed whole, the reprojection errors of the smoothed poses recomputed at
    the points the triangulation used, in the 8,192-frame blocks of
    :func:`~ppp_toolkit.triangulation.pipeline.reprojection_errors` (the same sums), written to
    ``out``.  Updates ``summary`` with the new reprojection fields; returns ``{"smooth", "meta",
    "gt": (sum, count) of the smoothed poses' errors to joints3d_gt}``."""
    from .io.export import PosesStreamWriter
    from .stream import FrameSource, read_frames, read_poses_frames, read_predictions_frames, sequence_label_bytes
    from .triangulation.backends.common import Cams
    from .triangulation.pipeline import reprojection_block, reprojection_fields
    from .triangulation.temporal import smooth_poses

    raw = FrameSource(raw_path, "poses")
    F = raw.n_frames
    sk, fps = head.skeleton, float(head.fps)
    J = sk.n_joints
    cams = Cams(head.rig, np.eye(3))
    V = cams.V
    runs: list = []
    for a, b, lab in sequence_label_bytes(raw, SMOOTH_REPROJ_BLOCK * 8):
        cut = [0, *(np.flatnonzero(lab[1:] != lab[:-1]) + 1).tolist(), b - a]
        for i, j in zip(cut[:-1], cut[1:]):
            if runs and runs[-1][2] == lab[i] and runs[-1][1] == a + i:
                runs[-1][1] = a + j
            else:
                runs.append([a + i, a + j, lab[i]])
    info_tot: dict = {}
    esum = np.zeros((2, V))
    nan_any = np.zeros(J, np.int64)
    gt_sum = gt_n = 0.0
    buf, buf0 = [], 0  # smoothed rows from frame buf0 on, not yet written
    B = SMOOTH_REPROJ_BLOCK
    with PosesStreamWriter(out, fmt, F, sk, fps, units, method, labels_from=raw.frame_keys) as w:

        def block(c0, c1, X):
            nonlocal gt_sum, gt_n
            p = read_predictions_frames(src, slice(c0, c1))
            r = read_frames(raw.path, ["filled", "n_views", "reproj_error", "subject", "action", "frame_index"],
                            slice(c0, c1), F)  # fmt: skip
            e = reprojection_block(X, p.keypoints2d, np.isfinite(r["reproj_error"]), cams, esum)
            nan_any[:] += np.isnan(X).any(-1).sum(0)
            if p.joints3d_gt is not None:
                d = np.linalg.norm(X - p.joints3d_gt, axis=-1)
                ok = np.isfinite(d)
                gt_sum += float(d[ok].sum())
                gt_n += float(ok.sum())
            labels = {k: r.get(k) for k in ("subject", "action", "frame_index")}
            w.rows(c0, X, labels, {"filled": r["filled"], "n_views": r["n_views"], "reproj_error": e.astype("float32")})
            if progress is not None:
                progress(c1, F)

        for a, b, _ in runs:
            p = read_poses_frames(raw, slice(a, b), sk)
            sm, info = smooth_poses(p.joints3d, fps, smooth, frame_index=p.frame_index, order=order, return_info=True)
            for k, v in info.items():
                info_tot[k] = info_tot.get(k, 0) + v
            buf.append(sm)
            have = sum(len(x) for x in buf)
            while have >= B or (buf0 + have == F and have > 0):
                allx = np.concatenate(buf) if len(buf) > 1 else buf[0]
                n = min(B, have)
                block(buf0, buf0 + n, allx[:n])
                buf, buf0, have = ([allx[n:]] if n < have else []), buf0 + n, have - n
        summary.update(reprojection_fields(esum, head.rig.names))
        sm_meta = {"method": "butterworth", "cutoff_hz": float(smooth), "order": int(order), "fps": fps, "robust": True}
        sm_meta.update(info_tot)
        meta = finish(w, sm_meta, nan_any)
    return {"smooth": sm_meta, "meta": meta, "gt": (gt_sum, gt_n)}


def triangulate_temporal_chunk(task: dict) -> dict:
    """One temporal task of a streamed ``sht`` on an engine's worker (top-level, picklable): the
    whole runs ``task["runs"]`` of frames ``task["c0"]:task["c1"]`` of ``task["path"]``, from the
    per-frame HT poses in ``task["raw"]`` (:func:`ppp_toolkit.triangulation.pipeline.temporal_chunk`)."""
    from .stream import read_frames, read_predictions_frames, release_freed_memory, task_source
    from .triangulation.backends.common import one_blas_thread
    from .triangulation.backends.numba import kernel_pool
    from .triangulation.pipeline import temporal_chunk

    sp = _stream_context(task)
    src = task_source(task["path"], "predictions", skip=UNUSED_BY_TRIANGULATE)
    a, b = int(task["c0"]), int(task["c1"])
    p = read_predictions_frames(src, slice(a, b))
    ht = read_frames(task["raw"], ["joints3d", "filled"], slice(a, b), src.n_frames)
    with one_blas_thread(), kernel_pool(sp.cfg.backend, sp.cfg.threads) as (pool, n_threads):
        r = temporal_chunk(sp, p, ht["joints3d"], ht["filled"], a, task["runs"], pool, n_threads)
    del p, ht
    release_freed_memory()  # a worker runs many tasks (see the function)
    return r


def _temporal_stream(src, raw_path, out, fmt, units, sp, totals, head, chunk, progress, finish, settle, eng=None,
                     task0=None) -> dict:  # fmt: skip
    """Stage 2 of a streamed ``sht`` (:func:`ppp_toolkit.triangulation.pipeline.stream_temporal`):
    the runs of the whole file (labels and ``frame_index`` read a chunk at a time), the temporal
    solve of whole runs per task from the per-frame HT poses of ``raw_path`` (on ``eng``'s workers
    when it is not the local engine: :func:`triangulate_temporal_chunk` with ``task0``'s keys; a
    run longer than the chunk here), the rows written to ``out``; then ``settle(tasks)`` (the run's
    summary) and ``finish``.  Returns the meta written."""
    from .io.export import PosesStreamWriter
    from .stream import read_frames, read_predictions_frames, sequence_label_bytes
    from .triangulation.backends.common import one_blas_thread
    from .triangulation.backends.numba import kernel_pool
    from .triangulation.pipeline import stream_temporal, temporal_runs

    F = src.n_frames
    has_fi = "frame_index" in src.frame_keys

    def blocks():
        for a, b, lab in sequence_label_bytes(src, chunk):
            fi = read_frames(src.path, ["frame_index"], slice(a, b), F)["frame_index"] if has_fi else None
            yield a, b, lab, fi

    runs = temporal_runs(blocks())
    keys = ["filled", "n_views", "subject", "action", "frame_index"]

    def read_ht(a, b):
        r = read_frames(raw_path, ["joints3d", "filled"], slice(a, b), F)
        return r["joints3d"], r["filled"]

    with PosesStreamWriter(
        out, fmt, F, head.skeleton, head.fps, units, sp.cfg.spec.name, labels_from=src.frame_keys
    ) as w:

        def emit(r):
            c0, n = r["c0"], len(r["poses"])
            x = read_frames(raw_path, keys, slice(c0, c0 + n), F)
            labels = {k: x.get(k) for k in ("subject", "action", "frame_index")}
            w.rows(c0, r["poses"], labels, {"filled": r["filled"], "n_views": x["n_views"],
                                            "reproj_error": r["reproj"].astype("float32")})  # fmt: skip

        run_tasks = None  # local: the tasks run here, on this process's kernel pool
        if eng is not None and eng.name != "local":
            run_tasks = lambda ts: eng.map(  # noqa: E731
                triangulate_temporal_chunk, ({**task0, "c0": a, "c1": b, "runs": rr} for _, a, b, rr in ts)
            )

        with one_blas_thread(), kernel_pool(sp.cfg.backend, sp.cfg.threads) as (pool, n_threads):
            n_tasks = stream_temporal(sp, totals, runs, lambda sel: read_predictions_frames(src, sel), read_ht, emit,
                                      chunk, float(head.fps), pool, n_threads, progress, run_tasks)  # fmt: skip
        settle(n_tasks)
        return finish(w, {}, totals.nan_any_per_joint)


# ---------------------------------------------------------------------- streamed simulation
# ppp simulate of an .h5 poses file, streamed on an engine, lives in simulate_files (as fit-prior's in prior_files)
from .simulate_files import simulate_file, simulate_stream_eligible  # noqa: E402, F401
