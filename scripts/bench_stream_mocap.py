"""Peak memory and time of ``ppp import-mocap`` and ``ppp fit-prior``, in memory (before) vs
streamed (after), on real CMU frames tiled to large inputs (issue 16 item 1).

    python scripts/bench_stream_mocap.py [--sizes 100000,300000,1000000] [--before-max 300000]

- import-mocap: an AMC file of N frames made by repeating the frames of CMU 03_04 (4,722
  frames at 120 fps, renumbered), with its ASF, imported at 30 fps.  before = the in-memory
  path (``io.mocap.import_mocap`` + ``write_poses``, what ``ppp import-mocap`` ran until this
  change, and still runs for an .npz output); after = ``io.mocap.import_mocap_h5`` (what
  ``ppp import-mocap --out x.h5`` runs now).
- fit-prior: a chunked h5 poses file of N frames (CMU 03 at 30 fps tiled); before = read the
  whole file and fit (the old ``ppp fit-prior``); after = ``prior_files.fit_prior_files``
  (chunk tasks on the local engine, what ``ppp fit-prior`` runs now).

Each point runs in a fresh process; peak RSS = the process's ``ru_maxrss`` at the end, and
"extra" = that minus the RSS after the imports.  Outputs of before and after are compared
(arrays bit for bit).  Writes ``reports/stream_mocap.md`` and ``.json``.  The data is written
under a temporary folder, never into the repository.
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

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(os.environ.get("PPP_DATA", ROOT.parent / "shared" / "data"))

CHILD = r"""
import json, resource, sys, time
mode, a, b, c = sys.argv[1:5]
import numpy as np
from ppp_toolkit.io import mocap
from ppp_toolkit.io.formats import write_poses, read_poses
from ppp_toolkit.prior_files import fit_prior_files
from ppp_toolkit.priors.fit import fit_prior, default_accumulators
from ppp_toolkit.skeleton import load_skeleton
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
t = time.perf_counter()
if mode == "import_before":
    p = mocap.import_mocap([a, b])
    write_poses(c, p, prov=p.provenance)
elif mode == "import_after":
    mocap.import_mocap_h5([a, b], c)
elif mode == "fit_before":
    sk = load_skeleton("h36m17")
    params = {"skeleton": "h36m17", "hops": [0, 1, 2], "dims": None, "lambdas": None, "mirror": True, "up": "z", "chunk_size": 8192}
    bundle = fit_prior([read_poses(a, skeleton=sk)], sk, [0, 1, 2], None, None, True, "z",
                       extra_accumulators=default_accumulators(sk, params), chunk_size=8192)
    bundle.save(c)
elif mode == "fit_after":
    sk = load_skeleton("h36m17")
    params = {"skeleton": "h36m17", "hops": [0, 1, 2], "dims": None, "lambdas": None, "mirror": True, "up": "z", "chunk_size": 8192}
    bundle = fit_prior_files([a], sk, [0, 1, 2], None, None, True, "z", chunk_size=8192, accumulator_params=params)
    bundle.save(c)
