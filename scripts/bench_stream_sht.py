"""``ppp triangulate --method sht`` streamed (issue 16 item 1) vs in memory: wall time, frames/s,
peak RSS, and whether the streamed output equals the in-memory one bit for bit.

Frames: CMU 131 (BVH, 120 fps, 994 frames; the held-out subject of reports/sht.md) tiled to N
frames, every copy its own sequence (``frame_index`` jumps by 10^7: the runs of
:func:`ppp_toolkit.sequences.split_runs`, as scripts/bench_sht_speed.py tiles it), simulated by
``ppp simulate`` in the Human3.6M S9 rig (4 views, noise ``typical``, seed 0).  ``--long`` adds a
file whose N frames are **one** sequence (contiguous ``frame_index``): the temporal stage's
long-run path (a sequence longer than the chunk).  Every command runs in a fresh process under
``/usr/bin/time -v`` (peak RSS = its maximum resident set size); ``ppp triangulate --method ht``
streamed on the same file is the per-frame reference (the first stage of a streamed sht).  The
kernels are compiled (numba's cache) on a 3,000-frame file first.

    .venv/bin/python scripts/bench_stream_sht.py [--sizes 100000,1000000] [--long 300000]
        [--compare-at 1000000] [--work /tmp/ppp_bench_stream_sht]

Writes reports/stream_sht.md and reports/stream_sht.json.  The big temporary files are deleted.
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
PPP = [str(Path(sys.executable).with_name("ppp"))]
#: with --snapshot: every command runs on a copy of the committed tree (git HEAD), not on the working tree
SNAP: dict = {}
RIG = DATA / "cameras" / "h36m-camera-parameters.json"


def run(argv, env_extra=None) -> dict:
    """Run a command under /usr/bin/time -v: wall seconds, peak RSS (MiB), load before it."""
    env = {**os.environ, **(env_extra or {}), **SNAP.get("env", {})}
    load = os.getloadavg()
    t0 = time.perf_counter()
    p = subprocess.run(["/usr/bin/time", "-v", *argv], capture_output=True, text=True, env=env, cwd=SNAP.get("cwd"))
    wall = time.perf_counter() - t0
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} failed ({p.returncode}): {p.stdout[-2000:]} {p.stderr[-2000:]}")
    return {
        "wall_s": round(wall, 2),
        "peak_rss_mib": round(int(m.group(1)) / 1024) if m else None,
        "load_before": [round(x, 2) for x in load],
        "load_after": [round(x, 2) for x in os.getloadavg()],
    }


def tile(out: Path, n: int, one_sequence: bool) -> None:
    """CMU 131 tiled to ``n`` frames (chunked writes): every copy its own sequence, or one sequence."""
    from ppp_toolkit.io.formats import skeleton_entry
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.io.store import provenance
    from ppp_toolkit.stream import ChunkedH5Writer

    src = DATA / "cmu-bvh" / "131_01.bvh"
    p = import_mocap([src], fps=120.0, units="cmu")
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
            w.write("subject", a, np.full(b - a, "131"))
            w.write("action", a, np.full(b - a, "131_01"))
            w.write("frame_index", a, g if one_sequence else (g % B) + 10**7 * (g // B))
        w.put("units", "mm")
        w.put("skeleton", skeleton_entry(p.skeleton))
        w.put("joint_names", np.array(p.skeleton.joint_names))
        w.put("fps", np.float64(p.fps))
        w.put("meta", {"tiled_from": str(src), "frames": n, "one_sequence": one_sequence})
        w.put("provenance", provenance(inputs=[src], params={"tiled": n}))


def differences(a: Path, b: Path) -> list:
    """The keys that differ (dtype, bits, NaN where NaN; a slab at a time; the meta but for the
    timings, by its keys): [] when the files are the same."""
    import h5py

    out = []
    with h5py.File(a, "r") as fa, h5py.File(b, "r") as fb:
        out += sorted(set(fa) ^ set(fb))
        for k in sorted(set(fa) & set(fb)):
            if k in ("meta", "provenance"):
                continue
            da, db = fa[k], fb[k]
            if da.shape != db.shape or da.dtype != db.dtype:
                out.append(k)
            elif not da.shape:
                if da[()] != db[()]:
                    out.append(k)
            else:
                for s in range(0, da.shape[0], 131072):
                    x, y = da[s : s + 131072], db[s : s + 131072]
                    if not np.array_equal(x, y, equal_nan=x.dtype.kind == "f"):
                        out.append(f"{k} (from frame {s})")
                        break
    from ppp_toolkit.io.store import read_arrays

    ma, mb = (json.loads(str(read_arrays(x, keys=["meta"])["meta"])) for x in (a, b))
    for m in (ma, mb):
        for k in ("seconds", "fps"):
            m["summary"].pop(k, None)
        (m["summary"].get("temporal") or {}).pop("seconds", None)
    for k in sorted(set(ma) | set(mb)):
        x, y = ma.get(k), mb.get(k)
        if x != y:
            sub = (
                sorted(kk for kk in set(x) | set(y) if x.get(kk) != y.get(kk))
                if isinstance(x, dict) and isinstance(y, dict)
                else []
            )
            out.append(f"meta.{k}" + (f" ({', '.join(sub)})" if sub else ""))
    return out


def temporal_summary(path: Path) -> dict:
    from ppp_toolkit.io.store import read_arrays

    m = json.loads(str(read_arrays(path, keys=["meta"])["meta"]))
    t = m["summary"].get("temporal") or {}
    return {k: t.get(k) for k in ("sequences", "windows", "cg_steps_max", "bridged_frames", "seconds")}


def snapshot(work: Path) -> str:
    """The committed tree (``git archive HEAD``: ppp_toolkit/ and cli/ as ppp_toolkit/cli) under
    ``work/snap``; the commands then run ``python -m ppp_toolkit.cli.main`` from ``work`` with it
    first on the path, so that edits made in the working tree meanwhile do not change the run."""
    global PPP
    snap = work / "snap"
    shutil.rmtree(snap, ignore_errors=True)
    snap.mkdir(parents=True)
    tar = subprocess.run(["git", "archive", "HEAD", "ppp_toolkit", "cli"], capture_output=True, cwd=ROOT, check=True)
    subprocess.run(["tar", "-x", "-C", str(snap)], input=tar.stdout, check=True)
    shutil.copytree(snap / "cli", snap / "ppp_toolkit" / "cli")
    SNAP.update(env={"PYTHONPATH": str(snap)}, cwd=str(work))
    PPP = [sys.executable, "-m", "ppp_toolkit.cli.main"]
    chk = subprocess.run([sys.executable, "-c", "import ppp_toolkit.triangulation.pipeline as p; print(p.__file__)"],
                         capture_output=True, text=True, env={**os.environ, **SNAP["env"]}, cwd=work, check=True)  # fmt: skip
    assert chk.stdout.strip().startswith(str(snap)), chk.stdout
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    return rev.strip() + " (committed tree, snapshot)"


def warm(work: Path) -> None:
    """Compile (and cache) the kernels on a small file first: no row pays numba's first compilation."""
    poses, preds = work / "warm_poses.h5", work / "warm_p.h5"
    tile(poses, 3000, False)
    run([*PPP, "simulate", str(poses), "--rig", str(RIG), "--subject", "S9", "--seed", "0", "--out", str(preds)])
    for method in ("sht", "ht"):
        for chunk in ("0", "1000"):
            run([*PPP, "triangulate", str(preds), "--method", method, "--out", str(work / "warm.h5")],
                {"PPP_CHUNK_FRAMES": chunk})  # fmt: skip
    for f in (poses, preds, work / "warm.h5"):
        f.unlink()


