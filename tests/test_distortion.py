"""The one OpenCV distortion model (ppp_toolkit.distortion) and its twins.

Golden values by hand, the reference inverting itself, the camera methods calling it, and
each twin (fast numpy path, numba kernel, torch) agreeing with the reference.
"""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit import distortion as D
from ppp_toolkit.cameras import Camera

#: strong but invertible distortion over the normalised square [-0.6, 0.6]²
DIST = np.array([-0.2, 0.05, 1e-3, -2e-3, 0.01])


def grid(n=41, r=0.6):
    g = np.linspace(-r, r, n)
    return np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)


def test_golden_values_by_hand():
    # x = 0.1, y = 0.2: r² = 0.05, radial = 1 + 0.1*0.05 = 1.005 (k1 only)
    assert np.allclose(D.distort([0.1, 0.2], [0.1, 0, 0, 0, 0]), [0.1005, 0.201], atol=1e-15)
    # tangential only (p1 = 0.01, p2 = 0.02): xd = x + 2 p1 x y + p2 (r² + 2x²) = 0.1 + 0.0004 + 0.0014
    #                                         yd = y + p1 (r² + 2y²) + 2 p2 x y = 0.2 + 0.0013 + 0.0008
    assert np.allclose(D.distort([0.1, 0.2], [0, 0, 0.01, 0.02, 0]), [0.1018, 0.2021], atol=1e-15)
    # fewer than 5 values are zero-padded; NaN stays NaN
    assert np.allclose(D.distort([0.1, 0.2], [0.1]), [0.1005, 0.201], atol=1e-15)
    assert np.isnan(D.distort([np.nan, 0.2], DIST)).all()


def test_jacobian_matches_finite_differences():
    xy = grid(9)
    J = D.jacobian(xy, DIST)
    h = 1e-6
    for i in range(2):
        e = np.zeros(2)
        e[i] = h
        num = (D.distort(xy + e, DIST) - D.distort(xy - e, DIST)) / (2 * h)
        assert np.abs(J[..., :, i] - num).max() < 1e-8


def test_undistort_inverts_distort_and_fast_path_agrees():
    xy = grid()
    xd = D.distort(xy, DIST)
    ref = D.undistort(xd, DIST)
    assert np.abs(ref - xy).max() < 1e-12
    # the fast path (one float32 fixed-point + Newton step, one float64 chord step) flags what
    # it cannot reach; the rest agrees with the reference, and near the centre nothing is flagged
    x, y, failed = D.undistort_fast(xd[:, 0].copy(), xd[:, 1].copy(), D.coefficients(DIST))
    assert np.abs(np.stack([x, y], -1)[~failed] - ref[~failed]).max() < 1e-9
    assert not failed[np.abs(xy).max(-1) <= 0.2].any()


def test_camera_methods_are_the_reference():
    K = np.array([[1000.0, 0, 500], [0, 1000.0, 500], [0, 0, 1]])
    cam = Camera(K, np.eye(3), [0, 0, 0], DIST, (1000, 1000), "c")
    xy = grid(11, 0.4)
    assert np.array_equal(cam.distort_normalized(xy), D.distort(xy, DIST))
    xd = D.distort(xy, DIST)
    assert np.array_equal(cam.undistort_normalized(xd), D.undistort(xd, DIST, focal=1000.0))


def test_numba_twin_agrees_with_the_reference():
    kernels = pytest.importorskip("ppp_toolkit.triangulation.kernels")
    xy = grid(21, 0.5)
    xd = D.distort(xy, DIST)
    K = np.array([[[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1]]])
    kp = xd[None, None]  # (F=1, V=1, J=N, 2) in "pixels" of a unit camera
    N = xd.shape[0]
    x = np.empty((1, 1, N))
    y = np.empty((1, 1, N))
    failed = np.zeros((1, 1, N), np.bool_)
    kernels.undistort(kp, K, DIST[None], np.ones(1, np.bool_), kernels.UNDISTORT_RESIDUAL, x, y, failed)
    ref = D.undistort(xd, DIST)
    assert not failed.any()
    assert np.abs(np.stack([x[0, 0], y[0, 0]], -1) - ref).max() < 1e-10


def test_torch_twins_agree_with_the_reference():
    torch = pytest.importorskip("torch")
    from ppp_toolkit.refine.geometry import distort_jacobian, distort_normalized

    xy = grid(11, 0.5)
    t = torch.as_tensor(xy, dtype=torch.float64)[None]  # (V=1, N, 2)
    d = torch.as_tensor(DIST, dtype=torch.float64)[None]
    assert np.abs(distort_normalized(t, d)[0].numpy() - D.distort(xy, DIST)).max() < 1e-15
    a, b, dd = (q[0].numpy() for q in distort_jacobian(t, d))
    ra, rb, rd = D.jacobian_terms(xy[:, 0], xy[:, 1], D.coefficients(DIST))
    assert max(np.abs(a - ra).max(), np.abs(b - rb).max(), np.abs(dd - rd).max()) < 1e-14
