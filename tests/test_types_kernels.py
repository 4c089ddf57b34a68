"""The numba twin of the 2D points' read checks (ppp_toolkit/types_kernels.py) against the
numpy reference (types.check_points): the same arrays bit for bit, the same clipped count,
the same messages, and the arrays' NaN bit patterns as numpy writes them."""

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.types import check_points


def _points(seed, F=37, V=3, J=5, conf_max=1.0):
    rng = np.random.default_rng(seed)
    kp = rng.uniform(-50, 1500, (F, V, J, 2))
    conf = rng.uniform(0, conf_max, (F, V, J))
    kp[rng.random((F, V, J)) < 0.1, 0] = np.nan  # one coordinate missing
    kp[rng.random((F, V, J)) < 0.1, 1] = np.nan
    kp[rng.random((F, V, J)) < 0.05] = np.nan  # both
    conf[rng.random((F, V, J)) < 0.1] = np.nan
    conf[rng.random((F, V, J)) < 0.05] = 0.0
    return kp, conf


def _both(kp, conf):
    a = check_points("f.h5", kp.copy(), None if conf is None else conf.copy(), compiled=False)
    b = check_points("f.h5", kp.copy(), None if conf is None else conf.copy(), compiled=True)
    return a, b


def _same_bits(x, y):
    assert x.dtype == y.dtype and x.shape == y.shape
    assert x.tobytes() == y.tobytes()


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("conf_max", [1.0, 1.08])
def test_compiled_equals_numpy_bit_for_bit(seed, conf_max):
    kp, conf = _points(seed, conf_max=conf_max)
    (ka, ca, na), (kb, cb, nb) = _both(kp, conf)
    _same_bits(ka, kb)
    _same_bits(ca, cb)
    assert na == nb
    if conf_max > 1:
        assert nb == int(np.count_nonzero(conf > 1)) > 0 and ca.max() == 1.0
    # the rules themselves: a point with a NaN coordinate has both NaN and confidence 0
    miss = np.isnan(kp).any(-1)
    assert np.isnan(kb[miss]).all() and (cb[miss] == 0).all()
    assert (cb[np.isnan(conf)] == 0).all() and not np.isnan(cb).any()
    keep = ~miss & ~np.isnan(conf)
    assert np.array_equal(cb[keep], np.minimum(conf[keep], 1.0))
    assert np.array_equal(kb[~miss], kp[~miss])


def test_no_confidence_key_and_all_nan():
    kp, _ = _points(7)
    (ka, ca, na), (kb, cb, nb) = _both(kp, None)
    _same_bits(ka, kb)
    _same_bits(ca, cb)
    assert na == nb == 0
    kp = np.full((2, 2, 3, 2), np.nan)
    conf = np.full((2, 2, 3), np.nan)
    (ka, ca, _), (kb, cb, _) = _both(kp, conf)
    _same_bits(ka, kb)
    _same_bits(ca, cb)
    assert (cb == 0).all()


def test_nan_payloads_written_as_numpy_writes_them():
    kp, conf = _points(3)
    odd = np.frombuffer(np.uint64(0x7FF8DEADBEEF0001).tobytes(), np.float64)[0]  # a NaN with a payload
    kp[0, 0, 0] = [odd, 5.0]
    kp[0, 0, 1] = [odd, odd]
    (ka, _, _), (kb, _, _) = _both(kp, conf)
    _same_bits(ka, kb)


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda kp, c: kp.__setitem__((1, 0, 2, 1), np.inf), "key 'keypoints2d': contains infinite values"),
        (lambda kp, c: kp.__setitem__((0, 1, 0, 0), -np.inf), "key 'keypoints2d': contains infinite values"),
        (lambda kp, c: c.__setitem__((2, 1, 1), np.inf), "key 'confidence': contains infinite values"),
        (lambda kp, c: c.__setitem__((2, 1, 1), -0.5), "values must lie in [0, 1]"),
        (lambda kp, c: c.__setitem__((2, 1, 1), 1.5), "got min 0, max 1.5"),
    ],
)
def test_errors_are_the_reference_messages(edit, message):
    kp, conf = _points(5)
    conf[np.isnan(conf)] = 0.0
    conf[0, 0, 0] = 0.0
    edit(kp, conf)
    msgs = []
    for compiled in (False, True):
        with pytest.raises(InputError) as e:
            check_points("f.h5", kp.copy(), conf.copy(), compiled=compiled)
        msgs.append(str(e.value))
    assert msgs[0] == msgs[1]
    assert message in msgs[0] and msgs[0].startswith("f.h5: ")


def test_read_only_and_strided_inputs_are_copied_not_written():
    kp, conf = _points(9)
    kp_ro, conf_ro = kp.copy(), conf.copy()
    kp_ro.flags.writeable = False
    conf_ro.flags.writeable = False
    kb, cb, _ = check_points("f.h5", kp_ro, conf_ro, compiled=True)
    ka, ca, _ = check_points("f.h5", kp.copy(), conf.copy(), compiled=False)
    _same_bits(ka, kb)
    _same_bits(ca, cb)
    assert np.array_equal(kp_ro, kp, equal_nan=True) and np.array_equal(conf_ro, conf, equal_nan=True)
    wide = np.zeros((kp.shape[0], kp.shape[1], kp.shape[2], 4))
    wide[..., :2] = kp  # a strided view: not C-contiguous
    kb2, _, _ = check_points("f.h5", wide[..., :2], conf.copy(), compiled=True)
    _same_bits(ka, kb2)


def test_compiled_check_works_without_a_writable_cache(tmp_path):
    """A read-only install with no writable numba cache: the kernel compiles in the process
    (ppp_toolkit.compiled.NJIT_OPTIONS without the disk cache) instead of failing at import."""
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
        from ppp_toolkit.compiled import NJIT_OPTIONS
        from ppp_toolkit.types import check_points
        assert NJIT_OPTIONS["cache"] is False
        kp = np.array([[[[1.0, np.nan], [3.0, 4.0]]]]); conf = np.array([[[0.5, 1.05]]])
        kp, conf, n = check_points("f.h5", kp, conf, compiled=True)
        assert np.isnan(kp[0, 0, 0]).all() and conf.tolist() == [[[0.0, 1.0]]] and n == 1
        print("ok")
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip() == "ok"


def test_load_point_checks_loads_the_signature_check_points_calls():
    """load_point_checks() (run while a streamed triangulate's first tasks read) loads exactly what
    check_points calls on a read's arrays: no second specialisation."""
    from ppp_toolkit.types import load_point_checks
    from ppp_toolkit.types_kernels import scan_fix_points

    load_point_checks()
    kp, conf = _points(3)
    check_points("x.h5", kp, conf, compiled=True)
    check_points("x.h5", kp[:0], conf[:0], compiled=True)
    assert len(scan_fix_points.signatures) == 1
