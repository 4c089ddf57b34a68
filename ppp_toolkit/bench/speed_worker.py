"""One timed step of the speed part, in its own process (``python -m ppp_toolkit.bench.speed_worker``).

A fresh process per (step, frames) point makes the memory numbers clean: inputs are built
(real frames tiled, not timed), the peak-RSS mark is reset (``/proc/self/clear_refs``), the
step runs ``repeats`` times, and the worker prints one JSON line::

    {"step", "frames", "seconds": [...], "rss_before_mib", "peak_rss_mib", "peak_extra_mib",
     "output_mib", "maxrss_mib", "input_mib", "units", "memory_method"}

``peak_extra_mib`` = peak RSS during the runs minus RSS before them (the step's working
memory plus its output; the inputs are already resident).  Where the peak-RSS mark cannot
be reset, ``tracemalloc`` measures the first run instead (``memory_method``).
"""

from __future__ import annotations

import argparse
import gc
import json
import resource
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

STEPS = (
    "import-mocap",
    "simulate",
    "fit-prior",
    "triangulate-lt",
    "triangulate-at",
    "triangulate-ht-plain",
    "triangulate-ht",
    "score",
    "aniposelib-triangulate",
)


def _status() -> dict:
    d = {}
    try:
        for line in open("/proc/self/status"):
            if line.startswith(("VmHWM", "VmRSS")):
                k, v = line.split(":")
                d[k] = int(v.split()[0]) / 1024.0
    except OSError:
        pass
    return d


def _reset_peak() -> bool:
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")
        return True
    except OSError:
        return False


def _nbytes(obj) -> int:
    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if isinstance(obj, dict):
        return sum(_nbytes(v) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_nbytes(v) for v in obj)
    if hasattr(obj, "__dataclass_fields__"):
        return sum(_nbytes(getattr(obj, f)) for f in obj.__dataclass_fields__)
    return 0


def tiled_amc(src_amc: Path, n_frames: int, out: Path) -> None:
    """Write an AMC file of ``n_frames`` frames: the frames of ``src_amc`` repeated, renumbered."""
    lines = src_amc.read_text().splitlines()
    head, frames, cur = [], [], None
    for ln in lines:
        s = ln.strip()
        if s.isdigit():
            cur = []
            frames.append(cur)
        elif cur is None:
            head.append(ln)
        else:
            cur.append(ln)
    bodies = ["\n".join(f) for f in frames]
    with open(out, "w") as f:
        f.write("\n".join(head) + "\n")
        for i in range(n_frames):
            f.write(f"{i + 1}\n{bodies[i % len(bodies)]}\n")


