#!/usr/bin/env python
"""Accuracy and speed of ``ppp triangulate`` (LT / AT / HT) on real mocap through a real rig.

Usage (from the repository root)::

    python scripts/bench_triangulation.py [--data ../shared/data] [--work /tmp/ppp_bench_tri]
        [--prior PATH] [--speed-frames 50000] [--repeats 3] [--skip-speed] [--out reports/triangulation]

What it does (every step is a library or CLI call of this repository):

1. ``ppp import-mocap`` CMU subject 03 (validation; λ, D and the robust scale were tuned on
   it) and ``131_01.bvh`` (never used for tuning) into ``--work``.
2. ``ppp simulate`` them through the Human3.6M S9 rig with the ``typical`` detector model:
   4 views, and the 2 views 0,1 (cameras 54138969 / 55011271, 136° apart); seed 0 (the
   realisation used for tuning) and seed 1 (a fresh one); plus ``clean``, ``hard`` and a
   Gaussian-only model (typical without outliers, swaps or misses) with 4 views.
3. Triangulates every input with LT, plain AT, robust AT, plain HT (paper rooting and
   self-rooted) and the default (HT, robust, self-rooted) using the prior ``--prior``
   (default: the prior shipped in the package, fitted on subjects 01/35/49).
4. Scores: MPJPE over the joints plain AT triangulates (the common set), MPJPE over all
   joints (HT fills the rest), "bones": the share of frames whose every bone is within 20%
   of its ground-truth length, and NaN joints.
5. Speed over ``--speed-frames`` frames (subject 03, 4 views, tiled), each method
   ``--repeats`` times, median, plus solver micro-benchmarks.

Writes ``<out>.md`` and ``<out>.json`` with the commands, versions, machine load and date.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ppp_toolkit import __version__  # noqa: E402
from ppp_toolkit.bench.common import cpu_model  # noqa: E402
from ppp_toolkit.io.formats import read_predictions  # noqa: E402
from ppp_toolkit.priors.bundle import load_prior  # noqa: E402
from ppp_toolkit.triangulation import TriangulationConfig, triangulate  # noqa: E402
from ppp_toolkit.triangulation import holistic as H  # noqa: E402

PPP = [sys.executable, "-m", "ppp_toolkit.cli.main"]
GAUSS = {
    "name": "gaussian",
    "description": "typical noise without gross errors",
    "sigma_px": 3.0,
    "sigma_extremity_px": 6.0,
    "conf_base": 0.95,
    "conf_scale_px": 15.0,
    "conf_noise": 0.05,
    "conf_min": 0.01,
    "mark_outside": True,
    "focal_scaling": True,
    "reference_focal_px": 1150.0,
}

METHODS = [
    ("LT", dict(method="lt")),
    ("AT plain", dict(method="at", robust=False)),
    ("AT robust", dict(method="at", robust=True)),
    ("HT plain, AT-rooted (paper)", dict(method="ht", robust=False, rooting="at")),
    ("HT plain, self-rooted", dict(method="ht", robust=False, rooting="self")),
    ("HT robust, self-rooted (default)", dict(method="ht")),
]
ABLATIONS = [
    (
        "paper HT: hop 0 only, AT-rooted, plain",
        dict(method="ht", robust=False, rooting="at", hops=[0], lambdas=[0.3], dims=[25]),
    ),
    ("+ self-rooted", dict(method="ht", robust=False, rooting="self", hops=[0], lambdas=[0.3], dims=[25])),
    ("+ hop 2 (hops 0,1,2, tuned λ)", dict(method="ht", robust=False)),
    ("+ robust (IRLS, default)", dict(method="ht")),
    ("default with metric rows (no depth normalisation)", dict(method="ht", normalization="metric")),
    ("default, AT-rooted", dict(method="ht", rooting="at")),
]


def run(cmd, **kw):
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, **kw)
    if r.returncode != 0:
        raise SystemExit(f"failed: {' '.join(map(str, cmd))}\n{r.stdout}\n{r.stderr}")
    return r


def prepare(data: Path, work: Path) -> dict:
    work.mkdir(parents=True, exist_ok=True)
    rig = data / "cameras" / "h36m-camera-parameters.json"
    poses = {"s03": work / "s03.h5", "b131": work / "b131.h5"}
    srcs = {"s03": data / "cmu-asfamc" / "03", "b131": data / "cmu-bvh" / "131_01.bvh"}
    for k, out in poses.items():
        if not out.exists():
            run(PPP + ["import-mocap", str(srcs[k]), "--out", str(out)])
    gjson = work / "gaussian.json"
    gjson.write_text(json.dumps(GAUSS))
    inputs = {}
    plan = [
        ("s03", "typical", 0, None),
        ("s03", "typical", 0, "0,1"),
        ("s03", "typical", 1, None),
        ("s03", "typical", 1, "0,1"),
        ("s03", "clean", 0, None),
        ("s03", "hard", 0, None),
        ("s03", str(gjson), 0, None),
        ("b131", "typical", 0, None),
        ("b131", "typical", 0, "0,1"),
    ]
    for subj, noise, seed, views in plan:
        nname = Path(noise).stem if noise.endswith(".json") else noise
        key = f"{subj} {nname} seed{seed} {'2v' if views else '4v'}"
        out = work / (key.replace(" ", "_") + ".npz")
        if not out.exists():
            cmd = PPP + [
                "simulate",
                str(poses[subj]),
                "--rig",
                str(rig),
                "--subject",
                "S9",
                "--noise",
                noise,
                "--seed",
                str(seed),
                "--out",
                str(out),
            ]
            if views:
                cmd += ["--views", views]
            run(cmd)
        inputs[key] = out
    return inputs


def bones_ok(pred, gt, skeleton, tol=0.2):
    b = skeleton.bones
    lp = np.linalg.norm(pred[:, b[:, 1]] - pred[:, b[:, 0]], axis=-1)
    lg = np.linalg.norm(gt[:, b[:, 1]] - gt[:, b[:, 0]], axis=-1)
    with np.errstate(invalid="ignore"):
        ok = np.abs(lp - lg) <= tol * lg
    return float(np.mean(ok.all(axis=1)))


def score(res, p, common):
    d = np.linalg.norm(res.poses - p.joints3d_gt, axis=-1)
    return {
        "mpjpe_common": float(np.nanmean(d[common])),
        "mpjpe_all": float(np.nanmean(d)) if np.isfinite(d).any() else None,
        "nan_joints": int(np.isnan(d).sum()),
        "filled": int(res.filled.sum()),
        "bones_within_20pct": bones_ok(res.poses, p.joints3d_gt, p.skeleton),
    }


def accuracy(inputs, prior):
    out = {}
    for key, path in inputs.items():
        p = read_predictions(path)
        at = triangulate(p, method="at", robust=False)
        gt_ok = np.isfinite(p.joints3d_gt).all(-1)
        common = np.isfinite(at.poses).all(-1) & gt_ok
        rows = {}
        for name, kw in METHODS:
            r = triangulate(p, prior=prior, **kw)
            rows[name] = score(r, p, common)
        out[key] = {"frames": int(p.keypoints2d.shape[0]), "views": int(p.keypoints2d.shape[1]), "methods": rows}
        print(key, {k: round(v["mpjpe_common"], 2) for k, v in rows.items()}, flush=True)
    return out


def ablation(inputs, prior):
    out = {}
    for key in ("s03 typical seed0 4v", "s03 typical seed0 2v", "s03 typical seed1 4v", "s03 typical seed1 2v"):
        p = read_predictions(inputs[key])
        at = triangulate(p, method="at", robust=False)
        common = np.isfinite(at.poses).all(-1) & np.isfinite(p.joints3d_gt).all(-1)
        base = score(at, p, common)
        rows = {"AT plain": base}
        for name, kw in ABLATIONS:
            rows[name] = score(triangulate(p, prior=prior, **kw), p, common)
        out[key] = rows
    return out


def load():
    return os.getloadavg()


def numba_version():
    import numba

    return numba.__version__


def speed(inputs, prior, n_frames, repeats):
    p = read_predictions(inputs["s03 typical seed0 4v"])
    rep = n_frames // p.keypoints2d.shape[0] + 1
    big = replace(
        p,
        keypoints2d=np.tile(p.keypoints2d, (rep, 1, 1, 1))[:n_frames],
        confidence=np.tile(p.confidence, (rep, 1, 1))[:n_frames],
        joints3d_gt=None,
        keypoints2d_gt=None,
        subject=None,
        action=None,
        frame_index=None,
        extra={},
    )
    out = {"frames": n_frames, "load_before": load(), "methods": {}}
    from ppp_toolkit.cameras import Rig

    nodist = replace(big, rig=Rig(tuple(replace(c, dist=np.zeros(5)) for c in big.rig.cameras), big.rig.units))
    cfgs = [
        ("LT", dict(method="lt")),
        ("AT plain", dict(method="at", robust=False)),
        ("AT robust", dict(method="at", robust=True)),
        ("AT plain, metric rows (one pass)", dict(method="at", robust=False, normalization="metric")),
        ("AT plain, rig without lens distortion", dict(method="at", robust=False, _input=nodist)),
        ("HT plain (self-rooted)", dict(method="ht", robust=False)),
        ("HT robust (default)", dict(method="ht")),
        ("HT plain, rig without lens distortion", dict(method="ht", robust=False, _input=nodist)),
        ("AT plain, 1 thread", dict(method="at", robust=False, threads=1)),
        ("HT plain (self-rooted), 1 thread", dict(method="ht", robust=False, threads=1)),
        ("HT robust (default), 1 thread", dict(method="ht", threads=1)),
        ("AT plain, numpy backend", dict(method="at", robust=False, backend="numpy")),
        ("HT plain (self-rooted), numpy backend", dict(method="ht", robust=False, backend="numpy")),
        ("HT robust (default), numpy backend", dict(method="ht", backend="numpy")),
    ]
    for name, kw in cfgs:
        ts, summ = [], None
        kw = dict(kw)
        data = kw.pop("_input", big)
        triangulate(
            replace(data, keypoints2d=data.keypoints2d[:500], confidence=data.confidence[:500]), prior=prior, **kw
        )  # warm-up
        for _ in range(repeats):
            t = time.perf_counter()
            r = triangulate(data, prior=prior, **kw)
            ts.append(time.perf_counter() - t)
            summ = r.summary
        med = float(np.median(ts))
        out["methods"][name] = {
            "seconds": ts,
            "median_s": med,
            "fps": n_frames / med,
            "fps_best": n_frames / min(ts),
            "backend": summ["backend"],
            "threads": summ["threads"],
            "at_part_s": summ["seconds_at"],
            "ht_part_s": summ["seconds_ht"],
            "cg_max_iterations": summ.get("cg_max_iterations"),
            "dense_fallback_frames": summ.get("dense_fallback_frames"),
        }
        print(name, f"{n_frames / med:,.0f} f/s", flush=True)
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        out["solver"] = solver_micro(big, prior, repeats)
    out["load_after"] = load()
    return out


def solver_micro(big, prior, repeats):
    """The HT linear systems of 50k frames: dense LAPACK solve vs PCG variants."""
    from ppp_toolkit.triangulation import dlt
    from ppp_toolkit.triangulation.backends.numpy import Cams, algebraic, block_points

    sk = big.skeleton
    J = sk.n_joints
    Fb = 1024
    pcas = {h: prior.hop(h) for h in prior.hops}
    model = H.build_model(sk, pcas, prior.lambdas, "self")
    cm = model.coordinate_major()
    cams = Cams(big.rig, np.eye(3))
    x, y, valid, c2, _, _ = block_points(big.keypoints2d[:Fb], big.confidence[:Fb], cams, False)
    X, w2, _, _ = algebraic(x, y, c2, np.ones((1, x.shape[1])), cams, "angle", False, 0.01, "cauchy", 0)
    cs, sn, _ = H.yaw_rotations(dlt.planes_to_joints(X, Fb), sk)
    m = dlt.normal_planes(x, y, w2, cams.basis).reshape(9, J, Fb)
    mz = H.rotate_sym_planes(m, cs, sn)
    rhs = cm["q"][:, :, None] - mz[6:9]
    X3 = X.reshape(3, J, Fb)
    z0 = np.stack([cs * X3[0] + sn * X3[1], cs * X3[1] - sn * X3[0], X3[2]])
    nb = 50000 // Fb
    M = H.dense_matrix(mz[:6], cm["P"])
    ref = np.linalg.solve(M, rhs.reshape(3 * J, Fb).T[:, :, None])[:, :, 0].T.reshape(3, J, Fb)
    res = {}

    def timeit(fn):
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            for _ in range(nb):
                out = fn()
            ts.append(time.perf_counter() - t)
        return float(np.median(ts)) / (nb * Fb), out

    for dtype in (np.float64, np.float32):
        Md = M.astype(dtype)
        bd = rhs.reshape(3 * J, Fb).T[:, :, None].astype(dtype)
        t, _ = timeit(lambda: np.linalg.solve(Md, bd))
        res[f"dense numpy.linalg.solve {np.dtype(dtype).name}"] = {"fps": 1 / t}
        t, _ = timeit(lambda: np.linalg.cholesky(Md))
        res[f"dense numpy.linalg.cholesky only {np.dtype(dtype).name}"] = {"fps": 1 / t}
    for pc in ("fixed", "jacobi"):
        for tol in (1e-8, 1e-11):
            st = H.SolveStats()
            t, Z = timeit(lambda: H.solve_system(mz[:6], rhs, cm["P"], z0, tol=tol, precond=pc, stats=st))
            res[f"PCG {pc} tol {tol:g} float64"] = {
                "fps": 1 / t,
                "max_abs_err_mm": float(np.abs(Z - ref).max()),
                "iterations": st.iterations,
            }
    st = H.SolveStats()
    A32, r32, z32, P32 = (a.astype(np.float32) for a in (mz[:6], rhs, z0, cm["P"]))
    t, Z = timeit(lambda: H.solve_system(A32, r32, P32, z32, tol=1e-5, precond="jacobi", dense_fraction=0.0, stats=st))
    res["PCG jacobi tol 1e-5 float32"] = {
        "fps": 1 / t,
        "max_abs_err_mm": float(np.abs(Z - ref).max()),
        "iterations": st.iterations,
    }
    return res


NOTES = (
    """## How it works and what was decided

