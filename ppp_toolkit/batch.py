"""Many files at once: ``ppp triangulate`` / ``ppp score`` over several inputs into one folder.

The library loop behind ``ppp triangulate A B ... --out-dir DIR`` and ``ppp score A B ...
--gt GT --out-dir DIR``: every input is run through the same workflow as one file
(:func:`ppp_toolkit.workflows.triangulate_file`, :func:`ppp_toolkit.metrics.workflow.score_files`)
with the same keyword arguments, its output goes to ``DIR/<name><suffix>``, and a failing
input is recorded (one line) without stopping the others.  Nothing partial is written for a
failed input (each workflow writes atomically).  Never prints.

- :func:`expand_inputs`: the command line's inputs (files, folders, glob patterns) -> the inputs.
- :func:`triangulate_many` / :func:`score_many`: the loops; they return a :class:`BatchResult`.
- :func:`triangulate_one` / :func:`score_one`: one input, ``(input, output, kwargs) ->``
  :class:`FileResult`; top-level functions of picklable arguments that return a small
  picklable record; :func:`triangulate_task` / :func:`score_task` take the same as one tuple,
  the form an engine maps (``engine=`` of the loops: :mod:`ppp_toolkit.engine`, one task per
  input, results in input order).
- :func:`combined_report`: the ``score`` runs -> ``DIR/combined.json`` / ``combined.csv``
  (``data_specs/combined-report.md``): one row per input in a fixed column order.

Rules (checked before any input is run; a violation raises :class:`~ppp_toolkit.errors.InputError`
naming the parameter or the path, and nothing is written):

- an input is a file, a folder or a glob pattern (``*``, ``?``, ``[``; the folders and
  ``.npz``/``.h5``/``.hdf5`` files it matches, sorted by name).  A folder holding predictions / poses files (``.npz``, ``.h5``, ``.hdf5``) stands for
  those files (not recursive).  For ``triangulate`` a folder whose sub-folders hold JSON files
  is **one recording**: its sub-folders are the cameras (OpenPose or MMPose JSON, one folder
  per camera, in the order of their names = the rig's order; ``--rig`` needed), its output is
  named after the folder.  A folder that holds JSON files itself is one camera's detections:
  refused here (give its recording folder, or run it with ``--out``).  A folder or pattern
  that yields nothing is an error;
- each input writes ``out_dir/<stem><suffix>``: two inputs with the same name (compared
  without case) are refused, naming both; ``score`` reserves the name ``combined``;
- ``out_dir`` must be a folder (or not exist yet) and may not be, or lie inside, a folder
  given as an input; no output may be an input (:func:`ppp_toolkit.io.paths.check_outputs`).
"""

from __future__ import annotations

import glob
import time
from dataclasses import dataclass, field
from pathlib import Path

from .errors import InputError, PPPError

__all__ = [
    "FileResult",
    "BatchResult",
    "expand_inputs",
    "triangulate_one",
    "triangulate_task",
    "triangulate_many",
    "score_one",
    "score_task",
    "score_many",
    "combined_report",
    "COMBINED_HEAD",
    "COMBINED_TAIL",
    "COMBINED_NAME",
]

#: suffixes of predictions / poses files (the inputs a folder stands for)
FILE_SUFFIXES = (".npz", ".h5", ".hdf5")
#: the combined report's stem in ``out_dir`` (``combined.json``, ``combined.csv``)
COMBINED_NAME = "combined"
#: the combined report's columns before the metric fields, and after them
COMBINED_HEAD = ("name", "input", "status")
COMBINED_TAIL = ("pred_sha256", "report", "error")
#: the multi-person fields shown in the terminal table (a people ground truth)
PEOPLE_HEADLINE = ("n_frames", "recall", "mpjpe", "pcp", "pcp_strict", "id_switches")


@dataclass
class FileResult:
    """What happened to one input (small and picklable).

    Attributes:
        input: the input as run (a file, or a recording folder).
        output: the output path (``out_dir/<name><suffix>``); not written when ``ok`` is False.
        name: the output's stem.
        ok: the workflow finished and wrote its output.
        error: one line (the library's message) when not ``ok``.
        exit_code: 0, or the exit code the error maps to (1 for bad input or data).
        seconds: wall time of this input.
        info: a few numbers of the run (frames, method, headline values; per command).
    """

    input: str
    output: str
    name: str
    ok: bool
    error: str | None = None
    exit_code: int = 0
    seconds: float = 0.0
    info: dict = field(default_factory=dict)


