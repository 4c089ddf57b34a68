"""``ppp rig convert``: a calibration from one format to another (TOML, EasyMocap, Human3.6M, OpenCV)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import choices, console, guard

rig_app = typer.Typer(help="Camera calibrations (rigs): convert between formats.", no_args_is_help=True)

_FORMATS = ("toml", "easymocap", "h36m", "opencv-json", "opencv-yaml")
Fmt = choices("RigFormat", _FORMATS)
Unit = choices("RigUnit", ("mm", "cm", "m"))


@rig_app.command("convert")
def convert(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            help="The calibration: .toml (anipose/Pose2Sim), .json (Human3.6M or OpenCV-style), .yml/.yaml "
            "(OpenCV-style), or an EasyMocap folder / its intri.yml or extri.yml; several OpenCV-style files "
            "(one per camera) are joined in order."
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            "--out",
            "-o",
            help="Output: .toml, .json (OpenCV-style; --to h36m for Human3.6M), .yml/.yaml (OpenCV-style), or a "
            "folder / intri.yml path for EasyMocap (writes intri.yml and extri.yml).",
        ),
    ],
    src: Annotated[
        Optional[Fmt], typer.Option("--from", help="Input format (default: from the path and content).")
    ] = None,  # type: ignore[valid-type]
    dst: Annotated[Optional[Fmt], typer.Option("--to", help="Output format (default: from the path of --out).")] = None,  # type: ignore[valid-type]
    units: Annotated[
        Optional[Unit],  # type: ignore[valid-type]
        typer.Option(
            "--units",
            help="Unit of the input translations where the format does not fix it (TOML and EasyMocap: default m; "
            "OpenCV-style files without a 'units' key need it).",
        ),
    ] = None,
    out_units: Annotated[
        Optional[Unit],  # type: ignore[valid-type]
        typer.Option(
            "--out-units",
            help="Unit of the written translations (default: m for TOML/EasyMocap, the input's for OpenCV; H36M: mm).",
        ),
    ] = None,
    subject: Annotated[str, typer.Option("--subject", help="Human3.6M JSON: the subject read or written.")] = "S9",
):
    """Convert a calibration between formats (data_specs/cameras.md); the cameras keep their order and names."""
    with guard(flags={"format": "--from", "units": "--units"}):
        from ppp_toolkit.io.paths import check_outputs
        from ppp_toolkit.io.rigfiles import easymocap_paths, read_any_rig, rig_format_of, write_any_rig

        to = rig_format_of(out, dst.value if dst else None, reading=False)
        outs = {"out": out} if to != "easymocap" else dict(zip(("out", "out extri"), easymocap_paths(out)))
        ins = [f for p in inputs for f in ((*easymocap_paths(p), p) if Path(p).is_dir() else (p,))]
        if to == "easymocap" or (src is not None and src.value == "easymocap"):
            ins += [f for p in inputs if not Path(p).is_dir() for f in easymocap_paths(p)]
        check_outputs(outs, ins)
        rig, fmt = read_any_rig(inputs, src.value if src else None, units.value if units else None, subject)
        written = write_any_rig(rig, out, to, out_units.value if out_units else None, subject)
        from rich.table import Table

        t = Table(title=f"ppp rig convert -> {', '.join(str(w) for w in written)}")
        t.add_column("quantity")
        t.add_column("value", justify="right")
        t.add_row("format", f"{fmt} -> {to}")
        t.add_row("cameras", f"{len(rig)} ({', '.join(rig.names)})")
        t.add_row("input units", rig.units)
        if rig.orthonormalized:
            t.add_row("rotations re-orthonormalised", ", ".join(rig.orthonormalized))
        if to == "h36m" and rig.names != sorted(rig.names):
            t.add_row("note", "Human3.6M JSON is read back ordered by camera name")
        console.print(t)
