"""HT properties: λ=0 is AT, equals the direct least-squares solve, equivariance,
unit invariance, exact recovery, min-views / filled, NaN frames, bad input."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.cameras import Camera, Rig
from ppp_toolkit.errors import DataError, InputError
from ppp_toolkit.skeleton import skeleton_from_dict
from ppp_toolkit.triangulation import holistic as H
from ppp_toolkit.triangulation import triangulate
from ppp_toolkit.types import Predictions

from .tri_synth import distorted_ring, make_prior, place, predictions, subspace_poses

# every test here runs with each backend of triangulate() (see conftest.backend)
pytestmark = pytest.mark.usefixtures("backend")


def _noisy(scene, sigma=2.0, seed=11):
    p, prior, X = scene
    rng = np.random.default_rng(seed)
    return replace(p, keypoints2d=p.keypoints2d + rng.normal(0, sigma, p.keypoints2d.shape)), prior, X


@pytest.mark.parametrize("rooting", ["self", "at"])
def test_lambda_zero_is_at(scene, rooting):
    p, prior, _ = _noisy(scene)
    at = triangulate(p, method="at", robust=False)
    ht = triangulate(p, method="ht", prior=prior, lambdas=[0, 0, 0], robust=False, rooting=rooting)
    assert np.abs(ht.poses - at.poses).max() < 1e-6
    assert not ht.filled.any()


@pytest.mark.parametrize("rooting", ["self", "at"])
def test_ht_block_equals_direct_lstsq(skel, rooting):
    """The fast solver (rotation folded in, PCG + fallback) equals lstsq on the stacked rows."""
    rng = np.random.default_rng(0)
    train, _ = subspace_poses(skel, 300, 10, seed=3)
    train = train + rng.normal(0, 20, train.shape)
    prior = make_prior(skel, train, {0: 6, 1: 5, 2: 4}, {})
    model = H.build_model(skel, {h: prior.hop(h) for h in (0, 1, 2)}, {0: 0.3, 1: 0.7, 2: 0.2}, rooting)
    J = skel.n_joints
    Fb = 7
    rows = rng.standard_normal((Fb, J, 6, 4))  # 6 random DLT rows [a; b] per joint
    rows[..., 3] *= 500
    m = np.zeros((9, J, Fb))
    A = rows[..., :3]
    b = rows[..., 3]
    AtA = np.einsum("fjra,fjrb->fjab", A, A)
    Atb = np.einsum("fjra,fjr->fja", A, b)
    for k, (i, jj) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        m[k] = AtA[..., i, jj].T
    m[6:] = np.transpose(Atb, (2, 1, 0))
    th = rng.uniform(-np.pi, np.pi, Fb)
    c, s = np.cos(th), np.sin(th)
    Yroot = rng.normal(0, 300, (Fb, 3))
    Zroot = np.stack([c * Yroot[:, 0] + s * Yroot[:, 1], c * Yroot[:, 1] - s * Yroot[:, 0], Yroot[:, 2]], -1)
    Y = np.transpose(H.ht_block(m, c, s, model, Zroot.T, None), (2, 1, 0))
    for f in range(Fb):
        Af = np.zeros((J * 6, 3 * J))
        for j in range(J):
            Af[6 * j : 6 * j + 6, 3 * j : 3 * j + 3] = A[f, j]
        Rf = np.array([[c[f], s[f], 0], [-s[f], c[f], 0], [0, 0, 1]])
        ref = H.ht_direct(Af, b[f].ravel(), Rf, model, Yroot[f])
        np.testing.assert_allclose(Y[f], ref, atol=1e-6, rtol=0)


#: the paper's prior: no penalty inside the subspace, the training mean (no self-calibration)
PAPER = dict(ppca_beta=0.0, adapt=False)


def test_ht_exact_in_prior_subspace(scene):
    p, prior, X = scene
    for rooting in ("self", "at"):
        r = triangulate(p, prior=prior, robust=False, rooting=rooting, **PAPER)
        assert np.abs(r.poses - X).max() < 1e-6, rooting
        r = triangulate(p, prior=prior, robust=True, rooting=rooting, **PAPER)
        assert np.abs(r.poses - X).max() < 1e-6, rooting


def test_ht_exact_for_a_constant_shape_with_self_calibration(skel, scene):
    """A person whose canonical shape never changes (far from the prior's mean and outside its
    subspace), moving rigidly: the self-calibrated mean is that shape, so every prior term is
    0 at the truth and HT returns it exactly -- with the PPCA penalty too (any β)."""
    _, prior, _ = scene
    canon, _ = subspace_poses(skel, 1, 6, seed=5)
    shape = canon[0] + np.random.default_rng(3).normal(0, 40, canon[0].shape)
    shape -= shape[skel.root]
    X = place(np.repeat(shape[None], 40, axis=0), seed=8)  # 40 frames, each its own yaw and place
    p = predictions(X, distorted_ring(), skel)
    for beta in (0.0, 1.0, 100.0):
        r = triangulate(p, prior=prior, robust=False, ppca_beta=beta)
        assert r.summary["self_calibration"]["sequences_adapted"] == 1
        assert np.abs(r.poses - X).max() < 1e-5, beta
        assert np.abs(triangulate(p, prior=prior, robust=False, ppca_beta=beta, adapt=False).poses - X).max() > 1.0
    # below the frame threshold the sequence keeps the base prior
    r = triangulate(p, prior=prior, robust=False, adapt_min_frames=41)
    assert r.summary["self_calibration"]["sequences_adapted"] == 0
    assert np.abs(r.poses - X).max() > 1.0


def test_ht_small_lambda_converges_to_truth_outside_subspace(skel, scene):
    _, prior, _ = scene
    canon, _ = subspace_poses(skel, 20, 6, seed=99)  # another subspace: not in the prior's
    X = place(canon + np.random.default_rng(0).normal(0, 30, canon.shape), seed=4)
    p = predictions(X, distorted_ring(), skel)
    errs = []
    for lam in (1e-2, 1e-4, 1e-6):
        r = triangulate(p, prior=prior, lambdas=[lam] * 3, robust=False)
        errs.append(np.abs(r.poses - X).max())
    assert errs[0] > 1.0  # the prior does bias poses outside its subspace
    # ... by an amount proportional to λ: noise-free input is recovered as λ -> 0
    assert errs[2] < 1e-2 and errs[1] > 30 * errs[2] and errs[0] > 30 * errs[1]


def _moved(p: Predictions, R: np.ndarray, t: np.ndarray) -> Predictions:
    """The same scene in a world moved by X' = R X + t (cameras follow, pixels unchanged)."""
    cams = tuple(replace(c, R=c.R @ R.T, t=c.t - c.R @ R.T @ t, rvec=None) for c in p.rig.cameras)
    gt = None if p.joints3d_gt is None else p.joints3d_gt @ R.T + t
    return replace(p, rig=Rig(cams, p.rig.units), joints3d_gt=gt)


