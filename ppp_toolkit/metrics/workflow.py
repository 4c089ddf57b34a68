"""Score workflows, file in -> file out: what ``ppp score``, ``ppp check`` and
``ppp leaderboard`` run, and what a Python caller runs to get the same files.

- :func:`score_files`: a 3D poses file (+ ground truth, + 2D predictions, + prior) -> the
  report (JSON, ``data_specs/report.md``) and the per-frame table (CSV);
- :func:`check_file`: a report file + thresholds -> the results of each;
- :func:`leaderboard_files`: report files -> the board (markdown or CSV).

Messages name the parameters (``gt``, ``preds2d``, ``sort``); the CLI maps them to its flags.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from .board import CheckResult, Threshold, board_csv, board_markdown, check_thresholds, leaderboard
from .params import Params
from .people import PeopleScore
from .schema import read_report
from .scoring import FrameMetrics, evaluate, frame_table, summarize


@dataclass
class ScoreResult:
    """What :func:`score_files` produced: the report (JSON object), the per-frame results,
    and the paths written (None where not asked)."""

    report: dict
    frames: FrameMetrics | PeopleScore  # PeopleScore: a multi-person score
    json_path: Path | None = None
    csv_path: Path | None = None
    #: a streamed score (``frames`` is then None): ``{"engine", "chunk_frames", "tasks", "seconds"}``
    stream: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- score
def score_files(
    pred3d,
    *,
    gt=None,
    preds2d=None,
    prior=None,
    params: Params | None = None,
    json_out=None,
    csv_out=None,
    people_params=None,
    chunk_frames: int | None = None,
    engine=None,
    batch: dict | None = None,
) -> ScoreResult:
    """Score a 3D poses file.

    When ``gt`` is a people file (``data_specs/people.md``) and the prediction has tracks
    (extra array ``person``), the score is multi-person (:func:`score_people_files`).

    Args:
        pred3d: predicted 3D poses file (.npz/.h5), joints ``(F, J, 3)``.
        gt: ground truth: a poses file, or a predictions file holding ``joints3d_gt``
            (``ppp simulate``); frames, skeleton and ``frame_index`` must match ``pred3d``.
        preds2d: 2D predictions file with ``keypoints2d_gt`` ``(F, V, J, 2)`` px, for JDR.
        prior: prior bundle path (None: the shipped prior), for PPP.
        params: every threshold (:class:`~.params.Params`; default values when None).
        json_out, csv_out: where to write the report (.json) and the per-frame table (.csv).
        chunk_frames: ``.h5`` inputs whose sequences are contiguous runs of frames are scored
            **streamed** (:func:`score_stream_eligible`): whole sequences, about this many frames
            a task (None = :data:`ppp_toolkit.stream.DEFAULT_CHUNK_FRAMES`; 0 = read whole), per
            sequence statistics combined exactly as in memory (the same report and table, bit
            for bit); memory follows the longest sequence, not the file.  ``frames`` is then
            None.
        engine: where a streamed score's tasks run (:func:`ppp_toolkit.engine.get_engine`: an
            engine or a name; None = local).  An input scored in memory (in this process) with
            an engine other than ``local`` is an :class:`InputError` naming ``engine``.
        batch: the record of a batch this input is one task of (``batch.score_many``:
            ``{"engine", "inputs"}``), written into the report's ``stream``.

    The report's ``stream`` says how it ran, as triangulate's provenance does: ``{"engine"
    (Engine.describe()), "chunk_frames" (0 = read whole), "tasks"}`` (+ ``"batch"``).
    """
    from ..engine import is_local
    from ..stream import DEFAULT_CHUNK_FRAMES, check_chunk_option, chunk_is_default, local_at_once

    default_chunk = chunk_is_default(chunk_frames)
    chunk_frames = check_chunk_option(chunk_frames)
    params = (params or Params()).validate()
    json_out = None if json_out is None else Path(json_out)
    csv_out = None if csv_out is None else Path(csv_out)
    for out, sfx in ((json_out, ".json"), (csv_out, ".csv")):
        if out is not None and out.suffix.lower() != sfx:
            raise InputError(f"{out}: expected a {sfx} file")
    from ..io.paths import check_outputs

    check_outputs({"json_out": json_out, "csv_out": csv_out}, [pred3d, gt, preds2d, prior])
    from ..io.people import is_people_file

    if gt is not None and is_people_file(gt):
        for name, v in (("preds2d", preds2d), ("prior", prior)):
            if v is not None:
                raise InputError(f"{name}: not used when scoring several people (gt {gt} is a people file)")
        _in_memory(engine, pred3d, "a multi-person score")
        return score_people_files(
            pred3d, gt, params=people_params, pcp_alpha=params.pcp_alpha, json_out=json_out, csv_out=csv_out,
            batch=batch,
        )  # fmt: skip
    from ..priors.bundle import load_prior
    from ..priors.plausibility import PlausibilityPrior

    if score_stream_eligible(pred3d, gt, preds2d, params, chunk_frames):
        # the local engine scores several tasks at once on threads; the default chunk is split between them
        at_once = local_at_once() if is_local(engine) else 1
        task_chunk = max(1, DEFAULT_CHUNK_FRAMES // at_once) if default_chunk else chunk_frames
        plan = _stream_plan(Path(pred3d), gt, preds2d, params, task_chunk)
        if plan is not None:
            return _score_stream(plan, prior, params, json_out, csv_out, engine, batch, at_once)
    _in_memory(engine, pred3d, "asked to be read whole" if chunk_frames == 0 else "not a streamed input")
    inputs = load_inputs(pred3d, gt, preds2d)
    bundle = load_prior(None if prior is None else Path(prior))
    plaus = PlausibilityPrior.from_bundle(bundle)
    fm = evaluate(
        inputs["pred"],
        inputs["skeleton"],
        gt=inputs["gt"],
        prior=plaus,
        params=params,
        subject=inputs["subject"],
        action=inputs["action"],
        pred2d=inputs["pred2d"],
        gt2d=inputs["gt2d"],
        fps=inputs["pred_poses"].fps,
        frame_index=inputs["pred_poses"].frame_index,
    )
    rep = summarize(fm, report_meta(inputs, bundle, plaus, params)).to_dict()
    rep["stream"] = stream_record(None, 0, 1, batch)
    from ..io.atomic import atomic_group

    with atomic_group():  # both outputs or neither
        if json_out is not None:
            write_report_json(json_out, rep)
        if csv_out is not None:
            write_frames_csv(csv_out, frame_table(fm))
    return ScoreResult(rep, fm, json_out, csv_out)


def stream_record(engine, chunk_frames: int, tasks: int, batch: dict | None = None) -> dict:
    """A report's ``stream``: how the score ran, with the keys of triangulate's provenance
    ``params.stream``: ``{"engine": engine.describe() (None: this process, the local engine),
    "chunk_frames" (0 = read whole), "tasks"}``, and ``"batch"`` (the batch's engine and
    number of inputs) when the input was one task of ``ppp score --out-dir``."""
    from ..engine import LocalEngine

    d = {
        "engine": (engine if engine is not None else LocalEngine()).describe(),
        "chunk_frames": int(chunk_frames),
        "tasks": int(tasks),
    }
    if batch is not None:
        d["batch"] = batch
    return d


def _in_memory(engine, pred3d, why: str) -> None:
    """An input scored in memory, here: an engine other than the local one would not run it."""
    from ..engine import refuse_distributed

    refuse_distributed(
        engine, f"{pred3d} is scored ({why})", "the sequences of a streamed score (.h5 inputs) or the inputs of a batch"
    )


def score_people_files(
    pred3d, gt, *, params=None, pcp_alpha=None, json_out=None, csv_out=None, batch: dict | None = None
) -> ScoreResult:
    """Multi-person score (:mod:`.people`): a tracks poses file (one row per (person, frame),
    ``frame_index``, extra ``person``) against a people file with ``joints3d_gt``.

    ``params``: :class:`~.people.PeopleParams` (None: defaults; ``pcp_alpha`` overrides its
    alpha when given).  Writes the report (``data_specs/report.md``, multi-person section)
    and the per-(frame, person) CSV when asked.
    """
    from dataclasses import replace

    from ..io.formats import read_poses
    from ..io.people import read_people
    from ..io.store import provenance
    from .people import PeopleParams, people_fields, people_frame_table, row_scores, score_people

    pp = params or PeopleParams()
    if pcp_alpha is not None:
        pp = replace(pp, pcp_alpha=float(pcp_alpha))
    pp = pp.validate()
    json_out = None if json_out is None else Path(json_out)
    csv_out = None if csv_out is None else Path(csv_out)
    pred3d, gt = Path(pred3d), Path(gt)
    pred = read_poses(pred3d)
    scene = read_people(gt)
    if "person" not in pred.extra:
        raise InputError(
            f"{pred3d}: no key 'person' (a track id per row): a multi-person ground truth ({gt}) is scored "
            "against tracks, e.g. from `ppp triangulate` on a people file"
        )
    if scene.joints3d_gt is None:
        raise InputError(f"{gt}: a people file without key 'joints3d_gt' (no ground truth to score against)")
    if not pred.skeleton.same_as(scene.skeleton):
        raise InputError(
            f"{gt}: skeleton '{scene.skeleton.name}' differs from the prediction's skeleton '{pred.skeleton.name}'"
        )
    R = pred.n_frames
    person = np.asarray(pred.extra["person"])
    if person.shape != (R,) or not np.issubdtype(person.dtype, np.integer):
        raise InputError(
            f"{pred3d}: key 'person': expected integers of shape ({R},), got {person.dtype} {person.shape}"
        )
    if pred.frame_index is None:
        raise InputError(f"{pred3d}: no key 'frame_index': the rows cannot be matched to the ground truth's frames")
    F = scene.n_frames
    gframe = scene.frame_index if scene.frame_index is not None else np.arange(F)
    score, source = row_scores(pred.extra, R)
    res = score_people(
        pred.joints3d,
        pred.frame_index,
        person,
        scene.joints3d_gt,
        scene.skeleton,
        gt_frame=gframe,
        pred_score=score,
        gt_ids=None if scene.gt_ids is None else list(scene.gt_ids),
        params=pp,
    )
    prov = provenance(inputs=[str(pred3d), str(gt)], params=pp.to_dict())
    sha = {x["path"]: x["sha256"] for x in prov["inputs"]}
    fields = people_fields(pp)
    rows = [dict(r) for r in res.persons]
    for r in rows:
        r.pop("tracks")
    combined = {
        "person": "COMBINED",
        "n_frames": res.overall["n_gt"],
        "n_matched": res.overall["n_matched"],
        "recall": res.overall["recall"],
        "mpjpe": res.overall["mpjpe"],
        "pcp": res.overall["pcp"],
        "pcp_strict": res.overall["pcp_strict"],
        "id_switches": res.overall["id_switches"],
        "n_tracks": res.overall["n_tracks"],
    }
    from .people import PERSON_FIELDS

    rep = {
        "format": "ppp-report",
        "format_version": 1,
        "kind": "multi-person",
        "toolkit": {"name": "ppp_toolkit", "version": prov["version"]},
        "time": prov["time"],
        "command": prov["command"],
        "inputs": {k: {"path": str(p), "sha256": sha.get(str(p))} for k, p in (("pred", pred3d), ("gt", gt))},
        "pred_meta": _jsonable(pred.meta),
        "params": pp.to_dict(),
        "skeleton": pred.skeleton.name,
        "score_source": source,
        "fields": fields,
        "overall": {f: _num(res.overall[f]) for f in fields},
        "people": {
            "fields": list(PERSON_FIELDS),
            "rows": [{k: _num(v) for k, v in r.items()} for r in rows] + [combined],
            "tracks": {r["person"]: r["tracks"] for r in res.persons},
        },
        "ap": {
            "thresholds_mm": res.ap["thresholds_mm"],
            "ap": [_num(x) for x in res.ap["ap"]],
            "recall": [_num(x) for x in res.ap["recall"]],
        },
        "stream": stream_record(None, 0, 1, batch),
    }
    from ..io.atomic import atomic_group

    with atomic_group():
        if json_out is not None:
            write_report_json(json_out, rep)
        if csv_out is not None:
            write_frames_csv(csv_out, people_frame_table(res, gframe))
    return ScoreResult(rep, res, json_out, csv_out)


def _num(v):
    """A JSON value: NaN / inf -> None; numpy scalars -> Python numbers."""
    if isinstance(v, (str, type(None), bool)):
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    f = float(v)
    return f if np.isfinite(f) else None


def load_inputs(pred3d, gt=None, preds2d=None) -> dict:
    """Read and cross-check the prediction, the ground truth and the 2D predictions.

    Returns ``{"pred_poses", "pred" (F, J, 3), "skeleton", "gt" (F, J, 3) | None,
    "pred2d", "gt2d" (F, V, J, 2) | None, "paths" {role: path}, "subject", "action" (F,) | None}``;
    labels missing from the prediction come from the ground truth.
    """
    from ..io.formats import read_ground_truth, read_poses, read_predictions
    from ..io.store import array_names

    pred3d = Path(pred3d)
    pred = read_poses(pred3d)
    sk = pred.skeleton
    out = {
        "pred_poses": pred,
        "pred": pred.joints3d,
        "skeleton": sk,
        "gt": None,
        "pred2d": None,
        "gt2d": None,
        "paths": {"pred": pred3d},
        "subject": pred.subject,
        "action": pred.action,
    }
    F = pred.n_frames

    def same_skeleton(other, path):
        if other.n_joints != sk.n_joints:
            raise InputError(
                f"{path}: {other.n_joints} joints (skeleton '{other.name}'), but the prediction "
                f"{pred3d} has {sk.n_joints} (skeleton '{sk.name}')"
            )
        if not other.same_as(sk):
            raise InputError(
                f"{path}: skeleton '{other.name}' differs from the prediction's skeleton '{sk.name}' "
                "(joint names or parents differ)"
            )

    def same_frames(n, path, what):
        if n != F:
            raise InputError(f"{path}: {what} has F = {n} frames, but the prediction {pred3d} has F = {F}")

    def same_index(idx, path):
        if idx is not None and pred.frame_index is not None and not np.array_equal(idx, pred.frame_index):
            k = int(np.argmax(idx != pred.frame_index))
            raise InputError(
                f"{path}: key 'frame_index' differs from the prediction's at frame {k} "
                f"({idx[k]} vs {pred.frame_index[k]}): the frames are not aligned"
            )

    if gt is not None:
        gt = Path(gt)
        keys = array_names(gt)  # which kind of file, without reading it twice
        if "joints3d" in keys:
            g = read_poses(gt)
            same_skeleton(g.skeleton, gt)
            same_frames(g.n_frames, gt, "joints3d")
            same_index(g.frame_index, gt)
            out["gt"], gsub, gact = g.joints3d, g.subject, g.action
        elif "keypoints2d" in keys:  # its joints3d_gt (read_ground_truth: not the 2D keys)
            g = read_ground_truth(gt)
            same_skeleton(g.skeleton, gt)
            same_frames(g.n_frames, gt, "joints3d_gt")
            same_index(g.frame_index, gt)
            out["gt"], gsub, gact = g.joints3d, g.subject, g.action
        else:
            raise InputError(
                f"{gt}: neither a poses file (key 'joints3d') nor a predictions file (key 'keypoints2d' "
                f"with 'joints3d_gt'); keys found: {', '.join(sorted(keys)) or 'none'}"
            )
        out["paths"]["gt"] = gt
        if out["subject"] is None:
            out["subject"] = gsub
        if out["action"] is None:
            out["action"] = gact
    if preds2d is not None:
        preds2d = Path(preds2d)
        p2 = read_predictions(preds2d)
        if p2.keypoints2d_gt is None:
            raise InputError(
                f"{preds2d}: missing key 'keypoints2d_gt' (JDR needs the 2D ground truth, e.g. from `ppp simulate`)"
            )
        same_skeleton(p2.skeleton, preds2d)
        same_frames(p2.keypoints2d.shape[0], preds2d, "keypoints2d")
        same_index(p2.frame_index, preds2d)
        out["pred2d"], out["gt2d"] = p2.keypoints2d, p2.keypoints2d_gt
        out["paths"]["preds2d"] = preds2d
    return out


def report_meta(inputs: dict, bundle, plaus, params: Params) -> dict:
    """Provenance of a report: toolkit version, time, command, inputs' SHA-256, prior identity."""
    from ..io.store import provenance

    roles = list(inputs["paths"])
    paths = [inputs["paths"][k] for k in roles]
    # hash each distinct input file once (GT and 2D predictions are often the same file)
    uniq = list(dict.fromkeys(str(p) for p in paths))
    prov = provenance(inputs=uniq, params=params.to_dict())
    sha = {x["path"]: x["sha256"] for x in prov["inputs"]}
    return {
        "toolkit": {"name": "ppp_toolkit", "version": prov["version"]},
        "time": prov["time"],
        "command": prov["command"],
        "inputs": {k: {"path": str(p), "sha256": sha.get(str(p))} for k, p in zip(roles, paths)},
        "prior": {**bundle.identity(), "occupancy": plaus.identity()},
        "pred_meta": _jsonable(inputs["pred_poses"].meta),
    }


