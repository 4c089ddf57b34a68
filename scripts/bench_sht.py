#!/usr/bin/env python
"""Benchmark of the spatio-temporal holistic triangulation (``method="sht"``): writes reports/sht.md + sht.json.

Usage (repository root): ``.venv/bin/python scripts/bench_sht.py [--data ../shared/data] [--out reports]
[--seeds 0,1,2] [--optim-seeds 0,1,2]``

Sections (the data preparation, segment choice, scoring and the aniposelib adapter are those of
``ppp bench --only peers``: :mod:`ppp_toolkit.bench.common`, :mod:`ppp_toolkit.bench.peers_report`,
:mod:`ppp_toolkit.bench.peers`):

1. whole sequences, CMU 03 (tuning, ASF/AMC at 30 fps) and CMU 131 (held out, BVH at 120 fps), rig
   Human3.6M S9, noise typical / hard, every seed: HT default, HT + ``smooth_poses`` (2, 3, 4 Hz),
   STHT default, STHT ``temporal_order=1``, STHT ``bone_weight=0``;
2. the 100-frame segments of bench_peers section 3: aniposelib ``optim_points`` (smoothing on) vs
   STHT on the segment alone and STHT of the whole sequence scored on the segment;
3. detector-style joints (``openpose`` convention), typical noise: HT, HT + smoothing, STHT.
"""

from __future__ import annotations

import argparse
import hashlib
import shlex
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))

import ppp_toolkit as ppp  # noqa: E402
from ppp_toolkit.bench import peers  # noqa: E402
from ppp_toolkit.bench.common import BenchConfig, Context, fmt_ci, header_md, md_table, t_interval, write_report  # noqa: E402
from ppp_toolkit.bench.peers_report import segments, slice_pred, smooth_of  # noqa: E402

SETS = ("s03", "b131")
NOISES = ("typical", "hard")
RIG = "S9"
SMOOTH_HZ = (2.0, 3.0, 4.0)
SEG_FRAMES = 100  # bench_peers' optim_frames
#: (key, label, extra triangulate kwargs) of the STHT rows
STHT_ROWS = (
    ("sht_default", "STHT default (cut-off 4 Hz, order 2, bone weight 0.2, prior weight 0.2)", {}),
    (
        "sht_prior1",
        "STHT prior_weight=1, bone_weight=0.3 (the previous defaults)",
        {"prior_weight": 1.0, "bone_weight": 0.3},
    ),
    ("sht_prior0", "STHT prior_weight=0 (no prior in the joint solve)", {"prior_weight": 0.0}),
    ("sht_order1", "STHT temporal_order=1", {"temporal_order": 1}),
    ("sht_bw0", "STHT bone_weight=0", {"bone_weight": 0.0}),
)
HEAD = ["method", "MPJPE (mm)", "PA-MPJPE (mm)", "median joint error (mm)", "PPP@0.2 %", "NaN joints %", "f/s"]


def tuned_cutoff(out: Path) -> float:
    """The HT smoothing cut-off bench_peers chose on S03 (its JSON), else 2 Hz."""
    import json

    try:
        d = json.loads((out / "bench_peers.json").read_text())
        return float(d["smoothing"]["per_method"]["ht_default"]["cutoff_hz"])
    except Exception:  # noqa: BLE001 - the report may be missing; 2 Hz is its last value
        return 2.0


def tri(pred, prior, **kw):
    """``ppp.triangulate`` timed: ``(result, seconds)``."""
    t = time.perf_counter()
    r = ppp.triangulate(pred, prior=prior, **kw)
    return r, time.perf_counter() - t


def sht_stats(res, secs):
    tm = res.summary.get("temporal", {}) or {}
    st = float(tm.get("seconds", np.nan))
    return {
        "sht_stage_s": st,
        "per_frame_stage_s": secs - st,
        "cg_steps_total": tm.get("cg_steps_total"),
        "cg_steps_max": tm.get("cg_steps_max"),
        "windows": tm.get("windows"),
        "bridged_frames": tm.get("bridged_frames"),
    }