def build(step: str, frames: int, data: Path, prior_path: str | None):
    """Inputs of ``step`` with ``frames`` frames; returns ``(fn, inputs_bytes, units, cleanup)``."""
    from ..io.calibration import read_h36m_json
    from ..io.mocap import import_mocap
    from ..priors.bundle import load_prior
    from ..simulate import simulate_predictions
    from .common import H36M_JSON, tile_frames

    cleanup = []
    if step == "import-mocap":
        tmp = Path(tempfile.mkdtemp(prefix="ppp_bench_import_"))
        src = data / "cmu-asfamc" / "03"
        (tmp / "03.asf").write_text((src / "03.asf").read_text())
        tiled_amc(src / "03_01.amc", frames, tmp / "03_01.amc")

        def rm():
            for p in tmp.iterdir():
                p.unlink()
            tmp.rmdir()

        cleanup.append(rm)
        return (
            (lambda: import_mocap([tmp])),
            (tmp / "03_01.amc").stat().st_size,
            "source frames (120 fps AMC, output at 30 fps)",
            cleanup,
        )
    if step == "fit-prior":
        from ..priors.fit import fit_prior

        tr = import_mocap([data / "cmu-asfamc" / s for s in ("01", "35", "49")])
        X = tile_frames(tr.joints3d, frames)
        pr = load_prior(prior_path)
        return (
            (lambda: fit_prior([X], dims=[pr.dims[h] for h in pr.hops], hops=pr.hops)),
            X.nbytes,
            "training frames",
            cleanup,
        )
    p03 = import_mocap([data / "cmu-asfamc" / "03"])
    rig = read_h36m_json(data / H36M_JSON, "S9")
    if step == "simulate":
        big = p03.select(np.arange(frames) % p03.n_frames)
        return (lambda: simulate_predictions(big, rig, "typical", seed=0)), big.joints3d.nbytes, "frames", cleanup
    pred = simulate_predictions(p03, rig, "typical", seed=0)
    prior = load_prior(prior_path)
    if step == "score":
        from ..metrics.report import Params, evaluate, summarize
        from ..priors.plausibility import PlausibilityPrior
        from ..triangulation import triangulate

        X = tile_frames(triangulate(pred, method="ht", prior=prior).poses, frames)
        G = tile_frames(pred.joints3d_gt, frames)
        subj = tile_frames(np.asarray(pred.subject), frames)
        act = tile_frames(np.asarray(pred.action), frames)
        pl = PlausibilityPrior.from_bundle(prior)

        def fn():
            fm = evaluate(X, pred.skeleton, gt=G, prior=pl, params=Params(R=(0.2,)), subject=subj, action=act)
            return summarize(fm)

        return fn, X.nbytes + G.nbytes, "frames (MPJPE family + PPP@0.2 + PCP, per action)", cleanup
    big = replace(
        pred,
        keypoints2d=tile_frames(pred.keypoints2d, frames),
        confidence=tile_frames(pred.confidence, frames),
        joints3d_gt=None,
        keypoints2d_gt=None,
        subject=None,
        action=None,
        frame_index=None,
        extra={},
    )
    nb = big.keypoints2d.nbytes + big.confidence.nbytes
    if step == "aniposelib-triangulate":
        from .peers import anipose_triangulate

        cache: dict = {}
        return (
            (lambda: anipose_triangulate(big, cache=cache, warm=True)),
            nb,
            "frames (JAX compilation excluded)",
            cleanup,
        )
    from ..triangulation import triangulate
    from ..triangulation.kernels import warm_up

    warm_up()  # load the compiled kernels before the timed runs (a fresh process would time it in run 1)
    kw = {
        "triangulate-lt": dict(method="lt"),
        "triangulate-at": dict(method="at"),
        "triangulate-ht-plain": dict(method="ht", robust=False),
        "triangulate-ht": dict(method="ht"),
    }[step]
    return (lambda: triangulate(big, prior=prior, **kw)), nb, "frames", cleanup


def measure(step: str, frames: int, repeats: int, data: Path, prior_path: str | None) -> dict:
    import warnings

    warnings.simplefilter("ignore")
    fn, in_bytes, units, cleanup = build(step, frames, data, prior_path)
    try:
        gc.collect()
        before = _status().get("VmRSS")
        can_reset = _reset_peak()
        out = {
            "step": step,
            "frames": frames,
            "units": units,
            "input_mib": in_bytes / 2**20,
            "rss_before_mib": before,
            "memory_method": "peak RSS (VmHWM reset)" if can_reset else "tracemalloc",
        }
        secs = []
        out_b = None
        for i in range(repeats):
            if i == 0 and not can_reset:
                import tracemalloc

                tracemalloc.start()
                t = time.perf_counter()
                res = fn()
                secs.append(time.perf_counter() - t)
                _, peak = tracemalloc.get_traced_memory()
                tracemalloc.stop()
                out["peak_extra_mib"] = peak / 2**20
            else:
                t = time.perf_counter()
                res = fn()
                secs.append(time.perf_counter() - t)
            if out_b is None:
                out_b = _nbytes(res)
            if i == 0 and can_reset:
                st = _status()
                out["peak_rss_mib"] = st.get("VmHWM")
                out["peak_extra_mib"] = (st.get("VmHWM") or 0) - (before or 0)
            del res
            gc.collect()
        out["seconds"] = secs
        out["output_mib"] = (out_b or 0) / 2**20
        out["maxrss_mib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        return out
    finally:
        for c in cleanup:
            c()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--step", required=True, choices=STEPS)
    ap.add_argument("--frames", type=int, required=True)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--data", required=True)
    ap.add_argument("--prior", default=None)
    a = ap.parse_args(argv)
    res = measure(a.step, a.frames, a.repeats, Path(a.data), a.prior)
    sys.stdout.write(json.dumps(res) + "\n")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