def _jsonable(d):
    try:
        return json.loads(json.dumps(d, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))
    except (TypeError, ValueError):
        return {}


def write_report_json(path, d: dict) -> None:
    """Write a report object as JSON (atomic; NaN is refused: undefined values are null)."""
    from ..io.atomic import atomic_write_text

    def default(o):
        if hasattr(o, "tolist"):
            return o.tolist()
        return str(o)

    atomic_write_text(Path(path), json.dumps(d, indent=1, default=default, allow_nan=False) + "\n")


def write_frames_csv(path, cols: dict) -> None:
    """Write the per-frame table ``{column: (F,)}`` as CSV (atomic, ``%.6g``, empty = undefined)."""
    import pandas as pd

    from ..io.atomic import atomic_path, open_new

    with atomic_path(Path(path), suffix=".csv") as tmp, open_new(tmp, "w", newline="") as fh:
        pd.DataFrame(cols).to_csv(fh, index=False, float_format="%.6g")


# ----------------------------------------------------------------------------- check / leaderboard
def check_file(report, thresholds: list[Threshold]) -> list[CheckResult]:
    """Read a report file and evaluate the thresholds (:func:`~.board.thresholds` builds them)."""
    rep = read_report(report)
    return check_thresholds(rep, thresholds, str(report))


