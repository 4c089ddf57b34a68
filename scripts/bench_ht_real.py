#!/usr/bin/env python
"""Proof report for issue 11: HT on detector-style and real data (self-calibrated prior, PPCA, auto scale).

Usage (repository root): ``python scripts/bench_ht_real.py [--data ../shared/data] [--prev abf345d|none] [--out reports/ht_real]``

Sections: 1. simulated CMU 03 / 131 through H36M S9 (``typical``, seeds 0, 1; conventions mocap /
openpose; 4 views, every 3- and 2-subset), MPJPE over the joints plain AT triangulates; 2. the
joints HT fills with 2 views and forced drops; 3. the Pose2Sim demo (real OpenPose, no GT):
held-out-camera reprojection, self-calibration, robust scale, distance to Pose2Sim's points;
4. speed on 50k frames.  "HT previous default" = the default HT of commit ``--prev`` (a temporary
``git worktree``, run in a subprocess); ``--prev none``: the in-process approximation
(adapt=False, ppca_beta=0, robust_scale=0.0087, confidence_reference=0).
"""

from __future__ import annotations

import argparse
import datetime as dt
import itertools
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if __name__ == "__main__" and "--worker" not in sys.argv:
    sys.path.insert(0, str(ROOT))

if "--worker" in sys.argv:  # run under PYTHONPATH=<previous tree>: triangulate files with that tree's default HT
    from ppp_toolkit.io.formats import read_predictions
    from ppp_toolkit.triangulation import triangulate

    i = sys.argv.index("--worker")
    ins, out = sys.argv[i + 1 : -1], sys.argv[-1]
    print("previous tree:", sys.modules["ppp_toolkit"].__file__, file=sys.stderr)
    preds = [read_predictions(p) for p in ins]
    nt = int(os.environ.get("PPP_BENCH_TIMES", "0"))  # speed: warm up on 500 frames, then nt timed runs
    res = [
        triangulate(
            replace(p, keypoints2d=p.keypoints2d[:500], confidence=p.confidence[:500]) if nt else p, method="ht"
        )
        for p in preds
    ]
    times = {}
    for k, p in enumerate(preds if nt else []):
        ts = []
        for _ in range(nt):
            t = time.perf_counter()
            triangulate(p, method="ht")
            ts.append(time.perf_counter() - t)
        times[f"t{k}"] = np.array(ts)
    np.savez(
        out, **{f"p{k}": r.poses for k, r in enumerate(res)}, **{f"f{k}": r.filled for k, r in enumerate(res)}, **times
    )
    sys.exit(0)

from ppp_toolkit import __version__  # noqa: E402
from ppp_toolkit.bench.common import cpu_model  # noqa: E402
from ppp_toolkit.io.calibration import read_rig  # noqa: E402
from ppp_toolkit.io.export import YUP_TO_ZUP, read_trc  # noqa: E402
from ppp_toolkit.io.formats import write_predictions  # noqa: E402
from ppp_toolkit.io.mocap import import_mocap  # noqa: E402
from ppp_toolkit.io.openpose import load_layout, load_predictions_any  # noqa: E402
from ppp_toolkit.priors.bundle import load_prior  # noqa: E402
from ppp_toolkit.simulate import simulate_predictions  # noqa: E402
from ppp_toolkit.triangulation import triangulate  # noqa: E402
from ppp_toolkit.validate import held_out_reprojection  # noqa: E402

APPROX = dict(adapt=False, ppca_beta=0.0, robust_scale=0.0087)
METHODS = ["AT plain", "AT robust", "HT default", "HT previous default"]


def sub(p, keep):
    return replace(
        p,
        keypoints2d=p.keypoints2d[:, keep],
        confidence=p.confidence[:, keep],
        rig=p.rig.select(keep),
        keypoints2d_gt=None,
        extra={},
    )


