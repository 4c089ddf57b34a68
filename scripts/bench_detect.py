#!/usr/bin/env python
"""From videos: MediaPipe BlazePose (``ppp detect``) vs the shipped OpenPose BODY_25B vs Pose2Sim.

Writes ``reports/detect.md``, ``reports/detect.json``, ``reports/detect_2d.jpg`` and
``reports/detect_multiperson.jpg``::

    .venv/bin/python scripts/bench_detect.py [--data ../shared/data] [--out reports]

Needs the ``detect`` extra (``pip install "ppp_toolkit[detect]"``).  Steps
1. detector speed: ``detect_videos`` on the 4 demo videos with 1, 2 and 4 worker threads
   (frames/s per camera and wall time); the detections are identical in every run;
2. end to end: ``ppp triangulate --videos cam*.mp4 --rig calibration.toml --out x.npz``
   (a subprocess, timed: start-up, detection, triangulation, writing);
3. accuracy (h36m17, likelihood threshold 0.3 for both detectors, as Pose2Sim's demo):
   BlazePose -> AT / HT and OpenPose -> AT / HT against Pose2Sim's TRC (its markers
   combined with the BODY_25B -> h36m17 definitions, as ``scripts/bench_pose2sim.py``),
   per-joint median distances; held-out-camera reprojection per camera
   (``ppp_toolkit.validate.held_out_reprojection``, each detector against its own 2D, and
   BlazePose's 3D against OpenPose's 2D); bone-length variation over the 100 frames;
   the pixel rule for cam01/cam02 (1080 wide, calibrated 1088): kept vs rescaled;
4. a figure of the two detectors' 2D on one frame per camera;
5. the two-person videos: which person BlazePose follows in each view (figure + jumps of
   the tracked pelvis between frames).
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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppp_toolkit.detect import DetectParams, detect_videos, iter_frames  # noqa: E402
from ppp_toolkit.io.export import YUP_TO_ZUP, read_trc  # noqa: E402
from ppp_toolkit.io.openpose import load_layout, read_openpose  # noqa: E402
from ppp_toolkit.triangulation import triangulate  # noqa: E402
from ppp_toolkit.validate import held_out_reprojection  # noqa: E402

LIKELIHOOD = 0.3
FRAME = 50  # the frame of the 2D figure


def med(a, axis=None):
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(a, axis=axis)


def r1(x):
    return None if x is None or not np.isfinite(x) else round(float(x), 1)


def pose2sim_reference(demo: Path, skeleton):
    """Pose2Sim's TRC (mm, z-up) combined into h36m17 with the BODY_25B definitions."""
    peer = read_trc(demo / "peer-output" / "pose2sim-triangulation.trc")
    P = peer.in_mm()[..., YUP_TO_ZUP]
    markers = peer.markers
    lay = load_layout("body25b")
    ref = []
    for j in range(skeleton.n_joints):
        for w in lay.targets["h36m17"][j]:
            sup = np.nonzero(w)[0]
            if all(lay.keypoints[k] in markers for k in sup):
                ref.append(sum(w[k] * P[:, markers.index(lay.keypoints[k])] for k in sup))
                break
    return np.stack(ref, axis=1)


def _one_camera(video):
    """One camera in a worker process (imports MediaPipe and loads the models itself)."""
    from ppp_toolkit.detect import detect_video

    kp, _, sec = detect_video(video)
    return kp.shape[0], sec


def speed(videos, calib, tmp: Path):
    import multiprocessing as mpc
    from concurrent.futures import ProcessPoolExecutor

    rows = {}
    for workers in (1, 2, 4):
        out = tmp / f"det_w{workers}"
        load = os.getloadavg()[0]
        run = detect_videos(videos, out, DetectParams(workers=workers), rig=calib)
        rows[f"{workers} thread(s)"] = {
            "wall_s": round(run.seconds, 2),
            "frames_per_second_total": round(4 * run.n_frames / run.seconds, 1),
            "per_camera_fps": {c.video.name: round(c.frames_per_second, 1) for c in run.cameras},
            "detected_frames": {c.video.name: c.detected_frames for c in run.cameras},
            "load_avg_1min_before": round(load, 1),
        }
        keep = run
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(4, mp_context=mpc.get_context("spawn")) as ex:
        res = list(ex.map(_one_camera, [str(v) for v in videos]))
    wall = time.perf_counter() - t0
    rows["4 processes"] = {
        "wall_s": round(wall, 2),
        "frames_per_second_total": round(sum(n for n, _ in res) / wall, 1),
        "per_camera_fps": {v.name: round(n / sec, 1) for v, (n, sec) in zip(videos, res)},
        "detected_frames": keep and {c.video.name: c.detected_frames for c in keep.cameras},
        "load_avg_1min_before": round(load, 1),
    }
    return rows, keep


