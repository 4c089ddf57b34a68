"""Engines: where the tasks of a long command run (in this process, or on a Dask cluster).

A command at dataset scale splits its work into small picklable *tasks* (a file path, a frame
range, the parameters) and one top-level function ``fn(task) -> result`` that opens the
files itself, does the work and returns something small (numbers, or the path of a part file
it wrote).  An engine runs ``fn`` over the tasks and yields the results **in task order**::

    with get_engine("dask", scheduler="tcp://host:8786") as engine:
        for part in engine.map(triangulate_chunk, chunks):
            ...  # stream the part into the output
        provenance["engine"] = engine.describe()

- ``local`` (the default): in this process, one task after the other, lazily; no extra
  dependency and no overhead (``map`` is a generator over ``fn(task)``).
- ``dask``: a ``dask.distributed.Client`` on ``scheduler`` when one is given (an existing
  cluster: ``dask scheduler`` + ``dask worker ADDRESS``), else on a ``LocalCluster`` of
  ``workers`` processes (default: the cores of this machine), one thread each.  At most
  ``window`` tasks are in flight at once (a sliding window), so the client never holds more
  than a few results whatever the number of tasks.  A worker lost in the middle of a run is
  Dask's business: the scheduler runs its tasks again elsewhere, which is why tasks must be
  pure and idempotent (write part files under a fresh temporary name, return their paths).
  An error raised by a task (a :class:`~ppp_toolkit.errors.PPPError` naming the file and the
  frame range) is raised again here, and the tasks still in flight are cancelled.

The ``dask`` engine needs the optional ``[dask]`` extra; the core never imports dask.
"""

from __future__ import annotations

import itertools
import os
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from typing import Any

from ppp_toolkit.errors import DataError, InputError, MissingDependencyError

#: the engine names, in the order of the CLI's choices and of the error message
ENGINES = ("local", "dask")

#: how many dask tasks are in flight at once, per worker thread (the window of ``map``)
TASKS_IN_FLIGHT_PER_THREAD = 2

#: variables of dask's ``distributed.nanny.pre-spawn-environ`` that the LocalCluster started here
#: does not set in its workers: ``MALLOC_TRIM_THRESHOLD_=65536`` turns off glibc's adaptive mmap
#: threshold, so every large numpy temporary of a task is a fresh mmap paged in again; one
#: 16,384-frame ``ppp simulate`` task took 2.5 s in such a worker, 1.7 s without it, 1.4 s in the
#: client process (medians of 5, load 7-8, 2 cores; the outputs do not depend on it).  A worker
#: started by ``dask worker`` keeps whatever its environment says.
NO_WORKER_ENV = ("MALLOC_TRIM_THRESHOLD_",)

_DASK_MISSING = "dask is not installed: --engine dask needs the [dask] extra: pip install 'ppp_toolkit[dask]'"


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover (macOS, Windows)
        return os.cpu_count() or 1


class Engine:
    """Runs ``fn`` over tasks; see the module docstring.  Use as a context manager (or call
    :meth:`close`) so that a Dask cluster started for the run is shut down."""

    name = "engine"

    def map(self, fn: Callable[[Any], Any], tasks: Iterable[Any], window: int | None = None) -> Iterator[Any]:
        """``fn(task)`` for each task, yielded in task order.  ``fn`` must be a top-level
        (picklable) function and each task a small picklable value; ``tasks`` may be a
        generator (it is consumed as the window moves).  ``window``: at most this many tasks
        in flight (``dask``; ignored by ``local``, which runs one at a time)."""
        raise NotImplementedError

    def describe(self) -> dict:
        """What ran the tasks, for provenance: ``{"engine", "workers", "threads", "scheduler"}``."""
        raise NotImplementedError

    def close(self) -> None:
        """Release what the engine holds (a Dask client and the cluster it started)."""

    def __enter__(self) -> Engine:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class LocalEngine(Engine):
    """In this process, in order, lazily: ``map`` is ``(fn(t) for t in tasks)``."""

    name = "local"

    def map(self, fn: Callable[[Any], Any], tasks: Iterable[Any], window: int | None = None) -> Iterator[Any]:
        _check_window(window)
        return (fn(t) for t in tasks)

    def describe(self) -> dict:
        return {"engine": "local", "workers": 1, "threads": 1, "scheduler": None}


def _check_window(window: int | None) -> None:
    if window is not None and (isinstance(window, bool) or not isinstance(window, int) or window < 1):
        raise InputError(f"window: expected a whole number >= 1, got {window!r}")


