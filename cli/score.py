"""``ppp score``: 3D poses (+ ground truth, + 2D predictions) -> MPJPE family, PPP@R, PCP, JDR."""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import ENGINE_FLAGS, EngineOption, SchedulerOption, WorkersOption, console, engine_from_options, guard

#: library parameter -> this command's flag (library messages name parameters)
FLAGS = {
    "chunk_frames": "--chunk-frames",
    "gt": "--gt",
    "preds2d": "--preds2d",
    "prior": "--prior",
    "R": "--R",
    "by": "--by",
    "head_size_px": "--head-size",
    "bone_reference": "--bone-ref",
    "pck_threshold_mm": "--pck-threshold",
    "pck_frame": "--pck-frame",
    "jdr_factor": "--jdr-factor",
    "pcp_alpha": "--pcp-alpha",
    "max_distance_mm": "--match-distance",
    **ENGINE_FLAGS,
    # the library's messages that name a threshold in words
    "PCK threshold": "--pck-threshold",
    "JDR factor": "--jdr-factor",
    "PCP alpha": "--pcp-alpha",
    "bone reference": "--bone-ref",
}


@contextmanager
def flags(names: dict[str, str]):
    """Re-render a library error that names parameters with this command's flags."""
    from ppp_toolkit.metrics.params import rename_params

    try:
        yield
    except Exception as e:  # noqa: BLE001 (re-raised, renamed where it names parameters)
        renamed = rename_params(e, names)
        if renamed is e:
            raise
        raise renamed from None


def score(
    pred3d: Annotated[
        list[Path],
        typer.Argument(
            help="Predicted 3D poses file (.npz/.h5), e.g. from `ppp triangulate`; with --out-dir several (files, folders, glob patterns), each scored against the same --gt."
        ),
    ],
    gt: Annotated[
        Optional[Path],
        typer.Option(
            "--gt", help="Ground truth: a poses file, or a predictions file holding joints3d_gt (from `ppp simulate`)."
        ),
    ] = None,
    prior: Annotated[
        Optional[Path],
        typer.Option("--prior", help="Prior bundle with occupancy matrices (default: the shipped prior)."),
    ] = None,
    R: Annotated[
        Optional[list[float]],
        typer.Option("--R", help="PPP bone-length tolerance |len/ref - 1| <= R; repeat for several (default 0.2)."),
    ] = None,
    by: Annotated[str, typer.Option("--by", help="Summary groups: action, subject or sequence.")] = "action",
    json_out: Annotated[
        Optional[Path], typer.Option("--json", help="Write the full report (JSON, data_specs/report.md).")
    ] = None,
    csv_out: Annotated[
        Optional[Path], typer.Option("--csv", help="Write one row per frame with each metric (CSV).")
    ] = None,
    preds2d: Annotated[
        Optional[Path], typer.Option("--preds2d", help="2D predictions file with keypoints2d_gt, for JDR.")
    ] = None,
    head_size: Annotated[
        Optional[float],
        typer.Option("--head-size", help="JDR: fixed head size in pixels (default: per-frame GT head-neck distance)."),
    ] = None,
    bone_ref: Annotated[
        str,
        typer.Option(
            "--bone-ref",
            help="PPP bone reference: auto (GT if --gt, else self), gt, self (per-subject median of the prediction), prior (prior's median).",
        ),
    ] = "auto",
    pck_threshold: Annotated[float, typer.Option("--pck-threshold", help="PCK3D threshold in mm.")] = 150.0,
    pck_frame: Annotated[
        str, typer.Option("--pck-frame", help="PCK/AUC on 'absolute' or 'root_relative' errors.")
    ] = "absolute",
    jdr_factor: Annotated[
        float, typer.Option("--jdr-factor", help="JDR: detected when the 2D error <= factor x head size.")
    ] = 0.5,
    pcp_alpha: Annotated[
        float, typer.Option("--pcp-alpha", help="PCP: both endpoints within alpha x limb length.")
    ] = 0.5,
    match_distance: Annotated[
        float,
        typer.Option(
            "--match-distance", min=1e-9, help="Several people: no match beyond this MPJPE in mm (people file --gt)."
        ),
    ] = 500.0,
    out_dir: Annotated[
        Optional[Path],
        typer.Option(
            "--out-dir",
            help="Many predictions at once (the leaderboard case): DIR/<name>.json per input and the combined report DIR/combined.json and .csv (see combined-report.md in data_specs); a failing input does not stop the others.",
        ),
    ] = None,
    frames_csv: Annotated[
        bool,
        typer.Option("--frames-csv", help="With --out-dir: also write each input's per-frame table DIR/<name>.csv."),
    ] = False,
    engine: EngineOption = "local",
    scheduler: SchedulerOption = None,
    workers: WorkersOption = None,
    chunk_frames: Annotated[
        Optional[int],
        typer.Option(
            "--chunk-frames",
            help="One .h5 input is scored streamed, whole sequences of about this many frames a task (bounded memory, the same report; default 65536; 0 = read it whole).",
        ),
    ] = None,
):
    """Score 3D poses: MPJPE / PA / N-MPJPE / PCK / AUC, PPP@R (plausibility), PCP, and JDR of 2D predictions."""
    import contextlib

    with guard(FLAGS), flags(FLAGS), contextlib.ExitStack() as stack:
        from ppp_toolkit.io.paths import check_input_files
        from ppp_toolkit.metrics.params import Params
        from ppp_toolkit.metrics.workflow import score_files

        _check_mode(pred3d, out_dir, json_out, csv_out, frames_csv)
        if out_dir is None:
            check_input_files({"pred3d": pred3d[0], "gt": gt, "preds2d": preds2d, "prior": prior})

        params = Params(
            R=tuple(R) if R else (0.2,),
            pck_threshold_mm=pck_threshold,
            pck_frame=pck_frame,
            jdr_factor=jdr_factor,
            head_size_px=head_size,
            pcp_alpha=pcp_alpha,
            by=by,
            bone_reference=bone_ref,
        )
        from ppp_toolkit.metrics.people import PeopleParams

        # --engine: the sequences of a streamed .h5 input, or the inputs of --out-dir, run as tasks there
        eng = stack.enter_context(engine_from_options(engine, scheduler, workers))
        if out_dir is not None:  # many inputs, one report each + the combined report (ppp_toolkit/batch.py)
            _batch(
                pred3d,
                out_dir,
                engine=eng,
                gt=gt,
                preds2d=preds2d,
                prior=prior,
                params=params,
                people_params=PeopleParams(max_distance_mm=match_distance, pcp_alpha=pcp_alpha),
                frames_csv=frames_csv,
            )
            return
        res = score_files(
            pred3d[0],
            gt=gt,
            preds2d=preds2d,
            prior=prior,
            params=params,
            json_out=json_out,
            csv_out=csv_out,
            people_params=PeopleParams(max_distance_mm=match_distance, pcp_alpha=pcp_alpha),
            engine=eng,
            chunk_frames=chunk_frames,
        )
        if res.report.get("kind") == "multi-person":
            print_people_report(res.report, json_out, csv_out)
        else:
            print_report(res.report, json_out, csv_out)


