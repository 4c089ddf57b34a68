"""Spatio-temporal HT (``method="sht"``): the solver against a dense direct solve, the temporal
weight's meaning at any frame rate, windows equal to the whole-sequence solve, gaps, rigid-motion
equivariance and unit invariance, accuracy on real motion, the config and the CLI."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.triangulation import spatiotemporal as st
from ppp_toolkit.triangulation import triangulate
from ppp_toolkit.triangulation.holistic import _FULL, dense_matrix

from .test_holistic import _moved, _rand_rot


# ----------------------------------------------------------------------------- pieces
@pytest.mark.parametrize("order", [1, 2])
def test_temporal_operator_is_the_normal_matrix_of_the_differences(order):
    n = 9
    D = np.diff(np.eye(n), n=order, axis=0)  # (n - k, n): the k-th differences
    Y = np.random.default_rng(0).normal(size=(2, 3, n))
    np.testing.assert_allclose(st.temporal_op(Y, order), Y @ (D.T @ D), atol=1e-12)
    K = D.T @ D
    bands = st.ltl_bands(n, order)
    for j in range(order + 1):
        np.testing.assert_array_equal(bands[j, : n - j], np.diag(K, j))
        assert not bands[j, n - j :].any()


@pytest.mark.parametrize("order", [1, 2])
@pytest.mark.parametrize("n", [1, 2, 3, 17, 200])
def test_preconditioner_is_the_exact_banded_inverse_and_the_twins_agree(order, n):
    """``(λ_c I + μ K)⁻¹`` per channel: numba (LDLᵀ) and numpy (LAPACK) against a dense solve."""
    rng = np.random.default_rng(n + order)
    N = 7
    lam = rng.uniform(0.01, 5.0, N)
    mu = 37.0
    K = np.diff(np.eye(n), n=order, axis=0).T @ np.diff(np.eye(n), n=order, axis=0) if n > order else np.zeros((n, n))
    r = rng.normal(size=(n, N))
    ref = np.stack([np.linalg.solve(lam[c] * np.eye(n) + mu * K, r[:, c]) for c in range(N)], axis=1)
    for backend in ("numpy", "numba"):
        got = st._Precond(lam, mu, order, n, backend)(r.copy())
        np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-12 * np.abs(ref).max())


@pytest.mark.parametrize("fps", [30.0, 60.0, 120.0])
@pytest.mark.parametrize("order", [1, 2])
def test_cutoff_means_half_gain_at_any_frame_rate(fps, order):
    assert st.lowpass_gain(4.0, fps, 4.0, order) == pytest.approx(0.5, abs=1e-12)
    assert st.lowpass_gain(0.0, fps, 4.0, order) == 1.0
    assert st.lowpass_gain(12.0, fps, 4.0, order) < 0.5 < st.lowpass_gain(2.0, fps, 4.0, order)
    with pytest.raises(InputError, match="fps/2"):
        st.kappa(fps / 2, fps, order)


def _dense_system(A6, Pp, mu, order, c, s):
    """The whole window's matrix in the canonical frames (frame-major blocks of 3J)."""
    _, J, n = A6.shape
    N = 3 * J
    M = np.zeros((n * N, n * N))
    blocks = dense_matrix(A6, Pp)
    for t in range(n):
        M[t * N : (t + 1) * N, t * N : (t + 1) * N] = blocks[t]
    # temporal term: R_t (LᵀL ⊗ I) R_uᵀ with the per-frame yaw, per joint (coordinate-major)
    D = np.diff(np.eye(n), n=order, axis=0)
    L = D.T @ D
    R = np.stack([np.array([[ci, si, 0], [-si, ci, 0], [0, 0, 1]]) for ci, si in zip(c, s)])
    for t in range(n):
        for u in range(n):
            if L[t, u] == 0:
                continue
            B = mu * L[t, u] * (R[t] @ R[u].T)  # (3, 3) on the coordinates
            for j in range(J):
                idx_t = t * N + np.arange(3) * J + j
                idx_u = u * N + np.arange(3) * J + j
                M[np.ix_(idx_t, idx_u)] += B
    return M


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("order", [1, 2])
def test_window_solver_agrees_with_a_dense_solve(order, backend):
    rng = np.random.default_rng(3)
    J, n = 4, 12
    N = 3 * J
    G = rng.normal(size=(6, J, n, 3, 3))
    A = np.einsum("...ij,...kj->...ik", G[0], G[0]) * 0.1  # SPD 3x3 per joint and frame
    A6 = np.stack([A[..., r, c] for r, c in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))])
    A6[:, 1, 5] = 0.0  # a joint with no data in one frame
    Q = rng.normal(size=(N, N))
    Pp = Q @ Q.T / N
    th = np.cumsum(rng.normal(0, 0.05, n))
    c, s = np.cos(th), np.sin(th)
    rhs = rng.normal(size=(3, J, n))
    mu = 3.7
    Z, steps = st.solve_window(
        A6, rhs, Pp, mu, order, c, s, np.zeros_like(rhs), tol=1e-12, max_iter=500, backend=backend
    )
    M = _dense_system(A6, Pp, mu, order, c, s)
    ref = np.linalg.solve(M, rhs.transpose(2, 0, 1).reshape(-1)).reshape(n, 3, J).transpose(1, 2, 0)
    np.testing.assert_allclose(Z, ref, atol=1e-8)
    assert 0 < steps < 100
    assert A6[_FULL].shape == (3, 3, J, n)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_without_temporal_and_bone_terms_the_window_is_per_frame_ht(backend):
    """μ = β = 0: the window's system falls apart into the frames' own HT systems (HT's
    ``dense_matrix``: data blocks + the prior's fixed matrix), each solved alone, to 1e-6 mm."""
    rng = np.random.default_rng(5)
    J, n = 5, 9
    N = 3 * J
    G = rng.normal(size=(J, n, 3, 3))
    A = np.einsum("...ij,...kj->...ik", G, G) * 0.2
    A6 = np.stack([A[..., r, c] for r, c in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))])
    B = rng.normal(size=(N, N))
    Pp = B @ B.T / N  # the prior's fixed matrix (β = 0: no bone part)
    th = rng.normal(0, 0.3, n)
    c, s = np.cos(th), np.sin(th)
    rhs = rng.normal(size=(3, J, n)) * 100.0
    Z, _ = st.solve_window(A6, rhs, Pp, 0.0, 2, c, s, np.zeros_like(rhs), tol=1e-13, max_iter=500, backend=backend)
    blocks = dense_matrix(A6, Pp)  # (n, 3J, 3J) coordinate-major, HT's per-frame matrices
    ref = np.stack([np.linalg.solve(blocks[t], rhs[:, :, t].reshape(N)) for t in range(n)], axis=-1)
    np.testing.assert_allclose(Z.reshape(N, n), ref, atol=1e-6)