@dataclass
class Board:
    """A leaderboard: columns, one row per report, the differences allowed by ``allow_mixed``."""

    columns: list
    rows: list
    notes: list
    out: Path | None = None


def leaderboard_files(reports, *, out=None, sort: str | None = None, allow_mixed: bool = False) -> Board:
    """Report files -> a leaderboard; written to ``out`` (.md markdown or .csv) when given.

    Rows are named by the reports' file stems (their paths where two stems clash).
    """
    out = None if out is None else Path(out)
    if out is not None and out.suffix.lower() not in (".md", ".csv"):
        raise InputError(f"{out}: expected a .md or .csv file")
    paths = [Path(p) for p in reports]
    from ..io.paths import check_outputs

    check_outputs({"out": out}, paths)
    loaded = [(p.stem, read_report(p)) for p in paths]
    names = [n for n, _ in loaded]
    if len(set(names)) != len(names):  # same stem in different folders: use the paths
        loaded = [(str(p), r) for p, (_, r) in zip(paths, loaded)]
    cols, rows, notes = leaderboard(loaded, sort=sort, allow_mixed=allow_mixed)
    if out is not None:
        from ..io.atomic import atomic_write_text

        text = board_csv(cols, rows) if out.suffix.lower() == ".csv" else board_markdown(cols, rows)
        atomic_write_text(out, text)
    return Board(cols, rows, notes, out)


