"""The paper's tables on our data: methods, D sweep, λ sweep, views, per action, PPP@R, angles.

Every run is one triangulation of one simulated input (set x rig x noise x seed x views)
with one :class:`~.methods.Method`, scored with :mod:`ppp_toolkit.metrics.report` against
the ground truth (MPJPE, PA-MPJPE, GT-referenced PPP@R, NaN joints).  Runs are cached, so a
configuration shared by two tables is computed once.  Aggregates are mean ± 95 % t-interval
over seeds (:func:`~.common.t_interval`); the clean preset has no randomness, so it runs
with one seed.

Joint conventions: every table runs on the mocap joints (``mocap``); each further
convention of ``BenchConfig.conventions`` (default ``openpose``, detector-style joint
placements, :mod:`ppp_toolkit.conventions`) adds the plan "S9 / typical / <convention>" to
table 1 (so to tables 5 and 6) and ``typical`` rows to table 4: the 2D inputs are simulated
from that convention's joints and scored against them (its ``joints3d_gt``).  The prior, λ
and D stay the mocap-tuned ones.

Choices (tuned on subject 03 only):

- the default prior's λ and D (hops 0, 1, 2) were tuned by the triangulation work on S03;
- single-hop rows of table 1 use, for each hop, the λ with the lowest mean MPJPE on S03 in
  the λ sweep of table 3 (D = the prior's default for that hop); combinations use the
  prior's λ for those hops.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from . import methods as M
from .common import R_GRID, REF_CONVENTION, Context, fmt_ci, header_md, md_table, t_interval, write_report
from .runner import Runner, runner

SETS = ("s03", "b131")
#: methods also run on the second rig (table 1)
SECOND_RIG_TAGS = ("lt", "at", "at_rob", "ht_0_plain", "ht_0_rob", "ht_012_plain", "ht_default", "ani_tri")


def _ppp(rec, r=0.2):
    return rec.get(f"ppp@{r:g}")


def plan_key(rig: str, noise: str, convention: str = REF_CONVENTION) -> str:
    """``"S9/typical"`` (mocap, the keys of earlier reports) or ``"S9/typical/openpose"``."""
    return f"{rig}/{noise}" if convention == REF_CONVENTION else f"{rig}/{noise}/{convention}"


def plan_parts(key: str) -> tuple[str, str, str]:
    """``(rig, noise, convention)`` of a table 1 plan key (:func:`plan_key`)."""
    p = key.split("/", 2)
    return p[0], p[1], (p[2] if len(p) > 2 else REF_CONVENTION)


# ----------------------------------------------------------------------------- table 3: λ sweep
def lambda_sweep(ctx: Context, run: Runner) -> dict:
    """HT with each hop alone, plain (no IRLS), D = the prior's default; S9, typical noise."""
    prior = ctx.prior
    out = {"noise": "typical", "rig": "S9", "robust": False, "rows": {}, "chosen": {}, "prior_default": {}}
    for h in prior.hops:
        D = int(prior.dims.get(h, prior.pca[h].dim))
        rows = []
        for lam in ctx.cfg.lambda_grid:
            ctx.progress(f"λ sweep: hop {h}, λ = {lam:g}")
            m = M.AT if lam == 0 else M.ht([h], [lam], [D], robust=False)
            r = {"lambda": float(lam), "D": D}
            for s in SETS:
                recs = [run.run(s, "S9", "typical", seed, m) for seed in ctx.cfg.seeds]
                r[s] = {
                    "mpjpe": run.agg(recs, "mpjpe"),
                    "pa_mpjpe": run.agg(recs, "pa_mpjpe"),
                    "ppp@0.2": t_interval([_ppp(x) for x in recs]),
                }
            rows.append(r)
        best = min((r for r in rows if r["lambda"] > 0), key=lambda r: r["s03"]["mpjpe"]["mean"])
        out["rows"][h] = rows
        out["chosen"][h] = {
            "lambda": best["lambda"],
            "D": D,
            "by": "lowest mean MPJPE on S03 (tuning subject), typical noise",
        }
        out["prior_default"][h] = float(prior.lambdas[h]) if h in prior.lambdas else None
    return out


