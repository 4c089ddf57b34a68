#!/usr/bin/env python
"""Speed of ``triangulate()`` at successive commits (each optimisation step's effect).

Usage (from the repository root)::

    python scripts/bench_triangulation_steps.py [--commits c056de2,0039b1c,...] [--rounds 2]
        [--input /tmp/ppp_bench_tri/s03_typical_seed0_4v.npz] [--out reports/triangulation_steps.json]

Every commit's ``ppp_toolkit`` is extracted with ``git archive`` into a temporary folder
and timed in its own process on the same input (50,000 frames: the simulated subject 03,
4 views, tiled; the input is what ``scripts/bench_triangulation.py`` writes to its work
folder): one warm-up call, then 3 timed calls per method.  The commits run in turn,
``--rounds`` times (interleaved, so that a change of machine load hits every commit
alike); the table keeps, per commit and method, the median over rounds of each round's
best call.  ``scripts/bench_triangulation.py`` renders the JSON in its speed section.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
STEPS = [  # (commit, what changed)
    ("c056de2", "baseline (previous helper's final)"),
    ("0039b1c", "HT up from the rig (skips the pose-based up pass over 2,048 frames)"),
    ("6481b63", "undistortion: float32 start + Newton, one float64 chord step; robust HT 3 IRLS HT steps (was 4)"),
    ("2efb886", "one-pass finiteness / NaN counts, reprojection errors in place, CG tol 1e-7 mm (was 1e-8)"),
    ("57012b0", "CG loop without temporaries (preallocated products, out=)"),
    ("049410e", "IRLS weights in place, weight products once per block"),
    ("b5f0c34", "numpy backend at the end of the founding session (049410e's solver; I/O changes since)"),
    (
        "f889e32",
        "compiled numba backend: per-frame kernels (SIMD undistortion buffer, joints-innermost AT), numba parallel loops",
    ),
    (
        "80f96f9",
        "kernels serial + nogil on frame slices in a thread pool (compile ~40 s -> ~10 s; AT ~25% slower than numba's parallel loops here, HT ~15%)",
    ),
    (
        "1c6651b",
        "HT 64 frames at a time (prior product one BLAS GEMM per CG step); robust HT 4 IRLS HT steps (was 3: +1 solve, -0.06 mm)",
    ),
    ("8f5f200", "small per-joint helpers inlined at numba level (compile ~11 s -> ~15 s)"),
]
METHODS = {
    "LT": dict(method="lt"),
    "AT plain": dict(method="at", robust=False),
    "AT robust": dict(method="at", robust=True),
    "HT plain": dict(method="ht", robust=False),
    "HT robust (default)": dict(method="ht"),
}
WORKER = r"""
import json, sys, time
from dataclasses import replace
import numpy as np
sys.path.insert(0, sys.argv[1])
import ppp_toolkit
assert ppp_toolkit.__file__.startswith(sys.argv[1]), ppp_toolkit.__file__
from ppp_toolkit.io.formats import read_predictions
from ppp_toolkit.priors.bundle import load_prior
from ppp_toolkit.triangulation import triangulate
p = read_predictions(sys.argv[2])
N = int(sys.argv[3])
rep = N // p.keypoints2d.shape[0] + 1
big = replace(p, keypoints2d=np.tile(p.keypoints2d, (rep, 1, 1, 1))[:N], confidence=np.tile(p.confidence, (rep, 1, 1))[:N],
              joints3d_gt=None, keypoints2d_gt=None, subject=None, action=None, frame_index=None, extra={})
prior = load_prior(None)
out = {}
for name, kw in json.loads(sys.argv[4]).items():
    triangulate(big, prior=prior, **kw)
    ts = []
    for _ in range(3):
        t = time.perf_counter(); triangulate(big, prior=prior, **kw); ts.append(time.perf_counter() - t)
    out[name] = min(ts)
print(json.dumps(out))
"""


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--commits", default=",".join(c for c, _ in STEPS))
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--frames", type=int, default=50000)
    ap.add_argument("--input", default="/tmp/ppp_bench_tri/s03_typical_seed0_4v.npz")
    ap.add_argument("--out", default=str(ROOT / "reports" / "triangulation_steps.json"))
    a = ap.parse_args()
    commits = a.commits.split(",")
    what = dict(STEPS)
    times = {c: {m: [] for m in METHODS} for c in commits}
    load = [os.getloadavg()]
    with tempfile.TemporaryDirectory() as tmp:
        for c in commits:
            d = Path(tmp) / c
            d.mkdir()
            arch = subprocess.run(
                ["git", "archive", c, "ppp_toolkit"], cwd=ROOT, capture_output=True, check=True
            ).stdout
            subprocess.run(["tar", "-x", "-C", str(d)], input=arch, check=True)
        for _ in range(a.rounds):
            for c in commits:
                r = subprocess.run(
                    [sys.executable, "-c", WORKER, str(Path(tmp) / c), a.input, str(a.frames), json.dumps(METHODS)],
                    capture_output=True,
                    text=True,
                    check=True,
                )
                for m, t in json.loads(r.stdout.strip().splitlines()[-1]).items():
                    times[c][m].append(t)
                print(c, {m: f"{a.frames / v[-1]:,.0f}" for m, v in times[c].items()}, flush=True)
            load.append(os.getloadavg())
    rows = [
        {
            "commit": c,
            "change": what.get(c, ""),
            "fps": {m: a.frames / float(np.median(v)) for m, v in times[c].items()},
            "seconds": times[c],
        }
        for c in commits
    ]
    res = {
        "command": "python scripts/bench_triangulation_steps.py " + " ".join(sys.argv[1:]),
        "frames": a.frames,
        "rounds": a.rounds,
        "load_averages": load,
        "steps": rows,
    }
    Path(a.out).write_text(json.dumps(res, indent=1))
    print("wrote", a.out)


if __name__ == "__main__":
    main()
