"""``ppp refine``: multi-view fusion of heatmaps + differentiable HT (torch, optional extra).

Sub-commands: ``make-heatmaps`` (numpy: build the heatmap benchmark from a predictions
file), ``train`` and ``apply`` (need torch; without it they exit 1 and tell the user to
install the ``refine`` extra).  torch is imported lazily, inside the commands.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.table import Table

from .common import console, guarded, parse_float_list

refine_app = typer.Typer(
    help="Refine 2D detections with multi-view fusion of heatmaps (MVF) and a differentiable "
    "HT layer, trained end to end (needs the `refine` extra: torch).",
    no_args_is_help=True,
)


def _torch():
    from ppp_toolkit.refine import require_torch

    return require_torch()


def _progress():
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    )


def _check_out(out: Path, suffixes, what: str):
    from ppp_toolkit.errors import InputError

    if out.suffix.lower() not in suffixes:
        raise InputError(f"{out}: the {what} must end in {' or '.join(suffixes)}, got '{out.suffix}'")


def _threads(n: int) -> int:
    """``--threads``: 0 = every core (as in ``ppp triangulate``); negative is refused."""
    import os

    from ppp_toolkit.errors import InputError

    if n < 0:
        raise InputError(f"--threads: expected an integer >= 0 (0 = every core), got {n}")
    return n or (os.cpu_count() or 1)


def _err2d(kp, gt, sk):
    from ppp_toolkit.metrics import jdr as _jdr

    if gt is None:
        return None, None
    e = np.linalg.norm(kp - gt, axis=-1)
    det = _jdr.detected(kp, gt, _jdr.head_size_2d(gt, sk))
    return float(np.nanmean(e)) if np.isfinite(e).any() else float("nan"), _jdr.jdr(det)


# ---------------------------------------------------------------------- make-heatmaps
@refine_app.command("make-heatmaps")
@guarded
def make_heatmaps(
    preds: Annotated[Path, typer.Argument(help="Predictions file with keypoints2d_gt (e.g. from `ppp simulate`).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Heatmap file to write (.npz or .h5).")],
    size: Annotated[int, typer.Option(help="Heatmap size in cells (square crops).")] = 64,
    sigma: Annotated[float, typer.Option(help="Gaussian sigma of the detection heatmaps, cells.")] = 2.0,
    channels: Annotated[int, typer.Option(help="Feature channels of the idealised backbone (0 = no features).")] = 16,
    feature_noise: Annotated[float, typer.Option(help="Std of the Gaussian noise on the features.")] = 0.1,
    heatmap_noise: Annotated[
        float, typer.Option(help="Std of the |Gaussian| background noise of the heatmaps.")
    ] = 0.02,
    occluded_gain: Annotated[
        float, typer.Option(help="Feature strength of a joint the detector got grossly wrong.")
    ] = 0.5,
    margin: Annotated[
        float, typer.Option(help="Crop margin around the true 2D bounding box (fraction of its side).")
    ] = 0.2,
    stride: Annotated[int, typer.Option(help="Keep every stride-th frame.")] = 1,
    max_frames: Annotated[Optional[int], typer.Option(help="Keep at most this many frames (evenly spaced).")] = None,
    seed: Annotated[int, typer.Option(help="Seed of the noise.")] = 0,
):
    """Render the heatmap benchmark: detection heatmaps + idealised feature maps per view (no torch needed)."""
    from ppp_toolkit.errors import InputError
    from ppp_toolkit.io.formats import read_predictions
    from ppp_toolkit.io.paths import check_input_files, check_outputs
    from ppp_toolkit.io.store import check_format, provenance
    from ppp_toolkit.refine.data import RenderParams, render_benchmark, write_heatmaps

    check_format(out)
    check_input_files({"preds": preds})
    check_outputs({"out": out}, [preds])
    if stride < 1:
        raise InputError(f"--stride: must be >= 1, got {stride}")
    if max_frames is not None and max_frames < 1:
        raise InputError(f"--max-frames: must be >= 1, got {max_frames}")
    if seed < 0:
        raise InputError(f"--seed: expected an integer >= 0, got {seed}")
    p = read_predictions(preds)
    F = p.keypoints2d.shape[0]
    idx = np.arange(0, F, stride)
    if max_frames is not None and len(idx) > max_frames:
        idx = idx[np.unique(np.linspace(0, len(idx) - 1, max_frames).round().astype(int))]
    p = _select_preds(p, idx)
    params = RenderParams(
        size=size,
        sigma=sigma,
        heatmap_noise=heatmap_noise,
        channels=channels,
        feature_noise=feature_noise,
        occluded_gain=occluded_gain,
        margin=margin,
    )
    d = render_benchmark(p, params, seed=seed)
    prov = provenance(
        inputs=[preds], params={**params.to_dict(), "stride": stride, "max_frames": max_frames}, seed=seed
    )
    write_heatmaps(out, d, prov)
    t = Table(title=f"heatmaps -> {out}")
    for c in ("frames", "views", "joints", "heatmap", "features", "mean crop px/cell"):
        t.add_column(c)
    cs = ((d.crop[..., 2] - d.crop[..., 0]) / size).mean()
    t.add_row(
        str(d.n_frames),
        str(d.heatmaps.shape[1]),
        str(d.heatmaps.shape[2]),
        f"{size} x {size}",
        "none" if d.features is None else f"{d.features.shape[2]} ch",
        f"{cs:.1f}",
    )
    console.print(t)


def _select_preds(p, idx):
    from ppp_toolkit.types import Predictions

    s = lambda a: None if a is None else a[idx]  # noqa: E731
    F = p.keypoints2d.shape[0]
    extra = {k: (v[idx] if isinstance(v, np.ndarray) and v.shape[:1] == (F,) else v) for k, v in p.extra.items()}
    return Predictions(
        p.keypoints2d[idx],
        p.confidence[idx],
        p.rig,
        p.skeleton,
        s(p.joints3d_gt),
        s(p.keypoints2d_gt),
        s(p.subject),
        s(p.action),
        s(p.frame_index),
        p.fps,
        extra,
        p.meta,
        p.provenance,
    )


# ---------------------------------------------------------------------- train
@refine_app.command("train")
@guarded
def train_cmd(
    data: Annotated[Path, typer.Argument(help="Heatmap file with keypoints2d_gt (data_specs/heatmaps.md).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Model file to write (.pt).")],
    matching: Annotated[str, typer.Option(help="Matching layer: dot | fcl.")] = "dot",
    views: Annotated[str, typer.Option(help="Pseudo heatmaps from: all | most-conf | none (control).")] = "all",
    epochs: Annotated[int, typer.Option(help="Training epochs.")] = 5,
    batch_size: Annotated[int, typer.Option(help="Frames per batch.")] = 8,
    lr: Annotated[float, typer.Option(help="Adam learning rate.")] = 0.01,
    seed: Annotated[int, typer.Option(help="Seed (weights, batch order).")] = 0,
    threads: Annotated[int, typer.Option(help="torch CPU threads (fixed for determinism; 0 = every core).")] = 1,
    ht: Annotated[
        bool, typer.Option("--ht/--no-ht", help="Append the differentiable HT layer and train end to end.")
    ] = False,
    prior: Annotated[Optional[Path], typer.Option(help="Prior bundle for HT (default: the shipped prior).")] = None,
    lambdas: Annotated[Optional[str], typer.Option(help="Initial HT λ per hop of the prior, e.g. 1,0.5,0.5.")] = None,
    beta_pj: Annotated[float, typer.Option(help="Weight of the reprojection loss L_pj.")] = 0.1,
    beta_bl: Annotated[float, typer.Option(help="Weight of the bone-length loss L_bl.")] = 0.01,
    beta_ja: Annotated[float, typer.Option(help="Weight of the joint-angle loss L_ja.")] = 0.01,
    gamma: Annotated[float, typer.Option(help="Epipolar field exponent.")] = 10.0,
    power: Annotated[float, typer.Option(help="Soft-argmax power (weights relu(h)^power).")] = 8.0,
    val: Annotated[Optional[Path], typer.Option(help="Validation heatmap file (loss per epoch).")] = None,
    checkpoint: Annotated[Optional[Path], typer.Option(help="Write the model here after every epoch (.pt).")] = None,
):
    """Train MVF (and with --ht the HT layer) on a heatmap file with ground truth."""
    from ppp_toolkit.errors import InputError
    from ppp_toolkit.io.paths import check_input_files, check_outputs

    for flag, v in (("--seed", seed), ("--beta-pj", beta_pj), ("--beta-bl", beta_bl), ("--beta-ja", beta_ja)):
        if v < 0:
            raise InputError(f"{flag}: expected a value >= 0, got {v:g}")
    _check_out(out, (".pt",), "model file")
    if checkpoint is not None:
        _check_out(checkpoint, (".pt",), "checkpoint")
    check_input_files({"data": data, "val": val, "prior": prior})
    check_outputs({"out": out, "checkpoint": checkpoint}, [data, val, prior])
    threads = _threads(threads)
    _torch()
    from ppp_toolkit.io.store import provenance
    from ppp_toolkit.refine.data import read_heatmaps
    from ppp_toolkit.refine.losses import LossWeights
    from ppp_toolkit.refine.train import RefineConfig, check_trainable, save_model, train

    lam = parse_float_list(lambdas, "--lambdas")
    cfg = RefineConfig(
        matching=matching,
        views=views,
        gamma=gamma,
        power=power,
        ht=ht,
        epochs=epochs,
        batch_size=batch_size,
        lr=lr,
        seed=seed,
        threads=threads,
        loss=LossWeights(pj=beta_pj, bl=beta_bl, ja=beta_ja),
        prior=None if prior is None else str(prior),
    )
    cfg.validate()
    d = read_heatmaps(data)
    check_trainable(d, cfg, f"{data}: ")
    dv = read_heatmaps(val) if val is not None else None
    pr = None
    if ht:
        from ppp_toolkit.priors.bundle import load_prior

        pr = load_prior(prior)
        if lam is not None:
            hops = sorted(pr.lambdas) if pr.lambdas else pr.hops
            if len(lam) != len(hops):
                raise InputError(f"--lambdas: {len(lam)} value(s) for the prior's {len(hops)} hop(s) {hops}")
            cfg.lambdas = dict(zip(hops, lam))
    steps = -(-d.n_frames // batch_size)
    with _progress() as prog:
        task = prog.add_task("train", total=epochs * steps, info="")

        def cb(epoch, step, n, loss, terms):
            info = f"epoch {epoch + 1}/{epochs} loss {loss:.4f} " + " ".join(f"{k} {v:.3g}" for k, v in terms.items())
            prog.update(task, advance=1, info=info)

        model, hist = train(d, cfg, prior=pr, progress=cb, checkpoint=checkpoint, val=dv)
    prov = provenance(
        inputs=[data] + ([val] if val else []) + ([prior] if prior else []), params=cfg.to_dict(), seed=seed
    )
    save_model(out, model, history=hist, provenance=prov)
    t = Table(title=f"refine model -> {out}")
    for c in ("epoch", "loss", "mse", "pj", "bl", "ja", "val loss", "s"):
        t.add_column(c, justify="right")
    f = lambda r, k: f"{r[k]:.4g}" if k in r else "-"  # noqa: E731
    for r in hist["epochs"]:
        t.add_row(
            str(r["epoch"]),
            f(r, "loss"),
            f(r, "mse"),
            f(r, "pj"),
            f(r, "bl"),
            f(r, "ja"),
            f(r, "val_loss"),
            f"{r['seconds']:.0f}",
        )
    console.print(t)
    for note in hist.get("notes", []):
        console.print(f"[yellow]note:[/] {note}")
    if model.ht is not None:
        console.print("learned λ: " + ", ".join(f"hop {s}: {v:.3g}" for s, v in model.ht.lambdas.items()))


# ---------------------------------------------------------------------- apply
@refine_app.command("apply")
@guarded
def apply_cmd(
    data: Annotated[Path, typer.Argument(help="Heatmap file (data_specs/heatmaps.md).")],
    model: Annotated[Path, typer.Option("--model", "-m", help="Model file from `ppp refine train`.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Predictions file to write (.npz or .h5).")],
    batch_size: Annotated[int, typer.Option(help="Frames per batch.")] = 16,
    threads: Annotated[int, typer.Option(help="torch CPU threads (0 = every core).")] = 1,
):
    """Refine the 2D keypoints of a heatmap file; writes a predictions file for `ppp triangulate`."""
    from ppp_toolkit.errors import InputError
    from ppp_toolkit.io.formats import write_predictions
    from ppp_toolkit.io.paths import check_input_files, check_outputs
    from ppp_toolkit.io.store import check_format, provenance

    check_format(out)
    check_input_files({"data": data, "model": model})
    check_outputs({"out": out}, [data, model])
    if batch_size < 1:
        raise InputError(f"--batch-size: expected an integer >= 1, got {batch_size}")
    threads = _threads(threads)
    if model.is_file() and model.stat().st_size == 0:
        raise InputError(f"{model}: an empty file, not a model written by `ppp refine train`")
    torch = _torch()
    from ppp_toolkit.refine.data import read_heatmaps
    from ppp_toolkit.refine.train import apply, check_compatible, load_model

    torch.set_num_threads(threads)
    d = read_heatmaps(data)
    m, info = load_model(model)
    check_compatible(m, d, f"{model}: ")
    with _progress() as prog:
        task = prog.add_task("apply", total=d.n_frames, info="")
        pred, res = apply(m, d, batch_size, progress=lambda k, n: prog.update(task, completed=k))
    prov = provenance(inputs=[data, model], params={"batch_size": batch_size, "model_config": info["config"]})
    write_predictions(out, pred, prov)
    t = Table(title=f"refined predictions -> {out}")
    for c in ("keypoints", "frames", "mean conf", "2D error px", "JDR"):
        t.add_column(c, justify="right")
    for name, kp, cf in (
        ("raw soft-argmax", res["raw_keypoints"], res["raw_confidence"]),
        ("MVF refined", res["keypoints"], res["confidence"]),
    ):
        e, j = _err2d(kp, d.keypoints2d_gt, d.skeleton)
        t.add_row(
            name,
            str(d.n_frames),
            f"{np.mean(cf):.3f}",
            "-" if e is None else f"{e:.2f}",
            "-" if j is None else f"{100 * j:.1f}%",
        )
    console.print(t)


# ---------------------------------------------------------------------- heatmaps (from videos)
@refine_app.command("heatmaps")
@guarded
def heatmaps_cmd(
    videos: Annotated[list[Path], typer.Argument(help="One video per camera, in the calibration's order.")],
    rig: Annotated[Path, typer.Option("--rig", help="Calibration of the cameras (TOML, EasyMocap, OpenCV, H36M).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Heatmap file to write (.npz or .h5).")],
    weights: Annotated[
        Optional[Path],
        typer.Option(
            "--weights", help="SimpleBaseline weights: a state dict (.pth, e.g. pose_resnet_50) or TorchScript."
        ),
    ] = None,
    from_videos: Annotated[
        bool, typer.Option("--videos", help="The inputs are videos (the only kind for now; BlazePose person boxes).")
    ] = True,
    depth: Annotated[
        Optional[int], typer.Option("--depth", help="ResNet depth 18/34/50/101/152 (default: from the weights).")
    ] = None,
    joints: Annotated[
        str, typer.Option("--joints", help="Order of the 17 heatmaps: coco17 (published COCO weights) or h36m17.")
    ] = "coco17",
    input_size: Annotated[
        str, typer.Option("--input-size", help="Network input W x H in pixels (COCO SimpleBaseline: 192x256).")
    ] = "192x256",
    margin: Annotated[float, typer.Option("--margin", help="Box growth per side around the landmarks.")] = 0.25,
    features: Annotated[
        bool, typer.Option("--features/--no-features", help="Also store the 256-channel features (large).")
    ] = False,
    max_frames: Annotated[Optional[int], typer.Option("--max-frames", help="Only the first N frames.")] = None,
    batch_size: Annotated[int, typer.Option("--batch-size", help="Crops per forward pass.")] = 16,
    threads: Annotated[int, typer.Option(help="torch CPU threads (0 = every core).")] = 0,
):
    """Run the SimpleBaseline backbone on person crops of videos; writes the heatmap file of `refine apply`."""
    from ppp_toolkit.errors import InputError
    from ppp_toolkit.io.paths import check_input_files, check_outputs
    from ppp_toolkit.io.store import check_format, provenance

    if weights is None:
        raise InputError(
            "--weights: the SimpleBaseline backbone needs trained weights (a published checkpoint such as "
            "pose_resnet_50 COCO 256x192, or your own .pth / TorchScript); it does not run with random weights"
        )
    if not from_videos:
        raise InputError("--videos: videos are the only input kind of `ppp refine heatmaps`")
    check_format(out)
    check_input_files({"rig": rig, "weights": weights, "videos": list(videos)})
    check_outputs({"out": out}, [*videos, rig, weights])
    try:
        w_in, h_in = (int(x) for x in input_size.lower().split("x"))
    except ValueError:
        raise InputError(f"--input-size: expected W x H like 192x256, got '{input_size}'") from None
    threads = _threads(threads)
    torch = _torch()
    from ppp_toolkit.detect import require_detector
    from ppp_toolkit.refine.data import write_heatmaps
    from ppp_toolkit.refine.video import VideoHeatmapParams, video_heatmaps

    from .detect import quiet_native_logs

    require_detector()
    torch.set_num_threads(threads)
    params = VideoHeatmapParams(
        input_size=(w_in, h_in),
        margin=margin,
        joints=joints,
        depth=depth,
        features=features,
        batch_size=batch_size,
        max_frames=max_frames,
    )
    with _progress() as prog:
        tasks: dict = {}

        def cb(v, k, n):
            if v not in tasks:
                tasks[v] = prog.add_task(Path(videos[v]).name, total=n, info="")
            prog.update(tasks[v], completed=k)

        with quiet_native_logs():
            d, info = video_heatmaps(videos, rig, weights, params, progress=cb)
    from dataclasses import asdict

    prov = provenance(inputs=[*videos, rig, weights], params=asdict(params))
    write_heatmaps(out, d, prov)
    for w in info["warnings"]:
        console.print(f"[bold yellow]warning:[/] {w}", highlight=False, soft_wrap=True)
    t = Table(title=f"heatmaps -> {out}")
    for c in ("frames", "views", "joints", "heatmap", "features", "person found", "crops/s"):
        t.add_column(c)
    H, W = d.hw
    t.add_row(
        str(d.n_frames),
        str(d.heatmaps.shape[1]),
        f"{d.heatmaps.shape[2]} ({params.joints})",
        f"{W} x {H}",
        "none" if d.features is None else f"{d.features.shape[2]} ch",
        ", ".join(str(x) for x in info["frames_with_person"]),
        f"{info['crops_per_second']:.1f}",
    )
    console.print(t)
