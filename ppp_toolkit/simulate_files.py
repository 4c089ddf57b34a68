"""``ppp simulate`` of an ``.h5`` poses file, streamed, its chunks run on an engine (file in -> file out).

:func:`simulate_file` writes the same predictions file as
:func:`~ppp_toolkit.simulate.simulate_predictions` + :func:`~ppp_toolkit.io.formats.write_predictions`,
bit for bit, in memory independent of the number of frames, atomically (a temporary h5 renamed
at the end: nothing is left on an error or Ctrl-C), whichever engine runs the chunks
(:mod:`ppp_toolkit.engine`: ``local``, or ``dask`` on a cluster).  Two passes of tasks, one
task per range of frames (``chunk_frames``, a multiple of :data:`~ppp_toolkit.simulate.SIM_CHUNK`):

1. :func:`simulate_placement_task`: a worker reads its range of poses and returns the checks'
   outcome and each sequence's rotated pelvis rows; the client adds them in frame order into
   the per-sequence means of the placement (:class:`~ppp_toolkit.simulate.StreamedSimulation`).
2. :func:`simulate_chunk_task`: a worker reads its range again, simulates it from the range's
   generator state and returns the output rows and the range's counts; the client writes the
   rows into the output in frame order.

The random stream is the in-memory path's one generator: on the ``local`` engine the ranges
run in order in this process and the generator carries on; on any other engine the client finds
each range's starting state by replaying the draws of the ranges before it
(:meth:`~ppp_toolkit.simulate.StreamedSimulation.skip`, about a tenth of a range's work, no
poses needed).  Workers open the poses file themselves (a shared file system); the client reads
its first frame (skeleton, frame rate) and never the poses.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["simulate_stream_eligible", "simulate_file", "simulate_placement_task", "simulate_chunk_task"]


def simulate_stream_eligible(poses, out, chunk_frames) -> bool:
    """Whether ``ppp simulate`` streams: an ``.h5`` poses file (one person) to an ``.h5`` output
    and ``chunk_frames != 0``."""
    from .io.store import array_names
    from .stream import is_h5

    if chunk_frames == 0 or Path(out).suffix.lower() not in (".h5", ".hdf5") or not is_h5(poses):
        return False
    names = array_names(poses)
    return "joints3d" in names and "person" not in names


def _frames(task: dict):
    from .stream import read_poses_frames, task_source

    src = task_source(task["path"], "poses")
    return read_poses_frames(src, task["sel"], task["sim"].sk)


def simulate_placement_task(task: dict) -> dict:
    """Pass 1, one range (a top-level, picklable function for :meth:`~ppp_toolkit.engine.Engine.map`):
    reads frames ``task["sel"]`` of ``task["path"]`` and returns
    :meth:`~ppp_toolkit.simulate.StreamedSimulation.placement_part` of them."""
    p = _frames(task)
    return task["sim"].placement_part(p.joints3d, p.subject, p.action)


def simulate_chunk_task(task: dict) -> dict:
    """Pass 2, one range (top-level, picklable): frames ``task["sel"]`` of ``task["path"]``
    simulated from the generator state ``task["rng"]`` (None: the run's generator carries on,
    the local engine), checked as the in-memory writer checks them.  Returns the output rows
    (``keypoints2d``, ``confidence``, ``joints3d_gt`` in the rig's units, ``keypoints2d_gt``,
    ``sim_errors``, the labels) and the range's counts for the summary."""
    from .simulate import ERR_MISSED, ERR_OUTLIER, ERR_OUTSIDE, ERR_SWAP_BODY, ERR_SWAP_LIMB
    from .types import check_array, check_confidence

    sim = task["sim"]
    a, b = int(task["a"]), int(task["b"])
    p = _frames(task)
    X, uv_gt, uv, conf, flags = sim.frames(p.joints3d, task["placement"], p.subject, p.action, rng_state=task["rng"])
    where = task["out"]
    V, J = len(sim.sel), sim.sk.n_joints
    kp = check_array(where, "keypoints2d", uv, (None, V, J, 2))
    conf = check_confidence(where, check_array(where, "confidence", conf, (b - a, V, J)), kp)
    check_array(where, "joints3d_gt", X, (b - a, J, 3))
    check_array(where, "keypoints2d_gt", uv_gt, (b - a, V, J, 2))
    err = np.linalg.norm(kp - uv_gt, axis=-1)
    vis = np.isfinite(err)
    g = np.arange(a, b)
    e = err[g % int(task["step"]) == 0]
    counts = {
        "points": flags.size,
        "missing": int(np.isnan(kp).any(-1).sum()),
        "outlier": int(((flags & ERR_OUTLIER) != 0).sum()),
        "missed": int(((flags & ERR_MISSED) != 0).sum()),
        "outside": int(((flags & ERR_OUTSIDE) != 0).sum()),
        "swap_limb": int(((flags & ERR_SWAP_LIMB) != 0).any(-1).sum()),
        "swap_body": int(((flags & ERR_SWAP_BODY) != 0).any(-1).sum()),
    }
    return {
        "a": a,
        "keypoints2d": kp,
        "confidence": conf,
        "joints3d_gt": np.asarray(X, dtype=np.float64) * task["units_scale"],
        "keypoints2d_gt": uv_gt,
        "sim_errors": flags,
        "labels": {"subject": p.subject, "action": p.action, "frame_index": p.frame_index},
        "counts": counts,
        "vis_n": int(vis.sum()),
        "conf_sum": float(conf[vis].sum()),
        "sample": e[np.isfinite(e)],
    }