def _rand_rot(rng):
    q, _ = np.linalg.qr(rng.standard_normal((3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.mark.parametrize("robust", [False, True])
@pytest.mark.parametrize("rooting", ["self", "at"])
def test_equivariance_random_rigid_motion(scene, robust, rooting):
    p, prior, _ = _noisy(scene, sigma=3.0)
    rng = np.random.default_rng(5)
    R, t = _rand_rot(rng), rng.normal(0, 2000, 3)
    base = triangulate(p, prior=prior, robust=robust, rooting=rooting, up=[0, 0, 1])
    moved = triangulate(_moved(p, R, t), prior=prior, robust=robust, rooting=rooting, up=R @ [0, 0, 1])
    np.testing.assert_allclose(moved.poses, base.poses @ R.T + t, atol=1e-6)
    np.testing.assert_allclose(moved.reproj_error, base.reproj_error, atol=1e-6)


def test_equivariance_estimated_up(scene):
    """With up estimated: a motion taking z to -y (a y-up-like world) plus yaw and shift."""
    p, prior, _ = _noisy(scene, sigma=3.0)
    a = 0.7
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])  # z -> -y
    R = Rx @ Rz
    t = np.array([300.0, -1200.0, 50.0])
    base = triangulate(p, prior=prior)
    moved = triangulate(_moved(p, R, t), prior=prior)
    np.testing.assert_allclose(moved.params["up"], [0, -1, 0], atol=1e-12)
    np.testing.assert_allclose(moved.poses, base.poses @ R.T + t, atol=1e-6)


@pytest.mark.parametrize("method", ["lt", "at", "ht"])
def test_unit_invariance_pixels_and_metres(scene, method):
    p, prior, _ = _noisy(scene, sigma=3.0)
    kw = dict(method=method, prior=prior, robust=method != "lt")
    base = triangulate(p, **kw)
    # pixels and intrinsics x2
    rig2 = Rig(tuple(c.scaled(pixel_scale=2.0) for c in p.rig.cameras), p.rig.units)
    p2 = replace(p, keypoints2d=p.keypoints2d * 2.0, rig=rig2)
    r2 = triangulate(p2, **kw)
    np.testing.assert_allclose(r2.poses, base.poses, atol=1e-6)
    np.testing.assert_allclose(r2.reproj_error, 2 * base.reproj_error, atol=1e-6)
    # the world in metres
    pm = replace(p, rig=p.rig.in_units("m"))
    rm = triangulate(pm, **kw)
    np.testing.assert_allclose(rm.poses, base.poses, atol=1e-6)


def test_min_views_and_filled(scene):
    p, prior, X = scene
    kp = p.keypoints2d.copy()
    conf = p.confidence.copy()
    kp[:5, 1:, 3] = np.nan  # r_ankle seen by one camera only in frames 0-4
    conf[:5, 1:, 3] = 0
    kp[7, :, 13] = np.nan  # l_wrist seen by no camera in frame 7
    conf[7, :, 13] = 0
    q = replace(p, keypoints2d=kp, confidence=conf)
    for m in ("lt", "at"):
        r = triangulate(q, method=m)
        assert np.isnan(r.poses[:5, 3]).all() and np.isnan(r.poses[7, 13]).all()
        assert np.isfinite(r.poses[5:7]).all() and not r.filled.any()
    r = triangulate(q, prior=prior, robust=False, **PAPER)
    assert r.filled[:5, 3].all() and r.filled[7, 13] and r.filled.sum() == 6
    assert r.n_views[0, 3] == 1 and r.n_views[7, 13] == 0 and r.n_views[6, 3] == 4
    assert np.isfinite(r.poses).all()
    # GT is in the prior's subspace: the filled joints come back exactly
    assert np.abs(r.poses - X).max() < 1e-6
    r3 = triangulate(q, method="at", min_views=3)
    assert (np.isnan(r3.poses[..., 0]) == (r3.n_views < 3)).all()


def test_all_nan_frames_and_all_nan_input(scene):
    p, prior, _ = scene
    kp = p.keypoints2d.copy()
    kp[[2, 9]] = np.nan
    q = replace(p, keypoints2d=kp, confidence=np.where(np.isnan(kp).any(-1), 0.0, p.confidence))
    for m in ("lt", "at", "ht"):
        r = triangulate(q, method=m, prior=prior)
        assert np.isnan(r.poses[[2, 9]]).all() and np.isfinite(r.poses[[0, 1, 3]]).all()
        assert r.summary["nan_frames"] == 2
    with pytest.raises(DataError, match="no finite 2D point"):
        triangulate(replace(p, keypoints2d=np.full_like(kp, np.nan)), method="at")


def test_bad_inputs(scene, skel):
    p, prior, _ = scene
    with pytest.raises(InputError, match="at least 2 views"):
        triangulate(replace(p, keypoints2d=p.keypoints2d[:, :1], confidence=p.confidence[:, :1], rig=p.rig.select([0])))
    with pytest.raises(InputError, match="V = 3 views but the rig has 4"):
        triangulate(replace(p, keypoints2d=p.keypoints2d[:, :3], confidence=p.confidence[:, :3]), method="at")
    with pytest.raises(InputError, match="one λ per hop"):
        triangulate(p, prior=prior, lambdas=[0.1, 0.2])
    with pytest.raises(InputError, match="one D per hop"):
        triangulate(p, prior=prior, dims=[3])
    with pytest.raises(InputError, match="no PCA for hop 3"):
        triangulate(p, prior=prior, hops=[0, 3], lambdas=[1, 1])
    d = json.loads(skel.to_json().replace('"head"', '"top"'))
    d["name"] = "renamed"
    renamed = skeleton_from_dict(d)
    with pytest.raises(InputError, match="fitted for skeleton 'h36m17'"):
        triangulate(replace(p, skeleton=renamed), prior=prior)
    names = list(skel.joint_names[:16])
    small = skeleton_from_dict(
        {
            "name": "other16",
            "joints": names,
            "parents": {n: (skel.joint_names[q] if q >= 0 else None) for n, q in zip(names, skel.parents[:16])},
        }
    )
    with pytest.raises(InputError, match="J = 17 joints but skeleton 'other16' has 16"):
        triangulate(replace(p, skeleton=small), method="at")
    with pytest.raises(InputError, match="min_views"):
        triangulate(p, method="at", min_views=5)
    with pytest.raises(InputError, match="method"):
        triangulate(p, method="xx")
    with pytest.raises(InputError, match=r"lambdas: value 1: expected a finite value in \[0, 10000\]"):
        triangulate(p, prior=prior, lambdas=[-1, 0, 0])


def test_singular_camera_rejected():
    from ppp_toolkit.triangulation import dlt

    K = np.tile(np.eye(3), (2, 1, 1))
    R = np.tile(np.eye(3), (2, 1, 1))
    t = np.zeros((2, 3))
    with pytest.raises(InputError, match="NaN"):
        dlt.check_cameras(K, R, np.array([[0, 0, np.nan], [0, 0, 0]]))
    K[1, 1, 1] = 0
    with pytest.raises(InputError, match="singular"):
        dlt.check_cameras(K, R, t)
    with pytest.raises(InputError):
        Camera(np.diag([1000, 1000, 1.0]), np.eye(3), [0, 0, np.nan])


def test_progress_and_chunks(scene):
    p, prior, _ = _noisy(scene)
    calls = []
    a = triangulate(p, prior=prior, progress=lambda d, n: calls.append((d, n)), block_frames=7, chunk_frames=20)
    b = triangulate(p, prior=prior)
    assert calls[-1] == (60, 60) and len(calls) == 3
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-6)