- **Two backends, one algorithm.** `backend="numba"` (default) runs compiled per-frame
  kernels (`ppp_toolkit/triangulation/kernels.py`) on slices of frames in a thread pool, one
  thread per core (the kernels release the GIL); `backend="numpy"` is the vectorised
  reference implementation described in `dlt.py` / `holistic.py`.  They agree to 1e-6 mm on
  real data (tests run every triangulation test with both and compare them on subject 03
  through S9, 4 and 2 views, every method); the result does not depend on the number of
  threads (bit for bit, tested).  numba compiles the kernels once per installation (~15 s,
  cached on disk).
- **Rows.** Every method undistorts the 2D points (kernel: fixed-point start and two
  float64 Newton steps with the analytic Jacobian of the OpenCV model for every point, in
  SIMD lanes, then up to 20 more for points whose residual `|distort(x) - x_d|` is above
  1e-12 (~1e-9 px); points still above go to `Camera.undistort_points`.  Over every pixel of
  the S9 cameras it equals `Camera.undistort_points` to 1e-9 px (test).  numpy reference:
  float32 start and Newton step, one float64 chord step)
  and writes the DLT rows on normalised image points, `x̃ r3 - r1`, `ỹ r3 - r2` (`r_i` rows
  of `[R | t]`): the algebraic rows `u P3 - P1` divided by the focal length, i.e. the ray
  offset in mm at the point's depth.  The 3×3 normal system of every (frame, joint) is a few
  multiply-adds of the per-view coefficients `w²[x̃²+ỹ², -x̃, -ỹ, 1]` with four fixed
  per-camera basis matrices, solved in closed form (adjugate).
