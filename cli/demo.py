"""``ppp demo``: the whole pipeline on built-in synthetic data, no files needed."""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from .common import announce_compile, console, guard


def demo(
    frames: Annotated[int, typer.Option("--frames", help="Number of synthetic frames.")] = 2000,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the poses and of the detector-error model.")] = 0,
    noise: Annotated[
        str, typer.Option("--noise", help="Detector-error preset: clean, typical, hard (or a JSON file).")
    ] = "typical",
    views: Annotated[int, typer.Option("--views", help="Cameras on the built-in ring rig.")] = 4,
):
    """Run LT / AT / HT on synthetic poses from the shipped prior and print MPJPE, PA-MPJPE, PPP@0.2, f/s."""
    with guard():
        if seed < 0:
            from ppp_toolkit.errors import InputError

            raise InputError(f"--seed: expected an integer >= 0, got {seed}")
        from ppp_toolkit.demo import run_demo

        announce_compile()
        with console.status("simulating, triangulating and scoring ..."):
            out = run_demo(frames, seed, noise, views)
    t = Table(
        title=f"ppp demo: {out['frames']} synthetic frames (random walk in the default prior's PCA space), "
        f"{out['views']}-camera ring rig, '{out['noise']}' detector errors, seed {out['seed']}"
    )
    for c in ("method", "MPJPE mm", "PA-MPJPE mm", f"PPP@{out['R']:g}", f"bones@{out['R']:g}", "frames/s"):
        t.add_column(c, justify="left" if c == "method" else "right")
    for r in out["rows"]:
        t.add_row(
            r["method"],
            f"{r['mpjpe_mm']:.1f}",
            f"{r['pa_mpjpe_mm']:.1f}",
            f"{100 * r['ppp']:.1f}%",
            f"{100 * r['ppp_bones']:.1f}%",
            f"{r['fps']:,.0f}" if r["fps"] else "-",
        )
    console.print(t)
    console.print(
        "PPP is GT-referenced (bones within R of the true length and every joint angle inside the "
        "prior's occupancy). Synthetic data: a smoke test of the pipeline, not a benchmark; "
        "see reports/ for real-data numbers (the spatio-temporal method sht is measured on real motion "
        "in reports/sht.md: these synthetic frames are not physical motion)."
    )