class Prev:
    """HT previous default for a batch of predictions: the old tree in a subprocess, and the approximation."""

    def __init__(self, rev, prior):
        self.rev, self.prior, self.tree, self.tmp = rev, prior, None, None
        if rev != "none":
            self.tmp = Path(tempfile.mkdtemp(prefix="ppp_prev_"))
            self.tree = self.tmp / "tree"
            subprocess.run(
                ["git", "worktree", "add", "--detach", str(self.tree), rev], cwd=ROOT, check=True, capture_output=True
            )
            self.commit = subprocess.run(
                ["git", "rev-parse", rev], cwd=ROOT, check=True, capture_output=True, text=True
            ).stdout.strip()

    def approx(self, p):
        r = triangulate(p, method="ht", prior=self.prior, confidence_reference=0.0, **APPROX)  # raw confidences
        return r.poses, r.filled

    def run(self, preds, times=False):
        """[(poses, filled)] per predictions, plus the approximation's largest deviation (mm) from them
        (times=True: [seconds of one run after a warm-up] per predictions instead, previous tree only)."""
        ap = [] if times else [self.approx(p) for p in preds]
        if self.tree is None:
            return ap, None
        files = []
        for k, p in enumerate(preds):
            files.append(self.tmp / f"in{k}.npz")
            write_predictions(files[-1], p)
        out = self.tmp / "out.npz"
        env = dict(os.environ, PYTHONPATH=str(self.tree), PPP_BENCH_TIMES=str(int(times)))
        subprocess.run(
            [sys.executable, str(ROOT / "scripts" / "bench_ht_real.py"), "--worker", *map(str, files), str(out)],
            cwd=self.tree,
            env=env,
            check=True,
        )
        with np.load(out) as z:
            if times:
                return [z[f"t{k}"].tolist() for k in range(len(preds))]
            res = [(z[f"p{k}"], z[f"f{k}"]) for k in range(len(preds))]
        dev = max(float(np.nanmax(np.abs(a[0] - r[0]))) for a, r in zip(ap, res))
        return res, dev

    def close(self):
        if self.tree is not None:
            subprocess.run(
                ["git", "worktree", "remove", "--force", str(self.tree)], cwd=ROOT, check=True, capture_output=True
            )
            shutil.rmtree(self.tmp, ignore_errors=True)


def mpjpe(X, gt, common):
    return float(np.nanmean(np.linalg.norm(X - gt, axis=-1)[common]))


def simulated(data, rig, prior, prev):
    srcs = {"03": data / "cmu-asfamc" / "03", "131": data / "cmu-bvh" / "131_01.bvh"}
    subsets = {
        4: [[0, 1, 2, 3]],
        3: [list(c) for c in itertools.combinations(range(4), 3)],
        2: [list(c) for c in itertools.combinations(range(4), 2)],
    }
    rows, devs = {}, []
    for subj, src in srcs.items():
        poses = import_mocap([src])
        for conv in ("mocap", "openpose"):
            acc = {v: {m: [] for m in METHODS} for v in subsets}
            cases = []
            for seed in (0, 1):
                p4 = simulate_predictions(poses, rig, noise="typical", seed=seed, convention=conv)
                cases += [(nv, sub(p4, keep)) for nv, ks in subsets.items() for keep in ks]
            old, dev = prev.run([p for _, p in cases])
            devs.append(dev)
            for (nv, p), (Xo, _) in zip(cases, old):
                at = triangulate(p, method="at", robust=False)
                common = np.isfinite(at.poses).all(-1) & np.isfinite(p.joints3d_gt).all(-1)
                acc[nv]["AT plain"].append(mpjpe(at.poses, p.joints3d_gt, common))
                acc[nv]["AT robust"].append(
                    mpjpe(triangulate(p, method="at", robust=True).poses, p.joints3d_gt, common)
                )
                acc[nv]["HT default"].append(
                    mpjpe(triangulate(p, method="ht", prior=prior).poses, p.joints3d_gt, common)
                )
                acc[nv]["HT previous default"].append(mpjpe(Xo, p.joints3d_gt, common))
            for nv in subsets:
                r = {m: float(np.mean(v)) for m, v in acc[nv].items()}
                r["ratio"] = r["HT default"] / r["AT robust"]
                r["ratio_prev"] = r["HT previous default"] / r["AT robust"]
                r["n_runs"] = len(acc[nv]["AT plain"])
                rows[f"{subj} {conv} {nv}v"] = r
            print(subj, conv, {nv: round(rows[f"{subj} {conv} {nv}v"]["HT default"], 2) for nv in subsets}, flush=True)
    return rows, max([d for d in devs if d is not None], default=None)


