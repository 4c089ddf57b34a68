#!/usr/bin/env python
"""How STHT's defaults were chosen: a coordinate search on CMU subject 03 only -> reports/sht_tuning.md.

    .venv/bin/python scripts/tune_sht.py [--data /work/shared/data] [--seeds 0,1,2]

The tuning subject (CMU 03, ASF/AMC) is imported at two frame rates (30 and 120 fps: the
weights must mean the same at any rate) and simulated on the Human3.6M S9 rig with the
``typical`` and ``hard`` detector-error presets (one setting for all noise levels).  Three
one-dimensional sweeps: the prior weight (at the previous bone weight 0.3, cut-off 4 Hz), the
bone weight (at prior weight 0.2), the cut-off (at prior 0.2, bone 0.2).  The score of a
setting is its MPJPE relative to the previous defaults (prior weight 1, bone weight 0.3,
cut-off 4 Hz), averaged over the four (rate, noise) cases and the seeds.  CMU 131 (held out)
is never run here.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))

import ppp_toolkit as ppp  # noqa: E402

RIG = "S9"
RATES = (30.0, 120.0)
NOISES = ("typical", "hard")
PREVIOUS = {"prior_weight": 1.0, "bone_weight": 0.3, "temporal_cutoff": 4.0}
#: the coordinate search: each sweep starts from the best of the ones before
SWEEPS = (
    ("prior_weight", (1.0, 0.6, 0.4, 0.2, 0.1, 0.0)),
    ("bone_weight", (0.1, 0.2, 0.3, 0.5)),
    ("temporal_cutoff", (3.5, 4.0, 4.5, 5.0)),
)
#: scores within this of a sweep's best are a tie, resolved towards the previous default
TIE = 0.005


def _ctx(data: Path, fps: float):
    from ppp_toolkit.bench.common import BenchConfig, Context

    cfg = BenchConfig(
        out=Path("/tmp"), data=data, seeds=(0,), noises=NOISES, rigs=(RIG,), conventions=("mocap",), s03_fps=fps
    )
    return Context(cfg)


def run(ctxs, setting: dict, seeds) -> dict:
    """MPJPE (mm) of one setting per (fps, noise), mean over the seeds."""
    out = {}
    for fps, ctx in ctxs.items():
        for noise in NOISES:
            m = []
            for seed in seeds:
                pred = ctx.preds("s03", RIG, noise, seed)
                r = ppp.triangulate(pred, prior=ctx.prior, method="sht", **setting)
                m.append(float(np.nanmean(np.linalg.norm(r.poses - pred.joints3d_gt, axis=-1))))
            out[f"{fps:g}/{noise}"] = float(np.mean(m))
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("PPP_DATA", ROOT.parent / "shared" / "data")))
    ap.add_argument("--out", type=Path, default=ROOT / "reports")
    ap.add_argument("--seeds", default="0,1,2")
    a = ap.parse_args(argv)
    seeds = [int(x) for x in a.seeds.split(",")]
    t0 = time.perf_counter()
    load0 = os.getloadavg()
    rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    ctxs = {fps: _ctx(a.data, fps) for fps in RATES}
    ref = run(ctxs, PREVIOUS, seeds)
    rows = []
    cur = dict(PREVIOUS)
    for name, values in SWEEPS:
        sweep = []
        for v in values:
            setting = {**cur, name: v}
            m = ref if setting == PREVIOUS else run(ctxs, setting, seeds)
            rel = float(np.mean([m[k] / ref[k] for k in ref]))
            sweep.append({"sweep": name, "setting": setting, "mpjpe": m, "relative": rel})
        low = min(r["relative"] for r in sweep)
        pick = min(
            (r for r in sweep if r["relative"] <= low + TIE), key=lambda r: abs(r["setting"][name] - PREVIOUS[name])
        )
        pick["picked"] = True
        cur = dict(pick["setting"])
        rows += sweep
    best = next(r for r in reversed(rows) if r.get("picked"))
    P = {
        "command": "python scripts/tune_sht.py " + " ".join(argv or sys.argv[1:]),
        "git": rev.strip(),
        "machine": f"{platform.platform()}, {os.cpu_count()} CPU(s)",
        "load_average_at_start": load0,
        "seconds": time.perf_counter() - t0,
        "seeds": seeds,
        "previous_defaults": PREVIOUS,
        "reference_mpjpe": ref,
        "rows": rows,
        "best": best,
    }
    (a.out / "sht_tuning.json").write_text(json.dumps(P, indent=1))
    keys = list(ref)
    lines = [
        "# STHT: how the defaults were chosen (CMU 03 only)",
        "",
        f"- command: `{P['command']}`; git {P['git']}; {P['machine']}; load at start {load0[0]:.2f}; "
        f"{P['seconds']:.0f} s",
        "- data: CMU 03 (the tuning subject) imported at 30 and at 120 fps, rig Human3.6M S9 (4 views), noise "
        f"`typical` and `hard`, seeds {seeds}; CMU 131 (held out) is never run here",
        "- score: MPJPE relative to the previous defaults (prior weight 1, bone weight 0.3, cut-off 4 Hz), "
        "mean over the four (rate, noise) cases; three one-dimensional sweeps (a coordinate search)",
        "",
        "| sweep | setting | " + " | ".join(f"{k} (mm)" for k in keys) + " | relative |",
        "|---|---|" + "---:|" * (len(keys) + 1),
    ]
    for r in rows:
        st = ", ".join(f"{k} {v:g}" for k, v in r["setting"].items())
        mark = " **(chosen)**" if r is best else (" (picked)" if r.get("picked") else "")
        lines.append(
            f"| {r['sweep']} | {st}{mark} | " + " | ".join(f"{r['mpjpe'][k]:.2f}" for k in keys)
            + f" | {r['relative']:.3f} |"
        )  # fmt: skip
    lines += [
        "",
        f"Reading: each sweep starts from the value the one before picked (its lowest score; scores within {TIE} "
        "of it are a tie, resolved towards the previous default); the last pick is the chosen setting, "
        f"which is `spatiotemporal.DEFAULTS`: {best['setting']}.",
        "",
    ]
    (a.out / "sht_tuning.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
