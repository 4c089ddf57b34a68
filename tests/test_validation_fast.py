"""The one-pass validation of inputs (issue 16 item 0) gives what the old multi-pass code gave,
bit for bit, and the same messages."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit import types
from ppp_toolkit.errors import InputError


def _old_check_confidence(path, conf, kp):
    finite = conf[~np.isnan(conf)]
    if finite.size and (finite.min() < 0 or finite.max() > types.CONFIDENCE_CLIP_MAX):
        lo, hi = finite.min(), finite.max()
        raise InputError(
            f"{path}: key 'confidence': values must lie in [0, 1] (up to {types.CONFIDENCE_CLIP_MAX:g} is accepted "
            f"and clipped to 1), got min {lo:g}, max {hi:g}"
        )
    missing = np.isnan(kp).any(-1)
    if finite.size and finite.max() > 1:
        conf = np.minimum(conf, 1.0)
    return np.where(missing | np.isnan(conf), 0.0, conf)


def _old_beyond(X, bound=types.WORLD_BOUND_MM):
    with np.errstate(all="ignore"):
        far = np.abs(X).max(-1) > bound
        if far.any():
            far &= np.sqrt((X * X).sum(-1)) > bound
    return far


def _case(seed, hi=1.0):
    rng = np.random.default_rng(seed)
    kp = rng.normal(size=(50, 4, 17, 2)) * 500
    kp[rng.uniform(size=kp.shape) < 0.05] = np.nan
    conf = rng.uniform(0, hi, size=(50, 4, 17))
    conf[rng.uniform(size=conf.shape) < 0.05] = np.nan
    conf[0, 0, 0] = -0.0
    return kp, conf


@pytest.mark.parametrize("hi", [1.0, 1.05])
@pytest.mark.parametrize("inplace", [False, True])
def test_check_confidence_same_as_before(hi, inplace):
    kp, conf = _case(0, hi)
    ref = _old_check_confidence("p", conf.copy(), kp)
    got = types.check_confidence("p", conf.copy(), kp, inplace=inplace)
    assert got.dtype == ref.dtype and got.tobytes() == ref.tobytes()
    got2 = types.check_confidence("p", conf.copy(), kp, missing=types.missing_keypoints(kp), inplace=inplace)
    assert got2.tobytes() == ref.tobytes()
    c = conf.copy()
    types.check_confidence("p", c, kp)  # not in place unless asked
    assert c.tobytes() == conf.tobytes()


@pytest.mark.parametrize("bad", [-0.5, 1.5, np.inf])
def test_check_confidence_messages_unchanged(bad):
    kp, conf = _case(1)
    conf[3, 1, 2] = bad
    with pytest.raises(InputError) as old:
        _old_check_confidence("f.npz", conf.copy(), kp)
    with pytest.raises(InputError) as new:
        types.check_confidence("f.npz", conf.copy(), kp)
    assert str(new.value) == str(old.value)


def test_all_nan_and_empty_confidence():
    kp = np.full((3, 2, 17, 2), np.nan)
    conf = np.full((3, 2, 17), np.nan)
    assert types.check_confidence("p", conf, kp).tobytes() == _old_check_confidence("p", conf, kp).tobytes()
    e = np.zeros((0, 2, 17))
    assert types.check_confidence("p", e, np.zeros((0, 2, 17, 2))).shape == (0, 2, 17)


def test_world_bound_same_as_before():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(200, 17, 3)) * 1000
    assert types.beyond_world_bound(X).tobytes() == _old_beyond(X).tobytes()
    X[5, 3] = [2e5, np.nan, 0]  # a NaN coordinate: not a point beyond the bound, as before
    X[7, 4] = [9e4, 9e4, 0]  # beyond by its norm only: not flagged (the max-norm pre-test), as before
    X[9, 1, 2] = -3e5
    assert types.beyond_world_bound(X).tobytes() == _old_beyond(X).tobytes()
    with pytest.raises(InputError, match=r"key 'j': frame 9, joint 1: 3e\+05 mm .* \(1 such point"):
        types.check_world_bound("f.npz", "j", X)
    types.check_world_bound("f.npz", "j", np.where(np.abs(X) > 5e4, np.nan, X))


def test_float_array_inf_check():
    d = {"a": np.array([[1.0, np.nan], [np.inf, 2.0]]), "b": np.array([np.nan, -np.inf]), "c": np.array([np.nan, 1.0])}
    for k in "ab":
        with pytest.raises(InputError, match=f"key '{k}': contains infinite values"):
            types.float_array(d, k, (None,) * d[k].ndim, "f")
    types.float_array(d, "c", (None,), "f")
    assert types.has_inf(np.array([np.inf])) and not types.has_inf(np.zeros(0))
