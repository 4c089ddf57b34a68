"""End-to-end `ppp export`."""

from __future__ import annotations

import numpy as np
import pandas as pd
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.export import read_trc
from ppp_toolkit.io.formats import write_poses

from ..io.test_export import make_poses

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_export_trc_default_metres(tmp_path):
    p = make_poses()
    write_poses(tmp_path / "p.npz", p)
    r = run("export", tmp_path / "p.npz", "--out", tmp_path / "p.trc")
    assert r.exit_code == 0, r.output
    t = read_trc(tmp_path / "p.trc")
    assert t.units == "m"
    np.testing.assert_allclose(t.in_mm(), p.joints3d, rtol=1e-9, equal_nan=True)


def test_export_csv_mm_method(tmp_path):
    p = make_poses()
    write_poses(tmp_path / "p.h5", p)
    r = run("export", tmp_path / "p.h5", "--out", tmp_path / "p.csv")
    assert r.exit_code == 0, r.output
    df = pd.read_csv(tmp_path / "p.csv")
    assert (df["units"] == "mm").all() and (df["method"] == "lt").all()
    r = run("export", tmp_path / "p.h5", "--out", tmp_path / "q.csv", "--units", "m", "--method", "mine")
    assert r.exit_code == 0
    df = pd.read_csv(tmp_path / "q.csv")
    assert (df["units"] == "m").all() and (df["method"] == "mine").all()


def test_export_errors(tmp_path):
    p = make_poses()
    write_poses(tmp_path / "p.npz", p)
    r = run("export", tmp_path / "p.npz", "--out", tmp_path / "p.xlsx")
    assert r.exit_code == 1 and "unknown output format" in r.output
    r = run("export", tmp_path / "p.npz", "--out", tmp_path / "p.trc", "--units", "inch")
    assert r.exit_code == 2 and "--units" in r.output and not (tmp_path / "p.trc").exists()
    r = run("export", tmp_path / "missing.npz", "--out", tmp_path / "p.trc")
    assert r.exit_code == 1 and "no such file" in r.output
    (tmp_path / "bad.npz").write_bytes(b"junk")
    r = run("export", tmp_path / "bad.npz", "--out", tmp_path / "p.trc")
    assert r.exit_code == 1 and not (tmp_path / "p.trc").exists()