def filled_joints(data, rig, prior, prev):
    poses = import_mocap([data / "cmu-asfamc" / "03"])
    out, devs = {}, []
    for conv in ("mocap", "openpose"):
        p = simulate_predictions(poses, rig, noise="typical", seed=0, views=[0, 2], convention=conv)
        F, V, J, _ = p.keypoints2d.shape
        rng = np.random.default_rng(11)
        u, which = rng.random((F, J)), rng.integers(0, V, (F, J))
        drop = np.zeros((F, V, J), bool)
        drop[:, :, :] = (u < 0.02)[:, None, :]
        f1, j1 = np.nonzero((u >= 0.02) & (u < 0.12))
        drop[f1, which[f1, j1], j1] = True
        kp = p.keypoints2d.copy()
        kp[drop] = np.nan
        p = replace(p, keypoints2d=kp, confidence=np.where(drop, 0.0, p.confidence))
        seen = (np.isfinite(kp[..., 0]) & (p.confidence > 0)).sum(1)  # (F, J)
        (Xo, fo), dev = (lambda r: (r[0][0], r[1]))(prev.run([p]))
        devs.append(dev)
        r = triangulate(p, method="ht", prior=prior)
        res = {}
        for name, X, fl in (("HT default", r.poses, r.filled), ("HT previous default", Xo, fo)):
            err = np.linalg.norm(X - p.joints3d_gt, axis=-1)
            for k in (1, 0):
                e = err[fl & (seen == k) & np.isfinite(err)]
                res[f"{name}|{k}"] = {
                    "count": int(e.size),
                    **{
                        s: float(f(e)) if e.size else None
                        for s, f in (("median", np.median), ("mean", np.mean), ("max", np.max))
                    },
                }
        out[conv] = {"frames": F, "seen_1": int((seen == 1).sum()), "seen_0": int((seen == 0).sum()), "rows": res}
    return out, max([d for d in devs if d is not None], default=None)


def real(data, prior, prev):
    demo = data / "pose2sim-demo"
    p = load_predictions_any(
        [demo / "openpose-body25b" / f"cam0{i}_json" for i in range(1, 5)],
        rig=demo / "calibration.toml",
        keypoints="body25b",
        skeleton="h36m17",
        fps=60,
    )
    ho = held_out_reprojection(p, methods=("at", "at:robust", "ht"), prior=prior)
    labels = {"at": "AT plain", "at:robust": "AT robust", "ht": "HT default"}
    overall = {labels[m]: v for m, v in ho.overall().items()}
    percam = {labels[m]: v for m, v in ho.per_camera().items()}
    V = p.keypoints2d.shape[1]
    rig_mm = p.rig.in_units("mm")
    subs = [sub(p, [u for u in range(V) if u != v]) for v in range(V)]
    old, dev = prev.run(subs + [p])
    err = np.stack(
        [
            np.where(
                ho.detected[v],
                np.linalg.norm(rig_mm.cameras[v].project(old[v][0]) - p.keypoints2d[:, v], axis=-1),
                np.nan,
            )
            for v in range(V)
        ]
    )
    ok = np.isfinite(err)
    overall["HT previous default"] = {
        "n": int(ok.sum()),
        "mean_px": float(np.nanmean(err)),
        "median_px": float(np.nanmedian(err)),
    }
    percam["HT previous default"] = [
        {
            "camera": c,
            "n": int(ok[v].sum()),
            "mean_px": float(np.nanmean(err[v])),
            "median_px": float(np.nanmedian(err[v])),
        }
        for v, c in enumerate(ho.camera_names)
    ]
    full = {
        "AT plain": triangulate(p, method="at", robust=False).poses,
        "AT robust": triangulate(p, method="at", robust=True).poses,
    }
    ht = triangulate(p, method="ht", prior=prior)
    full["HT default"], full["HT previous default"] = ht.poses, old[-1][0]
    # Pose2Sim's own points, mapped to h36m17 as scripts/bench_pose2sim.py does (first layout definition it triangulated)
    peer = read_trc(demo / "peer-output" / "pose2sim-triangulation.trc")
    P, markers, lay = peer.in_mm()[..., YUP_TO_ZUP], peer.markers, load_layout("body25b")
    ref = []
    for j in range(p.skeleton.n_joints):
        w = next(w for w in lay.targets["h36m17"][j] if all(lay.keypoints[k] in markers for k in np.nonzero(w)[0]))
        ref.append(sum(w[k] * P[:, markers.index(lay.keypoints[k])] for k in np.nonzero(w)[0]))
    ref = np.stack(ref, axis=1)
    p2s = {
        m: {
            "median_mm": float(np.nanmedian(np.linalg.norm(X - ref, axis=-1))),
            "mean_mm": float(np.nanmean(np.linalg.norm(X - ref, axis=-1))),
        }
        for m, X in full.items()
    }
    sc = ht.summary["self_calibration"]
    calib = {
        "sequence": {k: v for k, v in sc["per_sequence"][0].items() if k != "mean_pose_mm"},
        "prior": sc["prior_mean"],
    }
    return {
        "frames": int(p.keypoints2d.shape[0]),
        "overall": overall,
        "per_camera": percam,
        "pose2sim_distance": p2s,
        "self_calibration": calib,
        "robust_scale": ht.summary["robust_scale"],
        "approx_deviation_mm": dev,
    }