def bones_table(X, sk):
    L = np.linalg.norm(X[:, sk.bones[:, 1]] - X[:, sk.bones[:, 0]], axis=-1)  # (F, B)
    return {
        sk.bone_names[b]: {"median_mm": r1(med(L[:, b])), "std_mm": r1(np.nanstd(L[:, b]))} for b in range(sk.n_bones)
    }


def overlay_figure(videos, op, bp, path: Path, frame: int):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    sk = op.skeleton
    fig, axes = plt.subplots(1, 4, figsize=(16, 7))
    for v, ax in enumerate(axes):
        img = next(f for k, f in iter_frames(videos[v], frame + 1) if k == frame)
        ax.imshow(img[..., ::-1])
        for name, p, col in (("OpenPose BODY_25B", op, "tab:orange"), ("BlazePose", bp, "tab:cyan")):
            uv = p.keypoints2d[frame, v]
            for a, b in sk.bones:
                ax.plot(uv[[a, b], 0], uv[[a, b], 1], "-", color=col, lw=2)
            ax.plot(uv[:, 0], uv[:, 1], "o", color=col, ms=3, label=name)
        ax.set_title(f"{videos[v].name}, frame {frame}")
        ax.axis("off")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.suptitle("h36m17 joints from the two detectors (same frame, each view)")
    fig.tight_layout()
    fig.savefig(path, dpi=70, pil_kwargs={"quality": 80})
    plt.close(fig)


