"""Temporal smoothing of 3D trajectories (ppp_toolkit.triangulation.temporal) and `ppp triangulate --smooth`."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ppp_toolkit.errors import InputError
from ppp_toolkit.triangulation.temporal import butterworth_gain, smooth_poses, split_sequences

# every test here runs with each backend of triangulate() (see conftest.backend)
pytestmark = pytest.mark.usefixtures("backend")

FPS = 30.0


def _sine(F=400, f=1.0, amp=100.0, J=2, fps=FPS):
    t = np.arange(F) / fps
    X = np.zeros((F, J, 3))
    X[:, :, 0] = amp * np.sin(2 * np.pi * f * t)[:, None]
    X[:, :, 1] = 0.5 * amp * np.cos(2 * np.pi * 0.7 * f * t)[:, None] + np.arange(J)[None] * 200
    X[:, :, 2] = 1000.0
    return X


def _amplitude(y, f, fps=FPS, mid=slice(100, 300)):
    t = np.arange(len(y))[mid] / fps
    A = np.c_[np.sin(2 * np.pi * f * t), np.cos(2 * np.pi * f * t)]
    c = np.linalg.lstsq(A, y[mid], rcond=None)[0]
    return float(np.hypot(*c))


def test_constant_and_linear_unchanged_everywhere():
    F = 200
    X = np.empty((F, 3, 3))
    X[:, 0] = [10.0, -20.0, 900.0]  # constant
    X[:, 1] = np.arange(F)[:, None] * np.array([3.0, -1.5, 0.25]) + 100  # linear
    X[:, 2] = np.arange(F)[:, None] * 40.0  # fast linear
    for robust in (True, False):
        Y = smooth_poses(X, FPS, 3.0, robust=robust)
        np.testing.assert_allclose(Y, X, atol=1e-6)  # the line is removed before filtering: ends included


@pytest.mark.parametrize("cutoff", [2.0, 4.0, 6.0])
def test_sinusoid_pass_and_stop_follow_butterworth(cutoff):
    f_lo, f_hi = cutoff / 3, min(2 * cutoff, 14.0)
    for f, lo in ((f_lo, True), (f_hi, False)):
        X = np.zeros((400, 1, 3))
        X[:, 0, 0] = 100 * np.sin(2 * np.pi * f * np.arange(400) / FPS)
        Y = smooth_poses(X, FPS, cutoff, robust=False)
        a = _amplitude(Y[:, 0, 0], f) / 100
        g = butterworth_gain(f, FPS, cutoff)
        if lo:
            assert abs(a - 1) < 0.01
        else:
            assert a < 0.05
        assert a == pytest.approx(g, abs=2e-3)
    assert butterworth_gain(cutoff, FPS, cutoff) == pytest.approx(0.5)  # -6 dB zero-phase at the cut-off


def test_noise_std_drops():
    rng = np.random.default_rng(0)
    N = rng.normal(0, 10, (600, 17, 3))
    Y = smooth_poses(N, FPS, 3.0)
    assert Y.std() < 0.6 * N.std()
    X = _sine(600, 1.0, J=17)
    Yn = smooth_poses(X + N, FPS, 3.0)
    assert np.sqrt(np.mean((Yn - X) ** 2)) < 0.6 * np.sqrt(np.mean(N**2))


def test_isolated_spike_removed():
    X = _sine()
    Xs = X.copy()
    Xs[50, 1, 1] += 500.0
    Xs[200, 0, :] += [300.0, -300.0, 200.0]  # one more, on another joint and frame
    Y, info = smooth_poses(Xs, FPS, 4.0, return_info=True)
    assert info["outliers"] == 2
    assert np.abs(Y - smooth_poses(X, FPS, 4.0)).max() < 2.0
    assert np.abs(Y - X).max() < 3.0
    Yn = smooth_poses(Xs, FPS, 4.0, robust=False)  # without the robust step the spike smears
    assert np.abs(Yn - X)[45:56, 1].max() > 50.0


def test_no_false_outliers_on_noisy_motion():
    rng = np.random.default_rng(1)
    X = _sine(600, 2.0, J=17) + rng.normal(0, 10, (600, 17, 3))
    _, info = smooth_poses(X, FPS, 4.0, return_info=True)
    assert info["outliers"] < 0.001 * 600 * 17


def test_never_filtered_across_a_boundary():
    A, B = _sine(150), _sine(120, f=1.5) + 1000.0
    X = np.concatenate([A, B])
    lab = np.array(["a"] * 150 + ["b"] * 120)
    Y = smooth_poses(X, FPS, 3.0, sequences=lab)
    np.testing.assert_allclose(Y[:150], smooth_poses(A, FPS, 3.0), atol=1e-9)
    np.testing.assert_allclose(Y[150:], smooth_poses(B, FPS, 3.0), atol=1e-9)
    # two constant sequences with an offset stay exactly constant
    C = np.concatenate([np.zeros((80, 2, 3)), np.full((80, 2, 3), 500.0)])
    np.testing.assert_allclose(smooth_poses(C, FPS, 3.0, sequences=[0] * 80 + [1] * 80), C, atol=1e-9)
    # the same through frame_index: a jump larger than the usual step (4) splits
    fi = np.r_[np.arange(80) * 4, 10_000 + np.arange(80) * 4]
    np.testing.assert_allclose(smooth_poses(C, FPS, 3.0, frame_index=fi), C, atol=1e-9)
    assert split_sequences(160, None, fi) == [(0, 80), (80, 160)]
    assert split_sequences(160, None, np.arange(160) * 4) == [(0, 160)]
    assert split_sequences(6, ["x", "x", "y", "y", "x", "x"]) == [(0, 2), (2, 4), (4, 6)]
    # without labels the step would be smeared
    assert np.abs(smooth_poses(C, FPS, 3.0) - C).max() > 10


def test_nan_gaps_stay_nan_and_do_not_spread():
    X = _sine(300)
    Xn = X.copy()
    Xn[100:104, 0] = np.nan  # a 4-frame gap on joint 0
    Xn[:, 1][np.arange(300) % 50 == 7] = np.nan  # scattered single frames on joint 1
    Y = smooth_poses(Xn, FPS, 4.0)
    np.testing.assert_array_equal(np.isnan(Y), np.isnan(Xn))  # NaN in, NaN out; nowhere else
    ref = smooth_poses(X, FPS, 4.0)
    fin = np.isfinite(Y)
    assert np.abs(Y[fin] - ref[fin]).max() < 5.0  # the interpolated gap bends its neighbours a little
    far = np.r_[0:80, 125:300]  # ... only locally
    assert np.nanmax(np.abs(Y[far, 0] - ref[far, 0])) < 0.5
    # max_gap fills interior gaps up to that length, never the ends
    Xe = Xn.copy()
    Xe[:3, 0] = np.nan
    Yg, info = smooth_poses(Xe, FPS, 4.0, max_gap=4, return_info=True)
    assert np.isnan(Yg[:3, 0]).all() and np.isfinite(Yg[3:, 0]).all() and np.isfinite(Yg[:, 1]).all()
    assert (
        np.abs(Yg[100:104, 0] - ref[100:104, 0]).max() < 10.0
    )  # linear interpolation over a 4-frame gap of a 100 mm, 1 Hz sine
    Yg2 = smooth_poses(Xe, FPS, 4.0, max_gap=3)
    assert np.isnan(Yg2[100:104, 0]).all()
    # a joint missing everywhere, or with one valid frame, is returned as it was
    Xa = X.copy()
    Xa[:, 0] = np.nan
    Xa[5, 1] = X[5, 1]
    Xa[np.arange(300) != 5, 1] = np.nan
    Ya = smooth_poses(Xa, FPS, 4.0)
    np.testing.assert_array_equal(np.isnan(Ya), np.isnan(Xa))
    np.testing.assert_array_equal(Ya[5, 1], X[5, 1])


def test_rigid_motion_equivariance_and_unit_invariance():
    rng = np.random.default_rng(3)
    X = _sine(300, J=5) + rng.normal(0, 5, (300, 5, 3))
    X[40, 2] += 400.0
    X[90:93, 3] = np.nan
    R = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
    t = np.array([1500.0, -300.0, 2000.0])
    Y = smooth_poses(X, FPS, 4.0)
    Yr = smooth_poses(X @ R.T + t, FPS, 4.0)
    np.testing.assert_allclose(Yr, Y @ R.T + t, atol=1e-6)
    Ym = smooth_poses(X / 1000.0, FPS, 4.0)  # metres in, metres out
    np.testing.assert_allclose(Ym * 1000.0, Y, atol=1e-6, equal_nan=True)


def test_cutoff_means_the_same_at_any_fps():
    f = 1.0
    a = []
    for fps in (30.0, 120.0):
        F = int(14 * fps)
        X = np.zeros((F, 1, 3))
        X[:, 0, 0] = 100 * np.sin(2 * np.pi * f * 3 * np.arange(F) / fps)  # 3 Hz
        Y = smooth_poses(X, fps, 3.0, robust=False)
        a.append(_amplitude(Y[:, 0, 0], 3 * f, fps, mid=slice(F // 4, 3 * F // 4)) / 100)
    assert a[0] == pytest.approx(0.5, abs=0.03) and a[1] == pytest.approx(0.5, abs=0.01)


def test_short_sequences():
    X = _sine(40, J=1)
    lab = [0] * 2 + [1] * 10 + [2] * 28
    Y, info = smooth_poses(X, FPS, 4.0, sequences=lab, return_info=True)
    np.testing.assert_array_equal(Y[:2], X[:2])  # < 3 frames: unchanged
    assert np.isfinite(Y).all()
    assert info["unfiltered_sequences"] == 1 and info["reduced_padding_sequences"] == 1
    np.testing.assert_allclose(smooth_poses(np.ones((5, 1, 3)), FPS, 4.0), 1.0, atol=1e-9)


def test_bad_input():
    X = np.zeros((50, 2, 3))
    with pytest.raises(InputError, match="cutoff"):
        smooth_poses(X, 30.0, 15.0)
    with pytest.raises(InputError, match="cutoff"):
        smooth_poses(X, 30.0, 0.0)
    with pytest.raises(InputError, match="method"):
        smooth_poses(X, 30.0, 4.0, method="kalman")
    with pytest.raises(InputError, match="shape"):
        smooth_poses(np.zeros((50, 2)), 30.0, 4.0)
    with pytest.raises(InputError, match="sequences"):
        smooth_poses(X, 30.0, 4.0, sequences=[0] * 49)


# ----------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def small_preds(data, tmp_path_factory):
    from ppp_toolkit.io.calibration import read_h36m_json
    from ppp_toolkit.io.formats import write_predictions
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.simulate import simulate_predictions

    d = tmp_path_factory.mktemp("smooth")
    poses = import_mocap([data / "cmu-asfamc" / "35"], fps=30.0)  # one trial, 90 frames
    rig = read_h36m_json(data / "cameras" / "h36m-camera-parameters.json", "S9")
    pred = simulate_predictions(poses, rig, "typical", seed=0)
    F = pred.keypoints2d.shape[0]
    pred = replace(pred, action=np.array(["t1"] * (F // 2) + ["t2"] * (F - F // 2)))  # two "trials"
    out = d / "pred.npz"
    write_predictions(out, pred)
    return out, pred


def test_cli_smooth_option(small_preds, tmp_path):
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app
    from ppp_toolkit.io.formats import read_poses

    path, pred = small_preds
    runner = CliRunner()
    raw, sm = tmp_path / "raw.npz", tmp_path / "sm.npz"
    r = runner.invoke(app, ["triangulate", str(path), "--out", str(raw), "--method", "at"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app, ["triangulate", str(path), "--out", str(sm), "--method", "at", "--smooth", "4", "--smooth-order", "2"]
    )
    assert r.exit_code == 0, r.output
    assert "smoothing" in r.output
    P0, P1 = read_poses(raw), read_poses(sm)
    assert P1.meta["smooth"]["cutoff_hz"] == 4.0 and P1.meta["smooth"]["order"] == 2
    assert P1.meta["smooth"]["sequences"] == 2
    assert "smooth" not in P0.meta or not P0.meta["smooth"]
    expect = smooth_poses(P0.joints3d, pred.fps, 4.0, sequences=pred.action, frame_index=pred.frame_index, order=2)
    np.testing.assert_allclose(P1.joints3d, expect, atol=1e-3)
    # the stored and printed reprojection errors are those of the smoothed poses
    from ppp_toolkit.triangulation.pipeline import reprojection_errors

    used = np.isfinite(P0.extra["reproj_error"])
    np.testing.assert_array_equal(np.isfinite(P1.extra["reproj_error"]), used)
    e_sm, fields = reprojection_errors(P1.joints3d, pred, used)
    np.testing.assert_allclose(P1.extra["reproj_error"], e_sm, rtol=1e-6, atol=1e-4)  # float32 in the file
    assert P1.meta["summary"]["mean_reproj_px"] == pytest.approx(fields["mean_reproj_px"])
    assert P1.meta["summary"]["mean_reproj_px"] > P0.meta["summary"]["mean_reproj_px"]  # smoothing moves off the rays
    for v in fields["mean_reproj_px_per_camera"].values():
        assert f"{v:.2f} px" in r.output
    gt = pred.joints3d_gt
    e0 = np.nanmean(np.linalg.norm(P0.joints3d - gt, axis=-1))
    e1 = np.nanmean(np.linalg.norm(P1.joints3d - gt, axis=-1))
    assert e1 < e0
    r = runner.invoke(
        app, ["triangulate", str(path), "--out", str(tmp_path / "bad.npz"), "--method", "at", "--smooth", "20"]
    )
    assert (
        r.exit_code == 2 and "cutoff" in r.output
    )  # --smooth out of range: a usage error and not (tmp_path / "bad.npz").exists()
