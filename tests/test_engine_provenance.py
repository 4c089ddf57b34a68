"""Every ``--engine`` command records how it ran (issue 16 item 3: "same outputs and provenance
(engine, workers, chunk size recorded)"): ``ppp simulate``, ``triangulate``, ``score`` (one
report, and the per-input and combined reports of ``--out-dir``) and ``fit-prior``, on the local
engine and on a Dask cluster of 2 worker processes (``distributed.utils_test.cluster``)."""

from __future__ import annotations

import json

import h5py
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.demo import ring_rig
from ppp_toolkit.io.calibration import write_toml
from ppp_toolkit.io.formats import write_poses
from ppp_toolkit.io.store import read_arrays
from ppp_toolkit.simulate import synthetic_walk

distributed = pytest.importorskip("distributed", reason="the [dask] extra is not installed")
from distributed.utils_test import cluster  # noqa: E402

run = lambda *args: CliRunner().invoke(app, [str(a) for a in args])

LOCAL = {"engine": "local", "workers": 1, "threads": 1, "scheduler": None}


@pytest.fixture(scope="module")
def scheduler():
    with cluster(nworkers=2) as (s, _):
        yield s["address"]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("engine_prov")
    write_poses(d / "g.h5", synthetic_walk(1500, seed=4))
    write_toml(ring_rig(4), d / "rig.toml", units="mm")
    r = run("simulate", d / "g.h5", "--rig", d / "rig.toml", "--out", d / "s.h5")
    assert r.exit_code == 0, r.output
    r = run("triangulate", d / "s.h5", "--method", "at", "--out", d / "t.h5")
    assert r.exit_code == 0, r.output
    return d


def _prov(path):
    return json.loads(str(read_arrays(path, keys=["provenance"])["provenance"]))


def _is_dask(e, scheduler):
    assert e["engine"] == "dask" and e["workers"] == 2 and e["threads"] == 2 and e["scheduler"] == scheduler, e
    assert e["cluster"] == "external" and e["distributed"] == distributed.__version__


@pytest.fixture(params=["local", "dask"])
def engine(request, scheduler):
    """(the options, a check of the recorded engine)"""
    if request.param == "local":
        return [], lambda e: e == LOCAL or pytest.fail(f"{e}")
    return ["--engine", "dask", "--scheduler", scheduler], lambda e: _is_dask(e, scheduler)


def test_simulate_records_engine_chunk_tasks(files, tmp_path, engine):
    opts, check = engine
    r = run("simulate", files / "g.h5", "--rig", files / "rig.toml", "--out", tmp_path / "s.h5",
            "--chunk-frames", 512, *opts)  # fmt: skip
    assert r.exit_code == 0, r.output
    st = _prov(tmp_path / "s.h5")["params"]["stream"]
    check(st["engine"])
    assert st["chunk_frames"] == 1500 and st["tasks"] == 1  # 512 rounds up to a 4096-frame block: all 1,500 frames


