"""The torch HT layer reproduces ``triangulate(method="ht")`` to 1e-6 mm and is differentiable."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ppp_toolkit.priors.bundle import load_prior  # noqa: E402
from ppp_toolkit.refine.geometry import TorchRig  # noqa: E402
from ppp_toolkit.refine.ht_layer import HTLayer, canonical_rotations, numpy_equivalent  # noqa: E402
from ppp_toolkit.triangulation import triangulate  # noqa: E402


@pytest.fixture(scope="module")
def prior():
    return load_prior(None)


def _layer(prior, sk, lambdas=None, **kw):
    pcas = {s: (prior.hop(s).mean, prior.hop(s).components) for s in prior.hops}
    return HTLayer(sk, pcas, lambdas or prior.lambdas, up=(0, 0, 1), mean_pose=prior.hop(0, 0).mean, **kw).double()


@pytest.mark.parametrize("robust", [False, True])
@pytest.mark.parametrize("rooting", ["self", "at"])
@pytest.mark.parametrize("normalization", ["angle", "metric"])
def test_matches_numpy_ht_on_real_motion(bench03, prior, robust, rooting, normalization, monkeypatch):

    pred, _ = bench03  # CMU subject 03, hard detector errors (outliers, swaps, misses)
    # irls_cg_steps=0: the intermediate IRLS solves exact as well, as the layer's
    res = triangulate(
        pred,
        "ht",
        prior=prior,
        robust=robust,
        rooting=rooting,
        normalization=normalization,
        up=(0, 0, 1),
        irls_cg_steps=0,
        **numpy_equivalent(),
    )
    ht = _layer(prior, pred.skeleton, rooting=rooting, normalization=normalization, robust=robust)
    tr = TorchRig.from_rig(pred.rig.in_units("mm"), torch.float64)
    Y = ht(torch.tensor(pred.keypoints2d), torch.tensor(pred.confidence), tr).detach().numpy()
    assert np.isfinite(res.poses).all()
    assert np.abs(Y - res.poses).max() < 1e-6


def test_small_lambda_is_at(bench03, prior):
    pred, _ = bench03
    at = triangulate(pred, "at", robust=False)
    ht = _layer(prior, pred.skeleton, {s: 1e-12 for s in prior.hops}, robust=False)
    tr = TorchRig.from_rig(pred.rig.in_units("mm"), torch.float64)
    Y, X = ht(torch.tensor(pred.keypoints2d), torch.tensor(pred.confidence), tr, return_at=True)
    ok = np.isfinite(at.poses)
    assert np.abs(X.detach().numpy()[ok] - at.poses[ok]).max() < 1e-6
    assert np.abs(Y.detach().numpy()[ok] - at.poses[ok]).max() < 1e-2


def test_gradcheck(bench03, prior):
    pred, _ = bench03
    ht = _layer(prior, pred.skeleton)
    tr = TorchRig.from_rig(pred.rig.in_units("mm"), torch.float64)
    uv = torch.tensor(pred.keypoints2d[:2]).nan_to_num(500.0).requires_grad_()
    c = torch.tensor(pred.confidence[:2]).clamp_min(0.05).requires_grad_()
    assert torch.autograd.gradcheck(lambda u, w: ht(u, w, tr), (uv, c), eps=1e-6, atol=1e-5, rtol=1e-3, fast_mode=True)
    from torch.func import functional_call

    def f(ll, kp):
        return functional_call(ht, {"log_lambda": ll, "log_conf_power": kp}, (uv.detach(), c.detach(), tr))

    ll = ht.log_lambda.detach().clone().requires_grad_()
    kp = ht.log_conf_power.detach().clone().requires_grad_()
    assert torch.autograd.gradcheck(f, (ll, kp), eps=1e-6, atol=1e-5, rtol=1e-3)


def test_lambdas_positive_and_learnable(prior):
    from ppp_toolkit.skeleton import load_skeleton

    ht = _layer(prior, load_skeleton("h36m17"))
    assert ht.log_lambda.requires_grad
    with torch.no_grad():
        ht.log_lambda.fill_(-50.0)
    assert all(v > 0 for v in ht.lambdas.values())


def test_canonical_rotations_match_numpy(bench03):
    from ppp_toolkit.priors.canonical import canonical_rotations as np_rot

    pred, _ = bench03
    X = pred.joints3d_gt
    R = canonical_rotations(torch.tensor(X), pred.skeleton, (0, 0, 1)).numpy()
    np.testing.assert_allclose(R, np_rot(X, pred.skeleton), atol=1e-12)


def test_rigid_motion_equivariance(bench03, prior):
    """Rotating the world about up and translating it moves the HT output the same way."""
    from dataclasses import replace

    from ppp_toolkit.cameras import Rig

    pred, _ = bench03
    a = 0.7
    Rw = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    tw = np.array([300.0, -500.0, 20.0])
    rig = pred.rig.in_units("mm")
    # X' = Rw X + tw  =>  x_cam = R Rw^T (X' - tw) + t
    cams = [replace(c, R=c.R @ Rw.T, t=c.t - c.R @ Rw.T @ tw, rvec=None) for c in rig.cameras]
    rig2 = Rig(tuple(cams), "mm")
    ht = _layer(prior, pred.skeleton)
    kp, cf = torch.tensor(pred.keypoints2d[:8]), torch.tensor(pred.confidence[:8])
    Y1 = ht(kp, cf, TorchRig.from_rig(rig, torch.float64)).detach().numpy()
    Y2 = ht(kp, cf, TorchRig.from_rig(rig2, torch.float64)).detach().numpy()
    np.testing.assert_allclose(Y2, Y1 @ Rw.T + tw, atol=1e-6)


def test_robust_close_to_numpy_defaults(bench03, prior):
    """With triangulate's own (approximate, a few CG steps) intermediate IRLS solves the IRLS
    weights differ slightly: a fraction of a millimetre typically."""
    pred, _ = bench03
    res = triangulate(pred, "ht", prior=prior, up=(0, 0, 1), **numpy_equivalent())
    ht = _layer(prior, pred.skeleton)
    tr = TorchRig.from_rig(pred.rig.in_units("mm"), torch.float64)
    Y = ht(torch.tensor(pred.keypoints2d), torch.tensor(pred.confidence), tr).detach().numpy()
    d = np.linalg.norm(Y - res.poses, axis=-1)
    assert np.median(d) < 0.5 and d.mean() < 2.0
