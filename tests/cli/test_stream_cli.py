"""`ppp triangulate` / `ppp export` stream an .h5 input (--chunk-frames): the same files as the
in-memory path (--chunk-frames 0), real data (CMU 03 through the H36M S9 rig)."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.store import read_arrays

runner = CliRunner()


@pytest.fixture(scope="module")
def files(data, tmp_path_factory):
    d = tmp_path_factory.mktemp("stream_cli")
    poses = d / "s03.h5"
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "03"), "--out", str(poses)])
    assert r.exit_code == 0, r.output
    preds = d / "p03.h5"
    rig = data / "cameras" / "h36m-camera-parameters.json"
    r = runner.invoke(app, ["simulate", str(poses), "--rig", str(rig), "--seed", "1", "--out", str(preds)])
    assert r.exit_code == 0, r.output
    return d, preds


def _equal(a, b):
    A, B = read_arrays(a), read_arrays(b)
    assert set(A) == set(B)
    for k in A:
        if k not in ("meta", "provenance"):
            assert A[k].dtype == B[k].dtype and np.array_equal(A[k], B[k], equal_nan=A[k].dtype.kind == "f"), k


def test_triangulate_and_export_streamed_equal_in_memory(files, tmp_path):
    d, preds = files
    outs = {}
    for name, chunk in (("mem", "0"), ("str", "1000")):
        (tmp_path / name).mkdir()
        outs[name] = tmp_path / name / "p3.h5"
        r = runner.invoke(app, ["triangulate", str(preds), "--out", str(outs[name]), "--chunk-frames", chunk])
        assert r.exit_code == 0, r.output
        assert "MPJPE vs joints3d_gt (info)" in r.output and "frames x views x joints" in r.output
        assert "2522 x 4 x 17" in r.output
        for suffix in ("trc", "csv", "h5"):
            e = tmp_path / name / f"e.{suffix}"
            r = runner.invoke(app, ["export", str(outs[name]), "--out", str(e), "--chunk-frames", chunk])
            assert r.exit_code == 0, r.output
            assert "2522 x 17" in r.output
    _equal(outs["mem"], outs["str"])
    for suffix in ("trc", "csv"):
        assert (tmp_path / "mem" / f"e.{suffix}").read_bytes() == (tmp_path / "str" / f"e.{suffix}").read_bytes()
    _equal(tmp_path / "mem" / "e.h5", tmp_path / "str" / "e.h5")
    import json

    ma, mb = (json.loads(str(read_arrays(tmp_path / n / "e.h5")["meta"])) for n in ("mem", "str"))
    for m in (ma, mb):  # the triangulations' timings differ, nothing else
        m["summary"].pop("seconds"), m["summary"].pop("fps")
    assert ma == mb


def test_bad_chunk_frames_is_a_usage_error(files, tmp_path):
    _, preds = files
    out = tmp_path / "p3.h5"
    r = runner.invoke(app, ["triangulate", str(preds), "--out", str(out), "--chunk-frames=-5"])
    assert r.exit_code == 2 and "--chunk-frames: expected an integer >= 1" in r.output and "Traceback" not in r.output
    assert not out.exists()


def test_score_streamed_equals_in_memory(files, tmp_path):
    import json

    d, preds = files
    p3 = tmp_path / "p3.h5"
    r = runner.invoke(app, ["triangulate", str(preds), "--out", str(p3), "--method", "at"])
    assert r.exit_code == 0, r.output
    reps = {}
    for name, chunk in (("mem", "0"), ("str", "700")):
        out = tmp_path / f"{name}.json"
        r = runner.invoke(app, ["score", str(p3), "--gt", str(preds), "--json", str(out), "--chunk-frames", chunk])
        assert r.exit_code == 0, r.output
        reps[name] = json.loads(out.read_text())
        reps[name].pop("time"), reps[name].pop("command")
        assert (reps[name].pop("stream")["chunk_frames"] == 0) == (name == "mem")  # how it ran (0 = read whole)
    assert reps["mem"] == reps["str"]
    r = runner.invoke(app, ["score", str(p3), "--gt", str(preds), "--chunk-frames=-1"])
    assert r.exit_code == 2 and "--chunk-frames: expected an integer >= 1" in r.output


@pytest.mark.parametrize("chunk", [None, "1000"])
def test_streamed_triangulate_announces_a_first_compile_once(files, tmp_path, monkeypatch, chunk):
    """A streamed run announces a kernel compilation (while its first tasks read: run_ahead's
    meanwhile) once, before its summary, whether it runs one task or several."""
    from ppp_toolkit.triangulation import kernels

    _, preds = files
    monkeypatch.setattr(kernels, "cache_ready", lambda: False)  # as on a first run
    out = tmp_path / "at.h5"
    args = ["triangulate", str(preds), "--method", "at", "--out", str(out)]
    r = runner.invoke(app, args + ([] if chunk is None else ["--chunk-frames", chunk]))
    assert r.exit_code == 0, r.output
    assert r.output.count("compiling the triangulation kernels") == 1
    assert r.output.index("compiling the triangulation kernels") < r.output.index("frames x views x joints")
    assert out.exists()
