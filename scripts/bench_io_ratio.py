"""End-to-end time vs the library call's compute (issue 16 item 0), before and after a change:
``ppp simulate``, ``ppp triangulate --method at``, ``ppp triangulate`` (HT) and ``ppp score``
on .h5 inputs of N real frames (streamed, the default for .h5), each command's wall time
divided by the library call on arrays already in memory; plus the I/O stages this work
changed, in CPU seconds (less sensitive to the load of a shared machine than wall time).

Both trees are ``git archive`` exports of the named revisions (``ppp_toolkit/`` and ``cli/``,
run with ``PYTHONPATH`` pointing at them), so uncommitted work in the checkout is not
measured.  Each tree is warmed first (numba caches its kernels next to the sources), then
every command runs before / after alternately in fresh processes.  The outputs of the two
trees are compared (every array, bit for bit; meta and provenance but the timings).

    .venv/bin/python scripts/bench_io_ratio.py --before 6782a77 --after HEAD [--sizes 200000,1000000] [--repeat 3] [--digest cold|warm]

Frames: CMU 03 imported with ``ppp import-mocap`` (2,522 frames at 30 fps) tiled to N, one
sequence per 100,000 frames (``scripts/bench_stream.py``'s inputs); rig Human3.6M S9 (4
views).  Writes reports/io_ratio.md and .json (``--report NAME``: reports/NAME.*); the big files are deleted.
``--only "triangulate AT"`` measures some commands (simulate, and HT for score, still make the inputs).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import bench_stream as bs  # noqa: E402  (the inputs and the library-call code of the streaming report)

PY = sys.executable
RIG = bs.DATA / "cameras" / "h36m-camera-parameters.json"
COMMANDS = ("simulate", "triangulate AT", "triangulate HT", "score")

STAGES = r"""
import json, sys, time
import numpy as np
from ppp_toolkit.stream import FrameSource, frame_ranges, read_frames, read_predictions_frames, sequence_label_bytes
path = sys.argv[1]
src = FrameSource(path, "predictions")
out = {}
t = time.process_time()
for a, b, lab in sequence_label_bytes(src, 65536):
    pass
out["label pass (sequence_label_bytes)"] = time.process_time() - t
t = time.process_time()
for a, b in frame_ranges(src.n_frames, 81920):
    read_frames(src.path, ["subject", "action"], slice(a, b), src.n_frames)
out["the chunks' subject + action reads"] = time.process_time() - t
try:
    src = FrameSource(path, "predictions", skip=("keypoints2d_gt",))
except TypeError:
    pass
from ppp_toolkit.workflows import _sequence_counts
labels, counts, sub, ids = _sequence_counts(src, 65536)
t = time.process_time()
read_predictions_frames(src, sub)
out["the first pass's sampled frames"] = time.process_time() - t
t = time.process_time()
for a, b in frame_ranges(src.n_frames, 81920):
    read_predictions_frames(src, slice(a, b))
out["the chunks' read + validation (triangulate's keys)"] = time.process_time() - t
try:  # the compiled point checks the streamed triangulate's tasks read with (trees that have them)
    read_predictions_frames(src, slice(0, 1), True)  # (loads the kernel: not timed)
    t = time.process_time()
    for a, b in frame_ranges(src.n_frames, 81920):
        read_predictions_frames(src, slice(a, b), True)
    out["the same, compiled point checks (the tasks' read)"] = time.process_time() - t
except TypeError:
    out["the same, compiled point checks (the tasks' read)"] = None
from ppp_toolkit.stream import ChunkedH5Writer
lab = read_frames(src.path, ["subject"], slice(0, src.n_frames), src.n_frames)["subject"]
t = time.process_time()
with ChunkedH5Writer(sys.argv[2]) as w:
    w.create("subject", (len(lab),), lab.dtype)
    for a, b in frame_ranges(len(lab), 81920):
        w.write("subject", a, lab[a:b])
