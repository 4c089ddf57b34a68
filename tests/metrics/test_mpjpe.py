"""MPJPE family on hand-made toy poses (expected values as formulas)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ppp_toolkit.errors import InputError
from ppp_toolkit.metrics import mpjpe as M

GT = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
PRED = GT.copy()
PRED[0, 0] += (3, 4, 0)  # frame 0: root off by a 3-4-5 triangle
PRED[1] += (0, 0, 2)  # frame 1: everything shifted by 2


def test_mpjpe_golden():
    e = M.joint_errors(PRED, GT)
    assert e.tolist() == [[5, 0, 0], [2, 2, 2]]
    assert e.mean() == pytest.approx(11 / 6)


def test_root_relative_golden():
    e = M.root_relative_errors(PRED, GT, root=0)
    assert e == pytest.approx(np.array([[0, 5, 5], [0, 0, 0]]))
    assert e.mean() == pytest.approx(10 / 6)


def test_procrustes_golden():
    # gt collinear on x, prediction lifts the middle point by h = 3
    g = np.array([[[-1, 0, 0], [1, 0, 0], [0, 0, 0]]], float)
    p = np.array([[[-1, 0, 0], [1, 0, 0], [0, 3, 0]]], float)
    # s = 1 / (1 + h^2/3) = 1/4; errors sqrt(10)/4, sqrt(10)/4, 1/2
    assert M.procrustes_errors(p, g).mean() == pytest.approx((np.sqrt(10) + 1) / 6)
    # rigid only (no scale): errors 1, 1, 2
    assert M.procrustes_errors(p, g, scale=False).mean() == pytest.approx(4 / 3)
    # a pure translation is removed entirely
    assert M.procrustes_errors(PRED[1:], GT[1:]) == pytest.approx(np.zeros((1, 3)), abs=1e-12)


def test_scaled_golden():
    g = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0]]], float)
    p = np.array([[[0, 0, 0], [2, 0, 0], [0, 1, 0]]], float)
    # s = <p, g> / <p, p> = 3/5 -> errors 0, 1/5, 2/5
    assert M.scaled_errors(p, g).tolist()[0] == pytest.approx([0, 1 / 5, 2 / 5])
    assert M.scaled_errors(2 * g, g) == pytest.approx(np.zeros((1, 3)))


def test_pck_auc_golden():
    e = M.joint_errors(PRED, GT)
    assert M.pck(e, 2.0) == pytest.approx(5 / 6)
    assert M.auc(e, (0.0, 5.0)) == pytest.approx((2 / 6 + 1) / 2)
    assert np.isnan(M.pck(np.full((2, 2), np.nan)))


def test_nan_joints_are_skipped_not_zero():
    p = PRED.copy()
    p[1, 2] = np.nan
    e = M.joint_errors(p, GT)
    assert np.isnan(e[1, 2]) and np.nansum(e) == 9
    # PA uses the finite joints only: 4 joints, one NaN -> aligned on the other 3
    g4 = np.array([[[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]], float)
    p4 = g4 + (5, 5, 5)
    p4[0, 3] = np.nan
    pa = M.procrustes_errors(p4, g4)
    assert np.isnan(pa[0, 3]) and pa[0, :3] == pytest.approx(np.zeros(3), abs=1e-12)
    # fewer than 3 finite joints: PA undefined (NaN, counted by the report, not zero)
    assert np.isnan(M.procrustes_errors(p, GT)[1]).all()


def test_shape_mismatch():
    with pytest.raises(InputError, match=r"\(F, J, 3\)"):
        M.joint_errors(np.zeros((2, 3, 3)), np.zeros((2, 4, 3)))


def _rot(q):
    w, x, y, z = np.asarray(q) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 1000),
    s=st.floats(0.2, 5.0),
    q=st.tuples(*[st.floats(-1, 1) for _ in range(4)]).filter(lambda q: np.linalg.norm(q) > 0.1),
)
def test_pa_removes_any_similarity(seed, s, q):
    rng = np.random.default_rng(seed)
    g = rng.normal(0, 300, (5, 17, 3))
    p = s * g @ _rot(q).T + rng.normal(0, 1000, 3)
    assert M.procrustes_errors(p, g).max() < 1e-6 * 300
    # and the aligned noisy prediction is never worse than the unaligned one
    noisy = g + rng.normal(0, 20, g.shape)
    assert M.procrustes_errors(noisy, g).mean() <= M.joint_errors(noisy, g).mean() + 1e-9