@dataclass
class BatchResult:
    """What a batch did: one :class:`FileResult` per input (input order), the output folder
    and, for ``score``, the combined report written (its paths, columns and headline columns)."""

    command: str
    out_dir: Path
    results: list[FileResult]
    combined_json: Path | None = None
    combined_csv: Path | None = None
    columns: list[str] = field(default_factory=list)
    headline: list[str] = field(default_factory=list)

    @property
    def failed(self) -> list[FileResult]:
        return [r for r in self.results if not r.ok]

    @property
    def succeeded(self) -> list[FileResult]:
        return [r for r in self.results if r.ok]


# ----------------------------------------------------------------------------- inputs and outputs
def is_predictions_file(path) -> bool:
    """True for a toolkit predictions file (an ``.npz``, or an ``.h5`` holding ``keypoints2d``);
    False for anything else, e.g. a DeepLabCut ``.h5`` (one camera's detections, a pandas table)."""
    p = Path(path)
    if not p.is_file() or p.suffix.lower() not in FILE_SUFFIXES:
        return False
    if p.suffix.lower() == ".npz":
        return True
    from .io.store import array_names

    try:
        return "keypoints2d" in array_names(p)
    except Exception:  # noqa: BLE001 - unreadable: the reader it goes to names the problem
        return False


def _is_pattern(text: str) -> bool:
    return any(c in text for c in "*?[") and not Path(text).exists()


def _json_folders(d: Path) -> list[Path]:
    """Sub-folders of ``d`` that hold JSON files (the cameras of a recording), sorted by name."""
    return sorted(p for p in d.iterdir() if p.is_dir() and any(q.suffix.lower() == ".json" for q in p.iterdir()))


def recording_cameras(d) -> list[Path]:
    """The camera folders of a recording folder (its sub-folders holding JSON files, by name)."""
    return _json_folders(Path(d))


def _folder_inputs(d: Path, recordings: bool) -> tuple[list[Path], bool]:
    """The inputs a folder stands for, and whether it is one recording."""
    entries = list(d.iterdir())
    files = sorted(p for p in entries if p.is_file() and p.suffix.lower() in FILE_SUFFIXES)
    if recordings:
        if any(p.is_file() and p.suffix.lower() == ".json" for p in entries):
            raise InputError(
                f"{d}: a folder of JSON files is one camera's detections; several inputs take the recording "
                "folder that holds one such folder per camera"
            )
        cams = _json_folders(d)
        if cams and files:
            raise InputError(
                f"{d}: holds both predictions files ({files[0].name}) and camera folders ({cams[0].name}); "
                "give the files or the recording folder"
            )
        if cams:
            return [d], True
    if not files:
        what = "predictions files (.npz, .h5, .hdf5) or camera folders of JSON" if recordings else "poses files"
        hint = " (.npz, .h5, .hdf5)" if not recordings else ""
        if recordings and any(p.is_dir() for p in entries):
            hint = f" (a folder of recordings: give the pattern '{d / '*'}')"
        raise InputError(f"{d}: no {what} in this folder{hint}")
    return files, False


def expand_inputs(inputs, *, recordings: bool = False) -> tuple[list[Path], list[Path]]:
    """The inputs of a batch and the folders given as inputs.

    Args:
        inputs: paths or glob patterns (``*``, ``?``, ``[``, ``**``; a pattern that is an existing
            path is that path; it stands for the folders and the ``.npz``/``.h5``/``.hdf5`` files
            it matches).
        recordings: a folder whose sub-folders hold JSON is one recording (``triangulate``).

    Returns:
        ``(paths, folders)``: the inputs in the order given (a folder's files and a pattern's
        matches sorted by name), and the folders they came from (folder arguments, recordings).

    Raises:
        InputError: no input, a missing path, a pattern or folder that yields nothing.
    """
    items = [str(x) for x in (inputs if isinstance(inputs, (list, tuple)) else [inputs])]
    if not items:
        raise InputError("no inputs given (files, folders or glob patterns)")
    paths: list[Path] = []
    folders: list[Path] = []
    for text in items:
        if _is_pattern(text):
            found = [Path(m) for m in sorted(glob.glob(text, recursive=True))]
            found = [m for m in found if m.is_dir() or (m.is_file() and m.suffix.lower() in FILE_SUFFIXES)]
            if not found:
                raise InputError(f"{text}: the pattern matches no file ({', '.join(FILE_SUFFIXES)}) or folder")
        else:
            p = Path(text)
            if not p.exists():
                raise InputError(f"{p}: no such file or folder")
            found = [p]
        for p in found:
            if p.is_dir():
                got, _ = _folder_inputs(p, recordings)
                paths += got
                folders.append(p)
            else:
                paths.append(p)
    return paths, folders