# ----------------------------------------------------------------------------- streamed score
def score_stream_eligible(pred3d, gt, preds2d, params: Params, chunk_frames) -> bool:
    """Whether :func:`score_files` can stream: ``chunk_frames != 0``, every input an ``.h5``
    file (a single-person poses prediction; the ground truth a poses file or a predictions
    file with ``joints3d_gt``), and a bone reference that is per frame or per sequence (the
    ground truth's, the prior's, or the self reference by sequence)."""
    from ..io.store import array_names
    from ..stream import is_h5

    if chunk_frames == 0 or not is_h5(pred3d) or not {"joints3d"} <= array_names(pred3d):
        return False
    if "person" in array_names(pred3d):
        return False
    if gt is not None and not (is_h5(gt) and ({"joints3d"} <= array_names(gt) or {"joints3d_gt"} <= array_names(gt))):
        return False
    if preds2d is not None and not (is_h5(preds2d) and {"keypoints2d", "keypoints2d_gt"} <= array_names(preds2d)):
        return False
    ref = params.bone_reference
    if ref == "auto":
        ref = "gt" if gt is not None else "self"
    return not (ref == "self" and params.self_reference_by != "sequence")


def _stream_plan(pred3d: Path, gt, preds2d, params: Params, chunk_frames):
    """The tasks of a streamed score: the files, the sorted sequence labels, and frame ranges cut
    at sequence boundaries (about ``chunk_frames`` each); None when a sequence's frames are not
    one contiguous run (then the whole file is scored in memory)."""
    from ..io.store import array_names
    from ..sequences import ALL, sequence_labels
    from ..stream import (
        DEFAULT_CHUNK_FRAMES,
        FrameSource,
        check_chunk_frames,
        frame_count,
        frame_ranges,
        read_frames,
    )

    chunk = check_chunk_frames(DEFAULT_CHUNK_FRAMES if chunk_frames is None else chunk_frames)
    src = FrameSource(pred3d, "poses")
    F = src.n_frames
    if F == 0:
        return None
    gt_kind = None
    label_src = {}
    if gt is not None:
        gt = Path(gt)
        gt_kind = "poses" if "joints3d" in array_names(gt) else "predictions"
        gsrc = FrameSource(gt, gt_kind)
        what = "joints3d" if gt_kind == "poses" else "joints3d_gt"
        n = gsrc.n_frames if gt_kind == "poses" else frame_count(gt, "joints3d_gt")
        if n != F:
            raise InputError(f"{gt}: {what} has F = {n} frames, but the prediction {pred3d} has F = {F}")
        for k in ("subject", "action"):
            if k not in src.frame_keys and k in gsrc.frame_keys:
                label_src[k] = gsrc
    for k in ("subject", "action"):
        if k in src.frame_keys:
            label_src[k] = src
    if preds2d is not None:
        n = frame_count(preds2d, "keypoints2d")
        if n != F:
            raise InputError(f"{preds2d}: keypoints2d has F = {n} frames, but the prediction {pred3d} has F = {F}")
    runs: list = []  # [start, label]
    for a, b in frame_ranges(F, chunk):
        d = {}
        for k, sr in label_src.items():
            if sr.n_frames == F:
                d.update(read_frames(sr.path, [k], slice(a, b), F))
        lab = sequence_labels(d.get("subject"), d.get("action"), b - a)
        if lab is None:  # no labels: one sequence, labelled as evaluate() labels unlabelled frames
            runs = [[0, str(sequence_labels(np.full(1, ALL), np.full(1, ALL), 1)[0])]]
            break
        cut = np.flatnonzero(lab[1:] != lab[:-1]) + 1
        for i in [0, *cut.tolist()]:
            if not runs or runs[-1][1] != lab[i]:
                runs.append([a + i, str(lab[i])])
    names = [r[1] for r in runs]
    if len(set(names)) != len(names):
        return None  # a sequence in several runs: not streamed
    labels = sorted(names)
    bounds = [r[0] for r in runs] + [F]
    ranges, a, end = [], 0, 0
    for i in range(len(runs)):  # whole sequences, about `chunk` frames a task (a longer sequence alone)
        if bounds[i + 1] - a > chunk and end > a:
            ranges.append((a, end))
            a = end
        end = bounds[i + 1]
    ranges.append((a, end))
    return {
        "pred": str(pred3d),
        "gt": None if gt is None else str(gt),
        "gt_kind": gt_kind,
        "preds2d": None if preds2d is None else str(preds2d),
        "labels": labels,
        "ranges": ranges,
        "n_frames": F,
    }


