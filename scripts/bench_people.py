"""Several people: association, tracking and per-person HT on simulated multi-person scenes.

Writes ``reports/people.md`` and ``reports/people.json``:

1. scenes of 2, 3 and 5 people (CMU 03's trials and segments, one person each) through the
   Human3.6M S9 rig and the Pose2Sim demo's Qualisys rig, detector errors ``typical`` and
   ``hard``, with the simulator's default crowding (occlusion, missed people, ghosts, partial
   people, shuffled lists): association precision / recall (from the simulator's
   ``gt_person``), identity switches, average PCP (mean and strict rules), per-person MPJPE, AP
   and recall, false positives per frame -- and the same person triangulated alone from the same
   detections (the cost of crowding);
2. speed: 4 people in 5 cameras (a ring rig), end to end (association + tracking + HT), warm;
3. the Pose2Sim demo: its static second person and the subject.

Usage: ``python scripts/bench_people.py [--data DIR] [--out reports] [--frames N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import ppp_toolkit as ppp
from ppp_toolkit.association import associate
from ppp_toolkit.demo import ring_rig
from ppp_toolkit.io.calibration import read_h36m_json, read_rig
from ppp_toolkit.io.mocap import import_mocap
from ppp_toolkit.metrics.people import score_people
from ppp_toolkit.people import reconstruct_people
from ppp_toolkit.simulate_people import SceneParams, simulate_people, split_people
from ppp_toolkit.types import Predictions

ROOT = Path(__file__).resolve().parents[1]


def association_quality(people, groups) -> dict:
    """Precision: share of grouped detections that belong to their group's person (its
    majority true person; ghosts count as wrong); recall: share of true detections grouped
    with their own person."""
    gp = people.gt_person
    V = gp.shape[1]
    sl, fr = groups["slot"], groups["frame"]
    own = np.where(sl >= 0, gp[fr[:, None], np.arange(V)[None], np.maximum(sl, 0)], -2)  # (N, V)
    right = 0
    members = int((sl >= 0).sum())
    for row in own:
        vals = row[row != -2]
        pos = vals[vals >= 0]
        if len(pos):
            major = np.bincount(pos).argmax()
            right += int((vals == major).sum())
    # true detections of a person seen in at least 2 views of that frame (one view alone cannot
    # be triangulated, so no method could group it)
    G = int(gp.max(initial=-1)) + 1
    views_of = np.stack([(gp == g).any(-1).sum(-1) for g in range(G)], -1) if G else np.zeros(gp.shape[:1] + (0,))
    seen2 = np.take_along_axis(views_of[:, None, :].repeat(gp.shape[1], 1), np.maximum(gp, 0), axis=-1) >= 2
    true_det = int(((gp >= 0) & seen2).sum())
    return {
        "precision": right / members if members else float("nan"),
        "recall": right / true_det if true_det else float("nan"),
        "grouped": members,
        "true_detections": true_det,
    }


def alone(people, g) -> np.ndarray:
    """HT of person ``g`` alone, from exactly its own detections (the simulator's labels)."""
    F, V, P, J, _ = people.keypoints2d.shape
    mine = people.gt_person == g  # (F, V, P)
    has = mine.any(-1)
    slot = np.argmax(mine, -1)
    fi, vi = np.arange(F)[:, None], np.arange(V)[None, :]
    kp = np.where(has[..., None, None], people.keypoints2d[fi, vi, slot], np.nan)
    cf = np.where(has[..., None], people.confidence[fi, vi, slot], 0.0)
    seen = np.isfinite(people.joints3d_gt[:, g]).all(-1).any(-1)
    res = ppp.triangulate(Predictions(kp[seen], cf[seen], people.rig, people.skeleton, fps=people.fps))
    out = np.full((F, J, 3), np.nan)
    out[seen] = res.poses
    return out


def run_scene(poses, rig, n, noise, seed, F):
    persons = [replace(p, joints3d=p.joints3d[:F]) if p.n_frames > F else p for p in split_people(poses, n)]
    persons = [p.select(slice(0, min(F, p.n_frames))) for p in persons]
    people = simulate_people(persons, rig, noise, seed=seed, params=SceneParams())
    t0 = time.perf_counter()
    tracks, res, info = reconstruct_people(people)
    dt = time.perf_counter() - t0
    groups = associate(people)
    aq = association_quality(people, groups)
    sc = score_people(
        tracks.joints3d,
        tracks.frame_index,
        tracks.extra["person"],
        people.joints3d_gt,
        people.skeleton,
        gt_frame=people.frame_index,
        pred_score=np.asarray(tracks.extra["n_views"], float).mean(1),
    )
    gt = people.joints3d_gt
    per = []
    for g in range(gt.shape[1]):
        A = alone(people, g)
        e_alone = float(np.nanmean(np.linalg.norm(A - gt[:, g], axis=-1)))
        row = sc.persons[g] if g < len(sc.persons) else {}
        per.append({"person": g, "mpjpe_crowd": row.get("mpjpe"), "mpjpe_alone": e_alone, "pcp": row.get("pcp")})
    return {
        "people": n,
        "noise": noise,
        "frames": int(people.n_frames),
        "tracks": int(info["people"]),
        "association": aq,
        "overall": sc.overall,
        "persons": per,
        "seconds": dt,
        "fps": people.n_frames / dt,
    }


def speed(poses, F, repeats=3):
    persons = [p.select(slice(0, F)) for p in split_people(poses, 4)]
    rig = ring_rig(5)
    people = simulate_people(persons, rig, "typical", seed=0)
    reconstruct_people(people)  # warm: kernels, imports, prior
    times, parts = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        _, _, info = reconstruct_people(people)
        times.append(time.perf_counter() - t0)
        parts.append(info["seconds"])
    k = int(np.argsort(times)[len(times) // 2])
    return {
        "frames": int(people.n_frames),
        "people": 4,
        "views": 5,
        "seconds": times[k],
        "fps": people.n_frames / times[k],
        "parts": parts[k],
        "tracks": int(info["people"]),
    }


def demo(data):
    from ppp_toolkit.io.openpose import load_predictions_any
    from ppp_toolkit.io.people import read_openpose_multi

    P = data / "pose2sim-demo"
    dirs = [P / f"openpose-body25b/cam0{i}_json" for i in (1, 2, 3, 4)]
    people = read_openpose_multi(dirs, P / "calibration.toml", fps=60.0)
    tracks, _, info = reconstruct_people(people)
    single = ppp.triangulate(load_predictions_any(dirs, rig=P / "calibration.toml", fps=60.0))
    rows = []
    for tr in info["tracks"]:
        m = tracks.extra["person"] == tr["person"]
        d = np.linalg.norm(tracks.joints3d[m] - single.poses[tracks.frame_index[m]], axis=-1)
        rows.append(
            {
                **tr,
                "median_mm_to_single_person": float(np.nanmedian(d)),
                "pelvis_mm": np.nanmedian(tracks.joints3d[m][:, 0], 0).round(0).tolist(),
            }
        )
    return {"tracks": rows, "people_per_frame": info["people_per_frame"]}


def fmt(x, d=1):
    return "–" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f"{x:.{d}f}"


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--out", default=str(ROOT / "reports"))
    ap.add_argument("--frames", type=int, default=300)
    a = ap.parse_args()
    data, out = Path(a.data), Path(a.out)
    t_start = time.perf_counter()
    poses = import_mocap([data / "cmu-asfamc" / "03"], fps=30.0)
    rigs = {
        "H36M S9": read_h36m_json(data / "cameras" / "h36m-camera-parameters.json", "S9"),
        "Pose2Sim Qualisys": read_rig(data / "pose2sim-demo" / "calibration.toml"),
    }
    scenes = []
    for rname, rig in rigs.items():
        for noise in ("typical", "hard"):
            for n in (2, 3, 5):
                r = run_scene(poses, rig, n, noise, 0, a.frames)
                r["rig"] = rname
                scenes.append(r)
                print(rname, noise, n, round(r["overall"].get("pcp") or float("nan"), 4), flush=True)
    sp = speed(poses, 1000)
    dm = demo(data)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
    ).stdout.strip()
    res = {
        "scenes": scenes,
        "speed": sp,
        "demo": dm,
        "commit": commit,
        "dirty": bool(dirty),
        "seconds": time.perf_counter() - t_start,
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / "people.json").write_text(json.dumps(res, indent=1, default=float))
    L = [
        "# Several people: association, tracking and per-person HT on simulated scenes",
        "",
        f"- command: `python scripts/bench_people.py --frames {a.frames}`; git {commit}{' (uncommitted changes)' if dirty else ''}; "
        f"{platform.python_version()}, {os.cpu_count()} CPU(s); {time.strftime('%Y-%m-%d %H:%M')}; {res['seconds']:.0f} s",
        "- people: CMU 03's trials / segments (`split_people`), one per person, placed by `simulate_people` with its default "
        "scene (`SceneParams()`: circle layout about the rig's look-at point, occlusion by nearer skeletons, 2 % missed "
        "people, 2 % ghosts, 2 % partial people, shuffled lists); seed 0; every association/tracking parameter at its "
        "default (chosen a priori, not tuned on these scenes)",
        "- association precision / recall: of the detections grouped, the share that belong to their group's person; of "
        "the true detections of people seen in at least 2 views of the frame, the share grouped with their own person "
        "(the simulator's `gt_person`)",
        "- PCP: average over people of the share of correct limbs (mean rule: mean endpoint error <= 0.5 x limb length; "
        "strict: both endpoints); AP / recall at 50 / 100 mm MPJPE; MPJPE per person over the matched frames",
        "- `alone`: the same person's detections (the simulator's labels: no association needed) through single-person HT; "
        "`crowd - alone` is the cost of having to find the person",
        "",
        "## 1. Scenes",
        "",
        "| rig | noise | people | frames | tracks | assoc. precision % | assoc. recall % | ID switches | PCP % | PCP strict % | AP@50 | AP@100 | recall@100 | FP / frame | MPJPE crowd (mm) | MPJPE alone (mm) | f/s |",
        "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for s in scenes:
        o = s["overall"]
        crowd = np.nanmean([p["mpjpe_crowd"] for p in s["persons"] if p["mpjpe_crowd"] is not None])
        alone_ = np.nanmean([p["mpjpe_alone"] for p in s["persons"]])
        L.append(
            f"| {s['rig']} | {s['noise']} | {s['people']} | {s['frames']} | {s['tracks']} | {fmt(100 * s['association']['precision'], 2)} | "
            f"{fmt(100 * s['association']['recall'], 2)} | {o.get('id_switches')} | {fmt(100 * (o.get('pcp') or np.nan), 2)} | "
            f"{fmt(100 * (o.get('pcp_strict') or np.nan), 2)} | {fmt(o.get('ap@50'), 3)} | {fmt(o.get('ap@100'), 3)} | "
            f"{fmt(o.get('recall@100'), 3)} | {fmt(o.get('fp_per_frame'), 3)} | {fmt(crowd)} | {fmt(alone_)} | {s['fps']:,.0f} |"
        )
    L += [
        "",
        "## 2. Speed: 4 people in 5 cameras",
        "",
        f"{sp['frames']} frames, a 5-camera ring rig, typical errors, warm (kernels loaded, prior read), median of 3: "
        f"**{sp['fps']:,.0f} frames/s** end to end ({sp['seconds']:.2f} s: association {sp['parts']['association']:.2f} s, "
        f"tracking {sp['parts']['tracking']:.2f} s, per-person HT {sp['parts']['triangulation']:.2f} s); {sp['tracks']} tracks.",
        "",
        "## 3. The Pose2Sim demo (real OpenPose BODY_25B, 4 cameras, 100 frames)",
        "",
        "| track | frames | mean views | mean reprojection px | median distance to the single-person result (mm) | median pelvis (mm) |",
        "| ---: | ---: | ---: | ---: | ---: | --- |",
    ]
    for r in dm["tracks"]:
        L.append(
            f"| {r['person']} | {r['frames']} | {r['mean_views']:.2f} | {r['mean_reproj_px']:.2f} | {r['median_mm_to_single_person']:.1f} | {r['pelvis_mm']} |"
        )
    L += [
        "",
        "The subject's track is today's single-person result (median distance above); the second person, static in "
        "cam_01 and cam_02, is its own track metres away and never joins the subject's.",
        "",
    ]
    (out / "people.md").write_text("\n".join(L))
    print("wrote", out / "people.md")


if __name__ == "__main__":
    main()