def _inside(a: Path, b: Path) -> bool:
    """``a`` is ``b`` or lies inside it (paths resolved)."""
    from .io.paths import same_file

    if same_file(a, b):
        return True
    try:
        ra, rb = a.resolve(), b.resolve()
    except (OSError, RuntimeError):
        ra, rb = a.absolute(), b.absolute()
    return rb in ra.parents


def plan_outputs(
    paths: list[Path],
    folders: list[Path],
    out_dir,
    suffix: str,
    *,
    others=(),
    reserved: tuple[str, ...] = (),
    extra_suffixes: tuple[str, ...] = (),
) -> tuple[Path, list[tuple[Path, Path]]]:
    """``(out_dir, [(input, output), ...])`` with the rules of the module doc checked.

    Args:
        paths, folders: from :func:`expand_inputs`.
        out_dir: the output folder.
        suffix: of each output (``.npz``, ``.json``).
        others: the other files the command reads (ground truth, prior, rig): no output may be one.
        reserved: stems no input may have (``combined``).
        extra_suffixes: further outputs per input (``.csv``): checked as well.
    """
    from .io.paths import check_outputs, same_file

    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"out_dir {out_dir}: is a file; give a folder")
    for d in folders:
        if _inside(out_dir, d):
            raise InputError(
                f"out_dir {out_dir}: inside the input folder {d} (or that folder); choose a folder outside the inputs"
            )
    seen: dict[str, Path] = {}
    pairs = []
    for p in paths:
        name = p.name if p.is_dir() else p.stem
        key = name.casefold()
        if key in seen:
            q = seen[key]
            if same_file(p, q):
                raise InputError(f"{p}: given twice (also as {q}); give each input once")
            qname = q.name if q.is_dir() else q.stem
            case = "" if qname == name else ", ignoring case"
            raise InputError(
                f"{q} and {p}: both would write {out_dir / (qname + suffix)} (same name '{qname}'{case}); "
                "rename one or run them into separate folders"
            )
        if key in reserved:
            raise InputError(
                f"{p}: its output {out_dir / (name + suffix)} would overwrite the combined report; rename the input"
            )
        seen[key] = p
        pairs.append((p, out_dir / (name + suffix)))
    outs = [o for _, o in pairs] + [o.with_suffix(sfx) for sfx in extra_suffixes for _, o in pairs]
    reads = [*paths, *(x for x in others if x is not None)]
    for o in outs:  # one call per output: its message names that output
        check_outputs({"out_dir": o}, reads)
    return out_dir, pairs


def _error_record(e: BaseException) -> tuple[str, int]:
    """One line and the exit code of an error raised by a workflow."""
    from .io.atomic import user_path

    if isinstance(e, PPPError):
        msg, code = str(e), e.exit_code
    elif isinstance(e, MemoryError):
        msg, code = f"out of memory: {str(e).strip() or 'the input is too large'}", 1
    elif isinstance(e, OSError):
        fn, se = getattr(e, "filename", None), getattr(e, "strerror", None)
        if isinstance(e, IsADirectoryError):
            se = "is a directory"
        msg, code = (f"{fn}: {se}" if fn is not None and se else str(e)), 1
    else:
        msg, code = f"unexpected error ({type(e).__name__}: {e})", 1
    line = "; ".join(x.strip() for x in user_path(msg).splitlines() if x.strip()) or type(e).__name__
    return line, code