@pytest.mark.parametrize("rooting", ["self", "at"])
def test_triangulate_ht_equals_stacked_lstsq_end_to_end(scene, rooting):
    """The whole pipeline (undistortion, angle-normalised rows, AT orientation, fast solve)
    equals a direct least-squares solve of the stacked objective built here from scratch."""
    from ppp_toolkit.priors.canonical import canonical_rotations
    from ppp_toolkit.triangulation import dlt

    p, prior, _ = _noisy(scene, sigma=4.0)
    p = replace(p, keypoints2d=p.keypoints2d[:6], confidence=p.confidence[:6], joints3d_gt=None)
    lam = [0.5, 0.2, 0.1]
    beta = 2.0
    res = triangulate(
        p, prior=prior, lambdas=lam, robust=False, rooting=rooting, up=[0, 0, 1], ppca_beta=beta, adapt=False
    )
    ca = dlt.camera_arrays(p.rig)
    xn = dlt.normalize_points(p.keypoints2d, ca["K"], ca["dist"], p.rig.cameras)
    basis = dlt.camera_basis(ca["R"], ca["t"])
    X1, _ = dlt.dlt(xn, p.confidence, basis)  # metric AT: depths
    _, z = dlt.residuals(X1, xn, ca["R"], ca["t"])  # (F, V, J)
    w = p.confidence * (z.mean(axis=1, keepdims=True) / z)  # angle rows: conf * z̄_j / z_vj
    Xat, _ = dlt.dlt(xn, w, basis)
    # HT's data term: confidences scaled so that the median c² is the reference (0.81)
    c = p.confidence[p.confidence > 0]
    gain = np.sqrt(0.81 / np.median(c * c))
    assert res.params["confidence_gain"] == pytest.approx(gain**2, rel=1e-12)
    w = w * gain
    np.testing.assert_allclose(Xat, triangulate(p, method="at", robust=False).poses, atol=1e-6)
    Rf = canonical_rotations(Xat, p.skeleton, (0, 0, 1))
    model = H.build_model(
        p.skeleton, {h: prior.hop(h) for h in (0, 1, 2)}, dict(zip((0, 1, 2), lam)), rooting, beta=beta
    )
    Rt = np.concatenate([ca["R"], ca["t"][:, :, None]], 2)
    J, V = 17, 4
    for f in range(6):
        A = np.zeros((2 * V * J, 3 * J))
        B = np.zeros(2 * V * J)
        for j in range(J):
            for v in range(V):
                for r in range(2):
                    row = w[f, v, j] * (xn[f, v, j, r] * Rt[v, 2] - Rt[v, r])
                    A[(j * V + v) * 2 + r, 3 * j : 3 * j + 3] = row[:3]
                    B[(j * V + v) * 2 + r] = row[3]
        ref = H.ht_direct(A, B, Rf[f], model, Xat[f, 0])
        np.testing.assert_allclose(res.poses[f], ref, atol=1e-6)


