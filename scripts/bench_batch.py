"""Many files at once (issue 16 item 2): one `ppp triangulate` / `ppp score --out-dir` over N
inputs vs N separate commands, and the time per input inside the batch.

The leaderboard case: N submissions of CMU subject 03 (2,522 frames at 30 fps, 4 views of the
Human3.6M S9 rig), simulated with seeds 0..N-1 (typical noise), and one corrupt file among them.

1. ``ppp triangulate preds/ --out-dir tri/ --method M`` (one process) vs ``ppp triangulate
   preds/sK.npz --out tri1/sK.npz --method M`` for each K (N processes);
2. ``ppp score tri/ --gt GT --out-dir rep/`` vs ``ppp score tri1/sK.npz --gt GT --json ...`` each.

Every command runs in a fresh subprocess (wall clock, the process start and imports included);
the outputs of the two ways are checked equal (arrays; report overall values).  Run:

    python scripts/bench_batch.py [--n 8] [--method at]

Writes reports/batch.md and reports/batch.json (machine, load average before each timing, git rev).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PPP = [sys.executable, "-m", "ppp_toolkit.cli.main"]


def ppp_cmd():
    exe = Path(sys.executable).parent / "ppp"
    return [str(exe)] if exe.exists() else PPP


def run(args, cwd, expect=(0,)):
    t = time.perf_counter()
    r = subprocess.run([*ppp_cmd(), *map(str, args)], cwd=cwd, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode not in expect:
        raise SystemExit(f"{' '.join(map(str, args))}: exit {r.returncode}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    return dt, r


def load():
    return os.getloadavg()[0]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=8, help="submissions (inputs)")
    ap.add_argument("--method", default="at")
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args()
    data = Path(a.data)
    import numpy as np

    from ppp_toolkit.io.store import read_arrays

    out: dict = {
        "command": f"python scripts/bench_batch.py --n {a.n} --method {a.method}",
        "machine": f"{platform.machine()}, {os.cpu_count()} CPU(s), {platform.platform()}",
        "python": platform.python_version(),
        "git": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip(),
        "n": a.n,
        "method": a.method,
    }
    with tempfile.TemporaryDirectory() as td:
        d = Path(td)
        run(["import-mocap", data / "cmu-asfamc" / "03", "--out", "s03.h5"], d)
        (d / "preds").mkdir()
        rig = data / "cameras" / "h36m-camera-parameters.json"
        for k in range(a.n):
            run(["simulate", "s03.h5", "--rig", rig, "--seed", k, "--out", f"preds/s{k}.npz"], d)
        raw = (d / "preds" / "s0.npz").read_bytes()
        (d / "preds" / "zz_corrupt.npz").write_bytes(raw[: len(raw) // 3])
        frames = int(read_arrays(d / "preds" / "s0.npz", keys=["keypoints2d"])["keypoints2d"].shape[0])
        out["frames_per_input"] = frames
        run(["triangulate", "preds/s0.npz", "--out", "warm.npz", "--method", a.method], d)  # numba cache warm

        res: dict = {}
        res["load_before_triangulate_batch"] = load()
        t, r = run(["triangulate", "preds", "--out-dir", "tri", "--method", a.method], d, expect=(1,))
        res["triangulate_batch_s"] = t
        res["triangulate_batch_exit"] = r.returncode
        res["load_before_triangulate_each"] = load()
        t = 0.0
        (d / "tri1").mkdir()
        for k in range(a.n):
            t += run(["triangulate", f"preds/s{k}.npz", "--out", f"tri1/s{k}.npz", "--method", a.method], d)[0]
        res["triangulate_each_s"] = t
        same = True
        for k in range(a.n):
            x, y = read_arrays(d / "tri" / f"s{k}.npz"), read_arrays(d / "tri1" / f"s{k}.npz")
            same &= all(
                np.array_equal(x[q], y[q], equal_nan=x[q].dtype.kind == "f")
                for q in x
                if q not in ("provenance", "meta")
            )
        res["triangulate_outputs_equal"] = bool(same)
        res["triangulate_written"] = sorted(p.name for p in (d / "tri").iterdir())

        res["load_before_score_batch"] = load()
        (d / "tri" / "zz_corrupt.npz").write_bytes(raw[: len(raw) // 3])
        t, r = run(["score", "tri", "--gt", "preds/s0.npz", "--out-dir", "rep"], d, expect=(1,))
        res["score_batch_s"] = t
        res["load_before_score_each"] = load()
        t = 0.0
        for k in range(a.n):
            t += run(["score", f"tri1/s{k}.npz", "--gt", "preds/s0.npz", "--json", f"rep1_s{k}.json"], d)[0]
        res["score_each_s"] = t
        comb = json.loads((d / "rep" / "combined.json").read_text())
        same = True
        for k in range(a.n):
            one = json.loads((d / f"rep1_s{k}.json").read_text())["overall"]
            row = next(x for x in comb["rows"] if x["name"] == f"s{k}")
            same &= all(row[f] == one[f] for f in one)
        res["score_reports_equal"] = bool(same)
        res["score_failed"] = comb["failed"]
        res["mpjpe_per_submission"] = {x["name"]: x["mpjpe"] for x in comb["rows"]}
        out["results"] = res
    print(json.dumps(out, indent=1))
    if a.no_write:
        return
    (ROOT / "reports" / "batch.json").write_text(json.dumps(out, indent=1) + "\n")
    r = out["results"]
    n = a.n
    lines = [
        "# Many files at once: one `--out-dir` command vs one command per file",
        "",
        f"Command: `{out['command']}` (git {out['git']}); machine: {out['machine']}, Python {out['python']}.",
        f"Inputs: {n} submissions of CMU 03 ({out['frames_per_input']:,} frames each, 4 views of H36M S9, typical "
        "noise, seeds 0..N-1) + 1 corrupt file (a third of an npz); every command a fresh process (start-up and "
        "imports included), wall clock; the load average (1 min) before each timing is given because the "
        "machine's 2 CPUs are shared.",
        "",
        "| step | one `--out-dir` command (N + 1 inputs, one fails) | N separate commands | load before (batch / each) |",
        "|---|---:|---:|---|",
        f"| `ppp triangulate --method {a.method}` | {r['triangulate_batch_s']:.1f} s | {r['triangulate_each_s']:.1f} s "
        f"| {r['load_before_triangulate_batch']:.2f} / {r['load_before_triangulate_each']:.2f} |",
        f"| `ppp score --gt preds/s0.npz` (its joints3d_gt) | {r['score_batch_s']:.1f} s | {r['score_each_s']:.1f} s "
        f"| {r['load_before_score_batch']:.2f} / {r['load_before_score_each']:.2f} |",
        "",
        f"- The batch's outputs equal the separate commands' (triangulation arrays bit for bit: "
        f"{r['triangulate_outputs_equal']}; every overall value of the {n} reports: {r['score_reports_equal']}).",
        f"- The corrupt input failed in both batches (exit 1, listed: `{', '.join(r['score_failed'])}`), nothing was "
        f"written for it; triangulate wrote {', '.join(r['triangulate_written'])}.",
        "- What the batch saves is the process start and imports per file (and the numba kernels' load); the "
        "per-input work is the same workflow call (`triangulate_file`, `score_files`, which each read the "
        "ground truth and the prior again).",
        "",
        "MPJPE per submission (mm, from `rep/combined.json`): "
        + ", ".join(f"{k} {v:.1f}" if v is not None else f"{k} failed" for k, v in r["mpjpe_per_submission"].items()),
        "",
    ]
    (ROOT / "reports" / "batch.md").write_text("\n".join(lines))


if __name__ == "__main__":
    main()