def test_triangulate_records_engine_chunk_tasks(files, tmp_path, engine):
    opts, check = engine
    r = run("triangulate", files / "s.h5", "--method", "at", "--out", tmp_path / "t.h5", "--chunk-frames", 512, *opts)
    assert r.exit_code == 0, r.output
    st = _prov(tmp_path / "t.h5")["params"]["stream"]
    check(st["engine"])
    assert 512 <= st["chunk_frames"] <= 1500 and st["tasks"] == -(-1500 // st["chunk_frames"])  # 512 rounded up


def test_score_report_records_engine_chunk_tasks(files, tmp_path, engine):
    opts, check = engine
    r = run("score", files / "t.h5", "--gt", files / "s.h5", "--json", tmp_path / "r.json", "--chunk-frames", 512,
            *opts)  # fmt: skip
    assert r.exit_code == 0, r.output
    st = json.loads((tmp_path / "r.json").read_text())["stream"]
    check(st["engine"])
    assert st["chunk_frames"] == 1500 and st["tasks"] == 1  # one sequence: whole sequences a task
    assert "batch" not in st


def test_score_in_memory_report_records_local(files, tmp_path):
    r = run("score", files / "t.h5", "--gt", files / "s.h5", "--json", tmp_path / "r.json", "--chunk-frames", 0)
    assert r.exit_code == 0, r.output
    assert json.loads((tmp_path / "r.json").read_text())["stream"] == {"engine": LOCAL, "chunk_frames": 0, "tasks": 1}


def test_score_in_memory_on_dask_is_a_usage_error(files, tmp_path, scheduler):
    r = run("score", files / "t.h5", "--gt", files / "s.h5", "--json", tmp_path / "r.json", "--chunk-frames", 0,
            "--engine", "dask", "--scheduler", scheduler)  # fmt: skip
    assert r.exit_code == 2, r.output
    text = " ".join(r.output.split())
    assert "--engine: " in text and "is scored (asked to be read whole) in memory in this process" in text
    assert not (tmp_path / "r.json").exists()


@pytest.mark.parametrize("chunk", [[], ["--chunk-frames", "0"]])
def test_triangulate_in_memory_on_dask_is_a_usage_error(files, tmp_path, scheduler, chunk):
    """An npz input (or --chunk-frames 0) is triangulated here: --engine dask would not run it."""
    src = files / "s.h5" if chunk else files / "s.npz"
    if not src.exists():
        _npz(files / "s.h5", src)
    r = run("triangulate", src, "--method", "at", "--out", tmp_path / "t.h5", "--engine", "dask",
            "--scheduler", scheduler, *chunk)  # fmt: skip
    assert r.exit_code == 2, r.output
    text = " ".join(r.output.split())
    assert "--engine: " in text and "is triangulated (not a streamed run) in memory in this process" in text
    assert not (tmp_path / "t.h5").exists()


def _npz(h5, npz) -> None:
    from ppp_toolkit.io.formats import read_predictions, write_predictions

    write_predictions(npz, read_predictions(h5))


def test_score_out_dir_records_the_batch_engine(files, tmp_path, engine):
    opts, check = engine
    (tmp_path / "in").mkdir()
    for n in ("a", "b"):
        (tmp_path / "in" / f"{n}.h5").write_bytes((files / "t.h5").read_bytes())
    r = run("score", tmp_path / "in", "--gt", files / "s.h5", "--out-dir", tmp_path / "o", *opts)
    assert r.exit_code == 0, r.output
    comb = json.loads((tmp_path / "o" / "combined.json").read_text())
    check(comb["stream"]["engine"])
    assert comb["stream"]["tasks"] == 2 and comb["stream"]["chunk_frames"] == [1500, 1500]
    for n in ("a", "b"):
        st = json.loads((tmp_path / "o" / f"{n}.json").read_text())["stream"]
        assert st["engine"] == LOCAL  # the input's own sequences: in the task's process
        check(st["batch"]["engine"])
        assert st["batch"]["inputs"] == 2 and st["chunk_frames"] == 1500 and st["tasks"] == 1


def test_fit_prior_records_engine_and_chunk_size(files, tmp_path, engine):
    opts, check = engine
    r = run("fit-prior", files / "g.h5", "--out", tmp_path / "p.h5", "--chunk-size", 500, *opts)
    assert r.exit_code == 0, r.output
    with h5py.File(tmp_path / "p.h5") as f:
        prov = json.loads(f.attrs["provenance"])
    check(prov["engine"])
    assert prov["params"]["chunk_size"] == 500


def test_triangulate_out_dir_records_the_batch_engine(files, tmp_path, engine):
    """Each output of ``ppp triangulate --out-dir``: the engine that ran the inputs (one task
    each) in ``params.batch``; a streamed input's own chunks in ``params.stream`` (the task's process)."""
    opts, check = engine
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "a.h5").write_bytes((files / "s.h5").read_bytes())
    if not (files / "s.npz").exists():
        _npz(files / "s.h5", files / "s.npz")
    (tmp_path / "in" / "b.npz").write_bytes((files / "s.npz").read_bytes())
    r = run("triangulate", tmp_path / "in", "--method", "at", "--out-dir", tmp_path / "o", "--format", "h5", *opts)
    assert r.exit_code == 0, r.output
    for name, streamed in (("a", True), ("b", False)):
        prov = _prov(tmp_path / "o" / f"{name}.h5")["params"]
        check(prov["batch"]["engine"])
        assert prov["batch"]["inputs"] == 2
        assert ("stream" in prov) == streamed
        if streamed:
            assert prov["stream"]["engine"] == LOCAL