def _run_one(fn, input, output, kwargs, reraise: bool) -> FileResult:
    t0 = time.perf_counter()
    name = Path(input).name if Path(input).is_dir() else Path(input).stem
    try:
        info = fn(Path(input), Path(output), dict(kwargs))
    except Exception as e:  # noqa: BLE001 (recorded: one failing input does not stop the others)
        if reraise:
            raise
        msg, code = _error_record(e)
        return FileResult(str(input), str(output), name, False, msg, code, time.perf_counter() - t0)
    return FileResult(str(input), str(output), name, True, None, 0, time.perf_counter() - t0, info)


# ----------------------------------------------------------------------------- triangulate
def _triangulate(input: Path, output: Path, kwargs: dict) -> dict:
    import numpy as np

    from .io.people import is_people_file

    people = kwargs.pop("people", False)
    config = kwargs.pop("config", None)
    src = recording_cameras(input) if input.is_dir() else [input]
    if people or (input.is_file() and is_people_file(input)):
        from .workflows import triangulate_people_file

        keep = ("prior", "rig", "keypoints", "skeleton", "fps", "units", "fmt")
        pr = triangulate_people_file(src, output, config, **{k: v for k, v in kwargs.items() if k in keep})
        info = pr.info
        return {
            "kind": "people",
            "method": getattr(pr.result, "params", {}).get("method"),
            "frames": int(info["frames"]),
            "people": int(info["people"]),
            "format": pr.format,
        }
    from .workflows import triangulate_file

    run = triangulate_file(src, output, config, **kwargs)
    res = run.result
    s = res.summary  # from the summary: a streamed run keeps no per-frame arrays
    px = float(s.get("mean_reproj_px", float("nan")))
    return {
        "kind": "single",
        "method": res.params["method"],
        "frames": int(s["frames"]),
        "views": int(s["views"]),
        "joints": len(s["filled_per_joint"]),
        "nan_frames": int(s["nan_frames"]),
        "nan_joints": int(s["nan_joints"]),
        "filled_joints": int(s["filled_joints"]),
        "mean_reproj_px": px if np.isfinite(px) else None,
        "streamed": bool(getattr(res, "stream", None)),
        "fps": float(s["fps"]),
        "format": run.fmt,
        "units": run.units,
        "smooth": bool(run.smooth),
        "warnings": [str(w) for w in s.get("warnings", [])],
    }


def triangulate_one(input, output, kwargs: dict, reraise: bool = False) -> FileResult:
    """Triangulate one input (a predictions file, a people file or a recording folder) into
    ``output`` with :func:`~ppp_toolkit.workflows.triangulate_file` (or
    :func:`~ppp_toolkit.workflows.triangulate_people_file` for a people file or with
    ``kwargs["people"]``).

    ``kwargs``: ``config`` (a :class:`~ppp_toolkit.triangulation.TriangulationConfig`) and the
    keyword arguments of ``triangulate_file`` (picklable values: paths, not loaded objects).
    Returns a :class:`FileResult` (an error is recorded, not raised, unless ``reraise``).
    """
    return _run_one(_triangulate, input, output, kwargs, reraise)


def triangulate_task(task: tuple) -> FileResult:
    """:func:`triangulate_one` of one task ``(input, output, kwargs)``: the function an engine
    maps (:meth:`ppp_toolkit.engine.Engine.map` calls ``fn(task)``)."""
    input, output, kwargs = task
    return triangulate_one(input, output, kwargs)


def _run_all(fn, task_fn, pairs, kwargs, engine, on_done, reraise) -> list[FileResult]:
    """Every ``(input, output)`` through ``fn`` here, or through ``engine.map(task_fn, ...)``
    (results in input order either way; ``on_done`` after each)."""
    results: list[FileResult] = []
    if engine is None:
        done = (fn(p, o, kwargs, reraise) for p, o in pairs)
    else:  # the tasks: (input, output, kwargs), small and picklable; paths as given
        done = engine.map(task_fn, [(p, o, kwargs) for p, o in pairs])
    for i, r in enumerate(done):
        results.append(r)
        if on_done is not None:
            on_done(i, len(pairs), r)
    return results


