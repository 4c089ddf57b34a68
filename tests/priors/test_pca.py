"""PCA of KCS hop features: golden cases, agreement with numpy, streaming == one shot."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.priors.pca import MomentAccumulator, feature_size, fit_pca, hop_features, pca_from_moments, project
from ppp_toolkit.skeleton import load_skeleton


def test_points_on_a_line_give_one_component():
    d = np.array([1.0, 2.0, 2.0]) / 3.0
    t = np.linspace(-50, 50, 101)
    X = np.array([10.0, -4.0, 7.0]) + t[:, None] * d
    h = fit_pca(X)
    assert h.components.shape == (3, 3)
    np.testing.assert_allclose(np.abs(h.components[0]), d, atol=1e-12)
    np.testing.assert_allclose(h.explained_variance[0], np.var(t, ddof=1), rtol=1e-12)
    assert np.all(h.explained_variance[1:] < 1e-9)
    np.testing.assert_allclose(h.explained_variance_ratio[0], 1.0, atol=1e-12)
    np.testing.assert_allclose(h.mean, [10.0, -4.0, 7.0], atol=1e-12)


def test_two_points_golden():
    """Two points (0,0) and (2,0): mean (1,0), variance 2 (ddof 1) along x, 0 along y."""
    h = fit_pca(np.array([[0.0, 0.0], [2.0, 0.0]]))
    np.testing.assert_allclose(h.mean, [1, 0])
    np.testing.assert_allclose(h.explained_variance, [2, 0], atol=1e-15)
    np.testing.assert_allclose(np.abs(h.components), np.eye(2), atol=1e-15)
    assert h.total_variance == pytest.approx(2.0)


def test_matches_numpy_on_a_small_set():
    rng = np.random.default_rng(0)
    X = (
        rng.standard_normal((40, 5))
        * np.array([9.0, 5.0, 3.0, 2.0, 1.0])
        @ np.linalg.qr(rng.standard_normal((5, 5)))[0]
    )
    h = fit_pca(X + 500.0)
    cov = np.cov(X.T)
    w, U = np.linalg.eigh(cov)
    np.testing.assert_allclose(h.explained_variance, w[::-1], rtol=1e-10)
    np.testing.assert_allclose(h.explained_variance_ratio, w[::-1] / w.sum(), rtol=1e-10)
    for k in range(5):  # same axes up to sign
        assert abs(abs(h.components[k] @ U[:, ::-1][:, k]) - 1) < 1e-10
    np.testing.assert_allclose(h.components @ h.components.T, np.eye(5), atol=1e-12)
    np.testing.assert_allclose(h.mean, X.mean(0) + 500.0, atol=1e-10)
    np.testing.assert_allclose(project(h, X + 500.0), X + 500.0, atol=1e-9)  # full rank reconstructs


def test_streaming_in_chunks_equals_one_shot():
    rng = np.random.default_rng(1)
    X = rng.standard_normal((1000, 8)) * np.arange(1, 9)[::-1] * 30 + 1000.0
    one = fit_pca(X)
    acc = MomentAccumulator(8)
    cuts = np.sort(rng.choice(np.arange(1, 1000), 17, replace=False))
    for part in np.split(X, cuts):
        acc.update(part)
    acc.update(X[:0])  # empty chunk is a no-op
    chunked = pca_from_moments(acc, 0)
    for key in ("mean", "components", "explained_variance", "explained_variance_ratio"):
        np.testing.assert_allclose(getattr(chunked, key), getattr(one, key), atol=1e-9, rtol=0)
    assert chunked.n_samples == 1000
    # merging two accumulators (different shifts) gives the same moments too
    a, b = MomentAccumulator(8), MomentAccumulator(8)
    a.update(X[:300])
    b.update(X[300:])
    a.merge(b)
    np.testing.assert_allclose(a.covariance(), np.cov(X.T), atol=1e-8)
    np.testing.assert_allclose(a.mean(), X.mean(0), atol=1e-9)


def test_hop_features_match_kron_and_bones():
    sk = load_skeleton("h36m17")
    rng = np.random.default_rng(2)
    Y = rng.standard_normal((4, sk.n_joints, 3)) * 300
    for hop in (0, 1, 2):
        V = hop_features(Y, sk, hop)
        ref = np.stack([sk.C3(hop) @ y.reshape(-1) for y in Y])
        np.testing.assert_allclose(V, ref, atol=1e-9)
        assert V.shape[1] == feature_size(sk, hop)
    V1 = hop_features(Y, sk, 1).reshape(4, sk.n_bones, 3)
    for b, (p, c) in enumerate(sk.bones):  # hop 1 = bone vectors child - parent
        np.testing.assert_allclose(V1[:, b], Y[:, c] - Y[:, p], atol=1e-12)
    np.testing.assert_array_equal(hop_features(Y, sk, 0), Y.reshape(4, -1))
    assert [feature_size(sk, h) for h in (0, 1, 2)] == [51, 48, 57]
