"""Occupancy matrices: grid, spherical morphology, fit/contains, I/O, the default prior on real data."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError, NotFittedError
from ppp_toolkit.priors.occupancy import OccupancyMatrix, disk, smooth

D = np.pi / 180


def cell_center(it, ip, b=10.0):
    """(theta, phi) radians at the centre of cell (it, ip)."""
    return np.array([(it + 0.5) * b * D, -np.pi + (ip + 0.5) * b * D])


def test_disk():
    assert disk(0).tolist() == [[True]]
    assert disk(1).astype(int).tolist() == [[0, 1, 0], [1, 1, 1], [0, 1, 0]]
    assert disk(2).sum() == 13  # cells with dx^2 + dy^2 <= 4


def test_grid_and_cell_index():
    o = OccupancyMatrix(10, 0, 0, 1)
    it, ip, fin = o.cell_index(np.array([[0.0, -np.pi], [np.pi, np.pi - 1e-9], [np.nan, 0.0], [95 * D, 5 * D]]))
    assert it.tolist()[:2] == [0, 17] and ip.tolist()[:2] == [0, 35]  # theta = 180 clipped into the last row
    assert fin.tolist() == [True, True, False, True]
    assert (it[3], ip[3]) == (9, 18)
    assert np.pi == pytest.approx(cell_center(17, 35)[0] + 5 * D)


@pytest.mark.parametrize("b", [0, -5, 7, 100, 360 / 25])
def test_bad_bin(b):
    with pytest.raises(InputError, match="bin_deg"):
        OccupancyMatrix(b).fit(np.zeros((3, 2)))


def test_unfitted():
    with pytest.raises(NotFittedError):
        OccupancyMatrix().contains(np.zeros((1, 2)))


def test_raw_counts_without_smoothing():
    o = OccupancyMatrix(10, 0, 0, 1, join_poles=False).fit(
        np.array([cell_center(9, 3), cell_center(9, 3), cell_center(4, 30)])
    )
    assert o.counts_.sum() == 3 and o.counts_[9, 3] == 2 and o.counts_[4, 30] == 1
    assert o.occupied_.sum() == 2
    assert o.contains(cell_center(9, 3)) and not o.contains(cell_center(9, 4))
    # a single angle pair (2,) works too, NaN is never inside
    assert not o.contains(np.array([np.nan, 0.0]))
    # min_count 2 drops the single sample
    o2 = OccupancyMatrix(10, 0, 0, 2, join_poles=False).fit(np.array([cell_center(9, 3)] * 2 + [cell_center(4, 30)]))
    assert o2.occupied_.sum() == 1


def test_dilation_wraps_in_phi():
    raw = np.zeros((18, 36), bool)
    raw[9, 0] = True
    A = smooth(raw, 0, 1, join_poles=False)
    assert A[9, 35] and A[9, 1] and A[8, 0] and A[10, 0]  # phi = -180 neighbours phi = +170
    assert A.sum() == 5


def test_dilation_crosses_the_pole():
    raw = np.zeros((18, 36), bool)
    raw[0, 3] = True  # next to the theta = 0 pole
    A = smooth(raw, 0, 1, join_poles=False)
    # the neighbour "above" row 0 is row 0 on the opposite azimuth (3 + 18)
    assert A[0, 21] and A[1, 3] and A[0, 2] and A[0, 4]
    assert A.sum() == 5


def test_closing_fills_a_gap_then_dilation_adds_a_margin():
    raw = np.zeros((18, 36), bool)
    raw[8:11, 10:13] = True
    raw[8:11, 14:17] = True  # two 3x3 blocks, a one-cell-wide gap at column 13
    closed = smooth(raw, 1, 0, join_poles=False)
    # every cross-shaped disk through (9, 13) meets a block, so it is filled; (8, 13) is not:
    # the disk centred at (7, 13) misses both blocks
    assert closed[9, 13] and not closed[8, 13] and closed.sum() == 18 + 1
    both = smooth(raw, 1, 1, join_poles=False)
    assert both[8, 13] and both[7, 11] and both[9, 9] and both[9, 17] and not both[6, 13] and not both[7, 13]


def test_join_poles_fills_the_polar_row():
    raw = np.zeros((18, 36), bool)
    raw[0, 5] = True
    raw[9, 9] = True
    A = smooth(raw, 0, 0, join_poles=True)
    assert A[0].all() and A.sum() == 36 + 1


def test_partial_fit_equals_fit():
    rng = np.random.default_rng(0)
    a = np.stack([rng.uniform(0, np.pi, 500), rng.uniform(-np.pi, np.pi, 500)], 1)
    full = OccupancyMatrix().fit(a)
    part = OccupancyMatrix().partial_fit(a[:200]).partial_fit(a[200:])
    assert np.array_equal(full.counts_, part.counts_) and np.array_equal(full.occupied_, part.occupied_)


def test_area_fraction():
    o = OccupancyMatrix(10, 0, 0, 1, join_poles=False).fit(np.zeros((0, 2)))
    assert o.area_fraction() == 0.0
    o.occupied_[:] = True
    assert o.area_fraction() == pytest.approx(1.0)
    o.occupied_[:9] = False  # the lower hemisphere theta in [90, 180]
    assert o.area_fraction() == pytest.approx(0.5)


def test_round_trip():
    rng = np.random.default_rng(1)
    a = np.stack([rng.uniform(0, np.pi, 300), rng.uniform(-np.pi, np.pi, 300)], 1)
    o = OccupancyMatrix(15, 1, 1, 1).fit(a)
    b = OccupancyMatrix.from_arrays(o.to_arrays())
    assert np.array_equal(o.occupied_, b.occupied_) and b.get_params() == o.get_params()
    with pytest.raises(InputError, match="occupied"):
        OccupancyMatrix.from_arrays({"bin_deg": 10})
    d = o.to_arrays()
    d["bin_deg"] = np.float64(10)
    with pytest.raises(InputError, match="shape"):
        OccupancyMatrix.from_arrays(d)


# --------------------------------------------------------------------------- the shipped default prior
@pytest.fixture(scope="module")
def default():
    from ppp_toolkit.priors.bundle import load_prior
    from ppp_toolkit.priors.plausibility import PlausibilityPrior

    return PlausibilityPrior.from_bundle(load_prior())


def _standing(**moves):
    from test_angles import standing

    return standing(**moves)


def test_default_prior_golden_bends(default):
    names = list(default.joint_names)
    e, k = names.index("r_elbow"), names.index("r_knee")

    def inside(X):
        return default.inside(default.angles(X))[0]

    assert inside(_standing()).all()  # upright, arms hanging
    assert inside(_standing(r_wrist=(180, 250, 1170)))[e]  # elbow flexed 90 deg forward: normal
    assert not inside(_standing(r_wrist=(180, -250, 1170)))[e]  # elbow bent backwards 90 deg: outside
    assert inside(_standing(r_ankle=(130, -440, 560)))[k]  # knee flexed 90 deg: normal
    assert not inside(_standing(r_ankle=(130, 440, 560)))[k]  # knee bent forwards 90 deg: outside


def test_default_prior_heldout_subject_03(data, default):
    """Regression bound (reports/ppp.md): 99.57 % of subject 03's frames have all 9 angles inside;
    the rest is l_shoulder (upper arm adducted ~20 deg behind the torso in 03_04)."""
    from ppp_toolkit.io.mocap import import_mocap

    X = import_mocap([data / "cmu-asfamc" / "03"], fps=30).joints3d
    ins = default.inside(default.angles(X))
    assert ins.all(1).mean() >= 0.99
    rate = dict(zip(default.joint_names, ins.mean(0)))
    assert all(v >= 0.99 for v in rate.values()), rate
    assert all(v == 1.0 for n, v in rate.items() if n != "l_shoulder"), rate