def _check_mode(pred3d, out_dir, json_out, csv_out, frames_csv) -> None:
    """One input (its report with --json / --csv) or many (``--out-dir``): the usage errors (exit 2)."""
    from .common import die

    if out_dir is not None:
        for flag, v in (("--json", json_out), ("--csv", csv_out)):
            if v is not None:
                die(
                    f"{flag} names one file: with --out-dir every input's report is DIR/<name>.json "
                    "(--frames-csv adds DIR/<name>.csv)",
                    2,
                )
        return
    if frames_csv:
        die("--frames-csv is for --out-dir; with one input write its per-frame table with --csv FILE", 2)
    pattern = next((p for p in pred3d if any(c in str(p) for c in "*?[") and not p.exists()), None)
    if pattern is not None:
        die(f"{pattern}: a glob pattern stands for several inputs: give --out-dir DIR", 2)
    if len(pred3d) > 1:
        die(f"{len(pred3d)} poses files: give --out-dir DIR (one report per input and the combined report)", 2)


def _batch(pred3d, out_dir, **kwargs) -> None:
    """``--out-dir``: :func:`ppp_toolkit.batch.score_many`, a line per input, the combined table,
    then exit 1 naming the failed inputs."""
    from ppp_toolkit.batch import score_many

    from .common import STATE, exit_if_failed, print_input_error

    def done(i, n, r):
        if r.ok:
            console.print(
                f"[{i + 1}/{n}] {r.input} -> {r.output} ({r.seconds:.1f} s)",
                highlight=False,
                markup=False,
                soft_wrap=True,
            )
        else:
            print_input_error(r, FLAGS)

    res = score_many(pred3d, out_dir, on_done=done, reraise=STATE["debug"], **kwargs)
    print_combined(res)
    exit_if_failed(res, "no report for them")


def print_combined(res) -> None:
    """One row per input with the headline fields (the combined report's order)."""
    from functools import partial

    from rich import box
    from rich.markup import escape
    from rich.table import Table

    from ppp_toolkit.metrics.registry import find

    Table = partial(Table, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)  # noqa: N806

    def short(f):
        m = find(f)
        return (m.short if m is not None and m.short and "@" not in f else None) or f

    t = Table(title=f"ppp score -> {escape(str(res.out_dir))}/ ({len(res.succeeded)} of {len(res.results)} scored)")
    t.add_column("input", no_wrap=True)
    for f in res.headline:
        t.add_column(short(f), justify="right", no_wrap=True)
    for r in res.results:
        if not r.ok:
            t.add_row(escape(r.name), *(["failed"] if res.headline else []), style="red")
            continue
        ov = r.info["overall"]
        t.add_row(escape(r.name), *[_fmt(ov.get(f), f) for f in res.headline])
    console.print(t)
    console.print(
        f"wrote combined report: {res.combined_json}, {res.combined_csv}", highlight=False, markup=False, soft_wrap=True
    )


