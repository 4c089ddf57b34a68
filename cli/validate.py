"""``ppp validate``: held-out-camera reprojection error per method -- accuracy without ground truth."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import (
    FpsOption,
    JointMapOption,
    KeypointsOption,
    PriorOption,
    RigOption,
    SkeletonOption,
    SourceOption,
    ThreadsOption,
    console,
    guard,
    parse_float_list,
)

CSV_FIELDS = ("method", "camera", "joint", "n", "mean_px", "median_px", "filled")
#: library parameter names -> the flags that set them (for error messages)
FLAGS = {"min_views": "--min-views", "min_confidence": "--min-confidence", "methods": "--method"}


def _methods_callback(value):
    """Check the method specs at parse time: a bad spec is a usage error (exit 2)."""
    if value:
        from ppp_toolkit.errors import InputError
        from ppp_toolkit.validate import parse_method_specs

        try:
            parse_method_specs(value)
        except InputError as e:
            raise typer.BadParameter(str(e)) from None
    return value


def validate(
    preds: Annotated[
        list[Path],
        typer.Argument(
            help="Predictions file (.npz/.h5) with >= 3 cameras, or one OpenPose JSON folder per camera (with --rig)."
        ),
    ],
    method: Annotated[
        Optional[list[str]],
        typer.Option(
            "--method",
            callback=_methods_callback,
            help="Method spec, repeatable: lt, at, at:robust, ht, ht:plain (NAME[:robust|:plain]; no variant = triangulate's default: AT plain, HT robust). Default: at and ht.",
        ),
    ] = None,
    prior: PriorOption = None,
    lambdas: Annotated[
        Optional[str],
        typer.Option(
            "--lambdas", help="HT prior weights, one per hop of the prior, e.g. 0.03,0,0.003 (default: the prior's)."
        ),
    ] = None,
    min_views: Annotated[
        int,
        typer.Option(
            "--min-views",
            help="Views a joint needs among the V - 1 cameras left; below it LT/AT give NaN and HT fills it from the prior.",
        ),
    ] = 2,
    min_confidence: Annotated[
        float,
        typer.Option(
            "--min-confidence",
            help="Compare a held-out detection only when its confidence is >= this (and > 0); 0 = every detection. The triangulation still uses every point.",
        ),
    ] = 0.0,
    json_out: Annotated[
        Optional[Path], typer.Option("--json", help="Write the report (JSON, data_specs/validate.md).")
    ] = None,
    csv_out: Annotated[
        Optional[Path],
        typer.Option("--csv", help="Write one row per (method, camera, joint), plus COMBINED rows (CSV)."),
    ] = None,
    rig: RigOption = None,
    keypoints: KeypointsOption = None,
    source: SourceOption = "auto",
    joint_map: JointMapOption = None,
    skeleton: SkeletonOption = "h36m17",
    fps: FpsOption = 30.0,
    threads: ThreadsOption = 0,
    backend: Annotated[
        str, typer.Option("--backend", help="numba (compiled kernels, default) or numpy (the vectorised reference).")
    ] = "numba",
):
    """Held-out-camera reprojection: triangulate without each camera in turn, reproject into it, compare with its detections (px)."""
    with guard():
        from ppp_toolkit.errors import InputError
        from ppp_toolkit.io.openpose import load_predictions_any
        from ppp_toolkit.io.store import provenance
        from ppp_toolkit.validate import DEFAULT_METHODS, check_inputs, held_out_reprojection, parse_method_specs

        if not fps > 0:
            raise InputError(f"--fps: expected a frame rate > 0, got {fps:g}")
        specs = parse_method_specs(method or list(DEFAULT_METHODS))
        lam = parse_float_list(lambdas, "--lambdas")
        inputs = [*preds, *([rig] if rig is not None else []), *([prior] if prior is not None else [])]
        from ppp_toolkit.io.paths import check_input_files

        check_input_files({"rig": rig, "prior": prior})
        _check_outputs({"--json": (json_out, ".json"), "--csv": (csv_out, ".csv")}, inputs, InputError)
        p = load_predictions_any(
            preds, rig=rig, keypoints=keypoints, skeleton=skeleton, fps=fps, source=source, joint_map=joint_map
        )
        kw = dict(prior=prior, lambdas=lam, min_views=min_views, threads=threads, backend=backend)
        try:  # a bad input fails before the message below; library names -> flags
            check_inputs(p, specs, min_confidence, **kw)
        except InputError as e:
            msg = str(e)
            for name, flag in FLAGS.items():
                if msg.startswith(name + ":"):
                    raise InputError(flag + msg[len(name) :]) from None
            raise
        if backend == "numba":
            from ppp_toolkit.triangulation.kernels import cache_ready

            if cache_ready() is False:
                console.print("compiling the triangulation kernels (first run only, ~15 s) ...")
        res = held_out_reprojection(p, methods=specs, min_confidence=min_confidence, **kw)
        d = None
        if json_out is not None or csv_out is not None:
            prov = provenance(inputs=inputs, params=res.params)
            d = res.to_dict(provenance=prov)
        from ppp_toolkit.io.atomic import atomic_group

        with atomic_group():  # both outputs or neither
            if json_out is not None:
                _write_json(json_out, d)
            if csv_out is not None:
                _write_csv(csv_out, res.rows())
        _print(res, _source(preds), json_out, csv_out)


def _check_outputs(outs: dict, inputs, InputError) -> None:
    """The shared rule (not an input, not twice, writable) and the suffix of each output."""
    from ppp_toolkit.io.paths import check_outputs

    for flag, (path, _) in outs.items():  # an input is never overwritten, whatever its suffix
        check_outputs({flag: path}, inputs)
    for flag, (path, sfx) in outs.items():
        if path is not None and path.suffix.lower() != sfx:
            raise InputError(f"{flag} {path}: expected a {sfx} file")
    check_outputs({flag: path for flag, (path, _) in outs.items()}, inputs)


def _write_json(path: Path, d: dict) -> None:
    import json

    from ppp_toolkit.io.atomic import atomic_write_text

    atomic_write_text(path, json.dumps(d, indent=1, allow_nan=False) + "\n")


def _write_csv(path: Path, rows: list[dict]) -> None:
    import pandas as pd

    from ppp_toolkit.io.atomic import atomic_path

    with atomic_path(path, suffix=".csv") as tmp:
        pd.DataFrame(rows, columns=list(CSV_FIELDS)).to_csv(tmp, index=False, float_format="%.6g")


def _source(preds: list[Path]) -> str:
    if len(preds) == 1:
        return str(preds[0])
    parents = {p.parent for p in preds}
    return f"{len(preds)} folders in {parents.pop()}" if len(parents) == 1 else ", ".join(str(p) for p in preds)


def _fmt(v) -> str:
    return "–" if v is None else f"{v:.1f}"


def _table(title: str, key: str, rows: dict, overall: dict, common: dict | None, methods: list):
    from functools import partial

    from rich import box
    from rich.table import Table

    t = partial(Table, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)(title=title)
    t.add_column(key, no_wrap=True)
    for m in methods:
        t.add_column(f"{m}\nmean", justify="right")
        t.add_column(f"{m}\nmedian", justify="right")
    t.add_column("points", justify="right")

    def npts(ns):
        return str(ns[0]) if len(set(ns)) == 1 else "/".join(str(n) for n in ns)

    names = [r[key] for r in rows[methods[0]]]
    for i, name in enumerate(names):
        cells = []
        for m in methods:
            cells += [_fmt(rows[m][i]["mean_px"]), _fmt(rows[m][i]["median_px"])]
        t.add_row(name, *cells, npts([rows[m][i]["n"] for m in methods]))
    cells = []
    for m in methods:
        cells += [_fmt(overall[m]["mean_px"]), _fmt(overall[m]["median_px"])]
    t.add_row("overall", *cells, npts([overall[m]["n"] for m in methods]), style="bold", end_section=common is None)
    if common is not None:
        cells = []
        for m in methods:
            cells += [_fmt(common["overall"][m]["mean_px"]), _fmt(common["overall"][m]["median_px"])]
        t.add_row("overall, common points", *cells, str(common["n"]), style="bold")
    return t


def _print(res, source: str, json_out, csv_out) -> None:
    V, F, J = res.shape
    ms = res.methods
    ov = res.overall()
    com = res.common()
    same = len({ov[m]["n"] for m in ms}) == 1 and com["n"] == ov[ms[0]]["n"]
    common = None if same else com
    console.print(
        f"{source}: {F} frames, {V} cameras, {J} joints; each camera held out in turn, triangulated "
        f"from the other {V - 1}",
        highlight=False,
    )
    console.print(
        _table("held-out-camera reprojection error (px) per camera", "camera", res.per_camera(), ov, common, ms)
    )
    console.print(_table("per joint (px; all held-out cameras)", "joint", res.per_joint(), ov, common, ms))
    tri = res.triangulated()
    console.print(
        f"held-out 3D joints ({V} x {F} x {J}): "
        + "; ".join(f"{m} {tri[m]['nan']} NaN, {tri[m]['filled']} filled from the prior" for m in ms),
        highlight=False,
    )
    b = res.best()
    if b["method"] is not None:
        on = f"the {com['n']} points every method evaluated" if b["basis"] == "common" else "each method's own points"
        console.print(
            f"[bold]best overall: {b['method']}[/] (lowest mean, {b['mean_px']:.2f} px; median "
            f"{b['median_px']:.2f} px; on {on})",
            highlight=False,
        )
    for p, what in ((json_out, "report"), (csv_out, "per (method, camera, joint) table")):
        if p is not None:
            console.print(f"wrote {what}: {p}", highlight=False)
