"""``ppp import-mocap``: CMU ASF/AMC and BVH motion capture -> a poses file (mm, z-up)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import CompressOption, console, err_console, guard


def import_mocap(
    sources: Annotated[
        list[Path],
        typer.Argument(
            help="Mocap sources: a folder with one .asf and its .amc trials (or a folder of such folders), "
            "explicit .asf + .amc files, or .bvh files."
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output poses file (.h5 or .npz).")],
    format: Annotated[str, typer.Option("--format", help="Source format: auto (by extension), asf or bvh.")] = "auto",
    joint_map: Annotated[
        Optional[str],
        typer.Option(
            "--joint-map",
            help="Joint map: built-in name (cmu-asf, cmu-bvh) or a JSON file (data_specs/joint-map.md). "
            "Default: cmu-asf for ASF, cmu-bvh for BVH.",
        ),
    ] = None,
    units: Annotated[
        Optional[str],
        typer.Option(
            "--units",
            help="Source length unit: mm, cm, m, inch or cmu (1/0.45 inch). Default: ASF from its "
            ":units length; BVH from the joint map (cmu for cmu-bvh), required if the map states none.",
        ),
    ] = None,
    fps: Annotated[
        float, typer.Option("--fps", help="Output frame rate; 120 fps sources keep every 4th frame for 30.")
    ] = 30.0,
    source_fps: Annotated[
        Optional[float],
        typer.Option(
            "--source-fps", help="Source frame rate (AMC stores none: default 120, the CMU rate; BVH: 1/Frame Time)."
        ),
    ] = None,
    skeleton: Annotated[
        Optional[str],
        typer.Option("--skeleton", help="Target skeleton (name or JSON file). Default: the joint map's, else h36m17."),
    ] = None,
    subject: Annotated[
        Optional[str],
        typer.Option(
            "--subject", help="Subject id for every trial (default: folder / .asf name; BVH: file name up to '_')."
        ),
    ] = None,
    center: Annotated[
        bool,
        typer.Option(
            "--center/--no-center", help="Subtract each trial's mean pelvis x, y (default) or keep the mocap origin."
        ),
    ] = True,
    source_up: Annotated[str, typer.Option("--source-up", help="Up axis of the source: y (CMU, BVH) or z.")] = "y",
    compress: CompressOption = False,
):
    """Import real motion capture (CMU ASF/AMC, BVH) into one poses file: mm, z-up, feet on the floor, resampled."""
    with guard():
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TaskProgressColumn,
            TextColumn,
            TimeElapsedColumn,
        )

        from ppp_toolkit.io.formats import write_poses
        from ppp_toolkit.io.mocap import import_mocap as run
        from ppp_toolkit.io.mocap import import_mocap_h5 as run_h5
        from ppp_toolkit.io.mocap import limb_lengths
        from ppp_toolkit.io.paths import check_outputs
        from ppp_toolkit.io.store import check_format

        check_format(out)
        check_outputs({"out": out}, sources)
        streamed = out.suffix.lower() in (".h5", ".hdf5")
        count = TaskProgressColumn() if streamed else MofNCompleteColumn()  # streamed: % of the motion bytes
        with Progress(
            TextColumn("importing"),
            BarColumn(),
            count,
            TextColumn("{task.description}"),
            TimeElapsedColumn(),
            console=err_console,
            transient=True,
        ) as bar:
            task = bar.add_task("", total=None, visible=not streamed)

            def progress(done, total, action):
                bar.update(task, total=total, completed=done, description=action)

            kw = dict(
                format=format,
                joint_map=joint_map,
                units=units,
                fps=fps,
                source_fps=source_fps,
                skeleton=skeleton,
                subject=subject,
                center=center,
                source_up=source_up,
                progress=progress,
            )
            whole = None
            if streamed:  # bounded memory, written as it goes (atomic)
                import time

                t0 = time.perf_counter()
                frames = bar.add_task("", total=None, visible=False)

                def progress_frames(n, done, total, action):  # by bytes of motion text: a rate and an ETA
                    rate = n / max(time.perf_counter() - t0, 1e-9)
                    bar.update(
                        frames, total=total, completed=done, visible=True,
                        description=f"{action}: {n:,} frames, {rate:,.0f} frames/s, ETA {_eta(done, total, t0)}",
                    )  # fmt: skip

                poses = run_h5(sources, out, progress_frames=progress_frames, **kw)
                limbs = poses.limbs
            else:  # an .npz is written whole
                poses = whole = run(sources, **kw)
                limbs = limb_lengths(whole)
        if whole is not None:
            write_poses(out, whole, units="mm", prov=whole.provenance)
        for w in poses.meta.get("warnings", []):
            err_console.print(f"[yellow]warning:[/] {w}", highlight=False, markup=True, soft_wrap=True)
        _summary(poses, out, limbs)


def _eta(done: int, total: int, t0: float) -> str:
    import time

    dt = time.perf_counter() - t0
    if not done or not total or dt <= 0:
        return "-"
    return f"{max(0.0, dt * (total - done) / done):.0f} s"


def _summary(poses, out: Path, limbs: dict) -> None:
    from rich import box
    from rich.table import Table

    trials = poses.meta["trials"]
    t = Table(
        title=f"ppp import-mocap -> {out}",
        caption="femur = hip->knee, tibia = knee->ankle: median, mm",
        box=box.SIMPLE_HEAD,
        pad_edge=False,
    )
    for c, j in (
        ("subject", "left"),
        ("trials", "right"),
        ("frames in", "right"),
        ("out", "right"),
        ("fps", "right"),
        ("femur R/L", "right"),
        ("tibia R/L", "right"),
    ):
        t.add_column(c, justify=j, no_wrap=True)
    for s in dict.fromkeys(r["subject"] for r in trials):
        rs = [r for r in trials if r["subject"] == s]
        fin = sorted({r["source_fps"] for r in rs})
        L = limbs.get(s, {})
        pair = lambda a: f"{L[a + '_r']:.1f}/{L[a + '_l']:.1f}" if a + "_r" in L and a + "_l" in L else "-"
        t.add_row(
            s,
            str(len(rs)),
            f"{sum(r['n_frames_in'] for r in rs):,}",
            f"{sum(r['n_frames_out'] for r in rs):,}",
            f"{'/'.join(f'{x:g}' for x in fin)}->{poses.fps:g}",
            pair("femur"),
            pair("tibia"),
        )
    if len({r["subject"] for r in trials}) > 1:
        t.add_row(
            "all",
            str(len(trials)),
            f"{sum(r['n_frames_in'] for r in trials):,}",
            f"{poses.n_frames:,}",
            "",
            "",
            "",
            style="bold",
        )
    console.print(t)
    maps = ", ".join(m["name"] for m in poses.meta["joint_maps"].values())
    console.print(
        f"skeleton {poses.skeleton.name}, joint map {maps}, mm, z-up, floor = min ankle height per trial, "
        f"{'centred on mean pelvis x,y' if poses.meta['center'] else 'not centred'}; "
        f"resampling: {trials[0]['resampling']}",
        highlight=False,
    )