_PLAUS_CACHE: dict = {}
_PLAUS_LOCK = threading.Lock()  # score tasks run on threads (the local engine)


def _plausibility(prior):
    key = None if prior is None else str(prior)
    with _PLAUS_LOCK:
        if key not in _PLAUS_CACHE:
            from ..priors.bundle import load_prior
            from ..priors.plausibility import PlausibilityPrior

            bundle = load_prior(None if prior is None else Path(prior))
            _PLAUS_CACHE.clear()
            _PLAUS_CACHE[key] = (bundle, PlausibilityPrior.from_bundle(bundle))
        return _PLAUS_CACHE[key]


def _template(fm: FrameMetrics) -> FrameMetrics:
    """``fm`` without its per-frame arrays (what :func:`~.scoring.summarize_stats` reads of it)."""
    from dataclasses import fields, replace

    cut = {
        f.name: getattr(fm, f.name)[:0]
        for f in fields(fm)
        if isinstance(getattr(fm, f.name), np.ndarray) and f.name not in ("pred", "gt")
    }
    return replace(fm, n_frames=0, pred=None, gt=None, ppp={r: None for r in fm.ppp}, **cut)


def score_chunk(task: dict) -> dict:
    """One task of a streamed ``ppp score`` (top-level, picklable, for
    :func:`ppp_toolkit.engine.get_engine`'s ``map``): frames ``c0:c1`` (whole sequences) of
    the inputs, read and cross-checked, evaluated, accumulated per sequence.  Returns the
    statistics by sequence (codes into the file's sorted labels), each sequence's group, the
    number of frames with ground truth and (``task["table"]``) the per-frame table rows."""
    from ..io.formats import Poses
    from ..stream import read_ground_truth_frames, read_poses_frames, read_predictions_frames, task_source
    from .scoring import sequence_stats

    c0, c1 = int(task["c0"]), int(task["c1"])
    sel = slice(c0, c1)
    pred = read_poses_frames(task_source(task["pred"], "poses"), sel)
    sk = pred.skeleton
    subject, action, gt = pred.subject, pred.action, None
    where = f"frames {c0}-{c1 - 1}"

    def same_index(idx, path):
        if idx is not None and pred.frame_index is not None and not np.array_equal(idx, pred.frame_index):
            k = int(np.argmax(idx != pred.frame_index))
            raise InputError(
                f"{path}: key 'frame_index' differs from the prediction's at frame {c0 + k} "
                f"({idx[k]} vs {pred.frame_index[k]}): the frames are not aligned"
            )

    if task["gt"] is not None:
        g: Poses
        if task["gt_kind"] == "poses":
            g = read_poses_frames(task_source(task["gt"], "poses"), sel)
        else:  # a predictions file's joints3d_gt (its 2D keys are not read)
            g = read_ground_truth_frames(task_source(task["gt"], "ground_truth"), sel)
        gj = g.joints3d
        if not g.skeleton.same_as(sk):
            raise InputError(
                f"{task['gt']}: skeleton '{g.skeleton.name}' differs from the prediction's skeleton '{sk.name}' "
                "(joint names or parents differ)"
            )
        same_index(g.frame_index, task["gt"])
        gt = gj
        subject = g.subject if subject is None else subject
        action = g.action if action is None else action
    pred2d = gt2d = None
    if task["preds2d"] is not None:
        p2 = read_predictions_frames(task_source(task["preds2d"], "predictions"), sel)
        if p2.keypoints2d_gt is None:
            raise InputError(f"{task['preds2d']}: missing key 'keypoints2d_gt' ({where})")
        same_index(p2.frame_index, task["preds2d"])
        pred2d, gt2d = p2.keypoints2d, p2.keypoints2d_gt
    _, plaus = _plausibility(task["prior"])
    fm = evaluate(
        pred.joints3d,
        sk,
        gt=gt,
        prior=plaus,
        params=task["params"],
        subject=subject,
        action=action,
        pred2d=pred2d,
        gt2d=gt2d,
        require_gt_frames=False,
        fps=pred.fps,
        frame_index=pred.frame_index,
    )
    names, stats, groups = sequence_stats(fm)
    labels = np.asarray(task["labels"])
    codes = np.searchsorted(labels, np.asarray(names))
    if not (codes < len(labels)).all() or not np.array_equal(labels[codes], names):  # the plan labels as evaluate
        raise RuntimeError(f"frames {c0}-{c1 - 1}: sequences {names} are not among the plan's {labels.tolist()}")
    codes = codes.tolist()
    gt_frames = 0
    if gt is not None:
        with np.errstate(invalid="ignore"):
            gt_frames = int(np.isfinite(gt).all(-1).any(-1).sum())
    table = None
    if task["table"]:
        table = frame_table(fm)
        table["frame"] = table["frame"] + c0
    return {
        "c0": c0,
        "codes": codes,
        "stats": stats,
        "groups": groups,
        "gt_frames": gt_frames,
        "table": table,
        "template": _template(fm),
        "head_meta": pred.meta if c0 == 0 else None,
    }


