"""PNG figures of the benchmark (matplotlib, imported lazily through :mod:`ppp_toolkit.plot`).

Each function takes the payload dict a part produced and writes one PNG (atomic), returning
its path.  Units are on every axis; error bars / bands are the 95 % t-intervals over seeds.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plot import pyplot, save_figure
from .common import R_GRID

SET_LABEL = {"s03": "CMU 03 (tuning)", "b131": "CMU 131 (held out)"}
STYLE = {  # tag -> (label, colour, linestyle)
    "lt": ("LT", "#9e9e9e", "-"),
    "at": ("AT plain", "#4575b4", "-"),
    "at_rob": ("AT robust", "#74add1", "--"),
    "ht_0_plain": ("HT hop 0 plain", "#fdae61", "-"),
    "ht_0_rob": ("HT hop 0 robust", "#f46d43", "--"),
    "ht_default": ("HT default (robust)", "#d73027", "-"),
    "ani_tri": ("aniposelib triangulate", "#1a9850", ":"),
}


def _ci(e):
    if not e or e.get("mean") is None:
        return np.nan, 0.0
    return e["mean"], (e.get("half") or 0.0)


def _arr(es, scale=1.0):
    m = np.array([_ci(e)[0] for e in es], float) * scale
    h = np.array([_ci(e)[1] for e in es], float) * scale
    return m, h


def _short(v: float) -> str:
    for div, suf in ((1e6, "M"), (1e3, "k")):
        if v >= div:
            return f"{v / div:g}{suf}"
    return f"{v:g}"


def _plain_log_labels(axis, subs=(1.0, 2.0, 5.0), short: bool = False):
    """Log axis with plain numbers (20, 50, 100; or 10k, 1M) instead of 2×10¹."""
    from matplotlib.ticker import FuncFormatter, LogLocator

    axis.set_major_locator(LogLocator(base=10, subs=subs))
    fmt = _short if short else (lambda v: f"{v:,.0f}" if v >= 1000 else f"{v:g}")
    axis.set_major_formatter(FuncFormatter(lambda v, _: fmt(v)))
    axis.set_minor_formatter(FuncFormatter(lambda v, _: ""))


def _find(rows: dict, tag: str):
    for k, e in rows.items():
        if e.get("tag") == tag or k == tag:
            return e
    return None


def ppp_curves(t1: dict, gt: dict, ctx, path: Path) -> Path:
    """``gt``: the ground truth's PPP@R per set, or per joint convention (``{convention: {set: ...}}``)."""
    plt = pyplot()
    by_conv = gt if "mocap" in gt else {"mocap": gt}
    plans = [p for p in t1["plan"] if p.startswith("S9/") and not p.endswith("/clean")]
    if not plans:
        plans = [p for p in t1["plan"] if p.startswith("S9/")]
    sets = ("s03", "b131")
    fig, axes = plt.subplots(len(sets), len(plans), figsize=(5.2 * len(plans), 3.9 * len(sets)), squeeze=False)
    R = np.array(R_GRID)
    for i, s in enumerate(sets):
        for j, plan in enumerate(plans):
            ax = axes[i, j]
            rows = t1["rows"][plan]
            for tag, (lab, col, ls) in STYLE.items():
                e = _find(rows, tag)
                if e is None or s not in e:
                    continue
                m, h = _arr([e[s]["ppp_curve"][f"{r:g}"] for r in R_GRID], 100)
                ax.plot(R, m, color=col, ls=ls, lw=1.8, marker="o", ms=3, label=lab)
                ax.fill_between(R, m - h, m + h, color=col, alpha=0.15, lw=0)
            parts = plan.split("/")
            conv = parts[2] if len(parts) > 2 else "mocap"
            gs = by_conv.get(conv, by_conv["mocap"])
            g = np.array([np.nan if gs[s][f"{r:g}"] is None else 100 * gs[s][f"{r:g}"] for r in R_GRID])
            ax.plot(R, g, color="black", ls="--", lw=1.2, label="ground truth (ceiling)")
            ax.set_title(f"{SET_LABEL[s]}, rig S9, noise '{parts[1]}', convention '{conv}'", fontsize=10)
            ax.set_xlabel("R (relative bone-length tolerance |len/len_gt - 1|)")
            ax.set_ylabel("PPP@R (% of frames plausible)")
            ax.set_ylim(0, 101)
            ax.grid(alpha=0.3)
            if i == 0 and j == 0:
                ax.legend(fontsize=7, loc="lower right")
    fig.suptitle("PPP@R: AT vs HT (bands: 95 % interval over seeds)", fontsize=11)
    fig.tight_layout()
    return save_figure(fig, path)