def _check_triangulate_options(kwargs: dict) -> None:
    """The option checks of ``triangulate_file`` that need no input, before any input is run
    (so a bad option is one usage error, not one failure per input)."""
    import numpy as np

    from .io.openpose import SOURCES

    fps = kwargs.get("fps", 30.0)
    if not (np.isfinite(float(fps)) and float(fps) > 0):
        raise InputError(f"fps: expected a frame rate > 0, got {float(fps):g}")
    units = kwargs.get("units")
    if units is not None and units not in ("mm", "m"):
        raise InputError(f"units: expected mm or m, got '{units}'")
    order = kwargs.get("smooth_order", 4)
    if int(order) != order or order < 1:
        raise InputError(f"smooth_order: expected an integer >= 1, got {order}")
    smooth = float(kwargs.get("smooth", 0.0))
    if not (np.isfinite(smooth) and smooth >= 0):
        raise InputError(f"smooth: expected a cutoff 0 < HZ < fps/2 (or 0 = off), got {smooth:g}")
    source = kwargs.get("source", "auto")
    if source not in SOURCES:
        raise InputError(f"source: expected one of {', '.join(SOURCES)}, got '{source}'")


def triangulate_many(
    inputs,
    out_dir,
    config=None,
    *,
    people: bool = False,
    on_done=None,
    reraise: bool = False,
    engine=None,
    **kwargs,
) -> BatchResult:
    """Triangulate every input into ``out_dir/<name>.<format>``.

    Args:
        inputs: predictions files, folders and glob patterns (:func:`expand_inputs`, with
            recording folders).
        out_dir: the output folder (created at the first output).
        config: the :class:`~ppp_toolkit.triangulation.TriangulationConfig` of every input.
        people: every input is several people (as ``triangulate_people_file``); a people file
            is always triangulated so.
        on_done: ``on_done(i, n, FileResult)`` after each input (the CLI prints a line).
        reraise: raise the first error instead of recording it (``--debug``; local runs only).
        engine: an :class:`ppp_toolkit.engine.Engine` to run the inputs on (one task per input,
            :func:`triangulate_task`); None: one after the other in this process.  The workers
            open the files themselves: relative paths are resolved in their working folder.
        **kwargs: the keyword arguments of :func:`~ppp_toolkit.workflows.triangulate_file`
            (``prior``, ``rig``, ``fmt`` (default ``npz``), ``units``, ``smooth``, ...); the same
            for every input.  ``progress`` and ``before_run`` are not passed on.

    Returns:
        :class:`BatchResult` (input order).  A failed input wrote nothing.
    """
    from .io.export import format_from_path

    kwargs = {k: v for k, v in kwargs.items() if k not in ("progress", "before_run")}
    fmt = (kwargs.get("fmt") or "npz").lower()
    format_from_path(Path("x." + fmt), fmt)  # a wrong format: one error, before any input
    kwargs["fmt"] = fmt
    _check_triangulate_options(kwargs)
    paths, folders = expand_inputs(inputs, recordings=True)
    others = [kwargs.get("rig"), kwargs.get("prior") if isinstance(kwargs.get("prior"), (str, Path)) else None]
    out_dir, pairs = plan_outputs(paths, folders, out_dir, "." + fmt, others=others)
    from .engine import LocalEngine

    ran_on = (engine if engine is not None else LocalEngine()).describe()  # one task per input
    kw = {**kwargs, "config": config, "people": people, "batch": {"engine": ran_on, "inputs": len(pairs)}}
    results = _run_all(triangulate_one, triangulate_task, pairs, kw, engine, on_done, reraise)
    return BatchResult("triangulate", out_dir, results)


# ----------------------------------------------------------------------------- score
def _score(input: Path, output: Path, kwargs: dict) -> dict:
    from .metrics.workflow import score_files

    frames_csv = kwargs.pop("frames_csv", False)
    res = score_files(input, json_out=output, csv_out=output.with_suffix(".csv") if frames_csv else None, **kwargs)
    rep = res.report
    st = rep.get("stream") or {}
    ins = rep.get("inputs") or {}
    return {
        "kind": rep.get("kind", "single-person"),
        "fields": list(rep["fields"]),
        "overall": {f: rep["overall"].get(f) for f in rep["fields"]},
        "pred_sha256": (ins.get("pred") or {}).get("sha256"),
        "gt": ins.get("gt"),
        "preds2d": ins.get("preds2d"),
        "prior": rep.get("prior"),
        "params": rep.get("params"),
        "ppp_label": rep.get("ppp_label"),
        "bone_reference": rep.get("bone_reference"),
        "method": (rep.get("pred_meta") or {}).get("method"),
        "csv": str(output.with_suffix(".csv")) if frames_csv else None,
        "chunk_frames": st.get("chunk_frames"),
    }