# ----------------------------------------------------------------------------- real motion
@pytest.fixture(scope="module")
def real(data):
    from ppp_toolkit.io.calibration import read_h36m_json
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.simulate import simulate_predictions

    poses = import_mocap([data / "cmu-asfamc" / "35"], fps=30.0)  # one trial, 90 frames
    rig = read_h36m_json(data / "cameras" / "h36m-camera-parameters.json", "S9")
    return simulate_predictions(poses, rig, "typical", seed=0)


def _mpjpe(X, gt):
    return float(np.nanmean(np.linalg.norm(X - gt, axis=-1)))


def test_beats_per_frame_ht_and_smoothing_on_real_motion(real):
    from ppp_toolkit.triangulation.temporal import smooth_poses

    ht = triangulate(real, method="ht")
    sht = triangulate(real, method="sht")
    sm = smooth_poses(ht.poses, real.fps, 3.0, frame_index=real.frame_index)
    e_ht, e_sht, e_sm = (_mpjpe(X, real.joints3d_gt) for X in (ht.poses, sht.poses, sm))
    assert e_sht < 0.75 * e_ht and e_sht < e_sm, (e_ht, e_sm, e_sht)
    T = sht.summary["temporal"]
    assert T["sequences"] == 1 and T["windows"] == T["rounds"] == 3 and 0 < T["cg_steps_max"] < 200
    assert T["cg_unconverged"] == 0
    assert sht.params["temporal"]["cutoff_hz"] == st.DEFAULTS["cutoff_hz"]
    # bones: the sequence's own lengths are held much more tightly than per frame
    sk = real.skeleton
    bl = lambda X: np.linalg.norm(X[:, sk.bones[:, 1]] - X[:, sk.bones[:, 0]], axis=-1)  # noqa: E731
    assert np.median(bl(sht.poses).std(0)) < 0.5 * np.median(bl(ht.poses).std(0))
    # reprojection errors are those of the poses returned
    from ppp_toolkit.triangulation.pipeline import reprojection_errors

    e, fields = reprojection_errors(sht.poses, real, np.isfinite(sht.reproj_error))
    np.testing.assert_allclose(e, sht.reproj_error, atol=1e-9)
    assert sht.summary["mean_reproj_px"] == pytest.approx(fields["mean_reproj_px"])


