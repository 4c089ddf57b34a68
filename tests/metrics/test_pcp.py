"""PCP (alpha = 0.5, both endpoints) on hand-made 3D cases."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.metrics import pcp as C

LIMBS = [(0, 1), (1, 2)]
GT = np.array([[[0, 0, 0], [10, 0, 0], [10, 10, 0]]] * 2, float)  # both limbs 10 mm: tolerance 5 mm


def test_golden():
    pred = GT.copy()
    pred[0, 0] += (4, 0, 0)  # joint 0 off by 4 (ok)
    pred[0, 1] += (0, 6, 0)  # joint 1 off by 6: both limbs touching joint 1 fail
    pred[1] += (0, 0, 5)  # frame 1: every joint off by exactly 5 (ok, inclusive)
    c = C.correct_parts(pred, GT, LIMBS, 0.5)
    assert c.tolist() == [[0, 0], [1, 1]]
    assert C.pcp(c) == pytest.approx(2 / 4)


def test_nan():
    pred = GT.copy()
    pred[0, 2] = np.nan  # NaN prediction: incorrect
    gt = GT.copy()
    gt[1, 0] = np.nan  # NaN ground truth: not counted
    c = C.correct_parts(pred, gt, LIMBS)
    assert c[0].tolist() == [1, 0] and np.isnan(c[1, 0]) and c[1, 1] == 1
    assert C.pcp(c) == pytest.approx(2 / 3)


def test_bad():
    with pytest.raises(InputError, match="alpha"):
        C.correct_parts(GT, GT, LIMBS, alpha=0)