def agg(recs, label, key):
    med = lambda k: (  # noqa: E731
        float(np.median([r[k] for r in recs if r.get(k) is not None]))
        if any(r.get(k) is not None for r in recs)
        else None
    )
    out = {
        "label": label,
        "key": key,
        "mpjpe": t_interval([r["mpjpe"] for r in recs]),
        "pa_mpjpe": t_interval([r["pa_mpjpe"] for r in recs]),
        "median_err": t_interval([r.get("median_err") for r in recs]),
        "ppp@0.2": t_interval([r.get("ppp@0.2") for r in recs]),
        "nan_joints": t_interval([r["nan_joints"] for r in recs]),
        "fps": med("fps"),
        "seconds": med("seconds"),
    }
    for k in ("sht_stage_s", "per_frame_stage_s", "cg_steps_total", "cg_steps_max"):
        if any(k in r for r in recs):
            out[k] = med(k)
    return out


def whole(ctx, s, noise, seeds, convention, tuned, variants, keep):
    """Section 1 / 3 rows of one (set, noise, convention); ``keep`` collects poses for section 2."""
    per: dict = {}
    labels = {}
    for seed in seeds:
        pred = ctx.preds(s, RIG, noise, seed, convention)
        F = pred.keypoints2d.shape[0]
        r, secs = tri(pred, ctx.prior, method="ht")
        rec = ctx.score(r.poses, pred) | {"seed": seed, "seconds": secs, "fps": F / secs}
        per.setdefault("ht", []).append(rec)
        labels["ht"] = "HT default (per frame)"
        keep[(s, noise, seed, "ht")] = (r.poses, secs)
        for hz in SMOOTH_HZ:
            Y, ss = smooth_of(r.poses, pred, hz)
            k = f"ht_smooth_{hz:g}"
            labels[k] = f"HT default + smooth_poses {hz:g} Hz" + (
                " (bench_peers' tuned cut-off)" if hz == tuned else ""
            )
            per.setdefault(k, []).append(ctx.score(Y, pred) | {"seconds": secs + ss, "fps": F / (secs + ss)})
        for key, lab, kw in variants:
            res, secs = tri(pred, ctx.prior, method="sht", **kw)
            rec = ctx.score(res.poses, pred) | {"seed": seed, "seconds": secs, "fps": F / secs} | sht_stats(res, secs)
            per.setdefault(key, []).append(rec)
            labels[key] = lab
            if key == "sht_default":
                keep[(s, noise, seed, key)] = (res.poses, secs)
        ctx.progress(f"  {convention} {s} {noise} seed {seed}: done")
    return {k: agg(v, labels[k], k) | {"per_seed": v} for k, v in per.items()}


def seg_part(ctx, s, noise, seeds, optim_seeds, tuned, keep, whole_rows):
    pred0 = ctx.preds(s, RIG, noise, seeds[0])
    segs = segments(pred0, SEG_FRAMES, seeds)
    per: dict = {}
    for i, seed in enumerate(seeds):
        pred = ctx.preds(s, RIG, noise, seed)
        idx = segs[i]
        ps = slice_pred(pred, idx)
        n = len(idx)
        Yht, _ = keep[(s, noise, seed, "ht")]
        per.setdefault("ht", []).append(ctx.score(Yht[idx], ps))
        per.setdefault("ht_smooth_seg", []).append(ctx.score(smooth_of(Yht[idx], ps, tuned)[0], ps))
        Ysht, _ = keep[(s, noise, seed, "sht_default")]
        per.setdefault("sht_whole", []).append(ctx.score(Ysht[idx], ps))
        res, secs = tri(ps, ctx.prior, method="sht")
        per.setdefault("sht_seg", []).append(
            ctx.score(res.poses, ps) | {"seed": seed, "fps": n / secs, "seconds": secs} | sht_stats(res, secs)
        )
        if seed in optim_seeds:
            ctx.progress(f"  segments {s} {noise} seed {seed}: aniposelib optim_points ({n} frames)")
            Y, secs = peers.anipose_optim(pred, idx, smooth=True)
            per.setdefault("optim_on", []).append(ctx.score(Y, ps) | {"seed": seed, "fps": n / secs, "seconds": secs})
    labels = {
        "ht": "HT default (whole-sequence run, scored on the segment)",
        "ht_smooth_seg": f"HT default + smooth_poses {tuned:g} Hz on the segment alone",
        "sht_whole": "STHT default on the whole sequence, scored on the segment",
        "sht_seg": "STHT default on the segment alone",
        "optim_on": "aniposelib optim_points, limb lengths + temporal smoothing (scale_smooth 4), on the segment",
    }
    rows = {k: agg(v, labels[k], k) | {"per_seed": v} for k, v in per.items()}
    rows["ht"]["fps"] = whole_rows["ht"]["fps"]
    rows["ht_smooth_seg"]["fps"] = whole_rows[f"ht_smooth_{tuned:g}"]["fps"]
    rows["sht_whole"]["fps"] = whole_rows["sht_default"]["fps"]
    return {"segments": [[int(a[0]), int(a[-1])] for a in segs], "optim_seeds": list(optim_seeds), "rows": rows}