@pytest.mark.parametrize(
    "opts",
    [{}, {"robust": False}, {"robust_kernel": "huber"}, {"normalization": "metric"}, {"robust_scale": 0.004}],
    ids=["default", "no-robust", "huber", "metric", "fixed-scale"],
)
def test_numpy_reference_and_compiled_twin_agree(real, opts):
    """The compiled linearisation (depth factor, IRLS weights, normal equations, yaw) and window
    CG against the numpy reference, for every data-term option; a missed joint and a frame with
    no data (bridged) on the way."""
    from dataclasses import replace

    kp = real.keypoints2d.copy()
    kp[10, :, 3] = np.nan  # a joint missed in every view
    kp[20] = np.nan  # a frame with no data
    pred = replace(real, keypoints2d=kp)
    fast = triangulate(pred, method="sht", **opts)
    ref = triangulate(pred, method="sht", backend="numpy", **opts)
    assert fast.summary["backend"] == "numba" and ref.summary["backend"] == "numpy"
    assert fast.summary["temporal"]["bridged_frames"] == ref.summary["temporal"]["bridged_frames"] == 1
    np.testing.assert_allclose(ref.poses, fast.poses, atol=1e-6)  # float rounding only


def test_threads_give_the_same_result_on_long_sequences(real):
    """Sequences run on the pipeline's thread pool, each long enough (> 2 x 256 frames) that
    the compiled undistortion would split it over that same pool: it must not wait on the pool
    from inside one of its tasks (a deadlock), and the result does not depend on the threads."""
    rep = lambda a: np.concatenate([a] * 12)  # noqa: E731 - 1080 frames, two sequences of 540
    big = replace(real, keypoints2d=rep(real.keypoints2d), confidence=rep(real.confidence), joints3d_gt=None,
                  keypoints2d_gt=None, frame_index=None, subject=None, action=np.repeat(["a", "b"], 540))  # fmt: skip
    r1 = triangulate(big, method="sht", threads=1)
    r2 = triangulate(big, method="sht", threads=2)
    assert r2.summary["temporal"]["sequences"] == 2 and r2.summary["threads"] == 2
    np.testing.assert_array_equal(r1.poses, r2.poses)


def test_windows_equal_the_whole_sequence(real):
    whole = triangulate(real, method="sht")
    win = triangulate(real, method="sht", temporal_window=64, temporal_overlap=20)  # 4 windows per round
    assert win.summary["temporal"]["windows"] > whole.summary["temporal"]["windows"]
    assert np.abs(win.poses - whole.poses).max() <= 0.1


def test_gaps_are_bridged_and_ends_stay_nan(real):
    kp = real.keypoints2d.copy()
    conf = real.confidence.copy()
    kp[40:44] = np.nan  # four frames nobody sees
    conf[40:44] = 0
    kp[:3] = np.nan  # the first three frames too
    conf[:3] = 0
    p = replace(real, keypoints2d=kp, confidence=conf)
    ht = triangulate(p, method="ht")
    assert np.isnan(ht.poses[40:44]).all()
    r = triangulate(p, method="sht")
    assert np.isnan(r.poses[:3]).all() and not r.filled[:3].any()  # before the first seen frame
    assert np.isfinite(r.poses[3:]).all()
    assert r.filled[40:44].all() and r.summary["temporal"]["bridged_frames"] == 4
    assert _mpjpe(r.poses[40:44], real.joints3d_gt[40:44]) < 40.0  # bridged by the neighbours in time
    assert np.isnan(r.reproj_error[40:44]).all()  # no detection there to compare with


def test_rigid_motion_equivariance_and_unit_invariance(real):
    rng = np.random.default_rng(11)
    R, t = _rand_rot(rng), rng.normal(0, 2000, 3)
    base = triangulate(real, method="sht", up=[0, 0, 1])
    moved = triangulate(_moved(real, R, t), method="sht", up=R @ [0, 0, 1])
    np.testing.assert_allclose(moved.poses, base.poses @ R.T + t, atol=1e-4)
    metres = triangulate(replace(real, rig=real.rig.in_units("m")), method="sht", up=[0, 0, 1])
    np.testing.assert_allclose(metres.poses, base.poses, atol=1e-4)