# ----------------------------------------------------------------------------- table 2: D sweep
def dims_sweep(ctx: Context, run: Runner, lam0: float) -> dict:
    """HT hop 0 alone, plain, λ0 fixed, D over the grid; explained variance from the prior."""
    pca = ctx.prior.pca[0]
    evr = np.cumsum(pca.explained_variance_ratio)
    rows = []
    for D in ctx.cfg.dims_grid:
        D = int(min(D, pca.components.shape[0]))
        ctx.progress(f"D sweep: D = {D}")
        m = M.ht([0], [lam0], [D], robust=False)
        r = {"D": D, "explained_variance": float(evr[D - 1]) if D > 0 else 0.0}
        for s in SETS:
            recs = [run.run(s, "S9", "typical", seed, m) for seed in ctx.cfg.seeds]
            r[s] = {
                "mpjpe": run.agg(recs, "mpjpe"),
                "pa_mpjpe": run.agg(recs, "pa_mpjpe"),
                "ppp@0.2": t_interval([_ppp(x) for x in recs]),
            }
        rows.append(r)
    return {
        "hop": 0,
        "lambda": lam0,
        "robust": False,
        "noise": "typical",
        "rig": "S9",
        "rows": rows,
        "default_D": int(ctx.prior.dims.get(0, pca.dim)),
        "n_features": int(pca.components.shape[1]),
    }


# ----------------------------------------------------------------------------- table 1
def table1_methods(ctx: Context, chosen: dict, with_peer: bool) -> list[M.Method]:
    prior = ctx.prior
    dims = {h: int(prior.dims.get(h, prior.pca[h].dim)) for h in prior.hops}
    ms = M.baseline_methods()
    for h in prior.hops:
        lam = chosen.get(h, {}).get("lambda", prior.lambdas.get(h, 0.3))
        for rob in (False, True):
            ms.append(M.ht([h], [lam], [dims[h]], rob, note="λ from the S03 sweep"))
    combos = [prior.hops[:k] for k in range(2, len(prior.hops) + 1)]
    default_hops = sorted(prior.lambdas) if prior.lambdas else prior.hops
    dflt = M.default_ht(prior)
    for hops in combos:
        lams = [float(prior.lambdas.get(h, 0.0)) for h in hops]
        note = "prior's λ"
        if list(hops) != list(default_hops) and any(l == 0 for l in lams):
            # the prior's λ come from tuning the default combination; a hop it switched off
            # (λ = 0) would make this row a copy of a smaller one: use the hop's sweep λ instead
            swapped = [h for h, l in zip(hops, lams) if l == 0]
            lams = [l if l > 0 else float(chosen.get(h, {}).get("lambda", 0.0)) for h, l in zip(hops, lams)]
            note = "prior's λ, " + ", ".join(f"λ{h}" for h in swapped) + " (0 in the prior) from the S03 sweep"
        for rob in (False, True):
            m = M.ht(hops, lams, [dims[h] for h in hops], rob, note=note)
            ms.append(dflt if m.key == dflt.key else m)
    if dflt.key not in [m.key for m in ms]:
        ms.append(dflt)
    if with_peer:
        ms.append(M.ANI_TRI)
    return ms


def method_plan(ctx: Context) -> list[tuple[str, str, str]]:
    """(rig, noise, convention) of table 1: S9 x every noise (mocap), S9 / typical in every
    further convention (right after the mocap S9 / typical), the other rigs / typical (mocap)."""
    cfg = ctx.cfg
    plan = []
    for n in cfg.noises:
        plan.append(("S9", n, REF_CONVENTION))
        if n == "typical":
            plan += [("S9", n, c) for c in ctx.extra_conventions]
    return plan + [(rg, "typical", REF_CONVENTION) for rg in cfg.rigs if rg != "S9" and "typical" in cfg.noises]


