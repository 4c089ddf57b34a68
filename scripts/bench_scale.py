"""Scaling to 10M frames (issue 16, Proof): ``ppp simulate``, ``ppp triangulate`` (AT, HT default)
and ``ppp score`` streamed on .h5 inputs of 10k / 1M / 10M real frames (4 views) and 1M frames on a
9-camera rig: wall time, frames/s, time / library call, peak RSS; then, on the largest 4-view input,
``ppp triangulate --method at`` on a Dask LocalCluster of 1 and 2 workers against the local engine
(wall, overhead per task, outputs compared bit for bit).

Frames, rigs and the way each command is run are scripts/bench_stream.py's (CMU 03 tiled, one
sequence per 100,000 frames, H36M S9; each command a fresh process under ``/usr/bin/time -v``).
The library call is timed (a fresh process, arrays in memory) up to ``--library-max`` frames; above
that the arrays do not fit this machine, and the ratio is given against the largest measured library
call scaled by the frames (marked *est.*: the kernels are linear in the frames).

    .venv/bin/python scripts/bench_scale.py [--sizes 10000,1000000,10000000] [--nine-view-sizes 1000000]

Writes reports/scale.md and reports/scale.json after every row (a long run that is stopped keeps what
it measured).  The big temporary files are deleted as soon as they are not needed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_stream import PPP, ROOT, SEQ_FRAMES, bench_inputs, lib_time, run, same_h5, tile, uptime  # noqa: E402


def disk_gb(p: Path) -> float:
    return shutil.disk_usage(p).free / 1e9


def stream_of(path: Path) -> dict:
    """The engine run a streamed output records: provenance.params.stream (engine, chunk_frames, tasks)."""
    from ppp_toolkit.io.store import read_arrays

    prov = json.loads(str(read_arrays(path, keys=["provenance"])["provenance"]))
    return prov.get("params", {}).get("stream") or {}


def write(report: dict) -> None:
    (ROOT / "reports" / "scale.json").write_text(json.dumps(report, indent=1) + "\n")
    rows, dask = report["rows"], report["dask"]
    md = [
        "# Scaling to 10M frames (issue 16)",
        "",
        f"`{report['command']}` at git {report['git_rev']} ({report['started']}) on {report['machine']['platform']}, "
        f"{report['machine']['cpus']} CPUs (the 1-minute load average before each run is in the table).",
        "",
        "Frames: CMU 03 imported with `ppp import-mocap` (2,522 frames at 30 fps) tiled to N, one sequence per "
        f"{SEQ_FRAMES:,} frames; rig H36M S9 (4 views), and a 9-camera rig (S9's 4 cameras and 5 copies turned about "
        "the vertical; scripts/bench_stream.py). Every command is streamed (the default for .h5 files) in a fresh "
        "process; peak RSS = its maximum resident set size (`/usr/bin/time -v`). Library = the library call on arrays "
        "already in memory, a fresh process; above the largest size it was measured at, the library time is that "
        "call's time scaled by the frames (*est.*). Streamed == in memory bit for bit was checked at 1M frames in "
        "reports/stream.md.",
        "",
        "| command | frames | views | git | wall s | frames/s | peak RSS MiB | library s | wall / library | load |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        lib = "-" if r["library_s"] is None else f"{r['library_s']}" + (" est." if r["library_estimated"] else "")
        ratio = "-" if r["ratio_vs_library"] is None else f"{r['ratio_vs_library']}"
        md.append(
            f"| {r['command']} | {r['frames']:,} | {r['views']} | {r.get('git_rev', report['git_rev'])} | "
            f"{r['wall_s']:.2f} | {r['frames_per_s']:,} | "
            f"{r['peak_rss_mib']:,} | {lib} | {ratio} | {r['load_1min']} |"
        )
    if dask:
        md += [
            "",
            "## `--engine dask` on the largest input",
            "",
            "`ppp triangulate preds.h5 --method at --engine dask --workers N` (a `LocalCluster` of N worker processes, "
            "one thread each, started by the command: its start-up is in the wall time) against the local engine on "
            "the same file. Overhead per task = (wall with 1 worker - wall local) / tasks.",
            "",
            "| engine | frames | git | tasks | wall s | frames/s | peak RSS MiB (client) | overhead per task ms "
            "| identical to local | load |",
            "|---|---:|---|---:|---:|---:|---:|---:|---|---:|",
        ]
        for r in dask:
            oh = "-" if r.get("overhead_per_task_ms") is None else f"{r['overhead_per_task_ms']:.0f}"
            same = (
                "-" if r["identical_to_local"] is None else ("yes (bit for bit)" if r["identical_to_local"] else "NO")
            )
            md.append(
                f"| {r['engine']} | {r['frames']:,} | {r.get('git_rev', report['git_rev'])} | {r['tasks']} | "
                f"{r['wall_s']:.2f} | {r['frames_per_s']:,} | "
                f"{r['peak_rss_mib']:,} | {oh} | {same} | {r['load_1min']} |"
            )
    md += ["", *report.get("notes", [])]
    (ROOT / "reports" / "scale.md").write_text("\n".join(md) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="10000,1000000,10000000")
    ap.add_argument("--nine-view-sizes", default="1000000")
    ap.add_argument("--library-max", type=int, default=1_000_000, help="largest size whose library call is run")
    ap.add_argument("--dask-workers", default="1,2", help="LocalCluster sizes run on the largest 4-view input")
    ap.add_argument("--work", default="/tmp/ppp_bench_scale")
    ap.add_argument("--rerun", metavar="PREDS", help="append to reports/scale.json: triangulate AT, HT and score "
                    "(and --dask-workers) at this revision on an existing predictions file of this run")  # fmt: skip
    ap.add_argument("--commands", default="simulate,triangulate AT,triangulate HT,score", help="the commands run "
                    "(comma-separated; simulate always runs to make the input)")  # fmt: skip
    ap.add_argument(
        "--append", action="store_true", help="add the rows to reports/scale.json (each row has its git revision)"
    )
    args = ap.parse_args()
    if args.rerun:
        return rerun(Path(args.rerun), args)
    sizes = [(int(s), 4) for s in args.sizes.split(",") if s.strip()]
    sizes += [(int(s), 9) for s in args.nine_view_sizes.split(",") if s.strip()]
    largest4 = max([n for n, v in sizes if v == 4], default=0)
    work = Path(args.work)
    rig4, rig9, base = bench_inputs(work)
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    report = {
        "command": "python scripts/bench_scale.py " + " ".join(sys.argv[1:]),
        "git_rev": rev.stdout.strip(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()},
        "sequence_frames": SEQ_FRAMES,
        "rows": [],
        "dask": [],
    }
    if args.append:
        old_report = json.loads((ROOT / "reports" / "scale.json").read_text())
        old_report.setdefault("commands_appended", []).append(report["command"] + " at git " + report["git_rev"])
        report, rev_now = old_report, report["git_rev"]
    else:
        rev_now = report["git_rev"]
    per_frame_lib: dict[tuple[str, int], float] = {}  # (command, views) -> library seconds a frame, largest size
    for n, views in sizes:
        rig = rig4 if views == 4 else rig9
        d = work / f"{n}_{views}"
        d.mkdir(exist_ok=True)
        poses, preds = d / "poses.h5", d / "preds.h5"
        tile(base, poses, n)
        cmds = {
            "simulate": [PPP, "simulate", str(poses), "--rig", str(rig), "--seed", "1", "--out", str(preds)],
            "triangulate AT": [PPP, "triangulate", str(preds), "--method", "at", "--out", str(d / "at.h5")],
            "triangulate HT": [PPP, "triangulate", str(preds), "--out", str(d / "ht.h5")],
            "score": [PPP, "score", str(d / "ht.h5"), "--gt", str(preds), "--json", str(d / "score.json")],
        }
        for name, argv in cmds.items():
            if name not in args.commands.split(",") and name != "simulate":
                continue
            r = run(argv)
            lib, est = None, False
            if n <= args.library_max:
                kind = {"simulate": "simulate", "triangulate AT": "at", "triangulate HT": "ht", "score": "score"}[name]
                src = {"simulate": (poses, rig), "at": (preds,), "ht": (preds,), "score": (d / "ht.h5", preds)}[kind]
                lib = lib_time(kind, *src)
                per_frame_lib[(name, views)] = lib / n
            elif (name, views) in per_frame_lib:
                lib, est = per_frame_lib[(name, views)] * n, True
            row = {
                "command": name,
                "frames": n,
                "views": views,
                "wall_s": round(r["wall_s"], 2),
                "frames_per_s": round(n / r["wall_s"]),
                "peak_rss_mib": round(r["peak_rss_mib"]),
                "library_s": None if lib is None else round(lib, 2),
                "library_estimated": est,
                "ratio_vs_library": None if not lib else round(r["wall_s"] / lib, 2),
                "load_1min": round(r["load_1min"], 2),
                "disk_free_gb": round(disk_gb(work), 1),
                "git_rev": rev_now,
            }
            report["rows"].append(row)
            print(json.dumps(row), flush=True)
            write(report)
            if name == "simulate":
                poses.unlink()
        if n == largest4 and views == 4 and args.dask_workers.strip():
            local = d / "at.h5"
            row_local = next(r for r in report["rows"] if r["command"] == "triangulate AT" and r["frames"] == n)
            tasks = int(stream_of(local).get("tasks", 0))
            report["dask"].append({"engine": "local", "frames": n, "tasks": tasks, "wall_s": row_local["wall_s"],
                                   "frames_per_s": row_local["frames_per_s"], "peak_rss_mib": row_local["peak_rss_mib"],
                                   "identical_to_local": None, "load_1min": row_local["load_1min"]})  # fmt: skip
            wall1 = None
            for w in (int(x) for x in args.dask_workers.split(",")):
                out = d / f"at_dask{w}.h5"
                argv = [PPP, "triangulate", str(preds), "--method", "at", "--engine", "dask", "--workers", str(w),
                        "--out", str(out)]  # fmt: skip
                r = run(argv)
                st = stream_of(out)
                wall1 = r["wall_s"] if w == 1 else wall1
                oh = (wall1 - row_local["wall_s"]) / tasks * 1000 if w == 1 and tasks else None
                report["dask"].append({
                    "engine": f"dask {w} worker(s)", "frames": n, "tasks": int(st.get("tasks", 0)),
                    "wall_s": round(r["wall_s"], 2), "frames_per_s": round(n / r["wall_s"]),
                    "peak_rss_mib": round(r["peak_rss_mib"]), "overhead_per_task_ms": oh,
                    "identical_to_local": bool(same_h5(local, out)), "load_1min": round(r["load_1min"], 2),
                    "stream": st,
                })  # fmt: skip
                print(json.dumps(report["dask"][-1]), flush=True)
                write(report)
                out.unlink()
        shutil.rmtree(d, ignore_errors=True)
    report["load_at_end"] = uptime()
    write(report)


def rerun(preds: Path, args) -> None:
    """The rows of the commands that read ``preds`` (an existing 4-view predictions file, e.g. the
    10M one of an earlier run) again at this revision, appended to reports/scale.json; library
    times scaled from the report's largest measured ones (same library code)."""
    import h5py

    report = json.loads((ROOT / "reports" / "scale.json").read_text())
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    rev = rev.stdout.strip()
    with h5py.File(preds, "r") as f:
        n = int(f["keypoints2d"].shape[0])
    lib: dict[str, float] = {}  # command -> library seconds a frame, from its largest measured 4-view row
    for r in sorted(report["rows"], key=lambda r: r["frames"]):
        if r["views"] == 4 and not r["library_estimated"] and r["library_s"]:
            lib[r["command"]] = r["library_s"] / r["frames"]
    d = Path(args.work) / f"rerun_{n}"
    d.mkdir(parents=True, exist_ok=True)
    cmds = {
        "triangulate AT": [PPP, "triangulate", str(preds), "--method", "at", "--out", str(d / "at.h5")],
        "triangulate HT": [PPP, "triangulate", str(preds), "--out", str(d / "ht.h5")],
        "score": [PPP, "score", str(d / "ht.h5"), "--gt", str(preds), "--json", str(d / "score.json")],
    }
    report["command_rerun"] = "python scripts/bench_scale.py " + " ".join(sys.argv[1:])
    for name, argv in cmds.items():
        r = run(argv)
        lb = lib.get(name, 0) * n or None
        row = {"command": name, "frames": n, "views": 4, "git_rev": rev, "wall_s": round(r["wall_s"], 2),
               "frames_per_s": round(n / r["wall_s"]), "peak_rss_mib": round(r["peak_rss_mib"]),
               "library_s": None if lb is None else round(lb, 2), "library_estimated": True,
               "ratio_vs_library": None if lb is None else round(r["wall_s"] / lb, 2),
               "load_1min": round(r["load_1min"], 2), "disk_free_gb": round(disk_gb(d), 1)}  # fmt: skip
        report["rows"].append(row)
        print(json.dumps(row), flush=True)
        write(report)
        if name == "triangulate HT":
            (d / "at.h5").unlink()
    shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    main()