def score_one(input, output, kwargs: dict, reraise: bool = False) -> FileResult:
    """Score one poses file into the report ``output`` (.json) with
    :func:`~ppp_toolkit.metrics.workflow.score_files`.

    ``kwargs``: ``gt``, ``preds2d``, ``prior`` (paths), ``params``, ``people_params`` and
    ``frames_csv`` (also write the per-frame table next to the report, ``.csv``).  Returns a
    :class:`FileResult` whose ``info`` holds the report's fields and overall values.
    """
    return _run_one(_score, input, output, kwargs, reraise)


def score_task(task: tuple) -> FileResult:
    """:func:`score_one` of one task ``(input, output, kwargs)`` (what an engine maps)."""
    input, output, kwargs = task
    return score_one(input, output, kwargs)


def score_many(
    inputs,
    out_dir,
    *,
    gt=None,
    preds2d=None,
    prior=None,
    params=None,
    people_params=None,
    frames_csv: bool = False,
    on_done=None,
    reraise: bool = False,
    engine=None,
) -> BatchResult:
    """Score every poses file against the same ``gt`` (the leaderboard case: many submissions
    scored at once) into ``out_dir/<name>.json`` (+ ``<name>.csv`` with ``frames_csv``), then
    write the combined report ``out_dir/combined.json`` and ``combined.csv`` (:func:`combined_report`).

    Args:
        inputs: poses files, folders of them and glob patterns (:func:`expand_inputs`).
        gt, preds2d, prior, params, people_params: as :func:`~ppp_toolkit.metrics.workflow.score_files`,
            the same for every input.
        frames_csv: also write each input's per-frame table.
        on_done, reraise, engine: as :func:`triangulate_many` (tasks: :func:`score_task`).

    Returns:
        :class:`BatchResult` with the combined report's paths and columns.  The combined report
        is written whenever the inputs were run (failed inputs are rows with their error); a
        failed input wrote nothing.
    """
    from .io.paths import check_input_files, check_outputs
    from .metrics.params import Params

    params = (params or Params()).validate()  # bad thresholds: one error, before any input
    if people_params is not None:
        people_params.validate()
    check_input_files({"gt": gt, "preds2d": preds2d, "prior": prior})
    for name, v in (("gt", gt), ("preds2d", preds2d), ("prior", prior)):
        if v is not None and not Path(v).exists():
            raise InputError(f"{name} {v}: no such file")
    paths, folders = expand_inputs(inputs)
    others = [gt, preds2d, prior]
    out_dir, pairs = plan_outputs(
        paths,
        folders,
        out_dir,
        ".json",
        others=others,
        reserved=(COMBINED_NAME,),
        extra_suffixes=(".csv",) if frames_csv else (),
    )
    cj, cc = out_dir / f"{COMBINED_NAME}.json", out_dir / f"{COMBINED_NAME}.csv"
    check_outputs({"out_dir": cj}, [*paths, *(x for x in others if x is not None)])
    check_outputs({"out_dir": cc}, [*paths, *(x for x in others if x is not None)])
    from .engine import LocalEngine

    ran_on = (engine if engine is not None else LocalEngine()).describe()  # one task per input
    kw = {
        "gt": gt,
        "preds2d": preds2d,
        "prior": prior,
        "params": params,
        "people_params": people_params,
        "frames_csv": frames_csv,
        "batch": {"engine": ran_on, "inputs": len(pairs)},  # into each report's stream
    }
    results = _run_all(score_one, score_task, pairs, kw, engine, on_done, reraise)
    rep = combined_report(results, params=params, gt=gt, preds2d=preds2d, prior=prior, engine=ran_on)
    from .io.atomic import atomic_group, atomic_write_text
    from .metrics.workflow import write_report_json

    with atomic_group():  # both or neither
        write_report_json(cj, rep)
        atomic_write_text(cc, combined_csv(rep))
    return BatchResult("score", out_dir, results, cj, cc, list(rep["columns"]), list(rep["headline"]))


