"""``ppp simulate``: ground-truth 3D poses + a camera rig -> simulated 2D predictions.

One poses file: a predictions file (one person).  Several poses files, or ``--people N``: one
multi-person scene (:func:`ppp_toolkit.simulate_people.simulate_people`) written as a people
file (``data_specs/people.md``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import (
    ENGINE_FLAGS,
    CompressOption,
    EngineOption,
    SchedulerOption,
    WorkersOption,
    console,
    engine_from_options,
    guard,
    parse_int_list,
)


def simulate(
    poses: Annotated[
        list[Path],
        typer.Argument(
            help="Poses file(s) (.npz/.h5, mm, z-up), e.g. from `ppp import-mocap`; several: one person each."
        ),
    ],
    rig: Annotated[
        Path, typer.Option("--rig", help="Camera rig: Human3.6M JSON (with --subject) or anipose/Pose2Sim TOML.")
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output predictions file (.npz or .h5).")],
    noise: Annotated[
        str,
        typer.Option(
            "--noise",
            help="Detector-error model: clean, typical, hard or a JSON file (see noise-models.md in data_specs).",
        ),
    ] = "typical",
    subject: Annotated[
        str, typer.Option("--subject", help="Human3.6M subject whose extrinsics to use (JSON rigs only).")
    ] = "S9",
    views: Annotated[
        Optional[str], typer.Option("--views", help="Comma-separated camera indices, e.g. 0,1,2,3 (default: all).")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Random seed (same seed -> identical output).")] = 0,
    center: Annotated[
        bool,
        typer.Option(
            "--center/--no-center",
            help="Place each sequence under the rig's look-at point (default) or use the poses' coordinates as they are.",
        ),
    ] = True,
    up: Annotated[
        str, typer.Option("--up", help="The rig world's up axis: auto (from the cameras), x, y, z, -x, -y, -z.")
    ] = "auto",
    stride: Annotated[
        int, typer.Option("--stride", min=1, help="Use every N-th frame (e.g. 4 turns 120 fps mocap into 30 fps).")
    ] = 1,
    convention: Annotated[
        str,
        typer.Option(
            "--convention",
            help="Joint convention applied to the ground truth before projection: mocap (identity), openpose or a JSON file (see conventions.md in data_specs).",
        ),
    ] = "mocap",
    people: Annotated[
        Optional[int],
        typer.Option("--people", min=2, help="Scene of N people from one poses file (its sequences or N segments)."),
    ] = None,
    layout: Annotated[str, typer.Option("--layout", help="Scene: start positions on a circle or a grid.")] = "circle",
    radius: Annotated[
        Optional[float],
        typer.Option("--radius", min=1e-9, help="Scene: circle radius / grid spacing in mm (default: auto)."),
    ] = None,
    crossing: Annotated[
        bool, typer.Option("--crossing/--no-crossing", help="Scene: people walk through the centre, crossing.")
    ] = False,
    close_pairs: Annotated[
        int, typer.Option("--close-pairs", min=0, help="Scene: number of pairs standing close together.")
    ] = 0,
    close_distance: Annotated[
        float, typer.Option("--close-distance", min=1e-9, help="Scene: distance of a close pair in mm.")
    ] = 700.0,
    miss_person_rate: Annotated[
        float, typer.Option("--drop-rate", min=0.0, max=1.0, help="Scene: chance a person is not detected in a view.")
    ] = 0.02,
    ghost_rate: Annotated[
        float,
        typer.Option("--ghost-rate", min=0.0, max=1.0, help="Scene: chance of a ghost person per frame and view."),
    ] = 0.02,
    partial_rate: Annotated[
        float,
        typer.Option(
            "--partial-rate", min=0.0, max=1.0, help="Scene: chance of a partial false person per frame and view."
        ),
    ] = 0.02,
    occlusion_radius: Annotated[
        float,
        typer.Option("--occlusion-px", min=0.0, help="Scene: occlusion band around a nearer skeleton, px (0: off)."),
    ] = 12.0,
    compress: CompressOption = False,
    chunk_frames: Annotated[
        Optional[int],
        typer.Option(
            "--chunk-frames",
            help="An .h5 poses file simulated to an .h5 output is streamed this many frames at a time (bounded memory, the same file; default 65536; 0 = in memory).",
        ),
    ] = None,
    engine: EngineOption = "local",
    scheduler: SchedulerOption = None,
    workers: WorkersOption = None,
):
    """Project ground-truth poses through a real rig and add realistic detector errors."""
    scene = dict(
        layout=layout,
        radius_mm=radius,
        paths="cross" if crossing else "own",
        close_pairs=close_pairs,
        close_distance_mm=close_distance,
        miss_person_rate=miss_person_rate,
        ghost_rate=ghost_rate,
        partial_rate=partial_rate,
        occlusion=occlusion_radius > 0,
        occlusion_radius_px=occlusion_radius,
    )
    distributed = getattr(engine, "value", engine) != "local"
    if not distributed:
        with guard(ENGINE_FLAGS):  # --scheduler / --workers without --engine dask: the engine's usage error
            engine_from_options(engine, scheduler, workers).close()
    if len(poses) > 1 or people is not None:
        if distributed:
            _not_streamed("a multi-person scene is simulated in memory")
        return _simulate_scene(
            poses, rig, out, noise, subject, views, seed, center, up, stride, convention, people, scene
        )
    defaults = dict(
        layout="circle", radius_mm=None, paths="own", close_pairs=0, close_distance_mm=700.0,
        miss_person_rate=0.02, ghost_rate=0.02, partial_rate=0.02, occlusion=True, occlusion_radius_px=12.0,
    )  # fmt: skip
    changed = [k for k, v in scene.items() if v != defaults[k]]
    if changed:
        with guard():
            from ppp_toolkit.errors import InputError

            raise InputError(f"{SCENE_FLAGS[changed[0]]}: a scene option; it needs several poses files or --people N")
    poses_file = poses[0]
    _simulate_one(poses_file, rig, out, noise, subject, views, seed, center, up, stride, convention, chunk_frames,
                  (engine, scheduler, workers) if distributed else None)  # fmt: skip


def _not_streamed(why: str) -> None:
    """--engine dask (or --scheduler / --workers) on a run that is not streamed: a usage error."""
    from .common import die

    die(
        f"--engine: {why}; --engine dask runs the chunks of a streamed simulation (an .h5 poses file to an .h5 "
        "output, --chunk-frames not 0)",
        2,
    )


def _simulate_one(poses, rig, out, noise, subject, views, seed, center, up, stride, convention, chunk_frames=None,
                  engine_options=None):  # fmt: skip
    with guard(flags={"chunk_frames": "--chunk-frames", **ENGINE_FLAGS}):
        from ppp_toolkit.conventions import builtin_conventions, check_skeleton, load_convention
        from ppp_toolkit.errors import InputError
        from ppp_toolkit.io.calibration import read_rig
        from ppp_toolkit.io.formats import read_poses, write_predictions
        from ppp_toolkit.io.paths import check_input_files, check_outputs
        from ppp_toolkit.io.store import check_format, provenance
        from ppp_toolkit.simulate import PRESETS, load_noise_model, parse_up, simulate_predictions

        check_format(out)
        from ppp_toolkit.stream import check_chunk_option, chunk_is_default

        default_chunk = chunk_is_default(chunk_frames)  # the streamed run may split it between its tasks
        chunk_frames = check_chunk_option(chunk_frames)
        extra_in = ([Path(noise)] if noise not in PRESETS else []) + (
            [Path(convention)] if convention not in builtin_conventions() else []
        )
        check_input_files({"poses": poses, "rig": rig})
        check_outputs({"out": out}, [poses, rig, *extra_in])
        if seed < 0:
            raise InputError(f"--seed: expected an integer >= 0, got {seed}")
        v = parse_int_list(views, "--views")
        parse_up(up, "--up")
        model = load_noise_model(noise)
        conv = load_convention(convention)
        cams = read_rig(rig, subject)
        from ppp_toolkit.workflows import simulate_file, simulate_stream_eligible

        if simulate_stream_eligible(poses, out, chunk_frames):
            inputs = (
                [poses, rig]
                + ([Path(noise)] if noise not in PRESETS else [])
                + ([Path(convention)] if convention not in builtin_conventions() else [])
            )
            params = {
                "noise": model.to_dict(),
                "views": v if v is not None else list(range(len(cams))),
                "subject": subject if rig.suffix.lower() == ".json" else None,
                "center": center,
                "up": up,
                "stride": stride,
                "convention": conv.name,
            }
            bar = FramesBar("simulating")
            try:
                with engine_from_options(*(engine_options or ("local",))) as eng:
                    s = simulate_file(
                        poses, cams, out, model, seed=seed, views=v, center=center, up=up, convention=conv,
                        stride=stride, chunk_frames=None if default_chunk else chunk_frames, prov_params=params, inputs=inputs, progress=bar,
                        engine=eng,
                    )  # fmt: skip
            finally:
                bar.stop()
            _stream_summary(s, out, model.name)
            return
        if engine_options is not None:
            _not_streamed(
                "this run is simulated in memory ("
                + ("--chunk-frames 0" if chunk_frames == 0 else "an .npz poses file or output")
                + ")"
            )
        p = read_poses(poses)
        check_skeleton(conv, p.skeleton, what=f"poses in {poses}")
        if stride > 1:
            p = p.select(slice(None, None, stride))
            p.fps = p.fps / stride
        if p.n_frames == 0:
            raise InputError(f"{poses}: no frames")
        pred = simulate_predictions(p, cams, model, seed=seed, views=v, center=center, up=up, convention=conv)
        inputs = (
            [poses, rig]
            + ([Path(noise)] if noise not in PRESETS else [])
            + ([Path(convention)] if convention not in builtin_conventions() else [])
        )
        params = {
            "noise": model.to_dict(),
            "views": pred.meta["views"],
            "subject": subject if rig.suffix.lower() == ".json" else None,
            "center": center,
            "up": up,
            "stride": stride,
            "convention": conv.name,
        }
        write_predictions(out, pred, prov=provenance(inputs=inputs, params=params, seed=seed))

        _summary(pred, out, model.name)


#: scene parameter -> this command's flag
SCENE_FLAGS = {
    "layout": "--layout",
    "radius_mm": "--radius",
    "paths": "--crossing",
    "occlusion": "--occlusion-px",
    "close_pairs": "--close-pairs",
    "close_distance_mm": "--close-distance",
    "miss_person_rate": "--drop-rate",
    "ghost_rate": "--ghost-rate",
    "partial_rate": "--partial-rate",
    "occlusion_radius_px": "--occlusion-px",
    "people": "--people",
    "poses_list": "POSES",
    "views": "--views",
}


def _simulate_scene(poses, rig, out, noise, subject, views, seed, center, up, stride, convention, people, scene):
    with guard(SCENE_FLAGS):
        from ppp_toolkit.conventions import builtin_conventions, check_skeleton, load_convention
        from ppp_toolkit.errors import InputError
        from ppp_toolkit.io.calibration import read_rig
        from ppp_toolkit.io.formats import read_poses
        from ppp_toolkit.io.paths import check_input_files, check_outputs
        from ppp_toolkit.io.people import write_people
        from ppp_toolkit.io.store import check_format, provenance
        from ppp_toolkit.simulate import PRESETS, load_noise_model, parse_up
        from ppp_toolkit.simulate_people import SceneParams, simulate_people, split_people

        check_format(out)
        extra_in = ([Path(noise)] if noise not in PRESETS else []) + (
            [Path(convention)] if convention not in builtin_conventions() else []
        )
        if people is not None and len(poses) > 1:
            raise InputError("--people: takes one poses file (several files are one person each)")
        if not center:
            raise InputError("--no-center: a multi-person scene is always placed about the rig's look-at point")
        check_input_files({"rig": rig, **{f"poses {i + 1}": p for i, p in enumerate(poses)}})
        check_outputs({"out": out}, [*poses, rig, *extra_in])
        if seed < 0:
            raise InputError(f"--seed: expected an integer >= 0, got {seed}")
        v = parse_int_list(views, "--views")
        parse_up(up, "--up")
        model = load_noise_model(noise)
        conv = load_convention(convention)
        cams = read_rig(rig, subject)
        plist = []
        for path in poses:
            p = read_poses(path)
            check_skeleton(conv, p.skeleton, what=f"poses in {path}")
            if stride > 1:
                p = p.select(slice(None, None, stride))
                p.fps = p.fps / stride
            if p.n_frames == 0:
                raise InputError(f"{path}: no frames")
            plist.append(p)
        if people is not None:
            plist = split_people(plist[0], people)
        sp = SceneParams(**scene)
        scene_out = simulate_people(plist, cams, model, seed=seed, params=sp, views=v, up=up, convention=conv)
        params = {
            "noise": model.to_dict(),
            "views": scene_out.meta["views"],
            "subject": subject if rig.suffix.lower() == ".json" else None,
            "up": up,
            "stride": stride,
            "convention": conv.name,
            "people": people,
            "scene": sp.to_dict(),
        }
        write_people(out, scene_out, prov=provenance(inputs=[*poses, rig, *extra_in], params=params, seed=seed))
        _scene_summary(scene_out, out, model.name)


def _scene_summary(sc, out, noise_name):
    from rich.table import Table

    F, V, P, J, _ = sc.keypoints2d.shape
    c = sc.meta["sim_counts"]
    pl = sc.meta["placement"]
    t = Table(title=f"ppp simulate (scene) -> {out}", show_header=True)
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("frames x views x slots x joints", f"{F} x {V} x {P} x {J}")
    t.add_row("people (ground truth)", str(len(sc.gt_ids)))
    t.add_row("cameras", ", ".join(sc.rig.names))
    t.add_row("noise model / seed", f"{noise_name} / {sc.meta['seed']}")
    t.add_row(
        "placement",
        f"{pl['layout']} r = {pl['radius_mm']:.0f} mm about ("
        + ", ".join(f"{x:.0f}" for x in pl["centre_mm"])
        + ") mm"
        + ("" if pl["slots_in_view"] else " (some slots outside an image)"),
    )
    seen = max(c["visible_person_views"], 1)
    t.add_row("detections (true / all)", f"{c['true_detections']} / {c['detections']}")
    t.add_row("missed people (person-views)", f"{c['missed_people']} ({100 * c['missed_people'] / seen:.1f} %)")
    t.add_row("too few joints to report", str(c["too_few_joints"]))
    t.add_row("occluded joints", str(c["occluded_joints"]))
    t.add_row("ghosts / partial people", f"{c['ghosts']} / {c['partial_people']}")
    console.print(t)


def _summary_rows(t, dims, camera_names, noise_name, meta, r) -> None:
    """The rows both simulate summaries (in memory, streamed) show: sizes ``dims (F, V, J)``,
    cameras, noise, convention, placement (from the predictions' ``meta``) and error rates ``r``."""
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("frames x views x joints", " x ".join(str(d) for d in dims))
    t.add_row("cameras", ", ".join(camera_names))
    t.add_row("noise model / seed", f"{noise_name} / {meta['seed']}")
    conv = meta.get("convention", {})
    n_conv = len(conv.get("definition", {}).get("joints", {}))
    t.add_row(
        "joint convention", f"{conv.get('name', 'mocap')}" + (f" ({n_conv} joints moved)" if n_conv else " (identity)")
    )
    pl = meta["placement"]
    if pl.get("center"):
        t.add_row(
            "placement",
            f"{len(pl['sequences'])} sequence(s) under look-at ("
            + ", ".join(f"{x:.0f}" for x in pl["look_at_mm"])
            + ") mm, up "
            + str([round(x, 3) for x in pl["up"]]),
        )
    else:
        t.add_row("placement", "as given (--no-center)")
    t.add_row("missing points (all causes)", f"{100 * r['missing']:.2f} %")
    t.add_row("  outside image / behind camera", f"{100 * r['outside']:.2f} %")
    t.add_row("  missed detections", f"{100 * r['missed']:.2f} %")
    t.add_row("gross outliers", f"{100 * r['outlier']:.2f} %")
    t.add_row(
        "views with a limb / body swap", f"{100 * r['swap_limb_views']:.2f} % / {100 * r['swap_body_views']:.2f} %"
    )


def _summary(pred, out, noise_name):
    import numpy as np
    from rich.table import Table

    from ppp_toolkit.simulate import error_rates

    F, V, J, _ = pred.keypoints2d.shape
    r = error_rates(pred)
    err = np.linalg.norm(pred.keypoints2d - pred.keypoints2d_gt, axis=-1)
    vis = np.isfinite(err)
    t = Table(title=f"ppp simulate -> {out}", show_header=True)
    _summary_rows(t, (F, V, J), pred.rig.names, noise_name, pred.meta, r)
    if vis.any():
        t.add_row("pixel error median / 95th pct", f"{np.median(err[vis]):.2f} / {np.percentile(err[vis], 95):.2f} px")
        t.add_row("mean confidence (visible)", f"{pred.confidence[vis].mean():.3f}")
    console.print(t)


class FramesBar:
    """A progress bar with frames/s and the time left, for inputs of at least ``min_frames``
    frames (started on the first report)."""

    def __init__(self, what: str, min_frames: int = 20000):
        self.what = what
        self.min_frames = min_frames
        self.bar = None
        self.task = None

    def __call__(self, done, total):
        if self.bar is None:
            if total < self.min_frames:
                return
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(
                TextColumn(self.what),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("{task.fields[fps]} frames/s"),
                TimeRemainingColumn(),
                console=console,
                transient=True,
            )
            self.bar.start()
            self.task = self.bar.add_task("frames", total=total, fps="-")
        t = self.bar.tasks[0]
        rate = done / t.elapsed if t.elapsed else 0.0
        self.bar.update(self.task, completed=done, fps=f"{rate:,.0f}")

    def stop(self):
        if self.bar is not None:
            self.bar.stop()


def _stream_summary(s, out, noise_name):
    from rich.table import Table

    r = s["rates"]
    meta = s["meta"]
    t = Table(title=f"ppp simulate -> {out} (streamed, {s['chunk_frames']} frames a chunk)", show_header=True)
    _summary_rows(t, (s["frames"], s["views"], s["joints"]), s["camera_names"], noise_name, meta, r)
    if s["pixel_error_median"] is not None:
        t.add_row(
            "pixel error median / 95th pct (sampled)",
            f"{s['pixel_error_median']:.2f} / {s['pixel_error_p95']:.2f} px",
        )
        t.add_row("mean confidence (visible)", f"{s['mean_confidence_visible']:.3f}")
    t.add_row("speed", f"{s['frames'] / s['seconds']:,.0f} frames/s ({s['seconds']:.2f} s)")
    e = s.get("engine") or {}
    if e.get("engine", "local") != "local":
        where = "a local cluster" if e.get("cluster") == "local" else str(e.get("scheduler"))
        t.add_row("engine", f"{e['engine']}: {e['workers']} workers on {where}, {s['tasks']} tasks")
    console.print(t)
