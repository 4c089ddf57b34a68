"""`ppp validate` end to end: the real Pose2Sim demo (4 cameras), a predictions file, bad inputs."""

from __future__ import annotations

import json
from dataclasses import replace

import pandas as pd
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import write_predictions
from ppp_toolkit.skeleton import load_skeleton
from tests.triangulation.tri_synth import distorted_ring, place, predictions, subspace_poses

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def demo(data):
    d = data / "pose2sim-demo"
    if not (d / "calibration.toml").exists():
        pytest.skip(f"Pose2Sim demo not found at {d} (set PPP_DATA)")
    return d


def _cams(demo):
    return [demo / "openpose-body25b" / f"cam0{i}_json" for i in (1, 2, 3, 4)]


def test_pose2sim_demo(demo, tmp_path):
    js, csv = tmp_path / "out.json", tmp_path / "out.csv"
    r = run("validate", *_cams(demo), "--rig", demo / "calibration.toml", "--fps", 60, "--json", js, "--csv", csv)
    assert r.exit_code == 0, r.output
    assert "held-out-camera reprojection error (px) per camera" in r.output and "best overall:" in r.output
    assert "cam_03" in r.output and "r_wrist" in r.output
    d = json.loads(js.read_text())
    assert d["format"] == "ppp-validate" and d["units"] == "px" and d["frames"] == 100
    assert d["methods"] == ["at", "ht"]
    assert d["cameras"] == ["cam_01", "cam_02", "cam_03", "cam_04"]
    assert len(d["inputs"]) == 5 and all(x["sha256"] for x in d["inputs"])  # 4 folders + the calibration
    assert isinstance(d["command"], str) and d["time"] and d["toolkit"]["name"] == "ppp_toolkit"
    for m in ("at", "ht"):
        rows = d["per_camera"][m]
        assert [x["camera"] for x in rows] == d["cameras"]
        assert all(x["n"] > 1500 and 2 < x["mean_px"] < 80 and x["median_px"] > 0 for x in rows)
        assert len(d["per_joint"][m]) == 17
        assert d["overall"][m]["n"] == sum(x["n"] for x in rows)
        assert d["triangulated"][m]["joints"] == 4 * 100 * 17
    assert d["best"]["method"] in ("at", "ht")
    df = pd.read_csv(csv)
    assert list(df.columns) == ["method", "camera", "joint", "n", "mean_px", "median_px", "filled"]
    assert len(df) == 2 * (4 * 17 + 4 + 17 + 1)
    o = df[(df.camera == "COMBINED") & (df.joint == "COMBINED")].set_index("method")
    assert o.loc["at", "mean_px"] == pytest.approx(d["overall"]["at"]["mean_px"], rel=1e-5)


def test_pose2sim_demo_method_specs(demo, tmp_path):
    js = tmp_path / "specs.json"
    r = run(
        "validate",
        *_cams(demo),
        "--rig",
        demo / "calibration.toml",
        "--fps",
        60,
        "--method",
        "at",
        "--method",
        "at:robust",
        "--method",
        "lt",
        "--min-confidence",
        0.3,
        "--json",
        js,
    )
    assert r.exit_code == 0, r.output
    d = json.loads(js.read_text())
    assert d["methods"] == ["at", "at:robust", "lt"] and d["params"]["min_confidence"] == 0.3
    assert d["params"]["methods"]["at:robust"]["robust"] is True
    assert all(len(d["per_camera"][m]) == 4 for m in d["methods"])


@pytest.fixture(scope="module")
def pred_files(tmp_path_factory):
    """A synthetic 4-camera predictions file and a 2-camera one."""
    d = tmp_path_factory.mktemp("val")
    sk = load_skeleton("h36m17")
    canon, _ = subspace_poses(sk, 12, rank=6, seed=1)
    p = predictions(place(canon, seed=2), distorted_ring(), sk, seed=3, noise_px=1.0)
    f4, f2 = d / "p4.npz", d / "p2.npz"
    write_predictions(f4, p)
    write_predictions(
        f2,
        replace(
            p,
            keypoints2d=p.keypoints2d[:, :2],
            confidence=p.confidence[:, :2],
            rig=p.rig.select([0, 1]),
            keypoints2d_gt=None,
        ),
    )
    return f4, f2


def test_predictions_file(pred_files, tmp_path):
    js = tmp_path / "r.json"
    r = run("validate", pred_files[0], "--method", "at", "--method", "lt", "--json", js, "--backend", "numpy")
    assert r.exit_code == 0, r.output
    d = json.loads(js.read_text())
    assert len(d["cameras"]) == 4 and d["methods"] == ["at", "lt"]
    assert d["overall"]["at"]["median_px"] < 5  # 1 px detector noise


# ---------------------------------------------------------------------------- bad input: exit 1, one line, no output
def _bad(args, match, tmp_path, code=1):
    js = tmp_path / "out.json"
    r = run("validate", *args, "--json", js)
    assert r.exit_code == code, r.output
    assert match in r.output, r.output
    assert "Traceback" not in r.output
    if code == 1:
        assert len(r.output.strip().splitlines()) == 1, r.output
    assert not js.exists()


def test_missing_file(tmp_path):
    _bad([tmp_path / "nope.npz"], "no such file", tmp_path)


def test_missing_folder(demo, tmp_path):
    cams = _cams(demo)
    _bad([*cams[:3], tmp_path / "cam04_json", "--rig", demo / "calibration.toml"], "cam04_json", tmp_path)


def test_two_cameras(pred_files, tmp_path):
    _bad([pred_files[1]], "at least 3 cameras", tmp_path)


def test_output_is_an_input(pred_files, tmp_path):
    f4 = pred_files[0]
    before = f4.read_bytes()
    r = run("validate", f4, "--csv", f4)
    assert r.exit_code == 1 and f"error: --csv {f4} is also an input; choose another path" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
    js = tmp_path / "same.json"
    r = run("validate", f4, "--json", js, "--csv", js)
    assert r.exit_code == 1 and "expected a .csv file" in r.output
    assert f4.read_bytes() == before and not js.exists()


def test_json_is_an_input(pred_files, tmp_path):
    rig = tmp_path / "rig.json"
    rig.write_text("{}")
    r = run("validate", pred_files[0], "--rig", rig, "--json", rig)
    assert r.exit_code == 1 and f"error: --json {rig} is also an input; choose another path" in r.output, r.output
    assert len(r.output.strip().splitlines()) == 1
    assert rig.read_text() == "{}"


def test_bad_method_spec(pred_files, tmp_path):
    _bad([pred_files[0], "--method", "dlt"], "NAME[:robust|:plain]", tmp_path, code=2)
    _bad([pred_files[0], "--method", "lt:robust"], "lt has no robust variant", tmp_path, code=2)


def test_bad_min_confidence(pred_files, tmp_path):
    _bad([pred_files[0], "--min-confidence", 2], "--min-confidence: expected a value in [0, 1]", tmp_path, code=2)


def test_min_views_too_large(pred_files, tmp_path, monkeypatch):
    from ppp_toolkit.triangulation import kernels

    monkeypatch.setattr(kernels, "cache_ready", lambda: False)  # a first run: the error still comes alone
    _bad([pred_files[0], "--min-views", 4], "--min-views: 4 exceeds the V - 1 = 3", tmp_path, code=2)