def case(work: Path, n: int, one_sequence: bool, compare: bool, ht: bool) -> dict:
    tag = f"{'long' if one_sequence else 'tiled'}{n}"
    poses, preds = work / f"{tag}_poses.h5", work / f"{tag}_p.h5"
    tile(poses, n, one_sequence)
    sim = run([*PPP, "simulate", str(poses), "--rig", str(RIG), "--subject", "S9", "--seed", "0", "--out", str(preds)])
    poses.unlink()
    row: dict = {"frames": n, "sequences": 1 if one_sequence else -(-n // 994), "simulate": sim}
    out_s, out_m, out_h = work / f"{tag}_s.h5", work / f"{tag}_m.h5", work / f"{tag}_h.h5"
    row["sht_streamed"] = run([*PPP, "triangulate", str(preds), "--method", "sht", "--out", str(out_s)])
    row["sht_streamed"]["temporal"] = temporal_summary(out_s)
    if ht:
        row["ht_streamed"] = run([*PPP, "triangulate", str(preds), "--method", "ht", "--out", str(out_h)])
        out_h.unlink()
    if compare:
        row["sht_in_memory"] = run(
            [*PPP, "triangulate", str(preds), "--method", "sht", "--out", str(out_m)], {"PPP_CHUNK_FRAMES": "0"}
        )
        row["differences"] = differences(out_s, out_m)
        row["identical"] = not row["differences"]
        if row["identical"]:
            out_m.unlink()
    if row.get("identical", True):
        out_s.unlink()
        preds.unlink()
    for k in ("sht_streamed", "ht_streamed", "sht_in_memory"):
        if k in row:
            row[k]["frames_per_s"] = round(n / row[k]["wall_s"])
    print(json.dumps(row), flush=True)
    return row


def _drop_far_loop(kp, conf, rig):
    """``pipeline._drop_far_outside`` before the one-pass version (a loop over cameras): the reference timed."""
    from ppp_toolkit.triangulation.pipeline import FAR_OUTSIDE_IMAGE_SIZES, FAR_PIXELS_UNKNOWN_SIZE

    far = None
    with np.errstate(invalid="ignore"):
        for v, cam in enumerate(rig.cameras):
            u, w = kp[:, v, :, 0], kp[:, v, :, 1]
            W, H = cam.image_size
            if np.isfinite(W) and np.isfinite(H):
                m = FAR_OUTSIDE_IMAGE_SIZES
                bad = (u < -m * W) | (u > (m + 1) * W) | (w < -m * H) | (w > (m + 1) * H)
            else:
                bad = (np.abs(u) > FAR_PIXELS_UNKNOWN_SIZE) | (np.abs(w) > FAR_PIXELS_UNKNOWN_SIZE)
            if bad.any():
                if far is None:
                    far = np.zeros(kp.shape[:3], bool)
                far[:, v] = bad
    if far is None:
        return kp, conf, 0
    kp = kp.copy()
    kp[far] = np.nan
    return kp, np.where(far, 0.0, conf), int(far.sum())


def _norm_sum(P, G):
    """``stream_chunk``'s error to the ground truth before (``np.linalg.norm``)."""
    d = np.linalg.norm(P - G, axis=-1)
    ok = np.isfinite(d)
    return float(d[ok].sum()), float(ok.sum())


def steps(frames: int = 200_000, repeats: int = 7) -> dict:
    """Two steps of ``pipeline.stream_chunk`` on ``frames`` frames (H36M S9, 4 views, 17 joints),
    before and after, alternating, the median of ``repeats``; the outputs compared bit for bit."""
    from ppp_toolkit.io.calibration import read_rig
    from ppp_toolkit.triangulation.pipeline import _drop_far_outside, _gt_error_sum

    rig = read_rig(RIG, "S9")
    rng = np.random.default_rng(0)
    kp = rng.uniform(0, 1000, (frames, len(rig.cameras), 17, 2))
    kp[rng.random(kp.shape[:3]) < 0.05] = np.nan
    conf = rng.random(kp.shape[:3])
    far = kp.copy()
    far[rng.random(kp.shape[:3]) < 1e-4, 0] = 1e7
    P = rng.normal(0, 1000, (frames, 17, 3))
    G = P + rng.normal(0, 30, P.shape)
    P[rng.random((frames, 17)) < 0.03] = np.nan
    out: dict = {"frames": frames, "repeats": repeats, "load_before": [round(x, 2) for x in os.getloadavg()]}
    for name, old, new, args in (
        ("drop_far_outside, none far", _drop_far_loop, _drop_far_outside, (kp, conf, rig)),
        ("drop_far_outside, 0.01 % far", _drop_far_loop, _drop_far_outside, (far, conf, rig)),
        ("error to joints3d_gt (3 chunks' norms)", _norm_sum, _gt_error_sum, (P, G)),
    ):
        ta, tb = [], []
        for _ in range(repeats):
            for f, t in ((old, ta), (new, tb)):
                t0 = time.perf_counter()
                r = f(*args)
                t.append(time.perf_counter() - t0)
            a, b = old(*args), new(*args)
        same = all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))
        out[name] = {"before_s": round(float(np.median(ta)), 4), "after_s": round(float(np.median(tb)), 4),
                     "identical": bool(same)}  # fmt: skip
        del r
    out["load_after"] = [round(x, 2) for x in os.getloadavg()]
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="100000,1000000")
    ap.add_argument("--long", default="300000", help="sizes of the one-sequence files ('' = none)")
    ap.add_argument("--compare-at", default="100000,1000000", help="sizes also run in memory and compared")
    ap.add_argument("--work", default="/tmp/ppp_bench_stream_sht")
    ap.add_argument("--out", default=str(ROOT / "reports"))
    ap.add_argument("--steps-only", action="store_true", help="only the stream_chunk steps, added to the json")
    ap.add_argument("--add", action="store_true",
                    help="add these rows to the existing stream_sht.json (same input and size: replaced)")  # fmt: skip
    ap.add_argument("--snapshot", action=argparse.BooleanOptionalAction, default=True,
                    help="run the committed tree (git HEAD), not the working tree (default)")  # fmt: skip
    args = ap.parse_args()
    out = Path(args.out)
    if args.steps_only:
        info = json.loads((out / "stream_sht.json").read_text())
        info["steps"] = steps()
        info["steps"]["command"] = "python scripts/bench_stream_sht.py " + " ".join(sys.argv[1:])
        info["steps"]["git"] = _rev()
        (out / "stream_sht.json").write_text(json.dumps(info, indent=1) + "\n")
        (out / "stream_sht.md").write_text(markdown(info))
        return
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    cmp = {int(s) for s in args.compare_at.split(",") if s.strip()}
    t0 = time.time()
    rows = []
    rev = snapshot(work) if args.snapshot else _rev()
    try:
        warm(work)
        for n in [int(s) for s in args.sizes.split(",") if s.strip()]:
            rows.append(case(work, n, False, n in cmp, True))
        for n in [int(s) for s in args.long.split(",") if s.strip()]:
            rows.append(case(work, n, True, True, False))
    finally:
        if all(r.get("identical", True) for r in rows):
            shutil.rmtree(work, ignore_errors=True)
        else:
            print(f"differences: files kept in {work}", flush=True)
    cmd = "python scripts/bench_stream_sht.py " + " ".join(sys.argv[1:])
    info = {
        "command": cmd.strip(),
        "git": rev,
        "machine": f"{platform.node()}, {os.cpu_count()} cores, {platform.python_version()}",
        "started": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime(t0)),
        "minutes": round((time.time() - t0) / 60, 1),
        "chunk_frames": 65536,
        "rows": rows,
    }
    if args.add:  # earlier rows kept, with the run that measured them
        old = json.loads((out / "stream_sht.json").read_text())
        runs = old.get("runs") or [{k: old[k] for k in ("command", "git", "machine", "started", "minutes")}]
        for r in old["rows"]:
            r.setdefault("run", 0)
        new_keys = {(r["frames"], r["sequences"] == 1) for r in rows}
        kept = [r for r in old["rows"] if (r["frames"], r["sequences"] == 1) not in new_keys]
        for r in rows:
            r["run"] = len(runs)
        runs.append({k: info[k] for k in ("command", "git", "machine", "started", "minutes")})
        info = {**old, "runs": runs, "rows": sorted(kept + rows, key=lambda r: (r["sequences"] == 1, r["frames"]))}
    (out / "stream_sht.json").write_text(json.dumps(info, indent=1) + "\n")
    (out / "stream_sht.md").write_text(markdown(info))