class DaskEngine(Engine):
    """A ``dask.distributed`` client on ``scheduler`` (an address such as
    ``tcp://host:8786``), or on a ``LocalCluster`` of ``workers`` processes started here
    (default: one per core).  With a scheduler, ``workers`` (when given) is the number of
    workers to wait for before the first task (60 s at most)."""

    name = "dask"

    def __init__(self, scheduler: str | None = None, workers: int | None = None, wait_s: float = 60.0):
        try:
            import distributed
        except ImportError:
            raise MissingDependencyError(_DASK_MISSING) from None
        self._cluster = None
        self._client = None
        if scheduler is None:
            import logging

            import dask

            n = workers if workers is not None else _cores()
            with dask.config.set({f"distributed.nanny.pre-spawn-environ.{k}": None for k in NO_WORKER_ENV}):
                self._cluster = distributed.LocalCluster(
                    n_workers=n,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,
                )
            try:
                self._client = distributed.Client(self._cluster)
            except BaseException:
                self._cluster.close()
                raise
        else:
            try:
                self._client = distributed.Client(scheduler, timeout=wait_s)
            except (OSError, ValueError, TypeError) as e:
                text = str(e).strip().splitlines()
                raise InputError(
                    f"scheduler: cannot connect to {scheduler!r}: {text[0] if text else type(e).__name__}"
                ) from None
            if workers is not None:
                try:
                    self._client.wait_for_workers(workers, timeout=wait_s)
                except Exception:  # noqa: BLE001 (distributed raises its own TimeoutError)
                    have = len(self._client.scheduler_info().get("workers", {}))
                    self.close()
                    raise DataError(
                        f"workers: expected {workers} workers on {scheduler}, {have} connected after {wait_s:g} s"
                    ) from None
        self.scheduler = scheduler

    @property
    def client(self):
        """The ``dask.distributed.Client`` (for tests and advanced use)."""
        return self._client

    def _threads(self) -> tuple[int, int]:
        info = self._client.scheduler_info() if self._client is not None else {"workers": {}}
        ws = info.get("workers", {})
        return len(ws), sum(int(w.get("nthreads", 1)) for w in ws.values())

    def map(self, fn: Callable[[Any], Any], tasks: Iterable[Any], window: int | None = None) -> Iterator[Any]:
        _check_window(window)
        if self._client is None:
            raise DataError("engine: the dask engine is closed")
        if window is None:
            window = max(2, TASKS_IN_FLIGHT_PER_THREAD * max(1, self._threads()[1]))
        return self._map(fn, iter(tasks), window)

    def _map(self, fn: Callable[[Any], Any], tasks: Iterator[Any], window: int) -> Iterator[Any]:
        import uuid

        from distributed import KilledWorker

        client = self._client
        assert client is not None
        run = uuid.uuid4().hex[:8]
        name = getattr(fn, "__name__", "task")
        counter = itertools.count()

        def submit(task: Any):
            return client.submit(fn, task, key=f"{name}-{run}-{next(counter)}", pure=False, retries=0)

        pending = deque(submit(t) for t in itertools.islice(tasks, window))
        try:
            while pending:
                fut = pending.popleft()
                try:
                    result = fut.result()
                except KilledWorker as e:
                    raise DataError(
                        f"dask: task {fut.key} was running on every worker that died ({e}); Dask gave up on it "
                        "(distributed.scheduler.allowed-failures): is the workers' memory limit too low?"
                    ) from None
                fut.release()
                for t in itertools.islice(tasks, 1):
                    pending.append(submit(t))
                yield result
        finally:
            if pending:  # an error, or the caller stopped early: nothing keeps running for us
                client.cancel(list(pending))

    def describe(self) -> dict:
        import distributed

        workers, threads = self._threads()
        address = self._client.scheduler.address if self._client is not None else self.scheduler
        return {
            "engine": "dask",
            "workers": workers,
            "threads": threads,
            "scheduler": address,
            "cluster": "local" if self._cluster is not None else "external",
            "distributed": distributed.__version__,
        }

    def close(self) -> None:
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        if client is not None:
            client.close()
        if cluster is not None:
            cluster.close()


def is_local(engine) -> bool:
    """Whether ``engine`` (an :class:`Engine`, a name, a CLI Enum member or None) is the local
    engine: the tasks run in this process."""
    name = getattr(engine, "name", engine)
    return getattr(name, "value", name) in (None, "local")


def refuse_distributed(engine, what: str, runs: str) -> None:
    """For a run done in memory in this process: an ``engine`` (an :class:`Engine`, a name or
    None) other than ``local`` would not run it, so it is an :class:`InputError` naming
    ``engine``, ``what`` is done here and what the engine ``runs`` instead (rather than an
    output that does not say it ignored the engine asked for)."""
    if not is_local(engine):
        name = getattr(engine, "name", engine)
        raise InputError(
            f"engine: {what} in memory in this process; engine '{getattr(name, 'value', name)}' runs {runs}"
        )


def get_engine(name: str = "local", scheduler: str | None = None, workers: int | None = None) -> Engine:
    """The engine ``name`` (one of :data:`ENGINES`).  ``scheduler`` (a Dask scheduler
    address) and ``workers`` (> 1) only go with ``dask``; the local engine is one worker."""
    name = getattr(name, "value", name)  # a CLI Enum member
    if name not in ENGINES:
        raise InputError(f"engine: expected one of {', '.join(ENGINES)}, got {name!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InputError(f"workers: expected a whole number >= 1, got {workers!r}")
    if name == "local":
        if scheduler is not None:
            raise InputError(f"scheduler: needs engine 'dask' (got engine 'local' and scheduler {scheduler!r})")
        if workers is not None and workers != 1:
            raise InputError(
                f"workers: the local engine runs in this process on 1 worker, got {workers}; use engine 'dask'"
            )
        return LocalEngine()
    if scheduler is not None and not str(scheduler).strip():
        raise InputError("scheduler: expected an address such as tcp://host:8786, got ''")
    return DaskEngine(scheduler=scheduler, workers=workers)