def test_sequences_are_solved_apart(real):
    F = real.keypoints2d.shape[0]
    two = replace(real, action=np.array(["a"] * 45 + ["b"] * (F - 45)))
    kw = dict(method="sht", robust_scale=0.01, adapt=False)  # nothing measured across sequences
    r = triangulate(two, **kw)
    assert r.summary["temporal"]["sequences"] == 2
    first = triangulate(_head(real, 45), **kw)
    # equal up to the call-wide confidence scale (measured over all frames): <= 0.03 mm here,
    # while a temporal coupling across the boundary would move the frames next to it by mm
    np.testing.assert_allclose(r.poses[:45], first.poses, atol=0.05)


def _head(p, n):
    sl = slice(0, n)
    return replace(
        p,
        keypoints2d=p.keypoints2d[sl],
        confidence=p.confidence[sl],
        joints3d_gt=p.joints3d_gt[sl],
        frame_index=None if p.frame_index is None else p.frame_index[sl],
        subject=None if p.subject is None else np.asarray(p.subject)[sl],
        action=None if p.action is None else np.asarray(p.action)[sl],
    )


def test_config_ranges_and_other_methods():
    from ppp_toolkit.triangulation import TriangulationConfig

    with pytest.raises(InputError, match="bone_weight: method 'ht' has no temporal term"):
        TriangulationConfig(method="ht", bone_weight=1.0)
    with pytest.raises(InputError, match="temporal_order: expected 1 or 2"):
        TriangulationConfig(method="sht", temporal_order=3)
    with pytest.raises(InputError, match="temporal_cutoff"):
        TriangulationConfig(method="sht", temporal_cutoff=-1)
    with pytest.raises(InputError, match="overlap < window/2"):
        TriangulationConfig(method="sht", temporal_window=32, temporal_overlap=16).temporal()
    with pytest.raises(InputError, match="prior_weight: method 'at' has no temporal term"):
        TriangulationConfig(method="at", prior_weight=0.5)
    with pytest.raises(InputError, match=r"prior_weight: expected a factor on λ in \[0, "):
        TriangulationConfig(method="sht", prior_weight=-0.1)
    assert TriangulationConfig(method="sht").temporal()["order"] == st.DEFAULTS["order"]
    assert TriangulationConfig(method="sht", prior_weight=1).temporal()["prior_weight"] == 1.0


