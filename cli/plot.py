"""``ppp plot``: pictures of 3D poses, their reprojections and PPP@R curves (needs the plot extra)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import console, guard


def plot(
    poses3d: Annotated[Path, typer.Argument(help="3D poses file (.npz/.h5), e.g. from `ppp triangulate`.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder for the PNG files (created).")],
    gt: Annotated[
        Optional[Path],
        typer.Option(
            "--gt", help="Ground truth: a poses file or a predictions file with joints3d_gt (drawn dashed grey)."
        ),
    ] = None,
    preds2d: Annotated[
        Optional[Path],
        typer.Option(
            "--preds2d",
            help="The 2D predictions the poses came from: draws the reprojections over the detections per camera.",
        ),
    ] = None,
    report: Annotated[
        Optional[list[Path]],
        typer.Option(
            "--report", help="Score report(s) (JSON from `ppp score --json`) for the PPP@R curves; repeat for several."
        ),
    ] = None,
    frames: Annotated[
        Optional[str],
        typer.Option(
            "--frames",
            help="Frames to draw: start:stop:step (e.g. 0:300:30) or a list 0,10,20 (default: 6 evenly spaced).",
        ),
    ] = None,
    prior: Annotated[
        Optional[Path],
        typer.Option(
            "--prior", help="Prior bundle for the plausible / implausible colours (default: the shipped prior)."
        ),
    ] = None,
    R: Annotated[float, typer.Option("--R", help="PPP bone-length tolerance used for the colours.")] = 0.2,
    units: Annotated[str, typer.Option("--units", help="Axis units of the 3D views: mm or m.")] = "mm",
    max_reproj: Annotated[
        int,
        typer.Option("--max-reproj", min=1, help="At most this many reprojection figures (the first selected frames)."),
    ] = 3,
):
    """Draw 3D skeleton views (green plausible / red implausible / blue unknown), reprojections and PPP@R curves."""
    with guard():
        from ppp_toolkit import plot as pl
        from ppp_toolkit.errors import InputError
        from ppp_toolkit.io.atomic import atomic_group
        from ppp_toolkit.io.formats import read_poses, read_predictions
        from ppp_toolkit.io.paths import check_input_files, check_outputs

        if units not in ("mm", "m"):
            raise InputError(f"--units: expected 'mm' or 'm', got '{units}'")
        if not R > 0:
            raise InputError(f"--R: expected a tolerance > 0, got {R:g}")
        ins = [poses3d, gt, preds2d, prior, *(report or [])]
        check_input_files({"poses3d": poses3d, "gt": gt, "preds2d": preds2d, "prior": prior, "report": report})
        check_outputs({"out": out}, ins, folders=("out",))
        pl.pyplot()  # fail early with the install hint
        p = read_poses(poses3d)
        idx = pl.parse_frames(frames, p.n_frames)
        G = _read_gt(gt, p) if gt is not None else None
        preds = read_predictions(preds2d) if preds2d is not None else None
        if preds is not None:
            if preds.keypoints2d.shape[0] != p.n_frames or not preds.skeleton.same_as(p.skeleton):
                raise InputError(
                    f"{preds2d}: {preds.keypoints2d.shape[0]} frames of skeleton '{preds.skeleton.name}', but {poses3d} has "
                    f"{p.n_frames} frames of '{p.skeleton.name}' (give the predictions the poses were triangulated from)"
                )
        curves = [_curve(r) for r in (report or [])]
        plaus, note = _plausibility(p, G, prior, R)
        labels = p.frame_index if p.frame_index is not None else None
        with atomic_group():  # every picture or none (and no empty folder)
            written = _draw(p, G, preds, curves, plaus, labels, idx, out, poses3d, R, units, max_reproj)
        _summary(written, note, idx)


def _draw(p, G, preds, curves, plaus, labels, idx, out, poses3d, R, units, max_reproj):
    import numpy as np

    from ppp_toolkit import plot as pl

    written = [
        pl.plot_skeletons_3d(
            p.joints3d,
            p.skeleton,
            idx,
            out / "skeletons3d.png",
            gt=G,
            plausible=plaus,
            units=units,
            frame_labels=labels,
            title=f"{poses3d.name}: {p.skeleton.name}" + (f", PPP@{R:g} colours" if plaus is not None else ""),
        )
    ]
    if preds is not None:
        rig = preds.rig.in_units("mm")
        proj = rig.project(p.joints3d)
        sizes = np.stack([c.image_size for c in rig.cameras])
        for f in idx[:max_reproj]:
            written.append(
                pl.plot_reprojection(
                    preds.keypoints2d,
                    proj,
                    p.skeleton,
                    out / f"reprojection_{int(f):05d}.png",
                    frame=int(f),
                    camera_names=rig.names,
                    image_sizes=sizes,
                    frame_labels=labels,
                )
            )
    if curves:
        written.append(pl.plot_ppp_curves(curves, out / "ppp_curves.png"))
    return written


def _read_gt(path, p):
    from ppp_toolkit.errors import InputError
    from ppp_toolkit.io.formats import read_poses, read_predictions
    from ppp_toolkit.io.store import read_arrays

    keys = read_arrays(path)
    if "joints3d" in keys:
        g = read_poses(path).joints3d
    elif "joints3d_gt" in keys:
        g = read_predictions(path).joints3d_gt
    else:
        raise InputError(f"{path}: neither 'joints3d' (poses file) nor 'joints3d_gt' (predictions file)")
    if g.shape != p.joints3d.shape:
        raise InputError(f"{path}: ground truth has shape {g.shape}, the poses {p.joints3d.shape}")
    return g


def _plausibility(p, G, prior, R):
    """Per-frame plausibility (F,) float (1/0) from the scoring helper's metrics, or None + why."""
    try:
        from ppp_toolkit.metrics.report import Params, evaluate
        from ppp_toolkit.priors.bundle import load_prior
        from ppp_toolkit.priors.plausibility import PlausibilityPrior

        plaus = PlausibilityPrior.from_bundle(load_prior(prior))
        if not plaus.skeleton.same_as(p.skeleton):
            return (
                None,
                f"no plausibility colours: the prior is for '{plaus.skeleton.name}', the poses are '{p.skeleton.name}'",
            )
        fm = evaluate(
            p.joints3d, p.skeleton, gt=G, prior=plaus, params=Params(R=(float(R),)), subject=p.subject, action=p.action
        )
        return fm.ppp[float(R)].plausible.astype(
            float
        ), f"colours: PPP@{R:g} ({fm.bone_reference}-referenced bones + joint angles)"
    except Exception as e:  # no occupancy in the prior, metrics not installed, ...
        from ppp_toolkit.errors import InputError

        if prior is not None and isinstance(e, InputError):
            raise
        return None, f"no plausibility colours ({type(e).__name__}: {e})"


