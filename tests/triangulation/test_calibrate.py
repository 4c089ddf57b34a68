"""HT on real detector output: self-calibrated prior mean, PPCA penalty inside the subspace,
data-driven robust scale, confidence normalisation (triangulation/calibrate.py)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.triangulation import calibrate as C
from ppp_toolkit.triangulation import holistic as H
from ppp_toolkit.triangulation import triangulate

from .tri_synth import distorted_ring, place, predictions, subspace_poses

pytestmark = pytest.mark.usefixtures("backend")


# ---------------------------------------------------------------------- pieces by hand
def test_sample_frames_evenly_per_sequence():
    seq = np.array([0] * 10 + [1] * 3 + [0] * 2 + [2] * 1)
    got = C.sample_frames(seq, per_sequence=4)
    # sequence 0 = frames 0..9, 13, 14 (12 frames): positions 0, 3, 6, 9 of them -> 0, 3, 6, 9
    # sequence 1 = frames 10..12 (3 <= 4: all); sequence 2 = frame 15
    assert got.tolist() == [0, 3, 6, 9, 10, 11, 12, 15]
    assert C.sample_frames(np.zeros(0, int)).size == 0


def test_residual_scale_golden():
    # joints seen by 4 views: correction sqrt(8/5); every residual is (3, 4) mrad -> 5 mrad
    rx = np.full((4, 10), 0.003)
    ry = np.full((4, 10), 0.004)
    n = np.full(10, 4)
    used = np.ones((4, 10), bool)
    scale, info = C.residual_scale(rx, ry, n, used, factor=2.0, bounds=(1e-4, 1.0))
    assert info["median_residual"] == pytest.approx(0.005 * np.sqrt(8 / 5))
    assert scale == pytest.approx(2.0 * 0.005 * np.sqrt(8 / 5)) and info["bounded"] is None
    assert info["points"] == 40
    # a 2-view joint absorbs 3 of its 4 rows: x2
    s2, i2 = C.residual_scale(rx[:2], ry[:2], np.full(10, 2), used[:2], factor=1.0, bounds=(1e-4, 1.0))
    assert i2["median_residual"] == pytest.approx(0.010)
    # bounds
    s3, i3 = C.residual_scale(rx, ry, n, used, factor=2.0, bounds=(0.05, 0.1))
    assert s3 == 0.05 and i3["bounded"] == "lower"
    # nothing usable: geometric mean of the bounds
    s4, i4 = C.residual_scale(rx, ry, n, np.zeros_like(used), bounds=(0.01, 0.04))
    assert s4 == pytest.approx(0.02) and i4["points"] == 0


def test_person_means_median_threshold_and_fallback():
    J = 3
    base = np.array([[0, 0, 0], [100, 0, 0], [0, 0, 100.0]])
    rng = np.random.default_rng(0)
    Z = np.tile(np.array([[0, 0, 0], [150, 10, -5], [5, 0, 300.0]]), (40, 1, 1)) + rng.normal(0, 1, (40, J, 3))
    Z[:, 0] = 0
    Z[:3, 1] = 1e6  # a few gross outliers: the median ignores them
    ok = np.ones((40, J), bool)
    ok[:, 2] = np.arange(40) < 10  # joint 2 usable in 10 frames only
    seq = np.array([0] * 35 + [1] * 5)
    means, adapted, from_data = C.person_means(Z, ok, seq, 3, np.array([35, 5, 0]), base, min_frames=20)
    assert adapted.tolist() == [True, False, False]
    np.testing.assert_allclose(means[0, 1], [150, 10, -5], atol=1.0)
    np.testing.assert_array_equal(means[0, 2], base[2])  # too few frames: the base prior's joint
    assert from_data[0].tolist() == [True, True, False]
    np.testing.assert_array_equal(means[1], base)  # a short sequence is not adapted
    np.testing.assert_array_equal(means[2], base)


# ---------------------------------------------------------------------- the model
def test_q_for_the_training_mean_is_the_model_q(scene, skel):
    """Every hop's mean is a linear feature of the same training poses, so the self-calibration
    formula q = P vec(Z̄) reproduces the prior's own q at its own mean (any β)."""
    _, prior, _ = scene
    mu = prior.hop(0, 0).mean.reshape(-1, 3)
    for beta in (0.0, 1.0, 5.0):
        m = H.build_model(skel, {h: prior.hop(h) for h in (0, 1, 2)}, {0: 0.3, 1: 0.1, 2: 0.05}, "self", beta=beta)
        np.testing.assert_allclose(m.q_for(mu), m.q, atol=1e-9 * np.abs(m.q).max())