out["writing one label dataset (ChunkedH5Writer)"] = time.process_time() - t
print(json.dumps(out))
"""


def export_tree(rev: str, dest: Path) -> str:
    """``ppp_toolkit/`` and ``cli/`` of ``rev`` under ``dest`` (cli as ``ppp_toolkit/cli``); the full hash."""
    full = subprocess.run(
        ["git", "rev-parse", rev], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.strip()
    dest.mkdir(parents=True, exist_ok=True)
    tar = subprocess.run(["git", "archive", full, "ppp_toolkit", "cli"], cwd=ROOT, capture_output=True, check=True)
    subprocess.run(["tar", "-x", "-C", str(dest)], input=tar.stdout, check=True)
    shutil.move(str(dest / "cli"), str(dest / "ppp_toolkit" / "cli"))
    return full


def env_for(tree: Path) -> dict:
    """``tree`` first on the path, and its own digest cache (``$PPP_DIGEST_CACHE``, emptied before
    each measured command: every run hashes its input, cold).  Python writes and reads its
    bytecode caches as in an installed package (``PYTHONDONTWRITEBYTECODE`` dropped: with it,
    every process compiled the toolkit's modules from source, ~0.1 s a command)."""
    env = {**os.environ, "PYTHONPATH": str(tree), "PPP_DIGEST_CACHE": str(tree / "digest_cache")}
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


#: ``--digest``: "cold" (each run hashes its inputs: its tree's digest cache emptied first) or
#: "warm" (the digests an earlier run of the command kept: what a second command on the same input pays)
DIGEST = {"mode": "cold"}

PPP_MAIN = "import sys; from ppp_toolkit.cli.main import main; sys.argv[0] = 'ppp'; sys.exit(main())"


def run(argv, tree: Path) -> dict:
    """A fresh process with ``tree`` first on the path (cwd outside the checkout): wall and
    CPU seconds, peak RSS, the 1-minute load average before it."""
    if DIGEST["mode"] == "cold":
        shutil.rmtree(tree / "digest_cache", ignore_errors=True)  # cold: the run hashes its input
    load = os.getloadavg()[0]
    t0 = time.perf_counter()
    p = subprocess.Popen(argv, env=env_for(tree), cwd=tempfile.gettempdir(), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT)  # fmt: skip
    _, status, ru = os.wait4(p.pid, 0)
    wall = time.perf_counter() - t0
    text = p.stdout.read().decode(errors="replace") if p.stdout else ""
    if status != 0:
        raise RuntimeError(f"{' '.join(map(str, argv))} failed ({status}): {text[-3000:]}")
    return {"wall_s": wall, "cpu_s": ru.ru_utime + ru.ru_stime, "peak_rss_mib": ru.ru_maxrss / 1024, "load_1min": load}


def ppp(tree: Path, *args) -> list:
    return [PY, "-c", PPP_MAIN, *map(str, args)]


def lib_time(tree: Path, kind: str, *paths) -> float:
    p = subprocess.run([PY, "-c", bs.LIB, kind, *map(str, paths)], env=env_for(tree), cwd=tempfile.gettempdir(),
                       capture_output=True, text=True)  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(p.stderr[-3000:])
    return json.loads(p.stdout.strip().splitlines()[-1])["lib_s"]


def commands(tree: Path, d: Path, tag: str) -> dict:
    """name -> (argv, output path) for one tree; inputs shared (``d/poses.h5``, ``d/preds.h5``)."""
    o = {k: d / f"{tag}_{s}" for k, s in zip(COMMANDS, ("preds.h5", "at.h5", "ht.h5", "score.json"))}
    return {
        "simulate": (ppp(tree, "simulate", d / "poses.h5", "--rig", RIG, "--seed", 1, "--out", o["simulate"]), o["simulate"]),
        "triangulate AT": (ppp(tree, "triangulate", d / "preds.h5", "--method", "at", "--out", o["triangulate AT"]),
                           o["triangulate AT"]),
        "triangulate HT": (ppp(tree, "triangulate", d / "preds.h5", "--out", o["triangulate HT"]), o["triangulate HT"]),
        "score": (ppp(tree, "score", d / "ht.h5", "--gt", d / "preds.h5", "--json", o["score"]), o["score"]),
    }  # fmt: skip


def _diff_keys(x, y, prefix="") -> list:
    """The dotted keys where two JSON values differ."""
    if isinstance(x, dict) and isinstance(y, dict):
        out = []
        for k in sorted(set(x) | set(y), key=str):
            out += _diff_keys(x[k], y[k], f"{prefix}{k}.") if k in x and k in y else [f"{prefix}{k}"]
        return out
    return [] if x == y else [prefix.rstrip(".")]


def compare(a: Path, b: Path) -> dict:
    """``{"arrays_identical": bool (None for a JSON report), "differs_in": [keys]}``: every array
    bit for bit (an h5 output), and the keys where the JSON meta / the report differs (timings,
    the time and the command line left out)."""
    if a.suffix == ".json":
        ja, jb = (json.loads(x.read_text()) for x in (a, b))
        for j in (ja, jb):
            j.pop("time", None), j.pop("command", None)
        return {"arrays_identical": None, "differs_in": _diff_keys(ja, jb)}
    from ppp_toolkit.io.store import read_arrays

    ma, mb = (json.loads(str(read_arrays(x, keys=["meta"])["meta"])) for x in (a, b))
    for m in (ma, mb):
        for k in ("seconds", "fps"):
            (m.get("summary") or {}).pop(k, None)
    return {
        "arrays_identical": bool(bs.same_h5(a, b, string_values=True)),
        "string_storage": bs.string_storage(a, b),
        "differs_in": _diff_keys(ma, mb),
    }


def _median(xs):
    xs = sorted(xs)
    return xs[len(xs) // 2] if len(xs) % 2 else 0.5 * (xs[len(xs) // 2 - 1] + xs[len(xs) // 2])


def measure(trees: dict, d: Path, n: int, record, no_library: bool, only=COMMANDS, repeat: int = 1) -> None:
    """The commands ``only`` before / after on the inputs in ``d``; rows and checks appended to
    ``record`` (None: a warm-up, nothing kept).  The next command's input is the 'after' tree's
    output (simulate's, HT's: run by the 'after' tree alone when not measured).  ``repeat``:
    each command runs that many times, before / after alternately, each run followed by its
    tree's library call (a shared machine's speed drifts by tens of percent within minutes: a
    run and its library call are next to each other); a row gives the medians of the wall
    times and of the per-run ratios, and every run's wall times."""
    cmds = {tag: commands(tree, d, tag) for tag, tree in trees.items()}
    kinds = {"simulate": "simulate", "triangulate AT": "at", "triangulate HT": "ht", "score": "score"}
    lib_inputs = {"simulate": (d / "poses.h5", RIG), "at": (d / "preds.h5",), "ht": (d / "preds.h5",),
                  "score": (d / "ht.h5", d / "preds.h5")}  # fmt: skip
    for name in COMMANDS:
        needed = name == "simulate" or (name == "triangulate HT" and "score" in only)
        if name not in only and not needed:
            continue
        measured = name in only and record is not None
        runs: dict = {"before": [], "after": []}
        libs: dict = {"before": [], "after": []}
        if measured and DIGEST["mode"] == "warm":  # one run each, not measured: the digests of its inputs kept
            for tag in ("before", "after"):
                run(cmds[tag][name][0], trees[tag])
        for _ in range(repeat if measured else 1):
            for tag in ("before", "after") if name in only else ("after",):  # one after the other, same input
                argv, out = cmds[tag][name]
                out.unlink(missing_ok=True)  # a new output each run (replacing one costs ext4 a flush at the rename)
                runs[tag].append(run(argv, trees[tag]))
                if measured and not no_library:
                    libs[tag].append(lib_time(trees[tag], kinds[name], *lib_inputs[kinds[name]]))
        if name not in only:
            os.replace(cmds["after"][name][1], d / ("preds.h5" if name == "simulate" else "ht.h5"))
            continue
        if record is not None:
            checks = record[1]
            checks.append({"command": name, "frames": n, **compare(cmds["before"][name][1], cmds["after"][name][1])})
            print(json.dumps(checks[-1]), flush=True)
        if name in ("simulate", "triangulate HT"):  # the next commands' input (disk: moved, not copied)
            os.replace(cmds["after"][name][1], d / ("preds.h5" if name == "simulate" else "ht.h5"))
        for tag in ("before", "after"):
            cmds[tag][name][1].unlink(missing_ok=True)
        if record is None:
            continue
        for tag in ("before", "after"):
            rs, ls = runs[tag], libs[tag]
            r = {k: _median([x[k] for x in rs]) for k in rs[0]}
            row = {
                "command": name,
                "frames": n,
                "tree": tag,
                "wall_s": round(r["wall_s"], 2),
                "cpu_s": round(r["cpu_s"], 2),
                "peak_rss_mib": round(r["peak_rss_mib"]),
                "library_s": round(_median(ls), 2) if ls else None,
                "ratio": round(_median([x["wall_s"] / lb for x, lb in zip(rs, ls)]), 2) if ls else None,
                "load_1min": round(r["load_1min"], 2),
                "runs": len(rs),
                "walls_s": [round(x["wall_s"], 2) for x in rs],
                "library_runs_s": [round(x, 2) for x in ls],
            }
            record[0].append(row)
            print(json.dumps(row), flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", help="git revision measured as 'before' (required but with --render)")
    ap.add_argument("--after", default="HEAD", help="git revision measured as 'after'")
    ap.add_argument("--sizes", default="200000,1000000")
    ap.add_argument("--work", default="/tmp/ppp_bench_io_ratio")
    ap.add_argument("--no-library", action="store_true", help="skip the library calls (no ratios)")
    ap.add_argument("--only", default=",".join(COMMANDS), help="the commands measured (comma-separated)")
    ap.add_argument("--report", default="io_ratio", help="reports/NAME.md and .json")
    ap.add_argument("--render", action="store_true", help="only write reports/NAME.md again from its .json")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each command and library call (medians reported)")
    ap.add_argument("--digest", choices=("cold", "warm"), default="cold",
                    help="cold: every run hashes its inputs; warm: their digests kept by an earlier run")  # fmt: skip
    args = ap.parse_args()
    DIGEST["mode"] = args.digest
    if args.render:
        render(
            json.loads((ROOT / "reports" / f"{args.report}.json").read_text()), ROOT / "reports" / f"{args.report}.md"
        )
        return
    if not args.before:
        ap.error("--before: required")
    only = tuple(c.strip() for c in args.only.split(","))
    if not set(only) <= set(COMMANDS):
        ap.error(f"--only: expected some of {', '.join(COMMANDS)}, got {args.only!r}")
    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    trees = {"before": work / "tree_before", "after": work / "tree_after"}
    revs = {k: export_tree(getattr(args, k), t) for k, t in trees.items()}
    base = work / "s03.h5"
    subprocess.run([str(Path(PY).with_name("ppp")), "import-mocap", str(bs.DATA / "cmu-asfamc" / "03"), "--out",
                    str(base)], check=True, capture_output=True)  # fmt: skip
    # warm each tree (numba writes its kernel caches next to the sources) on a small input
    warm = work / "warm"
    warm.mkdir()
    bs.tile(base, warm / "poses.h5", 10_000)
    measure(trees, warm, 10_000, None, args.no_library)
    rows, checks, stages = [], [], []
    for n in [int(s) for s in args.sizes.split(",")]:
        d = work / str(n)
        d.mkdir()
        bs.tile(base, d / "poses.h5", n)
        measure(trees, d, n, (rows, checks), args.no_library, only, args.repeat)
        for tag in ("before", "after"):
            p = subprocess.run([PY, "-c", STAGES, str(d / "preds.h5"), str(d / f"{tag}_labels.h5")],
                               env=env_for(trees[tag]), cwd=tempfile.gettempdir(), capture_output=True, text=True)  # fmt: skip
            if p.returncode != 0:
                raise RuntimeError(p.stderr[-3000:])
            st = {"frames": n, "tree": tag, "load_1min": round(os.getloadavg()[0], 2)}
            st.update(
                {
                    k: None if v is None else round(v, 3)
                    for k, v in json.loads(p.stdout.strip().splitlines()[-1]).items()
                }
            )
            stages.append(st)
            print(json.dumps(st), flush=True)
        shutil.rmtree(d, ignore_errors=True)
    report = {
        "command": "python scripts/bench_io_ratio.py " + " ".join(sys.argv[1:]),
        "before": revs["before"],
        "after": revs["after"],
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "python": platform.python_version()},
        "load_at_end": os.getloadavg(),
        "repeat": args.repeat,
        "digest": args.digest,
        "rows": rows,
        "checks": checks,
        "stages_cpu_s": stages,
    }
    (ROOT / "reports" / f"{args.report}.json").write_text(json.dumps(report, indent=1) + "\n")
    render(report, ROOT / "reports" / f"{args.report}.md")


SAMPLED = "the first pass's sampled frames"


def render(report: dict, path: Path) -> None:
    """reports/NAME.md from the report dict (``--render``: from reports/NAME.json again)."""
    revs = {k: report[k] for k in ("before", "after")}
    rows, checks = report["rows"], report["checks"]
    stages = [
        {(SAMPLED if k.startswith("the first pass's ") else k): v for k, v in s.items()} for s in report["stages_cpu_s"]
    ]
    md = [
        "# End-to-end time vs the library call (issue 16 item 0), before and after",
        "",
        f"`{report['command']}`: before = git {revs['before'][:7]}, after = git {revs['after'][:7]} (both `git archive` "
        f"exports); {report['machine']['platform']}, {report['machine']['cpus']} CPUs shared with other work (the "
        "1-minute load average before each run is in the table: compare rows of similar load).",
        "",
        "Inputs: CMU 03 (`ppp import-mocap`, 2,522 frames at 30 fps) tiled to N frames, one sequence per 100,000 "
        "frames; rig Human3.6M S9, 4 views; `ppp simulate --seed 1` makes the predictions file the other commands "
        "read (score: the HT output against it). Every command is streamed (the default for .h5 files) and runs "
        "in a fresh process, before and after one after the other. Library = the library call on arrays already in "
        "memory, a fresh process, each tree its own (`simulate_predictions`, `triangulate`, `evaluate` + "
        "`summarize`; scripts/bench_stream.py's code); ratio = wall / library (goal: <= 1.4)."
        + (
            f" Each command ran {report['repeat']} times, before / after alternately, each run followed by its "
            "tree's library call ("
            + (
                "every run hashes its input cold"
                if report.get("digest", "cold") == "cold"
                else "the inputs' SHA-256 digests kept by an unmeasured run before: no run hashes its input"
            )
            + ("; a new output file each run" if "digest" in report else "")  # (reports before --digest: replaced)
            + "; Python's bytecode caches on, as installed): the "
            "table gives the medians of the wall times and of the per-run ratios; every run's wall times follow it."
            if report.get("repeat", 1) > 1
            else ""
        ),
        "",
        *(["Reading (written after the run): " + report["reading"], ""] if report.get("reading") else []),
        "| command | frames | tree | wall s | CPU s | peak RSS MiB | library s | wall / library | load |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        md.append(
            f"| {r['command']} | {r['frames']:,} | {r['tree']} | {r['wall_s']:.2f} | {r['cpu_s']:.2f} | "
            f"{r['peak_rss_mib']:,} | {r['library_s'] if r['library_s'] is not None else '-'} | "
            f"{r['ratio'] if r['ratio'] is not None else '-'} | {r['load_1min']} |"
        )
    if report.get("repeat", 1) > 1:
        md += ["", "Every run, wall s (command; library call):", ""]
        for r in rows:
            md.append(f"- {r['command']}, {r['frames']:,}, {r['tree']}: {', '.join(f'{w:.2f}' for w in r['walls_s'])}; "
                      f"{', '.join(f'{w:.2f}' for w in r['library_runs_s'])}")  # fmt: skip
    md += ["", "Outputs of the two trees: every array bit for bit; where the meta (h5) or the report (JSON) differs, "
           "timings and provenance aside:", ""]  # fmt: skip
    for c in checks:
        arr = {True: "arrays identical", False: "arrays DIFFERENT", None: "report"}[c["arrays_identical"]]
        strings = c.get("string_storage") or []
        md.append(
            f"- {c['command']} at {c['frames']:,} frames: {arr}; differs in: {', '.join(c['differs_in']) or 'nothing'}"
            + (f"; string storage (same values): {', '.join(strings)}" if strings else "")
        )
    md += ["", "I/O stages of a streamed triangulate on the predictions file, CPU seconds (one process each):", ""]
    keys: list = []
    for st in stages:
        keys += [k for k in st if k not in ("frames", "tree", "load_1min") and k not in keys]
    md.append("| frames | tree | " + " | ".join(keys) + " | load |")
    md.append("|---:|---|" + "---:|" * len(keys) + "---:|")
    for s in stages:
        md.append(
            f"| {s['frames']:,} | {s['tree']} | "
            + " | ".join(f"{s[k]:.2f}" if s.get(k) is not None else "-" for k in keys)
            + f" | {s['load_1min']} |"
        )
    path.write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