def test_frame_without_hips_and_shoulders_borrows_yaw(scene, skel):
    p, prior, X = scene
    kp = p.keypoints2d.copy()
    conf = p.confidence.copy()
    drop = [skel.fid(r) for r in ("left_hip", "right_hip", "left_shoulder", "right_shoulder")]
    kp[3][:, drop] = np.nan
    conf[3][:, drop] = 0
    r = triangulate(replace(p, keypoints2d=kp, confidence=conf), prior=prior, robust=False, **PAPER)
    assert r.summary["borrowed_yaw_frames"] == 1
    assert r.filled[3, drop].all() and r.filled.sum() == 4
    assert np.isfinite(r.poses[3]).all()
    # the neighbour's yaw differs from frame 3's true yaw, so the filled joints are only close
    assert np.abs(r.poses[[0, 1, 2, 4]] - X[[0, 1, 2, 4]]).max() < 1e-6


# ---------------------------------------------------------------------- world up
def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def test_up_from_rig_by_default(scene):
    """The default up is the rig's (cameras agree on +z): same result as up given, source recorded."""
    p, prior, _ = _noisy(scene, sigma=3.0)
    r = triangulate(p, prior=prior)
    assert r.params["up_source"] == "rig" and r.summary["up_source"] == "rig"
    np.testing.assert_array_equal(r.params["up"], [0, 0, 1])
    g = triangulate(p, prior=prior, up=[0, 0, 1])
    assert g.params["up_source"] == "given"
    np.testing.assert_array_equal(r.poses, g.poses)


