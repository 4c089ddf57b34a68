"""Matching layer formulas, bilinear feature sampling, and MVF's fusion bookkeeping."""

from __future__ import annotations

import pytest

torch = pytest.importorskip("torch")

from ppp_toolkit.refine.epipolar import view_pairs  # noqa: E402
from ppp_toolkit.refine.geometry import TorchRig  # noqa: E402
from ppp_toolkit.refine.matching import MatchingLayer, sample_features  # noqa: E402
from ppp_toolkit.refine.mvf import MVF  # noqa: E402


def test_bilinear_sampling_of_a_linear_ramp():
    H, W = 8, 10
    ys, xs = torch.meshgrid(torch.arange(H, dtype=torch.float64), torch.arange(W, dtype=torch.float64), indexing="ij")
    feats = torch.stack([xs, ys, 2 * xs - ys + 3])[None, None]  # (1, 1, 3, H, W), linear in x, y
    xy = torch.tensor([[[[2.25, 3.5], [7.0, 0.0], [4.6, 6.1]]]], dtype=torch.float64)  # (1, 1, 3, 2)
    f = sample_features(feats, xy)[0, 0]
    expect = torch.stack([xy[0, 0, :, 0], xy[0, 0, :, 1], 2 * xy[0, 0, :, 0] - xy[0, 0, :, 1] + 3], -1)
    assert torch.allclose(f, expect, atol=1e-12)


def test_dot_and_fcl_formulas():
    g = torch.Generator().manual_seed(0)
    B, V, C, H, W, J = 2, 3, 5, 4, 6, 2
    F = torch.randn(B, V, C, H, W, generator=g, dtype=torch.float64)
    f = torch.randn(B, V, J, C, generator=g, dtype=torch.float64)
    ref, src = view_pairs(V)
    M = MatchingLayer("dot", C).double()(F, f, ref, src)
    p, b, j, i, k = 2, 1, 1, 2, 5  # pair 2 = reference 1, source 0
    assert (int(ref[p]), int(src[p])) == (1, 0)
    assert float(M[b, p, j, i, k]) == pytest.approx(float(F[b, 1, :, i, k] @ f[b, 0, j]) / C)
    fcl = MatchingLayer("fcl", C).double()
    with torch.no_grad():
        fcl.fc.weight.copy_(torch.randn(1, 2 * C, generator=g, dtype=torch.float64))
        fcl.fc.bias.fill_(0.3)
    with torch.no_grad():
        M2 = fcl(F, f, ref, src)
    x = torch.cat([F[b, 1, :, i, k], f[b, 0, j]])
    assert float(M2[b, p, j, i, k]) == pytest.approx(float((fcl.fc.weight[0] @ x).detach() + 0.3))


def _toy(rig, V=4, J=3, H=24, W=24, C=8, seed=0):
    g = torch.Generator().manual_seed(seed)
    hm = torch.rand(2, V, J, H, W, generator=g) ** 8
    feats = torch.randn(2, V, C, H, W, generator=g)
    crop = torch.tensor([[[250.0, 250.0, 730.0, 730.0]] * V] * 2)
    return hm, feats, crop, TorchRig.from_rig(rig, torch.float32)


def test_untrained_mvf_returns_the_raw_keypoints(rig_s9):
    hm, feats, crop, tr = _toy(rig_s9)
    for views in ("all", "most-conf", "none"):
        for matching in ("dot", "fcl"):
            m = MVF(3, 8, matching, views)
            out = m(hm, feats, crop, tr)
            assert out["fused"].shape == hm.shape and out["pseudo"].shape == hm.shape
            assert torch.allclose(out["fused"], hm)
            assert torch.allclose(out["keypoints"], out["raw_keypoints"])


def test_most_conf_uses_the_most_confident_source(rig_s9):
    hm, feats, crop, tr = _toy(rig_s9)
    m_all, m_best = MVF(3, 8, "dot", "all"), MVF(3, 8, "dot", "most-conf")
    # make view 2 by far the most confident source for every joint
    hm = hm * 0.2
    hm[:, 2] *= 4.0
    P_best, _, conf = m_best.pseudo_heatmaps(hm, feats, crop, tr)
    P_all, _, _ = m_all.pseudo_heatmaps(hm, feats, crop, tr)
    # for reference view 0, pair index of source 2 is 1 (sources 1, 2, 3)
    M = m_best.matching(
        feats,
        __import__("ppp_toolkit.refine.matching", fromlist=["x"]).sample_features(
            feats, m_best.source_keypoints(hm, crop)[0]
        ),
        *view_pairs(4),
    )
    from ppp_toolkit.refine.epipolar import epipolar_field

    E = epipolar_field(m_best.source_keypoints(hm, crop)[1], crop, (24, 24), tr, m_best.gamma)
    assert torch.allclose(P_best[:, 0], (M * E)[:, 1], atol=1e-6)
    assert not torch.allclose(P_all[:, 0], P_best[:, 0])


def test_calibrate_sets_median_pseudo_peak_to_one(rig_s9):
    hm, feats, crop, tr = _toy(rig_s9)
    m = MVF(3, 8, "dot", "all")
    m.calibrate(hm, feats, crop, tr)
    out = m(hm, feats, crop, tr)
    assert float(out["pseudo"].detach().flatten(-2).amax(-1).median()) == pytest.approx(1.0, rel=1e-4)
