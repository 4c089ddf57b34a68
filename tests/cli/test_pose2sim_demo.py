"""The real Pose2Sim demo end to end: JSON folders -> triangulate -> TRC/CSV, against Pose2Sim's own TRC."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.export import YUP_TO_ZUP, read_trc
from ppp_toolkit.io.formats import read_poses

runner = CliRunner()


@pytest.fixture(scope="module")
def demo(data):
    return data / "pose2sim-demo"


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def peer_zup(demo):
    t = read_trc(demo / "peer-output" / "pose2sim-triangulation.trc")
    return t, t.in_mm()[..., YUP_TO_ZUP]  # Pose2Sim writes y-up (TRC X, Y, Z = world Y, Z, X)


def test_at_native_trc_agrees_with_pose2sim(demo, tmp_path):
    out = tmp_path / "at.trc"
    r = run(
        "triangulate",
        demo / "openpose-body25b",
        "--rig",
        demo / "calibration.toml",
        "--skeleton",
        "native",
        "--method",
        "at",
        "--normalization",
        "metric",
        "--fps",
        60,
        "--out",
        out,
    )
    assert r.exit_code == 0, r.output
    assert "frames needing a person choice" in r.output
    ours = read_trc(out)
    assert ours.units == "m" and ours.rate == 60 and len(ours.markers) == 25
    peer, P = peer_zup(demo)
    np.testing.assert_array_equal(ours.frame, peer.frame)  # Frame# 1..100 in both
    X = np.stack([ours.marker(m) for m in peer.markers], axis=1) * 1000.0
    d = np.nanmedian(np.linalg.norm(X - P, axis=-1), axis=0)
    per = dict(zip(peer.markers, d))
    # joints where Pose2Sim keeps all cameras almost always: the same weighted DLT -> within a few mm
    for m in ("Nose", "Neck", "LAnkle", "RAnkle", "LWrist", "LElbow", "LBigToe", "LHeel"):
        assert per[m] < 5.0, (m, per[m])
    # hips / knees / shoulders differ because Pose2Sim drops the camera with a large error (see reports/pose2sim_demo.md)
    assert per["RHip"] > 20 and per["RHip"] < 120
    assert np.nanmedian(d) < 10


def test_h36m17_lt_csv_and_ht(demo, tmp_path):
    csv = tmp_path / "lt.csv"
    r = run(
        "triangulate",
        demo / "openpose-body25b",
        "--rig",
        demo / "calibration.toml",
        "--method",
        "lt",
        "--fps",
        60,
        "--out",
        csv,
        "--units",
        "m",
    )
    assert r.exit_code == 0, r.output
    df = pd.read_csv(csv)
    assert len(df) == 100 * 17 and (df["method"] == "lt").all() and (df["units"] == "m").all()
    # the calibration world is z-up: the head is above the ankles
    z = df.pivot(index="frame", columns="joint", values="z")
    assert (z["head"] - np.minimum(z["l_ankle"], z["r_ankle"]) > 1.2).all()  # metres; one foot is raised at times
    npz = tmp_path / "ht.npz"
    r = run(
        "triangulate",
        demo / "openpose-body25b",
        "--rig",
        demo / "calibration.toml",
        "--method",
        "ht",
        "--fps",
        60,
        "--out",
        npz,
    )
    assert r.exit_code == 0, r.output
    p = read_poses(npz)
    assert p.joints3d.shape == (100, 17, 3) and np.isfinite(p.joints3d).all()
    # export of the HT result for OpenSim, y-up like Pose2Sim
    r = run("export", npz, "--out", tmp_path / "ht.trc", "--y-up")
    assert r.exit_code == 0, r.output
    t = read_trc(tmp_path / "ht.trc")
    np.testing.assert_allclose(t.in_mm()[..., YUP_TO_ZUP], p.joints3d, atol=1e-5)


def test_demo_bad_inputs(demo, tmp_path):
    cams = sorted((demo / "openpose-body25b").iterdir())
    out = tmp_path / "x.npz"
    r = run("triangulate", *cams[:3], "--rig", demo / "calibration.toml", "--method", "lt", "--out", out)
    assert r.exit_code == 1 and "4 cameras" in r.output and "3 JSON folders" in r.output
    r = run("triangulate", demo / "openpose-body25b", "--method", "lt", "--out", out)
    assert r.exit_code == 1 and "--rig" in r.output
    r = run(
        "triangulate",
        demo / "openpose-body25b",
        "--rig",
        demo / "calibration.toml",
        "--keypoints",
        "coco17",
        "--method",
        "lt",
        "--out",
        out,
    )
    assert r.exit_code == 1 and "25 keypoints, but the keypoint layout has 17" in r.output
    r = run(
        "triangulate",
        demo / "openpose-body25b",
        "--rig",
        demo / "calibration.toml",
        "--skeleton",
        "native",
        "--method",
        "ht",
        "--out",
        out,
    )
    assert r.exit_code == 2  # the HT prior is h36m17: --skeleton native cannot go with --method ht
    assert not out.exists()
