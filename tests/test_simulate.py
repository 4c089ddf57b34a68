"""Detector-error model: exactness of `clean`, determinism, measured error statistics."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.cameras import Camera, Rig
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.calibration import read_rig
from ppp_toolkit.simulate import (
    ERR_CONFIDENT,
    ERR_MISSED,
    ERR_OUTLIER,
    ERR_OUTSIDE,
    ERR_SWAP_BODY,
    ERR_SWAP_LIMB,
    NoiseModel,
    estimate_rig_up,
    limb_groups,
    load_noise_model,
    look_at_point,
    simulate_predictions,
    synthetic_walk,
)
from ppp_toolkit.skeleton import load_skeleton


@pytest.fixture(scope="module")
def h36m_rig(data):
    return read_rig(data / "cameras" / "h36m-camera-parameters.json", "S9")


@pytest.fixture(scope="module")
def walk():
    return synthetic_walk(300, seed=3)


@pytest.fixture(scope="module")
def typical_run(h36m_rig):
    poses = synthetic_walk(4000, seed=1)
    return simulate_predictions(poses, h36m_rig, "typical", seed=7)


def test_presets_load_and_clean_is_noise_free():
    clean = load_noise_model("clean")
    assert clean.sigma_px == clean.sigma_extremity_px == 0
    assert clean.outlier_rate == clean.miss_rate == clean.swap_limb_rate == clean.swap_body_rate == 0
    assert clean.conf_base == 1 and clean.conf_noise == 0
    typ = load_noise_model("typical")
    assert (typ.outlier_rate, typ.outlier_min_px, typ.outlier_max_px, typ.swap_limb_rate) == (0.05, 30, 150, 0.02)
    assert load_noise_model("hard").sigma_px > typ.sigma_px


def test_limb_groups_h36m():
    sk = load_skeleton("h36m17")
    groups = [sorted(sk.joint_names[a] for a, _ in g) for g in limb_groups(sk)]
    assert sorted(groups) == [["l_ankle", "l_hip", "l_knee"], ["l_elbow", "l_shoulder", "l_wrist"]]


def test_clean_reproduces_exact_projections(walk, h36m_rig):
    p = simulate_predictions(walk, h36m_rig, "clean", seed=0)
    expected = h36m_rig.in_units("mm").project(p.joints3d_gt)
    vis = np.isfinite(p.keypoints2d).all(-1)
    assert vis.mean() > 0.99
    np.testing.assert_array_equal(p.keypoints2d[vis], expected[vis])
    np.testing.assert_array_equal(p.keypoints2d_gt, expected)
    assert np.all(p.confidence[vis] == 1.0) and np.all(p.confidence[~vis] == 0.0)
    # the pose is only moved rigidly (a translation per sequence): bone vectors unchanged
    d = p.joints3d_gt - walk.joints3d
    np.testing.assert_allclose(d, np.broadcast_to(d[:1, :1], d.shape), atol=1e-9)


def test_seed_determinism_bit_for_bit(walk, h36m_rig):
    a = simulate_predictions(walk, h36m_rig, "hard", seed=11)
    b = simulate_predictions(walk, h36m_rig, "hard", seed=11)
    c = simulate_predictions(walk, h36m_rig, "hard", seed=12)
    assert a.keypoints2d.tobytes() == b.keypoints2d.tobytes()
    assert a.confidence.tobytes() == b.confidence.tobytes()
    assert np.array_equal(a.extra["sim_errors"], b.extra["sim_errors"])
    assert a.keypoints2d.tobytes() != c.keypoints2d.tobytes()


def test_typical_statistics_match_parameters(typical_run):
    p = typical_run
    m = load_noise_model("typical")
    f = p.extra["sim_errors"]
    F, V, J = f.shape
    scale = np.array(p.meta["pixel_scale"])
    assert np.allclose(scale, [0.5 * (c.K[0, 0] + c.K[1, 1]) / 1150 for c in p.rig.cameras])
    # rates of the injected errors (binomial sd ~ 4e-4 per point, ~1e-3 per view)
    assert abs(((f & ERR_OUTLIER) != 0).mean() - m.outlier_rate) < 0.003
    assert abs(((f & ERR_MISSED) != 0).mean() - m.miss_rate) < 0.002
    limb_views = ((f & ERR_SWAP_LIMB) != 0).any(-1).mean()
    body_views = ((f & ERR_SWAP_BODY) != 0).any(-1).mean()
    assert abs(body_views - m.swap_body_rate) < 0.002
    assert abs(limb_views - m.swap_limb_rate * (1 - m.swap_body_rate)) < 0.004
    # a limb swap exchanges exactly 3 pairs, a body swap all 6
    n_limb = ((f & ERR_SWAP_LIMB) != 0).sum(-1)
    assert set(np.unique(n_limb)) <= {0, 6}
    # missing = missed | outside, NaN exactly there, confidence 0 there
    missing = np.isnan(p.keypoints2d).any(-1)
    assert np.array_equal(missing, ((f & (ERR_MISSED | ERR_OUTSIDE)) != 0))
    assert np.all(p.confidence[missing] == 0)
    # measured Gaussian std on clean points (no gross error), per coordinate, in reference px
    clean = f == 0
    err = (p.keypoints2d - p.keypoints2d_gt) / scale[None, :, None, None]
    sk = p.skeleton
    ext = np.zeros(J, bool)
    ext[list(sk.extremities)] = True
    std_body = err[clean & ~ext[None, None]].std()
    std_ext = err[clean & ext[None, None]].std()
    assert abs(std_body - m.sigma_px) / m.sigma_px < 0.02
    assert abs(std_ext - m.sigma_extremity_px) / m.sigma_extremity_px < 0.02
    # outlier displacement length: uniform in [30, 150] px (pure outliers, no swap)
    pure = ((f & ERR_OUTLIER) != 0) & ((f & (ERR_SWAP_LIMB | ERR_SWAP_BODY)) == 0) & ~missing
    r = np.linalg.norm(err[pure], axis=-1)
    assert r.min() > 30 - 5 * m.sigma_extremity_px and np.median(r) == pytest.approx(90, abs=8)
    # measured from the points alone: fraction off by > 25 px ~ outliers + swapped joints
    big = (np.linalg.norm(err, axis=-1) > 25)[~missing].mean()
    assert 0.05 < big < 0.05 + 0.03
    # confidences: good points high, gross errors lower but not always low
    gross = ((f & (ERR_OUTLIER | ERR_SWAP_LIMB | ERR_SWAP_BODY)) != 0) & ~missing
    assert p.confidence[clean].mean() > 0.8
    assert p.confidence[gross].mean() < 0.45
    confident = ((f & ERR_CONFIDENT) != 0) & ~missing
    assert abs(confident.sum() / max((gross | (confident)).sum(), 1) - m.confident_error_rate) < 0.03
    assert (p.confidence[gross] > 0.7).mean() > 0.15
    assert p.confidence.min() >= 0 and p.confidence.max() <= 1


def test_points_outside_image_are_missing(h36m_rig):
    walk = synthetic_walk(50, seed=0)
    # move the walker 2.5 m sideways from the look-at point: partly out of some views
    X = walk.joints3d.copy()
    pl = simulate_predictions(walk, h36m_rig, "clean").joints3d_gt
    X = pl + np.array([2500.0, 0, 0])
    moved = replace(walk, joints3d=X)
    p = simulate_predictions(moved, h36m_rig, "clean", center=False)
    gt = p.keypoints2d_gt
    size = np.stack([c.image_size for c in p.rig.cameras])[None, :, None]
    off = (gt[..., 0] < 0) | (gt[..., 0] > size[..., 0]) | (gt[..., 1] < 0) | (gt[..., 1] > size[..., 1])
    assert off.any() and (~off).any()
    assert np.all(np.isnan(p.keypoints2d[off])) and np.all(p.confidence[off] == 0)
    assert np.all((p.extra["sim_errors"][off] & ERR_OUTSIDE) != 0)
    assert np.all(np.isfinite(p.keypoints2d[~off]))


def test_views_select_cameras(walk, h36m_rig):
    full = simulate_predictions(walk, h36m_rig, "clean")
    p = simulate_predictions(walk, h36m_rig, "clean", views=[3, 1])
    assert p.rig.names == [h36m_rig.names[3], h36m_rig.names[1]]
    assert p.keypoints2d.shape[1] == 2
    np.testing.assert_array_equal(p.keypoints2d_gt, full.keypoints2d_gt[:, [3, 1]])
    with pytest.raises(InputError, match="cannot select view 4"):
        simulate_predictions(walk, h36m_rig, "clean", views=[0, 4])
    with pytest.raises(InputError, match="at least 2"):
        simulate_predictions(walk, h36m_rig, "clean", views=[0])


def test_placement_per_sequence_keeps_motion(h36m_rig):
    a = synthetic_walk(100, seed=0, action="a")
    b = synthetic_walk(100, seed=1, action="b")
    both = replace(
        a,
        joints3d=np.concatenate([a.joints3d, b.joints3d + 5000.0 * np.array([1, 0, 0])]),
        subject=np.concatenate([a.subject, b.subject]),
        action=np.concatenate([a.action, b.action]),
        frame_index=np.arange(200),
    )
    p = simulate_predictions(both, h36m_rig, "clean")
    target = np.array(p.meta["placement"]["look_at_mm"])
    assert abs(target[2]) < 1e-9 and np.linalg.norm(target[:2]) < 600  # H36M looks near the origin
    for sl in (slice(0, 100), slice(100, 200)):
        pel = p.joints3d_gt[sl, 0].mean(0)
        np.testing.assert_allclose(pel[:2], target[:2], atol=1e-6)
        d = p.joints3d_gt[sl] - both.joints3d[sl]  # one translation per sequence, height kept
        np.testing.assert_allclose(d, np.broadcast_to(d[0, 0], d.shape), atol=1e-9)
        assert abs(d[0, 0, 2]) < 1e-9
    assert len(p.meta["placement"]["sequences"]) == 2


def test_look_at_point_golden():
    """Two cameras at (±d, 0, h) both aimed at (0, 0, 0): the look-at point is the origin."""
    cams = []
    for x in (-3000.0, 3000.0):
        c = np.array([x, 0.0, 1500.0])
        fwd = -c / np.linalg.norm(c)
        right = np.cross(fwd, [0, 0, 1.0])
        right /= np.linalg.norm(right)
        R = np.stack([right, np.cross(fwd, right), fwd])
        cams.append(Camera(np.diag([1000.0, 1000, 1]), R, -R @ c, image_size=(1000, 1000)))
    rig = Rig(tuple(cams), "mm")
    np.testing.assert_allclose(look_at_point(rig), 0, atol=1e-9)
    np.testing.assert_array_equal(estimate_rig_up(rig), [0, 0, 1])


def test_rotated_world_gives_the_same_images(walk, h36m_rig):
    """A y-up copy of the rig (world rotated by Q): up is estimated as +y, images are identical."""
    Q = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # z -> y
    rig_mm = h36m_rig.in_units("mm")
    rot = Rig(tuple(replace(c, R=c.R @ Q.T, rvec=None) for c in rig_mm.cameras), "mm")
    np.testing.assert_array_equal(estimate_rig_up(rot), [0, 1, 0])
    a = simulate_predictions(walk, rig_mm, "typical", seed=5)
    b = simulate_predictions(walk, rot, "typical", seed=5)
    np.testing.assert_allclose(b.joints3d_gt, a.joints3d_gt @ Q.T, atol=1e-6)
    np.testing.assert_allclose(b.keypoints2d, a.keypoints2d, atol=1e-6)
    assert b.meta["placement"]["up"] == [0.0, 1.0, 0.0]


def test_pixel_scaling_with_focal_length(walk, h36m_rig):
    """Doubling K and the image size doubles every pixel and error; confidences unchanged."""
    rig_mm = h36m_rig.in_units("mm")
    big = Rig(tuple(c.scaled(pixel_scale=2.0) for c in rig_mm.cameras), "mm")
    a = simulate_predictions(walk, rig_mm, "typical", seed=2)
    b = simulate_predictions(walk, big, "typical", seed=2)
    np.testing.assert_allclose(b.keypoints2d, 2 * a.keypoints2d, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(b.confidence, a.confidence, atol=1e-12)
    fixed = replace(load_noise_model("typical"), focal_scaling=False)
    c = simulate_predictions(walk, big, fixed, seed=2)
    clean = c.extra["sim_errors"] == 0
    err = (c.keypoints2d - c.keypoints2d_gt)[clean]
    assert err.std() < 0.7 * (b.keypoints2d - b.keypoints2d_gt)[b.extra["sim_errors"] == 0].std()


def test_rig_units_metres(walk, h36m_rig, data):
    """A rig in metres gives the same pixels; joints3d_gt stays in mm in memory."""
    rig_m = h36m_rig.in_units("m")
    a = simulate_predictions(walk, h36m_rig, "typical", seed=4)
    b = simulate_predictions(walk, rig_m, "typical", seed=4)
    assert b.rig.units == "m"
    np.testing.assert_allclose(b.keypoints2d, a.keypoints2d, atol=1e-6)
    np.testing.assert_allclose(b.joints3d_gt, a.joints3d_gt, atol=1e-6)


def test_pose2sim_rig(walk, data):
    rig = read_rig(data / "pose2sim-demo" / "calibration.toml")
    np.testing.assert_array_equal(estimate_rig_up(rig), [0, 0, 1])
    p = simulate_predictions(walk, rig, "typical", seed=0)
    assert p.keypoints2d.shape == (300, 4, 17, 2)
    assert p.meta["pixel_scale"][0] == pytest.approx(1681.16 / 1150, rel=1e-3)


@pytest.mark.parametrize(
    "content, match",
    [
        ({"outlier_rate": 1.5}, "key 'outlier_rate': expected a probability"),
        ({"sigma_pix": 3}, "unknown key 'sigma_pix'"),
        ({"sigma_px": "3"}, "key 'sigma_px': expected a finite number"),
        ({"sigma_px": -1}, "key 'sigma_px': expected a value >= 0"),
        ({"mark_outside": 1}, "key 'mark_outside': expected true or false"),
        ({"outlier_min_px": 50, "outlier_max_px": 40}, "key 'outlier_max_px'"),
        ({"base": "medium"}, "key 'base'"),
        ({"sigma_joint_px": {"head": -2}}, "key 'sigma_joint_px'"),
        ([1, 2], "expected a JSON object"),
    ],
)
def test_bad_noise_file(tmp_path, content, match):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(content))
    with pytest.raises(InputError, match=match) as e:
        load_noise_model(f)
    assert str(f) in str(e.value)


def test_noise_file_with_base_and_joint_override(tmp_path, walk, h36m_rig):
    f = tmp_path / "mine.json"
    f.write_text(json.dumps({"base": "typical", "outlier_rate": 0.0, "sigma_joint_px": {"head": 9.0}}))
    m = load_noise_model(f)
    assert m.name == "mine" and m.outlier_rate == 0 and m.sigma_px == 3.0
    s = m.sigmas(walk.skeleton)
    assert s[walk.skeleton.index("head")] == 9.0 and s[walk.skeleton.index("l_wrist")] == 6.0
    bad = NoiseModel(sigma_joint_px={"nose": 1.0})
    with pytest.raises(InputError, match="unknown joint 'nose'"):
        simulate_predictions(walk, h36m_rig, bad)
    with pytest.raises(InputError, match="not a preset"):
        load_noise_model(tmp_path / "missing.json")
