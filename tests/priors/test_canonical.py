"""Canonical body frame: proper rotations, yaw/translation invariance, up estimation."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppp_toolkit.errors import InputError
from ppp_toolkit.priors.canonical import canonical_rotations, estimate_up, to_canonical
from ppp_toolkit.skeleton import load_skeleton

SK = load_skeleton("h36m17")


def standing(F=1, noise=20.0, seed=0):
    """A standing person facing +y in a z-up world (mm); the right side is +x (y x z = x)."""
    base = {
        "pelvis": (0, 0, 1000),
        "r_hip": (100, 0, 1000),
        "r_knee": (110, 20, 550),
        "r_ankle": (110, 0, 100),
        "l_hip": (-100, 0, 1000),
        "l_knee": (-110, 20, 550),
        "l_ankle": (-110, 0, 100),
        "spine": (0, 0, 1200),
        "thorax": (0, 0, 1450),
        "neck": (0, 10, 1550),
        "head": (0, 30, 1700),
        "l_shoulder": (-180, 0, 1450),
        "l_elbow": (-200, 0, 1150),
        "l_wrist": (-200, 50, 900),
        "r_shoulder": (180, 0, 1450),
        "r_elbow": (200, 0, 1150),
        "r_wrist": (200, 50, 900),
    }
    X = np.array([base[n] for n in SK.joint_names], float)
    rng = np.random.default_rng(seed)
    return X[None] + rng.normal(0, noise, (F, SK.n_joints, 3))


def rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


Z_TO_Y_UP = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # (x, y, z) -> (x, z, -y): z-up world -> y-up world


def test_golden_facing_plus_y_is_identity():
    X = standing(noise=0)
    canon, R = to_canonical(X, SK)
    assert np.allclose(R[0], np.eye(3))  # already canonical: right = +x, forward = +y, up = +z
    assert np.allclose(canon[0], X[0] - X[0, 0])
    assert np.allclose(canon[:, SK.root], 0)


def test_golden_quarter_turn():
    # the person turned to face -x (yaw +90 deg): canonical undoes it
    X = standing(noise=0) @ rot_z(np.pi / 2).T
    canon, R = to_canonical(X, SK)
    assert np.allclose(R[0], rot_z(np.pi / 2).T, atol=1e-12)
    assert np.allclose(canon, standing(noise=0) - standing(noise=0)[:, :1], atol=1e-9)


def test_rotations_are_proper():
    X = standing(F=200, noise=80, seed=1)
    X = np.einsum("fij,fkj->fki", np.stack([rot_z(a) for a in np.linspace(0, 6, 200)]), X)
    R = canonical_rotations(X, SK)
    assert R.shape == (200, 3, 3)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(np.einsum("fij,fkj->fik", R, R), np.eye(3), atol=1e-12)
    assert np.allclose(R[:, 2], [0, 0, 1])  # z row = up
    # only yaw removed: the lean of the body stays
    canon, _ = to_canonical(X, SK)
    assert np.allclose(np.linalg.norm(canon, axis=-1), np.linalg.norm(X - X[:, :1], axis=-1))


@given(
    yaw=st.floats(-np.pi, np.pi),
    tx=st.floats(-5000, 5000),
    ty=st.floats(-5000, 5000),
    tz=st.floats(-2000, 2000),
    seed=st.integers(0, 1000),
)
@settings(max_examples=50, deadline=None)
def test_invariant_to_yaw_and_translation(yaw, tx, ty, tz, seed):
    X = standing(F=4, noise=60, seed=seed)
    Y = X @ rot_z(yaw).T + [tx, ty, tz]
    a, _ = to_canonical(X, SK)
    b, _ = to_canonical(Y, SK)
    assert np.allclose(a, b, atol=1e-6)


@given(yaw=st.floats(-np.pi, np.pi), seed=st.integers(0, 1000))
@settings(max_examples=25, deadline=None)
def test_y_up_world_gives_same_canonical(yaw, seed):
    X = standing(F=3, noise=50, seed=seed) @ rot_z(yaw).T
    Xy = X @ Z_TO_Y_UP.T
    a, _ = to_canonical(X, SK)
    b, _ = to_canonical(Xy, SK, up=(0, 1, 0))
    assert np.allclose(a, b, atol=1e-6)


def test_estimate_up_z_and_y_up():
    X = standing(F=50, noise=40, seed=2)
    assert np.array_equal(estimate_up(X, SK), [0, 0, 1])
    assert np.array_equal(estimate_up(X @ Z_TO_Y_UP.T, SK), [0, 1, 0])
    assert np.array_equal(estimate_up(-X, SK), [0, 0, -1])  # an upside-down world (y-down style)
    # a tilt of 10 deg still snaps to the axis; 35 deg does not (returns the unit median direction)
    t = np.deg2rad(10)
    tilt = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    assert np.array_equal(estimate_up(X @ tilt.T, SK), [0, 0, 1])
    t = np.deg2rad(35)
    tilt = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    u = estimate_up(X @ tilt.T, SK)
    assert np.isclose(np.linalg.norm(u), 1) and np.degrees(np.arccos(u[2])) == pytest.approx(35, abs=5)


def test_nan_frames_and_degenerate():
    X = standing(F=3, noise=0)
    X[1, SK.index("r_hip")] = np.nan
    canon, R = to_canonical(X, SK)
    assert np.isfinite(R[0]).all() and np.isnan(R[1, :2]).all() and np.isfinite(canon[2]).all()
    # yaw unknown in frame 1: the horizontal coordinates are NaN, the height above the root is kept
    assert np.isnan(canon[1, :, :2]).all()
    assert np.isfinite(np.delete(canon[1, :, 2], SK.index("r_hip"))).all()
    # all-NaN poses: estimate_up falls back to +z
    assert np.array_equal(estimate_up(np.full((2, 17, 3), np.nan), SK), [0, 0, 1])


def test_bad_inputs():
    X = standing(F=2)
    with pytest.raises(InputError, match="up"):
        to_canonical(X, SK, up=(0, 0, 0))
    with pytest.raises(InputError, match="up"):
        canonical_rotations(X, SK, up=(0, np.nan, 1))
    with pytest.raises(InputError, match=r"expected poses \(F, 17, 3\)"):
        to_canonical(X[0], SK)
