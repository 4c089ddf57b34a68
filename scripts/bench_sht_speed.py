#!/usr/bin/env python
"""STHT at scale, online and on the real recording: writes reports/sht_speed.md + sht_speed.json.

Usage (repository root): ``.venv/bin/python scripts/bench_sht_speed.py [--data ../shared/data]
[--out reports] [--sizes 10000,100000,1000000] [--threads 0]``

Sections:

1. **Speed and memory at scale**: CMU 131 (BVH, 120 fps, held out) simulated in the Human3.6M S9
   rig (4 views, noise ``typical`` and ``hard``, seed 0), its 994 frames tiled (every copy its own
   sequence: ``frame_index`` jumps) to each size; ``ppp.triangulate`` with HT (per frame) and STHT
   (default settings), each in a fresh child process (kernels warmed up on 300 frames first):
   wall time of the call, frames/s, the STHT stage's share, CG steps, and the child's **peak
   RSS** next to the bytes of its input and output arrays (the working memory is the difference).
2. **Online** (``--lag``) on CMU 131: MPJPE vs the offline solve and per-frame HT, and the update's
   latency per frame (median / p95 / max, from ``summary.temporal.latency_ms``).
3. **Real recording, no ground truth**: the Pose2Sim demo (4 cameras, OpenPose BODY_25B mapped to
   ``h36m17``, likelihood threshold 0.3, 60 fps): AT, HT, HT + Butterworth (``smooth_poses``, the
   cut-off bench_peers tuned on CMU 03), STHT; the GT-free measures of ``ppp score``
   (:mod:`ppp_toolkit.metrics.temporal`: bone-length variation, jitter, stable bones) and the mean
   reprojection error per camera; a figure of the left thigh's length over time for each.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))

import ppp_toolkit as ppp  # noqa: E402

RIG = "S9"
SET = "b131"


def _ctx(data):
    from ppp_toolkit.bench.common import BenchConfig, Context

    cfg = BenchConfig(
        out=Path("/tmp"), data=data, seeds=(0,), noises=("typical", "hard"), rigs=(RIG,), conventions=("mocap",)
    )
    return Context(cfg)


def tiled_predictions(ctx, noise: str, n: int, seed: int = 0):
    """The set's poses tiled to ``n`` frames (each copy a sequence of its own), simulated."""
    from ppp_toolkit.simulate import simulate_predictions

    P = ctx.sets[SET].poses
    F = P.n_frames
    reps = -(-n // F)
    fi = P.frame_index if P.frame_index is not None else np.arange(F)
    cat = lambda a: None if a is None else np.concatenate([a] * reps)[:n]  # noqa: E731
    big = replace(
        P,
        joints3d=cat(P.joints3d),
        subject=cat(P.subject),
        action=cat(P.action),
        frame_index=np.concatenate([fi + 10**7 * r for r in range(reps)])[:n],
        extra={},
    )
    return simulate_predictions(big, ctx.rigs[RIG], noise, seed=seed)


def child(a) -> None:
    """One measurement in this (fresh) process; prints one JSON line."""
    from ppp_toolkit.bench.peers_report import slice_pred

    ctx = _ctx(a.data)
    pred = tiled_predictions(ctx, a.noise, a.frames)
    warm = slice_pred(pred, np.arange(300))
    ppp.triangulate(warm, prior=ctx.prior, method=a.method, threads=a.threads)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    in_bytes = pred.keypoints2d.nbytes + pred.confidence.nbytes
    t = time.perf_counter()
    r = ppp.triangulate(pred, prior=ctx.prior, method=a.method, threads=a.threads)
    secs = time.perf_counter() - t
    err = float(np.nanmean(np.linalg.norm(r.poses - pred.joints3d_gt, axis=-1)))
    tm = r.summary.get("temporal") or {}
    out_bytes = r.poses.nbytes + r.reproj_error.nbytes + r.filled.nbytes
    print(
        json.dumps(
            {
                "method": a.method,
                "noise": a.noise,
                "frames": a.frames,
                "threads": r.summary.get("threads"),
                "seconds": secs,
                "fps": a.frames / secs,
                "stage_seconds": tm.get("seconds"),
                "cg_steps_total": tm.get("cg_steps_total"),
                "cg_steps_max": tm.get("cg_steps_max"),
                "windows": tm.get("windows"),
                "mpjpe": err,
                "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
                "rss_before_call_bytes": rss0,
                "input_bytes": in_bytes,
                "gt_bytes": pred.joints3d_gt.nbytes,
                "output_bytes": out_bytes,
            }
        ),
        flush=True,
    )


def run_child(data, method, noise, frames, threads) -> dict:
    cmd = [sys.executable, __file__, "--child", "--data", str(data), "--method", method, "--noise", noise]
    cmd += ["--frames", str(frames), "--threads", str(threads)]
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if p.returncode != 0:
        raise RuntimeError(f"child failed: {shlex.join(cmd)}\n{p.stderr[-2000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def online(ctx) -> dict:
    pred = ctx.preds(SET, RIG, "typical", 0)
    mp = lambda X: float(np.nanmean(np.linalg.norm(X - pred.joints3d_gt, axis=-1)))  # noqa: E731
    ht = ppp.triangulate(pred, prior=ctx.prior, method="ht")
    off = ppp.triangulate(pred, prior=ctx.prior, method="sht")
    rows = {"ht": {"mpjpe": mp(ht.poses)}, "offline": {"mpjpe": mp(off.poses)}}
    for lag in (2, 5, 10):
        r = ppp.triangulate(pred, prior=ctx.prior, method="sht", temporal_lag=lag)
        d = np.linalg.norm(r.poses - off.poses, axis=-1)
        rows[f"lag {lag}"] = {
            "mpjpe": mp(r.poses),
            "vs_offline_mm": float(np.nanmean(d)),
            "latency_ms": r.summary["temporal"]["latency_ms"],
            "lag_ms_at_fps": 1e3 * lag / pred.fps,
        }
    return {"frames": int(pred.keypoints2d.shape[0]), "fps": float(pred.fps), "rows": rows}


def real_recording(data: Path, out: Path, cutoff_hz: float, plots: bool) -> dict:
    from ppp_toolkit.io.openpose import read_openpose
    from ppp_toolkit.metrics.params import Params
    from ppp_toolkit.metrics.scoring import evaluate, summarize
    from ppp_toolkit.triangulation.pipeline import reprojection_errors
    from ppp_toolkit.triangulation.temporal import smooth_poses

    demo = data / "pose2sim-demo"
    pred, _info = read_openpose(
        [demo / "openpose-body25b"], demo / "calibration.toml", "body25b", "h36m17", 0.3, fps=60
    )
    sk = pred.skeleton
    names = [c.name for c in pred.rig.cameras]
    res = {}
    for m in ("at", "ht", "sht"):
        t = time.perf_counter()
        r = ppp.triangulate(pred, method=m)
        res[m] = (r.poses, r.reproj_error, time.perf_counter() - t)
    ht_poses, ht_e, _ = res["ht"]
    Y = smooth_poses(ht_poses, pred.fps, cutoff_hz, sequences=pred.action, frame_index=pred.frame_index)
    e, _ = reprojection_errors(Y, pred, np.isfinite(ht_e))
    res[f"ht_smooth_{cutoff_hz:g}"] = (Y, e, None)
    labels = {
        "at": "AT (per frame)",
        "ht": "HT (per frame)",
        f"ht_smooth_{cutoff_hz:g}": f"HT + Butterworth {cutoff_hz:g} Hz",
        "sht": "STHT (default)",
    }
    rows = {}
    for k in ("at", "ht", f"ht_smooth_{cutoff_hz:g}", "sht"):
        X, E, secs = res[k]
        o = summarize(evaluate(X, sk, params=Params(R=(0.1, 0.2)), fps=pred.fps, frame_index=pred.frame_index)).overall
        rows[k] = {
            "label": labels[k],
            "bone_cv": o["bone_cv"],
            "jitter": o["jitter"],
            "bone_stable@0.1": o["bone_stable@0.1"],
            "bone_stable@0.2": o["bone_stable@0.2"],
            "nan_joints": int(np.isnan(X).any(-1).sum()),
            "reproj_mean_px": float(np.nanmean(E)),
            "reproj_per_camera_px": {n: float(np.nanmean(E[:, v])) for v, n in enumerate(names)},
            "seconds": secs,
        }
    fig = None
    if plots:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        b = [i for i, (p, c) in enumerate(sk.bones) if sk.joint_names[c] == "l_knee"][0]
        p, c = sk.bones[b]
        t = (pred.frame_index if pred.frame_index is not None else np.arange(len(ht_poses))) / pred.fps
        f, ax = plt.subplots(figsize=(9, 4))
        for k in rows:
            X = res[k][0]
            ax.plot(t, np.linalg.norm(X[:, c] - X[:, p], axis=-1), lw=1, label=labels[k])
        ax.set_xlabel("time (s)")
        ax.set_ylabel("left thigh length (mm)")
        ax.set_title("Pose2Sim demo (real, no GT): l_hip - l_knee length over time")
        ax.legend(fontsize=8)
        f.tight_layout()
        fig = out / "sht_speed_pose2sim_thigh.png"
        f.savefig(fig, dpi=110)
        plt.close(f)
    return {
        "frames": int(pred.keypoints2d.shape[0]),
        "fps": float(pred.fps),
        "cameras": names,
        "cutoff_hz": cutoff_hz,
        "rows": rows,
        "figure": None if fig is None else fig.name,
    }


def _mb(b):
    return f"{b / 2**20:,.0f}"


def render(P) -> str:
    m = P["machine"]
    L = [
        "# STHT at scale, online and on the real recording",
        "",
        f"- command: `{P['command']}`",
        f"- toolkit: ppp_toolkit (git {P['git']}), python {sys.version.split()[0]}, numpy {np.__version__}",
        f"- machine: {m['cpus']} CPU(s), load average at start {m['load_start']}, at end {m['load_end']}; date {P['date']}",
        f"- script: `scripts/bench_sht_speed.py`; total run time {P['total_s']:.0f} s",
        "",
        "## 1. Speed and memory at scale (CMU 131, rig S9, 4 views, seed 0; each size in a fresh process)",
        "",
        "Every copy of the 994 frames is its own sequence (its `frame_index` jumps). `f/s`: frames per "
        "second of the whole `ppp.triangulate` call (after a warm-up on 300 frames); `stage`: the STHT "
        "stage's seconds (the rest is the per-frame HT it starts from); `peak RSS`: the child process's "
        "maximum resident memory, `arrays`: its input (keypoints + confidences), ground truth and "
        "output (poses, reprojection errors, filled) arrays, which any in-memory run holds.",
        "",
        "| method | noise | frames | threads | seconds | f/s | stage s | CG steps (total / max) | MPJPE mm | peak RSS MB | arrays MB | RSS − arrays MB |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in P["scale"]:
        arrays = r["input_bytes"] + r["gt_bytes"] + r["output_bytes"]
        st = "–" if r["stage_seconds"] is None else f"{r['stage_seconds']:.1f}"
        cg = "–" if r["cg_steps_total"] is None else f"{r['cg_steps_total']:,} / {r['cg_steps_max']}"
        L.append(
            f"| {r['method']} | {r['noise']} | {r['frames']:,} | {r['threads']} | {r['seconds']:.2f} | {r['fps']:,.0f} | {st} | {cg} | "
            f"{r['mpjpe']:.2f} | {_mb(r['peak_rss_bytes'])} | {_mb(arrays)} | {_mb(r['peak_rss_bytes'] - arrays)} |"
        )
    O = P["online"]
    L += [
        "",
        f"## 2. Online (`--lag N`), CMU 131 typical, {O['frames']} frames at {O['fps']:g} fps",
        "",
        "| mode | MPJPE mm | mean distance to the offline solve, mm | latency per frame ms (median / p95 / max) | lag at this fps, ms |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for k, r in O["rows"].items():
        if "latency_ms" in r:
            la = r["latency_ms"]
            L.append(
                f"| {k} | {r['mpjpe']:.2f} | {r['vs_offline_mm']:.2f} | {la['median']:.1f} / {la['p95']:.1f} / {la['max']:.1f} | {r['lag_ms_at_fps']:.0f} |"
            )
        else:
            L.append(f"| {k} | {r['mpjpe']:.2f} | – | – | – |")
    R = P["real"]
    L += [
        "",
        f"## 3. Real recording without ground truth: Pose2Sim demo ({R['frames']} frames, {R['fps']:g} fps, cameras {', '.join(R['cameras'])})",
        "",
        "GT-free measures of `ppp score` (data_specs/report.md): `bone cv` bone-length variation "
        "(RMS of length / the sequence's mean − 1), `jitter` mean joint acceleration, `stable@R` share "
        "of frames whose bones all stay within R of their median length; reprojection error in ideal "
        f"pixels at the detections each method used. The Butterworth cut-off ({R['cutoff_hz']:g} Hz) is the "
        "one bench_peers tuned on CMU 03.",
        "",
        "| method | bone cv % | jitter mm/s² | stable@0.1 % | stable@0.2 % | NaN joints | reprojection px (mean) | "
        + " | ".join(f"{n} px" for n in R["cameras"])
        + " |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | " + " | ".join("---:" for _ in R["cameras"]) + " |",
    ]
    for k, r in R["rows"].items():
        L.append(
            f"| {r['label']} | {100 * r['bone_cv']:.2f} | {r['jitter']:,.0f} | {100 * r['bone_stable@0.1']:.1f} | "
            f"{100 * r['bone_stable@0.2']:.1f} | {r['nan_joints']} | {r['reproj_mean_px']:.2f} | "
            + " | ".join(f"{r['reproj_per_camera_px'][n]:.2f}" for n in R["cameras"])
            + " |"
        )
    if R.get("figure"):
        L += ["", f"![left thigh length over time]({R['figure']})"]
    L += ["", "## Notes", ""] + [f"- {n}" for n in P["notes"]]
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("PPP_DATA", ROOT.parent / "shared" / "data")))
    ap.add_argument("--out", type=Path, default=ROOT / "reports")
    ap.add_argument("--sizes", default="10000,100000,1000000")
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--method", default="sht", help=argparse.SUPPRESS)
    ap.add_argument("--noise", default="typical", help=argparse.SUPPRESS)
    ap.add_argument("--frames", type=int, default=10000, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        child(a)
        return
    t0 = time.perf_counter()
    a.out.mkdir(parents=True, exist_ok=True)
    argv = sys.argv[1:] if argv is None else argv
    P: dict = {
        "command": shlex.join([".venv/bin/python", "scripts/bench_sht_speed.py", *argv]),
        "git": subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
        ).stdout.strip(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "machine": {"cpus": os.cpu_count(), "load_start": [round(x, 2) for x in os.getloadavg()]},
        "notes": [],
    }
    sizes = [int(s) for s in a.sizes.split(",")]
    P["scale"] = []
    for n in sizes:
        for method in ("ht", "sht"):
            for noise in ("typical", "hard") if n == sizes[min(1, len(sizes) - 1)] else ("typical",):
                r = run_child(a.data, method, noise, n, a.threads)
                print(f"[{time.perf_counter() - t0:6.0f} s] {method} {noise} {n}: {r['fps']:,.0f} f/s", flush=True)
                P["scale"].append(r)
    ctx = _ctx(a.data)
    P["online"] = online(ctx)
    try:
        cut = float(
            json.loads((a.out / "bench_peers.json").read_text())["smoothing"]["per_method"]["ht_default"]["cutoff_hz"]
        )
    except Exception:  # noqa: BLE001 - the report may be missing; 2 Hz is its last value
        cut = 2.0
    P["real"] = real_recording(a.data, a.out, cut, not a.no_plots)
    P["machine"]["load_end"] = [round(x, 2) for x in os.getloadavg()]
    P["total_s"] = time.perf_counter() - t0
    P["notes"].append(
        "aniposelib optim_points runs at 5.5-31 frames/s on its 100-frame segments here (reports/sht.md section 2, "
        "reports/bench_peers.md); the f/s above are for whole sequences."
    )
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "sht_speed.json").write_text(json.dumps(P, indent=1))
    (a.out / "sht_speed.md").write_text(render(P))
    print(f"wrote {a.out / 'sht_speed.md'}")


if __name__ == "__main__":
    main()
