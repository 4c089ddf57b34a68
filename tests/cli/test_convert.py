"""End-to-end `ppp convert openpose` runs (synthetic folders and the real Pose2Sim demo)."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import read_predictions

from ..io.test_openpose import scene

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_convert_synthetic(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=4, distractor_first_in_view=2)
    out = tmp_path / "p.npz"
    r = run("convert", "openpose", *dirs, "--rig", toml, "--out", out, "--skeleton", "native", "--fps", 60)
    assert r.exit_code == 0, r.output
    assert "frames needing a person choice" in r.output and "4 of 4" in r.output
    p = read_predictions(out)
    assert p.keypoints2d.shape == (4, 4, 25, 2) and p.fps == 60
    np.testing.assert_allclose(p.keypoints2d, uv, atol=1e-3)
    assert p.provenance["params"]["keypoints"] == "body25b"


def test_convert_h36m17_default(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    out = tmp_path / "p.h5"
    r = run("convert", "openpose", tmp_path / "json", "--rig", toml, "--out", out)
    assert r.exit_code == 0, r.output
    p = read_predictions(out)
    assert p.skeleton.name == "h36m17" and p.keypoints2d.shape == (2, 4, 17, 2)


def test_convert_camera_count_mismatch(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    out = tmp_path / "p.npz"
    r = run("convert", "openpose", *dirs[:3], "--rig", toml, "--out", out)
    assert r.exit_code == 1
    assert "4 cameras" in r.output and "3 JSON folders" in r.output
    assert not out.exists()


def test_convert_bad_json(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    out = tmp_path / "p.npz"
    (dirs[0] / "cam01.0001.json").write_text(json.dumps({"version": 1.3}))
    r = run("convert", "openpose", *dirs, "--rig", toml, "--out", out)
    assert r.exit_code == 1 and "missing key 'people'" in r.output and "Traceback" not in r.output
    (dirs[0] / "cam01.0001.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [0.0] * 10}]}))
    r = run("convert", "openpose", *dirs, "--rig", toml, "--out", out)
    assert r.exit_code == 1 and "not a multiple of 3" in r.output
    (dirs[0] / "cam01.0001.json").write_text(json.dumps({"people": [{"pose_keypoints_2d": [0.0] * 51}]}))
    r = run("convert", "openpose", *dirs, "--rig", toml, "--out", out)
    assert r.exit_code == 1 and "17 keypoints" in r.output
    r = run("convert", "openpose", *dirs, "--rig", toml, "--out", out, "--keypoints", "coco17")
    assert r.exit_code == 1 and "25 keypoints, but the keypoint layout has 17" in r.output
    assert not out.exists()


def test_convert_bad_options(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    r = run("convert", "openpose", *dirs, "--rig", toml, "--out", tmp_path / "p.txt")
    assert r.exit_code == 1 and "unknown file format" in r.output
    r = run("convert", "openpose", *dirs, "--rig", toml, "--out", tmp_path / "p.npz", "--skeleton", "smpl24")
    assert r.exit_code == 2 and "no mapping onto skeleton 'smpl24'" in r.output
    r = run("convert", "openpose", *dirs, "--rig", toml, "--out", tmp_path / "p.npz", "--min-confidence", "2")
    assert r.exit_code == 2 and "--min-confidence" in r.output
    r = run("convert", "openpose", *dirs, "--rig", tmp_path / "none.toml", "--out", tmp_path / "p.npz")
    assert r.exit_code == 1 and "no such file" in r.output


def test_convert_pose2sim_demo(data, tmp_path):
    demo = data / "pose2sim-demo"
    out = tmp_path / "demo.npz"
    r = run(
        "convert",
        "openpose",
        demo / "openpose-body25b",
        "--rig",
        demo / "calibration.toml",
        "--out",
        out,
        "--skeleton",
        "native",
        "--fps",
        60,
    )
    assert r.exit_code == 0, r.output
    p = read_predictions(out)
    assert p.keypoints2d.shape == (100, 4, 25, 2) and p.rig.units == "m"
    sel = p.meta["openpose"]["person_selection"]
    assert sel["frames_needing_choice"] == 100  # cam01 and cam02 always see a second person
    assert "100 of 100" in r.output
