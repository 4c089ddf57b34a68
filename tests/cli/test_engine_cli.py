"""--engine / --scheduler / --workers on the commands (issue 16 item 3): the same outputs, bit for
bit, with the local engine and on a Dask cluster (distributed.utils_test.cluster: a scheduler and
2 worker processes, reached with --scheduler); the usage errors of the options."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.store import read_arrays

distributed = pytest.importorskip("distributed", reason="the [dask] extra is not installed")
from distributed.utils_test import cluster  # noqa: E402

run = lambda *args: CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def files(data, tmp_path_factory):
    d = tmp_path_factory.mktemp("engine_cli")
    src = data / "cmu-asfamc" / "35"
    if not src.is_dir():
        pytest.skip(f"the CMU mocap data is not in {src}")
    assert run("import-mocap", src, "--out", d / "g.h5", "--fps", 120).exit_code == 0
    r = run(
        "simulate", d / "g.h5", "--rig", data / "cameras" / "h36m-camera-parameters.json", "--subject", "S9",
        "--out", d / "s.h5",
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    return d


@pytest.fixture(scope="module")
def scheduler():
    with cluster(nworkers=2) as (s, _):
        yield s["address"]


def _same_arrays(a, b, skip=("provenance", "meta")):
    x, y = read_arrays(a), read_arrays(b)
    assert x.keys() == y.keys()
    for k in x:
        if k not in skip:
            assert np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f"), k


def test_triangulate_same_output_on_dask(files, scheduler):
    d = files
    assert run("triangulate", d / "s.h5", "--out", d / "t_local.h5", "--chunk-frames", 100).exit_code == 0
    r = run(
        "triangulate", d / "s.h5", "--out", d / "t_dask.h5", "--chunk-frames", 100,
        "--engine", "dask", "--scheduler", scheduler,
    )  # fmt: skip
    assert r.exit_code == 0, r.output
    _same_arrays(d / "t_local.h5", d / "t_dask.h5")
    prov = json.loads(str(read_arrays(d / "t_dask.h5", keys=["provenance"])["provenance"]))
    assert prov["params"]["stream"]["engine"]["engine"] == "dask"
    assert prov["params"]["stream"]["engine"]["scheduler"] == scheduler


def test_score_same_report_on_dask(files, scheduler):
    d = files
    if not (d / "t_local.h5").exists():  # run alone
        assert run("triangulate", d / "s.h5", "--out", d / "t_local.h5").exit_code == 0
    assert run("score", d / "t_local.h5", "--gt", d / "s.h5", "--json", d / "a.json").exit_code == 0
    r = run("score", d / "t_local.h5", "--gt", d / "s.h5", "--json", d / "b.json", "--engine", "dask",
            "--scheduler", scheduler)  # fmt: skip
    assert r.exit_code == 0, r.output
    a, b = json.loads((d / "a.json").read_text()), json.loads((d / "b.json").read_text())
    for rep in (a, b):
        rep.get("meta", {}).pop("provenance", None)
        rep.pop("provenance", None)
    drop = lambda rep: {k: v for k, v in rep.items() if k not in ("meta", "time", "command", "stream")}
    assert drop(a) == drop(b)
    assert a["stream"]["engine"]["engine"] == "local" and b["stream"]["engine"]["engine"] == "dask"
    assert b["stream"]["engine"]["scheduler"] == scheduler and b["stream"]["engine"]["workers"] == 2
    assert (
        a["stream"]["chunk_frames"] == b["stream"]["chunk_frames"] > 0 and a["stream"]["tasks"] == b["stream"]["tasks"]
    )


def test_fit_prior_same_bundle_on_dask(files, scheduler):
    d = files
    assert run("fit-prior", d / "g.h5", "--out", d / "p1.h5", "--chunk-size", 100).exit_code == 0
    r = run("fit-prior", d / "g.h5", "--out", d / "p2.h5", "--chunk-size", 100, "--engine", "dask",
            "--scheduler", scheduler, "--workers", 2)  # fmt: skip
    assert r.exit_code == 0, r.output
    import h5py

    def items(p):
        out = {}
        with h5py.File(p) as f:
            f.visititems(lambda n, o: out.__setitem__(n, o[()]) if isinstance(o, h5py.Dataset) else None)
        return {k: v for k, v in out.items() if "provenance" not in k}

    x, y = items(d / "p1.h5"), items(d / "p2.h5")
    assert x.keys() == y.keys() and all(np.array_equal(x[k], y[k]) for k in x)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--workers", "2"], "--workers: the local engine runs in this process on 1 worker, got 2"),
        (["--scheduler", "tcp://127.0.0.1:8786"], "--scheduler: needs engine 'dask'"),
    ],
)
def test_engine_options_usage_errors(files, tmp_path, args, message):
    r = run("fit-prior", files / "g.h5", "--out", tmp_path / "p.h5", *args)
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not (tmp_path / "p.h5").exists()


def test_unknown_engine_is_a_usage_error(files, tmp_path):
    r = run("score", files / "s.h5", "--gt", files / "s.h5", "--engine", "spark")
    text = " ".join(x.strip(" │╭╮╰╯─") for x in r.output.splitlines())  # the box may wrap the line
    assert r.exit_code == 2 and "Invalid value for '--engine'" in text and "'local'," in text and "'dask'" in text


def test_out_dir_batch_same_on_dask(files, scheduler, tmp_path):
    """--out-dir with --engine dask: one task per input (batch.score_task), the same reports."""
    d = files
    if not (d / "t_local.h5").exists():  # run alone
        assert run("triangulate", d / "s.h5", "--out", d / "t_local.h5").exit_code == 0
    (tmp_path / "in").mkdir()
    for name in ("a.h5", "b.h5"):
        (tmp_path / "in" / name).write_bytes((d / "t_local.h5").read_bytes())
    r1 = run("score", tmp_path / "in", "--gt", d / "s.h5", "--out-dir", tmp_path / "local")
    r2 = run("score", tmp_path / "in", "--gt", d / "s.h5", "--out-dir", tmp_path / "dask", "--engine", "dask",
             "--scheduler", scheduler)  # fmt: skip
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.output + r2.output
    names = sorted(p.name for p in (tmp_path / "local").iterdir())
    assert names == sorted(p.name for p in (tmp_path / "dask").iterdir()) and "combined.csv" in names
    a = (tmp_path / "local" / "combined.csv").read_text().replace(str(tmp_path / "local"), "OUT")
    b = (tmp_path / "dask" / "combined.csv").read_text().replace(str(tmp_path / "dask"), "OUT")
    assert a == b  # every number of every input (the report paths aside)


def test_triangulate_people_refuses_a_distributed_engine(files, tmp_path):
    """--people runs in memory in this process: --engine dask is a usage error naming the input,
    raised before any cluster starts, and nothing is written."""
    out = tmp_path / "t.h5"
    r = run("triangulate", files / "s.h5", "--people", "--engine", "dask", "--out", out)
    assert r.exit_code == 2, r.output
    text = " ".join(r.output.split())
    assert "engine:" in text and "s.h5 is triangulated per person (--people) in memory" in text, r.output
    assert "Traceback" not in r.output and not out.exists()
