"""`ppp simulate` end to end on real data: CMU mocap -> H36M / Pose2Sim rigs -> predictions."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import read_poses, read_predictions

runner = CliRunner()


@pytest.fixture(scope="module")
def s35(data, tmp_path_factory):
    """Subject 35 (one walking trial, 90 frames at 30 fps) imported by `ppp import-mocap`."""
    out = tmp_path_factory.mktemp("sim") / "s35.h5"
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "35"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture(scope="module")
def h36m(data):
    return data / "cameras" / "h36m-camera-parameters.json"


def test_simulate_typical_h36m(s35, h36m, tmp_path):
    out = tmp_path / "pred.npz"
    r = runner.invoke(
        app,
        [
            "simulate",
            str(s35),
            "--rig",
            str(h36m),
            "--subject",
            "S9",
            "--noise",
            "typical",
            "--seed",
            "3",
            "--out",
            str(out),
        ],
    )
    assert r.exit_code == 0, r.output
    assert "gross outliers" in r.output and "typical / 3" in r.output
    p = read_predictions(out)
    gt = read_poses(s35)
    assert p.keypoints2d.shape == (gt.n_frames, 4, 17, 2)
    assert p.joints3d_gt.shape == gt.joints3d.shape and p.keypoints2d_gt.shape == p.keypoints2d.shape
    np.testing.assert_array_equal(p.subject, gt.subject)
    np.testing.assert_array_equal(p.frame_index, gt.frame_index)
    # placement: a translation along the ground only, the walker's mean pelvis under the look-at point
    d = p.joints3d_gt - gt.joints3d
    np.testing.assert_allclose(d, np.broadcast_to(d[:1, :1], d.shape), atol=1e-6)
    assert abs(d[0, 0, 2]) < 1e-6
    np.testing.assert_allclose(p.joints3d_gt[:, 0, :2].mean(0), p.meta["placement"]["look_at_mm"][:2], atol=1e-6)
    assert p.meta["noise"]["name"] == "typical" and p.meta["seed"] == 3
    assert "sim_errors" in p.extra
    shas = {i["path"]: i["sha256"] for i in p.provenance["inputs"]}
    assert str(s35) in shas and str(h36m) in shas and p.provenance["seed"] == 3
    # a real walk stays in view of the H36M cameras almost always
    assert np.isnan(p.keypoints2d).any(-1).mean() < 0.1


def test_clean_and_determinism(s35, h36m, tmp_path):
    outs = []
    for name in ("a.h5", "b.h5"):
        out = tmp_path / name
        r = runner.invoke(
            app, ["simulate", str(s35), "--rig", str(h36m), "--noise", "clean", "--out", str(out), "--views", "2,0"]
        )
        assert r.exit_code == 0, r.output
        outs.append(read_predictions(out))
    a, b = outs
    assert a.rig.names == ["58860488", "54138969"]
    assert a.keypoints2d.tobytes() == b.keypoints2d.tobytes()
    vis = np.isfinite(a.keypoints2d).all(-1)
    np.testing.assert_array_equal(a.keypoints2d[vis], a.keypoints2d_gt[vis])
    assert np.all(a.confidence[vis] == 1)


def test_pose2sim_rig_and_stride(s35, data, tmp_path):
    out = tmp_path / "p2s.npz"
    rig = data / "pose2sim-demo" / "calibration.toml"
    r = runner.invoke(
        app, ["simulate", str(s35), "--rig", str(rig), "--noise", "hard", "--stride", "3", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    p = read_predictions(out)
    assert p.keypoints2d.shape[:2] == (30, 4) and p.rig.units == "m"
    assert p.fps == pytest.approx(10.0)
    assert p.meta["placement"]["up"] == [0.0, 0.0, 1.0]


@pytest.mark.parametrize(
    "extra, match",
    [
        (["--noise", "BAD"], "key 'outlier_rate'"),
        (["--noise", "nonexistent-preset"], "not a preset"),
        (["--views", "0,7"], "cannot select view 7"),
        (["--views", "1"], "at least 2"),
        (["--subject", "S99"], "no subject 'S99'"),
        (["--up", "sideways"], "--up"),
    ],
)
def test_bad_input_exit_1_no_output(s35, h36m, tmp_path, extra, match):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"base": "typical", "outlier_rate": 2}))
    extra = [str(bad) if x == "BAD" else x for x in extra]
    out = tmp_path / "pred.npz"
    r = runner.invoke(app, ["simulate", str(s35), "--rig", str(h36m), "--out", str(out)] + extra)
    usage = extra[0] in ("--up",) or extra[1] in ("nonexistent-preset", "1")  # option values: exit 2
    assert r.exit_code == (2 if usage else 1), r.output
    assert match in r.output
    assert "Traceback" not in r.output
    assert not out.exists() and not list(tmp_path.glob(".pred*"))