def method_comparison(ctx: Context, run: Runner, methods: list[M.Method]) -> dict:
    plan = method_plan(ctx)
    rows = {}
    for rig, noise, conv in plan:
        pk = plan_key(rig, noise, conv)
        for m in methods:
            if rig != "S9" and m.name not in SECOND_RIG_TAGS:
                continue
            ctx.progress(f"table 1: {rig} {noise} {conv}: {m.label}")
            for s in SETS:
                recs = [run.run(s, rig, noise, seed, m, convention=conv) for seed in run.seeds_for(noise)]
                ent = {
                    "mpjpe": run.agg(recs, "mpjpe"),
                    "pa_mpjpe": run.agg(recs, "pa_mpjpe"),
                    "median_err": run.agg(recs, "median_err"),
                    "ppp@0.2": t_interval([_ppp(x) for x in recs]),
                    "nan_joints": run.agg(recs, "nan_joints"),
                    "ms_per_frame": float(np.median([1e3 * x["seconds"] / x["frames"] for x in recs])),
                    "ppp_curve": {f"{r:g}": t_interval([x.get(f"ppp@{r:g}") for x in recs]) for r in R_GRID},
                    "actions": _actions(recs),
                }
                rows.setdefault(pk, {}).setdefault(
                    m.key, {"label": m.label, "tag": m.name, "convention": conv, "kwargs": _kw(m)}
                )[s] = ent
    return {
        "plan": [plan_key(*p) for p in plan],
        "conventions": list(ctx.conventions),
        "plans": [{"key": plan_key(*p), "rig": p[0], "noise": p[1], "convention": p[2]} for p in plan],
        "rows": rows,
    }


def _kw(m: M.Method) -> dict:
    return {k: v for k, v in m.kwargs.items() if k != "prior"} if m.is_ours else {"peer": m.peer}


def _actions(recs):
    acts = sorted({a for r in recs for a in (r.get("actions") or {})})
    return {a: t_interval([r["actions"].get(a) for r in recs if r.get("actions")]) for a in acts}


def gt_ppp(ctx: Context, convention: str = REF_CONVENTION) -> dict:
    """PPP@R of the ground truth itself (in ``convention``): the ceiling (angles of the
    held-out poses outside the occupancy make it < 100 %)."""
    out = {}
    for s in SETS:
        pred = ctx.preds(s, "S9", "clean", ctx.cfg.seeds[0], convention)
        sc = ctx.score(pred.joints3d_gt, pred, R=R_GRID)
        out[s] = {f"{r:g}": sc.get(f"ppp@{r:g}") for r in R_GRID}
    return out


# ----------------------------------------------------------------------------- table 4: views
def views_table(ctx: Context, run: Runner) -> dict:
    """4, 3, 2 views: run i uses seed i mod n_seeds and camera subset i mod n_subsets, for
    max(n_seeds, n_subsets) runs (so every subset of a size is used).  ``typical``: the mocap
    rows, then the same rows in every further convention; ``hard``: mocap only."""
    cfg = ctx.cfg
    V = len(ctx.rigs["S9"])
    noises = [n for n in ("typical", "hard") if n in cfg.noises]
    out = {"rig": "S9", "noises": noises, "conventions": list(ctx.conventions), "rows": []}
    plan = [(n, c) for n in noises for c in ([REF_CONVENTION] + (ctx.extra_conventions if n == "typical" else []))]
    for noise, conv in plan:
        for nv in range(V, 1, -1):
            subsets = list(itertools.combinations(range(V), nv))
            n = max(len(cfg.seeds), len(subsets))
            for m in (M.LT, M.AT, M.AT_ROB, M.default_ht(ctx.prior)):
                ctx.progress(f"table 4: {noise} {conv}, {nv} views: {m.label}")
                row = {
                    "noise": noise,
                    "convention": conv,
                    "views": nv,
                    "method": m.key,
                    "tag": m.name,
                    "label": m.label,
                    "subsets": [list(subsets[i % len(subsets)]) for i in range(n)],
                    "seeds": [int(cfg.seeds[i % len(cfg.seeds)]) for i in range(n)],
                }
                for s in SETS:
                    recs = [
                        run.run(
                            s,
                            "S9",
                            noise,
                            cfg.seeds[i % len(cfg.seeds)],
                            m,
                            views=None if nv == V else subsets[i % len(subsets)],
                            convention=conv,
                        )
                        for i in range(n)
                    ]
                    row[s] = {
                        "mpjpe": run.agg(recs, "mpjpe"),
                        "ppp@0.2": t_interval([_ppp(x) for x in recs]),
                        "nan_joints": run.agg(recs, "nan_joints"),
                    }
                out["rows"].append(row)
    return out