def test_up_leaning_subject_and_tilted_y_up_rig(skel, scene):
    """A subject leaning 30° (the pose estimate is off +z) seen by cameras looking down 35°,
    in a y-up world tilted 10° about the vertical axis: up still comes out exact from the rig."""
    _, prior, _ = scene
    canon, _ = subspace_poses(skel, 30, 6, seed=1, coef_seed=8)
    X = place(canon, seed=5)
    root = X[:, skel.root : skel.root + 1]
    X = (X - root) @ _rot_x(np.deg2rad(30)).T + root  # every frame leans 30° towards -y (world)
    from ppp_toolkit.demo import ring_rig
    from ppp_toolkit.priors.canonical import estimate_up

    rig = ring_rig(4, radius_mm=3500.0, height_mm=3400.0)  # ~35° down onto the subject
    assert np.degrees(np.arccos(estimate_up(X, skel) @ [0, 0, 1])) > 20  # the poses alone mislead
    p = predictions(X, rig, skel, seed=3, noise_px=1.0)
    r = triangulate(p, prior=prior)
    assert r.params["up_source"] == "rig"
    np.testing.assert_array_equal(r.params["up"], [0, 0, 1])
    # the same scene in a y-up world (z -> y) with a yaw: up = +y, poses move with the world
    a = 0.4
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    R = Ry @ _rot_x(-np.pi / 2)  # z -> +y, then a turn about y
    t = np.array([100.0, 0.0, -2000.0])
    moved = triangulate(_moved(p, R, t), prior=prior)
    assert moved.params["up_source"] == "rig"
    np.testing.assert_allclose(moved.params["up"], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(moved.poses, r.poses @ R.T + t, atol=1e-6)


def test_up_falls_back_to_poses_when_cameras_disagree(scene):
    """Cameras rolled 0/90/180/270° about their axes have no common image-up: the poses decide."""
    p, prior, X = scene
    cams = []
    for i, c in enumerate(p.rig.cameras):
        a = i * np.pi / 2
        roll = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        cams.append(replace(c, R=roll @ c.R, t=roll @ c.t, rvec=None))
    rig = Rig(tuple(cams), p.rig.units)
    from ppp_toolkit.triangulation import rig_up

    assert rig_up(p.rig) is not None and rig_up(rig) is None
    q = predictions(X, rig, p.skeleton, seed=3)
    r = triangulate(q, prior=prior)
    assert r.params["up_source"] == "poses"
    np.testing.assert_array_equal(r.params["up"], [0, 0, 1])


def test_up_pose2sim_demo_is_plus_z(data):
    """Real rig: the Pose2Sim demo's subject leans (the pose estimate is 25° off), the cameras give +z."""
    from ppp_toolkit.io.openpose import read_openpose

    demo = data / "pose2sim-demo"
    p, _ = read_openpose([demo / "openpose-body25b"], demo / "calibration.toml", "body25b", "h36m17", 0.3, fps=60)
    r = triangulate(p)
    assert r.params["up_source"] == "rig"
    np.testing.assert_array_equal(r.params["up"], [0, 0, 1])