def lambda_sweep(lam: dict, t1: dict, path: Path) -> Path:
    plt = pyplot()
    hops = list(lam["rows"])
    fig, axes = plt.subplots(1, len(hops), figsize=(4.6 * len(hops), 3.8), squeeze=False)
    for ax, h in zip(axes[0], hops):
        rows = lam["rows"][h]
        pos = [r for r in rows if r["lambda"] > 0]
        zero = [r for r in rows if r["lambda"] == 0]
        x = np.array([r["lambda"] for r in pos])
        for s, col, ls in (("s03", "#d73027", "-"), ("b131", "#4575b4", "--")):
            m, hw = _arr([r[s]["mpjpe"] for r in pos])
            ax.plot(x, m, color=col, ls=ls, marker="o", ms=4, label=f"{SET_LABEL[s]}")
            ax.fill_between(x, m - hw, m + hw, color=col, alpha=0.15, lw=0)
            if zero:
                z = _ci(zero[0][s]["mpjpe"])[0]
                ax.axhline(z, color=col, ls=":", lw=1, label=f"λ = 0 (= AT plain), {SET_LABEL[s].split(' (')[0]}")
        ch = lam["chosen"][h]["lambda"]
        pd = lam["prior_default"].get(h)
        mc = [r for r in pos if r["lambda"] == ch]
        if mc:
            ax.plot(
                [ch],
                [_ci(mc[0]["s03"]["mpjpe"])[0]],
                marker="*",
                ms=14,
                color="black",
                ls="none",
                label=f"S03 argmin λ = {ch:g}",
            )
        if pd is not None and pd > 0:
            ax.axvline(pd, color="#666666", lw=1, ls="-.", label=f"prior default λ{h} = {pd:g}")
        ax.set_xscale("log")
        _plain_log_labels(ax.xaxis)
        ax.set_xlabel(f"λ{h} (dimensionless prior weight, log scale)")
        ax.set_ylabel("MPJPE (mm)")
        ax.set_title(f"hop {h} alone (D = {rows[0]['D']}), plain HT, S9 typical", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=6.5)
    fig.tight_layout()
    return save_figure(fig, path)