# ----------------------------------------------------------------------------- table 7: angles
def angles_table(ctx: Context) -> dict:
    pl = ctx.plaus
    if pl is None:
        return {"error": getattr(ctx, "plaus_error", "no plausibility prior")}
    rows = []
    gts = {s: ctx.preds(s, "S9", "clean", ctx.cfg.seeds[0]).joints3d_gt for s in SETS}
    ins = {s: pl.inside(pl.angles(g)) for s, g in gts.items()}
    for i, name in enumerate(pl.joint_names):
        o = pl.occupancy[i]
        g = pl.gmm[i]
        rows.append(
            {
                "joint": name,
                "area": o.area_fraction(),
                "n_train_angles": int(o.n_samples_),
                "gmm_components": None if g is None else int(g.n_components_),
                **{f"{s}_inside": float(ins[s][:, i].mean()) for s in SETS},
            }
        )
    return {"rows": rows, "all_inside": {s: float(ins[s].all(1).mean()) for s in SETS}, "params": pl.identity()}


# ----------------------------------------------------------------------------- driver
def run_tables(ctx: Context) -> list:
    from . import peers, plots

    t0 = time.perf_counter()
    run = runner(ctx)
    lam = lambda_sweep(ctx, run)
    lam0 = float(ctx.prior.lambdas.get(0) or lam["chosen"][0]["lambda"])
    dsw = dims_sweep(ctx, run, lam0)
    with_peer = peers.available()
    methods = table1_methods(ctx, lam["chosen"], with_peer)
    t1 = method_comparison(ctx, run, methods)
    vt = views_table(ctx, run)
    ang = angles_table(ctx)
    gtp = gt_ppp(ctx)
    gtc = {c: (gtp if c == REF_CONVENTION else gt_ppp(ctx, c)) for c in ctx.conventions}
    seconds = time.perf_counter() - t0
    payload = {
        "lambda_sweep": lam,
        "dims_sweep": dsw,
        "method_comparison": t1,
        "views": vt,
        "angles": ang,
        "convention": {
            "reference": REF_CONVENTION,
            "all": list(ctx.conventions),
            "extra_plans": [p for p in t1["plan"] if plan_parts(p)[2] != REF_CONVENTION],
            "sources": {k: c.source for k, c in ctx.conventions.items()},
        },
        "gt_ppp": gtp,
        "gt_ppp_by_convention": gtc,
        "methods": [{"key": m.key, "label": m.label, "kwargs": _kw(m)} for m in methods],
        "peer_available": with_peer,
        "runs": list(run.cache.values()),
        "n_runs": run.n_runs,
        "seconds": seconds,
    }
    out = ctx.cfg.out
    pngs = {}
    ctx.progress("tables: plots")
    pngs["ppp_curves"] = plots.ppp_curves(t1, gtc, ctx, out / "bench_ppp_curves.png")
    pngs["lambda_sweep"] = plots.lambda_sweep(lam, t1, out / "bench_lambda_sweep.png")
    pngs["dims_sweep"] = plots.dims_sweep(dsw, out / "bench_dims_sweep.png")
    pngs["views"] = plots.views(vt, out / "bench_views.png")
    if ctx.plaus is not None:
        pngs["occupancy"] = plots.occupancy(
            ctx,
            gts={s: ctx.preds(s, "S9", "clean", ctx.cfg.seeds[0]).joints3d_gt for s in SETS},
            path=out / "bench_angles.png",
        )
    payload["plots"] = {k: str(v.name) for k, v in pngs.items() if v is not None}
    md = render_md(ctx, payload, methods)
    files = write_report(out, "bench_tables", md, payload, ctx)
    return files + [p for p in pngs.values() if p is not None]


# ----------------------------------------------------------------------------- markdown
def _set_h(ctx, s):
    e = ctx.sets[s]
    return f"{e.label} ({e.role})"


