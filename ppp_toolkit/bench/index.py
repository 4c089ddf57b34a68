"""``reports/README.md``: the index of every report and plot in the folder.

The bench's own files are described here (tables, plots, the command that regenerates
each); every other ``*.md`` in the folder (written by other scripts) is listed with its
title and the command it states (the first backquoted ``python ...`` / ``ppp ...``), and
every PNG with the report that shows it.  The headline (AT vs HT vs aniposelib) is read
from ``bench_peers.json`` when present (mocap joint convention), plus AT / HT default in the
other joint conventions from ``bench_tables.json`` (table 1, S9 / typical).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

from ..io.atomic import atomic_write_text
from .common import md_table

FULL = "ppp bench --out reports/"

OWN = {
    "bench_tables.md": (
        "tables",
        [
            "Table 1: method comparison LT / AT / HT hop 0, 1, 2, 0+1, 0+1+2 (plain and robust) + aniposelib triangulate: "
            "MPJPE, PA-MPJPE, PPP@0.2, NaN joints, ms/frame; rigs S9 (clean, typical, hard) and S11 (typical), "
            "mocap joint convention, + S9 typical in the openpose (detector-style) convention",
            "Table 2: PCA dimension D sweep for hop 0 (51 ... 10) with explained variance",
            "Table 3: λ sweep for each hop, chosen values marked",
            "Table 4: number of views 4 / 3 / 2, LT / AT vs HT (typical: mocap and openpose convention; hard: mocap)",
            "Table 5: per-action MPJPE (paper Table 2), per convention",
            "Table 6: PPP@R for R = 0.1 ... 0.5, per convention",
            "Table 7: joint-angle occupancy / GMM summary for the 9 angle joints",
        ],
    ),
    "bench_peers.md": (
        "peers",
        [
            "aniposelib adapter check on clean input (< 1 mm vs our LT)",
            "whole sequences: LT, AT, AT robust, HT default vs aniposelib triangulate (MPJPE, PA, PPP@0.2, f/s)",
            "segments: + aniposelib optim_points with limb lengths, temporal smoothing on / off",
            "HT speed floor: bare batched numpy.linalg.solve of the (F, 51, 51) systems",
        ],
    ),
    "bench_speed.md": (
        "speed",
        [
            "frames per second of import-mocap, simulate, fit-prior (per 1k frames), triangulate LT/AT/HT, score, aniposelib",
            "scaling from 10k to 1M frames: time, linearity ratio, peak memory",
        ],
    ),
}
OWN_PNG = {
    "bench_ppp_curves.png": ("tables", "PPP@R vs R, AT vs HT (table 6)"),
    "bench_lambda_sweep.png": ("tables", "MPJPE vs λ per hop (table 3)"),
    "bench_dims_sweep.png": ("tables", "MPJPE and explained variance vs D (table 2)"),
    "bench_views.png": ("tables", "MPJPE vs number of views (table 4)"),
    "bench_angles.png": ("tables", "occupancy matrices + GMM borders of the 9 angle joints (table 7)"),
    "bench_peers.png": ("peers", "accuracy vs speed: ours vs aniposelib (held-out 131, typical)"),
    "bench_scaling.png": ("speed", "time and peak memory vs frames, log-log"),
}
CMD_RE = re.compile(r"`((?:\S*/)?python3? [^`]+)`")
PPP_RE = re.compile(r"`(ppp [^`]+)`")


def _title(text: str, fallback: str) -> str:
    for line in text.splitlines():
        if line.startswith("# "):
            return line[2:].strip()
    return fallback


def _commands(text: str) -> list[str]:
    """The scripts a report says it was made by: every distinct backquoted ``python ...``
    (a ``ppp ...`` one only when there is none; the title line is skipped)."""
    body = "\n".join(line for line in text.splitlines() if not line.startswith("# "))
    found = list(dict.fromkeys(m.strip() for m in CMD_RE.findall(body)))
    if not found:
        found = list(dict.fromkeys(m.strip() for m in PPP_RE.findall(body)))[:1]
    return found[:3]


def _load(out: Path, name: str) -> dict | None:
    try:
        return json.loads((out / name).read_text())
    except (OSError, ValueError):
        return None


def _ci_txt(e: dict | None, scale: float = 1.0) -> str:
    if not e or e.get("mean") is None:
        return "–"
    h = e.get("half")
    return f"{e['mean'] * scale:.1f}" + ("" if h is None else f" ± {h * scale:.1f}")


def _convention_rows(out: Path) -> list[list]:
    """AT / HT default on S9 typical in every non-mocap convention (``bench_tables.json``, table 1)."""
    t = _load(out, "bench_tables.json")
    t1 = (t or {}).get("method_comparison") or {}
    rows = []
    for pl in t1.get("plans", []):
        if pl.get("convention", "mocap") == "mocap" or pl.get("rig") != "S9":
            continue
        by_tag = {e.get("tag"): e for e in t1.get("rows", {}).get(pl["key"], {}).values()}
        for s in ("b131", "s03"):
            for k in ("at", "ht_default"):
                e = (by_tag.get(k) or {}).get(s)
                if not e:
                    continue
                ms = e.get("ms_per_frame")
                fps = 1e3 / ms if ms else None
                rows.append(
                    [
                        ("131 (held out)" if s == "b131" else "S03 (tuning)"),
                        pl["noise"],
                        pl["convention"],
                        by_tag[k]["label"] + " (bench_tables.md table 1)",
                        _ci_txt(e.get("mpjpe")),
                        _ci_txt(e.get("median_err")),
                        _ci_txt(e.get("ppp@0.2"), 100),
                        "–" if not fps else (f"{fps:,.0f}" if fps >= 100 else f"{fps:.1f}"),
                    ]
                )
    return rows


def _headline(out: Path) -> str:
    """AT vs HT default vs aniposelib from ``bench_peers.json`` (whole sequences; optim_points
    from the segments; mocap convention), + :func:`_convention_rows`."""
    d = _load(out, "bench_peers.json")
    if not d or "full" not in d:
        return ""
    conv = d.get("convention", "mocap")
    order = ["at", "ht_default", "ht_default_smooth", "sht_default", "ani_tri", "optim_on", "optim_off"]
    rows = []
    for s, noise in (("b131", "typical"), ("b131", "hard"), ("s03", "typical"), ("s03", "hard")):
        full = d["full"].get(noise, {}).get(s, {})
        seg = d.get("segments", {}).get(noise, {}).get(s, {})
        by_tag = {e.get("tag"): e for e in full.values()}
        for k in ("optim_on", "optim_off"):
            if k in seg.get("rows", {}):
                by_tag[k] = dict(
                    seg["rows"][k], label=seg["rows"][k]["label"] + f" ({seg['frames_per_seed']} frames/seed)"
                )
        for k in order:
            e = by_tag.get(k)
            if not e:
                continue
            fps = e.get("fps")
            rows.append(
                [
                    ("131 (held out)" if s == "b131" else "S03 (tuning)"),
                    noise,
                    conv,
                    e["label"],
                    _ci_txt(e.get("mpjpe")),
                    _ci_txt(e.get("median_err")),
                    _ci_txt(e.get("ppp@0.2"), 100),
                    "–" if not fps else (f"{fps:,.0f}" if fps >= 100 else f"{fps:.1f}"),
                ]
            )
    if not rows:
        return ""
    rows += _convention_rows(out)
    mach = d.get("machine", {})
    return (
        "\n## Headline: AT vs HT vs STHT vs aniposelib\n\nFrom `bench_peers.md`: rig Human3.6M S9, the same simulated 2D "
        "inputs for every method, mean ± 95 % t-interval over seeds; f/s on "
        f"{mach.get('nproc')} shared CPU(s) ({mach.get('cpu_model')}).  aniposelib optim_points ran on "
        "short segments (it is slow) and uses temporal smoothness, like our `--smooth` rows (cut-off tuned on S03) and "
        "STHT (`--method sht`, whole sequences; on the segments: `bench_peers.md` section 3); see "
        "`bench_peers.md` section 3.  Convention: the joint convention of the simulated 2D inputs and of the "
        "ground truth (`mocap` = mocap joint centres; `openpose` = detector-style joints, `ppp simulate "
        "--convention openpose`; those rows come from `bench_tables.md` table 1, f/s = 1 / its ms per frame).  "
        "Regenerate: `ppp bench --out reports/ --only peers` (openpose rows: `--only tables`).\n\n"
        + md_table(
            [
                "data",
                "noise",
                "convention",
                "method",
                "MPJPE (mm)",
                "median joint error (mm)",
                "PPP@0.2 %",
                "frames / s",
            ],
            rows,
            "llllrrrr",
        )
    )


def _runs_line(out: Path) -> str:
    parts = []
    for stem in ("bench_tables", "bench_peers", "bench_speed"):
        d = _load(out, stem + ".json")
        if d and d.get("seconds") is not None:
            m = d.get("machine", {})
            parts.append(f"{stem[6:]} {d['seconds']:.0f} s ({m.get('date')}, `{d.get('command')}`)")
    return ("\nTime of the last run of each part: " + "; ".join(parts) + ".\n") if parts else ""


def write_index(out: Path, ctx=None, parts: dict | None = None) -> Path:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    L = [
        "# Reports",
        "",
        "Every table and plot in this folder, with the one command that regenerates it.  Numbers are real outputs of "
        "those commands on the data in `../shared/data` (set `PPP_DATA` to use another copy); each report states the "
        "command, the toolkit version, the data and the machine it ran on.",
        "",
        f"The benchmark: `{FULL}` runs everything below marked *bench* (options: `--quick` for a fast smoke version, "
        "`--only tables,peers,speed` for some parts, `--data PATH`, `--prior PATH`, `--seeds 0,1,2`, `--conventions mocap,openpose`).  aniposelib "
        "comes with the `bench` extra: `pip install 'ppp_toolkit[bench]'`.",
        "",
    ]
    L.append(_headline(out))
    L.append("\n## Benchmark reports (`ppp bench`)\n")
    rows = []
    for name, (part, items) in OWN.items():
        if (out / name).exists():
            stem = name[:-3]
            rows.append([f"[{name}]({name}) + `{stem}.json`", "<br>".join(items), f"`{FULL} --only {part}`"])
    for name, (part, what) in OWN_PNG.items():
        if (out / name).exists():
            rows.append([f"[{name}]({name})", what, f"`{FULL} --only {part}`"])
    L.append(md_table(["file", "what", "regenerate"], rows, "lll") if rows else "(not run yet)\n")
    # ---- others
    others = sorted(p for p in out.glob("*.md") if p.name != "README.md" and p.name not in OWN)
    rows = []
    for p in others:
        text = p.read_text(errors="replace")
        cmds = _commands(text)
        js = p.with_suffix(".json")
        pngs = sorted(q.name for q in out.glob("*.png") if q.name in text and q.name not in OWN_PNG)
        files = f"[{p.name}]({p.name})" + (f" + `{js.name}`" if js.exists() else "")
        what = _title(text, p.stem) + ("<br>plots: " + ", ".join(f"[{q}]({q})" for q in pngs) if pngs else "")
        rows.append([files, what, "<br>".join(f"`{c}`" for c in cmds) if cmds else "see the file"])
    listed = {p.name for p in others} | set(OWN) | set(OWN_PNG)
    for p in others:
        listed |= {q.name for q in out.glob("*.png") if q.name in p.read_text(errors="replace")}
    rest = sorted(
        q.name
        for q in out.iterdir()
        if q.is_file()
        and q.name != "README.md"
        and q.name not in listed
        and q.suffix in (".png", ".json")
        and not (q.suffix == ".json" and (out / (q.stem + ".md")).exists())
    )
    for q in rest:
        rows.append([f"[{q}]({q})", "(no Markdown report names it)", "see the scripts in `scripts/`"])
    if rows:
        L.append("\n## Other reports in this folder (written by the scripts in `scripts/`)\n")
        L.append(md_table(["file", "what", "regenerate"], rows, "lll"))
    L.append(_runs_line(out))
    path = out / "README.md"
    atomic_write_text(path, "\n".join(L) + "\n")
    return path