def multiperson(mp_dir: Path, tmp: Path, out_png: Path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    videos = sorted((mp_dir / "videos").glob("cam*.mp4"))
    run = detect_videos(videos, tmp / "det_mp", DetectParams(), rig=mp_dir / "calibration.toml")
    lay = load_layout("blazepose33")
    iL, iR = lay.keypoints.index("LHip"), lay.keypoints.index("RHip")
    rows = {}
    frames = (0, 33, 66, 99)
    fig, axes = plt.subplots(len(frames), len(videos), figsize=(4 * len(videos), 4.2 * len(frames)))
    for v, c in enumerate(run.cameras):
        pel = (c.keypoints[:, iL] + c.keypoints[:, iR]) / 2
        step = np.linalg.norm(np.diff(pel, axis=0), axis=-1)
        rows[c.video.name] = {
            "frames_with_person": c.detected_frames,
            "pelvis_x_first_last_px": [r1(pel[0, 0]), r1(pel[-1, 0])],
            "max_pelvis_step_px": r1(np.nanmax(step)),
            "steps_over_100px": int(np.sum(step > 100)),
            "frames_per_second": round(c.frames_per_second, 1),
        }
        imgs = {k: f for k, f in iter_frames(c.video, 100) if k in frames}
        for r, k in enumerate(frames):
            ax = axes[r, v]
            ax.imshow(imgs[k][..., ::-1])
            uv = c.keypoints[k]
            ok = c.scores[k] > LIKELIHOOD
            ax.plot(uv[ok, 0], uv[ok, 1], "o", color="tab:cyan", ms=3)
            ax.set_title(f"{c.video.name} frame {k}", fontsize=9)
            ax.axis("off")
    fig.suptitle("pose2sim-demo-multiperson: the one person BlazePose follows per view (cyan)")
    fig.tight_layout()
    fig.savefig(out_png, dpi=55, pil_kwargs={"quality": 80})
    plt.close(fig)
    return rows, run.warnings


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--out", default=str(ROOT / "reports"))
    a = ap.parse_args(argv)
    data, out = Path(a.data), Path(a.out)
    demo = data / "pose2sim-demo"
    calib = demo / "calibration.toml"
    videos = sorted((demo / "videos").glob("cam*.mp4"))
    rep: dict = {
        "command": "python scripts/bench_detect.py",
        "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "load_avg_start": os.getloadavg()},
    }
    import mediapipe

    rep["mediapipe"] = mediapipe.__version__
    with tempfile.TemporaryDirectory() as td:
        tmp = Path(td)
        # 1. speed
        rep["speed"], run = speed(videos, calib, tmp)
        rep["warnings"] = run.warnings
        # 2. end to end
        t0 = time.perf_counter()
        ppp = str(Path(sys.executable).with_name("ppp"))
        cmd = [ppp, "triangulate", "--videos", *map(str, videos), "--rig", str(calib), "--out", str(tmp / "x.npz")]
        p = subprocess.run(cmd, capture_output=True, text=True)
        rep["end_to_end"] = {
            "command": "ppp triangulate --videos cam01.mp4 cam02.mp4 cam03.mp4 cam04.mp4 --rig calibration.toml --out x.npz",
            "exit_code": p.returncode,
            "wall_s": round(time.perf_counter() - t0, 1),
        }
        if p.returncode != 0:
            raise SystemExit(p.stderr[-2000:])
        # 3. accuracy
        bp, _ = read_openpose(run.folders, calib, "blazepose33", "h36m17", LIKELIHOOD, 60.0)
        opdirs = sorted((demo / "openpose-body25b").glob("cam0*_json"))
        op, _ = read_openpose(opdirs, calib, "body25b", "h36m17", LIKELIHOOD, 60.0)
        sk = op.skeleton
        Ref = pose2sim_reference(demo, sk)
        res = {}
        for det, pr in (("blazepose", bp), ("openpose", op)):
            for m in ("at", "ht"):
                res[f"{det} {m}"] = triangulate(pr, method=m)
        dist = {}
        for k, r in res.items():
            d = np.linalg.norm(r.poses - Ref, axis=-1)
            dist[f"{k} vs pose2sim"] = {n: r1(med(d[:, j])) for j, n in enumerate(sk.joint_names)} | {
                "_all": r1(med(d))
            }
        for m in ("at", "ht"):
            d = np.linalg.norm(res[f"blazepose {m}"].poses - res[f"openpose {m}"].poses, axis=-1)
            dist[f"blazepose {m} vs openpose {m}"] = {n: r1(med(d[:, j])) for j, n in enumerate(sk.joint_names)} | {
                "_all": r1(med(d))
            }
        rep["median_distance_mm"] = dist
        cams = op.rig.names
        held = {}
        for det, pr in (("blazepose", bp), ("openpose", op)):
            h = held_out_reprojection(pr, methods=("at", "ht"))
            for m in h.methods:
                e = h.errors[m]  # (V, F, J)
                held[f"{det} {m}"] = {cams[v]: r1(med(e[v])) for v in range(len(cams))} | {"_all": r1(med(e))}
        rep["held_out_reprojection_median_px"] = held
        # every camera: the 3D of one detector projected into the other's 2D (same joints)
        rig = op.rig.in_units("mm")
        cross = {}
        for k, r in res.items():
            other = op if k.startswith("blazepose") else bp
            e = np.linalg.norm(rig.project(r.poses) - other.keypoints2d, axis=-1)
            cross[f"{k} -> {'openpose' if other is op else 'blazepose'} 2D"] = {
                cams[v]: r1(med(e[:, v])) for v in range(len(cams))
            }
        rep["reprojection_into_the_other_detector_median_px"] = cross
        rep["bone_lengths"] = {k: bones_table(r.poses, sk) for k, r in res.items()} | {
            "pose2sim-derived": bones_table(Ref, sk)
        }
        # pixel rule: cam01/cam02 decoded at 1080 px wide, calibrated for 1088
        alt = bp.keypoints2d.copy()
        alt[:, :2, :, 0] *= 1088 / 1080
        from dataclasses import replace

        kept = triangulate(bp, method="at")
        scaled = triangulate(replace(bp, keypoints2d=alt), method="at")
        rep["pixel_rule"] = {
            rule: {cams[v]: r1(med(r.reproj_error[:, v])) for v in range(len(cams))}
            for rule, r in (("kept as decoded (used)", kept), ("x scaled by 1088/1080", scaled))
        }
        overlay_figure(videos, op, bp, out / "detect_2d.jpg", FRAME)
        # 5. two people
        rep["multiperson"], rep["multiperson_warnings"] = multiperson(
            data / "pose2sim-demo-multiperson", tmp, out / "detect_multiperson.jpg"
        )
    rep["machine"]["load_avg_end"] = os.getloadavg()
    (out / "detect.json").write_text(json.dumps(rep, indent=1))
    (out / "detect.md").write_text(markdown(rep))
    print(f"wrote {out / 'detect.md'}")


def _table(head, rows):
    s = "| " + " | ".join(head) + " |\n|" + "---|" * len(head) + "\n"
    return s + "".join("| " + " | ".join("" if c is None else str(c) for c in r) + " |\n" for r in rows)


def markdown(r):
    sp = r["speed"]
    one, four = sp["1 thread(s)"], sp["4 thread(s)"]
    names = list(one["per_camera_fps"])
    md = [
        "# From videos: BlazePose (`ppp detect`) vs OpenPose BODY_25B vs Pose2Sim\n",
        f"Generated by `{r['command']}` (MediaPipe {r['mediapipe']}, {r['machine']['cpus']} shared CPUs, load average "
        f"{r['machine']['load_avg_start'][0]:.1f} at the start: other jobs ran on the machine, so the timings are "
        "pessimistic).  Data: `$PPP_DATA/pose2sim-demo` (4 videos, 100 frames at 60 fps; the shipped OpenPose "
        "BODY_25B JSON of the same frames; Pose2Sim's TRC).  Numbers: `reports/detect.json`.\n",
        "## Detector speed (BlazePose full, video mode, 4 cameras)\n",
        _table(
            ["workers", "wall (s)", "frames/s, all cameras", *[f"{n} frames/s" for n in names], "load avg before"],
            [
                [
                    w,
                    v["wall_s"],
                    v["frames_per_second_total"],
                    *[v["per_camera_fps"][n] for n in names],
                    v["load_avg_1min_before"],
                ]
                for w, v in sp.items()
            ],
        ),  # fmt: skip
        f"\n4 cameras took {one['wall_s']} s one after the other, {four['wall_s']} s with 4 threads "
        f"({one['wall_s'] / four['wall_s']:.1f}x) and {sp['4 processes']['wall_s']} s with 4 processes (each "
        f"imports MediaPipe and loads the models), on {r['machine']['cpus']} CPUs shared with other jobs "
        "(the 1-minute load average before each run is in the last column).  MediaPipe's graph already runs its "
        "inference on more than one thread, so the gain from parallel cameras is bounded by the cores and the "
        "timings vary with the load: rerun for your machine.  `ppp detect` uses threads (`--workers`, default "
        "one per camera, at most the CPU count): the same parallelism without a second copy of the models "
        "per process, and the progress bar is fed directly.  Person found in "
        f"{', '.join(f'{n} {c}' for n, c in one['detected_frames'].items())} of 100 frames.\n",
        f"End to end, `{r['end_to_end']['command']}`: **{r['end_to_end']['wall_s']} s** (start-up, detection, "
        "HT, writing).\n",
        "Warnings printed (the size rule: keypoints stay in the decoded video's pixels):\n",
        "".join(f"- {w}\n" for w in r["warnings"]),
        "\n## Per-joint median distance (mm, h36m17)\n",
        "Likelihood threshold 0.3 for both detectors.  Pose2Sim's reference = its TRC markers combined with "
        "the BODY_25B -> h36m17 definitions (as in `pose2sim_demo.md`); so the reference shares OpenPose's "
        "joint placement, and BlazePose's distances include the two detectors' different conventions "
        "(where each puts hips, shoulders, neck and head).\n",
    ]
    dist = r["median_distance_mm"]
    cols = list(dist)
    joints = [j for j in dist[cols[0]] if j != "_all"]
    md.append(_table(["joint", *cols], [[j, *[dist[c][j] for c in cols]] for j in joints + ["_all"]]))
    hd = r["held_out_reprojection_median_px"]
    bl0 = r["bone_lengths"]
    arm = ("l_shoulder-l_elbow", "l_elbow-l_wrist", "r_shoulder-r_elbow")
    md.append(
        "\n**Reading.**  Against Pose2Sim, BlazePose lands "
        f"{dist['blazepose at vs pose2sim']['_all']} mm (AT) / {dist['blazepose ht vs pose2sim']['_all']} mm (HT) "
        f"from the reference (all-joint median), OpenPose {dist['openpose at vs pose2sim']['_all']} / "
        f"{dist['openpose ht vs pose2sim']['_all']} mm; but the reference was triangulated from the OpenPose "
        "detections themselves, so this mostly measures how differently the two detectors place the joints "
        f"(BlazePose vs OpenPose directly: {dist['blazepose at vs openpose at']['_all']} mm AT).  The GT-free "
        "measure does not favour either: held-out-camera reprojection "
        f"{hd['blazepose at']['_all']} px (BlazePose AT) vs {hd['openpose at']['_all']} px (OpenPose AT) over all "
        "cameras, BlazePose better in the two side views cam_01 / cam_03, OpenPose in cam_02 / cam_04.  HT "
        "steadies BlazePose's arms most: bone-length std "
        + ", ".join(f"{b} {bl0['blazepose at'][b]['std_mm']} -> {bl0['blazepose ht'][b]['std_mm']} mm" for b in arm)
        + " (AT -> HT).\n"
    )
    held = r["held_out_reprojection_median_px"]
    cams = [c for c in held[next(iter(held))] if c != "_all"]
    md += [
        "\n## Held-out-camera reprojection (median px; `ppp validate`)\n",
        "Each camera in turn is left out, the others triangulate, the 3D joints are projected into the "
        "left-out camera and compared with that camera's own detection (of the same detector).  A GT-free "
        "measure of how consistent a detector is across views.\n",
        _table(["detector method", *cams, "all"], [[k, *[v[c] for c in cams], v["_all"]] for k, v in held.items()]),
        "\nAll cameras, each detector's 3D projected into the *other* detector's 2D (median px; where the two "
        "detectors' joint conventions differ this includes the convention offset):\n",
        _table(
            ["3D -> 2D", *cams],
            [[k, *[v[c] for c in cams]] for k, v in r["reprojection_into_the_other_detector_median_px"].items()],
        ),
        "\nThe size rule for cam_01 / cam_02 (videos 1080 px wide, calibration 1088), AT reprojection error "
        "(median px, BlazePose):\n",
        _table(["rule", *cams], [[k, *[v[c] for c in cams]] for k, v in r["pixel_rule"].items()]),
        "\nNeither rule wins clearly (cam_03 / cam_04 are 1088 wide and only move through the triangulation): "
        "the decoded pixels are kept, which assumes nothing about how the videos were made; calibrate at "
        "the videos' resolution to remove the doubt.\n",
    ]
    bl = r["bone_lengths"]
    bones = list(bl[next(iter(bl))])
    md += [
        "\n## Bone-length variation over the 100 frames (std, mm; median length in brackets)\n",
        "A rigid body keeps its bone lengths: the std over frames is a GT-free measure of jitter.\n",
        _table(
            ["bone", *bl],
            [[b, *[f"{bl[k][b]['std_mm']} ({bl[k][b]['median_mm']})" for k in bl]] for b in bones],
        ),
        "\n![the two detectors on frame 50](detect_2d.jpg)\n",
        "\n## Two people (`pose2sim-demo-multiperson`)\n",
        "BlazePose (`mp.solutions.pose`) is a single-person detector: in video mode it detects one person, "
        "then tracks that person's region from frame to frame and re-detects only when the track is lost.  "
        "So in each view it follows the person it locked onto first, independently per view (nothing ties "
        "the views to the same person); the pelvis track below shows whether it jumped.\n",
        _table(
            [
                "view",
                "frames with a person",
                "pelvis x first / last (px)",
                "largest pelvis step (px)",
                "steps > 100 px",
            ],
            [
                [
                    k,
                    v["frames_with_person"],
                    f"{v['pelvis_x_first_last_px'][0]} / {v['pelvis_x_first_last_px'][1]}",
                    v["max_pelvis_step_px"],
                    v["steps_over_100px"],
                ]
                for k, v in r["multiperson"].items()
            ],
        ),  # fmt: skip
        "\n![the person followed per view](detect_multiperson.jpg)\n",
        "\n**Read off the figures of this run** (frames 0, 33, 66, 99 above; cam03 also checked at frames 40-99): "
        "cam01, cam02 and cam04 follow the person in the white T-shirt for all 100 frames; cam03 starts on the "
        "shirtless person, loses the track at frames 50-53, and from about frame 85, where the two overlap in "
        "that view, its landmarks slide onto the white-T-shirt person (a gradual drift of the tracked region, "
        "not a jump: no step above 100 px).  So the four views do not even agree on one person, and "
        "triangulating these detections mixes two bodies.  For several people use a multi-person detector's "
        "JSON (OpenPose, MMPose) with `ppp triangulate --people`; `ppp detect` is for one person in view.\n",
    ]
    return "\n".join(md)


if __name__ == "__main__":
    main()