def dims_sweep(d: dict, path: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.2, 4.0))
    rows = d["rows"]
    D = np.array([r["D"] for r in rows])
    for s, col, ls in (("s03", "#d73027", "-"), ("b131", "#4575b4", "--")):
        m, h = _arr([r[s]["mpjpe"] for r in rows])
        ax.errorbar(D, m, yerr=h, color=col, ls=ls, marker="o", ms=4, capsize=3, label=f"MPJPE, {SET_LABEL[s]}")
    ax.axvline(d["default_D"], color="#666666", ls="-.", lw=1, label=f"prior default D = {d['default_D']}")
    ax.set_xlabel("D (principal directions kept, hop 0)")
    ax.set_ylabel("MPJPE (mm)")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(
        D,
        [100 * r["explained_variance"] for r in rows],
        color="#1a9850",
        marker="s",
        ms=3,
        lw=1,
        label="explained variance",
    )
    ax2.set_ylabel("explained variance of hop-0 features (%)", color="#1a9850")
    ev = [100 * r["explained_variance"] for r in rows]
    ax2.set_ylim(max(0.0, min(ev) - 3), 100.5)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    ax.set_title(f"HT hop 0, λ0 = {d['lambda']:g}, plain, S9 typical", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def views(vt: dict, path: Path) -> Path:
    plt = pyplot()
    noises = vt["noises"]
    sets = ("s03", "b131")
    fig, axes = plt.subplots(len(noises), len(sets), figsize=(5.0 * len(sets), 3.6 * len(noises)), squeeze=False)
    cols = {"lt": "#9e9e9e", "at": "#4575b4", "at_rob": "#74add1"}
    for i, noise in enumerate(noises):
        for j, s in enumerate(sets):
            ax = axes[i, j]
            by = {}
            for r in vt["rows"]:
                if r["noise"] == noise:
                    by.setdefault((r["method"], r["label"], r.get("convention", "mocap")), []).append(r)
            convs = list(dict.fromkeys(k[2] for k in by))
            for (mk, lab, conv), rs in by.items():
                rs = sorted(rs, key=lambda r: r["views"])
                x = np.array([r["views"] for r in rs])
                m, h = _arr([r[s]["mpjpe"] for r in rs])
                short = STYLE.get(rs[0].get("tag") or mk, (None,))[0] or (lab if len(lab) < 40 else lab[:38] + "…")
                if len(convs) > 1:
                    short += f" ({conv})"
                ax.errorbar(
                    x,
                    m,
                    yerr=h,
                    marker="o" if conv == "mocap" else "s",
                    ms=4,
                    capsize=3,
                    ls="-" if conv == "mocap" else "--",
                    color=cols.get(mk, "#d73027"),
                    label=short,
                )
            ax.set_xticks(sorted({r["views"] for r in vt["rows"]}))
            ax.set_xlabel("number of views (cameras)")
            ax.set_ylabel("MPJPE (mm)")
            ax.set_yscale("log")
            _plain_log_labels(ax.yaxis)
            convs_t = "convention " + " / ".join(
                f"'{c}'" for c in dict.fromkeys(r.get("convention", "mocap") for r in vt["rows"] if r["noise"] == noise)
            )
            ax.set_title(f"{SET_LABEL[s]}, S9, noise '{noise}', {convs_t}", fontsize=10)
            ax.grid(alpha=0.3, which="both")
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def occupancy(ctx, gts: dict, path: Path) -> Path:
    """3×3 grid: occupied cells (grey), training counts per cell (colour, log), GMM border,
    ground-truth angles of S03 / 131 that fall outside the occupancy."""
    plt = pyplot()
    from matplotlib.colors import ListedColormap

    pl = ctx.plaus
    names = list(pl.joint_names)
    n = len(names)
    nc = 3
    nr = -(-n // nc)
    fig, axes = plt.subplots(nr, nc, figsize=(4.4 * nc, 3.3 * nr + 0.6), squeeze=False, constrained_layout=True)
    ang = {s: pl.angles(g) for s, g in gts.items()}
    im = None
    grey = ListedColormap(["white", "#c8c8c8"])
    for k, name in enumerate(names):
        ax = axes[k // nc, k % nc]
        o = pl.occupancy[k]
        nt, npf = o.occupied_.shape
        ext = (-180, 180, 180, 0)
        ax.imshow(
            o.occupied_.astype(float), extent=ext, aspect="auto", cmap=grey, vmin=0, vmax=1, interpolation="nearest"
        )
        cnt = np.ma.masked_equal(np.log10(o.counts_.astype(float) + 1.0), 0.0)
        im = ax.imshow(cnt, extent=ext, aspect="auto", cmap="viridis", interpolation="nearest", vmin=0, vmax=4)
        g = pl.gmm[k]
        if g is not None:
            tt, pp = np.meshgrid(
                np.deg2rad(np.linspace(0.5, 179.5, 180)), np.deg2rad(np.linspace(-179.5, 179.5, 360)), indexing="ij"
            )
            ld = g.score_samples(np.stack([tt, pp], -1))
            ax.contour(
                np.rad2deg(pp[0]),
                np.rad2deg(tt[:, 0]),
                ld,
                levels=[g.border_a_],
                colors="#e66101",
                linewidths=1.1,
                linestyles="--",
            )
        txt = []
        for s, mk, col in (("s03", "x", "#d7191c"), ("b131", "+", "#c51b7d")):
            a = ang[s][:, k]
            fin = np.isfinite(a).all(-1)
            out = ~o.contains(a) & fin
            txt.append(f"{s}: {100 * out.sum() / max(fin.sum(), 1):.1f} % out")
            if out.any():
                ax.scatter(np.rad2deg(a[out, 1]), np.rad2deg(a[out, 0]), s=14, marker=mk, color=col, lw=0.9)
        ax.set_xlim(-180, 180)
        ax.set_ylim(180, 0)
        ax.set_xticks(range(-180, 181, 90))
        ax.set_title(f"{name}: occupied {100 * o.area_fraction():.0f} % of sphere; " + ", ".join(txt), fontsize=8)
        ax.set_xlabel("azimuth φ (deg)", fontsize=8)
        ax.set_ylabel("polar θ (deg)", fontsize=8)
        ax.tick_params(labelsize=7)
    for k in range(n, nr * nc):
        axes[k // nc, k % nc].axis("off")
    if im is not None:
        cb = fig.colorbar(im, ax=axes.ravel().tolist(), shrink=0.5, pad=0.01)
        cb.set_label("log10(1 + training angles per cell)")
    fig.suptitle(
        "Joint-angle priors (CMU 01/35/49): occupied cells (grey), training counts (colour), GMM 1 % density "
        "border (orange dashed),\nground-truth angles outside the occupancy: S03 (red x), 131 (magenta +)",
        fontsize=10,
    )
    return save_figure(fig, path)


def accuracy_speed(rows: list[dict], path: Path, title: str) -> Path:
    """Scatter: frames per second (log x) vs MPJPE (y) with interval bars; ``rows`` =
    ``[{"label", "fps", "mpjpe": ci, "color"}]``."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.0, 4.4))
    for r in rows:
        m, h = _ci(r["mpjpe"])
        if not np.isfinite(m) or not r.get("fps"):
            continue
        ax.errorbar(
            [r["fps"]],
            [m],
            yerr=[h],
            marker=r.get("marker", "o"),
            ms=7,
            capsize=3,
            color=r.get("color"),
            ls="none",
            label=r["label"],
        )
    ax.set_xscale("log")
    _plain_log_labels(ax.xaxis, short=True)
    ax.set_xlabel("frames per second on this machine (log scale)")
    ax.set_ylabel("MPJPE (mm)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="best")
    ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)


def scaling(results: dict, path: Path) -> Path:
    """Time and peak memory against frames (log-log) for every step of the speed part."""
    plt = pyplot()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11.5, 4.3))
    for step, pts in results.items():
        ok = [p for p in pts if p.get("seconds") is not None]
        if not ok:
            continue
        x = np.array([p["frames"] for p in ok], float)
        a1.plot(x, [p["seconds"] for p in ok], marker="o", ms=4, label=step)
        a2.plot(x, [p["peak_mib"] for p in ok], marker="o", ms=4, label=step)
    xs = np.array(sorted({p["frames"] for pts in results.values() for p in pts}), float)
    if len(xs):
        ref = xs / xs[0]
        a1.plot(xs, ref * 0.1, color="black", ls=":", lw=1, label="slope 1 (linear), for reference")
    for a in (a1, a2):
        a.set_xscale("log")
        a.set_yscale("log")
        _plain_log_labels(a.xaxis, subs=(1.0, 3.0), short=True)
        _plain_log_labels(a.yaxis)
        a.set_xlabel("frames (log scale)")
        a.grid(alpha=0.3, which="both")
    a1.set_ylabel("wall time (s, median of runs)")
    a1.set_title("time vs frames (log-log)", fontsize=10)
    a2.set_ylabel("peak extra RSS of the step (MiB)")
    a2.set_title("peak memory during the step, inputs excluded (log-log)", fontsize=10)
    h, lab = a1.get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0.17, 1, 1))
    fig.legend(h, lab, loc="lower center", ncol=3, fontsize=8, frameon=False)
    return save_figure(fig, path)