def render_md(ctx: Context, P: dict, methods: list[M.Method]) -> str:
    cfg = ctx.cfg
    L = [
        header_md(
            "Benchmark tables: the paper's tables on CMU mocap through Human3.6M rigs",
            ctx,
            [
                f"- seeds {list(cfg.seeds)} (clean: seed {cfg.seeds[0]} only, it has no randomness); values are "
                "mean ± half-width of the 95 % Student-t interval over seeds",
                "- **S03 is the tuning subject** (λ, D, robust scale were tuned on it); **131 is held out** "
                "(never used for any choice)",
                "- metrics: MPJPE and PA-MPJPE in mm over the joints a method triangulates (NaN joints are left "
                "out and counted in the NaN column); PPP@R in % of frames, GT-referenced bone lengths "
                "(|len/len_gt - 1| <= R) and joint angles inside the prior's occupancy; a frame with a NaN joint "
                "is not plausible",
                "- joint conventions (`ppp simulate --convention`): every table uses `mocap` (mocap joint "
                "centres, the identity); "
                + (
                    ", ".join(f"`{c}`" for c in ctx.extra_conventions) + " adds the rig S9 / `typical` plan to "
                    "tables 1, 5 and 6 and `typical` rows to table 4, simulated from and scored against that "
                    "convention's joints (the prior, λ and D stay the mocap-tuned ones)"
                    if ctx.extra_conventions
                    else "no other convention in this run (`--conventions`)"
                ),
                f"- {P['n_runs']} triangulation runs in {P['seconds']:.0f} s",
            ],
        )
    ]
    # ---- table 1
    t1 = P["method_comparison"]
    L.append('\n## Table 1. Method comparison (paper Table 3, "effect of skeletal structure feature")\n')
    L.append(
        "HT rows: hop 0 = joint positions (KCS hop 0), hop 1 = bones, hop 2 = joints two bones apart; *plain* = "
        "one closed-form solve, *robust* = with Cauchy IRLS view down-weighting.  ms/frame: median wall time per "
        "frame on S03 (2-core machine shared with other jobs; see bench_speed.md for careful timings).\n"
    )
    for plan in t1["plan"]:
        rig, noise, conv = plan_parts(plan)
        rows = []
        for m in methods:
            e = t1["rows"][plan].get(m.key)
            if e is None:
                continue
            a, b = e.get("s03", {}), e.get("b131", {})
            rows.append(
                [
                    m.label,
                    fmt_ci(a.get("mpjpe")),
                    fmt_ci(a.get("pa_mpjpe")),
                    fmt_ci(a.get("ppp@0.2"), 100),
                    fmt_ci(a.get("nan_joints"), 100, 2),
                    fmt_ci(b.get("mpjpe")),
                    fmt_ci(b.get("pa_mpjpe")),
                    fmt_ci(b.get("ppp@0.2"), 100),
                    fmt_ci(b.get("nan_joints"), 100, 2),
                    f"{a.get('ms_per_frame', float('nan')):.3f}",
                ]
            )
        L.append(f"\n### Rig {rig}, noise `{noise}`, convention `{conv}`\n")
        if rig != "S9":
            L.append("Second rig: the main methods only (same 3D ground truth, this rig's cameras).\n")
        if conv != REF_CONVENTION:
            L.append(
                f"Detector-style joints: the 2D inputs are simulated from the `{conv}` convention's joints and "
                "scored against them (same motion, rig and noise as the mocap `typical` plan).\n"
            )
        L.append(
            md_table(
                [
                    "method",
                    "S03 MPJPE",
                    "S03 PA",
                    "S03 PPP@0.2 %",
                    "S03 NaN %",
                    "131 MPJPE",
                    "131 PA",
                    "131 PPP@0.2 %",
                    "131 NaN %",
                    "ms/frame",
                ],
                rows,
            )
        )
    # ---- table 2
    d = P["dims_sweep"]
    L.append(
        f"\n## Table 2. PCA dimension D, hop 0 (paper supplementary)\n\nHT hop 0 alone, plain, λ0 = {d['lambda']:g}, "
        f"rig {d['rig']}, noise `{d['noise']}`. Explained variance: share of the hop-0 feature variance "
        f"({d['n_features']} features) kept by the first D principal directions of the prior; D = "
        f"{d['n_features']} keeps everything, so the prior constrains nothing (= AT plain). ◀ = the prior's default D "
        f"({d['default_D']}). Plot: `bench_dims_sweep.png`.\n"
    )
    rows = [
        [
            f"{r['D']}{' ◀' if r['D'] == d['default_D'] else ''}",
            f"{100 * r['explained_variance']:.1f}",
            fmt_ci(r["s03"]["mpjpe"]),
            fmt_ci(r["s03"]["ppp@0.2"], 100),
            fmt_ci(r["b131"]["mpjpe"]),
            fmt_ci(r["b131"]["ppp@0.2"], 100),
        ]
        for r in d["rows"]
    ]
    L.append(md_table(["D", "explained variance %", "S03 MPJPE", "S03 PPP@0.2 %", "131 MPJPE", "131 PPP@0.2 %"], rows))
    # ---- table 3
    lam = P["lambda_sweep"]
    L.append(
        "\n## Table 3. λ sweep per hop\n\nEach hop alone, plain HT, D = the prior's default for the hop, rig S9, "
        "noise `typical`; λ = 0 is AT plain (HT with λ = 0 is AT).  ★ = lowest mean MPJPE on S03 (used for the "
        "single-hop rows of table 1); ◀ = the prior's default λ for that hop (tuned by the triangulation work "
        "for the *combination* of hops, on S03).  The 131 columns show how the choice transfers to held-out "
        "data; they were not used.  Plot: `bench_lambda_sweep.png`.\n"
    )
    for h, rows_h in lam["rows"].items():
        ch = lam["chosen"][h]["lambda"]
        pd = lam["prior_default"].get(h)
        rows = []
        for r in rows_h:
            mark = (" ★" if r["lambda"] == ch else "") + (
                " ◀" if pd is not None and abs(r["lambda"] - pd) < 1e-12 else ""
            )
            rows.append(
                [
                    f"{r['lambda']:g}{mark}",
                    fmt_ci(r["s03"]["mpjpe"]),
                    fmt_ci(r["s03"]["pa_mpjpe"]),
                    fmt_ci(r["s03"]["ppp@0.2"], 100),
                    fmt_ci(r["b131"]["mpjpe"]),
                    fmt_ci(r["b131"]["ppp@0.2"], 100),
                ]
            )
        L.append(f"\n### hop {h} (D = {rows_h[0]['D']}; prior default λ{h} = {pd if pd is not None else '–'})\n")
        L.append(md_table(["λ", "S03 MPJPE", "S03 PA", "S03 PPP@0.2 %", "131 MPJPE", "131 PPP@0.2 %"], rows))
    # ---- table 4
    vt = P["views"]
    L.append(
        "\n## Table 4. Number of views, baseline vs HT\n\nRig S9.  The inputs are the 4-view simulations with "
        "cameras dropped (same 2D points).  For k views, run i uses seed i mod #seeds and camera subset i mod "
        "#subsets, max(#seeds, #subsets) runs, so every k-subset is used; the interval therefore also covers the "
        "choice of cameras.  LT/AT leave a joint seen by < 2 views NaN (excluded from MPJPE, counted in NaN %); "
        "HT fills it from the prior.  Convention: `mocap` rows for every noise; `typical` also in "
        + (", ".join(f"`{c}`" for c in vt.get("conventions", [])[1:]) or "no other convention")
        + " (detector-style joints, simulated from and scored against that convention).  "
        "Plot: `bench_views.png`.\n"
    )
    rows = [
        [
            r["noise"],
            r.get("convention", REF_CONVENTION),
            r["views"],
            r["label"],
            fmt_ci(r["s03"]["mpjpe"]),
            fmt_ci(r["s03"]["ppp@0.2"], 100),
            fmt_ci(r["s03"]["nan_joints"], 100, 2),
            fmt_ci(r["b131"]["mpjpe"]),
            fmt_ci(r["b131"]["ppp@0.2"], 100),
            fmt_ci(r["b131"]["nan_joints"], 100, 2),
        ]
        for r in vt["rows"]
    ]
    L.append(
        md_table(
            [
                "noise",
                "convention",
                "views",
                "method",
                "S03 MPJPE",
                "S03 PPP@0.2 %",
                "S03 NaN %",
                "131 MPJPE",
                "131 PPP@0.2 %",
                "131 NaN %",
            ],
            rows,
            "lllllrrrrr",
        )
    )
    # ---- table 5
    L.append(
        "\n## Table 5. MPJPE per action (paper Table 2)\n\nActions = trial names; rig S9; mm, mean ± 95 % interval "
        "over seeds.\n"
    )
    for plan in t1["plan"]:
        rig, noise, conv = plan_parts(plan)
        if rig != "S9" or noise == "clean":
            continue
        acts = []
        for m in methods:
            e = t1["rows"][plan].get(m.key, {})
            for s in SETS:
                for a in e.get(s, {}).get("actions") or {}:
                    if (s, a) not in acts:
                        acts.append((s, a))
        rows = []
        for m in methods:
            e = t1["rows"][plan].get(m.key)
            if e is None:
                continue
            rows.append(
                [m.label]
                + [fmt_ci(e[s]["actions"].get(a)) for s, a in acts]
                + [fmt_ci(e["s03"]["mpjpe"]), fmt_ci(e["b131"]["mpjpe"])]
            )
        L.append(f"\n### noise `{noise}`, convention `{conv}`\n")
        L.append(md_table(["method"] + [a for _, a in acts] + ["S03 all", "131 all"], rows))
    # ---- table 6
    L.append(
        "\n## Table 6. PPP@R, R = 0.1 ... 0.5\n\nRig S9, % of frames plausible (GT bone reference).  'ground truth' "
        "is the ceiling: held-out poses whose joint angles fall outside the prior's occupancy are implausible "
        "whatever the method.  Plot: `bench_ppp_curves.png`.\n"
    )
    tags = ("lt", "at", "at_rob", "ht_0_plain", "ht_0_rob", "ht_default", "ani_tri")
    keys = [m.key for t in tags for m in methods if m.name == t]
    for plan in t1["plan"]:
        rig, noise, conv = plan_parts(plan)
        if rig != "S9":
            continue
        g = P.get("gt_ppp_by_convention", {}).get(conv, P["gt_ppp"])
        for s in SETS:
            rows = [
                ["ground truth"]
                + [f"{100 * g[s][f'{r:g}']:.1f}" if g[s][f"{r:g}"] is not None else "–" for r in R_GRID]
            ]
            for k in keys:
                e = t1["rows"][plan].get(k)
                if e is None:
                    continue
                rows.append([e["label"]] + [fmt_ci(e[s]["ppp_curve"][f"{r:g}"], 100) for r in R_GRID])
            L.append(f"\n### {_set_h(ctx, s)}, noise `{noise}`, convention `{conv}`\n")
            L.append(md_table(["method"] + [f"R={r:g}" for r in R_GRID], rows))
    # ---- table 7
    ang = P["angles"]
    L.append(
        "\n## Table 7. Joint-angle occupancy and GMMs of the prior (9 joints)\n\nFrom the prior's `occupancy` / "
        "`gmm` sections (fitted on subjects 01, 35, 49).  area = share of the sphere of child-bone directions "
        "marked feasible; inside = share of ground-truth frames of S03 / 131 whose angle at that joint lies "
        "inside.  Picture: `bench_angles.png` (training counts, occupancy boundary, GMM density border, held-out "
        "angles outside).\n"
    )
    if "rows" in ang:
        rows = [
            [
                r["joint"],
                f"{100 * r['area']:.1f}",
                r["n_train_angles"],
                r["gmm_components"],
                f"{100 * r['s03_inside']:.1f}",
                f"{100 * r['b131_inside']:.1f}",
            ]
            for r in ang["rows"]
        ]
        rows.append(
            [
                "all 9 joints",
                "",
                "",
                "",
                f"{100 * ang['all_inside']['s03']:.1f}",
                f"{100 * ang['all_inside']['b131']:.1f}",
            ]
        )
        L.append(
            md_table(["joint", "area %", "training angles", "GMM components", "S03 inside %", "131 inside %"], rows)
        )
    else:
        L.append(f"(not available: {ang.get('error')})\n")
    return "\n".join(L) + "\n"
