"""Joint angles in local frames: golden cases, invariances (hypothesis), fallbacks, real data."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppp_toolkit.priors.angles import angle_features, angle_specs, joint_angles
from ppp_toolkit.simulate import synthetic_walk
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.testing import standing_pose

SK = load_skeleton("h36m17")
NAMES = [s.name for s in angle_specs(SK)]
DEG = np.pi / 180


def standing(**moves):
    """Upright pose (1, J, 3) mm, z up, facing +y, arms hanging; ``moves`` override joints."""
    return standing_pose(SK, **moves)


def ang(X, name):
    return joint_angles(X, SK)[0, NAMES.index(name)] / DEG


def test_kinds():
    kinds = {s.name: (s.kind, s.side, s.torso) for s in angle_specs(SK)}
    assert kinds["r_shoulder"] == ("shoulder", 1, "chest")
    assert kinds["l_elbow"] == ("elbow", -1, "chest")
    assert kinds["r_knee"] == ("knee", 1, "pelvis")
    assert kinds["spine"] == ("spine", 0, "pelvis")


def test_golden_standing():
    A = joint_angles(standing(), SK)[0] / DEG
    # every upper joint: theta = 90 (perpendicular to the outward axis), phi = 0 (down)
    for n in ("r_shoulder", "l_shoulder", "r_hip", "l_hip", "spine"):
        assert A[NAMES.index(n)] == pytest.approx([90, 0], abs=1e-9)
    # straight limbs: theta = 0 and the documented fallback phi = 0
    for n in ("r_elbow", "l_elbow", "r_knee", "l_knee"):
        assert A[NAMES.index(n)] == pytest.approx([0, 0], abs=1e-9)


def test_golden_bends():
    # right elbow flexed 90 deg forward (forearm along +y): theta 90, phi 0
    assert ang(standing(r_wrist=(180, 250, 1170)), "r_elbow") == pytest.approx([90, 0], abs=1e-9)
    # bent backwards (forearm along -y): theta 90, phi 180
    t, p = ang(standing(r_wrist=(180, -250, 1170)), "r_elbow")
    assert t == pytest.approx(90) and abs(p) == pytest.approx(180)
    # forearm outward (+x for the right arm): phi = +90; inward: -90
    assert ang(standing(r_wrist=(430, 0, 1170)), "r_elbow") == pytest.approx([90, 90], abs=1e-9)
    assert ang(standing(l_wrist=(-430, 0, 1170)), "l_elbow") == pytest.approx([90, 90], abs=1e-9)
    # knee flexed 90 deg (shin backwards, -y): theta 90, phi 0
    assert ang(standing(r_ankle=(130, -440, 560)), "r_knee") == pytest.approx([90, 0], abs=1e-9)
    # hip flexed 90 deg (thigh forward): shoulder/hip phi = +90
    X = standing(r_knee=(130, 440, 1000), r_ankle=(130, 440, 560))
    assert ang(X, "r_hip") == pytest.approx([90, 90], abs=1e-9)
    # knee flexion measured relative to the thigh: the same 90 deg bend, phi 0 ("backwards" in the thigh frame)
    assert ang(X, "r_knee") == pytest.approx([90, 0], abs=1e-9)
    # arm abducted 45 deg outward: theta = 45
    s = 280 / np.sqrt(2)
    assert ang(
        standing(r_elbow=(180 + s, 0, 1450 - s), r_wrist=(180 + 2 * s, 0, 1450 - 2 * s)), "r_shoulder"
    ) == pytest.approx([45, 0], abs=1e-9)
    # spine bent forward 30 deg: phi = 30
    c, sn = np.cos(30 * DEG), np.sin(30 * DEG)
    assert ang(standing(thorax=(0, 250 * sn, 1230 + 250 * c)), "spine") == pytest.approx([90, 30], abs=1e-9)


def test_fallback_swing_singularity_is_finite():
    # upper arm pointing into the chest (-x for the right arm): the swing's singular direction
    X = standing(r_elbow=(-100, 0, 1450), r_wrist=(-100, 250, 1450))
    a = ang(X, "r_elbow")
    assert np.isfinite(a).all()
    assert a[0] == pytest.approx(90)


def test_nan_joint_only_affects_its_angles():
    X = standing()
    X[0, SK.index("r_wrist")] = np.nan
    A = joint_angles(X, SK)[0]
    assert np.isnan(A[NAMES.index("r_elbow")]).all()
    others = [i for i, n in enumerate(NAMES) if n != "r_elbow"]
    assert np.isfinite(A[others]).all()


def test_bad_shape():
    from ppp_toolkit.errors import InputError

    with pytest.raises(InputError, match=r"\(F, 17, 3\)"):
        joint_angles(np.zeros((3, 16, 3)), SK)


def test_features():
    f = angle_features(np.array([[np.pi / 2, np.pi / 2]]))
    assert f == pytest.approx(np.array([[1.0, 1.0, 0.0]]), abs=1e-12)


def _rotation(q):
    q = np.asarray(q, float)
    q = q / np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _same_angles(A, B, tol=1e-6):
    assert np.allclose(A[..., 0], B[..., 0], atol=tol)
    well = np.sin(A[..., 0]) > 1e-4  # phi is only defined away from the poles
    dphi = np.angle(np.exp(1j * (A[..., 1] - B[..., 1])))
    assert np.all(np.abs(dphi[well]) < tol)


quat = st.tuples(*[st.floats(-1, 1, allow_nan=False) for _ in range(4)]).filter(lambda q: np.linalg.norm(q) > 0.1)


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    q=quat,
    t=st.tuples(*[st.floats(-1e4, 1e4) for _ in range(3)]),
    scale=st.floats(1e-3, 1e3),
)
def test_invariant_to_rotation_translation_scale(seed, q, t, scale):
    X = synthetic_walk(12, seed=seed, jitter_deg=20).joints3d
    A = joint_angles(X, SK)
    Y = scale * (X @ _rotation(q).T) + np.asarray(t)
    _same_angles(A, joint_angles(Y, SK), tol=1e-6)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_mirror_symmetric(seed):
    """Mirror image (x -> -x, left <-> right): limb angles swap sides; spine theta -> 180 - theta."""
    X = synthetic_walk(12, seed=seed, jitter_deg=20).joints3d
    M = X[:, SK.mirror_permutation].copy()
    M[..., 0] *= -1
    A, B = joint_angles(X, SK), joint_angles(M, SK)
    swap = [NAMES.index(n.replace("r_", "#").replace("l_", "r_").replace("#", "l_")) for n in NAMES]
    limbs = [i for i, n in enumerate(NAMES) if n != "spine"]
    _same_angles(A[:, swap][:, limbs], B[:, limbs])
    s = NAMES.index("spine")
    assert np.allclose(B[:, s, 0], np.pi - A[:, s, 0])
    assert np.allclose(B[:, s, 1], A[:, s, 1])


def test_real_data_all_finite(data):
    """Angles are defined for every frame of every real mocap file in the data folder."""
    from ppp_toolkit.io.mocap import import_mocap

    sources = sorted(p for p in (data / "cmu-asfamc").iterdir() if p.is_dir()) + sorted(
        (data / "cmu-bvh").glob("*.bvh")
    )
    assert sources
    n = 0
    for src in sources:
        poses = import_mocap([src], fps=120)  # every source frame
        A = joint_angles(poses.joints3d, SK)
        assert np.isfinite(A).all(), f"{src}: {np.isnan(A).any(-1).sum(0)} NaN angles per joint"
        n += len(A)
    assert n > 69_000  # 54857 + 10082 + 358 + 2957 + 994 frames
