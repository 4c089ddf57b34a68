"""Streaming (issue 16 item 1): ``ppp simulate``, ``ppp triangulate`` (AT, HT default) and
``ppp score`` on .h5 inputs of 10k / 100k / 1M real frames, streamed (default) vs in memory
(``PPP_CHUNK_FRAMES=0``): wall time, frames/s, time / library call, peak RSS, and whether the
streamed outputs equal the in-memory ones bit for bit.

Frames: CMU subject 03 (4 trials, 2,522 frames at 30 fps) imported with ``ppp import-mocap``,
tiled to N frames; every 100,000 frames form one sequence (subject ``seqK``), so the number
of sequences grows with N as a dataset's trials do.  Rig: Human3.6M S9 (4 views).  Every
command runs in a fresh process under ``/usr/bin/time -v`` (peak RSS = its maximum resident
set size); the library call is timed in a fresh process on arrays already in memory.

    .venv/bin/python scripts/bench_stream.py [--sizes 10000,100000,1000000] [--work /tmp/ppp_bench_stream]

Writes reports/stream.md and reports/stream.json.  The big temporary files are deleted.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("PPP_DATA", ROOT.parent / "shared" / "data"))
PPP = str(Path(sys.executable).with_name("ppp"))
SEQ_FRAMES = 100_000


def uptime() -> str:
    return Path("/proc/loadavg").read_text().split()[:3].__str__()


def run(argv, env_extra=None) -> dict:
    """Run a command under /usr/bin/time -v: wall seconds, peak RSS (MiB), return code."""
    env = {**os.environ, **(env_extra or {})}
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-v", *argv], capture_output=True, text=True, env=env)
    wall = time.perf_counter() - t0
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({p.returncode}): {p.stdout[-2000:]} {p.stderr[-2000:]}")
    return {"wall_s": wall, "peak_rss_mib": int(m.group(1)) / 1024 if m else None, "load_1min": load}


LIB = r"""
import sys, time, json, numpy as np
kind, path, extra = sys.argv[1], sys.argv[2], sys.argv[3:]
if kind == "simulate":
    from ppp_toolkit.io.formats import read_poses
    from ppp_toolkit.io.calibration import read_rig
    from ppp_toolkit.simulate import simulate_predictions
    p = read_poses(path); rig = read_rig(extra[0], "S9" if extra[0].endswith(".json") else None)
    t = time.perf_counter(); simulate_predictions(p, rig, "typical", seed=1); dt = time.perf_counter() - t
elif kind in ("at", "ht"):
    from ppp_toolkit.io.formats import read_predictions
    from ppp_toolkit import triangulate
    p = read_predictions(path)
    t = time.perf_counter(); triangulate(p, method=kind); dt = time.perf_counter() - t
else:
    from ppp_toolkit.metrics.workflow import load_inputs
    from ppp_toolkit.metrics.scoring import evaluate, summarize
    from ppp_toolkit.priors.bundle import load_prior
    from ppp_toolkit.priors.plausibility import PlausibilityPrior
    inp = load_inputs(path, extra[0]); pl = PlausibilityPrior.from_bundle(load_prior(None))
    t = time.perf_counter()
    fm = evaluate(inp["pred"], inp["skeleton"], gt=inp["gt"], prior=pl, subject=inp["subject"], action=inp["action"])
    summarize(fm); dt = time.perf_counter() - t