def _fps(x):
    return "–" if not x else f"{x:,.0f}" if x >= 100 else f"{x:.1f}"


def _row(e):
    return [
        e["label"],
        fmt_ci(e["mpjpe"]),
        fmt_ci(e["pa_mpjpe"]),
        fmt_ci(e.get("median_err")),
        fmt_ci(e["ppp@0.2"], 100),
        fmt_ci(e["nan_joints"], 100, 2),
        _fps(e.get("fps")),
    ]


def _m(e):
    return fmt_ci(e["mpjpe"]) if e else "–"


def render(ctx, P):
    tuned = P["tuned_cutoff_hz"]
    sets = ctx.sets
    role = lambda s: f"{sets[s].label} ({sets[s].role})"  # noqa: E731
    L = [
        header_md(
            "STHT: spatio-temporal holistic triangulation vs HT, HT + smoothing and aniposelib optim_points",
            ctx,
            [
                f"- script: `scripts/bench_sht.py`; total run time {P['seconds']:.0f} s",
                "- tracked files with uncommitted edits (others') at run time: "
                + (", ".join(f"`{f}`" for f in P["dirty_files"]) or "none")
                + (
                    "; **the triangulation code run here has uncommitted edits** (sha256 of its files in the JSON)"
                    if any("triangulation" in f for f in P["dirty_files"])
                    else "; none under `ppp_toolkit/triangulation/` (sha256 of the sht files in the JSON)"
                ),
                f"- rig Human3.6M {RIG} (4 views); seeds {P['seeds']} (aniposelib optim_points: seeds {P['optim_seeds']}); "
                "mean ± 95 % t-interval over seeds",
                "- **CMU 03 = tuning subject** (STHT's defaults and the smoothing cut-off were chosen on it); "
                "**CMU 131 = held out** (never used for any choice)",
                f"- STHT defaults: {P['sht_defaults']}",
                f"- aniposelib {P.get('aniposelib_version')}, optim_points settings {P['optim_kw']} "
                "(initialised with aniposelib triangulate of the segment, init time not counted)",
            ],
        ),
        "\n## Reading guide\n",
        "- MPJPE is a mean: a few joints placed far away dominate it; the median joint error is the typical "
        "case; PA-MPJPE is after a per-frame Procrustes alignment; PPP@0.2 is the share of frames whose pose "
        "is plausible under the prior (higher is better); NaN % is the share of joints left unplaced.",
        "- f/s: frames per second of the whole `ppp.triangulate` call (HT + smoothing: triangulate + "
        "`smooth_poses`), median over seeds, on this shared 2-core machine (kernels warmed up first).  "
        "STHT's own stage (`res.summary['temporal']['seconds']`) and the per-frame HT start it refines are "
        "listed separately.",
        "- HT is per frame; `smooth_poses` and STHT use time.  The `smooth_poses` cut-off that bench_peers "
        f"tuned on CMU 03 is {tuned:g} Hz; 3 and 4 Hz are shown for reference (choosing the best of them "
        "per row after seeing the numbers would be tuning on the test data; on 131 it is an oracle).",
        "- Section 2 segments are bench_peers section 3's (seed i: trial i mod #trials, 100 contiguous "
        "frames): aniposelib optim_points is too slow for whole sequences.  `on the segment alone` = the "
        "method only sees those 100 frames (as optim_points does); `whole sequence, scored on the segment` = "
        "what a user running it on the full recording gets on those frames.",
        "",
        "## Summary (MPJPE, mm)\n",
    ]
    rows = []
    for conv in P["whole"]:
        for s in SETS:
            for noise, d in P["whole"][conv].get(s, {}).items():
                best = min((k for k in d if k.startswith("ht_smooth")), key=lambda k: d[k]["mpjpe"]["mean"])
                sg = P["segments"].get(s, {}).get(noise, {}).get("rows", {}) if conv == "mocap" else {}
                rows.append(
                    [
                        role(s),
                        noise,
                        conv,
                        _m(d["ht"]),
                        _m(d[f"ht_smooth_{tuned:g}"]),
                        f"{_m(d[best])} ({d[best]['label'].split('smooth_poses ')[1].split(' ')[0]} Hz)",
                        _m(d["sht_default"]),
                        _m(sg.get("optim_on")),
                        _m(sg.get("sht_seg")),
                        _m(sg.get("sht_whole")),
                    ]
                )
    L.append(
        md_table(
            [
                "data",
                "noise",
                "joints",
                "HT",
                f"HT + smooth {tuned:g} Hz (tuned)",
                "HT + smooth, best of 2/3/4 Hz",
                "STHT default",
                "segments: aniposelib optim",
                "segments: STHT on segment",
                "segments: STHT whole seq.",
            ],
            rows,
        )
    )
    L.append("\n## 1. Whole sequences, mocap joints\n")
    for s in SETS:
        for noise, d in P["whole"]["mocap"][s].items():
            L.append(f"\n### {role(s)}, {sets[s].n_frames} frames, noise `{noise}`\n")
            L.append(md_table(HEAD, [_row(e) for e in d.values()]))
    L.append(
        "\n### STHT stage times (median over seeds)\n\n"
        "`per-frame HT start` = whole call − STHT stage; CG steps: total over rounds × windows, and the "
        "largest single solve.\n"
    )
    rows = []
    for conv in P["whole"]:
        for s in SETS:
            for noise, d in P["whole"][conv].get(s, {}).items():
                for k, e in d.items():
                    if "sht_stage_s" in e:
                        rows.append(
                            [
                                role(s),
                                noise,
                                conv,
                                e["label"],
                                f"{e['seconds']:.2f}",
                                f"{e['per_frame_stage_s']:.2f}",
                                f"{e['sht_stage_s']:.2f}",
                                f"{d['ht']['seconds']:.3f}",
                                f"{e['cg_steps_total']:.0f} / {e['cg_steps_max']:.0f}",
                            ]
                        )
    L.append(
        md_table(
            [
                "data",
                "noise",
                "joints",
                "method",
                "whole call (s)",
                "per-frame HT start (s)",
                "STHT stage (s)",
                "HT alone (s)",
                "CG steps total / max",
            ],
            rows,
        )
    )
    L.append(
        f"\n## 2. Segments ({SEG_FRAMES} frames, bench_peers section 3), mocap joints\n\n"
        "f/s of the rows run on the whole sequence: from the whole sequence (section 1); of the segment "
        "rows: frames of the segment / seconds.\n"
    )
    for s in SETS:
        for noise, d in P["segments"].get(s, {}).items():
            L.append(f"\n### {role(s)}, noise `{noise}`; segments (first, last frame) {d['segments']}\n")
            L.append(md_table(HEAD, [_row(e) for e in d["rows"].values()]))
    L.append("\n## 3. Detector-style joints (`openpose` convention), noise `typical`\n")
    for s in SETS:
        for noise, d in P["whole"].get("openpose", {}).get(s, {}).items():
            L.append(f"\n### {role(s)}, {sets[s].n_frames} frames, noise `{noise}`, `openpose` joints\n")
            L.append(md_table(HEAD, [_row(e) for e in d.values()]))
    if P.get("notes"):
        L.append("\n## Notes\n")
        L += [f"- {n}" for n in P["notes"]]
    return "\n".join(L) + "\n"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=ROOT / "reports")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--optim-seeds", default=None, help="seeds with aniposelib optim_points (default: --seeds)")
    a = ap.parse_args(argv)
    seeds = tuple(int(x) for x in a.seeds.split(","))
    optim_seeds = tuple(int(x) for x in a.optim_seeds.split(",")) if a.optim_seeds else seeds
    argv = sys.argv[1:] if argv is None else argv
    cmd = shlex.join([".venv/bin/python", "scripts/bench_sht.py", *argv])
    cfg = BenchConfig(
        out=a.out, data=a.data, seeds=seeds, noises=NOISES, rigs=(RIG,), conventions=("mocap", "openpose"), command=cmd
    )
    t0 = time.perf_counter()
    ctx = Context(cfg, progress=lambda m: print(f"[{time.perf_counter() - t0:6.1f} s] {m}", flush=True))
    tuned = tuned_cutoff(a.out)
    dirty = subprocess.run(
        ["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT, capture_output=True, text=True
    )
    from ppp_toolkit.triangulation.spatiotemporal import DEFAULTS as SHT_DEFAULTS

    # warm-up (untimed): numba kernels and the sht path on a small slice of each set
    for s in SETS:
        p = slice_pred(ctx.preds(s, RIG, "typical", seeds[0]), np.arange(200))
        tri(p, ctx.prior, method="ht")
        tri(p, ctx.prior, method="sht")
    P: dict = {
        "seeds": list(seeds),
        "optim_seeds": list(optim_seeds),
        "tuned_cutoff_hz": tuned,
        "smooth_hz": list(SMOOTH_HZ),
        "sht_defaults": dict(SHT_DEFAULTS),
        "dirty_files": [ln[3:] for ln in dirty.stdout.splitlines()],
        "optim_kw": dict(peers.OPTIM_KW, scale_smooth=peers.SMOOTH_ON),
        "notes": [],
        "code_sha256": {
            f: hashlib.sha256((ROOT / f).read_bytes()).hexdigest()
            for f in (
                "ppp_toolkit/triangulation/spatiotemporal.py",
                "ppp_toolkit/triangulation/pipeline.py",
                "ppp_toolkit/triangulation/temporal.py",
            )
        },
    }
    try:
        import aniposelib

        P["aniposelib_version"] = getattr(aniposelib, "__version__", None)
    except ImportError:
        P["aniposelib_version"] = None
    keep: dict = {}
    P["whole"] = {"mocap": {}, "openpose": {}}
    for s in SETS:
        for noise in NOISES:
            ctx.progress(f"whole sequences: mocap {s} {noise}")
            P["whole"]["mocap"].setdefault(s, {})[noise] = whole(ctx, s, noise, seeds, "mocap", tuned, STHT_ROWS, keep)
    P["segments"] = {}
    if P["aniposelib_version"] is not None or peers.available():
        for s in SETS:
            for noise in NOISES:
                ctx.progress(f"segments: {s} {noise}")
                P["segments"].setdefault(s, {})[noise] = seg_part(
                    ctx, s, noise, seeds, optim_seeds, tuned, keep, P["whole"]["mocap"][s][noise]
                )
    else:
        P["notes"].append("aniposelib is not installed: section 2 skipped")
    for s in SETS:
        ctx.progress(f"whole sequences: openpose {s} typical")
        P["whole"]["openpose"].setdefault(s, {})["typical"] = whole(
            ctx, s, "typical", seeds, "openpose", tuned, STHT_ROWS[:1], {}
        )
    for s, by_noise in P["segments"].items():
        for noise, d in by_noise.items():
            short = [(seed, b - a + 1) for seed, (a, b) in zip(seeds, d["segments"]) if b - a + 1 < SEG_FRAMES]
            if short and noise == NOISES[0]:
                P["notes"].append(
                    f"segments {s}: (seed, frames) {short} are shorter than {SEG_FRAMES} frames: the whole trial "
                    "(bench_peers' segment rule), so for them 'on the segment alone' is the whole sequence"
                )
    P["notes"].append(
        "f/s are wall-clock on a shared 2-core machine (other engineers' jobs ran at the same time): HT's f/s "
        "varied by up to 2x between otherwise identical rows; compare orders of magnitude, not digits"
    )
    mx = SHT_DEFAULTS["max_iter"]
    for conv, by_set in P["whole"].items():
        for s, by_noise in by_set.items():
            for noise, rows in by_noise.items():
                for k, e in rows.items():
                    hit = [r["seed"] for r in e["per_seed"] if (r.get("cg_steps_max") or 0) >= mx]
                    if hit:
                        P["notes"].append(
                            f"{conv} {s} {noise}, {e['label']}: at least one CG solve stopped at max_iter = {mx} "
                            f"steps (not at the tolerance) for seed(s) {hit}"
                        )
    P["seconds"] = time.perf_counter() - t0
    md = render(ctx, P)
    files = write_report(a.out, "sht", md, P, ctx)
    print("wrote", *files, f"in {P['seconds']:.0f} s")


if __name__ == "__main__":
    main()
