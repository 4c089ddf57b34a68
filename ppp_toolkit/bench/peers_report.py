"""The peers part of ``ppp bench``: aniposelib side by side with ours, and the HT solve floor.

1. Adapter check on clean input (S9 and S11): aniposelib's projection and triangulation
   against ours (< 1 mm required before any aniposelib number is reported as trusted).
2. Every frame: LT, AT, AT robust, HT default and ``aniposelib triangulate`` on S03 and
   131, noise typical and hard, every seed: MPJPE, PA-MPJPE, PPP@0.2, NaN joints, f/s.
3. Segments: ``optim_points`` is slow (finite-difference Jacobians), so it runs on
   ``optim_frames`` contiguous frames of one trial per seed (seed i: trial i mod #trials,
   a different segment for each seed); every method is scored on exactly those frames
   (ours and aniposelib triangulate are per-frame methods: their full-sequence output
   restricted to the segment is what they produce on it).
4. The dense ``numpy.linalg.solve`` floor of HT's (F, 51, 51) systems (:func:`.peers.dense_floor`).
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np

from . import methods as M
from . import peers
from .common import REF_CONVENTION, Context, fmt_ci, header_md, md_table, t_interval, write_report
from .methods import run_method
from .runner import runner

SETS = ("s03", "b131")
#: temporal smoothing (ppp_toolkit.triangulation.temporal) of these per-frame methods; cut-off (Hz) chosen on S03
SMOOTH_GRID = (2.0, 3.0, 4.0, 6.0, 8.0, 12.0)
SMOOTH_BASES = ("ht_default", "at_rob")


def smooth_of(poses, pred, cutoff_hz):
    """``smooth_poses`` per trial (``action``) and ``frame_index`` run; ``(poses, seconds)``."""
    from ..triangulation.temporal import smooth_poses

    t = time.perf_counter()
    Y = smooth_poses(poses, pred.fps, cutoff_hz, sequences=pred.action, frame_index=pred.frame_index)
    return Y, time.perf_counter() - t


def _mpjpe(poses, pred):
    d = np.linalg.norm(poses - pred.joints3d_gt, axis=-1)
    return float(np.nanmean(d))


def slice_pred(pred, idx):
    idx = np.asarray(idx)
    cut = lambda a: None if a is None else a[idx]  # noqa: E731
    extra = {
        k: (v[idx] if isinstance(v, np.ndarray) and v.shape[:1] == pred.keypoints2d.shape[:1] else v)
        for k, v in pred.extra.items()
    }
    return replace(
        pred,
        keypoints2d=pred.keypoints2d[idx],
        confidence=pred.confidence[idx],
        joints3d_gt=cut(pred.joints3d_gt),
        keypoints2d_gt=cut(pred.keypoints2d_gt),
        subject=cut(pred.subject),
        action=cut(pred.action),
        frame_index=cut(pred.frame_index),
        extra=extra,
    )


def segments(pred, n: int, seeds) -> list[np.ndarray]:
    """Seed i -> ``n`` contiguous frames of trial i mod #trials (offset (i // #trials) * n)."""
    act = np.asarray(pred.action if pred.action is not None else np.zeros(len(pred.keypoints2d)))
    trials = list(dict.fromkeys(act.tolist()))
    out = []
    for i, _ in enumerate(seeds):
        fr = np.nonzero(act == trials[i % len(trials)])[0]
        m = min(n, len(fr))
        start = min((i // len(trials)) * m, len(fr) - m)
        out.append(fr[start : start + m])
    return out


def run_peers(ctx: Context):
    cfg = ctx.cfg
    t0 = time.perf_counter()
    ok = peers.available()
    payload: dict = {
        "convention": REF_CONVENTION,
        "aniposelib_available": ok,
        "optim_kw": dict(peers.OPTIM_KW, scale_smooth_on=peers.SMOOTH_ON, scale_smooth_off=0.0),
    }
    if ok:
        import aniposelib

        payload["aniposelib_version"] = getattr(aniposelib, "__version__", None) or _dist_version("aniposelib")
    # ---- 1. verification
    verify = {}
    if ok:
        from ..triangulation import triangulate

        for rig in ctx.rigs:
            ctx.progress(f"peers: verifying the aniposelib adapter on clean input, rig {rig}")
            pc = ctx.preds("s03", rig, "clean", cfg.seeds[0])
            verify[rig] = peers.verify(pc, triangulate(pc, method="lt").poses)
    payload["verify"] = verify
    trusted = ok and all(v["ok"] for v in verify.values())
    payload["trusted"] = trusted
    noises = [n for n in ("typical", "hard") if n in cfg.noises] or list(cfg.noises)
    # ---- 2. every frame
    run = runner(ctx)
    methods = [M.LT, M.AT, M.AT_ROB, M.default_ht(ctx.prior), M.SHT_DEFAULT] + ([M.ANI_TRI] if ok else [])
    full = {}

    def poses(noise, s, seed, m):
        return run.poses[run.key(s, "S9", noise, seed, m)]

    for noise in noises:
        for s in SETS:
            for m in methods:
                ctx.progress(f"peers: {s} {noise}: {m.label}")
                recs = []
                for seed in cfg.seeds:
                    rec = dict(run.run(s, "S9", noise, seed, m, keep=True))
                    rec["fps"] = rec["frames"] / rec["seconds"] if rec["seconds"] > 0 else None
                    recs.append(rec)
                full.setdefault(noise, {}).setdefault(s, {})[m.key] = _agg(recs, m)
    # ---- 2b. temporal smoothing of HT default / AT robust: cut-off chosen on S03 (mean MPJPE over typical + hard)
    bases = {m.name: m for m in methods if m.name in SMOOTH_BASES}
    tune = {}
    for name, m in bases.items():
        grid = {}
        for hz in SMOOTH_GRID:
            vals = []
            for noise in noises:
                for seed in cfg.seeds:
                    pred = ctx.preds("s03", "S9", noise, seed)
                    vals.append(_mpjpe(smooth_of(poses(noise, "s03", seed, m), pred, hz)[0], pred))
            grid[hz] = float(np.mean(vals))
        best = min(grid, key=grid.get)
        tune[name] = {"grid_mpjpe_mm": {f"{k:g}": v for k, v in grid.items()}, "cutoff_hz": best}
    payload["smoothing"] = {
        "grid_hz": list(SMOOTH_GRID),
        "tuned_on": "s03",
        "noises": list(noises),
        "criterion": "mean MPJPE over S03 (tuning) whole sequences, noises and seeds",
        "per_method": tune,
    }
    smooth_methods = {}
    for name, m in bases.items():
        hz = tune[name]["cutoff_hz"]
        base = m.label.split(" (")[0] if name == "ht_default" else m.label
        lab = ("HT default" if name == "ht_default" else base) + f" + temporal smoothing (Butterworth {hz:g} Hz)"
        smooth_methods[name] = (f"{name}_smooth", lab, hz)
        for noise in noises:
            for s in SETS:
                ctx.progress(f"peers: {s} {noise}: {lab}")
                recs = []
                for seed in cfg.seeds:
                    pred = ctx.preds(s, "S9", noise, seed)
                    base_rec = run.run(s, "S9", noise, seed, m, keep=True)
                    Y, secs = smooth_of(poses(noise, s, seed, m), pred, hz)
                    rec = ctx.score(Y, pred)
                    tot = base_rec["seconds"] + secs
                    rec["fps"] = base_rec["frames"] / tot if tot > 0 else None
                    recs.append(rec)
                full[noise][s][f"{name}_smooth"] = _agg(recs, None, lab, f"{name}_smooth")
    payload["full"] = full
    # ---- 3. segments with optim_points
    seg = {}
    if ok:
        plan = [(s, n) for s, n in cfg.optim_plan if n in noises and s in SETS]
        for s, noise in plan:
            rows = {}
            pred0 = ctx.preds(s, "S9", noise, cfg.seeds[0])
            segs = segments(pred0, cfg.optim_frames, cfg.seeds)
            per = {m.key: [] for m in methods}
            per["optim_on"], per["optim_off"], per["sht_seg"] = [], [], []
            for key, _, _ in smooth_methods.values():
                per[key] = []
            for i, seed in enumerate(cfg.seeds):
                pred = ctx.preds(s, "S9", noise, seed)
                idx = segs[i]
                ps = slice_pred(pred, idx)
                for m in methods:
                    per[m.key].append(ctx.score(poses(noise, s, seed, m)[idx], ps))
                for name, (key, _, hz) in smooth_methods.items():  # smoothed on the segment alone, like optim_points
                    per[key].append(ctx.score(smooth_of(poses(noise, s, seed, bases[name])[idx], ps, hz)[0], ps))
                # STHT on the segment alone (it sees only those frames, as optim_points does)
                t_seg = time.perf_counter()
                Yseg = run_method(M.SHT_DEFAULT, ps, ctx.prior)[0]
                rec = ctx.score(Yseg, ps)
                rec["fps"] = len(idx) / (time.perf_counter() - t_seg)
                per["sht_seg"].append(rec)
                init = poses(noise, s, seed, M.ANI_TRI)[idx]
                for smooth, key in ((True, "optim_on"), (False, "optim_off")):
                    ctx.progress(
                        f"peers: {s} {noise} seed {seed}: aniposelib optim_points, smoothing "
                        f"{'on' if smooth else 'off'}, {len(idx)} frames"
                    )
                    Y, secs = peers.anipose_optim(pred, idx, smooth, init=init)
                    rec = ctx.score(Y, ps)
                    rec["fps"] = len(idx) / secs if secs > 0 else None
                    per[key].append(rec)
            for m in methods:
                rows[m.key] = _agg(per[m.key], m)
                rows[m.key]["fps"] = full[noise][s][m.key]["fps"]  # speed from the whole sequence
            for key, lab, _ in smooth_methods.values():
                rows[key] = _agg(per[key], None, lab, key)
                rows[key]["fps"] = full[noise][s][key]["fps"]
            rows["sht_seg"] = _agg(per["sht_seg"], None, "STHT default on the segment alone", "sht_seg")
            rows["optim_on"] = _agg(
                per["optim_on"],
                None,
                "aniposelib optim_points, limb lengths + temporal smoothing (scale_smooth 4)",
                "optim_on",
            )
            rows["optim_off"] = _agg(
                per["optim_off"],
                None,
                "aniposelib optim_points, limb lengths, no smoothing (scale_smooth 0)",
                "optim_off",
            )
            seg.setdefault(noise, {})[s] = {
                "frames_per_seed": int(cfg.optim_frames),
                "segments": [[int(a[0]), int(a[-1])] for a in segs],
                "rows": rows,
            }
    payload["segments"] = seg
    ctx.peers_segments = {}
    for noise, by_set in seg.items():
        for s, d in by_set.items():
            for k in ("optim_on", "optim_off"):
                ctx.peers_segments[f"{k}/{s}/{noise}"] = {
                    "label": d["rows"][k]["label"] + f" ({s}, {noise})",
                    "frames": cfg.optim_frames,
                    "fps": d["rows"][k]["fps"],
                }
    # ---- 4. the floor
    ctx.progress("peers: dense numpy.linalg.solve floor of the HT systems")
    payload["floor"] = floor(ctx)
    payload["seconds"] = time.perf_counter() - t0
    headline = make_headline(payload, ctx)
    payload["headline"] = headline
    from . import plots

    png = None
    if ok and seg:
        nz = next((n for n in ("typical", "hard") if "b131" in seg.get(n, {})), None)
    if ok and seg and nz is not None:
        rows = []
        colors = {
            "lt": "#9e9e9e",
            "at": "#4575b4",
            "at_rob": "#74add1",
            "ht_default": "#d73027",
            "ani_tri": "#1a9850",
            "optim_on": "#006837",
            "optim_off": "#a6d96a",
            "ht_default_smooth": "#7f0000",
            "at_rob_smooth": "#08306b",
        }
        for k, e in seg[nz]["b131"]["rows"].items():
            tag = e.get("tag") or k
            rows.append(
                {
                    "label": e["label"],
                    "fps": e.get("fps"),
                    "mpjpe": e["mpjpe"],
                    "color": colors.get(tag),
                    "marker": "s" if tag.startswith("optim") or tag == "ani_tri" else "o",
                }
            )
        png = plots.accuracy_speed(
            rows,
            cfg.out / "bench_peers.png",
            f"CMU 131 (held out), S9, noise '{nz}': accuracy vs speed, ours vs aniposelib",
        )
        payload["plots"] = {"accuracy_speed": png.name}
    md = render_md(ctx, payload)
    files = write_report(cfg.out, "bench_peers", md, payload, ctx)
    return files + ([png] if png else []), headline


def _dist_version(name):
    try:
        from importlib.metadata import version

        return version(name)
    except Exception:  # noqa: BLE001
        return None


def _agg(recs, m: M.Method | None, label: str | None = None, tag: str | None = None) -> dict:
    fps = [r.get("fps") for r in recs if r.get("fps")]
    return {
        "label": label or m.label,
        "tag": tag or (m.name if m else None),
        "mpjpe": t_interval([r["mpjpe"] for r in recs]),
        "pa_mpjpe": t_interval([r["pa_mpjpe"] for r in recs]),
        "median_err": t_interval([r.get("median_err") for r in recs]),
        "ppp@0.2": t_interval([r.get("ppp@0.2") for r in recs]),
        "nan_joints": t_interval([r["nan_joints"] for r in recs]),
        "fps": float(np.median(fps)) if fps else None,
    }


def floor(ctx: Context) -> dict:
    cached = getattr(ctx, "floor_result", None)
    if cached is not None:
        return cached
    from ..triangulation import triangulate
    from .common import tile_frames

    pred = ctx.preds("s03", "S9", "typical", ctx.cfg.seeds[0])
    res = peers.dense_floor(pred, ctx.prior, ctx.cfg.floor_frames, repeats=ctx.cfg.repeats)
    big = replace(
        pred,
        keypoints2d=tile_frames(pred.keypoints2d, res["frames"]),
        confidence=tile_frames(pred.confidence, res["frames"]),
        joints3d_gt=None,
        keypoints2d_gt=None,
        subject=None,
        action=None,
        frame_index=None,
        extra={},
    )
    for key, kw in (
        ("ht_plain", dict(robust=False)),
        ("ht_plain_metric", dict(robust=False, normalization="metric")),
        ("ht_default", {}),
    ):
        ts = []
        for _ in range(ctx.cfg.repeats):
            t = time.perf_counter()
            triangulate(big, method="ht", prior=ctx.prior, **kw)
            ts.append(time.perf_counter() - t)
        res[key] = {"seconds": ts, "fps": res["frames"] / float(np.median(ts))}
    ctx.floor_result = res
    return res


def make_headline(P: dict, ctx: Context) -> dict:
    """The main comparison for the README: AT vs HT vs aniposelib, MPJPE / PPP@0.2 / f/s."""
    out = {}
    for noise, by_set in P.get("full", {}).items():
        for s, rows in by_set.items():
            d = {}
            for k, e in rows.items():
                d[e.get("tag") or k] = {
                    "label": e["label"],
                    "mpjpe": e["mpjpe"]["mean"],
                    "mpjpe_ci": e["mpjpe"]["half"],
                    "ppp@0.2": e["ppp@0.2"]["mean"],
                    "fps": e["fps"],
                }
            segrows = P.get("segments", {}).get(noise, {}).get(s, {}).get("rows", {})
            for k in ("optim_on", "optim_off"):
                if k in segrows:
                    e = segrows[k]
                    d[k] = {
                        "label": e["label"] + f" ({P['segments'][noise][s]['frames_per_seed']} frames/seed)",
                        "mpjpe": e["mpjpe"]["mean"],
                        "mpjpe_ci": e["mpjpe"]["half"],
                        "ppp@0.2": e["ppp@0.2"]["mean"],
                        "fps": e["fps"],
                    }
            out[f"{s}/{noise}"] = d
    return out


HEAD = ["method", "MPJPE (mm)", "PA-MPJPE (mm)", "median joint error (mm)", "PPP@0.2 %", "NaN joints %", "f/s"]


def _row(e, fps=True):
    r = [
        e["label"],
        fmt_ci(e["mpjpe"]),
        fmt_ci(e["pa_mpjpe"]),
        fmt_ci(e.get("median_err")),
        fmt_ci(e["ppp@0.2"], 100),
        fmt_ci(e["nan_joints"], 100, 2),
    ]
    if fps:
        r.append("–" if not e.get("fps") else f"{e['fps']:,.0f}" if e["fps"] >= 100 else f"{e['fps']:.1f}")
    return r


def render_md(ctx: Context, P: dict) -> str:
    cfg = ctx.cfg
    L = [
        header_md(
            "Peers: aniposelib side by side with ppp_toolkit",
            ctx,
            [
                f"- aniposelib {P.get('aniposelib_version') or '(not installed)'}; fed exactly the same 2D points (NaN = missing) "
                "and the same cameras (adapter: `ppp_toolkit/bench/peers.py`); confidences are used by AT/HT and as "
                "`scores` by optim_points; aniposelib triangulate uses every view with weight 1",
                f"- optim_points settings: {P['optim_kw']} (aniposelib's defaults; smoothing off = scale_smooth 0), "
                "initialised with aniposelib triangulate (as anipose does; init time not counted)",
                "- f/s: frames per second on this shared 2-core machine, median over seeds; ours and aniposelib triangulate "
                "over whole sequences (JAX warm: compile time excluded), optim_points over its segments",
                f"- statistics: mean ± 95 % t-interval over seeds {list(cfg.seeds)}; S03 = tuning subject, 131 = held out",
                f"- joint convention: `{REF_CONVENTION}` (mocap joint centres) for every row here; detector-style "
                "(`openpose`) rows: `bench_tables.md` tables 1 and 4",
            ],
        )
    ]
    L.append(
        "\n## 1. Adapter check on clean input\n\nCameras converted from our rig (mm; Rodrigues rvec; same "
        "OpenCV distortion).  Required: triangulation within 1 mm of our LT everywhere.\n"
    )
    if P["verify"]:
        rows = [
            [
                rig,
                v["frames"],
                f"{v['projection_max_px']:.2e}",
                f"{v['triangulation_max_mm']:.2e}",
                f"{v['triangulation_mean_mm']:.2e}",
                f"{v['mpjpe_vs_gt_mm']:.2e}",
                "yes" if v["ok"] else "**NO**",
            ]
            for rig, v in P["verify"].items()
        ]
        L.append(
            md_table(
                [
                    "rig",
                    "frames",
                    "max projection diff (px)",
                    "max 3D diff vs our LT (mm)",
                    "mean 3D diff (mm)",
                    "aniposelib MPJPE vs GT (mm)",
                    "passed",
                ],
                rows,
            )
        )
        if not P["trusted"]:
            L.append("\n**The adapter check failed: the aniposelib numbers below are not trustworthy.**\n")
    else:
        L.append("aniposelib is not installed (`pip install 'ppp_toolkit[bench]'`): peer rows skipped.\n")
    L.append(
        "\n## 2. Whole sequences\n\nReading guide: MPJPE is a mean, so a few points placed very far away dominate "
        "it; the median joint error shows the typical case.  aniposelib triangulate solves the homogeneous DLT "
        "(SVD) with every view at weight 1, so one gross 2D error can put a point metres away; LT also weights "
        "every view equally but solves the inhomogeneous least-squares problem.\n"
    )
    for noise, by_set in P["full"].items():
        for s, rows in by_set.items():
            e = ctx.sets[s]
            L.append(f"\n### {e.label} ({e.role}, {e.n_frames} frames), rig S9, noise `{noise}`\n")
            L.append(md_table(HEAD, [_row(x) for x in rows.values()]))
    sm = P.get("smoothing")
    if sm and sm.get("per_method"):
        L.append(
            "\n### Temporal smoothing: the cut-off, chosen on S03 (tuning) only\n\n"
            "`+ temporal smoothing` rows: the method's per-frame output post-processed by "
            "`ppp_toolkit.triangulation.temporal.smooth_poses` (`ppp triangulate --smooth HZ`): per trial, an "
            "isolated-3D-outlier step (Hampel-type, 7 frames), then a zero-phase 4th-order Butterworth low-pass "
            "with the cut-off in Hz (so the same filter at 30 and 120 fps).  The cut-off minimises the mean "
            f"MPJPE over the S03 whole sequences (noises {', '.join(sm['noises'])}, every seed); 131 is never "
            "used for the choice.  f/s of these rows: triangulation + smoothing.  Grid (MPJPE, mm, S03):\n"
        )
        names = list(sm["per_method"])
        hz = [f"{h:g}" for h in sm["grid_hz"]]
        rows = [
            [f"{h} Hz"]
            + [
                f"{sm['per_method'][n]['grid_mpjpe_mm'][h]:.2f}"
                + (" **(chosen)**" if f"{sm['per_method'][n]['cutoff_hz']:g}" == h else "")
                for n in names
            ]
            for h in hz
        ]
        L.append(
            md_table(
                ["cut-off"]
                + [{"ht_default": "HT default", "at_rob": "AT robust"}.get(n, n) + " + smoothing" for n in names],
                rows,
            )
        )
    if P["segments"]:
        L.append(
            f"\n## 3. Segments: with aniposelib optim_points\n\n{cfg.optim_frames} contiguous frames per seed "
            "(seed i: trial i mod #trials); every method scored on the same frames.  Ours and aniposelib "
            "triangulate: f/s from the whole sequence.  Plot: `bench_peers.png` (131, typical).\n\n"
            "What optim_points uses that ours does not: temporal smoothness over the segment and limb lengths "
            "held constant over it (estimated from the segment itself); ours is per frame, with a population "
            "prior.  The smoothness term is stronger at 120 fps (131) than at 30 fps (S03), where poses move "
            "4x more between frames.  It starts from aniposelib triangulate, so gross 2D errors that throw "
            "that start far off can leave it there (the `hard` rows).  The `+ temporal smoothing` rows "
            "are smoothed on the segment alone (the same frames optim_points sees), with the cut-off chosen "
            "above on S03 whole sequences.\n"
        )
        for noise, by_set in P["segments"].items():
            for s, d in by_set.items():
                e = ctx.sets[s]
                L.append(
                    f"\n### {e.label} ({e.role}), rig S9, noise `{noise}`; segments (first, last frame) {d['segments']}\n"
                )
                L.append(md_table(HEAD, [_row(x) for x in d["rows"].values()]))
    f = P["floor"]
    L.append(
        "\n## 4. Speed floor for HT: a bare batched `numpy.linalg.solve`\n\n"
        f"The (F, {f['system_size']}, {f['system_size']}) systems of {f['frames']:,} frames (S03 typical, tiled), "
        "built with the public lower-level functions exactly as HT builds them (plain, metric rows, up = +z, the "
        "prior's hops/λ/D); the dense solution matches `triangulate(method='ht', robust=False, "
        f"normalization='metric', up=+z)` to {_fmt_diff(f['max_diff_vs_ht_mm'])} mm.  Times: median of "
        f"{len(f['solve_seconds'])}.\n"
    )
    rows = [
        ["numpy.linalg.solve only (the floor)", f"{f['fps']:,.0f}", f"{1e3 * f['solve_median_s'] / f['frames']:.4f}"],
        [
            "  + building the dense systems",
            f"{f['frames'] / (f['solve_median_s'] + f['build_seconds']):,.0f}",
            f"{1e3 * (f['solve_median_s'] + f['build_seconds']) / f['frames']:.4f}",
        ],
    ]
    for k, lab in (
        ("ht_plain_metric", "triangulate HT plain, metric rows (the same systems, end to end)"),
        ("ht_plain", "triangulate HT plain (angle rows)"),
        ("ht_default", "triangulate HT default (robust)"),
    ):
        if k in f:
            rows.append([lab, f"{f[k]['fps']:,.0f}", f"{1e3 / f[k]['fps']:.4f}"])
    L.append(md_table(["what", "frames / s", "ms / frame"], rows))
    return "\n".join(L) + "\n"


def _fmt_diff(x):
    return f"{x:.1e}" if isinstance(x, float) else str(x)
