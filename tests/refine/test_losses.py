"""Loss terms: golden values, and the torch joint angles / GMM densities match the numpy prior."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ppp_toolkit.priors.angles import angle_features, joint_angles  # noqa: E402
from ppp_toolkit.priors.bundle import load_prior  # noqa: E402
from ppp_toolkit.priors.gmm import AngleGMM  # noqa: E402
from ppp_toolkit.refine.geometry import TorchRig  # noqa: E402
from ppp_toolkit.refine.losses import (  # noqa: E402
    AngleFeatures,
    LossWeights,
    TorchGMMs,
    bone_length_loss,
    heatmap_loss,
    joint_angle_loss,
    reprojection_loss,
    total_loss,
)


def test_angle_features_match_numpy_on_real_motion(bench01):
    pred, _ = bench01
    X = pred.joints3d_gt
    rng = np.random.default_rng(0)
    for Xi in (X, X + rng.normal(0, 30, X.shape)):  # real poses and noisy ones
        ref = angle_features(joint_angles(Xi, pred.skeleton))
        got = AngleFeatures(pred.skeleton)(torch.tensor(Xi)).numpy()
        # 1e-7: at a degenerate angle (a bone along the polar axis) sin θ = sqrt(tiny) turns
        # 1e-16 of rounding into ~1.5e-8 (seen on one of 1296 features)
        np.testing.assert_allclose(got, ref, atol=1e-7)


def test_angle_features_gradcheck(bench01):
    pred, _ = bench01
    X = torch.tensor(pred.joints3d_gt[:3], requires_grad=True)
    assert torch.autograd.gradcheck(AngleFeatures(pred.skeleton), (X,), eps=1e-6, atol=1e-6)


def test_gmm_log_density_matches_the_prior(bench01):
    pred, _ = bench01
    prior = load_prior(None)
    g = TorchGMMs.from_prior(prior, pred.skeleton)
    ang = joint_angles(pred.joints3d_gt, pred.skeleton)
    lp = g.log_prob(torch.tensor(angle_features(ang))).numpy()
    for k, a in enumerate(pred.skeleton.angle_joints):
        ref = AngleGMM.from_arrays(prior.section("gmm")[a.name]).score_samples(ang[:, k])
        np.testing.assert_allclose(lp[:, k], ref, atol=1e-9)
    assert g.border.shape == (len(pred.skeleton.angle_joints),)


def test_joint_angle_loss_sigmoid_form():
    # one joint, one unit Gaussian at the origin; border a = log p at |x| = 1
    g = TorchGMMs([np.ones(1)], [np.zeros((1, 3))], [np.eye(3)[None]], [-1.5 * np.log(2 * np.pi) - 0.5])

    class F:
        def __call__(self, X):
            return X[:, None, :]

    x = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [0.0, 0.0, 3.0]], dtype=torch.float64)
    # gap = a - log p = (|x|^2 - 1) / 2  -> sigmoid(0) = 0.5, sigmoid(-0.5), sigmoid(4)
    expect = (0.5 + 1 / (1 + np.exp(0.5)) + 1 / (1 + np.exp(-4.0))) / 3
    assert float(joint_angle_loss(x, F(), g)) == pytest.approx(expect, rel=1e-12)
    assert float(joint_angle_loss(x, F(), g, form="hinge")) == pytest.approx(4.0 / 3, rel=1e-12)


def test_heatmap_loss_golden():
    t = torch.zeros(1, 2, 4, 4)
    t[0, 0, 1, 1] = 1.0
    t[0, 1, 2, 2] = 2.0
    vis = torch.tensor([[True, True]])
    assert float(heatmap_loss(torch.zeros_like(t), t, vis)) == pytest.approx(1.0)
    assert float(heatmap_loss(t, t, vis)) == 0.0
    half = t.clone()
    half[0, 1] = 0.0  # joint 1 all wrong, joint 0 perfect
    assert float(heatmap_loss(half, t, vis)) == pytest.approx(0.5)
    assert float(heatmap_loss(half, t, torch.tensor([[True, False]]))) == 0.0


def test_reprojection_and_bone_losses(bench01):
    pred, _ = bench01
    rig = TorchRig.from_rig(pred.rig.in_units("mm"), torch.float64)
    X = torch.tensor(pred.joints3d_gt[:4])
    gt2 = torch.tensor(pred.keypoints2d_gt[:4])
    cell = torch.full(gt2.shape[:2], 10.0, dtype=torch.float64)
    assert float(reprojection_loss(X, gt2, rig, cell)) < 1e-5
    # shifting every GT pixel by (3, 4) px = 5 px = 0.5 cells
    assert float(reprojection_loss(X, gt2 + torch.tensor([3.0, 4.0], dtype=torch.float64), rig, cell)) == pytest.approx(
        0.5, rel=1e-6
    )
    from ppp_toolkit.refine.losses import bone_lengths

    ref = bone_lengths(X, pred.skeleton)
    root = X[:, :1]
    assert float(bone_length_loss(root + 1.1 * (X - root), ref, pred.skeleton)) == pytest.approx(0.1, rel=1e-6)


def test_total_loss_weights():
    t = torch.zeros(1, 1, 4, 4)
    t[0, 0, 1, 1] = 1.0
    w = LossWeights(mse=2.0)
    loss, terms = total_loss(w, fused=torch.zeros_like(t), target=t, visible=torch.tensor([[True]]))
    assert float(loss) == pytest.approx(2.0) and terms == {"mse": pytest.approx(1.0)}
    assert (LossWeights().pj, LossWeights().bl, LossWeights().ja) == (0.1, 0.01, 0.01)  # the paper's