print(json.dumps({"lib_s": dt}))
"""


def lib_time(kind, path, *extra) -> float:
    p = subprocess.run([sys.executable, "-c", LIB, kind, str(path), *map(str, extra)], capture_output=True, text=True)
    # (a .toml rig is read without a subject)
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-3000:])
    return json.loads(p.stdout.strip().splitlines()[-1])["lib_s"]


def tile(base: Path, out: Path, n: int) -> None:
    """CMU 03 tiled to ``n`` frames (chunked writes), one sequence per SEQ_FRAMES frames."""
    from ppp_toolkit.io.formats import read_poses, skeleton_entry
    from ppp_toolkit.io.store import provenance
    from ppp_toolkit.skeleton import load_skeleton  # noqa: F401
    from ppp_toolkit.stream import ChunkedH5Writer

    p = read_poses(base)
    X = p.joints3d
    B = len(X)
    with ChunkedH5Writer(out) as w:
        w.create("joints3d", (n, X.shape[1], 3), np.float64)
        w.create("subject", (n,), np.dtype("<U8"))
        w.create("action", (n,), np.dtype("<U8"))
        w.create("frame_index", (n,), np.int64)
        step = 262_144
        for a in range(0, n, step):
            b = min(n, a + step)
            g = np.arange(a, b)
            w.write("joints3d", a, X[g % B])
            w.write("subject", a, np.char.add("seq", (g // SEQ_FRAMES).astype(str)))
            w.write("action", a, np.full(b - a, "walk"))
            w.write("frame_index", a, g)
        w.put("units", "mm")
        w.put("skeleton", skeleton_entry(p.skeleton))
        w.put("joint_names", np.array(p.skeleton.joint_names))
        w.put("fps", np.float64(p.fps))
        w.put("meta", {"tiled_from": str(base), "frames": n})
        w.put("provenance", provenance(inputs=[base], params={"tiled": n}))


def nine_view_rig(out: Path) -> Path:
    """A 9-camera rig: H36M S9's 4 cameras and 5 copies of them turned about the world's vertical
    axis (z) by 40, 80, 120, 160, 200 degrees (real intrinsics and distortion, synthetic poses)."""
    from dataclasses import replace

    from ppp_toolkit.cameras import Rig
    from ppp_toolkit.io.calibration import read_rig, write_toml

    rig = read_rig(DATA / "cameras" / "h36m-camera-parameters.json", "S9").in_units("mm")
    cams = list(rig.cameras)
    for k, deg in enumerate((40, 80, 120, 160, 200)):
        c = rig.cameras[k % 4]
        a = np.deg2rad(deg)
        Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        cams.append(replace(c, R=c.R @ Rz.T, name=f"{c.name}_z{deg}", rvec=None, meta={}))
    write_toml(Rig(tuple(cams), "mm"), out)
    return out


def bench_inputs(work: Path) -> tuple[Path, Path, Path]:
    """The inputs every streaming benchmark starts from, under ``work``: the 4-camera rig (H36M
    S9), the 9-camera rig (:func:`nine_view_rig`) and CMU 03 imported once (``s03.h5``)."""
    work.mkdir(parents=True, exist_ok=True)
    rig9 = nine_view_rig(work / "rig9.toml")
    base = work / "s03.h5"
    if not base.exists():
        subprocess.run([PPP, "import-mocap", str(DATA / "cmu-asfamc" / "03"), "--out", str(base)], check=True,
                       capture_output=True)  # fmt: skip
    return DATA / "cameras" / "h36m-camera-parameters.json", rig9, base


def same_h5(a: Path, b: Path, skip=("meta", "provenance"), string_values: bool = False) -> bool:
    """Every dataset equal (dtype, bits, NaN where NaN), compared a slab at a time.
    ``string_values``: string datasets compared by their values (UTF-8 text), whatever their
    storage (variable-length or fixed-width: see :func:`string_storage`)."""
    import h5py

    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        if set(fa) != set(fb):
            return False
        for k in fa:
            if k in skip:
                continue
            da, db = fa[k], fb[k]
            if string_values and h5py.check_string_dtype(da.dtype) and h5py.check_string_dtype(db.dtype):
                if da.shape != db.shape or not np.array_equal(da.asstr()[()], db.asstr()[()]):
                    return False
                continue
            if da.shape != db.shape or da.dtype != db.dtype:
                return False
            if not da.shape:
                if da[()] != db[()]:
                    return False
                continue
            for s in range(0, da.shape[0], 131072):
                x, y = da[s : s + 131072], db[s : s + 131072]
                if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                    return False
    return True


def string_storage(a: Path, b: Path) -> list:
    """``"key: form -> form"`` for each string dataset stored differently in ``a`` and ``b``
    (``vlen`` or ``S<width>``)."""
    import h5py

    def form(ds):
        n = h5py.check_string_dtype(ds.dtype).length
        return "vlen" if n is None else f"S{n}"

    out = []
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        for k in sorted(set(fa) & set(fb)):
            da, db = fa[k], fb[k]
            if h5py.check_string_dtype(da.dtype) and h5py.check_string_dtype(db.dtype) and form(da) != form(db):
                out.append(f"{k}: {form(da)} -> {form(db)}")
    return out


def same_meta(a: Path, b: Path) -> bool:
    from ppp_toolkit.io.store import read_arrays

    ma, mb = (json.loads(str(read_arrays(x, keys=["meta"])["meta"])) for x in (a, b))
    for m in (ma, mb):
        for k in ("seconds", "fps"):
            (m.get("summary") or {}).pop(k, None)
    return ma == mb


def same_json(a: Path, b: Path) -> bool:
    ja, jb = (json.loads(x.read_text()) for x in (a, b))
    for j in (ja, jb):  # when it ran and the command line (the output's name) differ
        j.pop("time", None), j.pop("command", None)
    return ja == jb


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--work", default="/tmp/ppp_bench_stream")
    ap.add_argument("--compare-at", type=int, default=1_000_000, help="check streamed == in memory at this size")
    ap.add_argument("--no-memory-runs-above", type=int, default=1_000_000)
    ap.add_argument("--nine-view-sizes", default="100000", help="sizes also run with a 9-camera rig ('' = none)")
    args = ap.parse_args()
    sizes = [(int(s), 4) for s in args.sizes.split(",")]
    sizes += [(int(s), 9) for s in args.nine_view_sizes.split(",") if s.strip()]
    work = Path(args.work)
    rig4, rig9, base = bench_inputs(work)
    rev = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT
    ).stdout.strip()
    rows, checks = [], []
    mem = {"PPP_CHUNK_FRAMES": "0"}
    for n, views in sizes:
        rig = rig4 if views == 4 else rig9
        d = work / f"{n}_{views}"
        d.mkdir(exist_ok=True)
        poses = d / "poses.h5"
        tile(base, poses, n)
        preds = d / "preds.h5"
        in_memory = n <= args.no_memory_runs_above
        cmds = {
            "simulate": ([PPP, "simulate", str(poses), "--rig", str(rig), "--seed", "1", "--out", "{out}"], "{pfx}preds", ".h5"),
            "triangulate AT": ([PPP, "triangulate", str(preds), "--method", "at", "--out", "{out}"], "{pfx}at", ".h5"),
            "triangulate HT": ([PPP, "triangulate", str(preds), "--out", "{out}"], "{pfx}ht", ".h5"),
            "score": ([PPP, "score", str(d / "ht.h5"), "--gt", str(preds), "--json", "{out}"], "{pfx}score", ".json"),
        }  # fmt: skip
        lib = {}
        for name, (argv, stem, suf) in cmds.items():
            res = {}
            for mode in ("streamed", "in memory") if in_memory else ("streamed",):
                pfx = "" if mode == "streamed" else "mem_"
                out = d / (stem.format(pfx=pfx) + suf)
                a = [x.replace("{out}", str(out)) for x in argv]
                res[mode] = run(a, mem if mode == "in memory" else None)
                res[mode]["out"] = out
            kind = {"simulate": "simulate", "triangulate AT": "at", "triangulate HT": "ht", "score": "score"}[name]
            if n <= args.no_memory_runs_above:
                lib[name] = (
                    lib_time(kind, poses, rig)
                    if kind == "simulate"
                    else lib_time(kind, preds)
                    if kind in ("at", "ht")
                    else lib_time(kind, d / "ht.h5", preds)
                )
            for mode, r in res.items():
                row = {
                    "command": name,
                    "frames": n,
                    "views": views,
                    "mode": mode,
                    "wall_s": round(r["wall_s"], 2),
                    "frames_per_s": round(n / r["wall_s"]),
                    "peak_rss_mib": round(r["peak_rss_mib"]),
                    "library_s": round(lib[name], 2) if name in lib else None,
                    "ratio_vs_library": round(r["wall_s"] / lib[name], 2) if name in lib and lib[name] > 0 else None,
                    "load_1min": round(r["load_1min"], 2),
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
            if in_memory and n == args.compare_at and views == 4:
                a, b = res["streamed"]["out"], res["in memory"]["out"]
                ok = same_json(a, b) if suf == ".json" else same_h5(a, b) and same_meta(a, b)
                checks.append({"command": name, "frames": n, "streamed_equals_in_memory": bool(ok)})
                print(json.dumps(checks[-1]), flush=True)
        shutil.rmtree(d, ignore_errors=True)
    report = {
        "command": "python scripts/bench_stream.py " + " ".join(sys.argv[1:]),
        "git_rev": rev,
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()},
        "load_at_end": uptime(),
        "sequence_frames": SEQ_FRAMES,
        "rows": rows,
        "checks": checks,
    }
    (ROOT / "reports" / "stream.json").write_text(json.dumps(report, indent=1) + "\n")
    md = [
        "# Streaming in bounded memory (issue 16 item 1)",
        "",
        f"`{report['command']}` at git {rev} on {report['machine']['platform']}, {report['machine']['cpus']} CPUs "
        f"(shared with other work; the 1-minute load average before each run is in the table).",
        "",
        "Frames: CMU 03 imported with `ppp import-mocap` (2,522 frames at 30 fps) tiled to N, one sequence per "
        f"{SEQ_FRAMES:,} frames; rig H36M S9 (4 views). Streamed = the default for .h5 inputs (65,536-frame chunks, rounded up "
        "to 81,920 for triangulate: a multiple of its 20,480-frame backend chunks); "
        "in memory = `PPP_CHUNK_FRAMES=0`. Peak RSS = the command's maximum resident set size (`/usr/bin/time -v`); "
        "library = the library call on arrays already in memory (`simulate_predictions`, `triangulate`, "
        "`evaluate` + `summarize`), a fresh process.",
        "",
        "| command | frames | views | mode | wall s | frames/s | peak RSS MiB | library s | wall / library | load |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        md.append(
            f"| {r['command']} | {r['frames']:,} | {r['views']} | {r['mode']} | {r['wall_s']:.2f} | {r['frames_per_s']:,} | "
            f"{r['peak_rss_mib']:,} | {r['library_s'] if r['library_s'] is not None else '-'} | "
            f"{r['ratio_vs_library'] if r['ratio_vs_library'] is not None else '-'} | {r['load_1min']} |"
        )
    md += [
        "",
        "Streamed output == in-memory output, bit for bit (every array; meta but the timings; report JSON but the time):",
        "",
    ]
    for c in checks:
        md.append(
            f"- {c['command']} at {c['frames']:,} frames: {'identical' if c['streamed_equals_in_memory'] else 'DIFFERENT'}"
        )
    (ROOT / "reports" / "stream.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
