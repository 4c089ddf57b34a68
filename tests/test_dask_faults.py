"""Faults on a Dask cluster (issue 16 item 4), with dask's own test utilities
(``distributed.utils_test.cluster``: a scheduler and 2 worker processes, the way
``dask scheduler`` + ``dask worker ADDRESS`` run them; ``ppp`` connects with ``--scheduler``):

- a worker killed in the middle of a run: the scheduler runs its tasks again on the other
  worker and the run completes with the same result, bit for bit;
- a corrupt chunk in an input file: one line naming the file and the frame range, exit 1,
  nothing written for that file.
"""

from __future__ import annotations

import os
import signal

import h5py
import pytest

distributed = pytest.importorskip("distributed", reason="the [dask] extra is not installed")
from distributed.utils_test import cluster  # noqa: E402

from ppp_toolkit.engine import get_engine  # noqa: E402
from ppp_toolkit.io.formats import write_poses  # noqa: E402
from ppp_toolkit.prior_files import fit_prior_files  # noqa: E402
from ppp_toolkit.simulate import synthetic_walk  # noqa: E402

from .priors.test_fit_files import ACC, assert_same_bundle  # noqa: E402

CHUNK = 64


@pytest.fixture(scope="module")
def poses_file(tmp_path_factory):
    d = tmp_path_factory.mktemp("faults")
    w = synthetic_walk(3000, seed=3)
    write_poses(d / "walk.h5", w)
    return d / "walk.h5"


@pytest.fixture(scope="module")
def reference(poses_file):
    return fit_prior_files([poses_file], "h36m17", chunk_size=CHUNK, accumulator_params=ACC)


def _corrupt_chunk(src, dst, frame: int, rows: int = 100) -> None:
    """``dst``: ``src`` with joints3d stored as gzip chunks of ``rows`` frames, the one holding
    ``frame`` overwritten with garbage (a bad sector, a truncated copy)."""
    import shutil

    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        data = f["joints3d"][()]
        del f["joints3d"]
        f.create_dataset("joints3d", data=data, chunks=(rows,) + data.shape[1:], compression="gzip")
    with h5py.File(dst, "r") as f:
        info = f["joints3d"].id.get_chunk_info_by_coord((frame // rows * rows, 0, 0))
    with open(dst, "r+b") as fh:
        fh.seek(info.byte_offset + 4)
        fh.write(b"\xff" * 16)


def _lost_tasks(dask_scheduler=None):
    """Tasks the scheduler had on the workers it lost (from its event log)."""
    return [
        ev for _, ev in dask_scheduler.get_events("all") if isinstance(ev, dict) and ev.get("action") == "remove-worker"
    ]


def test_worker_killed_mid_run_same_result(poses_file, reference):
    with cluster(nworkers=2) as (scheduler, workers):
        with get_engine("dask", scheduler=scheduler["address"], workers=2) as eng:
            pids = eng.client.run(os.getpid)  # {worker address: pid}
            victim = workers[1]["address"]
            killed = []

            def progress(done, total):
                if not killed and done >= 3 * CHUNK:  # a few chunks in: kill a worker, tasks still in flight
                    os.kill(pids[victim], signal.SIGKILL)
                    workers[1]["proc"]().join(10)  # a weak reference to the process
                    killed.append(done)

            got = fit_prior_files(
                [poses_file], "h36m17", chunk_size=CHUNK, engine=eng, accumulator_params=ACC, progress=progress
            )
            assert killed and killed[0] < 3000  # the kill happened in the middle of the run
            assert victim not in eng.client.scheduler_info()["workers"]  # the worker is gone ...
            assert got.provenance["engine"]["workers"] == 1  # ... and the run finished on the other one
            (lost,) = eng.client.run_on_scheduler(_lost_tasks)  # the scheduler saw the worker die ...
            assert lost["worker"] == victim and lost["expected"] is False
            assert lost["processing-tasks"] | lost["lost-computed-tasks"]  # ... with tasks of ours on it, run again
    assert_same_bundle(reference, got)  # same bundle, bit for bit
    assert got.n_train_frames == 3000


def test_corrupt_chunk_clear_error_nothing_written(poses_file, tmp_path):
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app

    bad = tmp_path / "bad.h5"
    _corrupt_chunk(poses_file, bad, frame=1000)
    out = tmp_path / "prior.h5"
    with cluster(nworkers=2) as (scheduler, _):
        r = CliRunner().invoke(
            app,
            ["fit-prior", str(bad), "--out", str(out), "--chunk-size", str(CHUNK), "--engine", "dask"]
            + ["--scheduler", scheduler["address"]],
        )
    assert r.exit_code == 1, r.output
    lines = [x for x in r.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    # the chunk of frames 1000-1099 is broken: the task of frames 960-1023 fails first
    assert f"{bad}: key 'joints3d': cannot read frames 960-1023" in lines[0].replace("\n", "")
    assert "truncated or corrupt" in lines[0]
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.h5"]


def test_corrupt_chunk_in_predictions_triangulate(data, tmp_path):
    """The same for ppp triangulate's chunk tasks (an .h5 predictions file streamed on the cluster)."""
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app

    src = data / "cmu-asfamc" / "35"
    if not src.is_dir():
        pytest.skip(f"the CMU mocap data is not in {src}")
    run = lambda *a: CliRunner().invoke(app, [str(x) for x in a])
    assert run("import-mocap", src, "--out", tmp_path / "g.h5", "--fps", 120).exit_code == 0
    rig = data / "cameras" / "h36m-camera-parameters.json"
    assert (
        run("simulate", tmp_path / "g.h5", "--rig", rig, "--subject", "S9", "--out", tmp_path / "s.h5").exit_code == 0
    )
    bad = tmp_path / "bad.h5"
    with h5py.File(tmp_path / "s.h5") as f, h5py.File(bad, "w") as g:  # keypoints2d as gzip chunks of 50 frames
        for k, ds in f.items():
            if k == "keypoints2d":
                g.create_dataset(k, data=ds[()], chunks=(50,) + ds.shape[1:], compression="gzip")
            else:
                f.copy(ds, g, name=k)
    with h5py.File(bad, "r") as f:
        info = f["keypoints2d"].id.get_chunk_info_by_coord((200, 0, 0, 0))
    with open(bad, "r+b") as fh:
        fh.seek(info.byte_offset + 4)
        fh.write(b"\xff" * 16)
    out = tmp_path / "t.h5"
    with cluster(nworkers=2) as (scheduler, _):
        r = run("triangulate", bad, "--out", out, "--method", "at", "--chunk-frames", 100, "--engine", "dask",
                "--scheduler", scheduler["address"])  # fmt: skip
    assert r.exit_code == 1, r.output
    lines = [x for x in r.output.strip().splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in r.output, r.output
    import re

    m = re.search(r"key 'keypoints2d': cannot read frames (\d+)-(\d+)", lines[0])
    assert str(bad) in lines[0] and m and int(m.group(1)) <= 200 <= int(m.group(2)), lines[0]  # the broken range
    assert not out.exists()