def _curve(path):
    import json

    from ppp_toolkit.errors import InputError

    try:
        d = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected a report file") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (a report is JSON, from `ppp score --json`)") from None
    except json.JSONDecodeError as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    from ppp_toolkit.metrics.report import fmt_r, validate_report

    validate_report(d, str(path))
    Rs = d["params"].get("R", [])
    vals = [d["overall"].get(f"ppp@{fmt_r(float(r))}") for r in Rs]
    pairs = [(float(r), float(v)) for r, v in zip(Rs, vals) if v is not None]
    if not pairs:
        raise InputError(f"{path}: the report holds no PPP@R values (score with a prior and --R)")
    label = (d.get("pred_meta") or {}).get("method") or Path(
        (d.get("inputs") or {}).get("pred", {}).get("path", path)
    ).stem
    label = f"{label} ({d.get('ppp_label') or 'PPP'})"
    r, v = zip(*sorted(pairs))
    return (label, list(r), list(v), "relative bone-length tolerance")


def _summary(written, note, idx):
    from rich.table import Table

    t = Table(title="ppp plot")
    t.add_column("file")
    t.add_column("what")
    for w in written:
        what = (
            "3D skeletons, frames " + ",".join(str(int(i)) for i in idx[:12]) + ("..." if len(idx) > 12 else "")
            if w.name.startswith("skeletons")
            else "reprojection over the 2D detections"
            if w.name.startswith("reprojection")
            else "PPP@R curves"
        )
        t.add_row(str(w), what)
    console.print(t)
    if note:
        console.print(note, highlight=False)
