"""Held-out-camera reprojection (ppp_toolkit.validate): exact scenes, a golden offset, invariances."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.cameras import Rig
from ppp_toolkit.errors import DataError, InputError
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.validate import held_out_reprojection, parse_method_spec, parse_method_specs
from tests.triangulation.tri_synth import distorted_ring, make_prior, place, predictions, subspace_poses

ALL = ("lt", "at", "at:robust", "ht", "ht:plain")
# the reference implementation (no kernel compilation in unit tests) and the paper's prior
# (no PPCA penalty inside the subspace, no self-calibration): the synthetic poses lie in the
# prior's subspace, so HT is exact and the golden values below hold for every method
KW = {"backend": "numpy", "ppca_beta": 0.0, "adapt": False}


@pytest.fixture(scope="module")
def scene():
    """Noise-free predictions of poses in the prior's subspace through a distorted 4-camera
    ring (so every method, HT included, recovers the joints exactly), and the prior."""
    sk = load_skeleton("h36m17")
    train, _ = subspace_poses(sk, 400, rank=6, seed=1)
    prior = make_prior(sk, train, {0: 8, 1: 8, 2: 8}, {0: 0.05, 1: 0.02, 2: 0.02})
    gt_c, _ = subspace_poses(sk, 24, rank=6, seed=1, coef_seed=7)
    X = place(gt_c, seed=2)
    return predictions(X, distorted_ring(), sk, seed=3), prior


def test_noise_free_error_is_zero_for_every_method(scene):
    p, prior = scene
    r = held_out_reprojection(p, methods=ALL, prior=prior, **KW)
    V, F, J = r.shape
    assert (V, F, J) == (4, 24, 17) and r.methods == list(ALL)
    assert r.camera_names == p.rig.names
    for m in ALL:
        e = r.errors[m]
        assert e.shape == (V, F, J)
        assert np.isfinite(e).all(), m  # every detection is used, every joint triangulated
        assert np.nanmax(e) < 1e-3, (m, np.nanmax(e))
        assert r.overall()[m]["n"] == V * F * J
    assert r.triangulated()["ht"] == {"joints": V * F * J, "nan": 0, "filled": 0}


def test_noise_free_default_ht_is_close(scene):
    """With the default prior (PPCA penalty, self-calibrated mean) HT is no longer exact on
    noise-free input, but within a pixel."""
    p, prior = scene
    r = held_out_reprojection(p, methods=("ht",), prior=prior, backend="numpy")
    assert np.nanmax(r.errors["ht"]) < 1.0


def test_golden_offset_on_one_camera(scene):
    """Camera 1's detections shifted by (3, 4) px: its held-out error is exactly 5 px."""
    p, prior = scene
    kp = p.keypoints2d.copy()
    kp[:, 1] += np.array([3.0, 4.0])
    q = replace(p, keypoints2d=kp)
    r = held_out_reprojection(q, methods=ALL, prior=prior, **KW)
    for m in ALL:
        np.testing.assert_allclose(r.errors[m][1], 5.0, atol=1e-3, err_msg=m)
        row = r.per_camera()[m][1]
        assert row["camera"] == p.rig.names[1] and row["n"] == 24 * 17
        assert row["mean_px"] == pytest.approx(5.0, abs=1e-3) and row["median_px"] == pytest.approx(5.0, abs=1e-3)
    # the other cameras are triangulated from the shifted camera: not exact any more
    assert np.nanmean(r.errors["at"][[0, 2, 3]]) > 0.1


def test_tables_rows_and_json(scene):
    p, prior = scene
    rng = np.random.default_rng(0)
    kp = p.keypoints2d + rng.normal(0, 2.0, p.keypoints2d.shape)
    conf = p.confidence.copy()
    kp[0, 2, 5] = np.nan  # a missing detection of camera 2: not a reference point
    conf[0, 2, 5] = 0.0
    conf[1, 0, 3] = 0.0  # confidence 0: not a reference point
    conf[2, 3, 4] = 0.55  # below the --min-confidence used below
    q = replace(p, keypoints2d=kp, confidence=conf)
    r = held_out_reprojection(q, methods=("at", "ht"), prior=prior, min_confidence=0.6, **KW)
    V, F, J = r.shape
    n_low = int(((q.confidence > 0) & (q.confidence < 0.6)).sum())
    assert n_low > 0 and r.detected.sum() == V * F * J - n_low - 2  # - the NaN one and the confidence-0 one
    assert not r.detected[2, 0, 5] and not r.detected[0, 1, 3] and not r.detected[3, 2, 4]
    for m in r.methods:
        e = r.errors[m]
        assert np.isnan(e[2, 0, 5]) and np.isnan(e[0, 1, 3]) and np.isnan(e[3, 2, 4])
        ov = r.overall()[m]
        assert ov["n"] == int(np.isfinite(e).sum()) == int(r.detected.sum())
        assert ov["mean_px"] == pytest.approx(float(np.nanmean(e)))
        assert ov["median_px"] == pytest.approx(float(np.nanmedian(e)))
        cam = r.per_camera()[m]
        assert [c["n"] for c in cam] == [int(np.isfinite(e[v]).sum()) for v in range(V)]
        assert cam[2]["mean_px"] == pytest.approx(float(np.nanmean(e[2])))
        jt = r.per_joint()[m]
        assert [x["joint"] for x in jt] == list(p.skeleton.joint_names)
        assert jt[5]["median_px"] == pytest.approx(float(np.nanmedian(e[..., 5])))
    rows = r.rows()
    assert len(rows) == 2 * (V * J + V + J + 1)
    last = [x for x in rows if x["method"] == "ht"][-1]
    assert last["camera"] == last["joint"] == "COMBINED" and last["n"] == r.overall()["ht"]["n"]
    d = r.to_dict()
    json.dumps(d, allow_nan=False)
    assert d["units"] == "px" and d["cameras"] == p.rig.names and d["methods"] == ["at", "ht"]
    assert d["params"]["min_confidence"] == 0.6 and d["params"]["methods"]["ht"]["robust"] is True
    assert d["best"]["method"] in ("at", "ht") and d["best"]["basis"] == "common"


