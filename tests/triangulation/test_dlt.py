"""LT / AT on arrays: exact recovery, undistortion, P-matrix API, unit invariance."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.triangulation import dlt, triangulate

from .tri_synth import distorted_ring, place, predictions, subspace_poses

# every test here runs with each backend of triangulate() (see conftest.backend)
pytestmark = pytest.mark.usefixtures("backend")


def test_normalize_points_matches_rig_undistort(skel):
    rig = distorted_ring()
    rng = np.random.default_rng(0)
    uv = rng.uniform(0, 1000, (50, 4, 17, 2))
    uv[3, 1, 2] = np.nan
    ca = dlt.camera_arrays(rig)
    xn = dlt.normalize_points(uv, ca["K"], ca["dist"], rig.cameras)
    ideal = rig.undistort(uv)
    K = ca["K"]
    back = np.stack(
        [
            K[None, :, None, 0, 0] * xn[..., 0] + K[None, :, None, 0, 1] * xn[..., 1] + K[None, :, None, 0, 2],
            K[None, :, None, 1, 1] * xn[..., 1] + K[None, :, None, 1, 2],
        ],
        -1,
    )
    ok = np.isfinite(ideal).all(-1)
    assert np.isnan(xn[3, 1, 2]).all()
    assert np.abs(back[ok] - ideal[ok]).max() < 1e-6


def test_solve_sym3_golden():
    # A = diag(2, 4, 8), g = -(2, 4, 8) -> X = (1, 1, 1)
    m = np.array([[2.0, 0, 0, 4, 0, 8, -2, -4, -8]]).T
    np.testing.assert_allclose(dlt.solve_sym3_planes(m)[:, 0], [1, 1, 1])
    # singular (rank 1) -> NaN
    m = np.array([[1.0, 1, 1, 1, 1, 1, 0, 0, 0]]).T
    assert np.isnan(dlt.solve_sym3_planes(m)).all()


@pytest.mark.parametrize("method", ["lt", "at"])
def test_exact_recovery_noise_free(skel, method):
    canon, _ = subspace_poses(skel, 40, 6, seed=5)
    X = place(canon, seed=6)
    p = predictions(X, distorted_ring(), skel)
    r = triangulate(p, method=method)
    assert np.abs(r.poses - X).max() < 1e-6
    assert np.nanmax(r.reproj_error) < 1e-6
    assert not r.filled.any()
    assert (r.n_views == 4).all()


def test_dlt_pixels_with_projection_matrices(skel):
    canon, _ = subspace_poses(skel, 10, 6, seed=5)
    X = place(canon, seed=6)
    rig = distorted_ring()
    uv = rig.project(X, distort=False)
    P = rig.P * 3.7  # any scale of P
    Y, n = dlt.dlt_pixels(uv, P)
    assert np.abs(Y - X).max() < 1e-6 and (n == 4).all()
    w = np.random.default_rng(0).uniform(0.2, 1, uv.shape[:3])
    Yw, _ = dlt.dlt_pixels(uv + np.random.default_rng(1).normal(0, 2, uv.shape), P, w)
    ca = dlt.camera_arrays(rig)
    xn = dlt.normalize_points(uv + np.random.default_rng(1).normal(0, 2, uv.shape), ca["K"], None)
    Yr, _ = dlt.dlt(xn, w, dlt.camera_basis(ca["R"], ca["t"]))
    np.testing.assert_allclose(Yw, Yr, atol=1e-8)


def test_decompose_projection_roundtrip():
    rig = distorted_ring()
    K, R, t = dlt.decompose_projection(rig.P * -2.0)
    for v, c in enumerate(rig.cameras):
        np.testing.assert_allclose(K[v], c.K, atol=1e-9)
        np.testing.assert_allclose(R[v], c.R, atol=1e-12)
        np.testing.assert_allclose(t[v], c.t, atol=1e-8)


def test_normal_equations_equal_stacked_rows(skel):
    """The basis expansion equals building the weighted DLT rows explicitly."""
    rng = np.random.default_rng(0)
    rig = distorted_ring()
    ca = dlt.camera_arrays(rig)
    xn = rng.normal(0, 0.2, (3, 4, 5, 2))
    w = rng.uniform(0.1, 1, (3, 4, 5))
    ne = dlt.normal_equations(xn, w, dlt.camera_basis(ca["R"], ca["t"]))
    Rt = np.concatenate([ca["R"], ca["t"][:, :, None]], 2)
    for f in range(3):
        for j in range(5):
            rows = []
            for v in range(4):
                rows.append(w[f, v, j] * (xn[f, v, j, 0] * Rt[v, 2] - Rt[v, 0]))
                rows.append(w[f, v, j] * (xn[f, v, j, 1] * Rt[v, 2] - Rt[v, 1]))
            Ab = np.array(rows)
            N = Ab.T @ Ab
            np.testing.assert_allclose(dlt.sym3_to_full(ne[f, j, :6]), N[:3, :3], rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(ne[f, j, 6:], N[:3, 3], rtol=1e-12, atol=1e-6)
