"""GT-free measures over time (ppp_toolkit.metrics.temporal): golden values by hand, the sequence
rule, and on real motion: what a temporal method buys, seen without ground truth."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.metrics.params import Params
from ppp_toolkit.metrics.scoring import evaluate, frame_table, summarize
from ppp_toolkit.metrics.temporal import frame_stats
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.testing import standing_pose

SK = load_skeleton("h36m17")
POSE = standing_pose(SK)[0]  # (J, 3) mm


def _overall(X, fps=10.0, **kw):
    fm = evaluate(X, SK, params=Params(R=(0.05, 0.2)), fps=fps, **kw)
    return summarize(fm).overall, fm


def test_a_still_pose_has_no_variation_no_jitter_and_stable_bones():
    X = np.repeat(POSE[None], 12, axis=0)
    o, _ = _overall(X)
    assert o["bone_cv"] == pytest.approx(0.0, abs=1e-12) and o["jitter"] == 0.0
    assert o["bone_stable@0.05"] == 1.0 and o["bone_stable@0.2"] == 1.0


def test_jitter_is_the_second_difference_times_fps_squared():
    t = np.arange(9, dtype=float)
    # constant velocity: no acceleration
    X = POSE[None] + (30.0 * t)[:, None, None] * np.array([1.0, 0.0, 0.0])
    assert _overall(X)[0]["jitter"] == pytest.approx(0.0, abs=1e-9)
    # x(t) = 2 t² mm per frame²: second difference 4 mm at every interior frame; at 10 fps 400 mm/s²
    X = POSE[None] + (2.0 * t * t)[:, None, None] * np.array([0.0, 1.0, 0.0])
    o, fm = _overall(X, fps=10.0)
    assert o["jitter"] == pytest.approx(400.0, rel=1e-12)
    col = frame_table(fm)["jitter"]
    assert np.isnan(col[0]) and np.isnan(col[-1]) and col[1:-1] == pytest.approx(400.0)  # interior only
    assert _overall(X, fps=20.0)[0]["jitter"] == pytest.approx(1600.0, rel=1e-12)


def test_bone_variation_and_stable_bones_by_hand():
    """Every bone ×(1 ± e) on alternate frames (scaled about the pelvis): mean length = ℓ, so
    the variation is e; the median is ℓ too, so the bones are stable at R >= e only."""
    e = 0.1
    s = np.where(np.arange(10) % 2 == 0, 1.0 - e, 1.0 + e)
    root = POSE[SK.root]
    X = root + s[:, None, None] * (POSE - root)[None]
    o, _ = _overall(X)
    assert o["bone_cv"] == pytest.approx(e, rel=1e-9)
    assert o["bone_stable@0.05"] == 0.0 and o["bone_stable@0.2"] == 1.0
    st = frame_stats(X, SK, (0.2,), fps=10.0)
    assert st["bcv_n"].tolist() == [SK.n_bones] * 10  # every bone of every frame counted


def test_sequences_are_measured_apart():
    """Two still sequences 1 m apart: a jump between sequences is not jitter, and each keeps
    its own bone lengths (the second person's bones are 20 % longer)."""
    root = POSE[SK.root]
    A = np.repeat(POSE[None], 6, axis=0)
    B = np.repeat((root + 1.2 * (POSE - root) + [1000.0, 0, 0])[None], 6, axis=0)
    X = np.concatenate([A, B])
    act = np.array(["a"] * 6 + ["b"] * 6)
    o, _ = _overall(X, action=act)
    assert o["jitter"] == 0.0 and o["bone_cv"] == pytest.approx(0.0, abs=1e-12) and o["bone_stable@0.05"] == 1.0
    one, _ = _overall(X)  # one sequence: the jump and the two lengths show
    assert one["jitter"] > 1e4 and one["bone_cv"] > 0.05
    # a frame_index jump ends a sequence as a label change does
    fi = np.r_[np.arange(6), 100 + np.arange(6)]
    assert _overall(X, frame_index=fi)[0]["jitter"] == 0.0


def test_nan_frames_count_as_unstable_and_are_left_out_of_the_means():
    X = np.repeat(POSE[None], 8, axis=0)
    X[3, 5] = np.nan  # one joint missing in one frame
    o, _ = _overall(X)
    assert o["bone_cv"] == pytest.approx(0.0, abs=1e-12) and o["jitter"] == 0.0
    assert o["bone_stable@0.2"] == pytest.approx(7 / 8)


def test_without_fps_there_is_no_jitter():
    o = summarize(evaluate(np.repeat(POSE[None], 5, axis=0), SK)).overall
    assert o["jitter"] is None and o["bone_cv"] == pytest.approx(0.0, abs=1e-12)


# ----------------------------------------------------------------------------- real motion
runner = CliRunner()


@pytest.fixture(scope="module")
def real(data, tmp_path_factory):
    """CMU 35 (one trial), simulated in the H36M S9 rig, triangulated per frame and in time."""
    d = tmp_path_factory.mktemp("temporal")
    poses, pred = d / "s35.h5", d / "pred.npz"
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "35"), "--out", str(poses)])
    assert r.exit_code == 0, r.output
    rig = data / "cameras" / "h36m-camera-parameters.json"
    r = runner.invoke(app, ["simulate", str(poses), "--rig", str(rig), "--seed", "0", "--out", str(pred)])
    assert r.exit_code == 0, r.output
    out = {}
    for m in ("ht", "sht"):
        out[m] = d / f"{m}.npz"
        r = runner.invoke(app, ["triangulate", str(pred), "--method", m, "--out", str(out[m])])
        assert r.exit_code == 0, r.output
    return out


def test_score_without_gt_shows_what_the_temporal_method_buys(real, tmp_path):
    rep = {}
    for m, f in real.items():
        js = tmp_path / f"{m}.json"
        r = runner.invoke(app, ["score", str(f), "--json", str(js)])  # no --gt
        assert r.exit_code == 0, r.output
        assert "bone_cv" in r.output and "jitter" in r.output
        rep[m] = json.loads(js.read_text())["overall"]
    assert rep["sht"]["bone_cv"] < 0.5 * rep["ht"]["bone_cv"]
    assert rep["sht"]["jitter"] < 0.5 * rep["ht"]["jitter"]
    assert rep["sht"]["bone_stable@0.2"] >= rep["ht"]["bone_stable@0.2"]
    # and `ppp check` gates on them
    ok = runner.invoke(app, ["check", str(tmp_path / "sht.json"), "--max-jitter", f"{rep['ht']['jitter']:.6g}"])
    bad = runner.invoke(app, ["check", str(tmp_path / "ht.json"), "--max-jitter", f"{rep['sht']['jitter']:.6g}"])
    assert ok.exit_code == 0, ok.output
    assert bad.exit_code == 3, bad.output
