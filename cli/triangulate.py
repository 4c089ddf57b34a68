"""``ppp triangulate``: 2D predictions + cameras -> 3D poses (LT, AT or Holistic HT)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ppp_toolkit.triangulation.config import BACKENDS
from ppp_toolkit.triangulation.methods import REGISTRY

from .common import (
    ENGINE_FLAGS,
    CompressOption,
    EngineOption,
    FpsOption,
    JointMapOption,
    KeypointsOption,
    PriorOption,
    RigOption,
    SchedulerOption,
    SkeletonOption,
    SourceOption,
    ThreadsOption,
    WorkersOption,
    announce_compile,
    choices,
    console,
    die,
    engine_from_options,
    err_console,
    guard,
    parse_float_list,
    parse_int_list,
)
from .simulate import FramesBar

PROGRESS_MIN_FRAMES = 20000
#: --method / --backend choices, from the method registry and the config (a wrong value is a usage error, exit 2)
MethodChoice = choices("MethodChoice", REGISTRY)
BackendChoice = choices("BackendChoice", BACKENDS)
METHOD_HELP = "; ".join(f"{m.name}: {m.description}" for m in REGISTRY.values())


def triangulate(
    preds: Annotated[
        list[Path],
        typer.Argument(
            help="Predictions file (.npz/.h5): keypoints2d, confidence and cameras (e.g. from `ppp simulate`), or one detector output per camera with --rig: OpenPose JSON folders, MMPose JSON, DeepLabCut .h5/.csv, SLEAP .slp."
        ),
    ],
    out: Annotated[
        Optional[Path],
        typer.Option("--out", "-o", help="Output poses file: .npz or .h5 (or .trc / .c3d / .csv, see --format)."),
    ] = None,
    out_dir: Annotated[
        Optional[Path],
        typer.Option(
            "--out-dir",
            help="Many inputs at once (files, folders, glob patterns; README 'Many files at once'): one DIR/<name>.<format> per input (default format npz); a failing input does not stop the others.",
        ),
    ] = None,
    method: Annotated[MethodChoice, typer.Option("--method", help=METHOD_HELP + ".")] = "ht",
    prior: PriorOption = None,
    lambdas: Annotated[
        Optional[str],
        typer.Option(
            "--lambdas",
            help="HT prior weights, one per hop, e.g. 0.1,0.05,0.05 (default: tuned values stored in the prior).",
        ),
    ] = None,
    hops: Annotated[
        Optional[str], typer.Option("--hops", help="KCS hops of the prior to use, e.g. 0,1,2 (default: the prior's).")
    ] = None,
    dims: Annotated[
        Optional[str], typer.Option("--dims", help="PCA components per hop, e.g. 25,20,15 (default: the prior's).")
    ] = None,
    min_views: Annotated[
        int,
        typer.Option(
            "--min-views", help="Views a joint needs; below it LT/AT give NaN and HT fills it from the prior."
        ),
    ] = 2,
    robust: Annotated[
        Optional[bool],
        typer.Option(
            "--robust/--no-robust",
            help="Down-weight outlier views (Cauchy IRLS) for AT and HT (default: on for HT, off for AT).",
        ),
    ] = None,
    rooting: Annotated[
        Optional[str],
        typer.Option(
            "--rooting",
            help="HT prior rooting: self (prior on Y minus its own pelvis, default) or at (the paper's: AT pelvis).",
        ),
    ] = None,
    robust_scale: Annotated[
        str,
        typer.Option(
            "--robust-scale",
            help="Cauchy scale: auto (default: 2.43 × the median first-pass residual, bounded; 10 px at f = 1150 on the simulated typical preset) or a number in normalised image units (pixels / focal length, e.g. 0.0087).",
        ),
    ] = "auto",
    adapt: Annotated[
        bool,
        typer.Option(
            "--adapt/--no-adapt",
            help="HT: self-calibrate the prior's mean to each sequence's own shape (first-pass robust AT) when it has at least --adapt-min-frames frames.",
        ),
    ] = True,
    adapt_min_frames: Annotated[
        Optional[int], typer.Option("--adapt-min-frames", help="HT: frames a sequence needs for --adapt (default 20).")
    ] = None,
    ppca_beta: Annotated[
        Optional[float],
        typer.Option(
            "--ppca-beta",
            help="HT: weight of the probabilistic-PCA penalty inside the prior's subspaces (0 = the paper's prior; default 1).",
        ),
    ] = None,
    normalization: Annotated[
        Optional[str], typer.Option("--normalization", help="DLT row normalisation: angle (default) or metric.")
    ] = None,
    up: Annotated[
        str,
        typer.Option(
            "--up",
            help="World up for HT's body frame: auto (the cameras' mean image-up when they agree on an axis, else estimated from the AT poses), x, y, z, -x, -y, -z or a,b,c.",
        ),
    ] = "auto",
    units: Annotated[
        Optional[str],
        typer.Option("--units", help="Units of the written joints3d: mm or m (default: m for .trc, mm otherwise)."),
    ] = None,
    fmt: Annotated[
        Optional[str],
        typer.Option(
            "--format",
            help="Output format: npz, h5, trc (OpenSim), c3d (biomechanics; the c3d extra) or csv (tidy); default from the suffix of --out.",
        ),
    ] = None,
    rig: RigOption = None,
    keypoints: KeypointsOption = None,
    source: SourceOption = "auto",
    joint_map: JointMapOption = None,
    skeleton: SkeletonOption = "h36m17",
    fps: FpsOption = 30.0,
    smooth: Annotated[
        float,
        typer.Option(
            "--smooth",
            help="Temporal smoothing: zero-phase Butterworth low-pass of the 3D trajectories with this cut-off in Hz, per trial (after an isolated-outlier step); 0 = off.",
        ),
    ] = 0.0,
    smooth_order: Annotated[int, typer.Option("--smooth-order", help="Order of the --smooth Butterworth filter.")] = 4,
    temporal_cutoff: Annotated[
        Optional[float],
        typer.Option(
            "--temporal-cutoff",
            help="sht: weight of the temporal term as an equivalent cut-off in Hz (the same at any frame rate; default 4).",
        ),
    ] = None,
    temporal_order: Annotated[
        Optional[int],
        typer.Option("--temporal-order", help="sht: finite difference of the temporal term, 1 or 2 (default 2)."),
    ] = None,
    bone_weight: Annotated[
        Optional[float],
        typer.Option(
            "--bone-weight",
            help="sht: weight of the term holding each bone at the sequence's own length (dimensionless; 0 = off; default 0.2).",
        ),
    ] = None,
    prior_weight: Annotated[
        Optional[float],
        typer.Option(
            "--prior-weight",
            help="sht: the anatomy prior's weight in the joint solve, a factor on λ (1 = per-frame HT's; default 0.2).",
        ),
    ] = None,
    lag: Annotated[
        Optional[int],
        typer.Option(
            "--lag",
            help="sht online mode: causal, frame t uses frames up to t + LAG only (live capture); default: offline.",
        ),
    ] = None,
    threads: ThreadsOption = 0,
    backend: Annotated[
        BackendChoice,
        typer.Option(
            "--backend",
            help="numba (compiled kernels, default) or numpy (the vectorised reference; same results to 1e-6 mm, several times slower).",
        ),
    ] = "numba",
    people: Annotated[
        bool,
        typer.Option(
            "--people",
            help="Several people: associate the 2D people across views, track them, one HT per person (automatic for a people file).",
        ),
    ] = False,
    videos: Annotated[
        bool,
        typer.Option(
            "--videos",
            help="The inputs are videos (one per camera, with --rig): detect with BlazePose first (the detect extra), keep the JSON in <out>_detections/, frame rate from the videos.",
        ),
    ] = False,
    compress: CompressOption = False,
    chunk_frames: Annotated[
        Optional[int],
        typer.Option(
            "--chunk-frames",
            help="An .h5 predictions file is streamed this many frames at a time (bounded memory, same results; default 65536; 0 = read it whole).",
        ),
    ] = None,
    engine: EngineOption = "local",
    scheduler: SchedulerOption = None,
    workers: WorkersOption = None,
):
    """Triangulate multi-view 2D keypoints into 3D poses."""
    import contextlib

    with guard(flags=FLAGS), contextlib.ExitStack() as stack:
        _check_mode(preds, out, out_dir, rig, videos)
        from ppp_toolkit.errors import InputError
        from ppp_toolkit.triangulation import TriangulationConfig
        from ppp_toolkit.up import parse_up
        from ppp_toolkit.workflows import triangulate_file

        lam = parse_float_list(lambdas, "--lambdas")
        hp = parse_int_list(hops, "--hops")
        dm = parse_int_list(dims, "--dims")
        if hp is not None and lam is not None and len(lam) != len(hp):
            raise InputError(f"--lambdas: {len(lam)} value(s) for {len(hp)} hop(s) {hp}; give one λ per hop")
        if hp is not None and dm is not None and len(dm) != len(hp):
            raise InputError(f"--dims: {len(dm)} value(s) for {len(hp)} hop(s) {hp}; give one D per hop")
        cfg = TriangulationConfig.from_options(
            method=method.value,
            lambdas=lam,
            hops=hp,
            dims=dm,
            min_views=min_views,
            robust=robust,
            rooting=rooting,
            robust_scale=_scale(robust_scale),
            normalization=normalization,
            up=parse_up(up, "--up"),
            threads=threads,
            backend=backend.value,
            adapt=adapt,
            adapt_min_frames=adapt_min_frames,
            ppca_beta=ppca_beta,
            temporal_cutoff=temporal_cutoff,
            temporal_order=temporal_order,
            bone_weight=bone_weight,
            prior_weight=prior_weight,
            temporal_lag=lag,
        )
        from ppp_toolkit.io.people import is_people_file

        one_people = out_dir is None and (people or (not videos and len(preds) == 1 and is_people_file(preds[0])))
        if one_people:  # several people are triangulated here, in memory: refused before a cluster starts
            from ppp_toolkit.engine import refuse_distributed

            refuse_distributed(engine, f"{preds[0]} is triangulated per person (--people)",
                               "the chunks of a streamed .h5 input or the inputs of --out-dir")  # fmt: skip
        # --engine: the chunks of a streamed .h5 input, or the inputs of --out-dir, run as tasks there
        eng = stack.enter_context(engine_from_options(engine, scheduler, workers))
        # what a predictions file's triangulation takes, one file or each of a batch
        common = dict(prior=prior, rig=rig, keypoints=keypoints, skeleton=skeleton, fps=fps, source=source,
                      joint_map=joint_map, smooth=smooth, smooth_order=smooth_order, units=units, fmt=fmt,
                      chunk_frames=chunk_frames, engine=eng)  # fmt: skip
        if out_dir is not None:  # many inputs, one output each (ppp_toolkit/batch.py)
            _batch(preds, out_dir, cfg, people=people, **common)
            return
        assert out is not None  # _check_mode
        if videos:  # detect first (cli/detect.py), then triangulate the JSON folders it wrote
            from .detect import detect_for_triangulate

            preds, keypoints, fps = detect_for_triangulate(preds, out, rig, keypoints)
            common.update(keypoints=keypoints, fps=fps)  # the detections' layout and rate
        if one_people:
            from ppp_toolkit.workflows import triangulate_people_file

            announce_compile(cfg.backend)
            pr = triangulate_people_file(
                preds,
                out,
                cfg,
                prior=prior,
                rig=rig,
                keypoints=keypoints,
                skeleton=skeleton,
                fps=fps,
                units=units,
                fmt=fmt,
            )
            _people_summary(pr)
            return
        bar = _Bar()
        try:
            run = triangulate_file(preds, out, cfg, progress=bar, before_run=_announce, **common)
        finally:
            bar.stop()
        _summary(run.result, run.predictions, out)
        for w in run.result.summary.get("warnings", []):
            err_console.print(f"[bold yellow]warning:[/] {w}", highlight=False, soft_wrap=True)
        sm = run.smooth
        if sm:
            console.print(
                f"temporal smoothing: Butterworth order {sm['order']}, cut-off {sm['cutoff_hz']:g} Hz at {sm['fps']:g} fps, "
                f"{sm['sequences']} sequence(s), {sm['outliers']} isolated outlier joint(s) replaced"
            )


#: library parameter names -> the flags that set them (for error messages)
FLAGS = {
    "min_views": "--min-views",
    "lambdas": "--lambdas",
    "hops": "--hops",
    "dims": "--dims",
    "rooting": "--rooting",
    "robust_scale": "--robust-scale",
    "normalization": "--normalization",
    "threads": "--threads",
    "backend": "--backend",
    "adapt_min_frames": "--adapt-min-frames",
    "ppca_beta": "--ppca-beta",
    "temporal_cutoff": "--temporal-cutoff",
    "temporal_order": "--temporal-order",
    "bone_weight": "--bone-weight",
    "prior_weight": "--prior-weight",
    "temporal_lag": "--lag",
    "up": "--up",
    "units": "--units",
    "smooth": "--smooth",
    "method": "--method",
    "chunk_frames": "--chunk-frames",
    **ENGINE_FLAGS,
}


def _check_mode(preds, out, out_dir, rig, videos) -> None:
    """One output file (``--out``) or one per input (``--out-dir``): the usage errors (exit 2)."""
    from ppp_toolkit.batch import is_predictions_file

    if out is not None and out_dir is not None:
        die("--out and --out-dir exclude each other: --out writes one file, --out-dir one file per input", 2)
    if out_dir is not None:
        if videos:
            die("--videos runs one recording: use --out, not --out-dir", 2)
        return
    if out is None:
        die("missing option '--out' (one output file), or '--out-dir' (one file per input)", 2)
    pattern = next((p for p in preds if any(c in str(p) for c in "*?[") and not p.exists()), None)
    if pattern is not None:
        die(f"{pattern}: a glob pattern stands for several inputs: give --out-dir DIR, not --out", 2)
    # several predictions files (not one detector file per camera, e.g. DeepLabCut .h5): --out-dir
    if len(preds) > 1 and rig is None and all(is_predictions_file(p) for p in preds):
        die(
            f"{len(preds)} predictions files: give --out-dir DIR (one output per input), not --out "
            "(several inputs with --out are one detector output per camera, with --rig)",
            2,
        )


def _batch(preds, out_dir, cfg, **kwargs) -> None:
    """``--out-dir``: run :func:`ppp_toolkit.batch.triangulate_many`, a line per input as it
    finishes, the table, then exit 1 naming the failed inputs."""
    from rich.markup import escape

    from ppp_toolkit.batch import triangulate_many

    from .common import STATE, exit_if_failed, print_input_error

    announce_compile(cfg.backend)

    def done(i, n, r):
        if r.ok:
            x = r.info
            px = x.get("mean_reproj_px")
            what = (
                f"{x['people']} person track(s)"
                if x.get("kind") == "people"
                else f"mean reprojection {'n/a' if px is None else f'{px:.2f} px'}"
            )
            console.print(
                f"[{i + 1}/{n}] {r.input} -> {r.output}: {x['frames']} frames, {x['method']}, {what} ({r.seconds:.1f} s)",
                highlight=False,
                markup=False,
                soft_wrap=True,
            )
        else:
            print_input_error(r, FLAGS)

    res = triangulate_many(preds, out_dir, cfg, on_done=done, reraise=STATE["debug"], **kwargs)
    _batch_summary(res)
    for r in res.succeeded:
        for w in r.info.get("warnings", []):
            err_console.print(
                f"[bold yellow]warning:[/] {escape(r.input)}: {escape(w)}", highlight=False, soft_wrap=True
            )
    exit_if_failed(res, "nothing written for them")


def _batch_summary(res) -> None:
    from functools import partial

    from rich import box
    from rich.markup import escape
    from rich.table import Table

    Table = partial(Table, box=box.SIMPLE_HEAD, padding=(0, 1), pad_edge=False)  # noqa: N806 (fits 80 columns)
    t = Table(
        title=f"ppp triangulate -> {escape(str(res.out_dir))}/ ({len(res.succeeded)} of {len(res.results)} written)"
    )
    t.add_column("input", no_wrap=True)
    for c in ("frames", "views", "NaN frames", "filled", "reproj. px", "frames/s"):
        t.add_column(c, justify="right", no_wrap=True)
    for r in res.results:
        x = r.info
        if not r.ok:
            t.add_row(escape(r.input), "failed", style="red")
            continue
        px = x.get("mean_reproj_px")
        t.add_row(
            escape(r.input),
            str(x["frames"]),
            str(x.get("views", "")),
            str(x.get("nan_frames", "")),
            str(x.get("filled_joints", "")),
            "" if px is None else f"{px:.2f}",
            f"{x['fps']:,.0f}" if "fps" in x else "",
        )
    console.print(t)


def _announce(preds, cfg):
    """Before a run whose kernels are not compiled yet, say so (one line)."""
    announce_compile(cfg.backend)


class _Bar(FramesBar):
    """A progress bar for long inputs (>= PROGRESS_MIN_FRAMES frames): frames/s and the time left."""

    def __init__(self):
        super().__init__("triangulating", PROGRESS_MIN_FRAMES)


def _people_summary(pr):
    from rich.table import Table

    info = pr.info
    t = Table(title=f"ppp triangulate --people -> {pr.out}")
    for c in ("person", "frames", "first", "last", "mean views", "mean reprojection px"):
        t.add_column(c, justify="right")
    for tr in info["tracks"]:
        t.add_row(
            str(tr["person"]),
            str(tr["frames"]),
            str(tr["first_frame"]),
            str(tr["last_frame"]),
            f"{tr['mean_views']:.2f}",
            f"{tr['mean_reproj_px']:.2f}",
        )
    console.print(t)
    ppf = info["people_per_frame"]
    sec = info["seconds"]
    console.print(
        f"{info['people']} person track(s) over {info['frames']} frames (people per frame: mean {ppf['mean']:.2f}, "
        f"max {ppf['max']}); {info['rejected_groups']} candidate group(s) rejected, "
        f"{info['unassigned_detections']} detection(s) matched nobody; method {pr.result.params['method']}; "
        f"{info['fps']:,.0f} frames/s (association {sec['association']:.2f} s, tracking {sec['tracking']:.2f} s, "
        f"triangulation {sec['triangulation']:.2f} s)",
        highlight=False,
    )
    for w in pr.result.summary.get("warnings", []):
        err_console.print(f"[bold yellow]warning:[/] {w}", highlight=False, soft_wrap=True)


def _scale(text: str):
    """``--robust-scale``: ``auto`` or a number (checked by the library)."""
    from ppp_toolkit.errors import InputError

    if text.strip().lower() == "auto":
        return "auto"
    try:
        return float(text)
    except ValueError:
        raise InputError(
            f"--robust-scale: expected 'auto' or a number > 0 (normalised image units), got '{text}'"
        ) from None


def _summary(res, p, out):
    import numpy as np
    from rich.table import Table

    s = res.summary
    t = Table(title=f"ppp triangulate -> {out}", show_header=True)
    t.add_column("quantity")
    t.add_column("value", justify="right")
    F, V, J = s["frames"], s["views"], len(s["filled_per_joint"])
    par = res.params
    desc = par["method"].upper() + (" robust" if par.get("robust") else " plain")
    if "hops" in par:  # a method with the prior
        desc += f", rooting {par['rooting']}, hops {par['hops']}, λ {par['lambdas']}, D {par['dims']}"
    t.add_row("method", desc)
    if "up" in par:
        t.add_row("world up (source)", f"[{', '.join(f'{a:+.3g}' for a in par['up'])}] ({par['up_source']})")
    tp = s.get("temporal")
    if tp:
        t.add_row(
            "temporal term (sht)",
            f"cut-off {tp['cutoff_hz']:g} Hz, order {tp['order']}, bone weight {tp['bone_weight']:g}, "
            f"prior weight {tp.get('prior_weight', 1.0):g}, "
            f"{tp['rounds']} round(s); {tp['sequences']} sequence(s), {tp['windows']} window solve(s), "
            f"<= {tp['cg_steps_max']} CG steps, {tp['bridged_frames']} frame(s) bridged",
        )
        if tp.get("lag") is not None:
            la = tp.get("latency_ms") or {}
            t.add_row(
                "online (causal)",
                f"lag {tp['lag']} frame(s) = {1e3 * tp['lag'] / p.fps:.0f} ms; update {la.get('median', float('nan')):.1f} ms "
                f"per frame (p95 {la.get('p95', float('nan')):.1f})",
            )
    t.add_row("frames x views x joints", f"{F} x {V} x {J}")
    rs = s.get("robust_scale")
    if rs:
        src = rs["source"] + (
            f", median residual {rs['median_residual'] * 1150:.1f} px" if rs.get("median_residual") else ""
        )
        t.add_row("robust scale (at f = 1150 px)", f"{rs['px_at_f1150']:.1f} px ({src})")
    sc = s.get("self_calibration")
    if sc:
        if not sc["enabled"]:
            t.add_row("self-calibrated prior", "off (--no-adapt)")
        else:
            t.add_row(
                "self-calibrated prior",
                f"{sc['sequences_adapted']} of {sc['sequences']} sequence(s) "
                f"(>= {sc['min_frames']} frames; {sc['frames_sampled']} frames sampled)",
            )
            ad = [q for q in sc.get("per_sequence", []) if q["adapted"]]
            if ad:
                hw = np.median([q["hip_width_mm"] for q in ad])
                ps = np.median([q["pelvis_to_shoulders_mm"] for q in ad])
                pm = sc["prior_mean"]
                t.add_row(
                    "  hip width / pelvis-shoulders",
                    f"{hw:.0f} / {ps:.0f} mm (prior {pm['hip_width_mm']:.0f} / {pm['pelvis_to_shoulders_mm']:.0f})",
                )
    sel = (p.meta or {}).get("openpose", {}).get("person_selection")
    if sel:  # read from JSON folders
        t.add_row(
            "frames needing a person choice",
            f"{sel['frames_needing_choice']} (not the first listed: {sel['frames_choice_not_first']})",
        )
    t.add_row("NaN frames (no usable view)", str(s["nan_frames"]))
    t.add_row("NaN joints", str(s["nan_joints"]))
    t.add_row("filled joints (from the prior)", str(s["filled_joints"]))
    for name, e in s["mean_reproj_px_per_camera"].items():
        t.add_row(f"mean reprojection error, {name}", "n/a" if not np.isfinite(e) else f"{e:.2f} px")
    if res.poses is None:  # streamed (the poses are in the file)
        if res.stream.get("gt_mpjpe_mm") is not None:
            t.add_row("MPJPE vs joints3d_gt (info)", f"{res.stream['gt_mpjpe_mm']:.1f} mm")
    elif p.joints3d_gt is not None:
        d = np.linalg.norm(res.poses - p.joints3d_gt, axis=-1)
        if np.isfinite(d).any():
            t.add_row("MPJPE vs joints3d_gt (info)", f"{np.nanmean(d):.1f} mm")
    t.add_row("speed", f"{s['fps']:,.0f} frames/s ({s['seconds']:.2f} s, {s['backend']}, {s['threads']} thread(s))")
    console.print(t)
