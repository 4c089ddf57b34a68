"""`ppp score` end to end on real data: CMU 03 ground truth, simulated 2D, AT / HT triangulation; bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import Poses, read_poses, write_poses
from ppp_toolkit.io.store import file_sha256

runner = CliRunner()


@pytest.fixture(scope="module")
def s03(data, tmp_path_factory):
    """Validation subject 03 (4 trials, 2522 frames at 30 fps), imported by `ppp import-mocap`."""
    out = tmp_path_factory.mktemp("score") / "s03.h5"
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "03"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture(scope="module")
def sim(s03, data):
    """Simulated 4-view predictions of 03 (H36M S9 rig, typical noise) and their AT / HT triangulations."""
    d = s03.parent
    pred = d / "sim.npz"
    r = runner.invoke(
        app,
        [
            "simulate",
            str(s03),
            "--rig",
            str(data / "cameras" / "h36m-camera-parameters.json"),
            "--noise",
            "typical",
            "--seed",
            "0",
            "--out",
            str(pred),
        ],
    )
    assert r.exit_code == 0, r.output
    out = {"pred": pred}
    for m in ("at", "ht"):
        out[m] = d / f"tri_{m}.npz"
        r = runner.invoke(app, ["triangulate", str(pred), "--method", m, "--out", str(out[m])])
        assert r.exit_code == 0, r.output
    return out


def score(*args):
    return runner.invoke(app, ["score", *map(str, args)])


def test_gt_against_itself(s03, tmp_path):
    """Regression bound (reports/ppp.md): PPP@0.2 = 99.56 % (bones exact; 11 frames of l_shoulder outside)."""
    js, csv = tmp_path / "r.json", tmp_path / "f.csv"
    r = score(s03, "--gt", s03, "--R", "0.2", "--R", "0.3", "--json", js, "--csv", csv)
    assert r.exit_code == 0, r.output
    assert "GT-referenced PPP" in r.output and "COMBINED" in r.output and "per joint" in r.output
    d = json.loads(js.read_text())
    ov = d["overall"]
    assert d["format"] == "ppp-report" and d["format_version"] == 1
    assert ov["n_frames"] == 2522 and ov["n_frames_nan"] == 0
    assert ov["mpjpe"] == 0 and ov["pa_mpjpe"] < 1e-6 and ov["pck@150"] == 1.0 and ov["pcp"] == 1.0
    assert ov["ppp_bones@0.2"] == 1.0
    assert 0.99 <= ov["ppp@0.2"] <= 1.0 and ov["ppp@0.2"] == ov["ppp@0.3"] == ov["ppp_angles"]
    assert [f["joint"] for f in d["failures"]["angles"]] in ([], ["l_shoulder"])
    # provenance
    assert d["inputs"]["pred"]["sha256"] == file_sha256(s03)
    assert d["prior"]["sha256"] and d["prior"]["path"].endswith("default_prior.h5")
    assert d["params"]["R"] == [0.2, 0.3] and d["params"]["pck_threshold_mm"] == 150
    assert d["toolkit"]["version"] and d["time"]
    assert [g["group"] for g in d["groups"]["rows"]] == ["03_01", "03_02", "03_03", "03_04", "COMBINED"]
    lines = csv.read_text().splitlines()
    assert len(lines) == 2522 + 1
    assert lines[0].startswith(
        "frame,subject,action,n_joints_nan,mpjpe,rr_mpjpe,pa_mpjpe,n_mpjpe,pck@150,plausible@0.2"
    )


def test_self_referenced_without_gt(s03, tmp_path):
    js = tmp_path / "r.json"
    r = score(s03, "--json", js, "--by", "subject")
    assert r.exit_code == 0, r.output
    assert "self-referenced PPP" in r.output
    d = json.loads(js.read_text())
    assert d["bone_reference"] == "self" and "mpjpe" not in d["overall"]
    assert d["overall"]["ppp_bones@0.2"] == 1.0 and d["overall"]["ppp@0.2"] >= 0.99
    assert [g["group"] for g in d["groups"]["rows"]] == ["03", "COMBINED"]


def test_simulated_predictions_at_vs_ht(sim, tmp_path):
    """GT from a predictions file (joints3d_gt), JDR from --preds2d; PPP@0.2 of HT above AT (reports/ppp.md)."""
    rep = {}
    for m in ("at", "ht"):
        js = tmp_path / f"{m}.json"
        r = score(sim[m], "--gt", sim["pred"], "--preds2d", sim["pred"], "--json", js)
        assert r.exit_code == 0, r.output
        rep[m] = json.loads(js.read_text())["overall"]
    for o in rep.values():
        assert 0.80 <= o["jdr"] <= 0.95  # the same 2D input for both
    assert rep["at"]["jdr"] == rep["ht"]["jdr"]
    assert rep["ht"]["mpjpe"] < rep["at"]["mpjpe"]
    # measured 85.9 % vs 31.4 % (seed 0); bounds leave room for re-tuned lambdas
    assert rep["ht"]["ppp@0.2"] > rep["at"]["ppp@0.2"] + 0.2
    assert rep["ht"]["ppp@0.2"] >= 0.7 and rep["at"]["ppp@0.2"] <= 0.5


def test_nan_frames_are_counted(s03, tmp_path):
    p = read_poses(s03)
    X = p.joints3d.copy()
    X[5] = np.nan
    X[8, 3] = np.nan
    f = tmp_path / "nan.npz"
    write_poses(f, Poses(X, p.skeleton, p.fps, p.subject, p.action, p.frame_index))
    js = tmp_path / "r.json"
    r = score(f, "--gt", s03, "--json", js)
    assert r.exit_code == 0, r.output
    ov = json.loads(js.read_text())["overall"]
    assert ov["n_frames"] == 2522 and ov["n_frames_nan"] == 2 and ov["n_joints_nan"] == 18
    assert ov["n_frames_unevaluable"] == 2 and ov["mpjpe"] == 0.0
    assert ov["ppp@0.2"] <= 1 - 2 / 2522


# --------------------------------------------------------------------------- bad input: exit 1, one line, no output
def _bad(args, match, tmp_path, code=1):
    js = tmp_path / "out.json"
    r = score(*args, "--json", js)
    assert r.exit_code == code, r.output
    assert match in r.output, r.output
    assert "Traceback" not in r.output
    assert not js.exists()


def test_different_frame_count(s03, tmp_path):
    p = read_poses(s03)
    f = tmp_path / "short.npz"
    write_poses(f, p.select(slice(0, 100)))
    _bad([f, "--gt", s03], "F = 2522", tmp_path)


def test_different_skeleton(s03, tmp_path):
    from ppp_toolkit.skeleton import load_skeleton, skeleton_from_dict

    d = load_skeleton("h36m17").to_dict()
    d["name"] = "h36m16"
    d["joints"] = d["joints"][:-1]
    d["parents"].pop("r_wrist")
    d["left_right"] = [x for x in d["left_right"] if "r_wrist" not in x]
    d["angle_joints"] = [a for a in d["angle_joints"] if "r_wrist" not in a["child"]]
    d["limbs_pcp"] = [x for x in d["limbs_pcp"] if "r_wrist" not in x]
    d["extremities"] = [x for x in d["extremities"] if x != "r_wrist"]
    sk16 = skeleton_from_dict(d)
    p = read_poses(s03)
    f = tmp_path / "j16.npz"
    write_poses(f, Poses(p.joints3d[:, :16], sk16, p.fps))
    _bad([f, "--gt", s03], "17 joints (skeleton 'h36m17'), but the prediction", tmp_path)
    # same joint count, other joint names
    d17 = json.loads(load_skeleton("h36m17").to_json().replace('"head"', '"top"'))
    d17["name"] = "renamed"
    f2 = tmp_path / "renamed.npz"
    write_poses(f2, Poses(p.joints3d, skeleton_from_dict(d17), p.fps))
    _bad([f2, "--gt", s03], "differs from the prediction's skeleton", tmp_path)


def test_prior_without_occupancy(s03, tmp_path):
    from ppp_toolkit.priors.bundle import load_prior

    b = load_prior()
    b.sections = {}
    old = tmp_path / "old_prior.h5"
    b.save(old)
    _bad([s03, "--prior", old], "has no 'angles' section", tmp_path)


@pytest.mark.parametrize("R", ["0", "-0.1"])
def test_bad_R(s03, tmp_path, R):
    _bad([s03, "--R", R], "R must be a number > 0", tmp_path, code=2)


def test_gt_that_is_neither(s03, tmp_path):
    f = tmp_path / "other.npz"
    np.savez(f, foo=np.zeros(3))
    _bad([s03, "--gt", f], "neither a poses file", tmp_path)


def test_preds2d_without_gt2d(s03, sim, tmp_path):
    from ppp_toolkit.io.formats import read_predictions, write_predictions

    p = read_predictions(sim["pred"])
    p.keypoints2d_gt = None
    f = tmp_path / "no_gt2d.npz"
    write_predictions(f, p)
    _bad([sim["ht"], "--preds2d", f], "keypoints2d_gt", tmp_path)


def test_missing_prediction_file(tmp_path):
    _bad([tmp_path / "nope.npz"], "no such file", tmp_path)


def test_score_with_a_fitted_prior(tmp_path):
    """`ppp fit-prior` writes the occupancy / GMM sections that `ppp score --prior` uses."""
    from ppp_toolkit.simulate import synthetic_walk

    walk = synthetic_walk(400, seed=4)
    poses = tmp_path / "walk.npz"
    write_poses(poses, walk)
    prior = tmp_path / "walk_prior.h5"
    r = runner.invoke(app, ["fit-prior", str(poses), "--out", str(prior), "--hops", "1", "--dims", "10"])
    assert r.exit_code == 0, r.output
    js = tmp_path / "r.json"
    r = score(poses, "--gt", poses, "--prior", prior, "--json", js)
    assert r.exit_code == 0, r.output
    d = json.loads(js.read_text())
    assert d["prior"]["path"] == str(prior) and d["prior"]["sha256"] == file_sha256(prior)
    assert d["overall"]["ppp@0.2"] > 0.99