def speed(data, rig, prior, prev, n=50_000):
    p = simulate_predictions(import_mocap([data / "cmu-asfamc" / "03"]), rig, noise="typical", seed=0)
    rep = n // p.keypoints2d.shape[0] + 1
    big = replace(
        p,
        keypoints2d=np.tile(p.keypoints2d, (rep, 1, 1, 1))[:n],
        confidence=np.tile(p.confidence, (rep, 1, 1))[:n],
        joints3d_gt=None,
        keypoints2d_gt=None,
        subject=None,
        action=None,
        frame_index=None,
        extra={},
    )
    out, cfgs = {"frames": n}, (("HT default", {}), ("HT adapt=False", {"adapt": False}))
    for name, kw in cfgs:  # warm-up
        triangulate(replace(big, keypoints2d=big.keypoints2d[:500], confidence=big.confidence[:500]), prior=prior, **kw)
    ts = {name: [] for name, _ in cfgs + (("HT previous commit", None),)}
    for _ in range(5):  # interleaved rounds, best of 5 (the machine is shared)
        for name, kw in cfgs:
            t = time.perf_counter()
            triangulate(big, prior=prior, **kw)
            ts[name].append(time.perf_counter() - t)
        if prev.tree is not None:  # the previous commit's HT: no first pass at all
            ts["HT previous commit"] += prev.run([big], times=True)[0]
    for name, v in ts.items():
        if v:
            out[name] = {"seconds": v, "fps": n / min(v)}
    return out


def f1(x):
    return "–" if x is None else f"{x:.1f}"


