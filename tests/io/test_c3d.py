"""C3D output through ezc3d: markers named by joint, rate from fps, units, missing points; TRC and C3D agree."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.c3d import read_c3d, write_c3d
from ppp_toolkit.io.export import format_from_path, read_trc, write_poses_as
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.types import Poses

pytest.importorskip("ezc3d")


def _poses(frames=(3, 4, 5, 6)):
    sk = load_skeleton("h36m17")
    rng = np.random.default_rng(0)
    X = rng.normal(0, 300, (len(frames), 17, 3)) + [0, 0, 1000]
    X[1, 4] = np.nan
    return Poses(X, sk, 60.0, frame_index=np.asarray(frames))


@pytest.mark.parametrize("units", ["mm", "m"])
def test_c3d_round_trip(tmp_path, units):
    p = _poses()
    write_c3d(tmp_path / "x.c3d", p, units)
    c = read_c3d(tmp_path / "x.c3d")
    assert c.markers == list(p.skeleton.joint_names) and c.rate == 60.0 and c.units == units
    np.testing.assert_array_equal(c.frame_index, [3, 4, 5, 6])
    np.testing.assert_array_equal(np.isnan(c.xyz).any(-1), np.isnan(p.joints3d).any(-1))
    ok = np.isfinite(p.joints3d)
    np.testing.assert_allclose(c.in_mm()[ok], p.joints3d[ok], rtol=1e-6)  # float32 storage


def test_gaps_are_missing_frames(tmp_path):
    p = _poses((0, 1, 4))
    write_c3d(tmp_path / "g.c3d", p)
    c = read_c3d(tmp_path / "g.c3d")
    np.testing.assert_array_equal(c.frame_index, [0, 1, 2, 3, 4])
    assert np.isnan(c.xyz[2:4]).all()


def test_trc_and_c3d_of_one_result_agree(tmp_path):
    p = _poses()
    write_poses_as(tmp_path / "x.trc", p, units="m")
    write_poses_as(tmp_path / "x.c3d", p, units="m")
    t, c = read_trc(tmp_path / "x.trc"), read_c3d(tmp_path / "x.c3d")
    assert t.markers == c.markers and t.rate == c.rate
    np.testing.assert_array_equal(t.frame - 1, c.frame_index)  # TRC Frame# = index + 1
    np.testing.assert_array_equal(np.isnan(t.xyz), np.isnan(c.xyz))
    ok = np.isfinite(t.xyz)
    assert np.abs(t.xyz[ok] - c.xyz[ok]).max() <= 1e-6  # metres; C3D holds float32


def test_c3d_errors(tmp_path):
    with pytest.raises(InputError, match=r"suffix '.trc' does not match --format c3d"):
        format_from_path(tmp_path / "x.trc", "c3d")
    with pytest.raises(InputError, match=r"--y-up applies to TRC files only"):
        write_poses_as(tmp_path / "x.c3d", _poses(), y_up=True)
    with pytest.raises(InputError, match=r"--units must be one of mm, m for C3D"):
        write_c3d(tmp_path / "x.c3d", _poses(), "cm")
    assert not (tmp_path / "x.c3d").exists()
    (tmp_path / "bad.c3d").write_bytes(b"nope")
    with pytest.raises(InputError, match=r"bad.c3d: not a C3D file"):
        read_c3d(tmp_path / "bad.c3d")


def test_triangulate_writes_c3d(data, tmp_path):
    """`ppp triangulate ... --out x.c3d`: the same poses as the .npz output (float32 in the C3D)."""
    pytest.importorskip("ezc3d")
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app
    from ppp_toolkit.io.formats import read_poses

    P = data / "pose2sim-demo"
    args = [str(P / f"openpose-body25b/cam0{i}_json") for i in (1, 2, 3, 4)]
    args += ["--rig", str(P / "calibration.toml"), "--fps", "60", "--method", "at"]
    runner = CliRunner()
    r = runner.invoke(app, ["triangulate", *args, "--out", str(tmp_path / "a.npz")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["triangulate", *args, "--out", str(tmp_path / "a.c3d")])
    assert r.exit_code == 0, r.output
    ref = read_poses(tmp_path / "a.npz")
    c = read_c3d(tmp_path / "a.c3d")
    assert c.units == "mm" and c.rate == 60.0 and list(c.markers) == list(ref.skeleton.joint_names)
    np.testing.assert_allclose(c.xyz, ref.joints3d, rtol=1e-6, atol=1e-3)
