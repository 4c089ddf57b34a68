"""``ppp simulate --engine dask`` (issue 16 item 3): the chunks of a streamed simulation run as
tasks on a Dask cluster (``distributed.utils_test.cluster``: a scheduler and 2 worker
processes, reached as ``--scheduler`` reaches one), and the predictions file is the local
engine's and the in-memory path's, bit for bit; the workers read the poses, the client reads
one frame; the engine, its workers, the chunk size and the number of tasks are in the
provenance."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.demo import ring_rig
from ppp_toolkit.io.formats import write_poses, write_predictions
from ppp_toolkit.io.store import provenance, read_arrays
from ppp_toolkit.simulate import SIM_CHUNK, StreamedSimulation, simulate_predictions, synthetic_walk
from ppp_toolkit.simulate_files import simulate_file
from ppp_toolkit.types import Poses

run = lambda *args: CliRunner().invoke(app, [str(a) for a in args])

#: 3 sequences of 3,500 frames: 10,500 frames, 3 tasks of 4,096 frames, sequences across task boundaries
SEQ_FRAMES = 3500


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("dask_sim")
    walks = [synthetic_walk(SEQ_FRAMES, seed=s, subject=f"S{s}") for s in range(3)]
    p = Poses(
        np.concatenate([w.joints3d for w in walks]),
        walks[0].skeleton,
        walks[0].fps,
        np.concatenate([w.subject for w in walks]),
        np.concatenate([w.action for w in walks]),
        np.concatenate([w.frame_index for w in walks]),
    )
    write_poses(d / "walk.h5", p)
    rig = ring_rig(4)
    rig_file = d / "rig.toml"
    from ppp_toolkit.io.calibration import write_toml

    write_toml(rig, rig_file, units="mm")
    return d, p, rig, rig_file


def _same_file(a, b):
    A, B = read_arrays(a), read_arrays(b)
    assert set(A) == set(B)
    for k in A:
        if k != "provenance":
            assert A[k].dtype == B[k].dtype, k
            assert np.array_equal(A[k], B[k], equal_nan=A[k].dtype.kind == "f"), k
    return A, B


def _stream(path):
    return json.loads(str(read_arrays(path, keys=["provenance"])["provenance"]))["params"]["stream"]


def test_skip_moves_the_generator_as_the_simulation_does(files):
    """The replay that gives each task its generator state: ``skip(n)`` == simulating ``n`` frames."""
    _, p, rig, _ = files
    a = StreamedSimulation(p.skeleton, rig, "hard", seed=5)
    b = StreamedSimulation(p.skeleton, rig, "hard", seed=5)
    for s in (a, b):
        s.add_placement(p.joints3d, p.subject, p.action)
    pl = a.placement()
    b.placement()
    n = SIM_CHUNK + 123  # a full block and a short one
    a.frames(p.joints3d[:n], pl, p.subject[:n], p.action[:n])
    b.skip(n)
    assert a.rng_state() == b.rng_state()
    # a range simulated alone from its state == the same range in the carried stream
    state = a.rng_state()
    r_carried = a.frames(p.joints3d[n : n + 500], pl, p.subject[n : n + 500], p.action[n : n + 500])
    r_alone = b.frames(p.joints3d[n : n + 500], pl, p.subject[n : n + 500], p.action[n : n + 500], rng_state=state)
    for x, y in zip(r_carried, r_alone):
        assert np.array_equal(x, y, equal_nan=True)
    assert b.rng_state() == state  # frames(rng_state=...) leaves the run's generator alone


@pytest.mark.parametrize("V, n_limbs", [(4, 2), (3, 2), (5, 1), (2, 0)])
@pytest.mark.parametrize("n", [1, 123, SIM_CHUNK + 7])
def test_skip_draws_moves_pcg64_as_the_draws(V, n_limbs, n):
    """The cheap replay (uniform doubles skipped with advance) == the draws themselves, also with
    a 32-bit half buffered from the bounded integers (odd counts) and across several blocks."""
    from ppp_toolkit.simulate import _draws, _skip_draws

    J = 17
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    bufs: dict = {}
    for f in (n, 5, n):  # blocks of different sizes one after the other
        _draws(a, f, V, J, n_limbs)
        _skip_draws(b, f, V, J, n_limbs, bufs)
        assert a.bit_generator.state == b.bit_generator.state
    assert np.array_equal(a.random(9), b.random(9)) and np.array_equal(a.integers(0, 3, 9), b.integers(0, 3, 9))


def test_local_engine_same_as_in_memory(files, tmp_path):
    d, p, rig, _ = files
    pred = simulate_predictions(p, rig, "typical", seed=2)
    write_predictions(tmp_path / "mem.h5", pred, prov=provenance(inputs=[d / "walk.h5"], params={}, seed=2))
    s = simulate_file(d / "walk.h5", rig, tmp_path / "loc.h5", "typical", seed=2, chunk_frames=SIM_CHUNK)
    _same_file(tmp_path / "mem.h5", tmp_path / "loc.h5")
    assert s["tasks"] == 3 and s["engine"]["engine"] == "local"
    st = _stream(tmp_path / "loc.h5")
    assert st["chunk_frames"] == SIM_CHUNK and st["tasks"] == 3
    assert st["engine"] == {"engine": "local", "workers": 1, "threads": 1, "scheduler": None}


distributed = pytest.importorskip("distributed", reason="the [dask] extra is not installed")
from distributed.utils_test import cluster  # noqa: E402

from ppp_toolkit.engine import get_engine  # noqa: E402


@pytest.fixture(scope="module")
def scheduler():
    with cluster(nworkers=2) as (s, _):
        yield s["address"]


@pytest.mark.parametrize(
    "kw",
    [
        dict(noise="typical", seed=2),
        dict(noise="hard", seed=9, stride=2, convention="openpose", chunk_frames=1),  # 1 -> one block a task
    ],
)
def test_dask_same_file_as_local_and_in_memory(files, scheduler, tmp_path, kw):
    d, p, rig, _ = files
    kw = dict(kw)
    chunk = kw.pop("chunk_frames", SIM_CHUNK)
    stride = kw.get("stride", 1)
    q = p.select(slice(None, None, stride))
    q.fps = p.fps / stride
    mem_kw = {k: v for k, v in kw.items() if k != "stride"}
    pred = simulate_predictions(q, rig, **mem_kw)
    write_predictions(tmp_path / "mem.h5", pred, prov=provenance(inputs=[d / "walk.h5"], params={}, seed=kw["seed"]))
    simulate_file(d / "walk.h5", rig, tmp_path / "loc.h5", chunk_frames=chunk, **kw)
    with get_engine("dask", scheduler=scheduler, workers=2) as eng:
        s = simulate_file(d / "walk.h5", rig, tmp_path / "dask.h5", chunk_frames=chunk, engine=eng, **kw)
    _same_file(tmp_path / "mem.h5", tmp_path / "dask.h5")
    _same_file(tmp_path / "loc.h5", tmp_path / "dask.h5")
    n_tasks = -(-len(q.joints3d) // SIM_CHUNK)
    assert s["tasks"] == n_tasks > 1
    st = _stream(tmp_path / "dask.h5")
    assert st["engine"]["engine"] == "dask" and st["engine"]["workers"] == 2 and st["engine"]["scheduler"] == scheduler
    assert st["chunk_frames"] == SIM_CHUNK and st["tasks"] == n_tasks
    assert sorted(x.name for x in tmp_path.iterdir()) == ["dask.h5", "loc.h5", "mem.h5"]  # no temporary left


def test_dask_client_reads_one_frame(files, scheduler, tmp_path, monkeypatch):
    """The workers read the poses; the client reads the first frame (skeleton, frame rate) only."""
    import ppp_toolkit.stream as stream

    d, _, rig, _ = files
    reads = []
    real = stream.read_frames

    def spy(path, keys, sel, n_frames):
        out = real(path, keys, sel, n_frames)
        reads.append(max((len(v) for v in out.values()), default=0))
        return out

    monkeypatch.setattr(stream, "read_frames", spy)
    with get_engine("dask", scheduler=scheduler) as eng:
        simulate_file(d / "walk.h5", rig, tmp_path / "o.h5", chunk_frames=SIM_CHUNK, engine=eng)
    assert reads and max(reads) <= 1, reads
    reads.clear()
    simulate_file(d / "walk.h5", rig, tmp_path / "o2.h5", chunk_frames=SIM_CHUNK)  # the local engine reads here
    assert max(reads) == SIM_CHUNK


def test_cli_dask_same_file_and_provenance(files, scheduler, tmp_path):
    d, _, _, rig_file = files
    common = ("simulate", d / "walk.h5", "--rig", rig_file, "--seed", 4, "--chunk-frames", 4096)
    r = run(*common, "--out", tmp_path / "loc.h5")
    assert r.exit_code == 0, r.output
    r = run(*common, "--out", tmp_path / "dask.h5", "--engine", "dask", "--scheduler", scheduler, "--workers", 2)
    assert r.exit_code == 0, r.output
    assert "engine" in r.output and "2 workers" in r.output
    A, B = _same_file(tmp_path / "loc.h5", tmp_path / "dask.h5")
    pa, pb = (json.loads(str(X["provenance"])) for X in (A, B))
    sa, sb = pa["params"].pop("stream"), pb["params"].pop("stream")
    assert pa["params"] == pb["params"] and pa["seed"] == pb["seed"] == 4
    assert sa["engine"]["engine"] == "local" and sb["engine"]["engine"] == "dask" and sb["engine"]["workers"] == 2
    assert sa["chunk_frames"] == sb["chunk_frames"] == 4096 and sa["tasks"] == sb["tasks"] == 3


def test_cli_dask_error_on_a_worker_is_one_line_nothing_written(files, scheduler, tmp_path):
    """A corrupt chunk of the poses file, read by a worker: one line naming the file and the frame
    range, exit 1, no output."""
    from .test_dask_faults import _corrupt_chunk

    d, _, _, rig_file = files
    bad = tmp_path / "bad.h5"
    _corrupt_chunk(d / "walk.h5", bad, frame=5000)
    r = run("simulate", bad, "--rig", rig_file, "--out", tmp_path / "o.h5", "--chunk-frames", 4096,
            "--engine", "dask", "--scheduler", scheduler)  # fmt: skip
    assert r.exit_code == 1, r.output
    lines = [x for x in r.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    assert f"{bad}: key 'joints3d': cannot read frames 4096-8191" in lines[0], lines[0]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.h5"]


@pytest.mark.parametrize(
    "extra, why",
    [
        (["--chunk-frames", "0"], "in memory (--chunk-frames 0)"),
        (["--people", "2"], "a multi-person scene"),
    ],
)
def test_cli_dask_on_a_run_in_memory_is_a_usage_error(files, tmp_path, extra, why):
    d, _, _, rig_file = files
    r = run("simulate", d / "walk.h5", "--rig", rig_file, "--out", tmp_path / "o.h5", "--engine", "dask", *extra)
    assert r.exit_code == 2, r.output
    assert why in r.output and "--engine dask runs the chunks of a streamed simulation" in r.output
    assert not any(tmp_path.iterdir())


def test_cli_workers_without_dask_is_a_usage_error(files, tmp_path):
    d, _, _, rig_file = files
    r = run("simulate", d / "walk.h5", "--rig", rig_file, "--out", tmp_path / "o.h5", "--workers", 2)
    assert r.exit_code == 2, r.output
    assert "--workers" in r.output and "local engine" in r.output
    assert not any(tmp_path.iterdir())


def test_worker_killed_mid_run_same_file(files, tmp_path):
    """A worker SIGKILLed in the middle of pass 2: the scheduler runs its tasks again on the other
    worker (each task carries its generator state: pure, idempotent) and the file is the same."""
    import os
    import signal

    d, p, rig, _ = files
    big = tmp_path / "big.h5"
    q = Poses(
        np.concatenate([p.joints3d] * 2), p.skeleton, p.fps, np.concatenate([p.subject, np.char.add(p.subject, "b")]),
        np.concatenate([p.action] * 2), np.concatenate([p.frame_index] * 2),
    )  # fmt: skip
    write_poses(big, q)  # 21,000 frames: 6 ranges
    simulate_file(big, rig, tmp_path / "loc.h5", chunk_frames=SIM_CHUNK, seed=3)
    with cluster(nworkers=2) as (sched, workers):
        with get_engine("dask", scheduler=sched["address"], workers=2) as eng:
            pids = eng.client.run(os.getpid)
            victim = workers[1]["address"]
            killed = []

            def progress(done, total):
                if not killed and done >= SIM_CHUNK:  # the first range written: the rest in flight
                    os.kill(pids[victim], signal.SIGKILL)
                    workers[1]["proc"]().join(10)
                    killed.append(done)

            s = simulate_file(big, rig, tmp_path / "dask.h5", chunk_frames=SIM_CHUNK, seed=3, engine=eng,
                              progress=progress)  # fmt: skip
            assert killed and killed[0] < len(q.joints3d)  # in the middle of the run
            assert victim not in eng.client.scheduler_info()["workers"]
            assert s["engine"]["workers"] == 1 and s["tasks"] == 6  # finished on the other worker
    _same_file(tmp_path / "loc.h5", tmp_path / "dask.h5")