- **Normalisation (what λ means).** Default `angle`: a first AT solve gives every joint's
  depth `z_vj` in every camera; each view's two rows are multiplied by `z̄_j / z_vj`
  (`z̄_j` = the joint's mean depth over its views).  A view's residual is then its angular
  reprojection error times a common depth, in mm: the data term is in mm² like the prior, λ
  is dimensionless, and nothing depends on `K` or the world unit (tests: pixels and
  intrinsics ×2, world in metres).  AT uses the same rows (the per-joint factor `z̄_j` does
  not change AT), so HT with λ = 0 is AT to 1e-6 mm (test).  `metric` (one pass) is 0.9 mm
  worse with 4 views (ablation).
- **HT solve.** The prior is fixed in the canonical body frame; with `Z_j = R_f Y_j` the
  prior Hessian `P = Σ λ_s H_sᵀH_s` is one fixed 51×51 matrix for every frame and the data
  term stays block-diagonal (per-joint 3×3 rotated by the frame's yaw, a few multiply-adds).
  The systems are solved by conjugate gradients preconditioned by the exact per-frame
  inverse of the 3×3 diagonal blocks of `D + P` (condition number 2.4–3.6 on subject 03, so
  ~10 steps to the default tolerance 1e-7 mm), started from the AT pose.  Kernel: 64 frames
  at a time, the prior product of a step one `(51×51) @ (51×64)` BLAS GEMM (4-5× faster per
  frame than a matrix-vector product), every other operation per frame; a frame that has
  converged stops changing, one that has not after 40 steps is solved by a dense Cholesky
  factorisation.  numpy reference: ~1000 frames at a time with one GEMM per step, the ≤1%
  of frames not converged when the rest are solved densely.  Max error vs
  `numpy.linalg.solve` on the same systems: see the solver table.  A fixed
  `(mean D + P)⁻¹` preconditioner needs ~3× more steps (table).
- **Orientation.** `R_f` = the canonical frame of the AT pose (yaw from hips *and*
  shoulders about the world up).  The up is given (`--up`), else the rig's: the mean of the
  cameras' image-up directions `-R[1]`, snapped to an axis when it is within 30° of one and
  its length is ≥ 0.5 (cameras agree), else estimated once per call from AT on ≤2048 frames
  (`priors.canonical.estimate_up`, snapped within 20°); `params.up_source` = `given` / `rig`
  / `poses`.  On the Pose2Sim demo the subject leans and the pose estimate is 25° off +z;
  the rig gives +z (test).  Frames missing
  both pairs borrow the nearest frame's yaw (counted in the summary).  Equivariance under a
  random rigid motion of the world is tested (up given, and up estimated with z -> -y).
- **Rooting.** Self-rooted (the prior acts on `Y` minus its own pelvis, `H_s T`) beats the
  paper's AT rooting on every run (ablation), so it is the default; `--rooting at` gives the
  paper's.
- **Robust.** Cauchy IRLS on the angular residual, scale 0.0087 (10 px at f = 1150 px),
  chosen on subject 03 (0.006 / 0.012 / 0.015 and Huber were worse).  AT alone: 6 steps.
  HT: 1 AT step, then 4 HT steps (the prior makes HT's residuals the better outlier test;
  subject 03 typical, 4 / 2 views: 3 HT steps 19.78 / 40.02 mm, 4 steps 19.72 / 39.98, 6
  steps 19.68 / 39.94, 2 AT steps + 3 HT steps 19.85 / 40.32; the numpy backend ran 3 for
  speed, the compiled one affords the 4th); intermediate solves use 3 CG steps (same
  accuracy as exact ones), the last solve runs to the tolerance.
  Robust is on by default for HT: -28% (typical) and -51% (hard) with 4 views, -14% with 2
  views; on noise-free input it is neutral and on Gaussian-only noise it costs 0.3 mm (see
  the tables above).
- **Tuned values** (subject 03, seed 0; stored in the default prior by
  `scripts/build_default_prior.sh`): λ = (0.3, 0, 0.03) for hops (0, 1, 2) -- a coordinate
  descent on a log grid zeroed the bone (hop-1) term --, D = (25, 20, 8).
- **Missing joints.** LT/AT give NaN below `min_views`; HT drops their data term and fills
  them from the prior (`filled`).  MPJPE (all) includes those.
- **Speed.** The machine is a 2-vCPU VM shared with other work: the load average is printed
  with each timing and the same code varies by up to 2× between runs, so the table gives the
  median and the best of the runs; BLAS is limited to one thread inside `triangulate`
  (OpenBLAS threads made the small GEMMs 4× slower on the busy machine; the compiled backend
  parallelises over frames instead).  What made the compiled backend fast (measured while
  building it, 50k frames): the undistortion loop over a contiguous per-camera buffer of
  64 frames (SIMD; 138 -> 35 ms), the AT loops over joints innermost and branch-free
  (62 -> 41 ms), HT's prior product as one GEMM per 64 frames (HT part 0.59 -> 0.31 s),
  threads over frame slices instead of numba's parallel loops (compile time ~40 s -> ~11 s,
  no OpenMP runtime next to torch's; AT ~25% slower than with numba's parallel loops in the
  step table, still 2.5× the target), with the small per-joint helpers inlined at numba
  level again (+4 s compile, AT ~340k -> ~420k and robust HT ~90k -> ~110k f/s).  numpy backend, kept (step table
  above): the float32/chord undistortion, HT's up from the rig, CG to 1e-7 mm, one-pass
  finiteness tests, outputs written in place, a CG loop without temporaries.  Tried and not
  kept: blocks of 256/512/2048 frames for numpy, float32 GEMMs (slower, and float32 rows
  would cost ~1e-3 mm), 2 CG steps in the intermediate IRLS solves (+0.07/+0.11 mm typical,
  +0.67 mm hard), 2 IRLS HT steps (+0.19/+0.20 mm).
""".splitlines()
    + [""]
)


def fmt(x, d=1):
    return "–" if x is None else f"{x:.{d}f}"


def targets_table(res: dict) -> list[str]:
    """The issue's targets, checked on the validation runs (and, for information, on the others)."""
    acc = res["accuracy"]
    rows = []

    def rel(key, a, b):
        m = acc[key]["methods"]
        return 100 * (1 - m[a]["mpjpe_common"] / m[b]["mpjpe_common"])

    def pts(key, a, b):
        m = acc[key]["methods"]
        return 100 * (m[a]["bones_within_20pct"] - m[b]["bones_within_20pct"])

    D, HP, AP, AR = "HT robust, self-rooted (default)", "HT plain, self-rooted", "AT plain", "AT robust"
    for tag in ("s03 typical seed0", "s03 typical seed1", "b131 typical seed0"):
        k4, k2 = f"{tag} 4v", f"{tag} 2v"
        if k4 not in acc:
            continue
        rows += [
            (tag, "plain HT vs plain AT, 4 views", ">= 6% lower", rel(k4, HP, AP), 6),
            (tag, "plain HT vs plain AT, 2 views", ">= 20% lower", rel(k2, HP, AP), 20),
            (tag, "default (HT robust) vs plain AT, 4 views", ">= 35% lower", rel(k4, D, AP), 35),
            (tag, "default (HT robust) vs plain AT, 2 views", ">= 40% lower", rel(k2, D, AP), 40),
            (tag, "robust HT vs robust AT, 4 views", ">= 5% lower", rel(k4, D, AR), 5),
            (tag, "bones: default HT - plain AT, 4 views", ">= 30 points", pts(k4, D, AP), 30),
            (tag, "bones: default HT - plain AT, 2 views", ">= 30 points", pts(k2, D, AP), 30),
        ]
    L = [
        "## Targets",
        "",
        "Validation = `s03 typical seed0` (the runs the defaults were chosen on); seed 1 and subject 131 for information.",
        "",
        "| data | target | wanted | measured | met |",
        "|---|---|---|---|---|",
    ]
    for tag, name, want, val, thr in rows:
        L.append(f"| {tag} | {name} | {want} | {val:.1f} | {'yes' if val >= thr else 'no'} |")
    if "speed" in res:
        for name, thr in (("AT plain", 150000), ("HT plain (self-rooted)", 50000), ("HT robust (default)", 50000)):
            f = res["speed"]["methods"][name]["fps"]
            fb = res["speed"]["methods"][name].get("fps_best", f)
            L.append(
                f"| speed, {res['speed']['frames']:,} frames | {name} | >= {thr:,} f/s | {f:,.0f} f/s (median; best run {fb:,.0f}) | {'yes' if f >= thr else 'no'} |"
            )
    L.append("")
    return L


def write_report(out: Path, res: dict):
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=1))
    L = [
        "# Triangulation benchmark (`ppp triangulate`)",
        "",
        f"Generated by `{res['command']}` on {res['date']} (ppp_toolkit {res['version']}, {res['machine']}).",
        "",
        "Validation data: CMU subject 03 (4 trials, 2,522 frames at 30 fps) and `131_01.bvh` (never used for tuning), "
        "projected through the Human3.6M S9 rig by `ppp simulate` (real distortion). "
        f"Prior: `{res['prior']['path']}` (sha256 {str(res['prior']['sha256'])[:12]}…, fitted on subjects 01/35/49 with mirror augmentation; "
        f"hops {res['prior']['hops']}, D {res['prior']['dims']}, λ {res['prior_lambdas']}). "
        "λ, D, rooting and the robust scale/iterations were chosen on subject 03 with seed 0 only; seed 1 is a fresh noise realisation of the same motion.",
        "",
        "MPJPE in mm over the joints plain AT triangulates (the common set); `all` = over every joint (HT fills joints seen in < 2 views); "
        "`bones` = % of frames whose every bone is within 20% of its true length. Relative change vs plain AT in brackets.",
        "",
    ]
    L += targets_table(res)
    for key, r in res["accuracy"].items():
        L += [
            f"### {key} ({r['frames']} frames, {r['views']} views)",
            "",
            "| method | MPJPE (common) | vs AT plain | MPJPE (all) | bones | NaN joints | filled |",
            "|---|---|---|---|---|---|---|",
        ]
        base = r["methods"]["AT plain"]
        for name, s in r["methods"].items():
            rel = 100 * (s["mpjpe_common"] / base["mpjpe_common"] - 1)
            L.append(
                f"| {name} | {fmt(s['mpjpe_common'], 2)} | {rel:+.1f}% | {fmt(s['mpjpe_all'], 2)} | {100 * s['bones_within_20pct']:.1f}% "
                f"| {s['nan_joints']} | {s['filled']} |"
            )
        L.append("")
    L += [
        "## Ablation (each step's effect, MPJPE common set, mm)",
        "",
        "| step | " + " | ".join(res["ablation"]) + " |",
        "|---|" + "---|" * len(res["ablation"]),
    ]
    names = list(next(iter(res["ablation"].values())))
    for n in names:
        L.append(
            f"| {n} | " + " | ".join(f"{res['ablation'][k][n]['mpjpe_common']:.2f}" for k in res["ablation"]) + " |"
        )
    L.append("")
    if "speed" in res:
        sp = res["speed"]
        L += [
            f"## Speed ({sp['frames']:,} frames, 4 views, 17 joints; median of {res['repeats']} runs; "
            f"load average before {', '.join(f'{x:.2f}' for x in sp['load_before'])}, after {', '.join(f'{x:.2f}' for x in sp['load_after'])})",
            "",
            "Whole `triangulate()` calls (undistortion of the H36M lens model, AT, robust steps, HT, reprojection errors); "
            "the rows 'without lens distortion' run the same input through the rig with its distortion set to zero (speed only).",
            "",
            "| method | backend, threads | frames/s (median) | frames/s (best run) | median s | AT part s | HT part s | CG iterations (max) | dense fallback frames |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, s in sp["methods"].items():
            L.append(
                f"| {name} | {s.get('backend', 'numpy')}, {s.get('threads', 1)} | {s['fps']:,.0f} | {s.get('fps_best', s['fps']):,.0f} | {s['median_s']:.3f} | {s['at_part_s']:.3f} | {s['ht_part_s']:.3f} | "
                f"{s['cg_max_iterations'] if s['cg_max_iterations'] is not None else '–'} | {s['dense_fallback_frames'] if s['dense_fallback_frames'] is not None else '–'} |"
            )
        L += [
            "",
            "Solver alone (numpy backend's building blocks) on the HT systems of real frames (51×51 per frame), one thread, frames/s:",
            "",
            "| solver | frames/s | max error vs dense (mm) | iterations |",
            "|---|---|---|---|",
        ]
        for name, s in sp["solver"].items():
            L.append(
                f"| {name} | {s['fps']:,.0f} | {fmt(s.get('max_abs_err_mm'), 9) if s.get('max_abs_err_mm') is not None else '–'} | {s.get('iterations', '–')} |"
            )
        L.append("")
    steps = ROOT / "reports" / "triangulation_steps.json"
    if steps.exists():
        st = json.loads(steps.read_text())
        ms = list(st["steps"][0]["fps"])
        L += [
            "### Speed, step by step (frames/s)",
            "",
            f"`{st['command']}`: every commit's `ppp_toolkit` in its own process on the same {st['frames']:,} frames, "
            f"commits interleaved over {st['rounds']} rounds; median over rounds of each round's best of 3 calls.  Load averages "
            "(1, 5, 15 min) at the start and after each round: "
            + "; ".join(", ".join(f"{x:.2f}" for x in la) for la in st["load_averages"])
            + ".  The machine is shared with another helper's benchmarks: the same code varies by ~±10% between rounds, so "
            "steps below that size are not resolved; the first and last rows are the reliable comparison.",
            "",
            "| commit | change | " + " | ".join(ms) + " |",
            "|---|---|" + "---|" * len(ms),
        ]
        for r in st["steps"]:
            L.append(f"| {r['commit']} | {r['change']} | " + " | ".join(f"{r['fps'][m]:,.0f}" for m in ms) + " |")
        L.append("")
    L += NOTES
    L += ["## Commands", "", "```", *res["commands"], "```", ""]
    out.with_suffix(".md").write_text("\n".join(L))


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--work", default="/tmp/ppp_bench_tri")
    ap.add_argument("--prior", default=None)
    ap.add_argument("--speed-frames", type=int, default=50000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--skip-speed", action="store_true")
    ap.add_argument(
        "--reuse-accuracy",
        action="store_true",
        help="take the accuracy/ablation results from an existing <out>.json (re-time only)",
    )
    ap.add_argument("--out", default=str(ROOT / "reports" / "triangulation"))
    ap.add_argument(
        "--render-only", action="store_true", help="rewrite <out>.md from the existing <out>.json (no runs)"
    )
    a = ap.parse_args()
    if a.render_only:
        write_report(Path(a.out), json.loads(Path(a.out).with_suffix(".json").read_text()))
        print("wrote", Path(a.out).with_suffix(".md"))
        return
    prior = load_prior(a.prior)
    inputs = prepare(Path(a.data), Path(a.work))
    res = {
        "command": "python scripts/bench_triangulation.py " + " ".join(sys.argv[1:]),
        "version": __version__,
        "date": dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs ({cpu_model()}), numpy {np.__version__}, numba {numba_version()}",
        "prior": prior.identity(),
        "prior_lambdas": {str(k): v for k, v in prior.lambdas.items()},
        "defaults": TriangulationConfig(backend="numba").to_dict(),
        "repeats": a.repeats,
        "commands": [
            "ppp import-mocap <data>/cmu-asfamc/03 --out s03.h5",
            "ppp simulate s03.h5 --rig <data>/cameras/h36m-camera-parameters.json --subject S9 --noise typical --seed 0 --out p.npz  [--views 0,1]",
            "ppp triangulate p.npz --out poses3d.npz                                   # default: HT, robust, self-rooted",
            "ppp triangulate p.npz --out at.npz --method at --no-robust                # plain AT",
            "ppp triangulate p.npz --out ht.npz --no-robust --rooting at              # plain paper HT",
            "python scripts/bench_triangulation.py " + " ".join(sys.argv[1:]),
        ],
    }
    old = Path(a.out).with_suffix(".json")
    if a.reuse_accuracy and old.exists():
        prev = json.loads(old.read_text())
        res["accuracy"], res["ablation"] = prev["accuracy"], prev["ablation"]
        res["accuracy_from"] = prev.get("date")
    else:
        res["accuracy"] = accuracy(inputs, prior)
        res["ablation"] = ablation(inputs, prior)
    if not a.skip_speed:
        res["speed"] = speed(inputs, prior, a.speed_frames, a.repeats)
    write_report(Path(a.out), res)
    print("wrote", Path(a.out).with_suffix(".md"))


if __name__ == "__main__":
    main()
