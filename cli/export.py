"""``ppp export``: a 3D poses file -> TRC (OpenSim / Pose2Sim), C3D, tidy CSV (or npz / h5)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import console, guard


def export(
    poses3d: Annotated[Path, typer.Argument(help="3D poses file (.npz/.h5), e.g. from `ppp triangulate`.")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output file: .trc, .c3d, .csv, .npz or .h5.")],
    units: Annotated[
        Optional[str],
        typer.Option(
            "--units", help="Units written: m or mm (default: m for .trc, as OpenSim and Pose2Sim use; mm otherwise)."
        ),
    ] = None,
    fmt: Annotated[
        Optional[str], typer.Option("--format", help="npz, h5, trc, c3d or csv (default: from the suffix of --out).")
    ] = None,
    method: Annotated[
        Optional[str],
        typer.Option("--method", help="Value of the CSV 'method' column (default: the poses file's meta.method)."),
    ] = None,
    y_up: Annotated[
        bool,
        typer.Option(
            "--y-up", help="TRC only: rotate a z-up world to OpenSim's y-up as Pose2Sim does (TRC X,Y,Z = world Y,Z,X)."
        ),
    ] = False,
    chunk_frames: Annotated[
        Optional[int],
        typer.Option(
            "--chunk-frames",
            help="An .h5 poses file exported to .h5/.trc/.csv is streamed this many frames at a time (bounded memory, same file; default 65536; 0 = read it whole).",
        ),
    ] = None,
):
    """Write 3D poses for other tools (data_specs/trc-csv.md; C3D needs ezc3d, the c3d extra)."""
    with guard(flags={"chunk_frames": "--chunk-frames"}):
        from ppp_toolkit.io.export import format_from_path, write_poses_as
        from ppp_toolkit.io.formats import read_poses
        from ppp_toolkit.io.paths import check_input_files, check_outputs
        from ppp_toolkit.io.store import provenance
        from ppp_toolkit.stream import check_chunk_option

        chunk_frames = check_chunk_option(chunk_frames)
        f = format_from_path(out, fmt)
        check_input_files({"poses3d": poses3d})
        check_outputs({"out": out}, [poses3d])
        u = units or ("m" if f == "trc" else "mm")
        from ppp_toolkit.stream import is_h5

        if chunk_frames != 0 and f in ("h5", "trc", "csv") and is_h5(poses3d):
            from ppp_toolkit.io.export import export_stream
            from ppp_toolkit.io.store import array_names

            if "person" not in array_names(poses3d):
                m = method
                if m is None:
                    from ppp_toolkit.io.store import get_json, read_arrays

                    m = (get_json(read_arrays(poses3d, keys=["meta"]), "meta", poses3d, {}) or {}).get("method")
                from .simulate import FramesBar

                bar = FramesBar("exporting")
                try:
                    F, sk, fps, _, frac = export_stream(
                        poses3d,
                        out,
                        f,
                        u,
                        m,
                        prov=provenance(
                            inputs=[poses3d], params={"format": f, "units": u, "stream": {"chunk_frames": chunk_frames}}
                        ),
                        y_up=y_up,
                        chunk_frames=chunk_frames,
                        progress=bar,
                    )
                finally:
                    bar.stop()
                _table(out, f, u, m, F, sk, fps, frac)
                return
        p = read_poses(poses3d)
        m = method if method is not None else (p.meta or {}).get("method")
        write_poses_as(out, p, f, u, m, prov=provenance(inputs=[poses3d], params={"format": f, "units": u}), y_up=y_up)
        _summary(p, out, f, u, m)


def _summary(p, out, fmt, units, method):
    import numpy as np

    _table(out, fmt, units, method, p.n_frames, p.skeleton, p.fps, float(np.isnan(p.joints3d).any(-1).mean()))


def _table(out, fmt, units, method, n_frames, skeleton, fps, missing):
    from rich.table import Table

    t = Table(title=f"ppp export -> {out}")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("format / units", f"{fmt} / {units}")
    t.add_row("frames x joints", f"{n_frames} x {skeleton.n_joints} ({skeleton.name})")
    t.add_row("fps", f"{fps:g}")
    t.add_row("method", str(method or "-"))
    t.add_row("missing joint positions", f"{100 * missing:.2f} %")
    console.print(t)
