"""TRC / CSV writers and the TRC reader."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.export import (
    TRC_HEADER_KEYS,
    format_from_path,
    read_csv_poses,
    read_trc,
    trc_text,
    write_poses_as,
    write_trc,
)
from ppp_toolkit.io.formats import read_poses
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.types import Poses


def make_poses(F=5, fps=60.0, nan=True, start=0):
    sk = load_skeleton("h36m17")
    X = np.random.default_rng(0).normal(0, 500, (F, sk.n_joints, 3)) + [0, 0, 1000]
    if nan:
        X[1, 3] = np.nan
        X[2] = np.nan
    return Poses(X, sk, fps, frame_index=np.arange(start, start + F), meta={"method": "lt"})


def test_trc_round_trip_m_and_mm(tmp_path):
    p = make_poses()
    for units in ("m", "mm"):
        path = tmp_path / f"x_{units}.trc"
        write_trc(path, p, units=units)
        t = read_trc(path)
        assert t.units == units and t.rate == 60 and t.markers == list(p.skeleton.joint_names)
        np.testing.assert_allclose(t.in_mm(), p.joints3d, rtol=1e-9, atol=1e-6, equal_nan=True)
        np.testing.assert_array_equal(np.isnan(t.xyz), np.isnan(p.joints3d))
        np.testing.assert_array_equal(t.frame, np.arange(1, 6))
        np.testing.assert_allclose(t.time, np.arange(5) / 60)


def test_trc_header_fields(tmp_path):
    p = make_poses(F=4, fps=50.0, start=10)
    path = tmp_path / "walk.trc"
    write_trc(path, p, units="m")
    lines = path.read_text().split("\n")
    assert lines[0] == "PathFileType\t4\t(X/Y/Z)\twalk.trc"
    assert lines[1].split("\t") == list(TRC_HEADER_KEYS)
    assert lines[2].split("\t") == ["50", "50", "4", "17", "m", "50", "10", "4"]
    names = lines[3].split("\t")
    assert names[:3] == ["Frame#", "Time", "pelvis"] and names[3:5] == ["", ""] and names[5] == "r_hip"
    assert len(names) == 2 + 3 * 17
    sub = lines[4].split("\t")
    assert sub[:5] == ["", "", "X1", "Y1", "Z1"] and sub[-1] == "Z17"
    row = lines[5].split("\t")
    assert row[0] == "11" and float(row[1]) == pytest.approx(10 / 50) and len(row) == 2 + 51
    assert float(row[2]) == pytest.approx(p.joints3d[0, 0, 0] / 1000, rel=1e-9)
    t = read_trc(path)
    assert t.header["OrigDataStartFrame"] == "10"


def test_trc_layout_matches_pose2sim_peer(data, tmp_path):
    """Our header lines have the same fields and tab structure as Pose2Sim's TRC."""
    peer = data / "pose2sim-demo" / "peer-output" / "pose2sim-triangulation.trc"
    t = read_trc(peer)
    assert t.xyz.shape == (100, 21, 3) and t.units == "m" and t.rate == 60
    sk = load_skeleton("h36m17")
    X = np.zeros((100, 21, 3))
    X[:] = t.in_mm()
    from ppp_toolkit.skeleton import skeleton_from_dict

    parents = {m: (t.markers[0] if i else None) for i, m in enumerate(t.markers)}
    sk = skeleton_from_dict({"name": "peer", "joints": t.markers, "parents": parents})
    ours = trc_text(Poses(X, sk, 60.0, frame_index=np.arange(100)), units="m", name=peer.name).split("\n")
    theirs = peer.read_text().split("\n")
    for i in range(5):  # header lines: identical structure
        if i == 0:
            assert ours[0].split("\t")[:3] == theirs[0].split("\t")[:3]
        else:
            assert ours[i] == theirs[i].rstrip("\r"), f"header line {i + 1} differs"
    assert ours[5].split("\t")[0] == theirs[5].split("\t")[0] == "1"


def test_trc_reader_errors(tmp_path):
    p = tmp_path / "bad.trc"
    p.write_text("hello\n")
    with pytest.raises(InputError, match="not a TRC file"):
        read_trc(p)
    write_trc(p, make_poses())
    text = p.read_text().split("\n")
    text[2] = text[2].replace("\t5\t17\t", "\t6\t17\t", 1)
    p.write_text("\n".join(text))
    with pytest.raises(InputError, match="NumFrames = 6"):
        read_trc(p)
    with pytest.raises(InputError, match="no such file"):
        read_trc(tmp_path / "nope.trc")


def test_csv_long_form(tmp_path):
    p = make_poses()
    path = tmp_path / "x.csv"
    assert write_poses_as(path, p, units="m", method="ht") == "csv"
    df = pd.read_csv(path)
    assert list(df.columns) == ["frame", "time", "joint", "x", "y", "z", "method", "units"]
    assert len(df) == 5 * 17
    assert (df["method"] == "ht").all() and (df["units"] == "m").all()
    r = df[(df.frame == 3) & (df.joint == "l_knee")].iloc[0]
    np.testing.assert_allclose([r.x, r.y, r.z], p.joints3d[3, 5] / 1000, rtol=1e-9)
    assert r.time == pytest.approx(3 / 60)
    X, frames, joints, units = read_csv_poses(path)
    assert units == "m" and joints == list(p.skeleton.joint_names)
    np.testing.assert_allclose(X * 1000, p.joints3d, rtol=1e-9, equal_nan=True)


def test_write_poses_as_npz_h5(tmp_path):
    p = make_poses()
    for suf in ("npz", "h5"):
        path = tmp_path / f"x.{suf}"
        assert write_poses_as(path, p, units="m", method="at") == suf
        q = read_poses(path)
        np.testing.assert_allclose(q.joints3d, p.joints3d, equal_nan=True)
        assert q.meta["method"] == "at"


def test_format_selection_errors(tmp_path):
    assert format_from_path("a.TRC") == "trc"
    assert format_from_path("a.csv", "csv") == "csv"
    with pytest.raises(InputError, match="unknown output format"):
        format_from_path("a.txt")
    with pytest.raises(InputError, match="does not match --format"):
        format_from_path("a.csv", "trc")
    with pytest.raises(InputError, match="--format must be one of"):
        format_from_path("a.csv", "xls")
    with pytest.raises(InputError, match="--units must be"):
        write_poses_as(tmp_path / "a.trc", make_poses(), units="cm")
    assert not (tmp_path / "a.trc").exists()


def test_trc_y_up_is_pose2sim_rotation(tmp_path):
    from ppp_toolkit.io.export import YUP_TO_ZUP, ZUP_TO_YUP

    Pm = np.eye(3)[ZUP_TO_YUP]
    assert np.linalg.det(Pm) == pytest.approx(1.0)  # a rotation, not a mirror
    p = make_poses()
    write_poses_as(tmp_path / "y.trc", p, units="m", y_up=True)
    t = read_trc(tmp_path / "y.trc")
    np.testing.assert_allclose(t.in_mm()[..., 1], p.joints3d[..., 2], rtol=1e-9, equal_nan=True)  # up is y
    np.testing.assert_allclose(t.in_mm()[..., YUP_TO_ZUP], p.joints3d, rtol=1e-9, equal_nan=True)
    with pytest.raises(InputError, match="TRC files only"):
        write_poses_as(tmp_path / "y.csv", p, y_up=True)
