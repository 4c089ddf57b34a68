#!/usr/bin/env python
"""Real-data check on the Pose2Sim demo: our LT / AT / HT against Pose2Sim's own triangulation.

Writes ``reports/pose2sim_demo.md``, ``reports/pose2sim_demo.json`` and a few PNGs.

    /work/venv/bin/python scripts/bench_pose2sim.py [--data ../shared/data] [--out reports]

Steps
1. read the 4 OpenPose BODY_25B folders + calibration.toml twice: ``native`` (25 joints,
   for the direct comparison) and ``h36m17`` (for HT: the prior is h36m17), with the
   likelihood threshold Pose2Sim's demo uses (0.3);
2. triangulate with LT, AT, HT (``ppp_toolkit.triangulation.triangulate``);
3. read Pose2Sim's TRC (y-up: TRC X, Y, Z = world Y, Z, X; mapped back to the z-up
   calibration world) and compare per joint (median distance, mm) on the joints both have;
4. re-implement Pose2Sim's per-joint camera-exclusion rule (drop cameras while the mean
   reprojection error is above 15 px) on top of AT, to explain where AT and Pose2Sim differ;
5. per-camera reprojection error (px) and, when the scoring helper's metrics are present,
   the self-referenced PPP of every method.
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppp_toolkit.io.export import YUP_TO_ZUP, read_trc  # noqa: E402
from ppp_toolkit.io.openpose import load_layout, read_openpose  # noqa: E402
from ppp_toolkit.priors.canonical import estimate_up  # noqa: E402
from ppp_toolkit.triangulation import dlt as D  # noqa: E402
from ppp_toolkit.triangulation import triangulate  # noqa: E402

LIKELIHOOD = 0.3  # Pose2Sim demo Config.toml: likelihood_threshold_triangulation
P2S_THRESHOLD_PX = 15.0  # Pose2Sim demo Config.toml: reproj_error_threshold_triangulation


def med(a, axis=None):
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            return np.nanmedian(a, axis=axis)


def r1(x):
    return None if x is None or not np.isfinite(x) else round(float(x), 1)


def pose2sim_rule(preds, threshold=P2S_THRESHOLD_PX, min_cams=2):
    """AT with Pose2Sim's camera exclusion, vectorised over frames and joints.

    For nb_off = 0, 1, ...: every subset with nb_off cameras removed is triangulated (AT);
    the subset with the smallest mean reprojection error (px, over its cameras) is kept;
    stop as soon as that error is <= ``threshold``.  Points still above it become NaN
    (Pose2Sim then interpolates short gaps).  Returns ``X (F, J, 3)`` mm, ``n_off (F, J)``.
    """
    rig = preds.rig.in_units("mm")
    K = np.stack([c.K for c in rig.cameras])
    R = np.stack([c.R for c in rig.cameras])
    t = np.stack([c.t for c in rig.cameras])
    basis = D.camera_basis(R, t)
    uv = rig.undistort(preds.keypoints2d)
    xn = D.normalize_points(uv, K, None)
    F, V, J, _ = xn.shape
    w0 = np.where(np.isfinite(xn).all(-1), preds.confidence, 0.0)
    best_X = np.full((F, J, 3), np.nan)
    best_e = np.full((F, J), np.inf)
    n_off = np.full((F, J), -1)
    done = np.zeros((F, J), bool)
    for off in range(0, V - min_cams + 1):
        lvl_X = np.full((F, J, 3), np.nan)
        lvl_e = np.full((F, J), np.inf)
        for drop in itertools.combinations(range(V), off):
            w = w0.copy()
            w[:, list(drop)] = 0.0
            if ((w > 0).sum(1) < min_cams).all():
                continue
            X, n = D.dlt(xn, w, basis)
            r, _ = D.residuals(X, xn, R, t)
            e = D.reprojection_error_px(r, K)
            e = np.where(w > 0, e, np.nan)
            with np.errstate(all="ignore"):
                import warnings

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    me = np.nanmean(e, axis=1)
            me = np.where((n >= min_cams) & np.isfinite(me), me, np.inf)
            better = me < lvl_e
            lvl_X[better] = X[better]
            lvl_e[better] = me[better]
        take = ~done & (lvl_e < best_e)
        best_X[take] = lvl_X[take]
        best_e[take] = lvl_e[take]
        n_off[take] = off
        done |= best_e <= threshold
    best_X[~done] = np.nan
    return best_X, n_off


def per_camera_reproj(res, names):
    e = res.reproj_error
    return {n: {"median_px": r1(med(e[:, v])), "mean_px": r1(np.nanmean(e[:, v]))} for v, n in enumerate(names)}


PPP_R = (0.05, 0.1, 0.15, 0.2, 0.25, 0.3)


def self_ppp(poses, skeleton, fps):
    """Self-referenced PPP@R (scoring helper's metrics, default prior), or (None, reason)."""
    try:
        from ppp_toolkit.metrics.report import Params, evaluate, summarize
        from ppp_toolkit.priors.bundle import load_prior
        from ppp_toolkit.priors.plausibility import PlausibilityPrior

        plaus = PlausibilityPrior.from_bundle(load_prior(None))
    except Exception as e:  # metrics or the prior's occupancy not there yet
        return None, f"self-referenced PPP unavailable ({type(e).__name__}: {e})"
    fm = evaluate(poses, skeleton, prior=plaus, params=Params(R=PPP_R, bone_reference="self"))
    ov = summarize(fm).to_dict()["overall"]
    out = {f"ppp@{r:g}": ov.get(f"ppp@{r:g}") for r in PPP_R}
    out.update({f"ppp_bones@{r:g}": ov.get(f"ppp_bones@{r:g}") for r in PPP_R})
    out["ppp_angles"] = ov.get("ppp_angles")
    out["plausible@0.2"] = fm.ppp[0.2].plausible.astype(int).tolist()
    return out, None


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--out", default=str(ROOT / "reports"))
    ap.add_argument("--no-plots", action="store_true")
    a = ap.parse_args(argv)
    demo = Path(a.data) / "pose2sim-demo"
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    dirs = [demo / "openpose-body25b"]
    calib = demo / "calibration.toml"
    report = {"data": str(demo), "likelihood_threshold": LIKELIHOOD, "pose2sim_threshold_px": P2S_THRESHOLD_PX}

    t0 = time.perf_counter()
    nat, info_n = read_openpose(dirs, calib, "body25b", "native", LIKELIHOOD, fps=60)
    t_read = time.perf_counter() - t0
    h36, info_h = read_openpose(dirs, calib, "body25b", "h36m17", LIKELIHOOD, fps=60)
    nat0, info_0 = read_openpose(dirs, calib, "body25b", "native", 0.0, fps=60)
    sel = info_n["person_selection"]
    report["reading"] = {
        "seconds_native": round(t_read, 3),
        "frames": info_n["frames"],
        "files": info_n["files_read"],
        "missing_files": info_n["missing_files"],
        "person_selection": {k: v for k, v in sel.items() if k != "params"},
        "person_selection_at_0": {k: v for k, v in info_0["person_selection"].items() if k != "params"},
        "not_first_at_0": [
            [int(f), nat0.rig.names[int(v)]] for f, v in zip(*np.nonzero(nat0.extra["person_index"] > 0))
        ],
        "detected_fraction_at_0.3": round(info_n["detected_fraction"], 4),
        "detected_fraction_at_0": round(info_0["detected_fraction"], 4),
    }
    cams = nat.rig.names

    peer = read_trc(demo / "peer-output" / "pose2sim-triangulation.trc")
    P = peer.in_mm()[..., YUP_TO_ZUP]  # back to the calibration's z-up world
    if not np.array_equal(peer.frame, np.arange(1, 101)) or len(nat.frame_index) != 100:
        raise SystemExit("unexpected frame numbering in the peer TRC or the JSON folders")
    markers = peer.markers
    jn = nat.skeleton.joint_names
    idx = [jn.index(m) for m in markers]

    # ---------------------------------------------------------------- native: LT, AT vs Pose2Sim
    res = {}
    for m in ("lt", "at"):
        res[m] = triangulate(nat, method=m)
    res["at-metric"] = triangulate(nat, method="at", normalization="metric")  # Pose2Sim's rows: plain weighted DLT
    Xp2s, n_off = pose2sim_rule(nat)
    native_cmp = {}
    dist = {}
    for name, X in (
        ("lt", res["lt"].poses),
        ("at", res["at"].poses),
        ("at-metric", res["at-metric"].poses),
        ("at+pose2sim-rule", Xp2s),
    ):
        d = np.linalg.norm(X[:, idx] - P, axis=-1)  # (F, M)
        dist[name] = d
        native_cmp[name] = {mk: r1(med(d[:, i])) for i, mk in enumerate(markers)}
        native_cmp[name]["_all_joints_median"] = r1(med(d))
    excl = {mk: round(float((n_off[:, jn.index(mk)] > 0).mean() * 100), 1) for mk in markers}
    report["native"] = {
        "markers": markers,
        "median_distance_mm": native_cmp,
        "frames_pct_where_rule_dropped_a_camera": excl,
        "reprojection_per_camera": {m: per_camera_reproj(res[m], cams) for m in ("lt", "at", "at-metric")},
        "mean_reprojection_px_per_joint_at": {
            jn[j]: r1(np.nanmean(res["at"].reproj_error[:, :, j])) for j in range(len(jn))
        },
        "p90_distance_mm": {
            name: {mk: r1(np.nanpercentile(dist[name][:, i], 90)) for i, mk in enumerate(markers)} for name in dist
        },
    }
    # per-camera error of Pose2Sim's own points against our 2D detections (same undistortion)
    Pfull = np.full((100, len(jn), 3), np.nan)
    Pfull[:, idx] = P
    rig_mm = nat.rig.in_units("mm")
    proj = rig_mm.project(Pfull)
    e_p2s = np.linalg.norm(proj - nat.keypoints2d, axis=-1)
    report["native"]["reprojection_per_camera"]["pose2sim"] = {
        n: {"median_px": r1(med(e_p2s[:, v])), "mean_px": r1(np.nanmean(e_p2s[:, v]))} for v, n in enumerate(cams)
    }

    # ---------------------------------------------------------------- h36m17: LT, AT, HT
    hres = {m: triangulate(h36, method=m) for m in ("lt", "at", "ht")}
    hsk = h36.skeleton
    ref, ref_def = {}, {}
    lay = load_layout("body25b")
    for j, name in enumerate(hsk.joint_names):
        # the first definition of the layout whose keypoints Pose2Sim triangulated (it has no eyes/ears)
        for w in lay.targets["h36m17"][j]:
            sup = np.nonzero(w)[0]
            if all(lay.keypoints[k] in markers for k in sup):
                ref[name] = sum(w[k] * P[:, markers.index(lay.keypoints[k])] for k in sup)
                ref_def[name] = " + ".join(f"{w[k]:.3g} {lay.keypoints[k]}" for k in sup)
                break
    Ref = np.stack([ref[n] for n in hsk.joint_names], axis=1)
    h_cmp = {}
    for m, r in hres.items():
        d = np.linalg.norm(r.poses - Ref, axis=-1)
        h_cmp[m] = {n: r1(med(d[:, j])) for j, n in enumerate(hsk.joint_names)}
        h_cmp[m]["_all_joints_median"] = r1(med(d))
    report["h36m17"] = {
        "reference": ref_def,
        "median_distance_mm": h_cmp,
        "reprojection_per_camera": {m: per_camera_reproj(r, cams) for m, r in hres.items()},
        "ht_params": {
            k: v
            for k, v in hres["ht"].params.items()
            if k in ("up", "up_source", "lambdas", "hops", "dims", "rooting", "robust")
        },
        "pose_based_up": [round(float(a), 3) for a in estimate_up(hres["at"].poses, hsk)],
        "ht_summary": {
            k: hres["ht"].summary.get(k) for k in ("filled_joints", "nan_joints", "borrowed_yaw_frames", "seconds")
        },
        "ht_minus_at_median_mm": r1(med(np.linalg.norm(hres["ht"].poses - hres["at"].poses, axis=-1))),
    }
    # HT with the world's true up (+z) instead of the estimate
    ht_z = triangulate(h36, method="ht", up=(0.0, 0.0, 1.0))
    d = np.linalg.norm(ht_z.poses - Ref, axis=-1)
    h_cmp["ht (up=+z)"] = {n: r1(med(d[:, j])) for j, n in enumerate(hsk.joint_names)}
    h_cmp["ht (up=+z)"]["_all_joints_median"] = r1(med(d))
    report["h36m17"]["reprojection_per_camera"]["ht (up=+z)"] = per_camera_reproj(ht_z, cams)
    report["h36m17"]["ht_up_z_minus_at_median_mm"] = r1(med(np.linalg.norm(ht_z.poses - hres["at"].poses, axis=-1)))
    ht_s = triangulate(h36, method="ht", up=(0.0, 0.0, 1.0), lambdas=[0.1 * x for x in hres["ht"].params["lambdas"]])
    d = np.linalg.norm(ht_s.poses - Ref, axis=-1)
    h_cmp["ht (up=+z, λ/10)"] = {n: r1(med(d[:, j])) for j, n in enumerate(hsk.joint_names)}
    h_cmp["ht (up=+z, λ/10)"]["_all_joints_median"] = r1(med(d))
    report["h36m17"]["reprojection_per_camera"]["ht (up=+z, λ/10)"] = per_camera_reproj(ht_s, cams)
    hres_all = dict(hres, **{"ht (up=+z)": ht_z, "ht (up=+z, λ/10)": ht_s})

    # coco17 / body25-style approximations checked against BODY_25B's own points (same detections)
    from ppp_toolkit.types import Predictions

    approx = {}
    for lname in ("coco17",):
        L = load_layout(lname)
        kidx = [jn.index(k) for k in L.keypoints]
        k2, c2 = L.map(nat.keypoints2d[:, :, kidx], nat.confidence[:, :, kidx], "h36m17", view_axis=1)
        pr = Predictions(k2, c2, nat.rig, hsk, fps=60.0)
        X = triangulate(pr, method="at").poses
        d = np.linalg.norm(X - hres["at"].poses, axis=-1)
        approx[lname] = {n: r1(med(d[:, j])) for j, n in enumerate(hsk.joint_names)}
        # the alternative: triangulate the layout's native joints, then map in 3D
        pn = Predictions(nat.keypoints2d[:, :, kidx], nat.confidence[:, :, kidx], nat.rig, L.native, fps=60.0)
        X3 = L.map3d(triangulate(pn, method="at").poses, "h36m17")
        d = np.linalg.norm(X3 - hres["at"].poses, axis=-1)
        approx[lname + " (native AT, mapped in 3D)"] = {n: r1(med(d[:, j])) for j, n in enumerate(hsk.joint_names)}
    report["h36m17"]["layout_approximation_vs_body25b_at_mm"] = approx

    # bone lengths (median, mm) of each method vs Pose2Sim-derived
    bl = {}
    for m, r in list(hres_all.items()) + [("pose2sim-derived", None)]:
        X = Ref if r is None else r.poses
        L = np.linalg.norm(X[:, hsk.bones[:, 1]] - X[:, hsk.bones[:, 0]], axis=-1)
        bl[m] = {hsk.bone_names[b]: r1(med(L[:, b])) for b in range(hsk.n_bones)}
        bl[m + "_std"] = {hsk.bone_names[b]: r1(np.nanstd(L[:, b])) for b in range(hsk.n_bones)}
    report["h36m17"]["bone_length_median_mm"] = {k: v for k, v in bl.items() if not k.endswith("_std")}
    report["h36m17"]["bone_length_std_mm"] = {k[:-4]: v for k, v in bl.items() if k.endswith("_std")}

    # ---------------------------------------------------------------- PPP (scoring helper)
    ppp = {}
    reason = None
    for m, r in hres_all.items():
        v, reason = self_ppp(r.poses, hsk, 60.0)
        if v is None:
            break
        ppp[m] = v
    report["self_referenced_ppp"] = ppp if ppp else None
    report["self_referenced_ppp_note"] = reason

    # ---------------------------------------------------------------- pictures
    pngs = []
    if not a.no_plots:
        from ppp_toolkit import plot as pl

        names = markers
        vals = {k: [native_cmp[k][mk] for mk in names] for k in ("lt", "at", "at-metric", "at+pose2sim-rule")}
        pngs.append(
            pl.plot_joint_errors(
                names,
                vals,
                out / "pose2sim_demo_joint_distance.png",
                ylabel="median distance to Pose2Sim (mm)",
                title="Pose2Sim demo, BODY_25B native joints: ours vs Pose2Sim's triangulation",
            )
        )
        f = 50
        proj_at = rig_mm.project(res["at"].poses)
        pngs.append(
            pl.plot_reprojection(
                nat.keypoints2d,
                proj_at,
                nat.skeleton,
                out / "pose2sim_demo_reprojection.png",
                frame=f,
                camera_names=cams,
                image_sizes=np.stack([c.image_size for c in nat.rig.cameras]),
                title=f"Pose2Sim demo, frame {f}: OpenPose BODY_25B (dots) and AT reprojected (orange)",
            )
        )
        if ppp:
            curves = [
                (m, list(PPP_R), [ppp[m][f"ppp@{r:g}"] for r in PPP_R], "relative bone-length tolerance") for m in ppp
            ]
            pngs.append(
                pl.plot_ppp_curves(
                    curves,
                    out / "pose2sim_demo_ppp_curves.png",
                    title="Pose2Sim demo: self-referenced PPP@R (h36m17, default prior)",
                )
            )
        plaus = None
        if ppp and isinstance(ppp.get("ht"), dict) and "plausible@0.2" in ppp["ht"]:
            plaus = np.asarray(ppp["ht"]["plausible@0.2"], float)
        pngs.append(
            pl.plot_skeletons_3d(
                hres["ht"].poses,
                hsk,
                np.arange(0, 100, 20),
                out / "pose2sim_demo_ht_skeletons.png",
                plausible=plaus,
                units="mm",
                up=(0.0, 0.0, 1.0),
                title="Pose2Sim demo: HT (h36m17) 3D poses",
            )
        )
    report["pngs"] = [p.name for p in pngs]
    report["command"] = "python scripts/bench_pose2sim.py"
    (out / "pose2sim_demo.json").write_text(json.dumps(report, indent=1, default=float))
    (out / "pose2sim_demo.md").write_text(markdown(report))
    print(f"wrote {out / 'pose2sim_demo.md'}, {out / 'pose2sim_demo.json'} and {len(pngs)} PNGs")


def markdown(r):
    n = r["native"]
    h = r["h36m17"]
    s = r["reading"]["person_selection"]
    L = []
    L.append("# Pose2Sim demo: our triangulation vs Pose2Sim's\n")
    L.append(
        "Generated by `python scripts/bench_pose2sim.py` (data: `$PPP_DATA/pose2sim-demo`, 4 cameras, "
        f"{r['reading']['frames']} frames at 60 fps, OpenPose BODY_25B).  Likelihood threshold "
        f"{r['likelihood_threshold']} (Pose2Sim's demo setting).  Numbers: `reports/pose2sim_demo.json`.\n"
    )
    L.append("## Reading\n")
    L.append(
        f"- {r['reading']['files']} JSON files, {r['reading']['missing_files']} missing; read in "
        f"{r['reading']['seconds_native']} s."
    )
    L.append(
        f"- People: {s['frames_needing_choice']} of {s['frames']} frames needed a choice (cam_01 and cam_02 always "
        f"see a second, static person; up to {s['max_people_in_a_view']} people in one view).  The chosen person "
        f"was not the first listed in {s['frames_choice_not_first']} frame(s) ({s['views_choice_not_first']} view(s)); "
        f"without the likelihood threshold in {r['reading']['person_selection_at_0']['frames_choice_not_first']} "
        f"(frame, view: {r['reading']['not_first_at_0']}; OpenPose split the body into an upper and a lower partial "
        "person there and the better-fitting part was kept)."
    )
    L.append(
        f"- Joints detected (score > 0.3): {100 * r['reading']['detected_fraction_at_0.3']:.1f} % "
        f"(score > 0: {100 * r['reading']['detected_fraction_at_0']:.1f} %).\n"
    )
    L.append("## Native BODY_25B joints vs Pose2Sim (median distance, mm)\n")
    L.append(
        "Pose2Sim's TRC is y-up (its `zup2yup`: TRC X, Y, Z = world Y, Z, X); it was rotated back to the "
        "calibration's z-up world before comparing.  `at+pose2sim-rule` = AT with Pose2Sim's camera exclusion "
        f"re-implemented (drop cameras while the mean reprojection error > {r['pose2sim_threshold_px']:g} px); "
        "`dropped %` = frames where that rule removed at least one camera for the joint.  `AT` is the toolkit's "
        "default (rows normalised to angular errors); `AT metric` keeps the plain confidence-weighted DLT rows, "
        "as Pose2Sim does.\n"
    )
    L.append("| joint | LT | AT | AT metric | AT + Pose2Sim rule | dropped % | AT mean reproj (px) |")
    L.append("|---|---|---|---|---|---|---|")
    md = n["median_distance_mm"]
    for mk in n["markers"] + ["_all_joints_median"]:
        lab = "**all**" if mk.startswith("_") else mk
        L.append(
            f"| {lab} | {md['lt'][mk]} | {md['at'][mk]} | {md['at-metric'][mk]} | {md['at+pose2sim-rule'][mk]} | "
            f"{n['frames_pct_where_rule_dropped_a_camera'].get(mk, '')} | {n['mean_reprojection_px_per_joint_at'].get(mk, '')} |"
        )
    L.append("")
    md = n["median_distance_mm"]
    dr = n["frames_pct_where_rule_dropped_a_camera"]
    far = [m for m in n["markers"] if (md["at-metric"][m] or 0) > 10]
    L.append(
        "**Why some joints differ.**  Where Pose2Sim keeps every camera, our AT with the same plain weighted "
        f"DLT rows (`AT metric`) lands within ~1 mm of it.  The joints more than 1 cm away ({', '.join(far)}) are "
        "those with a large reprojection error (mean 15-20 px), where Pose2Sim's rule removes the worst camera "
        f"in many frames (e.g. RHip {dr['RHip']} %, LHip {dr['LHip']} %, LKnee {dr['LKnee']} % of frames): with that "
        f"rule re-implemented on top of AT every joint agrees within {max(md['at+pose2sim-rule'][m] for m in n['markers'])} mm "
        "(median).  The large errors come from cam_01 and cam_03, which see the hips, knees and shoulders from "
        "opposite sides (detector ambiguity at the body outline), not from occlusion by the second person: that "
        "person is static at the image border and is never chosen in cam_01 / cam_02.  The toolkit's default AT "
        "normalises rows to angular errors (`AT`), which moves some joints by a few mm more.  LT (no confidence) "
        "differs most at the feet and wrists, where the detector's scores vary most between views.\n"
    )
    L.append("## Reprojection error per camera (px; native joints, against our 2D detections)\n")
    rp = n["reprojection_per_camera"]
    cams = list(rp["lt"])
    L.append("| method | " + " | ".join(f"{c} median / mean" for c in cams) + " |")
    L.append("|---|" + "---|" * len(cams))
    for m in ("lt", "at", "at-metric", "pose2sim"):
        L.append(f"| {m} | " + " | ".join(f"{rp[m][c]['median_px']} / {rp[m][c]['mean_px']}" for c in cams) + " |")
    L.append("")
    L.append("## h36m17 (derived joints) with LT, AT and HT\n")
    L.append(
        "Reference = Pose2Sim's markers combined with the same BODY_25B -> h36m17 definitions as ours "
        "(`reports/pose2sim_demo.json` -> `h36m17.reference`): "
        + "; ".join(f"{k} = {v}" for k, v in h["reference"].items() if "+" in v)
        + ".\n"
    )
    hd = h["median_distance_mm"]
    ms = list(hd)
    L.append("| joint | " + " | ".join(m.upper() if m in ("lt", "at", "ht") else m for m in ms) + " |")
    L.append("|---|" + "---|" * len(ms))
    for j in list(hd["lt"]):
        L.append(f"| {j if j != '_all_joints_median' else '**all**'} | " + " | ".join(str(hd[m][j]) for m in ms) + " |")
    L.append("")
    L.append("Reprojection error per camera (px, median / mean over the 17 h36m17 joints):\n")
    L.append("| method | " + " | ".join(cams) + " |")
    L.append("|---|" + "---|" * len(cams))
    for m, rr in h["reprojection_per_camera"].items():
        L.append(f"| {m} | " + " | ".join(f"{rr[c]['median_px']} / {rr[c]['mean_px']}" for c in cams) + " |")
    L.append("")
    src = {"rig": "from the cameras", "poses": "estimated from AT", "given": "given"}.get(
        h["ht_params"].get("up_source"), "estimated from AT"
    )
    L.append(
        f"HT: up vector {src} = {[round(x, 3) for x in h['ht_params'].get('up', [])]} (the calibration world is "
        f"z-up); λ = {h['ht_params'].get('lambdas')} (hops {h['ht_params'].get('hops')}); median |HT - AT| = "
        f"{h['ht_minus_at_median_mm']} mm (with up = +z: {h['ht_up_z_minus_at_median_mm']} mm).  `λ/10` = the prior's "
        "λ divided by 10.\n"
    )
    B = h["bone_length_median_mm"]
    up = h.get("pose_based_up") or h["ht_params"].get("up", [0, 0, 1])
    ang = float(np.degrees(np.arccos(np.clip(up[2] / np.linalg.norm(up), -1, 1))))
    hz, hs = "ht (up=+z)", "ht (up=+z, λ/10)"
    spp = r["self_referenced_ppp"] or {}
    pp = lambda m: "-" if m not in spp else f"{100 * spp[m]['ppp@0.2']:.0f} %"
    L.append(
        "**HT on this recording (for the triangulation owner).**  (1) The up vector estimated from the AT poses "
        f"(median thorax - pelvis direction) is {ang:.0f}° off the world's +z here: the subject leans while balancing, "
        "and the estimate is only snapped to an axis within 20°.  The cameras give +z directly (mean image-up "
        "direction `-R[1]`), and HT now takes its up from them by default (`up_source` = "
        f"{h['ht_params'].get('up_source')}), so `ht` and `ht (up=+z)` coincide.  (2) Even with "
        f"up = +z, HT ends {h['ht_up_z_minus_at_median_mm']} mm (median) from AT, raises the reprojection error and "
        f"lowers the self-referenced PPP@0.2 (AT {pp('at')}, HT {pp('ht')}, HT up=+z {pp(hz)}, HT λ/10 {pp(hs)}): the "
        "CMU-fitted prior pulls the detector's skeleton towards CMU proportions (AT -> HT up=+z: "
        + ", ".join(
            f"{b} {B['at'][b]:.0f} -> {B[hz][b]:.0f} mm"
            for b in ("pelvis-spine", "spine-thorax", "thorax-neck", "r_elbow-r_wrist")
        )
        + ").  Detector hips and shoulders are not mocap joint centres; λ/10 brings HT to "
        f"{hd[hs]['_all_joints_median']} mm of Pose2Sim but still lowers PPP, so HT needs a prior fitted on "
        "detector-style keypoints (or re-tuned λ) before it helps on real detections.\n"
    )
    bl = h["bone_length_median_mm"]
    L.append("Bone lengths (median, mm):\n")
    L.append("| bone | " + " | ".join(bl) + " |")
    L.append("|---|" + "---|" * len(bl))
    for b in bl["lt"]:
        L.append(f"| {b} | " + " | ".join(str(bl[m][b]) for m in bl) + " |")
    L.append("")
    ap = h["layout_approximation_vs_body25b_at_mm"]
    L.append(
        "How good are the ear-based neck/head of layouts without UpperNeck/HeadTop?  The `coco17` layout applied to "
        "the first 17 BODY_25B keypoints of the same detections, AT; median distance (mm) to the body25b->h36m17 AT "
        "joints (joints not listed agree within 0.1 mm).  `2D` = mapped in 2D before triangulation (what `ppp convert "
        "--keypoints coco17` does); `3D` = triangulate `--skeleton native`, then `KeypointLayout.map3d`.\n"
    )
    keys = list(ap)
    joints = [j for j in ap[keys[0]] if any((ap[k][j] or 0) > 0.1 for k in keys)]
    L.append("| joint | " + " | ".join("2D" if "3D" not in k else "3D" for k in keys) + " |")
    L.append("|---|" + "---|" * len(keys))
    for j in joints:
        L.append(f"| {j} | " + " | ".join(str(ap[k][j]) for k in keys) + " |")
    L.append("")
    L.append("## Self-referenced PPP\n")
    if r["self_referenced_ppp"]:
        sp = r["self_referenced_ppp"]
        ms = list(sp)
        keys = [k for k in sp[ms[0]] if not k.startswith("plausible")]
        L.append(
            "Bone lengths referenced to each method's own median (no ground truth), joint angles against the "
            "default prior's occupancy (h36m17), in %:\n"
        )
        L.append("| method | " + " | ".join(keys) + " |")
        L.append("|---|" + "---|" * len(keys))
        for m in ms:
            L.append(
                f"| {m} | " + " | ".join("-" if sp[m][k] is None else f"{100 * sp[m][k]:.1f}" for k in keys) + " |"
            )
        L.append("")
    else:
        L.append(f"Not computed: {r['self_referenced_ppp_note']}.\n")
    L.append("## Pictures\n")
    for p in r["pngs"]:
        L.append(f"![{p}]({p})")
    return "\n".join(L) + "\n"


if __name__ == "__main__":
    main()