def _fields(results: list[FileResult]) -> tuple[list[str], str]:
    """The metric fields of the combined report (the reports' fixed order) and the kind."""
    fields: list[str] = []
    kind = "single-person"
    for r in results:
        if r.ok:
            kind = r.info.get("kind", kind)
            fields += [f for f in r.info["fields"] if f not in fields]
    return fields, kind


def headline_fields(fields: list[str], kind: str) -> list[str]:
    """The fields shown in the terminal table: ``n_frames`` and the metrics the registry shows
    in its terminal leaderboard table (``"board" in Metric.tables``: MPJPE, PA-MPJPE, PPP@R,
    JDR), in the reports' order, for one person; :data:`PEOPLE_HEADLINE` for several."""
    if kind == "multi-person":
        return [f for f in PEOPLE_HEADLINE if f in fields]
    from .metrics.registry import find

    def shown(f):
        m = find(f)
        return m is not None and (m.key == "n_frames" or "board" in m.tables)

    return [f for f in fields if shown(f)]


def combined_report(
    results: list[FileResult], *, params=None, gt=None, preds2d=None, prior=None, engine: dict | None = None
) -> dict:
    """The combined report of a ``score`` batch (``data_specs/combined-report.md``).

    One row per input in input order, columns in a fixed order: :data:`COMBINED_HEAD`, the
    reports' metric fields (the registry's order, as in each report's ``fields``),
    :data:`COMBINED_TAIL`.  A failed input's row has ``status`` ``failed``, null metrics and its
    error.  No row combines the inputs: they are alternatives scored against one ground truth
    (submissions), not parts of one prediction.  ``stream`` says how the batch ran: ``engine``
    (the :meth:`~ppp_toolkit.engine.Engine.describe` of the engine the inputs ran on, one task
    each; None: the local engine), ``tasks``, and each input's ``chunk_frames`` (its report's;
    0 = read whole, null = failed), in row order.
    """
    from .engine import LocalEngine
    from .io.store import provenance

    fields, kind = _fields(results)
    cols = [*COMBINED_HEAD, *fields, *COMBINED_TAIL]
    rows = []
    for r in results:
        row: dict = {"name": r.name, "input": r.input, "status": "ok" if r.ok else "failed"}
        ov = r.info.get("overall", {}) if r.ok else {}
        row.update({f: ov.get(f) for f in fields})
        row.update(
            {
                "pred_sha256": r.info.get("pred_sha256") if r.ok else None,
                "report": r.output if r.ok else None,
                "error": r.error,
            }
        )
        rows.append(row)
    first = next((r.info for r in results if r.ok), {})
    prov = provenance(inputs=(), params={} if params is None else params.to_dict())
    return {
        "format": "ppp-combined-report",
        "format_version": 1,
        "kind": kind,
        "toolkit": {"name": "ppp_toolkit", "version": prov["version"]},
        "time": prov["time"],
        "command": prov["command"],
        "gt": first.get("gt") or (None if gt is None else {"path": str(gt), "sha256": None}),
        "preds2d": first.get("preds2d") or (None if preds2d is None else {"path": str(preds2d), "sha256": None}),
        "prior": first.get("prior") or (None if prior is None else {"path": str(prior)}),
        "params": first.get("params") or ({} if params is None else params.to_dict()),
        "ppp_label": first.get("ppp_label"),
        "counts": {"inputs": len(results), "ok": sum(r.ok for r in results), "failed": sum(not r.ok for r in results)},
        "columns": cols,
        "headline": headline_fields(fields, kind),
        "rows": rows,
        "failed": [r.input for r in results if not r.ok],
        "stream": {
            "engine": engine if engine is not None else LocalEngine().describe(),
            "tasks": len(results),
            "chunk_frames": [r.info.get("chunk_frames") if r.ok else None for r in results],
        },
    }


def combined_csv(rep: dict) -> str:
    """The combined report's rows as CSV: the columns in order, raw values, '' for null."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(rep["columns"])
    for row in rep["rows"]:
        w.writerow(["" if row[c] is None else row[c] for c in rep["columns"]])
    return buf.getvalue()
