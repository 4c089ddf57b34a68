"""Peak memory of a streamed triangulation against the number of sequences (issue 16): the
first pass samples 512 frames of every sequence (robust AT's scale, HT's up, the per-sequence
prior), so a file of many short sequences samples many frames.  Streamed HT and robust AT on
200,000 frames (CMU 03 tiled, rig H36M S9) cut into 2, 200 or 2,000 sequences, before / after.

    .venv/bin/python scripts/bench_sequences.py --before d2a98d6 --after HEAD

Both trees are ``git archive`` exports (scripts/bench_io_ratio.py's), warmed first; each run is a
fresh process (peak RSS = ``ru_maxrss``); the two trees' outputs are compared (every array bit
for bit, the meta but its timings).  Writes reports/sequences.md and .json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))
import bench_io_ratio as br  # noqa: E402  (trees, fresh-process runs)
import bench_stream as bs  # noqa: E402  (the inputs)

FRAMES = 200_000
SEQUENCES = (2, 200, 2000)
METHODS = {"HT": [], "AT robust": ["--method", "at", "--robust"]}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--before", required=True)
    ap.add_argument("--after", default="HEAD")
    ap.add_argument("--work", default="/tmp/ppp_bench_sequences")
    args = ap.parse_args()
    work = Path(args.work)
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    trees = {"before": work / "tree_before", "after": work / "tree_after"}
    revs = {k: br.export_tree(getattr(args, k), t) for k, t in trees.items()}
    rig, _, base = bs.bench_inputs(work)
    rows, checks = [], []
    for warm in (True, False):
        for n_seq in SEQUENCES[:1] if warm else SEQUENCES:
            frames = 5_000 if warm else FRAMES
            bs.SEQ_FRAMES = frames // n_seq
            poses, preds = work / "poses.h5", work / "preds.h5"
            bs.tile(base, poses, frames)
            br.run(br.ppp(trees["after"], "simulate", poses, "--rig", rig, "--seed", 1, "--out", preds), trees["after"])
            for name, opts in METHODS.items():
                res = {}
                for tag, tree in trees.items():
                    out = work / f"{tag}.h5"
                    res[tag] = br.run(br.ppp(tree, "triangulate", preds, *opts, "--out", out), tree)
                if warm:
                    continue
                same = bs.same_h5(work / "before.h5", work / "after.h5", string_values=True)
                c = br.compare(work / "before.h5", work / "after.h5")
                checks.append({"method": name, "sequences": n_seq, "arrays_identical": bool(same),
                               "meta_differs_in": c["differs_in"]})  # fmt: skip
                for tag in trees:
                    r = res[tag]
                    rows.append({"method": name, "frames": frames, "sequences": n_seq, "sampled_frames":
                                 n_seq * min(512, frames // n_seq), "tree": tag, "wall_s": round(r["wall_s"], 2),
                                 "peak_rss_mib": round(r["peak_rss_mib"]), "load_1min": round(r["load_1min"], 2)})  # fmt: skip
                    print(json.dumps(rows[-1]), flush=True)
    report = {
        "command": "python scripts/bench_sequences.py " + " ".join(sys.argv[1:]),
        "before": revs["before"],
        "after": revs["after"],
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "rows": rows,
        "checks": checks,
    }
    (ROOT / "reports" / "sequences.json").write_text(json.dumps(report, indent=1) + "\n")
    render(report, ROOT / "reports" / "sequences.md")
    shutil.rmtree(work, ignore_errors=True)


def render(report: dict, path: Path) -> None:
    md = [
        "# Streamed triangulation's memory against the number of sequences (issue 16)",
        "",
        f"`{report['command']}`: before = git {report['before'][:7]}, after = git {report['after'][:7]} (`git archive` "
        f"exports); {report['machine']['platform']}, {report['machine']['cpus']} CPUs.",
        "",
        f"Input: CMU 03 (`ppp import-mocap`) tiled to {FRAMES:,} frames and cut into 2, 200 or 2,000 sequences of equal "
        "length; `ppp simulate --seed 1` through the H36M S9 rig (4 views). The first pass samples min(512, the "
        "sequence's frames) frames of every sequence. Each run a fresh process; peak RSS = `ru_maxrss`.",
        "",
        "| method | sequences | sampled frames | tree | wall s | peak RSS MiB | load |",
        "|---|---:|---:|---|---:|---:|---:|",
    ]
    for r in report["rows"]:
        md.append(f"| {r['method']} | {r['sequences']:,} | {r['sampled_frames']:,} | {r['tree']} | {r['wall_s']:.2f} | "
                  f"{r['peak_rss_mib']:,} | {r['load_1min']} |")  # fmt: skip
    md += [
        "",
        "Outputs of the two trees (every array bit for bit, label storage aside; the meta but its timings; "
        "each tree reads its own copy of the shipped prior, so HT's prior.path differs):",
        "",
    ]
    for c in report["checks"]:
        md.append(f"- {c['method']}, {c['sequences']:,} sequences: arrays "
                  f"{'identical' if c['arrays_identical'] else 'DIFFERENT'}; the meta differs in: "
                  f"{', '.join(c['meta_differs_in']) or 'nothing'}")  # fmt: skip
    path.write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
