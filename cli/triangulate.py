"""``ppp triangulate``: 2D predictions + cameras -> 3D poses (LT, AT or Holistic HT)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import console, guard, parse_float_list, parse_int_list

PROGRESS_MIN_FRAMES = 20000


def register(app: typer.Typer) -> None:
    app.command("triangulate")(triangulate)


def triangulate(
    preds: Annotated[list[Path], typer.Argument(help="Predictions file (.npz/.h5): keypoints2d, confidence and cameras (e.g. from `ppp simulate`), or one OpenPose JSON folder per camera (with --rig).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output poses file: .npz or .h5 (or .trc / .csv, see --format).")],
    method: Annotated[str, typer.Option("--method", help="lt (per-joint DLT), at (confidence-weighted DLT) or ht (holistic, with the pose prior).")] = "ht",
    prior: Annotated[Optional[Path], typer.Option("--prior", help="Prior bundle (.h5) for HT (default: the prior shipped with the package).")] = None,
    lambdas: Annotated[Optional[str], typer.Option("--lambdas", help="HT prior weights, one per hop, e.g. 0.1,0.05,0.05 (default: tuned values stored in the prior).")] = None,
    hops: Annotated[Optional[str], typer.Option("--hops", help="KCS hops of the prior to use, e.g. 0,1,2 (default: the prior's).")] = None,
    dims: Annotated[Optional[str], typer.Option("--dims", help="PCA components per hop, e.g. 25,20,15 (default: the prior's).")] = None,
    min_views: Annotated[int, typer.Option("--min-views", help="Views a joint needs; below it LT/AT give NaN and HT fills it from the prior.")] = 2,
    robust: Annotated[Optional[bool], typer.Option("--robust/--no-robust", help="Down-weight outlier views (Cauchy IRLS) for AT and HT (default: on for HT, off for AT).")] = None,
    rooting: Annotated[Optional[str], typer.Option("--rooting", help="HT prior rooting: self (prior on Y minus its own pelvis, default) or at (the paper's: AT pelvis).")] = None,
    robust_scale: Annotated[str, typer.Option("--robust-scale", help="Cauchy scale: auto (default: 2.43 × the median first-pass residual, bounded; 10 px at f = 1150 on the simulated typical preset) or a number in normalised image units (pixels / focal length, e.g. 0.0087).")] = "auto",
    adapt: Annotated[bool, typer.Option("--adapt/--no-adapt", help="HT: self-calibrate the prior's mean to each sequence's own shape (first-pass robust AT) when it has at least --adapt-min-frames frames.")] = True,
    adapt_min_frames: Annotated[Optional[int], typer.Option("--adapt-min-frames", help="HT: frames a sequence needs for --adapt (default 20).")] = None,
    ppca_beta: Annotated[Optional[float], typer.Option("--ppca-beta", help="HT: weight of the probabilistic-PCA penalty inside the prior's subspaces (0 = the paper's prior; default 1).")] = None,
    normalization: Annotated[Optional[str], typer.Option("--normalization", help="DLT row normalisation: angle (default) or metric.")] = None,
    up: Annotated[str, typer.Option("--up", help="World up for HT's body frame: auto (the cameras' mean image-up when they agree on an axis, else estimated from the AT poses), x, y, z, -x, -y, -z or a,b,c.")] = "auto",
    units: Annotated[Optional[str], typer.Option("--units", help="Units of the written joints3d: mm or m (default: m for .trc, mm otherwise).")] = None,
    fmt: Annotated[Optional[str], typer.Option("--format", help="Output format: npz, h5, trc (OpenSim) or csv (tidy); default from the suffix of --out.")] = None,
    rig: Annotated[Optional[Path], typer.Option("--rig", help="JSON folders only: calibration TOML (anipose/Pose2Sim), cameras in folder order.")] = None,
    keypoints: Annotated[str, typer.Option("--keypoints", help="JSON folders only: detector layout body25b, body25, coco17, halpe26 or a layout JSON.")] = "body25b",
    skeleton: Annotated[str, typer.Option("--skeleton", help="JSON folders only: h36m17 (needed by HT) or native (the detector's joints).")] = "h36m17",
    fps: Annotated[float, typer.Option("--fps", help="JSON folders only: frame rate of the recording.")] = 30.0,
    smooth: Annotated[float, typer.Option("--smooth", help="Temporal smoothing: zero-phase Butterworth low-pass of the 3D trajectories with this cut-off in Hz, per trial (after an isolated-outlier step); 0 = off.")] = 0.0,
    smooth_order: Annotated[int, typer.Option("--smooth-order", help="Order of the --smooth Butterworth filter.")] = 4,
    threads: Annotated[int, typer.Option("--threads", help="CPU threads of the compiled kernels (0 = every core); the result does not depend on it.")] = 0,
    backend: Annotated[str, typer.Option("--backend", help="numba (compiled kernels, default) or numpy (the vectorised reference; same results to 1e-6 mm, several times slower).")] = "numba",
):
    """Triangulate multi-view 2D keypoints into 3D poses."""
    with guard():
        from ppp_toolkit.errors import InputError
        from ppp_toolkit.io.export import format_from_path, write_poses_as
        from ppp_toolkit.io.formats import Poses
        from ppp_toolkit.io.openpose import load_predictions_any
        from ppp_toolkit.io.store import provenance
        from ppp_toolkit.up import parse_up
        from ppp_toolkit.triangulation import METHODS, triangulate as run

        fmt = format_from_path(out, fmt)
        units = units or ("m" if fmt == "trc" else "mm")
        if method not in METHODS:
            raise InputError(f"--method: expected one of {', '.join(METHODS)}, got '{method}'")
        if units not in ("mm", "m"):
            raise InputError(f"--units: expected mm or m, got '{units}'")
        up_v = parse_up(up, "--up")
        lam = parse_float_list(lambdas, "--lambdas")
        hp = parse_int_list(hops, "--hops")
        dm = parse_int_list(dims, "--dims")
        if hp is not None and lam is not None and len(lam) != len(hp):
            raise InputError(f"--lambdas: {len(lam)} value(s) for {len(hp)} hop(s) {hp}; give one λ per hop")
        if hp is not None and dm is not None and len(dm) != len(hp):
            raise InputError(f"--dims: {len(dm)} value(s) for {len(hp)} hop(s) {hp}; give one D per hop")
        p = load_predictions_any(preds, rig=rig, keypoints=keypoints, skeleton=skeleton, fps=fps)
        if smooth != 0 and not 0 < smooth < p.fps / 2:
            raise InputError(f"--smooth: expected a cutoff 0 < HZ < fps/2 = {p.fps / 2:g} Hz (or 0 = off), got {smooth:g}")
        bundle = None
        if method == "ht":
            from ppp_toolkit.priors.bundle import load_prior

            bundle = load_prior(prior)
        F = p.keypoints2d.shape[0]
        if backend == "numba":
            from ppp_toolkit.triangulation.kernels import cache_ready

            if cache_ready() is False:
                console.print("compiling the triangulation kernels (first run only, ~15 s) ...")
        kw = dict(method=method, prior=bundle, lambdas=lam, hops=hp, dims=dm, min_views=min_views, robust=robust,
                  rooting=rooting, robust_scale=_scale(robust_scale), normalization=normalization, up=up_v, threads=threads,
                  backend=backend, adapt=adapt, adapt_min_frames=adapt_min_frames, ppca_beta=ppca_beta)
        if F >= PROGRESS_MIN_FRAMES:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            with Progress(TextColumn("triangulating"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                          console=console, transient=True) as bar:
                task = bar.add_task("frames", total=F)
                res = run(p, progress=lambda done, total: bar.update(task, completed=done), **kw)
        else:
            res = run(p, **kw)
        sm_meta = None
        if smooth > 0:
            import numpy as np

            from ppp_toolkit.triangulation.temporal import smooth_poses

            from ppp_toolkit.sequences import sequence_labels

            # a sequence = one (subject, action): never filter across either boundary
            seq = sequence_labels(p.subject, p.action, F)
            sm, info = smooth_poses(res.poses, p.fps, smooth, sequences=seq, frame_index=p.frame_index,
                                    order=smooth_order, return_info=True)
            res.poses = sm
            sm_meta = {"method": "butterworth", "cutoff_hz": float(smooth), "order": int(smooth_order), "fps": float(p.fps),
                       "robust": True, **info}
        meta = dict(res.params)
        meta["smooth"] = sm_meta or {}
        meta["summary"] = {k: v for k, v in res.summary.items() if k not in ("seconds_at", "seconds_ht")}
        meta["per_joint"] = {
            "filled": res.summary["filled_per_joint"],
            "nan": {n: int(c) for n, c in zip(p.skeleton.joint_names, (~(res.poses == res.poses).all(-1)).sum(0))},
        }
        meta["source"] = ", ".join(str(x) for x in preds)
        extra = {"filled": res.filled, "n_views": res.n_views.astype("int16"), "reproj_error": res.reproj_error.astype("float32")}
        poses = Poses(res.poses, p.skeleton, p.fps, p.subject, p.action, p.frame_index, extra=extra, meta=meta)
        inputs = [*preds, *([rig] if rig is not None else [])] + ([Path(bundle.path)] if bundle is not None and bundle.path else [])
        write_poses_as(out, poses, fmt, units, method, prov=provenance(inputs=inputs, params={**res.params, "smooth": meta["smooth"]}))
        _summary(res, p, out)
        if sm_meta:
            console.print(f"temporal smoothing: Butterworth order {smooth_order}, cut-off {smooth:g} Hz at {p.fps:g} fps, "
                          f"{sm_meta['sequences']} sequence(s), {sm_meta['outliers']} isolated outlier joint(s) replaced")


def _scale(text: str):
    """``--robust-scale``: ``auto`` or a number (checked by the library)."""
    from ppp_toolkit.errors import InputError

    if text.strip().lower() == "auto":
        return "auto"
    try:
        return float(text)
    except ValueError:
        raise InputError(f"--robust-scale: expected 'auto' or a number > 0 (normalised image units), got '{text}'") from None


def _summary(res, p, out):
    import numpy as np
    from rich.table import Table

    s = res.summary
    t = Table(title=f"ppp triangulate -> {out}", show_header=True)
    t.add_column("quantity")
    t.add_column("value", justify="right")
    F, V, J = res.reproj_error.shape
    par = res.params
    desc = par["method"].upper() + (" robust" if par.get("robust") else " plain")
    if par["method"] == "ht":
        desc += f", rooting {par['rooting']}, hops {par['hops']}, λ {par['lambdas']}, D {par['dims']}"
    t.add_row("method", desc)
    if par["method"] == "ht":
        t.add_row("world up (source)", f"[{', '.join(f'{a:+.3g}' for a in par['up'])}] ({par['up_source']})")
    t.add_row("frames x views x joints", f"{F} x {V} x {J}")
    rs = s.get("robust_scale")
    if rs:
        src = rs["source"] + (f", median residual {rs['median_residual'] * 1150:.1f} px" if rs.get("median_residual") else "")
        t.add_row("robust scale (at f = 1150 px)", f"{rs['px_at_f1150']:.1f} px ({src})")
    sc = s.get("self_calibration")
    if sc:
        if not sc["enabled"]:
            t.add_row("self-calibrated prior", "off (--no-adapt)")
        else:
            t.add_row("self-calibrated prior", f"{sc['sequences_adapted']} of {sc['sequences']} sequence(s) "
                      f"(>= {sc['min_frames']} frames; {sc['frames_sampled']} frames sampled)")
            ad = [q for q in sc.get("per_sequence", []) if q["adapted"]]
            if ad:
                hw = np.median([q["hip_width_mm"] for q in ad])
                ps = np.median([q["pelvis_to_shoulders_mm"] for q in ad])
                pm = sc["prior_mean"]
                t.add_row("  hip width / pelvis-shoulders", f"{hw:.0f} / {ps:.0f} mm (prior {pm['hip_width_mm']:.0f} / "
                          f"{pm['pelvis_to_shoulders_mm']:.0f})")
    sel = (p.meta or {}).get("openpose", {}).get("person_selection")
    if sel:  # read from JSON folders
        t.add_row("frames needing a person choice", f"{sel['frames_needing_choice']} (not the first listed: {sel['frames_choice_not_first']})")
    t.add_row("NaN frames (no usable view)", str(s["nan_frames"]))
    t.add_row("NaN joints", str(s["nan_joints"]))
    t.add_row("filled joints (from the prior)", str(s["filled_joints"]))
    for name, e in s["mean_reproj_px_per_camera"].items():
        t.add_row(f"mean reprojection error, {name}", "n/a" if not np.isfinite(e) else f"{e:.2f} px")
    if p.joints3d_gt is not None:
        d = np.linalg.norm(res.poses - p.joints3d_gt, axis=-1)
        if np.isfinite(d).any():
            t.add_row("MPJPE vs joints3d_gt (info)", f"{np.nanmean(d):.1f} mm")
    t.add_row("speed", f"{s['fps']:,.0f} frames/s ({s['seconds']:.2f} s, {s['backend']}, {s['threads']} thread(s))")
    console.print(t)