def test_ppca_penalty_is_inside_the_subspace_only(scene, skel):
    """β adds Σ_k β σ²/e_k (m_k·r)² to hop 0's out-of-subspace penalty |N r|² (no G for hop 0)."""
    _, prior, _ = scene
    h0 = prior.hop(0)
    lam = {0: 1.0}
    m0 = H.build_model(skel, {0: h0}, lam, "self", beta=0.0)
    m1 = H.build_model(skel, {0: h0}, lam, "self", beta=2.0)
    rng = np.random.default_rng(1)
    M = h0.components
    inside = (M.T @ rng.normal(size=M.shape[0])).reshape(-1, 3)
    T = np.eye(skel.n_joints) - np.eye(skel.n_joints)[[skel.root]].repeat(skel.n_joints, 0)
    z = (T @ inside).reshape(-1)
    e0 = z @ m0.P @ z
    e1 = z @ m1.P @ z
    r = M @ z  # its coordinates along the components
    want = 2.0 * h0.noise_variance * np.sum(r * r / h0.explained_variance)
    assert e1 - e0 == pytest.approx(want, rel=1e-6)
    with pytest.raises(InputError, match="ppca_beta"):
        H.build_model(skel, {0: h0}, lam, "self", beta=-1.0)


def test_noise_variance_is_the_mean_discarded_variance(scene):
    _, prior, _ = scene
    full = prior.pca[0]
    t = full.truncated(5)
    ev = full.explained_variance
    rest = ev[5:][ev[5:] > 1e-9 * ev.max()]
    assert t.noise_variance == pytest.approx(rest.mean())


# ---------------------------------------------------------------------- end to end
def _two_people(skel):
    """Two sequences (subjects A and B) of constant, different shapes, 40 frames each."""
    canon, _ = subspace_poses(skel, 2, 6, seed=21)
    rng = np.random.default_rng(4)
    shapes = canon + rng.normal(0, 35, canon.shape)
    shapes -= shapes[:, [skel.root]]
    X = np.concatenate([place(np.repeat(shapes[i][None], 40, 0), seed=30 + i) for i in range(2)])
    p = predictions(X, distorted_ring(), skel, seed=5)
    return replace(p, subject=np.array(["A"] * 40 + ["B"] * 40), action=np.array(["walk"] * 80)), X


def test_each_sequence_gets_its_own_mean(skel, scene):
    _, prior, _ = scene
    p, X = _two_people(skel)
    r = triangulate(p, prior=prior, robust=False)
    sc = r.summary["self_calibration"]
    assert sc["sequences"] == 2 and sc["sequences_adapted"] == 2
    assert [q["sequence"] for q in sc["per_sequence"]] == ["A/walk", "B/walk"]
    assert np.abs(r.poses - X).max() < 1e-5  # each person's own shape: exact
    # one mean for both (labels dropped): neither shape is the mean -> not exact
    one = triangulate(replace(p, subject=None, action=None), prior=prior, robust=False)
    assert one.summary["self_calibration"]["sequences"] == 1 and np.abs(one.poses - X).max() > 1.0


