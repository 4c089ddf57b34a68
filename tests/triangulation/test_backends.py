"""The compiled (numba) backend of ``triangulate`` against the numpy reference.

The two implement the same algorithm; they differ by float rounding and by where each
stops its conjugate-gradient iteration (both below ``tol`` = 1e-7 mm).  The other tests of
this folder run with each backend as the default (``conftest.backend``); these compare them
directly, on real motion through the real Human3.6M S9 rig.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.calibration import read_rig
from ppp_toolkit.triangulation import kernels, triangulate

from .tri_synth import distorted_ring

CONFIGS = [
    dict(method="lt"),
    dict(method="at", robust=False),
    dict(method="at", robust=True),
    dict(method="ht", robust=False),
    dict(method="ht"),
    dict(method="ht", rooting="at"),
    dict(method="ht", normalization="metric", robust_kernel="huber"),
    dict(method="ht", min_views=3),
]


@pytest.fixture(scope="module")
def real_preds(data):
    """Subject 03 trial 1 at 30 fps (~ 400 frames) through the S9 rig, typical noise."""
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.simulate import simulate_predictions

    d = data / "cmu-asfamc" / "03"
    poses = import_mocap([d / "03.asf", d / "03_01.amc"], fps=30.0)
    rig = read_rig(data / "cameras" / "h36m-camera-parameters.json", "S9")
    return simulate_predictions(poses, rig, "typical", seed=4)


def _compare(a, b, atol_mm):
    assert np.array_equal(np.isnan(a.poses), np.isnan(b.poses))
    assert np.array_equal(a.filled, b.filled)
    assert np.array_equal(a.n_views, b.n_views)
    assert np.array_equal(np.isnan(a.reproj_error), np.isnan(b.reproj_error))
    assert np.nanmax(np.abs(a.poses - b.poses)) < atol_mm
    assert np.nanmax(np.abs(a.reproj_error - b.reproj_error)) < 1e-4  # px
    for k in ("frames", "nan_frames", "nan_joints", "filled_joints", "undistort_fallbacks"):
        assert a.summary[k] == b.summary[k], k
    assert a.params == b.params


CASES = [
    pytest.param(
        cfg, views, id=f"{'4' if views is None else '2'} views " + " ".join(f"{k}={v}" for k, v in cfg.items())
    )
    for views in (None, [0, 1])
    for cfg in CONFIGS
    if views is None or cfg.get("min_views", 2) <= len(views)
]


@pytest.mark.parametrize("cfg, views", CASES)
def test_backends_agree_on_real_data(real_preds, cfg, views):
    p = real_preds
    if views is not None:
        p = replace(
            p,
            keypoints2d=p.keypoints2d[:, views],
            confidence=p.confidence[:, views],
            rig=p.rig.select(views),
            keypoints2d_gt=None,
        )
    a = triangulate(p, backend="numpy", **cfg)
    b = triangulate(p, backend="numba", **cfg)
    assert b.summary["backend"] == "numba" and a.summary["backend"] == "numpy"
    # robust AT re-weights six times: rounding is amplified on the few ill-conditioned
    # two-ray joints, still far below a micrometre
    _compare(a, b, 1e-4)
    gt = p.joints3d_gt
    ea = np.nanmean(np.linalg.norm(a.poses - gt, axis=-1))
    eb = np.nanmean(np.linalg.norm(b.poses - gt, axis=-1))
    assert abs(ea - eb) < 1e-5


@pytest.mark.parametrize("method", ["at", "ht"])
def test_result_does_not_depend_on_threads(real_preds, method, monkeypatch):
    from ppp_toolkit.triangulation.backends import numba as numba_backend

    monkeypatch.setattr(numba_backend, "MIN_FRAMES_PER_SLICE", 7)  # 3 threads -> 6 slices of ~70 frames
    one = triangulate(real_preds, method=method, backend="numba", threads=1)
    three = triangulate(real_preds, method=method, backend="numba", threads=3)
    assert (one.summary["threads"], three.summary["threads"]) == (1, 3)
    assert np.array_equal(one.poses, three.poses, equal_nan=True)
    assert np.array_equal(one.reproj_error, three.reproj_error, equal_nan=True)
    assert np.array_equal(one.filled, three.filled)
    assert one.summary["mean_reproj_px"] == pytest.approx(three.summary["mean_reproj_px"], rel=1e-12)


def test_chunks_do_not_change_the_result(real_preds):
    """Chunks cut at multiples of the HT group: identical; elsewhere other frames share a
    group's BLAS product, which may only change the rounding."""
    from ppp_toolkit.triangulation.kernels import HT_GROUP

    b = triangulate(real_preds, backend="numba")
    a = triangulate(real_preds, backend="numba", chunk_frames=2 * HT_GROUP)
    assert np.array_equal(a.poses, b.poses, equal_nan=True)
    a = triangulate(real_preds, backend="numba", chunk_frames=97, block_frames=13)
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-9)


