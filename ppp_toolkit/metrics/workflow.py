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
from dataclasses import dataclass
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
    """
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
        return score_people_files(
            pred3d, gt, params=people_params, pcp_alpha=params.pcp_alpha, json_out=json_out, csv_out=csv_out
        )
    from ..priors.bundle import load_prior
    from ..priors.plausibility import PlausibilityPrior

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
    )
    rep = summarize(fm, report_meta(inputs, bundle, plaus, params)).to_dict()
    from ..io.atomic import atomic_group

    with atomic_group():  # both outputs or neither
        if json_out is not None:
            write_report_json(json_out, rep)
        if csv_out is not None:
            write_frames_csv(csv_out, frame_table(fm))
    return ScoreResult(rep, fm, json_out, csv_out)


def score_people_files(pred3d, gt, *, params=None, pcp_alpha=None, json_out=None, csv_out=None) -> ScoreResult:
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
    from ..io.formats import read_poses, read_predictions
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
        elif "keypoints2d" in keys:
            g = read_predictions(gt)
            if g.joints3d_gt is None:
                raise InputError(
                    f"{gt}: a predictions file without key 'joints3d_gt'; give a poses file or the output of `ppp simulate`"
                )
            same_skeleton(g.skeleton, gt)
            same_frames(len(g.joints3d_gt), gt, "joints3d_gt")
            same_index(g.frame_index, gt)
            out["gt"], gsub, gact = g.joints3d_gt, g.subject, g.action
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

    from ..io.atomic import atomic_path

    with atomic_path(Path(path), suffix=".csv") as tmp:
        pd.DataFrame(cols).to_csv(tmp, index=False, float_format="%.6g")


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
