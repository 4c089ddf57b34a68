"""``ppp fit-prior`` over poses files, chunk by chunk, on an engine (file in -> bundle out).

The fit itself is :mod:`ppp_toolkit.priors.fit` (pure math); this module is its workflow
over files: the *tasks* are frame ranges of the inputs (``chunk_size`` frames, ranges
restarting at each file, as the in-memory fit chunks them), each run by
:func:`prior_chunk_task` where the file is (a worker of a Dask cluster opens the file
itself: shared file system) and returning only the chunk's moment sums and the prepared
values of the plausibility accumulator (angles, bone lengths: a few MB per chunk); the client
adds them **in task order**.  The sums of every chunk are taken about the same shift (that
of the first chunk with a valid frame, run first), so the bundle is bit for bit the one
:func:`~ppp_toolkit.priors.fit.fit_prior` gives on the same poses in memory, whatever the
engine and the number of workers.

An ``.h5`` poses file is read a frame range at a time (:class:`ppp_toolkit.stream.FrameSource`:
working memory ~ the chunk size); an ``.npz`` file can only be read whole, so it is one task.
A range that cannot be read (a corrupt h5 chunk) raises :class:`~ppp_toolkit.errors.InputError`
naming the file and the frame range; nothing is written.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Callable

from .errors import InputError
from .priors.bundle import PriorBundle
from .priors.fit import (
    DEFAULT_CHUNK,
    DEFAULT_HOPS,
    ChunkPlan,
    _Fit,
    chunk_part,
    default_accumulators,
    fit_params,
    iter_chunks,
)
from .skeleton import Skeleton, load_skeleton


def prior_tasks(paths, chunk_size: int) -> list[tuple[str, int | None, int | None]]:
    """``[(path, start, stop), ...]``: the frame ranges of each ``.h5`` input, one
    ``(path, None, None)`` per ``.npz`` input (read whole)."""
    from .stream import frame_count, frame_ranges, is_h5

    out: list[tuple[str, int | None, int | None]] = []
    for p in paths:
        if is_h5(p):
            out += [(str(p), a, b) for a, b in frame_ranges(frame_count(p, "joints3d"), chunk_size)]
        else:
            out.append((str(p), None, None))
    return out


def prior_chunk_task(task: tuple) -> list[dict]:
    """One task: ``(path, start, stop, plan, chunk_size)`` -> the chunk parts
    (:func:`~ppp_toolkit.priors.fit.chunk_part`) of frames ``[start, stop)`` of an h5 poses
    file, or of every chunk of a whole npz file (``start`` None).  Top level: picklable."""
    path, start, stop, plan, chunk_size = task
    sk = plan.skeleton
    if start is None:
        from .io.formats import read_poses

        chunks = iter_chunks([read_poses(path, skeleton=sk)], sk, chunk_size)
    else:
        from .stream import FrameSource, read_poses_frames

        src = FrameSource(path, "poses")
        poses = read_poses_frames(src, slice(start, stop), skeleton=sk)
        chunks = iter_chunks([poses.joints3d], sk, chunk_size)
    parts = []
    for X in chunks:
        part = chunk_part(X, plan)
        if plan.shifts is None and part["n_valid"]:
            plan = replace(plan, shifts=part["shifts"])
        parts.append(part)
    return parts


def fit_prior_files(
    paths,
    skeleton: Skeleton | str = "h36m17",
    hops=DEFAULT_HOPS,
    dims=None,
    lambdas=None,
    mirror: bool = True,
    up="z",
    chunk_size: int = DEFAULT_CHUNK,
    engine=None,
    progress: Callable[[int, int], None] | None = None,
    provenance: dict | None = None,
    accumulator_params: dict | None = None,
) -> PriorBundle:
    """:func:`~ppp_toolkit.priors.fit.fit_prior` on poses files, with the default extra
    accumulators, the chunks run by ``engine`` (an :class:`ppp_toolkit.engine.Engine`; None =
    local).  ``progress(frames_done, frames_total)`` after each task (npz files count when
    done).  ``accumulator_params``: the params given to
    :func:`~ppp_toolkit.priors.fit.default_accumulators` (default: the fit's own).  The
    engine's :meth:`~ppp_toolkit.engine.Engine.describe` is added to ``provenance['engine']``."""
    from .engine import Engine, get_engine

    sk = load_skeleton(skeleton) if isinstance(skeleton, str) else skeleton
    params, hops, dims, lams, sizes, up_v = fit_params(sk, hops, dims, lambdas, mirror, up, chunk_size)
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("poses: give at least one poses file")
    acc_params = params if accumulator_params is None else accumulator_params
    fit = _Fit(sk, up_v, hops, sizes, bool(mirror), default_accumulators(sk, acc_params))
    tasks = prior_tasks(paths, chunk_size)
    total = sum(b - a for _, a, b in tasks if a is not None and b is not None)
    own = engine is None
    eng: Engine = get_engine("local") if own else engine
    try:
        done = 0

        def absorb(parts, t) -> None:
            nonlocal done
            for part in parts:
                fit.absorb(part)
            done += sum(p["n_in"] for p in parts)
            if progress is not None:
                progress(done, max(total, done))

        # the first tasks, one at a time, until a chunk with a valid frame fixed the shifts
        i = 0
        while i < len(tasks) and fit.shifts is None:
            plan = fit.plan(acc_params)
            for parts in eng.map(prior_chunk_task, [(*tasks[i], plan, chunk_size)]):
                absorb(parts, tasks[i])
            i += 1
        plan = fit.plan(acc_params)
        rest = tasks[i:]
        for t, parts in zip(rest, eng.map(prior_chunk_task, ((*t, plan, chunk_size) for t in rest))):
            absorb(parts, t)
        prov = dict(provenance or {})
        prov["engine"] = eng.describe()
    finally:
        if own:
            eng.close()
    return fit.finish(params, dims, lams, prov)


__all__ = ["ChunkPlan", "fit_prior_files", "prior_chunk_task", "prior_tasks"]
