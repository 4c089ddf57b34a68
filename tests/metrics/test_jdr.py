"""JDR on hand-made 2D cases."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.metrics import jdr as D
from ppp_toolkit.skeleton import load_skeleton


def case():
    gt = np.zeros((1, 2, 3, 2))
    pred = gt.copy()
    pred[0, 0, :, 0] = [3, 5, 6]  # view 0: errors 3, 5, 6 px
    pred[0, 1, 0] = np.nan  # view 1: a missing detection ...
    pred[0, 1, 2, 1] = 4.9  # ... errors -, 0, 4.9
    return pred, gt


def test_golden_half_head():
    pred, gt = case()
    det = D.detected(pred, gt, head_size=10.0, factor=0.5)  # detected when error <= 5 px
    assert det[0].tolist() == [[1, 1, 0], [0, 1, 1]]
    assert D.jdr(det) == pytest.approx(4 / 6)


def test_missing_gt_is_not_counted():
    pred, gt = case()
    gt[0, 1, 0] = np.nan
    det = D.detected(pred, gt, 10.0)
    assert np.isnan(det[0, 1, 0])
    assert D.jdr(det) == pytest.approx(4 / 5)


def test_head_size_from_gt():
    sk = load_skeleton("h36m17")
    gt = np.zeros((2, 1, 17, 2))
    gt[:, 0, sk.index("neck")] = (0, 20)
    gt[1, 0, sk.index("neck")] = (0, 40)
    assert D.head_size_2d(gt, sk)[:, 0].tolist() == [20, 40]
    pred = gt.copy()
    pred[:, 0, 0, 0] += 15  # 15 px: within 0.5 * 40 but not 0.5 * 20
    det = D.detected(pred, gt, D.head_size_2d(gt, sk))
    assert det[:, 0, 0].tolist() == [0, 1]
    assert D.jdr(det) == pytest.approx(1 - 1 / 34)


def test_bad_input():
    with pytest.raises(InputError):
        D.detected(np.zeros((1, 2, 3, 2)), np.zeros((1, 2, 4, 2)), 1.0)
    with pytest.raises(InputError, match="factor"):
        D.detected(np.zeros((1, 2, 3, 2)), np.zeros((1, 2, 3, 2)), 1.0, factor=0)