# ----------------------------------------------------------------------------- printing
def _fmt(v, field=""):
    from ppp_toolkit.metrics.registry import percent_field

    if v is None:
        return "–"
    if isinstance(v, int):
        return str(v)
    if percent_field(field) or field.startswith(("outside", "fail", "rate")):
        return f"{100 * v:.1f}%"
    return f"{v:.2f}"


def print_report(d: dict, json_out=None, csv_out=None) -> None:
    """The report's overall values, the per-group and per-joint tables (columns from the registry)."""
    from functools import partial

    from rich import box
    from rich.table import Table

    from ppp_toolkit.metrics.registry import find, units

    Table = partial(Table, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)  # noqa: N806 (fits 80 columns)

    def shows(f, table):
        m = find(f)
        return m is not None and table in m.tables

    def short(f):
        m = find(f)
        return (m.short if m is not None and m.short and "@" not in f else None) or f

    label = d.get("ppp_label") or "PPP"
    ov = d["overall"]
    t = Table(title=f"ppp score — {d['inputs']['pred']['path']} ({ov['n_frames']} frames; {label})", show_header=True)
    t.add_column("metric")
    t.add_column("value", justify="right")
    unit = units()
    for f in d["fields"]:
        t.add_row(f + (f" ({unit[f]})" if f in unit else ""), _fmt(ov[f], f))
    console.print(t)
    # per group
    rows = d["groups"]["rows"]
    keep = [f for f in d["fields"] if shows(f, "groups")]
    g = Table(title=f"per {d['groups']['by']}")
    g.add_column(d["groups"]["by"], no_wrap=True)
    for f in keep:
        g.add_column(short(f), justify="right", no_wrap=True)
    for r in rows:
        style = "bold" if r["group"] == "COMBINED" else None
        g.add_row(str(r["group"]), *[_fmt(r[f], f) for f in keep], style=style)
    console.print(g)
    # per joint
    pj = d["per_joint"]
    jf = [f for f in pj["fields"] if f != "joint" and shows(f, "joints")]
    if len(jf) > 1:
        j = Table(title="per joint")
        j.add_column("joint")
        for f in jf:
            j.add_column(f, justify="right")
        for r in pj["rows"]:
            j.add_row(r["joint"], *[_fmt(r[f], f) for f in jf], style="bold" if r["joint"] == "COMBINED" else None)
        console.print(j)
    # failures
    fl = d.get("failures") or {}
    if fl:
        parts = []
        for k, lst in fl.items():
            if lst:
                name = "bone" if k.startswith("bones") else "joint"
                parts.append(f"{k}: " + ", ".join(f"{x[name]} {_fmt(x['rate'], 'rate')}" for x in lst[:3]))
        if parts:
            console.print(
                "[bold]most frequent PPP failures[/] (share of frames) — " + "; ".join(parts), highlight=False
            )
    for p, what in ((json_out, "report"), (csv_out, "per-frame table")):
        if p is not None:
            console.print(f"wrote {what}: {p}", highlight=False)


def print_people_report(d: dict, json_out=None, csv_out=None) -> None:
    """A multi-person report: the overall values, then one row per ground-truth person + COMBINED."""
    from functools import partial

    from rich import box
    from rich.table import Table

    Table = partial(Table, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)  # noqa: N806 (fits 80 columns)
    ov = d["overall"]
    share = ("recall", "pcp", "ap@", "recall@")
    fmt = lambda f, v: _fmt(v) if v is None or not f.startswith(share) else f"{100 * v:.1f}%"
    t = Table(title=f"ppp score (several people) — {d['inputs']['pred']['path']} ({ov['n_frames']} frames)")
    t.add_column("metric")
    t.add_column("value", justify="right")
    for f in d["fields"]:
        t.add_row(f + (" (mm)" if f == "mpjpe" else ""), fmt(f, ov[f]))
    console.print(t)
    short = {"n_frames": "frames", "n_matched": "found", "pcp_strict": "strict", "id_switches": "idsw"}
    short.update({"n_tracks": "trk", "mpjpe": "mpjpe"})
    p = Table(title="per person (mpjpe mm; pcp: mean rule, strict: both ends; idsw: id switches)")
    cols = list(d["people"]["fields"])
    for f in cols:
        p.add_column(short.get(f, f), justify="left" if f == "person" else "right", no_wrap=True)
    for r in d["people"]["rows"]:
        p.add_row(
            *[str(r[f]) if f == "person" else fmt(f, r[f]) for f in cols],
            style="bold" if r["person"] == "COMBINED" else None,
        )
    console.print(p)
    console.print(
        f"ap@T / recall@T: predictions ranked by {d.get('score_source', '?')}, correct when MPJPE <= T mm",
        highlight=False,
    )
    for path, what in ((json_out, "report"), (csv_out, "per-frame table")):
        if path is not None:
            console.print(f"wrote {what}: {path}", highlight=False)
