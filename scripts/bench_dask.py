"""The Dask engine vs the local engine on the same inputs (issue 16 item 3): wall time,
overhead per task, identical outputs, and a projection to N machines.

    python scripts/bench_dask.py [--fit-frames 1000000] [--tri-frames 200000] [--chunk 65536]

Runs, in this process, for each workload: the local engine, then a ``LocalCluster`` of 1 and of
2 worker processes (one thread each; the cluster's start-up timed apart):

- fit-prior: ``prior_files.fit_prior_files`` on a chunked h5 poses file of ``--fit-frames``
  frames (CMU 03 at 30 fps tiled), ``--fit-chunk`` frames a task;
- triangulate: ``workflows.triangulate_file`` (streamed, AT and HT) on a chunked h5
  predictions file of ``--tri-frames`` frames (4 Human3.6M S9 cameras, ``ppp simulate`` of the
  tiled poses), ``--chunk`` frames a task;
- simulate: ``simulate_files.simulate_file`` (streamed, noise ``typical``) of the same
  ``--tri-frames`` tiled poses on the same 4 cameras, ``--chunk`` frames a task, two passes
  (placement, then predictions: 2 tasks per range).  On a Dask cluster the client replays each
  range's random draws to hand it its generator state: that replay is timed apart
  (``StreamedSimulation.skip`` over every frame) and counted as serial in the projection.

Per task overhead = (wall with 1 worker - wall local) / tasks: what shipping a task, its result
and the bookkeeping cost beyond the work itself (the 1-worker cluster does the same work, one
task at a time, in another process).  Outputs are compared array by array (bit for bit; the
provenance / timing fields aside).  Writes ``reports/dask.md`` and ``.json``.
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
sys.path.insert(0, str(ROOT / "scripts"))
DATA = Path(os.environ.get("PPP_DATA", ROOT.parent / "shared" / "data"))


def _items(p: Path, skip=("provenance", "meta")) -> dict:
    import h5py

    out = {}
    with h5py.File(p) as f:
        f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
    return {k: v for k, v in out.items() if not any(s in k for s in skip)}


def same(a: Path, b: Path) -> bool:
    x, y = _items(a), _items(b)
    return x.keys() == y.keys() and all(
        np.array_equal(x[k], y[k], equal_nan=isinstance(x[k], np.ndarray) and x[k].dtype.kind == "f") for k in x
    )


from ppp_toolkit.engine import LocalEngine  # noqa: E402


class TimedLocal(LocalEngine):
    """The local engine, timing each task (the compute a worker would do): ``task_s``."""

    def __init__(self):
        self.inner = LocalEngine()
        self.task_s = 0.0

    def map(self, fn, tasks, window=None):
        for t in tasks:
            t0 = time.perf_counter()
            r = fn(t)
            self.task_s += time.perf_counter() - t0
            yield r

    def describe(self):
        return self.inner.describe()

    def close(self):
        pass


def _warm_up(_):
    """What a worker imports for the tasks (run once per worker before the timed runs)."""
    import ppp_toolkit.metrics.workflow  # noqa: F401
    import ppp_toolkit.prior_files  # noqa: F401
    import ppp_toolkit.priors.plausibility  # noqa: F401
    import ppp_toolkit.simulate_files  # noqa: F401
    import ppp_toolkit.triangulation.kernels  # noqa: F401
    import ppp_toolkit.workflows  # noqa: F401

    return os.getpid()


def run_fit(poses: Path, out: Path, eng, chunk: int) -> dict:
    from ppp_toolkit.prior_files import fit_prior_files, prior_tasks

    params = {"skeleton": "h36m17", "hops": [0, 1, 2], "mirror": True, "up": "z", "chunk_size": chunk}
    t = time.perf_counter()
    b = fit_prior_files([poses], "h36m17", chunk_size=chunk, engine=eng, accumulator_params=params)
    t_map = time.perf_counter() - t
    b.save(out)
    return {"wall_s": time.perf_counter() - t, "fit_s": t_map, "tasks": len(prior_tasks([poses], chunk))}


def run_tri(preds: Path, out: Path, eng, chunk: int, method: str) -> dict:
    from ppp_toolkit.triangulation import TriangulationConfig
    from ppp_toolkit.workflows import triangulate_file

    cfg = TriangulationConfig.from_options(method=method, threads=1)
    t = time.perf_counter()
    r = triangulate_file(preds, out, cfg, chunk_frames=chunk, engine=eng)
    wall = time.perf_counter() - t
    st = r.result.stream if getattr(r.result, "stream", None) else {}
    return {"wall_s": wall, "tasks": int(st.get("tasks", 0) or 0), "stream": {k: st[k] for k in st if k != "engine"}}


def _rig():
    from ppp_toolkit.io.calibration import read_rig

    return read_rig(DATA / "cameras" / "h36m-camera-parameters.json", "S9")


def run_sim(poses: Path, out: Path, eng, chunk: int) -> dict:
    from ppp_toolkit.simulate_files import simulate_file

    rig = _rig()
    t = time.perf_counter()
    s = simulate_file(poses, rig, out, "typical", seed=0, chunk_frames=chunk, engine=eng)
    wall = time.perf_counter() - t
    return {"wall_s": wall, "tasks": 2 * s["tasks"], "ranges": s["tasks"], "out_bytes": out.stat().st_size}


def replay_seconds(poses: Path) -> float:
    """What the client adds on a cluster: the random draws of every frame replayed (skip)."""
    from ppp_toolkit.simulate import StreamedSimulation
    from ppp_toolkit.stream import FrameSource, read_poses_frames

    src = FrameSource(poses, "poses")
    sk = read_poses_frames(src, slice(0, 1)).skeleton
    sim = StreamedSimulation(sk, _rig(), "typical", 0)
    t = time.perf_counter()
    sim.skip(src.n_frames)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fit-frames", type=int, default=1_000_000)
    ap.add_argument("--fit-chunk", type=int, default=65536)
    ap.add_argument("--tri-frames", type=int, default=200_000)
    ap.add_argument("--chunk", type=int, default=16384)
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--out", default=str(ROOT / "reports" / "dask"))
    args = ap.parse_args()
    from bench_stream_mocap import tiled_poses

    from ppp_toolkit.engine import get_engine

    load0 = os.getloadavg()
    res: dict = {"workloads": {}}
    with tempfile.TemporaryDirectory(prefix="bench_dask_") as tmp:
        tmp = Path(tmp)
        poses = tmp / "poses.h5"
        tiled_poses(args.fit_frames, poses)
        small = tmp / "poses_small.h5"
        tiled_poses(args.tri_frames, small)
        preds = tmp / "preds.h5"
        r = subprocess.run(
            [sys.executable, "-m", "ppp_toolkit.cli.main", "simulate", str(small), "--rig",
             str(DATA / "cameras" / "h36m-camera-parameters.json"), "--subject", "S9", "--out", str(preds)],
            capture_output=True, text=True, cwd=ROOT,
        )  # fmt: skip
        if r.returncode != 0:
            raise RuntimeError(r.stderr[-2000:])
        work = [
            ("fit-prior", lambda o, e: run_fit(poses, o, e, args.fit_chunk), args.fit_frames),
            ("triangulate AT", lambda o, e: run_tri(preds, o, e, args.chunk, "at"), args.tri_frames),
            ("triangulate HT", lambda o, e: run_tri(preds, o, e, args.chunk, "ht"), args.tri_frames),
            ("simulate", lambda o, e: run_sim(small, o, e, args.chunk), args.tri_frames),
        ]
        res["simulate_replay_s"] = replay_seconds(small)
        engines = [("local", None)] + [(f"dask {w} worker(s)", int(w)) for w in args.workers.split(",")]
        for ename, w in engines:
            t = time.perf_counter()
            eng = TimedLocal() if w is None else get_engine("dask", workers=w)
            startup = time.perf_counter() - t
            warm = 0.0
            if w is not None:  # the workers import the toolkit once (~2.4 s each here): timed apart, not per task
                t = time.perf_counter()
                list(eng.map(_warm_up, range(w)))
                warm = time.perf_counter() - t
            try:
                for name, fn, frames in work:
                    out = tmp / f"{name.replace(' ', '_')}_{w or 0}.h5"
                    t_before = getattr(eng, "task_s", 0.0)
                    row = fn(out, eng) | {"load": os.getloadavg(), "engine_start_s": startup, "warm_up_s": warm}
                    if w is None:
                        row["task_s"] = eng.task_s - t_before
                    wl = res["workloads"].setdefault(name, {"frames": frames, "runs": {}})
                    wl["runs"][ename] = row
                    ref = tmp / f"{name.replace(' ', '_')}_0.h5"
                    row["identical_to_local"] = same(ref, out) if w is not None else None
                    print(ename, name, json.dumps(row), flush=True)
            finally:
                eng.close()
    for wl in res["workloads"].values():
        loc = wl["runs"]["local"]
        n = max(1, loc["tasks"])
        d1 = wl["runs"].get("dask 1 worker(s)")
        if d1:
            wl["overhead_per_task_s"] = (d1["wall_s"] - loc["wall_s"]) / n
            wl["model"] = {"tasks": n, "work_s": loc["task_s"], "serial_s": loc["wall_s"] - loc["task_s"]}
    if "simulate" in res["workloads"] and "model" in res["workloads"]["simulate"]:
        res["workloads"]["simulate"]["model"]["serial_s"] += res["simulate_replay_s"]  # the client's replay
    git = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout
    import distributed

    res.update(
        command="python scripts/bench_dask.py " + " ".join(sys.argv[1:]),
        git=git.strip(),
        machine=f"{os.cpu_count()} CPU(s), {platform.processor() or platform.machine()}, python {platform.python_version()}",
        distributed=distributed.__version__,
        load_average_start=load0,
        load_average_end=os.getloadavg(),
        date=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )
    res["earlier_runs"] = earlier_runs(Path(args.out + ".json"))
    Path(args.out + ".json").write_text(json.dumps(res, indent=1))
    write_md(res, Path(args.out + ".md"))


def earlier_runs(path: Path, keep: int = 3) -> list:
    """The wall times of the runs before this one (from the json this run replaces): the same
    workloads on this shared machine vary from run to run, and the report says by how much."""
    if not path.is_file():
        return []
    old = json.loads(path.read_text())
    summary = {
        "git": old.get("git"),
        "date": old.get("date"),
        "load_average_start": old.get("load_average_start"),
        "walls": {n: {e: r["wall_s"] for e, r in wl["runs"].items()} for n, wl in old.get("workloads", {}).items()},
    }
    return ([summary] + list(old.get("earlier_runs", [])))[:keep]


def write_md(res: dict, path: Path) -> None:
    L = [
        "# `--engine dask`: a Dask LocalCluster of 1 and 2 workers vs the local engine",
        "",
        f"- command: `{res['command']}` (git {res['git']}, distributed {res['distributed']}, {res['date']})",
        f"- machine: {res['machine']}; load average at start {res['load_average_start']}, at end "
        f"{res['load_average_end']} — **2 cores shared with three other jobs**: a second worker has no idle core to "
        "run on, so the 2-worker times say little about scaling; the per-task overhead is the number to use",
        "- inputs: real frames tiled (CMU 03 at 30 fps); simulate: them on 4 Human3.6M S9 cameras; triangulate: `ppp simulate` of them on the same 4 "
        "cameras; every output compared with the local engine's, array by array",
        "- workers: `LocalCluster(n_workers=N, threads_per_worker=1, processes=True)`, without dask's "
        "`MALLOC_TRIM_THRESHOLD_=65536` (`engine.NO_WORKER_ENV`: with it a 16,384-frame simulate task took 2.5 s in a "
        "worker, 1.7 s without, 1.4 s in the client; medians of 5, load 7-8); its start-up and the workers' "
        "first import of the toolkit (one warm-up task per worker) are timed apart, not in the wall times",
        "- sizes: 1M frames for fit-prior, 200k for triangulate and simulate — not the issue's 10M (4-view keypoints of 10M frames "
        "are ~11 GB, on a 24 GB machine shared by four jobs); the 10x column of the projection stands in for it",
        "",
        "| workload | frames | engine | tasks | wall s | cluster start + worker imports s | identical to local | "
        "load (1 min) |",
        "| --- | ---: | --- | ---: | ---: | ---: | --- | ---: |",
    ]
    for name, wl in res["workloads"].items():
        for ename, r in wl["runs"].items():
            ident = {True: "yes (bit for bit)", False: "NO", None: "–"}[r["identical_to_local"]]
            L.append(
                f"| {name} | {wl['frames']:,} | {ename} | {r['tasks']} | {r['wall_s']:.2f} | "
                f"{r['engine_start_s']:.2f} + {r.get('warm_up_s', 0.0):.2f} | {ident} | {r['load'][0]:.2f} |"
            )
    by_engine: dict = {}
    for wl in res["workloads"].values():
        for ename, r in wl["runs"].items():
            by_engine.setdefault(ename, []).append(r["load"][0])
    L += [
        "",
        "Load (1 min) while each engine ran, min-max over its rows: "
        + "; ".join(f"{e} {min(v):.1f}-{max(v):.1f}" for e, v in by_engine.items())
        + ".  Rows run at different loads are not comparable as a speed-up: the machine's other jobs come and go.",
    ]
    fpw = res["workloads"].get("fit-prior", {})
    fp = fpw.get("model", {})
    fp_local = fpw.get("runs", {}).get("local", {}).get("wall_s", 0.0)
    runs2 = [(w["fit-prior"]["local"], w["fit-prior"].get("dask 2 worker(s)")) for w in
             [{n: {k: r["wall_s"] for k, r in x["runs"].items()} for n, x in res["workloads"].items()}]
             + [e["walls"] for e in res.get("earlier_runs", [])] if "fit-prior" in w]  # fmt: skip
    faster = sum(1 for lo, d2 in runs2 if d2 is not None and d2 < lo)
    two = f"faster than the local engine in {faster} of {len(runs2)} runs"
    loads = [r["load"][0] for wl in res["workloads"].values() for r in wl["runs"].values()]
    lo_load, hi_load = min(loads), max(loads)
    L += ["", "## Overhead per task and a projection to N machines", ""]
    L += [
        "Measured: *work* = the time spent inside the tasks with the local engine (what workers would share), "
        "*serial* = the rest of the local run (the client alone: planning, combining the parts in order, the "
        "GMM fits of fit-prior, writing the output), *overhead* = (wall with 1 worker − wall local) / tasks "
        "(shipping a task and its result between processes, the scheduler's bookkeeping).  Projection (an "
        "estimate, not a measurement): wall(N machines × c cores) ≈ serial + tasks × overhead + (work / tasks) "
        "× ceil(tasks / (N × c)) — the overhead counted as serial (the client receives every result), no "
        "contention for the shared file system; at 10x the frames, work, tasks and serial × 10 (an upper bound "
        "for fit-prior, whose GMM fits are a fixed cost).",
        "",
        "| workload | tasks | work s | serial s | overhead per task ms | 1 machine × 2 cores | 4 × 8 | 16 × 8 | "
        "10x frames on 16 × 8 |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    import math

    for name, wl in res["workloads"].items():
        m = wl.get("model")
        if not m:
            continue
        o = max(0.0, wl.get("overhead_per_task_s", 0.0))

        def proj(n, c, k=1):
            t = m["tasks"] * k
            return m["serial_s"] * k + t * o + (m["work_s"] / m["tasks"]) * math.ceil(t / (n * c))

        L.append(
            f"| {name} | {m['tasks']} | {m['work_s']:.2f} | {m['serial_s']:.2f} | {1e3 * o:.0f} | {proj(1, 2):.1f} s | "
            f"{proj(4, 8):.1f} s | {proj(16, 8):.1f} s | {proj(16, 8, 10):.1f} s |"
        )
    L += [
        "",
        f"What this says: locally most of fit-prior is task work (the joint angles of the plausibility accumulator, "
        f"{fp.get('work_s', 0):.0f} of {fp_local:.0f} s), so it is the workload that workers can share; with 2 workers "
        f"on this machine it was {two} only: the second worker has no idle core (load {lo_load:.1f}-{hi_load:.1f} "
        "in this run, mostly from other jobs; the "
        "overhead per task moves as much between runs: see 'Run to run').  Once the tasks are spread the client's share dominates: for fit-prior the GMM fits and "
        "absorbing the rows each task ships (a 65,536-frame task returns ~27 MB of joint angles and bone lengths for "
        "the seeded reservoirs and the occupancy counts: most of its per-task overhead), for triangulate HT the "
        "client's share of the run (planning the sequences, combining, writing).  Scaling further needs those moved "
        "into the tasks (occupancy histograms summed exactly in the tasks; only the rows the reservoirs keep "
        "shipped; workers writing part files) and larger tasks on a real cluster; the engine already allows it.",
    ]
    sim = res["workloads"].get("simulate")
    if sim and sim.get("model") and "simulate_replay_s" in res:
        m, loc, rp = sim["model"], sim["runs"]["local"], res["simulate_replay_s"]
        per_frame = loc.get("out_bytes", 0) / max(1, sim["frames"])
        d2 = sim["runs"].get("dask 2 worker(s)", {}).get("wall_s")
        L += [
            "",
            f"Simulate ({sim['frames']:,} frames, {loc.get('ranges', 0)} ranges, 2 tasks each): the tasks' work is "
            f"{m['work_s']:.1f} of the local {loc['wall_s']:.1f} s"
            + (f" (2 workers: {d2:.1f} s)" if d2 is not None else "")
            + ".  On a cluster the client adds two serial parts: it replays the random draws of every frame to hand "
            f"each range its generator state ({rp:.2f} s here, {100 * rp / max(m['work_s'], 1e-9):.0f} % of the "
            f"work: counted in *serial* above), and it receives and writes every range's output rows "
            f"({per_frame / 1e3:.1f} kB a frame, {loc.get('out_bytes', 0) / 1e6:.0f} MB in all: most of the overhead "
            "per task).  The replay is the price of keeping the existing random stream (every simulated file stays "
            "the same); workers writing part files would remove the second.",
        ]
    if res.get("earlier_runs"):
        L += [
            "",
            "## Run to run",
            "",
            "Wall seconds of the same command in earlier runs (the machine's other jobs vary):",
            "",
        ]
        L += ["| run | workload | " + " | ".join(res["workloads"][next(iter(res["workloads"]))]["runs"]) + " |"]
        L += ["| --- | --- |" + " ---: |" * len(res["workloads"][next(iter(res["workloads"]))]["runs"])]
        for e in [
            {
                "git": res["git"] + " (this run)",
                "walls": {n: {k: r["wall_s"] for k, r in wl["runs"].items()} for n, wl in res["workloads"].items()},
            }
        ] + res["earlier_runs"]:
            for n, w in e["walls"].items():
                L.append(f"| {e['git']} | {n} | " + " | ".join(f"{v:.2f}" for v in w.values()) + " |")
    path.write_text("\n".join(L) + "\n")


if __name__ == "__main__":
    main()