def simulate_file(poses, rig, out, noise="typical", *, seed: int = 0, views=None, center: bool = True, up=None,
                  convention="mocap", stride: int = 1, chunk_frames=None, prov_params=None, inputs=None,
                  progress=None, engine=None) -> dict:  # fmt: skip
    """``ppp simulate`` of an ``.h5`` poses file, streamed (see the module doc): the same
    predictions file as the in-memory path, bit for bit, whatever ``chunk_frames`` and ``engine``.

    Args:
        poses: the ``.h5`` poses file (``joints3d (F, J, 3)`` mm, z-up).
        rig: a :class:`~ppp_toolkit.cameras.Rig`.
        out: the ``.h5`` predictions file (written atomically).
        noise, seed, views, center, up, convention: as :func:`~ppp_toolkit.simulate.simulate_predictions`.
        stride: every ``stride``-th frame.
        chunk_frames: frames per task (None = :func:`ppp_toolkit.stream.default_chunk` of the
            frames' views x joints, split between the ranges the local engine runs at once on threads:
            :func:`~ppp_toolkit.stream.local_at_once`, in ranges that end together:
            :func:`~ppp_toolkit.stream.balanced_ranges`), rounded up to a multiple of
            :data:`~ppp_toolkit.simulate.SIM_CHUNK`.
        prov_params, inputs: the provenance's parameters and input files (default: ``poses``).
        progress: ``progress(frames_done, frames_total)`` after each range.
        engine: where the tasks run: an :class:`~ppp_toolkit.engine.Engine` (the caller closes
            it), an engine name, or None (``local``).

    Returns:
        The summary figures: counts and rates, the pixel-error quantiles over an evenly spaced
        sample of at most ~1M points, ``seconds``, ``chunk_frames``, ``tasks`` and ``engine``
        (:meth:`~ppp_toolkit.engine.Engine.describe`, also in the file's provenance with the
        chunk size and the number of tasks, under ``params.stream``).
    """
    from .cameras import unit_scale
    from .engine import Engine, is_local
    from .io.formats import skeleton_entry
    from .io.store import _hash_in_background, provenance
    from .simulate import SIM_CHUNK, StreamedSimulation
    from .stream import (
        ChunkedH5Writer,
        FrameSource,
        balanced_ranges,
        check_chunk_frames,
        default_chunk,
        engine_for,
        frame_ranges,
        local_at_once,
        read_poses_frames,
        release_freed_memory,
        run_ahead,
    )

    t0 = time.perf_counter()
    if chunk_frames is not None:
        check_chunk_frames(chunk_frames)
    stride = int(stride)
    if stride < 1:
        raise InputError(f"stride: expected an integer >= 1, got {stride}")
    poses = Path(poses)
    src = FrameSource(poses, "poses")
    _hash_in_background(poses, poses.stat())
    F_in = src.n_frames
    F = len(range(0, F_in, stride))

    def sel(a, b):
        return slice(a * stride, min(F_in, (b - 1) * stride + 1), stride)

    head = read_poses_frames(src, slice(0, min(F_in, 1)))
    sk = head.skeleton
    sim = StreamedSimulation(sk, rig, noise, seed, views, center, up, convention)
    own = not isinstance(engine, Engine)
    eng = engine_for(engine)
    # the local engine runs several ranges at once on threads, each from its generator state as a
    # worker would (the client skips the draws before it); the default chunk is split between them
    local = is_local(eng)
    at_once = local_at_once() if local else 1
    # the default: fewer frames a chunk for many views, split between the ranges at once
    if chunk_frames is None:  # in ranges that end together on the threads
        chunk = max(SIM_CHUNK, default_chunk(len(sim.sel) * sk.n_joints) // at_once)
        ranges = balanced_ranges(F, chunk, SIM_CHUNK, at_once)
    else:
        ranges = frame_ranges(F, int(chunk_frames), SIM_CHUNK)

    def run(fn, ts):
        return run_ahead(fn, ts, at_once) if at_once > 1 else eng.map(fn, ts)

    try:
        import copy

        light = copy.copy(sim)  # pass 1's tasks carry the simulation without the sums being added up
        light._sums = {}
        tasks1 = [{"sim": light, "path": str(poses), "sel": sel(a, b)} for a, b in ranges]
        for part in run(simulate_placement_task, tasks1):
            sim.add_placement_part(part)  # in frame order: the in-memory sums
        if F == 0:
            raise InputError(f"{poses}: no frames")
        placement = sim.placement()
        meta = sim.meta(placement)
        V, J = len(sim.sel), sk.n_joints
        step = max(1, -(-F * V * J // 1_000_000))
        s_units = unit_scale("mm", sim.sel.units)
        carry = local and at_once == 1  # one range at a time, here: the generator carries on
        slim = {"center": placement["center"], "up": placement.get("up")}  # what frames() reads of it

        base = {"sim": sim, "path": str(poses)}

        def tasks():
            for a, b in ranges:
                state = None
                if not carry:
                    state = sim.rng_state()
                    sim.skip(b - a)
                yield {**base, "sel": sel(a, b), "a": a, "b": b, "rng": state, "placement": slim, "step": step,
                       "units_scale": s_units, "out": str(out)}  # fmt: skip

        counts = {"points": 0, "missing": 0, "outlier": 0, "missed": 0, "outside": 0, "swap_limb": 0, "swap_body": 0}
        vis_n, conf_sum, sample = 0, 0.0, []
        with ChunkedH5Writer(out) as w:
            w.create("keypoints2d", (F, V, J, 2), np.float64)
            w.create("confidence", (F, V, J), np.float64)
            w.create("joints3d_gt", (F, J, 3), np.float64)
            w.create("keypoints2d_gt", (F, V, J, 2), np.float64)
            w.create("sim_errors", (F, V, J), np.uint8)
            for r in run(simulate_chunk_task, tasks()):
                a = r["a"]
                for k in ("keypoints2d", "confidence", "joints3d_gt", "keypoints2d_gt", "sim_errors"):
                    w.write(k, a, r[k])
                for k, v in r["labels"].items():
                    if v is not None:
                        if k not in w.f:
                            w.create(k, (F,), np.asarray(v).dtype)
                        w.write(k, a, v)
                for k, v in r["counts"].items():
                    counts[k] += v
                vis_n += r["vis_n"]
                conf_sum += r["conf_sum"]
                sample.append(r["sample"])
                if progress is not None:
                    progress(a + len(r["sim_errors"]), F)
                if not local:  # the rows a worker sent (run_ahead hands the local ones back itself)
                    release_freed_memory()
            for k, v in sim.sel.to_arrays().items():
                w.put(k, v)
            w.put("skeleton", skeleton_entry(sk))
            w.put("joint_names", np.array(sk.joint_names))
            w.put("fps", np.float64(head.fps / stride))
            w.put("meta", meta)
            stream_info = {
                "engine": eng.describe(),
                "chunk_frames": ranges[0][1] - ranges[0][0] if ranges else 0,
                "tasks": len(ranges),
            }
            prov = provenance(
                inputs=inputs or [poses], params={**(prov_params or {}), "stream": stream_info}, seed=seed
            )
            w.put("provenance", prov)
    finally:
        if own:
            eng.close()
    e = np.concatenate(sample) if sample else np.zeros(0)
    n = max(counts["points"], 1)
    return {
        "frames": F,
        "views": V,
        "joints": J,
        "camera_names": sim.sel.names,
        "meta": meta,
        "rates": {
            "missing": counts["missing"] / n,
            "outlier": counts["outlier"] / n,
            "missed": counts["missed"] / n,
            "outside": counts["outside"] / n,
            "swap_limb_views": counts["swap_limb"] / max(F * V, 1),
            "swap_body_views": counts["swap_body"] / max(F * V, 1),
        },
        "pixel_error_median": float(np.median(e)) if e.size else None,
        "pixel_error_p95": float(np.percentile(e, 95)) if e.size else None,
        "mean_confidence_visible": conf_sum / vis_n if vis_n else None,
        "seconds": time.perf_counter() - t0,
        "chunk_frames": stream_info["chunk_frames"],
        "tasks": stream_info["tasks"],
        "engine": stream_info["engine"],
    }
