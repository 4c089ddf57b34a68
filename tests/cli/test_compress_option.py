"""``--compress`` on the writing commands (import-mocap, simulate, triangulate):
uncompressed by default, compressed on request or with ``$PPP_COMPRESS=1``; the arrays read
back are the same either way, and the option does not outlive its command."""

from __future__ import annotations

import zipfile

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io import store
from ppp_toolkit.io.store import read_arrays

runner = CliRunner()


def _kinds(p):
    with zipfile.ZipFile(p) as zf:
        return {i.compress_type for i in zf.infolist()}


def _same_arrays(a, b):
    da, db = read_arrays(a), read_arrays(b)
    assert sorted(da) == sorted(db)
    for k in da:
        if k in ("provenance", "meta"):
            continue
        assert da[k].dtype == db[k].dtype and da[k].tobytes() == db[k].tobytes(), k


@pytest.fixture(scope="module")
def files(data, tmp_path_factory):
    d = tmp_path_factory.mktemp("compress")
    out = {}
    for tag, extra in (("plain", []), ("packed", ["--compress"])):
        poses = d / f"s35_{tag}.npz"
        r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "35"), "--out", str(poses), *extra])
        assert r.exit_code == 0, r.output
        pred = d / f"pred_{tag}.npz"
        rig = data / "cameras" / "h36m-camera-parameters.json"
        args = ["simulate", str(poses), "--rig", str(rig), "--seed", "1", "--out", str(pred), *extra]
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
        tri = d / f"tri_{tag}.npz"
        r = runner.invoke(app, ["triangulate", str(pred), "--method", "at", "--out", str(tri), *extra])
        assert r.exit_code == 0, r.output
        out[tag] = {"poses": poses, "pred": pred, "tri": tri}
    return d, out


@pytest.mark.parametrize("step", ["poses", "pred", "tri"])
def test_compress_option_changes_only_the_bytes(files, step):
    _, f = files
    plain, packed = f["plain"][step], f["packed"][step]
    assert _kinds(plain) == {zipfile.ZIP_STORED}
    assert _kinds(packed) == {zipfile.ZIP_DEFLATED}
    assert packed.stat().st_size < plain.stat().st_size
    _same_arrays(plain, packed)


def test_env_default(files, monkeypatch, tmp_path):
    _, f = files
    monkeypatch.setenv(store.COMPRESS_ENV, "1")
    a, b = tmp_path / "env.npz", tmp_path / "no.h5"
    r = runner.invoke(app, ["triangulate", str(f["plain"]["pred"]), "--method", "at", "--out", str(a)])
    assert r.exit_code == 0, r.output
    assert _kinds(a) == {zipfile.ZIP_DEFLATED}
    monkeypatch.setenv(store.COMPRESS_ENV, "0")
    r = runner.invoke(app, ["triangulate", str(f["plain"]["pred"]), "--method", "at", "--out", str(b)])
    assert r.exit_code == 0, r.output
    with h5py.File(b) as h:
        assert h["joints3d"].compression is None
    monkeypatch.setenv(store.COMPRESS_ENV, "1")
    _same_arrays(a, f["plain"]["tri"])
    monkeypatch.setenv(store.COMPRESS_ENV, "sometimes")
    r = runner.invoke(app, ["triangulate", str(f["plain"]["pred"]), "--method", "at", "--out", str(tmp_path / "x.npz")])
    assert r.exit_code == 1 and "PPP_COMPRESS: expected 1 or 0" in r.output
    assert not (tmp_path / "x.npz").exists()


def test_option_does_not_outlive_its_command(files, tmp_path):
    _, f = files
    r = runner.invoke(
        app, ["triangulate", str(f["plain"]["pred"]), "--method", "at", "--out", str(tmp_path / "a.npz"), "--compress"]
    )
    assert r.exit_code == 0
    assert not store.default_compress()
    r = runner.invoke(app, ["triangulate", str(f["plain"]["pred"]), "--method", "lt", "--out", str(tmp_path / "b.npz")])
    assert r.exit_code == 0 and _kinds(tmp_path / "b.npz") == {zipfile.ZIP_STORED}


def test_h5_output_compressed_on_request(files, tmp_path):
    _, f = files
    out = tmp_path / "p.h5"
    r = runner.invoke(app, ["triangulate", str(f["packed"]["pred"]), "--method", "at", "--out", str(out), "--compress"])
    assert r.exit_code == 0, r.output
    with h5py.File(out) as h:
        assert h["joints3d"].compression == "gzip"
    d = read_arrays(out)
    np.testing.assert_array_equal(d["joints3d"], read_arrays(f["plain"]["tri"])["joints3d"])