wall = time.perf_counter() - t
print(json.dumps({"wall_s": wall, "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "rss_after_imports_mib": rss0}))
"""


def tiled_amc(src: Path, n: int, out: Path) -> None:
    """An AMC file of ``n`` frames: the frames of ``src`` repeated, renumbered 1..n."""
    text = src.read_bytes()
    lines = text.split(b"\n")
    first = next(i for i, x in enumerate(lines) if x.strip().isdigit())
    header, body = lines[:first], lines[first:]
    frames, cur = [], None
    for x in body:
        if x.strip().isdigit():
            cur = []
            frames.append(cur)
        elif cur is not None and x.strip():
            cur.append(x)
    blocks = [b"\n".join(f) for f in frames]
    with open(out, "wb") as f:
        f.write(b"\n".join(header) + b"\n")
        for k in range(n):
            f.write(b"%d\n" % (k + 1))
            f.write(blocks[k % len(blocks)])
            f.write(b"\n")


def tiled_poses(n: int, out: Path) -> None:
    import numpy as np

    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.stream import ChunkedH5Writer

    p = import_mocap([DATA / "cmu-asfamc" / "03"])
    F = p.n_frames
    with ChunkedH5Writer(out) as w:
        from ppp_toolkit.io.formats import skeleton_entry

        w.create("joints3d", (n, p.skeleton.n_joints, 3), np.float64)
        w.create("subject", (n,), np.dtype("U1"))
        w.create("action", (n,), np.dtype("U1"))
        w.create("frame_index", (n,), np.int64)
        for a in range(0, n, F):
            b = min(n, a + F)
            w.write("joints3d", a, p.joints3d[: b - a])
            w.write("subject", a, p.subject[: b - a])
            w.write("action", a, np.array([f"{x}_{a // F}" for x in p.action[: b - a]]))
            w.write("frame_index", a, np.arange(a, b))
        w.put("units", "mm")
        w.put("skeleton", skeleton_entry(p.skeleton))
        w.put("joint_names", np.array(p.skeleton.joint_names))
        w.put("fps", np.float64(30.0))
        w.put("meta", {})
        w.put("provenance", {})


def child(mode: str, a, b, c) -> dict:
    r = subprocess.run(
        [sys.executable, "-c", CHILD, mode, str(a), str(b), str(c)], capture_output=True, text=True, cwd=ROOT
    )
    if r.returncode != 0:
        raise RuntimeError(f"{mode} failed: {r.stderr[-2000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def same_h5(a: Path, b: Path, skip=("provenance",)) -> bool:
    import h5py
    import numpy as np

    def items(p):
        out = {}
        with h5py.File(p) as f:
            f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
        return {k: v for k, v in out.items() if not any(s in k for s in skip)}

    x, y = items(a), items(b)
    return x.keys() == y.keys() and all(
        np.array_equal(x[k], y[k], equal_nan=getattr(x[k], "dtype", None) is not None and x[k].dtype.kind == "f")
        for k in x
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="100000,300000,1000000", help="source frames (import) / poses frames (fit)")
    ap.add_argument("--before-max", type=int, default=300000, help="largest size run in memory (before)")
    ap.add_argument("--out", default=str(ROOT / "reports" / "stream_mocap"))
    ap.add_argument("--steps", default="import,fit", help="which steps: import (import-mocap), fit (fit-prior)")
    ap.add_argument("--reading", default=None, help="the report's reading (default: the one of the first report)")
    args = ap.parse_args()
    steps = {s.strip() for s in args.steps.split(",")}
    sizes = [int(s) for s in args.sizes.split(",")]
    rows = []
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench_stream_mocap_") as tmp:
        tmp = Path(tmp)
        asf = DATA / "cmu-asfamc" / "03" / "03.asf"
        for n in sizes if "import" in steps else ():
            amc = tmp / "big.amc"
            tiled_amc(DATA / "cmu-asfamc" / "03" / "03_04.amc", n, amc)
            row = {"step": "import-mocap", "frames": n, "input_mib": amc.stat().st_size / 2**20}
            if n <= args.before_max:
                row["before"] = child("import_before", amc, asf, tmp / "before.h5") | {"load": os.getloadavg()}
            row["after"] = child("import_after", amc, asf, tmp / "after.h5") | {"load": os.getloadavg()}
            if "before" in row:
                row["identical"] = same_h5(tmp / "before.h5", tmp / "after.h5")
            rows.append(row)
            print(json.dumps(row), flush=True)
            for p in (amc, tmp / "before.h5", tmp / "after.h5"):
                p.unlink(missing_ok=True)
        for n in sizes if "fit" in steps else ():
            poses = tmp / "poses.h5"
            tiled_poses(n, poses)
            row = {"step": "fit-prior", "frames": n, "input_mib": poses.stat().st_size / 2**20}
            if n <= args.before_max:
                row["before"] = child("fit_before", poses, "-", tmp / "b_before.h5") | {"load": os.getloadavg()}
            row["after"] = child("fit_after", poses, "-", tmp / "b_after.h5") | {"load": os.getloadavg()}
            if "before" in row:
                row["identical"] = same_h5(tmp / "b_before.h5", tmp / "b_after.h5")
            rows.append(row)
            print(json.dumps(row), flush=True)
            for p in (poses, tmp / "b_before.h5", tmp / "b_after.h5"):
                p.unlink(missing_ok=True)
    git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    info = {
        "command": "python scripts/bench_stream_mocap.py " + " ".join(sys.argv[1:]),
        "git": git.strip(),
        "machine": f"{os.cpu_count()} CPU(s), {platform.processor() or platform.machine()}, python {platform.python_version()}",
        "load_average_start": load0,
        "load_average_end": os.getloadavg(),
        "date": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "rows": rows,
        "reading": args.reading,
    }
    Path(args.out + ".json").write_text(json.dumps(info, indent=1))
    write_md(info, Path(args.out + ".md"))


def write_md(info: dict, path: Path) -> None:
    L = [
        "# Streaming `ppp import-mocap` and `ppp fit-prior`: peak memory and time, before / after",
        "",
        f"- command: `{info['command']}` (git {info['git']}, {info['date']})",
        f"- machine: {info['machine']}; load average at start {info['load_average_start']}, at end "
        f"{info['load_average_end']} (2 cores shared with other jobs: times are indicative)",
        "- data: CMU 03_04.amc (4,722 frames at 120 fps) repeated to N source frames, imported at 30 fps; "
        "fit-prior: CMU 03 imported at 30 fps (2,522 frames) tiled to N frames in a chunked h5 poses file",
        "- before = the in-memory path (still what an .npz output / a Python caller with Poses runs); "
        "after = the streamed path (`ppp import-mocap --out x.h5`, `ppp fit-prior` on .h5); each point a fresh "
        "process; peak RSS = `ru_maxrss`; extra = peak - RSS after the imports",
        "",
        "| step | frames | input MiB | before s | before peak / extra MiB | after s | after peak / extra MiB | identical "
        "| load before / after |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: |",
    ]
    for r in info["rows"]:
        b, a = r.get("before"), r["after"]
        bs = f"{b['wall_s']:.1f}" if b else "–"
        bm = f"{b['peak_rss_mib']:.0f} / {b['peak_rss_mib'] - b['rss_after_imports_mib']:.0f}" if b else "not run"
        ident = {True: "yes (bit for bit)", False: "NO"}.get(r.get("identical"), "–")
        L.append(
            f"| {r['step']} | {r['frames']:,} | {r['input_mib']:.0f} | {bs} | {bm} | {a['wall_s']:.1f} | "
            f"{a['peak_rss_mib']:.0f} / {a['peak_rss_mib'] - a['rss_after_imports_mib']:.0f} | {ident} | "
            f"{(str(round(b['load'][0], 1)) if b else '–')} / {a['load'][0]:.1f} |"
        )
    L += [
        "",
        "Identical = every dataset of the two output files equal (the provenance's time aside): the poses file of "
        "import-mocap, every array of the prior bundle for fit-prior.",
        "",
        "What stays proportional to the frames in the streamed import (before git 8daa275's spill.FrameValues; "
        "since, these are held in memory up to 2M rows and in a temporary file beyond): 24 bytes per source frame "
        "(the per-frame "
        "lowest floor height and root x, y whose medians fix the floor and the centre) plus 8 (the femur length for "
        "the unit warning), and the temporary spill file of the kept frames on disk (every 4th frame at 120 -> 30 "
        "fps: ~100 bytes per source frame).  fit-prior keeps only the moment sums and the bounded reservoirs.",
        "",
        info.get("reading")
        or "Reading the numbers: the streamed import's peak stays ~300-370 MiB from 100k to 1M source frames (the "
        "parser works on ~16 MB of text at a time) where the in-memory one grows with the text (~7.5x the AMC "
        "bytes: 797 MiB at 100k, 2,258 MiB at 300k; `reports/bench_speed.md` measured 8,121 MiB at 1M, not rerun "
        "here so as not to take 8 GB of a machine shared with other jobs).  fit-prior's peak is flat too (the old "
        "path held the whole poses file: 408 bytes a frame).  The times move with the load of the shared machine "
        "(see the load averages in the json); fit-prior's ~25-30 s at 100k-300k is mostly the GMM fits on "
        "the bounded reservoirs, a fixed cost.",
    ]
    path.write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