def test_sequences_are_independent(skel, scene):
    """A sequence's poses do not depend on the other sequences in the call (fixed scale)."""
    _, prior, _ = scene
    p, _ = _two_people(skel)
    rng = np.random.default_rng(9)
    p = replace(p, keypoints2d=p.keypoints2d + rng.normal(0, 2.0, p.keypoints2d.shape))
    both = triangulate(p, prior=prior, robust_scale=0.01, up=[0, 0, 1]).poses
    for sl in (slice(0, 40), slice(40, 80)):
        q = replace(
            p,
            keypoints2d=p.keypoints2d[sl],
            confidence=p.confidence[sl],
            joints3d_gt=None,
            subject=p.subject[sl],
            action=p.action[sl],
        )
        alone = triangulate(q, prior=prior, robust_scale=0.01, up=[0, 0, 1]).poses
        # the confidence normalisation is per call: compare with the same gain
        np.testing.assert_allclose(alone, both[sl], atol=0.05)


def test_filled_joints_are_bounded_with_ppca(skel):
    """With a wide subspace (hop 0, D = 40 of 51) a joint no view sees can move almost freely
    inside it under the paper's prior (only leaving the subspace costs); the PPCA penalty
    holds it near the mean."""
    from .tri_synth import make_prior

    train, _ = subspace_poses(skel, 400, rank=6, seed=1)
    train = train + np.random.default_rng(0).normal(0, 30, train.shape)
    prior = make_prior(skel, train, {0: 40, 1: 8, 2: 8}, {0: 0.05, 1: 0.0, 2: 0.0})
    p, X = _two_people(skel)
    kp = p.keypoints2d.copy()
    conf = p.confidence.copy()
    kp[:, :, 13] = np.nan  # l_wrist never seen
    conf[:, :, 13] = 0
    q = replace(p, keypoints2d=kp, confidence=conf)
    err = {}
    for beta in (0.0, 1.0):
        r = triangulate(q, prior=prior, robust=False, ppca_beta=beta, adapt=False, hops=[0], lambdas=[0.05])
        assert r.filled[:, 13].all() and r.summary["dense_fallback_frames"] == 0
        err[beta] = np.linalg.norm(r.poses[:, 13] - X[:, 13], axis=-1).max()
    assert err[0.0] > 200.0 and err[1.0] < 100.0, err  # measured 274 / 59 mm


def test_robust_scale_auto_recorded_and_unit_free(scene):
    p, prior, _ = scene
    rng = np.random.default_rng(2)
    noisy = replace(p, keypoints2d=p.keypoints2d + rng.normal(0, 3.0, p.keypoints2d.shape))
    r = triangulate(noisy, prior=prior)
    rs = r.summary["robust_scale"]
    assert rs["source"] == "data" and r.params["robust_scale_source"] == "data"
    assert C.SCALE_BOUNDS[0] <= rs["value"] <= C.SCALE_BOUNDS[1] and rs["points"] > 0
    # the same scene in metres: the same scale (angular residuals do not depend on the unit)
    r_m = triangulate(replace(noisy, rig=noisy.rig.in_units("m")), prior=prior)
    assert r_m.summary["robust_scale"]["value"] == pytest.approx(rs["value"], rel=1e-9)
    np.testing.assert_allclose(r_m.poses, r.poses, atol=1e-6)
    # a given scale is used as given
    g = triangulate(noisy, prior=prior, robust_scale=0.02)
    assert g.params["robust_scale"] == 0.02 and g.params["robust_scale_source"] == "given"
    for bad in ("fast", -1.0, 0.0, float("nan")):
        with pytest.raises(InputError, match="robust_scale"):
            triangulate(noisy, prior=prior, robust_scale=bad)


def test_confidence_scale_does_not_change_ht(scene):
    """HT's data term is normalised to the reference median c²: a detector whose scores are all
    half as large gets the same poses (AT is invariant anyway)."""
    p, prior, _ = scene
    rng = np.random.default_rng(3)
    noisy = replace(p, keypoints2d=p.keypoints2d + rng.normal(0, 3.0, p.keypoints2d.shape))
    a = triangulate(noisy, prior=prior, robust_scale=0.01)
    b = triangulate(replace(noisy, confidence=noisy.confidence * 0.5), prior=prior, robust_scale=0.01)
    np.testing.assert_allclose(b.poses, a.poses, atol=1e-6)
    assert b.params["confidence_gain"] == pytest.approx(4 * a.params["confidence_gain"])