def _score_stream(
    plan: dict, prior, params: Params, json_out, csv_out, engine, batch=None, at_once: int = 1
) -> ScoreResult:
    import time

    import pandas as pd

    from ..errors import DataError
    from ..io.atomic import atomic_group, atomic_path, open_new
    from ..stream import engine_for, run_ahead
    from ..types import Poses
    from .scoring import summarize_stats

    t0 = time.perf_counter()
    F = plan["n_frames"]
    S = len(plan["labels"])
    base = {k: plan[k] for k in ("pred", "gt", "gt_kind", "preds2d", "labels")}
    tasks = [
        {
            **base,
            "c0": a,
            "c1": b,
            "params": params,
            "prior": None if prior is None else str(prior),
            "table": csv_out is not None,
        }
        for a, b in plan["ranges"]
    ]
    seq_stats: list = [None] * S
    seq_group: dict = {}
    gt_frames = 0
    template = None
    head_meta: dict = {}
    eng = engine_for(engine)  # made here from a name: closed here (a given Engine is the caller's)
    try:
        with atomic_group():
            ctx = atomic_path(Path(csv_out), suffix=".csv") if csv_out is not None else None
            tmp = ctx.__enter__() if ctx is not None else None
            try:
                fh = open_new(tmp, "w", newline="") if tmp is not None else None
                try:
                    # at_once > 1: the local engine (score_files), its tasks at once on threads
                    parts = run_ahead(score_chunk, tasks, at_once) if at_once > 1 else eng.map(score_chunk, tasks)
                    for r in parts:
                        for k, st, gname in zip(r["codes"], r["stats"], r["groups"]):
                            seq_stats[k] = st
                            seq_group[k] = gname
                        gt_frames += r["gt_frames"]
                        template = r["template"]
                        if r["head_meta"] is not None:
                            head_meta = r["head_meta"]
                        if fh is not None:
                            pd.DataFrame(r["table"]).to_csv(fh, index=False, header=r["c0"] == 0, float_format="%.6g")
                finally:
                    if fh is not None:
                        fh.close()
                if plan["gt"] is not None and gt_frames == 0:
                    raise DataError(
                        f"ground truth: 0 of {F} frames have ground truth (every joint is NaN): nothing scored"
                    )
                bundle, plaus = _plausibility(None if prior is None else str(prior))
                paths = {"pred": Path(plan["pred"])}
                if plan["gt"] is not None:
                    paths["gt"] = Path(plan["gt"])
                if plan["preds2d"] is not None:
                    paths["preds2d"] = Path(plan["preds2d"])
                assert template is not None  # at least one task (F > 0)
                head = Poses(np.zeros((0, 0, 3)), template.skeleton, meta=head_meta)
                meta = report_meta({"paths": paths, "pred_poses": head}, bundle, plaus, params)
                rep = summarize_stats(template, seq_stats, seq_group, meta).to_dict()
                rep["stream"] = stream_record(eng, max(b - a for a, b in plan["ranges"]), len(tasks), batch)
                if json_out is not None:
                    write_report_json(json_out, rep)
            except BaseException as e:
                if ctx is not None:
                    ctx.__exit__(type(e), e, e.__traceback__)
                raise
            if ctx is not None:
                ctx.__exit__(None, None, None)
        desc = eng.describe()
        res = ScoreResult(rep, None, json_out, csv_out)  # type: ignore[arg-type]
        res.stream = {
            "engine": desc,
            "chunk_frames": max(b - a for a, b in plan["ranges"]),
            "tasks": len(tasks),
            "seconds": time.perf_counter() - t0,
        }
    finally:
        if eng is not engine:
            eng.close()
    return res