def test_undistort_kernel_matches_camera_over_the_whole_image(data):
    """Every pixel of every S9 camera and of a strongly distorted synthetic rig: the kernel
    equals ``Camera.undistort_points`` (50 Newton steps to 1e-12) to 1e-9 px."""
    for rig in (read_rig(data / "cameras" / "h36m-camera-parameters.json", "S9"), distorted_ring()):
        V = len(rig)
        w, h = rig.cameras[0].image_size
        g = np.stack(np.meshgrid(np.linspace(0, w, 120), np.linspace(0, h, 90)), -1).reshape(-1, 1, 2)
        kp = np.ascontiguousarray(np.broadcast_to(g[:, None], (g.shape[0], V, 1, 2)))
        kp[5, 1, 0] = np.nan
        K = np.stack([c.K for c in rig.cameras])
        dist = np.stack([c.dist for c in rig.cameras])
        x = np.empty(kp.shape[:3])
        y = np.empty(kp.shape[:3])
        failed = np.empty(kp.shape[:3], bool)
        kernels.undistort(kp, K, dist, np.any(dist != 0, axis=1), kernels.UNDISTORT_RESIDUAL, x, y, failed)
        assert not failed.any()
        assert np.isnan(x[5, 1, 0]) and np.isnan(y[5, 1, 0])
        ideal = rig.undistort(kp)
        back_u = K[None, :, None, 0, 0] * x + K[None, :, None, 0, 1] * y + K[None, :, None, 0, 2]
        back_v = K[None, :, None, 1, 1] * y + K[None, :, None, 1, 2]
        ok = np.isfinite(ideal).all(-1)
        assert np.abs(back_u[ok] - ideal[ok][:, 0]).max() < 1e-9
        assert np.abs(back_v[ok] - ideal[ok][:, 1]).max() < 1e-9


def test_points_the_kernel_cannot_undistort_go_to_the_camera(skel):
    """A lens whose model folds over (``k1 = -0.6``: the distorted radius peaks at 0.497):
    the kernel's Newton iteration does not converge for a point at radius 0.7, it flags it,
    ``triangulate`` hands it to the camera's own method, and both backends give the same
    poses."""
    from ppp_toolkit.io.formats import Predictions

    from .tri_synth import place, subspace_poses

    rig = distorted_ring()
    rig = replace(rig, cameras=tuple(replace(c, dist=np.array([-0.6, 0.0, 0.0, 0.0, 0.0])) for c in rig.cameras))
    canon, _ = subspace_poses(skel, 20, 6, seed=5)
    X = place(canon, seed=6)
    kp = rig.project(X)
    K = rig.cameras[1].K
    kp[7, 1, 9] = K[:2, :2] @ [0.0, -0.7] + K[:2, 2]  # beyond the fold
    p = Predictions(kp, np.ones(kp.shape[:3]), rig, skel)
    a = triangulate(p, method="at", backend="numpy")
    b = triangulate(p, method="at", backend="numba")
    assert b.summary["undistort_fallbacks"] == 1
    assert np.array_equal(np.isnan(a.poses), np.isnan(b.poses))
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-6)
    others = np.ones(X.shape[:2], bool)
    others[7, 9] = False
    np.testing.assert_allclose(b.poses[others], X[others], atol=1e-6)


@pytest.mark.parametrize(
    "kw, match",
    [(dict(backend="cuda"), "backend: expected one of numba, numpy"), (dict(threads=-1), "threads: expected >= 0")],
)
def test_bad_backend_options(real_preds, kw, match):
    with pytest.raises(InputError, match=match):
        triangulate(real_preds, method="at", **kw)


