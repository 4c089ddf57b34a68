"""Order statistics of values kept in a temporary file (ppp_toolkit.spill): the medians numpy
gives of all the values, bit for bit, whether the values are few (numpy's own function) or
many (the radix selection, forced here by a small COLLECT_MAX)."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit import spill


def _blocks(x, rows):
    return lambda: (x[a : a + rows] for a in range(0, len(x), rows))


CASES = {
    "normal": lambda r, n: r.normal(0, 1000, n),
    "duplicates": lambda r, n: r.integers(-3, 4, n).astype(float),  # many equal values: the key fully determined
    "one value": lambda r, n: np.full(n, 7.25),
    "wide range": lambda r, n: r.choice([-1, 1], n) * 10.0 ** r.uniform(-300, 300, n),
    "near ties": lambda r, n: 1.0 + r.integers(0, 50, n) * np.finfo(float).eps,  # differ in the last bits only
    "heights": lambda r, n: r.normal(30, 5, n),
}


@pytest.mark.parametrize("kind", sorted(CASES))
@pytest.mark.parametrize("n", [1, 2, 7, 100, 1001, 4096])
@pytest.mark.parametrize("collect_max", [3, 64, 1 << 21])
def test_median_and_nanmedian_are_numpys(monkeypatch, kind, n, collect_max):
    monkeypatch.setattr(spill, "COLLECT_MAX", collect_max)
    r = np.random.default_rng(n + len(kind))
    x = CASES[kind](r, n)
    for rows in (7, 1000):
        b = _blocks(x, rows)
        assert spill.median(b) == np.median(x)
        y = x.copy()
        y[r.random(n) < 0.3] = np.nan
        got, want = spill.nanmedian(_blocks(y, rows)), (np.nanmedian(y) if np.isfinite(y).any() else np.nan)
        assert got == want or (np.isnan(got) and np.isnan(want))
        if n > 1:  # any NaN: np.median is NaN
            assert np.isnan(spill.median(_blocks(y, rows))) == bool(np.isnan(y).any())


def test_radix_selection_takes_passes_not_memory(monkeypatch):
    """With at most 16 values collected, a 20,000-value median is found by narrowing the key
    (no block holds more than the block size) and equals numpy's."""
    monkeypatch.setattr(spill, "COLLECT_MAX", 16)
    x = np.random.default_rng(0).normal(0, 1, 20_000)
    seen = []

    def blocks():
        for a in range(0, len(x), 512):
            seen.append(512)
            yield x[a : a + 512]

    assert spill.median(blocks) == np.median(x)
    assert len(seen) > 40 * 3  # several passes over the 40 blocks


def test_frame_values_spill_beyond_collect_max(monkeypatch, tmp_path):
    monkeypatch.setattr(spill, "COLLECT_MAX", 100)
    r = np.random.default_rng(1)
    X = r.normal(0, 1, (1000, 2))
    X[r.random(X.shape) < 0.1] = np.nan
    with spill.FrameValues(2, tmp_path) as v:
        for a in range(0, 1000, 70):
            v.append(X[a : a + 70])
            assert v.spilled == (v.n > 100)
        assert v.n == 1000 and len(list(tmp_path.iterdir())) <= 1  # (an unnamed temporary file, if any)
        with pytest.raises(RuntimeError):
            v.array()
        for c in range(2):
            assert spill.nanmedian(v.column(c)) == np.nanmedian(X[:, c])
    with spill.FrameValues(1) as w:
        w.append(X[:50, 0])
        assert not w.spilled and np.array_equal(w.array(), X[:50, 0], equal_nan=True)