def test_cli_sht(real, tmp_path):
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app
    from ppp_toolkit.io.formats import read_poses, write_predictions

    src = tmp_path / "pred.npz"
    write_predictions(src, real)
    runner = CliRunner()
    out = tmp_path / "sht.npz"
    r = runner.invoke(app, ["triangulate", str(src), "--method", "sht", "--temporal-cutoff", "5", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "temporal term (sht)" in r.output and "cut-off 5 Hz" in r.output
    P = read_poses(out)
    assert P.meta["temporal"]["cutoff_hz"] == 5.0 and P.meta["method"] == "sht"
    assert _mpjpe(P.joints3d, real.joints3d_gt) < _mpjpe(triangulate(real, method="ht").poses, real.joints3d_gt)
    r = runner.invoke(
        app, ["triangulate", str(src), "--method", "sht", "--temporal-order", "3", "--out", str(tmp_path / "x.npz")]
    )
    assert r.exit_code == 2 and "--temporal-order: expected 1 or 2" in r.output
    assert not (tmp_path / "x.npz").exists()
    r = runner.invoke(
        app, ["triangulate", str(src), "--temporal-cutoff", "99", "--method", "sht", "--out", str(tmp_path / "y.npz")]
    )
    assert r.exit_code == 2 and "fps/2" in r.output


def test_online_is_causal_and_close_to_offline(real):
    lag = 3
    on = triangulate(real, method="sht", temporal_lag=lag)
    off = triangulate(real, method="sht")
    ht = triangulate(real, method="ht")
    gt = real.joints3d_gt
    assert _mpjpe(on.poses, gt) < 0.8 * _mpjpe(ht.poses, gt)
    assert _mpjpe(on.poses, gt) < _mpjpe(off.poses, gt) + 3.0
    T = on.summary["temporal"]
    assert T["lag"] == lag and T["windows"] == real.keypoints2d.shape[0] and T["latency_ms"]["median"] > 0
    # causality: detections after t + lag do not change the output at t (fixed calibration:
    # the per-frame stage's scale and self-calibrated mean are measured over the whole input)
    kw = dict(method="sht", temporal_lag=lag, robust_scale=0.01, adapt=False, confidence_reference=0)
    a = triangulate(real, **kw)
    kp = real.keypoints2d.copy()
    kp[50:] += np.random.default_rng(0).normal(0, 20, kp[50:].shape)
    b = triangulate(replace(real, keypoints2d=kp), **kw)
    np.testing.assert_array_equal(a.poses[: 50 - lag], b.poses[: 50 - lag])
    assert np.abs(a.poses[50:] - b.poses[50:]).max() > 1.0


def test_cli_online(real, tmp_path):
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app
    from ppp_toolkit.io.formats import read_poses, write_predictions

    src = tmp_path / "pred.npz"
    write_predictions(src, real)
    out = tmp_path / "on.npz"
    r = CliRunner().invoke(app, ["triangulate", str(src), "--method", "sht", "--lag", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "online (causal)" in r.output and "lag 2 frame(s) = 67 ms" in r.output
    assert read_poses(out).meta["temporal"]["lag"] == 2
    r = CliRunner().invoke(app, ["triangulate", str(src), "--lag", "2", "--out", str(tmp_path / "x.npz")])
    assert r.exit_code == 2 and "--lag: method 'ht' has no temporal term" in r.output


# ----------------------------------------------------------------------------- limits of the model
@pytest.fixture(scope="module")
def glide(data):
    """One real pose (CMU 35, frame 0) gliding at a constant 1.2 m/s for 60 frames at 30 fps,
    seen without any detector error (the ``clean`` preset) by the Human3.6M S9 rig."""
    from ppp_toolkit.io.calibration import read_h36m_json
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.simulate import simulate_predictions

    poses = import_mocap([data / "cmu-asfamc" / "35"], fps=30.0)
    n = 60
    v = np.array([1200.0, -400.0, 0.0]) / 30.0  # mm per frame
    X = poses.joints3d[0][None] + np.arange(n)[:, None, None] * v
    glide = replace(poses, joints3d=X, subject=None, action=None, frame_index=None, extra={})
    rig = read_h36m_json(data / "cameras" / "h36m-camera-parameters.json", "S9")
    return simulate_predictions(glide, rig, "clean", seed=0)


def test_constant_velocity_passes_unchanged_with_k2_not_k1(glide):
    """The second difference of a constant-velocity trajectory is 0: with k = 2 (and no prior or
    bone pull) the joint solve gives the exact (noise-free) poses back; k = 1 holds velocity
    against the data and bends it."""
    kw = dict(method="sht", prior_weight=0.0, bone_weight=0.0, robust=False)
    gt = glide.joints3d_gt
    k2 = triangulate(glide, temporal_order=2, **kw)
    np.testing.assert_allclose(k2.poses, gt, atol=1e-6)
    k1 = triangulate(glide, temporal_order=1, **kw)
    assert _mpjpe(k1.poses, gt) > 1.0


def test_without_temporal_bone_and_prior_terms_it_is_the_per_frame_dlt(glide, monkeypatch):
    """μ = β = 0 and no prior: the joint system falls apart into the per-frame, per-joint
    weighted DLT, i.e. AT with the same rows (no robust re-weighting, metric rows), to 1e-6 mm
    (the window CG solved to 1e-10)."""
    noisy = replace(
        glide, keypoints2d=glide.keypoints2d + np.random.default_rng(2).normal(0, 2.0, glide.keypoints2d.shape)
    )
    monkeypatch.setattr(st, "kappa", lambda *a: 0.0)
    monkeypatch.setitem(st.DEFAULTS, "tol", 1e-10)
    kw = dict(robust=False, normalization="metric")
    r = triangulate(noisy, method="sht", prior_weight=0.0, bone_weight=0.0, **kw)
    at = triangulate(noisy, method="at", **kw)
    np.testing.assert_allclose(r.poses, at.poses, atol=1e-6)
    assert _mpjpe(r.poses, glide.joints3d_gt) > 1.0  # the noise is there (not a trivial agreement)