def test_kernels_work_without_a_writable_cache(tmp_path):
    """A read-only install with no writable numba cache directory: the kernels compile in
    the process (no disk cache) instead of failing at import."""
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent("""
        import numba.core.caching as caching
        class NoLocator(caching.FunctionCache):
            def __init__(self, py_func):
                raise RuntimeError("cannot cache function: no locator available")
        caching.FunctionCache = NoLocator
        import numpy as np
        from ppp_toolkit.triangulation import kernels
        assert kernels._OPTS["cache"] is False
        kp = np.full((3, 2, 1, 2), 500.0)
        K = np.tile(np.array([[1000.0, 0, 500], [0, 1000, 500], [0, 0, 1]]), (2, 1, 1))
        x = np.empty((3, 2, 1)); y = np.empty((3, 2, 1)); failed = np.empty((3, 2, 1), bool)
        kernels.undistort(kp, K, np.zeros((2, 5)), np.zeros(2, bool), 1e-12, x, y, failed)
        assert np.all(x == 0) and np.all(y == 0) and not failed.any()
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "ok"


def test_cache_ready_after_a_call(real_preds):
    from ppp_toolkit.triangulation.kernels import _OPTS, cache_ready

    triangulate(real_preds, backend="numba")
    assert cache_ready() is (True if _OPTS["cache"] else None)


def test_warm_up_uses_the_signatures_of_triangulate(real_preds):
    """warm_up() compiles exactly what triangulate() calls: no second specialisation."""
    kernels.warm_up()
    triangulate(real_preds, backend="numba")
    triangulate(real_preds, method="lt", backend="numba", threads=1)
    for fn in (kernels.undistort, kernels.algebraic, kernels.holistic, kernels.finish):
        assert len(fn.signatures) == 1, fn.__name__


def test_reprojection_errors_reproduce_the_pipelines(scene):
    """pipeline.reprojection_errors (used after smoothing) equals the errors triangulate reports."""
    from ppp_toolkit.triangulation.pipeline import reprojection_errors

    preds, prior, _ = scene
    for method in ("lt", "at", "ht"):
        res = triangulate(preds, prior=prior, method=method)
        e, fields = reprojection_errors(res.poses, preds, np.isfinite(res.reproj_error))
        np.testing.assert_allclose(e, res.reproj_error, rtol=1e-7, atol=1e-7)
        assert fields["mean_reproj_px"] == pytest.approx(res.summary["mean_reproj_px"], rel=1e-6, abs=1e-8)
        for k, v in res.summary["mean_reproj_px_per_camera"].items():
            assert fields["mean_reproj_px_per_camera"][k] == pytest.approx(v, rel=1e-6, abs=1e-8)


@pytest.mark.parametrize("F", [1, 3])
def test_planes_leave_the_callers_confidences_alone(F):
    """The numpy backend squares the confidences of a block into its weights: a one-frame block,
    whose planes are a view of the caller's array, must not square the caller's values."""
    from ppp_toolkit.triangulation.backends.numpy import planes_from_normalized

    rng = np.random.default_rng(F)
    V, J = 3, 4
    conf = rng.uniform(0.1, 1.0, (F, V, J))
    conf[0, 1, 2] = np.nan
    before = conf.copy()
    x, y = rng.normal(size=(V, J * F)), rng.normal(size=(V, J * F))
    x[0, 0] = np.nan
    _, _, valid, c2, _ = planes_from_normalized(x, y, conf, lt=False)
    np.testing.assert_array_equal(conf, before)
    ref = np.transpose(before, (1, 2, 0)).reshape(V, J * F) ** 2
    ok = np.isfinite(ref)
    ok[0, 0] = False
    np.testing.assert_array_equal(valid, ok)
    np.testing.assert_array_equal(c2, np.where(ok, ref, 0.0))
    assert x[0, 0] == 0.0


def test_thread_scratch_is_lent_to_one_backend_at_a_time():
    """A streamed command's tasks (one backend each) reuse the work arrays of the task before on
    their thread; a backend made inside the block allocates its own, and other views x joints
    or more frames get new arrays (which are kept after)."""
    import threading

    from ppp_toolkit.triangulation.backends import numba as nb

    class B:  # _scratch reads and sets only ._buf
        _scratch = nb.NumbaBackend._scratch

    def run(fn):
        out = []
        t = threading.Thread(target=lambda: out.append(fn()))
        t.start()
        t.join()
        return out[0]

    def tasks():
        a, b, inner = B(), B(), B()
        with nb.thread_scratch(a):
            xa = a._scratch(100, 4, 17)[0]
            with nb.thread_scratch(inner):  # made inside the block: not a's arrays
                xi = inner._scratch(100, 4, 17)[0]
            assert not np.shares_memory(xa, xi)
        with nb.thread_scratch(b):  # the next task: a's (inner's, kept last) arrays again
            xb = b._scratch(80, 4, 17)[0]
        kept = np.shares_memory(xb, xi) or np.shares_memory(xb, xa)
        with nb.thread_scratch(B()) as c:  # other views: new arrays
            xc = c._scratch(80, 9, 17)[0]
        with nb.thread_scratch(B()) as d:  # more frames: new arrays
            xd = d._scratch(200, 9, 17)[0]
        return kept, np.shares_memory(xc, xb), xc.shape, xd.shape, np.shares_memory(xd, xc)

    kept, shared_c, shape_c, shape_d, shared_d = run(tasks)
    assert kept and not shared_c and shape_c == (80, 9, 17) and shape_d == (200, 9, 17) and not shared_d
    # another thread starts with none
    assert run(lambda: getattr(nb._THREAD_SCRATCH, "buf", None)) is None
