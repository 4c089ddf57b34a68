"""``ppp bench``: the paper's tables on real data, aniposelib side by side, speed -> reports/."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import console, guard, parse_int_list


def bench(
    out: Annotated[
        Optional[Path],
        typer.Option(
            "--out",
            "-o",
            help="Output folder for the Markdown / JSON / PNG reports (default: reports, or reports/quick with --quick so that a smoke run never overwrites the real reports).",
        ),
    ] = None,
    quick: Annotated[
        bool,
        typer.Option(
            "--quick", help="Fast smoke version: 200 frames per set, 2 seeds, small sweeps and sizes (not a result)."
        ),
    ] = False,
    only: Annotated[
        Optional[str], typer.Option("--only", help="Comma-separated parts to run: tables, peers, speed (default: all).")
    ] = None,
    data: Annotated[
        Optional[Path], typer.Option("--data", help="Real data folder (default: $PPP_DATA or ../shared/data).")
    ] = None,
    prior: Annotated[
        Optional[Path],
        typer.Option("--prior", help="Prior bundle (default: the shipped prior fitted on CMU 01/35/49)."),
    ] = None,
    conventions: Annotated[
        Optional[str],
        typer.Option(
            "--conventions",
            help="Comma-separated joint conventions (built-in names or JSON files, as `ppp simulate --convention`): every table uses mocap; each other one adds the S9/typical plan to table 1 and typical rows to table 4 (default mocap,openpose).",
        ),
    ] = None,
    seeds: Annotated[
        Optional[str], typer.Option("--seeds", help="Comma-separated simulation seeds (default 0,1,2; --quick 0,1).")
    ] = None,
    max_frames: Annotated[
        Optional[int],
        typer.Option("--max-frames", help="Cap on the frames of each evaluation set (evenly subsampled)."),
    ] = None,
    optim_frames: Annotated[
        Optional[int],
        typer.Option("--optim-frames", help="Frames per seed for aniposelib optim_points (default 300; --quick 30)."),
    ] = None,
    sizes: Annotated[
        Optional[str], typer.Option("--sizes", help="Scaling sizes in frames, e.g. 10000,100000,1000000.")
    ] = None,
    repeats: Annotated[
        Optional[int], typer.Option("--repeats", help="Timing: median of this many runs (default 3).")
    ] = None,
    scaling_budget: Annotated[
        Optional[float],
        typer.Option(
            "--scaling-budget",
            help="Skip a scaling point predicted to take longer than this many seconds (0 = never skip).",
        ),
    ] = None,
):
    """Reproduce the paper's tables on CMU mocap + Human3.6M rigs, compare with aniposelib, time every step."""
    with guard():
        import time

        from ppp_toolkit.bench import BenchConfig, run_bench
        from ppp_toolkit.bench.common import PARTS, default_command
        from ppp_toolkit.errors import InputError

        if out is None:
            out = Path("reports") / "quick" if quick else Path("reports")
        parts = tuple(p.strip() for p in only.split(",") if p.strip()) if only else PARTS
        sd = parse_int_list(seeds, "--seeds")
        sz = parse_int_list(sizes, "--sizes")
        conv = tuple(c.strip() for c in conventions.split(",") if c.strip()) if conventions is not None else None
        kw = dict(
            out=out,
            data=data,
            prior=prior,
            only=parts,
            command=default_command(),
            conventions=conv,
            seeds=tuple(sd) if sd else None,
            max_frames=max_frames,
            optim_frames=optim_frames,
            scaling_sizes=tuple(sz) if sz else None,
            repeats=repeats,
            scaling_budget_s=scaling_budget,
        )
        if quick:
            cfg = BenchConfig.quick_preset(**kw)
        else:
            cfg = BenchConfig(**{k: v for k, v in kw.items() if v is not None})
        if any(p not in PARTS for p in parts):
            raise InputError(f"--only: expected a comma-separated subset of {','.join(PARTS)}, got '{only}'")
        t0 = time.perf_counter()

        def progress(msg: str) -> None:
            console.print(f"[dim]{time.perf_counter() - t0:7.1f} s[/]  {msg}", highlight=False)

        res = run_bench(cfg, progress)
        _summary(res, out)


def _summary(res: dict, out: Path) -> None:
    from rich.table import Table

    t = Table(title=f"ppp bench -> {out}  ({res['seconds']:.0f} s)")
    t.add_column("part")
    t.add_column("seconds", justify="right")
    for k, v in res["parts"].items():
        t.add_row(k, f"{v:.0f}")
    console.print(t)
    h = res.get("headline") or {}
    for key in ("b131/typical", "s03/typical"):
        if key not in h:
            continue
        ht = Table(title=f"headline: {key} (rig S9)")
        for c in ("method", "MPJPE mm", "PPP@0.2 %", "frames/s"):
            ht.add_column(c, justify="left" if c == "method" else "right")
        for k in ("at", "ht_default", "ani_tri", "optim_on", "optim_off"):
            e = h[key].get(k)
            if not e or e.get("mpjpe") is None:
                continue
            ht.add_row(
                e["label"],
                f"{e['mpjpe']:.1f}",
                "–" if e.get("ppp@0.2") is None else f"{100 * e['ppp@0.2']:.1f}",
                "–" if not e.get("fps") else f"{e['fps']:,.0f}",
            )
        console.print(ht)
    console.print(f"wrote {len(res['files'])} files; index: {Path(out) / 'README.md'}")
