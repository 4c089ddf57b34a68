#!/usr/bin/env python
"""Import speed of ``ppp import-mocap``: every shared CMU file through the library, once through the CLI.

Usage (from the repository root)::

    python scripts/bench_import.py [--data ../shared/data] [--repeat 3] [--out reports/import_speed]

Measures, on the real data in ``$PPP_DATA`` (default ``../shared/data``):

- per source (subject folders 01, 03, 35, 49 and ``131_01.bvh``) the wall time of
  ``ppp_toolkit.io.mocap.import_mocap([src])`` (median of ``--repeat`` runs) and the speed in
  **source frames per second of wall time** (frames at 120 fps read, divided by the time);
- all sources in one ``import_mocap`` call, split into parsing (ASF/AMC/BVH text -> arrays)
  and forward kinematics (the same calls the import makes, timed separately);
- one ``ppp import-mocap <all sources> --out <tmp>.h5`` run in a subprocess (includes Python
  start-up, imports, SHA-256 of the inputs, writing the h5 file).

Writes ``<out>.md`` and ``<out>.json`` with the command, toolkit version, machine and date.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppp_toolkit import __version__  # noqa: E402
from ppp_toolkit.bench.common import cpu_model  # noqa: E402
from ppp_toolkit.io import asf as asf_io  # noqa: E402
from ppp_toolkit.io import bvh as bvh_io  # noqa: E402
from ppp_toolkit.io.mocap import find_trials, import_mocap, load_joint_map, resolve_sources  # noqa: E402
from ppp_toolkit.skeleton import load_skeleton  # noqa: E402


def timed(fn, repeat):
    ts, out = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t)
    return statistics.median(ts), ts, out


def split_parse_fk(sources):
    """Time parsing and FK separately for every trial (the same calls import_mocap makes)."""
    sk = load_skeleton("h36m17")
    t_parse = t_fk = 0.0
    frames = 0
    asfs = {}
    for tr in find_trials(sources):
        jm = load_joint_map("cmu-asf" if tr.format == "asf" else "cmu-bvh")
        t = time.perf_counter()
        if tr.format == "asf":
            key = tr.skeleton_file
            if key not in asfs:
                asfs[key] = asf_io.read_asf(key)
            src = asfs[key]
            mo = asf_io.read_amc(tr.motion, src)
        else:
            src = bvh_io.read_bvh(tr.motion)
        t_parse += time.perf_counter() - t
        pts = sorted({p for ps in resolve_sources(jm, sk, tr.format, src, tr.motion) for p in ps})
        t = time.perf_counter()
        if tr.format == "asf":
            asf_io.forward_kinematics(src, mo, pts)
            frames += mo.n_frames
        else:
            bvh_io.forward_kinematics(src, pts)
            frames += src.n_frames
        t_fk += time.perf_counter() - t
    return t_parse, t_fk, frames


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", default=str(ROOT / "reports" / "import_speed"))
    a = ap.parse_args(argv)
    data = Path(a.data).resolve()
    sources = {s: data / "cmu-asfamc" / s for s in ("01", "03", "35", "49")}
    sources["131 (BVH)"] = data / "cmu-bvh" / "131_01.bvh"
    missing = [str(p) for p in sources.values() if not p.exists()]
    if missing:
        sys.exit(f"bench_import: data not found: {', '.join(missing)} (set PPP_DATA or --data)")

    rows = []
    import_mocap([sources["35"]])  # warm-up (imports, caches)
    for name, src in sources.items():
        med, ts, p = timed(lambda: import_mocap([src]), a.repeat)
        n_in = sum(t["n_frames_in"] for t in p.meta["trials"])
        rows.append(
            {
                "source": name,
                "path": str(src),
                "trials": len(p.meta["trials"]),
                "frames_in": n_in,
                "frames_out": int(p.n_frames),
                "seconds_median": med,
                "seconds_all": ts,
                "frames_per_s": n_in / med,
            }
        )
    all_src = list(sources.values())
    med, ts, p = timed(lambda: import_mocap(all_src), a.repeat)
    n_all = sum(t["n_frames_in"] for t in p.meta["trials"])
    total = {
        "trials": len(p.meta["trials"]),
        "frames_in": n_all,
        "frames_out": int(p.n_frames),
        "seconds_median": med,
        "seconds_all": ts,
        "frames_per_s": n_all / med,
    }
    tp, tf, nf = split_parse_fk(all_src)
    split = {"parse_s": tp, "fk_s": tf, "frames": nf, "parse_frames_per_s": nf / tp, "fk_frames_per_s": nf / tf}

    ppp = shutil.which("ppp") or str(Path(sys.executable).with_name("ppp"))
    with tempfile.TemporaryDirectory() as tmp:
        out_h5 = Path(tmp) / "cmu_all.h5"
        cmd = [ppp, "import-mocap", *map(str, all_src), "--out", str(out_h5)]
        t = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        t_cli = time.perf_counter() - t
        if r.returncode != 0:
            sys.exit(f"bench_import: CLI failed ({r.returncode}): {r.stderr.strip()}")
        size = out_h5.stat().st_size
    cli = {
        "command": " ".join(["ppp", "import-mocap", *map(str, all_src), "--out", "cmu_all.h5"]),
        "seconds": t_cli,
        "frames_in": n_all,
        "frames_per_s": n_all / t_cli,
        "output_bytes": size,
    }

    info = {
        "command": " ".join(["python", "scripts/bench_import.py", *(argv if argv is not None else sys.argv[1:])]),
        "toolkit_version": __version__,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": {
            "nproc": os.cpu_count(),
            "cpu_model": cpu_model(),
            "python": platform.python_version(),
            "numpy": np.__version__,
            "platform": platform.platform(),
        },
        "data": str(data),
        "repeat": a.repeat,
        "per_source": rows,
        "library_all": total,
        "parse_vs_fk": split,
        "cli_once": cli,
        "note": "frames/s = source frames (120 fps) read per second of wall time; median of --repeat runs; "
        "the machine may be shared with other jobs, so times are indicative",
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(info, indent=2) + "\n")
    m = info["machine"]
    lines = [
        "# Import speed: `ppp import-mocap` on the shared CMU data",
        "",
        f"Command: `{info['command']}` — toolkit {__version__}, {info['date']}.  ",
        f"Machine: {m['nproc']} CPUs ({m['cpu_model']}), Python {m['python']}, numpy {m['numpy']}.  ",
        f"Data: `{data}`.  Library times are the median of {a.repeat} runs; the machine may be shared "
        "with other jobs, so the numbers are indicative.",
        "",
        "Speed = source frames (at 120 fps) per second of wall time.  Each run parses the files, runs forward "
        "kinematics, maps to h36m17, converts units/axes, floors, centres and resamples to 30 fps "
        "(`import_mocap`, no file written).",
        "",
        "| source | trials | frames in (120 fps) | frames out (30 fps) | wall s | frames/s |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for r_ in rows:
        lines.append(
            f"| {r_['source']} | {r_['trials']} | {r_['frames_in']:,} | {r_['frames_out']:,} | "
            f"{r_['seconds_median']:.3f} | {r_['frames_per_s']:,.0f} |"
        )
    lines.append(
        f"| **all, one call** | {total['trials']} | {total['frames_in']:,} | {total['frames_out']:,} | "
        f"{total['seconds_median']:.3f} | {total['frames_per_s']:,.0f} |"
    )
    lines += [
        "",
        f"Split (all sources, one pass): parsing {tp:.3f} s ({split['parse_frames_per_s']:,.0f} frames/s), "
        f"forward kinematics of the mapped points {tf:.3f} s ({split['fk_frames_per_s']:,.0f} frames/s).",
        "",
        f"CLI once: `{cli['command']}` — {t_cli:.2f} s wall including Python start-up, imports, SHA-256 of "
        f"the inputs and writing the h5 ({size / 1e6:.1f} MB): {cli['frames_per_s']:,.0f} frames/s.",
        "",
    ]
    out.with_suffix(".md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