def _rev() -> str:
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    dirty = subprocess.run(["git", "status", "--porcelain", "--", "ppp_toolkit"], capture_output=True, text=True,
                           cwd=ROOT).stdout.strip() != ""  # fmt: skip
    return rev.strip() + (" (ppp_toolkit/ with uncommitted changes by others)" if dirty else "")


def markdown(info) -> str:
    runs = info.get("runs") or [info]
    L = ["# `ppp triangulate --method sht` streamed (issue 16, item 1)", ""]
    for i, r in enumerate(runs):
        L.append(
            f"{'Run ' + str(i) + ': c' if len(runs) > 1 else 'C'}ommand: `{r['command']}` (git {r['git']}; "
            f"{r['machine']}; started {r['started']}, {r['minutes']} min)."
        )
    L += [
        "",
        "Written by scripts/bench_stream_sht.py; load average (1, 5, 15 min) before and after each command "
        "in stream_sht.json.",
        "",
        "Input: CMU 131 (120 fps, 994 frames) tiled to N frames, each copy its own sequence (`frame_index` "
        "jumps), or **one** sequence of N frames (`long`); `ppp simulate` in H36M S9 (4 views, typical, seed 0). "
        "Each command in a fresh process under `/usr/bin/time -v`; default chunk (65,536 frames); "
        "in memory = `PPP_CHUNK_FRAMES=0`.",
        "",
        "How it streams: per-frame HT streamed as `--method ht` is (to a temporary h5), then the temporal "
        "stage in tasks of whole sequences (the runs of `sequences.split_runs` over the whole file) of at "
        "most one chunk; a sequence longer than the chunk is one task, held whole up to 65,536 frames and "
        "solved window by window from the file beyond (its poses held: ~1.3 kB a frame).",
        "",
        "| input | frames | sequences | sht streamed: wall s | frames/s | peak RSS MiB | sht in memory: wall s "
        "| peak RSS MiB | identical | ht streamed: wall s | peak RSS MiB | load (1 min) before | run |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|---|---|",
    ]

    def f(x, key, fmt="{:,}"):
        return "-" if x is None else fmt.format(x[key])

    for r in info["rows"]:
        s, m, h = r["sht_streamed"], r.get("sht_in_memory"), r.get("ht_streamed")
        kind = "one sequence" if r["sequences"] == 1 else "131 tiled"
        same = "-" if m is None else ("yes" if r.get("identical") else "NO: " + ", ".join(r.get("differences", [])))
        L.append(
            f"| {kind} | {r['frames']:,} | {r['sequences']:,} | {f(s, 'wall_s', '{:.1f}')} | {f(s, 'frames_per_s')} | "
            f"{f(s, 'peak_rss_mib')} | {f(m, 'wall_s', '{:.1f}')} | {f(m, 'peak_rss_mib')} | {same} | "
            f"{f(h, 'wall_s', '{:.1f}')} | {f(h, 'peak_rss_mib')} | {s['load_before'][0]} | {r.get('run', 0)} |"
        )
    L += [
        "",
        "The temporal stage of the streamed runs (from the output's summary): "
        + "; ".join(
            f"{r['frames']:,} frames: {r['sht_streamed']['temporal']['sequences']} sequence(s), "
            f"{r['sht_streamed']['temporal']['windows']} window solves, {r['sht_streamed']['temporal']['seconds']:.1f} s"
            for r in info["rows"]
        )
        + ".",
        "",
    ]
    st = info.get("steps")
    if st:
        L += [
            "## Two steps of `pipeline.stream_chunk` (every streamed triangulation)",
            "",
            f"Command: `{st['command']}` (git {st['git']}); {st['frames']:,} frames x 4 views x 17 joints (H36M S9 "
            f"image sizes), random points (5 % NaN), before / after in the same process, alternating, median of "
            f"{st['repeats']}; load {st['load_before'][0]} -> {st['load_after'][0]}.  Before = the loop over cameras "
            "and `np.linalg.norm` (copied into the script), after = `pipeline._drop_far_outside` (one vectorised "
            "pass) and `pipeline._gt_error_sum` (`(x²+y²)+z²`, the same bits).",
            "",
            "| step | before s | after s | identical |",
            "|---|---:|---:|---|",
        ]
        for k, v in st.items():
            if isinstance(v, dict):
                L.append(f"| {k} | {v['before_s']:.3f} | {v['after_s']:.3f} | {'yes' if v['identical'] else 'NO'} |")
        L.append("")
    return "\n".join(L)


if __name__ == "__main__":
    main()
