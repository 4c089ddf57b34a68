"""``ppp leaderboard``: several score reports -> one table (markdown / CSV / terminal)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import console, err_console, guard
from .score import flags

FLAGS = {"sort": "--sort", "allow_mixed": "--allow-mixed", "out": "--out"}


def leaderboard(
    reports: Annotated[list[Path], typer.Argument(help="Report JSON files written by `ppp score --json`.")],
    out: Annotated[
        Optional[Path], typer.Option("--out", "-o", help="Write the board: .md (markdown table) or .csv.")
    ] = None,
    sort: Annotated[
        Optional[str], typer.Option("--sort", help="Sort by a column, e.g. mpjpe (ascending) or ppp@0.2 (descending).")
    ] = None,
    allow_mixed: Annotated[
        bool, typer.Option("--allow-mixed", help="Allow reports scored with different priors or thresholds.")
    ] = False,
):
    """One row per report with a fixed column order and provenance; refuses mixed priors/thresholds."""
    with guard(), flags(FLAGS):
        from rich import box
        from rich.table import Table

        from ppp_toolkit.io.paths import check_input_files
        from ppp_toolkit.metrics.board import cell
        from ppp_toolkit.metrics.registry import find
        from ppp_toolkit.metrics.workflow import leaderboard_files

        check_input_files({"reports": reports})

        b = leaderboard_files(reports, out=out, sort=sort, allow_mixed=allow_mixed)
        for n in b.notes:
            err_console.print(f"[yellow]mixed:[/] {n}", highlight=False)
        # the terminal gets the scores (registry rows shown in "board"); the provenance columns go to --out
        metric = {c: find(c) for c in b.columns if c not in ("rank", "report", "method")}
        show = [
            c
            for c in b.columns
            if c in ("rank", "report", "method") or (metric.get(c) is not None and "board" in metric[c].tables)
        ]
        show = [c for c in show if c in ("rank", "report") or any(r[c] is not None for r in b.rows)]
        head = {"rank": "#", **{c: m.short for c, m in metric.items() if m is not None and m.short and "@" not in c}}
        t = Table(
            title=f"ppp leaderboard ({len(b.rows)} reports)"
            + (f", sorted by {sort}" if sort else "")
            + "; shares in %, errors in mm",
            box=box.SIMPLE_HEAD,
            padding=(0, 1),
            pad_edge=False,
        )
        for c in show:
            t.add_column(head.get(c, c), justify="left" if c in ("report", "method") else "right", no_wrap=True)
        for r in b.rows:
            t.add_row(*[cell(r[c], c) for c in show])
        console.print(t)
        if out is not None:
            console.print(f"wrote {out}", highlight=False)
