"""The speed part of ``ppp bench``: frames per second of every step and its scaling.

Every (step, frames) point runs in a fresh Python process (:mod:`.speed_worker`) on real
frames tiled to the size: S03 poses for simulate, S03 typical predictions for the
triangulations, HT poses + ground truth for score, CMU 01/35/49 poses for fit-prior, the
AMC of trial 03_01 repeated for import-mocap.  Time: median of ``repeats`` runs (one run
at >= 1M frames, ``big_repeats``); memory: peak RSS of the process during the step minus
its RSS before (inputs excluded).  A point whose predicted time (linear extrapolation of
the previous size, times its repeats) exceeds ``scaling_budget_s`` is skipped and reported
as such, so the bench stays within its time budget on slow or busy machines.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .common import Context, header_md, md_table, write_report
from .speed_worker import STEPS

LABELS = {
    "import-mocap": "import-mocap (ASF/AMC -> poses)",
    "simulate": "simulate (typical noise, 4 views)",
    "fit-prior": "fit-prior (PCA hops 0-2 + occupancy + GMM + bones)",
    "triangulate-lt": "triangulate LT",
    "triangulate-at": "triangulate AT",
    "triangulate-ht-plain": "triangulate HT plain (no IRLS)",
    "triangulate-ht": "triangulate HT default (robust)",
    "score": "score (MPJPE/PA/N, PCK, PPP@0.2, PCP)",
    "aniposelib-triangulate": "aniposelib CameraGroup.triangulate",
}


def _worker(ctx: Context, step: str, frames: int, repeats: int, timeout: float) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "ppp_toolkit.bench.speed_worker",
        "--step",
        step,
        "--frames",
        str(frames),
        "--repeats",
        str(repeats),
        "--data",
        str(ctx.data),
    ]
    if ctx.cfg.prior is not None:
        cmd += ["--prior", str(ctx.cfg.prior)]
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    t = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {"step": step, "frames": frames, "error": f"timed out after {timeout:.0f} s"}
    if r.returncode != 0:
        tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
        return {"step": step, "frames": frames, "error": " | ".join(tail) or f"exit {r.returncode}"}
    res = json.loads(r.stdout.strip().splitlines()[-1])
    res["wall_with_setup_s"] = time.perf_counter() - t
    res["median_s"] = float(np.median(res["seconds"]))
    res["fps"] = frames / res["median_s"] if res["median_s"] > 0 else None
    res["loadavg_after"] = [round(x, 2) for x in os.getloadavg()]
    return res


def predict_seconds(done: list[dict], F: int) -> float | None:
    """Seconds of one run at ``F`` frames: affine fit ``a + b F`` through the last two measured
    points (a fixed cost such as fit-prior's GMM fits is not scaled up), or proportional to
    the only one; None before any point."""
    if not done:
        return None
    if len(done) == 1:
        return done[0]["median_s"] * F / done[0]["frames"]
    p, q = done[-2], done[-1]
    b = max((q["median_s"] - p["median_s"]) / (q["frames"] - p["frames"]), 0.0)
    a = max(q["median_s"] - b * q["frames"], 0.0)
    return max(a + b * F, q["median_s"])


def scaling(ctx: Context, steps=None) -> dict:
    from . import peers

    cfg = ctx.cfg
    steps = list(steps or STEPS)
    if "aniposelib-triangulate" in steps and not peers.available():
        steps.remove("aniposelib-triangulate")
    out: dict = {}
    for step in steps:
        pts = []
        done: list[dict] = []
        for F in sorted(cfg.scaling_sizes):
            reps = cfg.big_repeats if F >= 1_000_000 else cfg.repeats
            if step.startswith("aniposelib") and F > cfg.peer_max_frames:
                pts.append(
                    {"step": step, "frames": F, "skipped": f"peer scaled up to {cfg.peer_max_frames:,} frames only"}
                )
                continue
            pred_s = predict_seconds(done, F)
            if pred_s is not None and cfg.scaling_budget_s > 0:
                if pred_s > cfg.scaling_budget_s:
                    pts.append(
                        {
                            "step": step,
                            "frames": F,
                            "predicted_s": pred_s,
                            "skipped": f"predicted {pred_s:.0f} s per run > budget {cfg.scaling_budget_s:.0f} s (--scaling-budget)",
                        }
                    )
                    continue
                reps = max(1, min(reps, int(cfg.scaling_budget_s // max(pred_s, 1e-9))))
            ctx.progress(f"speed: {step}, {F:,} frames x {reps}")
            res = _worker(ctx, step, F, reps, timeout=max(600.0, 6 * cfg.scaling_budget_s))
            if pred_s is not None:
                res["predicted_s"] = pred_s
            pts.append(res)
            if res.get("error"):
                break
            done.append(res)
        out[step] = pts
    return out


def run_speed(ctx: Context) -> list:
    from . import plots
    from .peers_report import floor

    t0 = time.perf_counter()
    load0 = [round(x, 2) for x in os.getloadavg()]
    sc = scaling(ctx)
    ctx.progress("speed: dense-solve floor")
    fl = floor(ctx)
    optim = None
    seg = getattr(ctx, "peers_segments", None)
    payload = {
        "scaling": sc,
        "floor": fl,
        "loadavg_start": load0,
        "loadavg_end": [round(x, 2) for x in os.getloadavg()],
        "seconds": time.perf_counter() - t0,
    }
    if seg:
        optim = seg
        payload["optim_points"] = optim
    ok_pts = {s: [p for p in pts if p.get("median_s") is not None] for s, pts in sc.items()}
    png = plots.scaling(
        {
            LABELS.get(s, s): [
                {"frames": p["frames"], "seconds": p["median_s"], "peak_mib": max(p.get("peak_extra_mib") or 0.0, 1e-3)}
                for p in v
            ]
            for s, v in ok_pts.items()
        },
        ctx.cfg.out / "bench_scaling.png",
    )
    payload["plots"] = {"scaling": png.name}
    md = render_md(ctx, payload)
    return write_report(ctx.cfg.out, "bench_speed", md, payload, ctx) + [png]


def _fmt_fps(x):
    if x is None:
        return "–"
    return f"{x:,.0f}" if x >= 100 else f"{x:.1f}"


def render_md(ctx: Context, P: dict) -> str:
    cfg = ctx.cfg
    sc = P["scaling"]
    L = [
        header_md(
            "Speed: frames per second and scaling from 10k to 1M frames",
            ctx,
            [
                f"- each point: a fresh process; inputs = real frames tiled (not timed); time = median of {cfg.repeats} runs "
                f"({cfg.big_repeats} at >= 1M frames); memory = peak RSS during the step minus RSS before it (the step's working "
                "memory plus its output; inputs excluded)",
                f"- load average at the start of this part {P['loadavg_start']}, at the end {P['loadavg_end']} (2 cores shared "
                "with other jobs: treat small differences as noise)",
                f"- points predicted to exceed {cfg.scaling_budget_s:.0f} s are skipped (`--scaling-budget`); part took "
                f"{P['seconds']:.0f} s",
            ],
        )
    ]
    # ---- 1. the speed table at the reference size
    ref = cfg.speed_frames
    L.append(f"\n## 1. Frames per second (at {ref:,} frames, or the nearest measured size)\n")
    rows = []
    for step, pts in sc.items():
        ok = [p for p in pts if p.get("median_s") is not None]
        if not ok:
            err = next((p.get("error") or p.get("skipped") for p in pts), "not run")
            rows.append([LABELS.get(step, step), "–", "–", "–", err])
            continue
        p = min(ok, key=lambda q: abs(np.log(q["frames"] / ref)))
        extra = ""
        if step == "fit-prior":
            extra = f"{1e3 * p['median_s'] / p['frames']:.3f} s per 1k training frames at this size"
            if len(ok) >= 2:
                a, b = ok[0], ok[-1]
                slope = (b["median_s"] - a["median_s"]) / (b["frames"] - a["frames"])
                extra += (
                    f"; marginal {1e3 * slope:.3f} s per 1k frames + fixed {a['median_s'] - slope * a['frames']:.1f} s "
                    f"(GMM fits on bounded samples), from {a['frames']:,} -> {b['frames']:,}"
                )
        rows.append(
            [
                LABELS.get(step, step),
                f"{p['frames']:,}",
                f"{p['median_s']:.2f}",
                _fmt_fps(p["fps"]),
                extra or p["units"],
            ]
        )
    fl = P["floor"]
    rows.append(
        [
            "HT floor: bare batched numpy.linalg.solve (F, 51, 51)",
            f"{fl['frames']:,}",
            f"{fl['solve_median_s']:.3f}",
            _fmt_fps(fl["fps"]),
            "solve only, systems prebuilt (bench_peers.md section 4)",
        ]
    )
    opt = P.get("optim_points")
    if opt:
        for k, v in opt.items():
            rows.append([v["label"], str(v["frames"]), "–", _fmt_fps(v["fps"]), "from bench_peers.md (segments)"])
    L.append(md_table(["step", "frames", "seconds", "frames / s", "note"], rows, "lrrrl"))
    # ---- 2. scaling
    L.append(
        "\n## 2. Scaling: time and peak memory from the smallest to the largest size\n\n"
        "time ratio / frames ratio = 1 means exactly linear time.  Memory: *peak extra RSS* = the process's peak "
        "resident memory during the first run minus its resident memory before it (inputs already loaded); it "
        "includes the step's result (*output*, the arrays it returns), so *working* = what the step needs beyond "
        "its inputs and outputs.  A step whose working memory stays flat as frames grow is bounded.  Plot: "
        "`bench_scaling.png`.\n"
    )
    rows = []
    for step, pts in sc.items():
        prev = None
        for p in pts:
            if p.get("median_s") is None:
                why = p.get("skipped") or p.get("error")
                rows.append([LABELS.get(step, step), f"{p['frames']:,}", "–", "–", "–", "–", "–", "–", why])
                continue
            lin = "–" if prev is None else f"{(p['median_s'] / prev['median_s']) / (p['frames'] / prev['frames']):.2f}"
            pk, ou = p.get("peak_extra_mib"), p.get("output_mib")
            rows.append(
                [
                    LABELS.get(step, step),
                    f"{p['frames']:,}",
                    f"{p['median_s']:.3f}",
                    _fmt_fps(p["fps"]),
                    lin,
                    "–" if pk is None else f"{pk:.0f}",
                    "–" if ou is None else f"{ou:.0f}",
                    "–" if pk is None or ou is None else f"{pk - ou:.0f}",
                    f"{p.get('input_mib', float('nan')):.0f}",
                    f"runs {len(p['seconds'])}, load {p.get('loadavg_after')}",
                ]
            )
            prev = p
    L.append(
        md_table(
            [
                "step",
                "frames",
                "seconds (median)",
                "frames / s",
                "time ratio / frames ratio",
                "peak extra RSS (MiB)",
                "output (MiB)",
                "working = peak - output (MiB)",
                "input (MiB)",
                "note",
            ],
            rows,
            "lrrrrrrrrl",
        )
    )
    return "\n".join(L) + "\n"
