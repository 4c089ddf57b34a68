"""I/O speed of the commands (issue 16 item 0): end-to-end wall time of `ppp triangulate` (AT, HT),
`ppp simulate` and `ppp score` against the library call they wrap, before and after the fast I/O.

Inputs: the real frames of CMU 03 (imported at 30 fps) tiled to N frames; `simulate` projects
them through the Human3.6M S9 rig (4 views, typical noise); `triangulate` reads those 2D
predictions (no ground truth kept, as in `ppp bench`'s speed part); `score` scores the HT
triangulation of CMU 03, tiled, against the tiled ground truth.  The *before* inputs are written
compressed (what the toolkit wrote before), the *after* inputs uncompressed (its default now).

Each point is one fresh process running the real command (`ppp ...` through
`ppp_toolkit.cli.main.app`) with timers wrapped around the store's reader / writer / hash, the
readers of poses and predictions (validation = the reader minus its `read_arrays`) and the
library call (`triangulate`, `simulate_predictions`, `evaluate` + `summarize`); the parent
measures the wall time from process start to exit and the peak RSS (`wait4`).  The *before*
code is this tree with `ppp_toolkit/io/store.py`, `io/formats.py` and `types.py` taken from
git commit BEFORE (`--before`), exported to `--work`.

    python scripts/bench_io.py --out reports/io_speed.md            # 200k and 1M frames
    python scripts/bench_io.py --frames 200000 --out /tmp/io.md      # quick
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BEFORE_FILES = ("ppp_toolkit/io/store.py", "ppp_toolkit/io/formats.py", "ppp_toolkit/types.py")
STEPS = ("triangulate-at", "triangulate-ht", "simulate", "score")
NOTES = [
    "- What changed (the *after* code): outputs are written uncompressed by default (npz members stored, h5 "
    "datasets contiguous; `--compress` / `PPP_COMPRESS=1` for the old deflate / gzip form); an npz of stored "
    "members is read by one pass over a memory mapping straight into fresh arrays (CRC-32 checked); an input of "
    ">= 4 MiB is hashed (SHA-256 for the provenance) by a background thread from the moment it is opened, so "
    "`provenance()` finds the hash ready; the checks of the readers are vectorised reductions (`fmin`/`fmax` for "
    "the confidence range and for inf, a max-abs pre-test before the world-bound norm, the missing-keypoint mask "
    "built once and applied in place); `is_people_file` reads one key instead of the whole input.",
    "- The results are identical: the poses / predictions / report values written are the same bit for bit "
    "(tests/io/test_store_speed.py, tests/test_validation_fast.py, tests/cli/test_compress_option.py); only the "
    "files' compression differs, and the old compressed files are still read (by `np.load`).  Checked on this "
    "benchmark's inputs at 20,000 frames, before vs after: `triangulate` HT (npz) and AT (h5), `simulate` and "
    "`score --json` give the same arrays and report values; only the input paths / SHA-256 (the inputs differ in "
    "compression), timings and times differ.",
    "- What is left between the command and its library call: Python start-up and imports (~0.9 s quiet, "
    "numba's import alone ~0.5 s; more under load), copying the input out of the page cache into fresh memory "
    "(the page faults of a fresh allocation dominate on this VM), the zip CRC-32 on read and on write, and "
    "the checks that stay in the pipeline (`_drop_far_outside`, `beyond_world_bound`: part of the library call, "
    "so of the denominator). `score` reads its ground truth twice (`metrics/workflow.load_inputs` reads "
    "every array of the GT file to see its keys, then `read_poses` reads it again): "
    '`read_arrays(gt, keys=("joints3d", "keypoints2d"))` or a key listing would remove one read.',
    "- Peak RSS: the input arrays + the output arrays + the library's working memory; streaming (issue 16 "
    "item 1) is what makes it independent of the number of frames.",
]


# ----------------------------------------------------------------------------- worker (one command)
def _worker(tree: str | None, timers_path: str, args: list[str]) -> int:
    if tree:
        sys.path.insert(0, tree)
    import warnings

    warnings.simplefilter("ignore")
    import ppp_toolkit

    assert tree is None or ppp_toolkit.__file__.startswith(tree), ppp_toolkit.__file__
    import ppp_toolkit.io.formats as formats
    import ppp_toolkit.io.store as store
    import ppp_toolkit.metrics.workflow as mwf
    import ppp_toolkit.simulate as sim
    import ppp_toolkit.workflows as wf

    T: dict = {}
    inside: list = []  # the reader (read_poses / read_predictions) running now, if any

    def timed(name, fn):
        def w(*a, **k):
            t = time.perf_counter()
            if name == "reader":
                inside.append(1)
            try:
                return fn(*a, **k)
            finally:
                dt = time.perf_counter() - t
                T[name] = T.get(name, 0.0) + dt
                if name == "reader":
                    inside.pop()
                elif name == "read" and inside:
                    T["read_in_reader"] = T.get("read_in_reader", 0.0) + dt

        return w

    ra = store.read_arrays
    timed_ra = timed("read", ra)
    for mod in (store, formats):
        mod.read_arrays = timed_ra
    for name in ("read_poses", "read_predictions"):
        f = timed("reader", getattr(formats, name))
        setattr(formats, name, f)
        try:
            import ppp_toolkit.io.openpose as op

            if hasattr(op, name):
                setattr(op, name, f)
        except ImportError:
            pass
    wa = timed("write", store.write_arrays)
    store.write_arrays = wa
    formats.write_arrays = wa
    store.file_sha256 = timed("hash", store.file_sha256)
    wf.triangulate = timed("compute", wf.triangulate)
    sim.simulate_predictions = timed("compute", sim.simulate_predictions)
    mwf.evaluate = timed("compute", mwf.evaluate)
    mwf.summarize = timed("compute", mwf.summarize)
    from ppp_toolkit.cli.main import app

    t = time.perf_counter()
    rc = 0
    try:
        app(args, standalone_mode=False)
    except SystemExit as e:  # pragma: no cover
        rc = int(e.code or 0)
    T["in_process"] = time.perf_counter() - t
    T["validate"] = T.get("reader", 0.0) - T.get("read_in_reader", 0.0)
    Path(timers_path).write_text(json.dumps(T))
    return rc


# ----------------------------------------------------------------------------- inputs
def build_inputs(work: Path, data: Path, n: int) -> dict:
    """The input files of every step at ``n`` frames, plain and compressed (cached in ``work``)."""
    from dataclasses import replace

    import numpy as np

    from ppp_toolkit.bench.common import H36M_JSON, tile_frames
    from ppp_toolkit.io.calibration import read_h36m_json
    from ppp_toolkit.io.formats import write_poses, write_predictions
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.simulate import simulate_predictions
    from ppp_toolkit.triangulation import triangulate
    from ppp_toolkit.types import Poses

    files = {
        kind: {c: work / f"{kind}_{n}{'_z' if c else ''}.npz" for c in (False, True)} for kind in ("gt", "pred", "est")
    }
    if all(p.exists() for d in files.values() for p in d.values()):
        return files
    p03 = import_mocap([data / "cmu-asfamc" / "03"])
    rig = read_h36m_json(data / H36M_JSON, "S9")
    gt = p03.select(np.arange(n) % p03.n_frames)
    pred = simulate_predictions(p03, rig, "typical", seed=0)
    big = replace(
        pred,
        keypoints2d=tile_frames(pred.keypoints2d, n),
        confidence=tile_frames(pred.confidence, n),
        joints3d_gt=None,
        keypoints2d_gt=None,
        subject=None,
        action=None,
        frame_index=None,
        extra={},
    )
    est3 = triangulate(pred, method="ht").poses
    est = Poses(tile_frames(est3, n), gt.skeleton, gt.fps, gt.subject, gt.action, gt.frame_index)
    for c in (False, True):
        _write(write_poses, files["gt"][c], gt, c)
        _write(write_predictions, files["pred"][c], big, c)
        _write(write_poses, files["est"][c], est, c)
    return files


def _write(fn, path, obj, compress):
    from ppp_toolkit.io import store

    store.set_default_compress(compress)
    try:
        fn(path, obj, prov={"note": "bench_io input"})
    finally:
        store.set_default_compress(None)


def command(step: str, files: dict, compressed: bool, out: Path, rig: Path) -> list[str]:
    f = {k: str(v[compressed]) for k, v in files.items()}
    if step.startswith("triangulate"):
        return ["triangulate", f["pred"], "--method", step.split("-")[1], "--out", str(out)]
    if step == "simulate":
        return ["simulate", f["gt"], "--rig", str(rig), "--subject", "S9", "--seed", "0", "--out", str(out)]
    return ["score", f["est"], "--gt", f["gt"], "--json", str(out.with_suffix(".json"))]


def run_point(tree: str | None, args: list[str], tmp: Path) -> dict:
    timers = tmp / "timers.json"
    if timers.exists():
        timers.unlink()
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", "--timers", str(timers)]
    if tree:
        cmd += ["--tree", tree]
    t = time.perf_counter()
    p = subprocess.Popen([*cmd, "--", *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=tmp)
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t
    err = p.stderr.read().decode() if p.stderr else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(args)}: exit {status}: {err[-2000:]}")
    T = json.loads(timers.read_text())
    T["wall"] = wall
    T["peak_rss_mib"] = ru.ru_maxrss / 1024.0
    T["other"] = wall - sum(T.get(k, 0.0) for k in ("read", "validate", "compute", "hash", "write"))
    return T


def export_before(work: Path, before: str) -> str:
    """This tree (git HEAD + working files) with the I/O files of ``before``, in ``work/before``."""
    dst = work / "before"
    if not dst.exists():
        dst.mkdir(parents=True)
        arch = subprocess.run(["git", "archive", "HEAD"], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(dst)], input=arch, check=True)
        for f in BEFORE_FILES:
            src = subprocess.run(["git", "show", f"{before}:{f}"], cwd=ROOT, capture_output=True, check=True).stdout
            (dst / f).write_bytes(src)
        people = dst / "ppp_toolkit" / "io" / "people.py"  # the old store cannot read some keys only
        if people.exists():
            people.write_text(people.read_text().replace('read_arrays(p, keys=("people",))', "read_arrays(p)"))
        (dst / "ppp_toolkit" / "cli").symlink_to(dst / "cli")
    return str(dst)


# ----------------------------------------------------------------------------- report
def fmt_row(step, n, b, a) -> str:
    def r(T):
        return T["wall"] / T["compute"] if T.get("compute") else float("nan")

    return (
        f"| {step} | {n:,} | {b['wall']:.2f} | {a['wall']:.2f} | {b['compute']:.2f} | {a['compute']:.2f} | "
        f"{r(b):.2f} | **{r(a):.2f}** | {b['peak_rss_mib']:.0f} | {a['peak_rss_mib']:.0f} |"
    )


def fmt_breakdown(step, n, tag, T) -> str:
    cols = ("read", "validate", "hash", "compute", "write", "other")
    return f"| {step} | {n:,} | {tag} | {T['wall']:.2f} | " + " | ".join(f"{T.get(c, 0.0):.2f}" for c in cols) + " |"


def report(results: list, meta: dict) -> str:
    L = [
        "# I/O at the speed of the kernels: commands vs their library calls (issue 16 item 0)",
        "",
        f"- command: `{meta['command']}`",
        f"- toolkit: git {meta['git']}; before = this tree with {', '.join(f'`{f}`' for f in BEFORE_FILES)} "
        f"of `{meta['before']}` (compressed outputs, np.load + a second pass to hash, multi-pass validation)",
        f"- machine: {meta['machine']}; load average at start {meta['load_start']}, at end {meta['load_end']} "
        "(a shared 2-core machine: other jobs ran at the same time, so absolute times are noisy; "
        "each point was run once, before and after interleaved)",
        "- inputs: real CMU 03 frames tiled to N; 4 views (H36M S9 rig), typical noise; before: inputs "
        "written compressed (the old default), after: uncompressed (the new default); see the script's docstring",
        "- wall = fresh process, start to exit (Python start-up and imports included); compute = the library "
        "call inside that same run (`triangulate` / `simulate_predictions` / `evaluate` + `summarize`); "
        "ratio = wall / compute (goal: <= 1.4); peak RSS of the whole process",
        "",
        "## 1. Wall time of the command vs the library call",
        "",
        "| step | frames | wall before (s) | wall after (s) | compute before (s) | compute after (s) | "
        "ratio before | ratio after | peak RSS before (MiB) | peak RSS after (MiB) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for step, n, b, a in results:
        L.append(fmt_row(step, n, b, a))
    L += [
        "",
        "## 2. Where the time goes (seconds)",
        "",
        "read = `read_arrays` (unzip / decompress / copy; every call, e.g. also `is_people_file` before and score's look at the GT keys); validate = the rest of `read_poses` / "
        "`read_predictions` (shapes, finite values, confidence range, world bound, NaN fixes); hash = "
        "waiting for the SHA-256 of the inputs in `provenance()` (after: computed by a background thread "
        "while the input was parsed, so mostly 0); compute = the library call; write = `write_arrays` "
        "(incl. zlib before); other = the rest (Python start-up and imports ~0.9 s, prior loading, the "
        "summary tables, the numba dispatch).",
        "",
        "| step | frames | code | wall | read | validate | hash | compute | write | other |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for step, n, b, a in results:
        L.append(fmt_breakdown(step, n, "before", b))
        L.append(fmt_breakdown(step, n, "after", a))
    L += ["", "## 3. Notes", ""] + meta.get("notes", [])
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--tree", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--timers", default=None, help=argparse.SUPPRESS)
    ap.add_argument("--frames", type=int, nargs="+", default=[200_000, 1_000_000])
    ap.add_argument("--steps", nargs="+", default=list(STEPS), choices=STEPS)
    ap.add_argument("--before", default="021f6db", help="git commit of the old I/O files")
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--work", default="/tmp/ppp_bench_io")
    ap.add_argument("--out", default=str(ROOT / "reports" / "io_speed.md"))
    ap.add_argument("--json", default=None, help="also write the raw timings (default: next to --out)")
    ap.add_argument("--report-only", action="store_true", help="re-render --out from the timings in --json")
    a, rest = ap.parse_known_args(argv)
    if a.worker:
        args = rest[1:] if rest[:1] == ["--"] else rest
        return _worker(a.tree, a.timers, args)
    if a.report_only:
        raw_json = json.loads(Path(a.json or Path(a.out).with_suffix(".json")).read_text())
        pts = [(q["step"], q["frames"], q["before"], q["after"]) for q in raw_json["points"]]
        Path(a.out).write_text(report(pts, {**raw_json["meta"], "notes": NOTES}))
        return 0
    work = Path(a.work)
    work.mkdir(parents=True, exist_ok=True)
    data = Path(a.data)
    rig = data / "cameras" / "h36m-camera-parameters.json"
    load_start = [round(x, 2) for x in os.getloadavg()]
    tree = export_before(work, a.before)
    # warm the numba cache of both trees (kernels compile once per source tree)
    small = build_inputs(work, data, 3000)
    for t in (tree, None):
        for m in ("triangulate-at", "triangulate-ht"):
            run_point(t, command(m, small, True, work / "warm.npz", rig), work)
    results = []
    raw = []
    for n in a.frames:
        files = build_inputs(work, data, n)
        for step in a.steps:
            out = work / f"out_{step}_{n}.npz"
            b = run_point(tree, command(step, files, True, out, rig), work)
            af = run_point(None, command(step, files, False, out, rig), work)
            results.append((step, n, b, af))
            raw.append({"step": step, "frames": n, "before": b, "after": af})
            print(f"{step} {n}: before {b['wall']:.2f} s, after {af['wall']:.2f} s, compute {af['compute']:.2f} s")
            for p in work.glob("out_*"):
                p.unlink()
    git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout
    meta = {
        "command": "python scripts/bench_io.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "git": git.strip(),
        "before": a.before,
        "machine": f"{os.cpu_count()} CPU(s), python {platform.python_version()}",
        "load_start": load_start,
        "load_end": [round(x, 2) for x in os.getloadavg()],
    }
    Path(a.json or Path(a.out).with_suffix(".json")).write_text(json.dumps({"meta": meta, "points": raw}, indent=1))
    Path(a.out).write_text(report(results, {**meta, "notes": NOTES}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