def test_filled_and_nan_joints_are_reported(scene):
    """min_views 3 of the 3 cameras left: a joint that one of them misses is NaN for AT, filled for HT."""
    p, prior = scene
    kp = p.keypoints2d.copy()
    conf = p.confidence.copy()
    kp[:5, 0, 13] = np.nan  # camera 0 misses l_wrist in frames 0-4
    conf[:5, 0, 13] = 0.0
    q = replace(p, keypoints2d=kp, confidence=conf)
    r = held_out_reprojection(q, methods=("at", "ht"), prior=prior, min_views=3, **KW)
    tri = r.triangulated()
    # held out 1, 2 or 3: camera 0 is among the 3 left -> l_wrist has 2 views in frames 0-4
    assert tri["at"]["nan"] == 3 * 5 and tri["at"]["filled"] == 0
    assert tri["ht"]["nan"] == 0 and tri["ht"]["filled"] == 3 * 5
    assert r.overall()["ht"]["filled"] == 3 * 5  # the held-out cameras see the wrist: evaluated
    assert r.overall()["at"]["n"] == r.overall()["ht"]["n"] - 15
    com = r.common()
    assert com["n"] == r.overall()["at"]["n"]
    assert com["overall"]["at"]["mean_px"] == pytest.approx(r.overall()["at"]["mean_px"])


def _moved(p, R, s):
    """The same scene after the world motion X' = R X + s (pixels unchanged)."""
    rig = p.rig
    cams = tuple(replace(c, R=c.R @ R.T, t=c.t - c.R @ R.T @ s, rvec=None) for c in rig.cameras)
    return replace(p, rig=Rig(cams, rig.units), joints3d_gt=None)


def test_rigid_motion_leaves_errors_unchanged(scene):
    p, prior = scene
    rng = np.random.default_rng(4)
    q = replace(p, keypoints2d=p.keypoints2d + rng.normal(0, 3.0, p.keypoints2d.shape))
    base = held_out_reprojection(q, methods=ALL, prior=prior, **KW)
    # a yaw about the world up (the rig's up stays +z for HT) and a shift: every method
    a = 0.9
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    moved = held_out_reprojection(_moved(q, Rz, np.array([800.0, -300.0, 40.0])), methods=ALL, prior=prior, **KW)
    for m in ALL:
        np.testing.assert_allclose(moved.errors[m], base.errors[m], atol=1e-4, err_msg=m)
    # any rotation for the methods without a prior
    Q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    moved = held_out_reprojection(_moved(q, Q, rng.normal(0, 2000, 3)), methods=("lt", "at", "at:robust"), **KW)
    for m in ("lt", "at", "at:robust"):
        np.testing.assert_allclose(moved.errors[m], base.errors[m], atol=1e-6, err_msg=m)


def test_metres_rig_gives_the_same_pixels(scene):
    p, prior = scene
    q = replace(p, rig=p.rig.in_units("m"))
    a = held_out_reprojection(p, methods=("at",), **KW)
    b = held_out_reprojection(q, methods=("at",), **KW)
    np.testing.assert_allclose(b.errors["at"], a.errors["at"], atol=1e-9)


# ---------------------------------------------------------------------------- bad input
def test_two_cameras_is_an_error(scene):
    p, _ = scene
    q = replace(p, keypoints2d=p.keypoints2d[:, :2], confidence=p.confidence[:, :2], rig=p.rig.select([0, 1]))
    with pytest.raises(InputError, match=r"at least 3 cameras .*got V = 2"):
        held_out_reprojection(q, methods=("at",))


def test_bad_arguments(scene):
    p, prior = scene
    with pytest.raises(InputError, match="min_views: 4 exceeds the V - 1 = 3"):
        held_out_reprojection(p, methods=("at",), min_views=4)
    with pytest.raises(InputError, match="robust: set by the method specs"):
        held_out_reprojection(p, methods=("at",), robust=True)
    with pytest.raises(InputError, match="min_confidence"):
        held_out_reprojection(p, methods=("at",), min_confidence=1.5)
    empty = replace(p, keypoints2d=np.full_like(p.keypoints2d, np.nan), confidence=np.zeros_like(p.confidence))
    with pytest.raises(DataError, match="no held-out point"):
        held_out_reprojection(empty, methods=("at",), **KW)


def test_method_specs():
    assert parse_method_spec("at").label == "at" and parse_method_spec("at").robust is False
    assert parse_method_spec("AT:plain").label == "at"
    assert parse_method_spec("at:robust") == parse_method_spec("at:robust")
    assert parse_method_spec("at:robust").robust is True and parse_method_spec("at:robust").label == "at:robust"
    assert parse_method_spec("ht").robust is True and parse_method_spec("ht:robust").label == "ht"
    assert parse_method_spec("ht:plain").label == "ht:plain" and parse_method_spec("lt").robust is None
    for bad in ("dlt", "at:fast", "at-robust", ""):
        with pytest.raises(InputError, match="NAME"):
            parse_method_spec(bad)
    with pytest.raises(InputError, match="lt has no robust variant"):
        parse_method_spec("lt:robust")
    with pytest.raises(InputError, match="same method"):
        parse_method_specs(["at", "at:plain"])
    with pytest.raises(InputError, match="at least one"):
        parse_method_specs([])
