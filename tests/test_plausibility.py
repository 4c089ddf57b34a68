"""Issue 13: extreme values caught at the readers, real-world quirks accepted, useless input refused."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.formats import Poses, Predictions, read_poses, read_predictions, write_poses, write_predictions
from ppp_toolkit.io.store import read_arrays, write_arrays
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.testing import standing_pose
from ppp_toolkit.triangulation import TriangulationConfig, triangulate
from ppp_toolkit.types import CONFIDENCE_CLIP_MAX, WORLD_BOUND_MM
from tests.io.test_formats import ring_rig

F = 8


@pytest.fixture(scope="module")
def sk():
    return load_skeleton("h36m17")


def _walk(sk, F=F):
    X = np.repeat(standing_pose(sk), F, 0)
    X[:, :, 0] += np.linspace(0, 200, F)[:, None]
    return X


def _preds(sk, conf=None, rig=None):
    rig = rig or ring_rig(4)
    X = _walk(sk)
    kp = rig.project(X)
    c = np.full(kp.shape[:3], 0.9) if conf is None else conf
    return Predictions(kp, c, rig, sk, joints3d_gt=X)


# ---------------------------------------------------------------------- confidences slightly above 1
def test_openpose_like_confidence_above_one_is_clipped_and_counted(sk, tmp_path):
    p = _preds(sk)
    write_predictions(tmp_path / "p.npz", p)
    d = dict(read_arrays(tmp_path / "p.npz"))
    d["confidence"] = d["confidence"].copy()
    d["confidence"][0, 0, 3] = 1.04  # a real OpenPose heatmap peak
    d["confidence"][2, 1, 5] = 1.0001
    write_arrays(tmp_path / "q.npz", d)
    q = read_predictions(tmp_path / "q.npz")
    assert q.confidence.max() == 1.0
    assert q.meta["confidence_clipped"] == 2
    r = triangulate(q, method="at")
    assert r.summary["confidence_clipped"] == 2
    # beyond the bound: refused, with the bound in the message
    d["confidence"][0, 0, 3] = CONFIDENCE_CLIP_MAX + 0.05
    write_arrays(tmp_path / "r.npz", d)
    with pytest.raises(InputError, match=r"r\.npz: key 'confidence'.*1\.1 is accepted"):
        read_predictions(tmp_path / "r.npz")


def test_valid_confidences_unchanged(sk, tmp_path):
    p = _preds(sk)
    write_predictions(tmp_path / "p.npz", p)
    q = read_predictions(tmp_path / "p.npz")
    assert "confidence_clipped" not in q.meta
    assert np.array_equal(q.confidence, np.full(q.confidence.shape, 0.9))


# ---------------------------------------------------------------------- world coordinates
def test_poses_beyond_world_bound_refused_with_frame_and_joint(sk, tmp_path):
    X = _walk(sk)
    write_poses(tmp_path / "ok.npz", Poses(X, sk))
    assert np.array_equal(read_poses(tmp_path / "ok.npz").joints3d, X)
    X[3, 7] = [1e30, 0, 0]
    write_arrays(tmp_path / "bad.npz", {**dict(read_arrays(tmp_path / "ok.npz")), "joints3d": X})
    with pytest.raises(InputError, match=r"bad\.npz: key 'joints3d': frame 3, joint 7 \(\w+\).*bound 100000 mm"):
        read_poses(tmp_path / "bad.npz")
    # metres: the bound is on the millimetre value
    Xm = _walk(sk) / 1000.0
    Xm[1, 0] = [0, 0, 1.5 * WORLD_BOUND_MM / 1000]
    write_arrays(tmp_path / "m.npz", {**dict(read_arrays(tmp_path / "ok.npz")), "joints3d": Xm, "units": "m"})
    with pytest.raises(InputError, match=r"frame 1, joint 0"):
        read_poses(tmp_path / "m.npz")


def test_predictions_ground_truth_beyond_bound_refused(sk, tmp_path):
    p = _preds(sk)
    p.joints3d_gt[2, 4] = [0, -3e5, 0]
    write_predictions(tmp_path / "p.npz", p)
    with pytest.raises(InputError, match=r"key 'joints3d_gt': frame 2, joint 4"):
        read_predictions(tmp_path / "p.npz")


# ---------------------------------------------------------------------- detections far outside the image
def test_far_outside_detections_are_missing_and_counted(sk):
    p = _preds(sk)
    ref = triangulate(p, method="at")
    kp = p.keypoints2d.copy()
    kp[1, 2, 4] = [1e30, 5.0]
    kp[5, 0, 9] = [-20000.0, 100.0]  # 20 image widths left of the image
    q = Predictions(kp, p.confidence, p.rig, sk)
    r = triangulate(q, method="at")
    assert r.summary["far_outside_image_points"] == 2
    assert any("outside their image" in w for w in r.summary["warnings"])
    assert np.nanmax(np.abs(r.poses - ref.poses)) < 1.0  # the other views still give the joint
    assert "far_outside_image_points" not in ref.summary and ref.summary["warnings"] == []


# ---------------------------------------------------------------------- a rig that does not match
def test_rig_mismatch_warns_with_the_median_error(sk):
    p = _preds(sk)
    from ppp_toolkit.cameras import Camera, Rig, rodrigues_to_matrix

    cams = []  # the same cameras, each rolled and panned differently: another calibration
    for i, c in enumerate(ring_rig(4).cameras):
        d = rodrigues_to_matrix([0.0, 0.25 * (-1) ** i, 0.6 * i])
        cams.append(Camera(c.K, d @ c.R, d @ c.t, c.dist, c.image_size, c.name))
    q = Predictions(p.keypoints2d, p.confidence, Rig(tuple(cams), "mm"), sk)
    r = triangulate(q, method="at")
    assert r.summary["median_reproj_px_at_f1150"] > 100
    assert any("rig does not seem to match" in w for w in r.summary["warnings"])
    ok = triangulate(p, method="at")
    assert ok.summary["median_reproj_px_at_f1150"] < 1 and ok.summary["warnings"] == []


# ---------------------------------------------------------------------- λ, D, hops
@pytest.mark.parametrize(
    "opts,msg",
    [
        (dict(lambdas=[1e30, 1e30, 1e30]), r"lambdas: value 1: expected a finite value in \[0, 10000\]"),
        (dict(lambdas=[0.3, -1, 0]), r"lambdas: value 2.*\[0, 10000\]"),
        (dict(dims=[0, 0, 0]), r"dims: expected positive integers"),
        (dict(hops=[-1]), r"hops: expected integers >= 0"),
        (dict(method="at", lambdas=[0.3]), r"lambdas: method 'at' uses no prior"),
        (dict(method="lt", dims=[5]), r"dims: method 'lt' uses no prior"),
        (dict(method="at", hops=[0], lambdas=[0.3]), r"lambdas, hops: method 'at' uses no prior"),
        (dict(robust_scale=5.0), r"robust_scale: expected a number in \(0, 1\]"),
    ],
)
def test_config_ranges(opts, msg):
    with pytest.raises(InputError, match=msg):
        TriangulationConfig(**opts)


def test_config_valid_values_accepted():
    TriangulationConfig(lambdas=[0.3, 0, 1e4], dims=[1, 2, 3], hops=[0, 1, 2])
    TriangulationConfig(method="at")


# ---------------------------------------------------------------------- fit-prior input
def test_fit_prior_refuses_far_joint(sk):
    from ppp_toolkit.priors.fit import fit_prior

    X = _walk(sk, 40)
    X[17, 3] = [0, 0, 1e30]
    with pytest.raises(InputError, match=r"poses #1: key 'joints3d': frame 17, joint 3 .*100000 mm"):
        fit_prior([X], sk, extra_accumulators=[])


# ---------------------------------------------------------------------- simulate
def test_simulate_refuses_negative_seed_and_all_nan(sk):
    from ppp_toolkit.simulate import simulate_predictions

    P = Poses(_walk(sk), sk)
    with pytest.raises(InputError, match=r"seed: expected an integer in \[0, 2\*\*63 - 1\], got -1"):
        simulate_predictions(P, ring_rig(4), seed=-1)
    N = Poses(np.full((5, sk.n_joints, 3), np.nan), sk)
    with pytest.raises(InputError, match=r"all 5 frames are NaN"):
        simulate_predictions(N, ring_rig(4))


# ---------------------------------------------------------------------- make-heatmaps
@pytest.mark.parametrize(
    "kw,msg",
    [
        (dict(sigma=0), r"sigma: expected a finite value > 0, got 0"),
        (dict(sigma=-1.0), r"sigma: expected a finite value > 0"),
        (dict(margin=-1.0), r"margin: expected a finite value >= 0"),
        (dict(feature_noise=-1.0), r"feature_noise: expected a finite value >= 0"),
        (dict(channels=-1), r"channels: expected an integer in \[0, 4096\]"),
        (dict(size=20000), r"size: expected an integer in \[8, 1024\].*GiB per frame and view"),
        (dict(size=4), r"size: expected an integer in \[8, 1024\]"),
    ],
)
def test_render_params_ranges(kw, msg):
    from ppp_toolkit.refine.data import RenderParams

    with pytest.raises(InputError, match=msg):
        RenderParams(**kw)


def test_render_memory_and_seed(sk):
    from ppp_toolkit.refine.data import RenderParams, render_benchmark

    p = _preds(sk)
    p.keypoints2d_gt = p.keypoints2d.copy()
    with pytest.raises(InputError, match=r"seed: expected an integer"):
        render_benchmark(p, RenderParams(size=8, channels=0), seed=-1)
    big = Predictions(np.zeros((4000, 4, 17, 2)), np.ones((4000, 4, 17)), p.rig, sk)
    big.keypoints2d_gt = big.keypoints2d
    with pytest.raises(InputError, match=r"would need .* GiB \(limit 32 GiB\)"):
        render_benchmark(big, RenderParams(size=1024), seed=0)


# ---------------------------------------------------------------------- score / reports
def test_score_refuses_all_nan_ground_truth(sk):
    from ppp_toolkit.errors import DataError
    from ppp_toolkit.metrics.scoring import evaluate

    X = _walk(sk, 90)
    with pytest.raises(DataError, match=r"0 of 90 frames have ground truth.*nothing scored"):
        evaluate(X, sk, gt=np.full_like(X, np.nan))
    G = np.full_like(X, np.nan)
    G[3] = X[3]
    evaluate(X, sk, gt=G)  # one frame is enough


def test_report_fields_type_checked(tmp_path):
    import json

    from ppp_toolkit.metrics.schema import read_report

    good = {"format": "ppp-report", "format_version": 1, "params": {}, "fields": ["mpjpe"], "overall": {"mpjpe": 19.0}}
    p = tmp_path / "r.json"
    p.write_text(json.dumps(good))
    assert read_report(p)["overall"]["mpjpe"] == 19.0
    bad = dict(good, overall={"mpjpe": "abc", "auc": None})
    p.write_text(json.dumps(bad))
    with pytest.raises(
        InputError, match=r"r\.json: key 'overall\.mpjpe': expected a number or null, got a string 'abc'"
    ):
        read_report(p)
    bad = dict(good, overall={"mpjpe": True})
    p.write_text(json.dumps(bad))
    with pytest.raises(InputError, match=r"key 'overall\.mpjpe'.*a boolean"):
        read_report(p)
    bad = dict(good, groups={"by": "action", "rows": [{"group": "a", "mpjpe": [1]}]})
    p.write_text(json.dumps(bad))
    with pytest.raises(InputError, match=r"key 'groups\.rows\[0\]\.mpjpe'.*a list"):
        read_report(p)


def test_empty_model_file_is_one_line_error(tmp_path):
    pytest.importorskip("torch")
    from ppp_toolkit.refine.train import load_model

    p = tmp_path / "empty.pt"
    p.write_bytes(b"")
    with pytest.raises(InputError, match=r"empty\.pt: not a ppp refine model file"):
        load_model(p)


def test_prior_hop_with_corrupt_mean_refused():
    from ppp_toolkit.priors.bundle import HopPCA

    d = {
        "mean": np.zeros(6),
        "components": np.eye(6)[:2],
        "explained_variance": np.ones(2),
        "explained_variance_ratio": np.full(2, 0.5),
        "total_variance": 2.0,
        "n_samples": 10,
    }
    HopPCA.from_arrays(0, d)
    with pytest.raises(InputError, match=r"hop 0: mean has a value of 1e\+30 mm, beyond the physical bound"):
        HopPCA.from_arrays(0, dict(d, mean=np.array([0, 0, 1e30, 0, 0, 0.0])))
    with pytest.raises(InputError, match=r"hop 0: components has NaN"):
        HopPCA.from_arrays(0, dict(d, components=np.full((2, 6), np.nan)))
