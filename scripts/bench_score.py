"""Benchmark of `ppp score`: PPP (and the full metric set) on 1M frames.

Builds N frames (default 1,000,000) by tiling the ground truth of CMU subject 03 (120 fps,
10,082 frames) with Gaussian noise (sigma 10 mm per coordinate), four action labels, and
times (best of --repeat runs, wall clock):

1. ``evaluate + summarize`` PPP only (no GT: self-referenced PPP) -- the PPP hot path;
2. the same with a GT (GT-referenced PPP, MPJPE / root-relative / PA / N-MPJPE, PCK, AUC, PCP);
3. ``ppp score PRED.npz`` end to end in a subprocess (file read included; PPP only), and
   the time of reading the poses file alone.

Run it when the machine is quiet:  python scripts/bench_score.py [--frames 1000000]
Writes the numbers into reports/ppp.json (key "bench_score") and the section between the
bench markers of reports/ppp.md.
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
START, END = "<!-- bench_score:start -->", "<!-- bench_score:end -->"


def best(fn, repeat):
    """(best wall-clock seconds, best CPU seconds of this process and its children)."""
    import resource

    def cpu():
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    ws, cs = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), cpu()
        fn()
        ws.append(time.perf_counter() - t)
        cs.append(cpu() - c)
    return min(ws), min(cs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--data", default=os.environ.get("PPP_DATA", str(ROOT.parent / "shared" / "data")))
    ap.add_argument("--no-write", action="store_true", help="print only")
    a = ap.parse_args()

    from ppp_toolkit.io.formats import read_poses, write_poses
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.metrics.report import Params, evaluate, summarize
    from ppp_toolkit.priors.bundle import load_prior
    from ppp_toolkit.priors.plausibility import PlausibilityPrior
    from ppp_toolkit.types import Poses

    gt03 = import_mocap([Path(a.data) / "cmu-asfamc" / "03"], fps=120)
    sk = gt03.skeleton
    N = a.frames
    G = np.tile(gt03.joints3d, (int(np.ceil(N / gt03.n_frames)), 1, 1))[:N]
    P = G + np.random.default_rng(0).normal(0, 10, G.shape)
    act = np.repeat(np.array(["a", "b", "c", "d"]), int(np.ceil(N / 4)))[:N]
    subj = np.full(N, "03")
    prior = PlausibilityPrior.from_bundle(load_prior())
    params = Params(R=(0.2,))

    def ppp_only():
        summarize(evaluate(P, sk, prior=prior, params=params, subject=subj, action=act))

    def with_gt():
        summarize(evaluate(P, sk, gt=G, prior=prior, params=params, subject=subj, action=act))

    res = {"frames": N, "repeat": a.repeat}
    res["ppp_only_s"], res["ppp_only_cpu_s"] = best(ppp_only, a.repeat)
    res["with_gt_s"], res["with_gt_cpu_s"] = best(with_gt, a.repeat)
    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "pred.npz"
        write_poses(f, Poses(P, sk, 120.0, subj, act))
        res["file_mb"] = f.stat().st_size / 1e6
        res["read_s"], res["read_cpu_s"] = best(lambda: read_poses(f), a.repeat)
        exe = [
            sys.executable,
            "-c",
            "from ppp_toolkit.cli.main import main; main()",
            "score",
            str(f),
            "--json",
            str(Path(d) / "r.json"),
        ]
        res["cli_ppp_only_s"], res["cli_ppp_only_cpu_s"] = best(
            lambda: subprocess.run(exe, check=True, capture_output=True, cwd=ROOT), a.repeat
        )
    for k in ("ppp_only", "with_gt", "cli_ppp_only"):
        res[f"{k}_fps"] = N / res[f"{k}_s"]
        res[f"{k}_cpu_fps"] = N / res[f"{k}_cpu_s"]
    res["machine"] = {
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "processor": platform.processor() or platform.machine(),
        "load_avg_1m_at_end": os.getloadavg()[0],
    }
    res["command"] = "python scripts/bench_score.py" + (f" --frames {N}" if N != 1_000_000 else "")
    res["time"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")

    md = "\n".join(
        [
            START,
            f"Command: `{res['command']}` ({res['time']}; {res['machine']['cpus']} CPUs, load average "
            f"{res['machine']['load_avg_1m_at_end']:.1f} at the end; numpy {np.__version__}; best of {a.repeat}).",
            f"{N:,} frames = CMU 03 ground truth tiled, + N(0, 10 mm) noise, 4 actions.",
            "",
            "Wall-clock time depends on what else runs on the machine; CPU time (this process and its",
            "children) much less, so both are given.",
            "",
            "| what | wall (s) | frames / s (wall) | CPU (s) | frames / s (CPU) |",
            "|---|---|---|---|---|",
            f"| library `evaluate` + `summarize`, PPP@0.2 only (self-referenced) | {res['ppp_only_s']:.2f} | "
            f"{res['ppp_only_fps']:,.0f} | {res['ppp_only_cpu_s']:.2f} | {res['ppp_only_cpu_fps']:,.0f} |",
            f"| library, with GT: PPP + MPJPE, RR, PA, N-MPJPE, PCK, AUC, PCP | {res['with_gt_s']:.2f} | "
            f"{res['with_gt_fps']:,.0f} | {res['with_gt_cpu_s']:.2f} | {res['with_gt_cpu_fps']:,.0f} |",
            f"| `ppp score PRED.npz --json` end to end (process start, read, PPP, write) | {res['cli_ppp_only_s']:.2f} | "
            f"{res['cli_ppp_only_fps']:,.0f} | {res['cli_ppp_only_cpu_s']:.2f} | {res['cli_ppp_only_cpu_fps']:,.0f} |",
            f"| of which reading the {res['file_mb']:.0f} MB compressed .npz poses file | {res['read_s']:.2f} | | "
            f"{res['read_cpu_s']:.2f} | |",
            END,
        ]
    )
    print(md)
    if not a.no_write:
        jp = ROOT / "reports" / "ppp.json"
        doc = json.loads(jp.read_text()) if jp.exists() else {}
        doc["bench_score"] = res
        jp.write_text(json.dumps(doc, indent=1))
        mp = ROOT / "reports" / "ppp.md"
        text = mp.read_text() if mp.exists() else ""
        if START in text and END in text:
            text = text[: text.index(START)] + md + text[text.index(END) + len(END) :]
        else:
            text += "\n## Speed\n\n" + md + "\n"
        mp.write_text(text)


if __name__ == "__main__":
    main()