def markdown(R):
    s, L = R["simulated"], []
    L += [
        "# HT on detector-style and real data (issue 11)",
        "",
        f"Regenerate: `{R['command']}`  ",
        f"ppp_toolkit {R['version']}, {R['date']}, {R['machine']}; data: {R['data']}  ",
        f"HT previous default = {R['prev']}",
        "",
        "## 1. Simulated: mocap vs openpose convention",
        "",
        "H36M S9, `typical`, seeds 0 and 1 (mean); 3 / 2 views: mean over every camera subset.  MPJPE (mm) over the joints plain AT triangulates.",
        "",
        "| subject | convention | views | AT plain | AT robust | HT default | HT previous default | HT default / AT robust | previous / AT robust |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for k, r in s.items():
        subj, conv, nv = k.split()
        L.append(
            f"| {subj} | {conv} | {nv[0]} | "
            + " | ".join(f"{r[m]:.1f}" for m in METHODS)
            + f" | {r['ratio']:.2f} | {r['ratio_prev']:.2f} |"
        )
    L += ["", "Targets:", ""] + [
        f"- {t['what']}: {t['value']} → **{'met' if t['met'] else 'not met'}**" for t in R["targets"]
    ]
    fj = R["filled"]
    L += [
        "",
        "## 2. Filled joints (2 views: S9 cameras 0 and 2, subject 03, seed 0)",
        "",
        "Drops (seed 11): one view's point for 10 % of (frame, joint), both for 2 %, on top of the simulator's misses.  Error (mm) of the joints HT fills.",
        "",
        "| convention | method | seen in | count | median | mean | max |",
        "| --- | --- | --- | ---: | ---: | ---: | ---: |",
    ]
    for conv, d in fj.items():
        for key, r in d["rows"].items():
            m, k = key.split("|")
            L.append(
                f"| {conv} | {m} | {k} view{'s' if k == '0' else ''} | {r['count']} | {f1(r['median'])} | {f1(r['mean'])} | {f1(r['max'])} |"
            )
    rr = R["real"]
    L += [
        "",
        f"## 3. Real recording, no GT: Pose2Sim demo ({rr['frames']} frames, OpenPose BODY_25B → h36m17)",
        "",
        "Held-out-camera reprojection (px): triangulate from the other 3 cameras, project into the held-out one.",
        "",
        "| method | mean px | median px | "
        + " | ".join(f"{c['camera']} mean / median" for c in rr["per_camera"]["AT plain"])
        + " | vs Pose2Sim median / mean (mm) |",
        "| --- | ---: | ---: | " + " | ".join("---:" for _ in rr["per_camera"]["AT plain"]) + " | ---: |",
    ]
    for m in METHODS:
        o, pc, d = rr["overall"][m], rr["per_camera"][m], rr["pose2sim_distance"][m]
        L.append(
            f"| {m} | {o['mean_px']:.1f} | {o['median_px']:.1f} | "
            + " | ".join(f"{c['mean_px']:.1f} / {c['median_px']:.1f}" for c in pc)
            + f" | {d['median_mm']:.1f} / {d['mean_mm']:.1f} |"
        )
    o = rr["overall"]
    L += [
        "",
        "HT default − AT plain: {:+.1f} / {:+.1f} px (mean / median); HT default − AT robust: {:+.1f} / {:+.1f} px; "
        "HT default − HT previous default: {:+.1f} / {:+.1f} px.".format(
            *[
                o["HT default"][k] - o[m][k]
                for m in ("AT plain", "AT robust", "HT previous default")
                for k in ("mean_px", "median_px")
            ]
        ),
    ]
    sq, pr, rs = rr["self_calibration"]["sequence"], rr["self_calibration"]["prior"], rr["robust_scale"]
    L += [
        "",
        "HT self-calibration (all 4 cameras): "
        + ", ".join(
            f"{k.replace('_mm', '').replace('_', ' ')} {sq[k]:.0f} mm (prior {pr[k]:.0f})"
            for k in ("hip_width_mm", "shoulder_width_mm", "pelvis_to_shoulders_mm")
        )
        + f"; mean shift from the prior {sq['shift_from_prior_mm']:.0f} mm.  ",
        f"Measured robust scale: {rs['value'] * 1000:.1f} mrad ({rs['px_at_f1150']:.1f} px at f = 1150; {rs['source']}; "
        f"median residual {rs['median_residual'] * 1000:.1f} mrad over {rs['points']} points) vs the previous fixed 8.7 mrad.",
        "",
    ]
    sp = R["speed"]
    rel = {
        k: 100 * (sp[k]["fps"] / sp["HT default"]["fps"] - 1)
        for k in ("HT adapt=False", "HT previous commit")
        if k in sp
    }
    L += [
        "## 4. Speed",
        "",
        f"{sp['frames']:,} frames (subject 03 tiled, 4 views), best of 5, 2 shared cores (load {R['machine'].split('load ')[-1]} "
        "at the end): "
        + ", ".join(f"{k} {v['fps']:,.0f} f/s" for k, v in sp.items() if isinstance(v, dict))
        + ".  Relative to HT default: "
        + ", ".join(f"{k} {v:+.0f} %" for k, v in rel.items())
        + ".  adapt=False still runs the first pass (robust scale, confidence "
        "gain); the previous commit has none.  Single runs took {:.2f} to {:.2f} s as the other load came and went: differences of "
        "~10 % are noise here.".format(
            *(f([t for v in sp.values() if isinstance(v, dict) for t in v["seconds"]]) for f in (min, max))
        ),
        "",
    ]
    if R.get("approx_deviation_mm") is not None:
        L += [
            "## Note",
            "",
            "Largest deviation of the in-process approximation of the previous default (adapt=False, ppca_beta=0, "
            f"robust_scale=0.0087, raw confidences) from commit {R['prev_commit'][:7]}'s HT over every run above: {R['approx_deviation_mm']:.2g} mm.",
            "",
        ]
    return "\n".join(L)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument(
        "--prev", default="abf345d", help="git revision of the previous HT, or 'none' for the in-process approximation"
    )
    ap.add_argument("--out", default=str(ROOT / "reports" / "ht_real"))
    a = ap.parse_args(argv)
    data, t0 = Path(a.data), time.perf_counter()
    rig = read_rig(data / "cameras" / "h36m-camera-parameters.json", subject="S9")
    prior = load_prior(None)
    prev = Prev(a.prev, prior)
    try:
        sim, d1 = simulated(data, rig, prior, prev)
        fj, d2 = filled_joints(data, rig, prior, prev)
        rr = real(data, prior, prev)
        sp = speed(data, rig, prior, prev)
    finally:
        prev.close()
    devs = [d for d in (d1, d2, rr["approx_deviation_mm"]) if d is not None]
    ho = rr["overall"]
    targets = [
        {
            "what": "openpose, HT default ≤ 0.85 × AT robust at 4 views (03 / 131)",
            "value": f"{sim['03 openpose 4v']['ratio']:.2f} / {sim['131 openpose 4v']['ratio']:.2f}",
            "met": bool(max(sim["03 openpose 4v"]["ratio"], sim["131 openpose 4v"]["ratio"]) <= 0.85),
        },
        {
            "what": "openpose, HT default ≤ 0.60 × AT robust at 2 views (03 / 131)",
            "value": f"{sim['03 openpose 2v']['ratio']:.2f} / {sim['131 openpose 2v']['ratio']:.2f}",
            "met": bool(max(sim["03 openpose 2v"]["ratio"], sim["131 openpose 2v"]["ratio"]) <= 0.60),
        },
        {
            "what": "mocap, HT default ≤ 19.8 mm on 03 typical 4 views",
            "value": f"{sim['03 mocap 4v']['HT default']:.2f} mm",
            "met": bool(sim["03 mocap 4v"]["HT default"] <= 19.8),
        },
        {
            "what": "Pose2Sim demo, HT default ≤ AT plain in held-out reprojection (mean / median px)",
            "value": f"{ho['HT default']['mean_px']:.1f} / {ho['HT default']['median_px']:.1f} vs {ho['AT plain']['mean_px']:.1f} / {ho['AT plain']['median_px']:.1f}",
            "met": bool(
                ho["HT default"]["mean_px"] <= ho["AT plain"]["mean_px"]
                and ho["HT default"]["median_px"] <= ho["AT plain"]["median_px"]
            ),
        },
    ]
    R = {
        "command": "python scripts/bench_ht_real.py" + ("" if a.prev == "abf345d" else f" --prev {a.prev}"),
        "version": __version__,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "data": str(data),
        "machine": f"{cpu_model()}, {os.cpu_count()} CPU(s), {platform.system()} {platform.release()}, Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}",
        "prev": (
            f"commit {prev.commit[:7]}'s default HT (git worktree, subprocess)"
            if a.prev != "none"
            else "approximation: adapt=False, ppca_beta=0, robust_scale=0.0087, raw confidences"
        ),
        "prev_commit": getattr(prev, "commit", None),
        "approx_deviation_mm": max(devs) if devs else None,
        "simulated": sim,
        "targets": targets,
        "filled": fj,
        "real": rr,
        "speed": sp,
        "seconds": time.perf_counter() - t0,
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(R, indent=1, default=float) + "\n")
    out.with_suffix(".md").write_text(markdown(R))
    print(markdown(R))


if __name__ == "__main__":
    main()
