"""Per-frame values kept in a temporary file instead of memory, with exact order statistics.

A streamed command that needs a median over every frame of a file (``ppp import-mocap``: the
floor height, the root's horizontal centre and the limb lengths of a trial) would otherwise
hold a few values per frame: 32 bytes a source frame, 320 MB at 10M frames.
:class:`SpilledColumns` appends them a block at a time to a temporary file;
:func:`median` and :func:`nanmedian` of a column read it back a block at a time and give
``np.median`` / ``np.nanmedian`` of all its values, bit for bit, in memory independent of
their number: below :data:`COLLECT_MAX` values the column is read whole and numpy's own
function is called; above, a radix selection narrows the value at the middle rank by 16 bits
of its order-preserving integer key per pass (a histogram of 65,536 bins a pass) until at most
:data:`COLLECT_MAX` candidates are left, which are selected exactly (``np.partition``).
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable, Iterator

import numpy as np

#: values read back per block
BLOCK_ROWS = 1 << 20
#: at most this many values are held at once by a selection (16 MiB of float64)
COLLECT_MAX = 1 << 21
_DIGIT_BITS = 16


class SpilledColumns:
    """``width`` float64 columns appended a block of rows at a time (:meth:`append`) to a
    temporary file (in ``folder``, default the system's; removed on :meth:`close` or at the end
    of a ``with`` block), read back a block at a time (:meth:`column_blocks`)."""

    def __init__(self, width: int = 1, folder=None) -> None:
        self.width = int(width)
        self.n = 0
        self._f = tempfile.TemporaryFile(prefix=".ppp-spill.", dir=folder)

    def __enter__(self) -> SpilledColumns:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._f.close()

    def append(self, rows) -> None:
        """Rows ``(n, width)`` (or ``(n,)`` when ``width`` is 1) appended."""
        a = np.ascontiguousarray(rows, dtype=np.float64).reshape(-1, self.width)
        self._f.seek(0, 2)
        self._f.write(a.tobytes())
        self.n += len(a)

    def column_blocks(self, col: int = 0, rows: int = BLOCK_ROWS) -> Iterator[np.ndarray]:
        """Column ``col`` a block of at most ``rows`` values at a time, in order."""
        self._f.flush()
        row_bytes = 8 * self.width
        for a in range(0, self.n, rows):
            b = min(self.n, a + rows)
            self._f.seek(a * row_bytes)
            block = np.frombuffer(self._f.read((b - a) * row_bytes), np.float64).reshape(-1, self.width)
            yield block[:, col]

    def column(self, col: int = 0) -> Blocks:
        """Column ``col`` as a :data:`Blocks` (a callable giving its blocks afresh)."""
        return lambda: self.column_blocks(col)


#: a sequence of values given a block at a time: each call iterates over all of them afresh
Blocks = Callable[[], Iterator[np.ndarray]]


def _keys(x: np.ndarray) -> np.ndarray:
    """Order-preserving unsigned keys of float64 values (no NaN): ``a < b`` iff ``key(a) <
    key(b)``; -0.0 counts as 0.0."""
    b = (np.asarray(x, np.float64) + 0.0).view(np.uint64)
    neg = (b >> np.uint64(63)).astype(bool)
    return np.where(neg, ~b, b | np.uint64(1 << 63))


def _value(key: int) -> float:
    k = np.uint64(key)
    b = k & ~np.uint64(1 << 63) if k >> np.uint64(63) else ~k
    return float(np.array([b], np.uint64).view(np.float64)[0])


def _select(blocks: Blocks, n: int, ranks: tuple[int, ...], keep) -> list[float]:
    """The values at the 0-based ``ranks`` (ascending order) of the ``n`` values of ``blocks``
    that ``keep`` (a function of a block -> bool mask, or None: all) keeps; each exact."""
    out = []
    for r in ranks:
        prefix, bits, left, k = 0, 0, n, r  # the candidates: keys whose top `bits` bits are `prefix`
        while True:
            if left <= COLLECT_MAX or bits == 64:
                if bits == 64:
                    out.append(_value(prefix))
                    break
                cand = []
                for x in blocks():
                    x = x if keep is None else x[keep(x)]
                    if bits:
                        x = x[(_keys(x) >> np.uint64(64 - bits)) == np.uint64(prefix)]
                    cand.append(x)
                c = np.concatenate(cand) if cand else np.empty(0)
                out.append(float(np.partition(c, k)[k]))
                break
            shift = 64 - bits - _DIGIT_BITS
            hist = np.zeros(1 << _DIGIT_BITS, np.int64)
            for x in blocks():
                key = _keys(x if keep is None else x[keep(x)])
                if bits:
                    key = key[(key >> np.uint64(64 - bits)) == np.uint64(prefix)]
                hist += np.bincount(((key >> np.uint64(shift)) & np.uint64(0xFFFF)).astype(np.int64), minlength=1 << 16)
            cum = np.cumsum(hist)
            digit = int(np.searchsorted(cum, k, "right"))
            k -= int(cum[digit - 1]) if digit else 0
            left = int(hist[digit])
            prefix, bits = (prefix << _DIGIT_BITS) | digit, bits + _DIGIT_BITS
    return out


def _count(blocks: Blocks, keep) -> tuple[int, bool]:
    """How many values ``keep`` keeps, and whether any value is NaN."""
    n, nan = 0, False
    for x in blocks():
        nan = nan or bool(np.isnan(x).any())
        n += len(x) if keep is None else int(np.count_nonzero(keep(x)))
    return n, nan


def _collect(blocks: Blocks) -> np.ndarray:
    parts = list(blocks())
    return np.concatenate(parts) if parts else np.empty(0)


def median(blocks: Blocks) -> float:
    """``np.median`` of all the values of ``blocks`` (NaN if any is NaN), bit for bit."""
    total, nan = _count(blocks, None)
    if total <= COLLECT_MAX:
        return float(np.median(_collect(blocks)))
    if nan:
        return float("nan")
    return _middle(blocks, total, None)


def nanmedian(blocks: Blocks) -> float:
    """``np.nanmedian`` of all the values of ``blocks`` (NaN when all are NaN), bit for bit."""
    finite = lambda x: ~np.isnan(x)  # noqa: E731
    total, _ = _count(blocks, finite)
    if total <= COLLECT_MAX:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # (all NaN, or none: NaN)
            return float(np.nanmedian(_collect(blocks)))
    return _middle(blocks, total, finite)


def _middle(blocks: Blocks, total: int, keep) -> float:
    """The median of ``total`` (> 0) values: the middle one, or the mean of the middle two as
    ``np.median`` takes it (``np.mean`` of the pair)."""
    if total % 2:
        return _select(blocks, total, (total // 2,), keep)[0]
    a, b = _select(blocks, total, (total // 2 - 1, total // 2), keep)
    return float(np.mean(np.array([a, b])))


def transformed(blocks: Blocks, fn) -> Blocks:
    """``blocks`` with ``fn`` applied to each block (e.g. the absolute deviations of a MAD)."""
    return lambda: (fn(x) for x in blocks())


def filtered(blocks: Blocks, keep) -> Blocks:
    """The values of ``blocks`` that ``keep`` (block -> bool mask) keeps."""
    return lambda: (x[keep(x)] for x in blocks())


class FrameValues:
    """Rows of ``width`` float64 values appended a block at a time: held in memory up to
    :data:`COLLECT_MAX` rows (then :meth:`array` gives them, for numpy's own reductions, as
    before), beyond that moved to a :class:`SpilledColumns` in ``folder`` (then only
    :meth:`column` gives them: for :func:`median` / :func:`nanmedian`).  Either way a column's
    median is the same, bit for bit; the memory held is at most :data:`COLLECT_MAX` rows."""

    def __init__(self, width: int = 1, folder=None) -> None:
        self.width = int(width)
        self.folder = folder
        self.n = 0
        self._parts: list = []
        self._spill: SpilledColumns | None = None

    def __enter__(self) -> FrameValues:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        if self._spill is not None:
            self._spill.close()
        self._parts = []

    @property
    def spilled(self) -> bool:
        return self._spill is not None

    def append(self, rows) -> None:
        a = np.asarray(rows, dtype=np.float64).reshape(-1, self.width)
        self.n += len(a)
        if self._spill is None and self.n > COLLECT_MAX:
            self._spill = SpilledColumns(self.width, self.folder)
            for p in self._parts:
                self._spill.append(p)
            self._parts = []
        if self._spill is not None:
            self._spill.append(a)
        else:
            self._parts.append(a.copy())

    def array(self) -> np.ndarray:
        """The rows ``(n, width)`` (``(n,)`` when ``width`` is 1), when not spilled."""
        if self._spill is not None:
            raise RuntimeError("the values were moved to a file: use column()")
        a = np.concatenate(self._parts) if self._parts else np.empty((0, self.width))
        return a[:, 0] if self.width == 1 else a

    def column(self, col: int = 0) -> Blocks:
        if self._spill is not None:
            return self._spill.column(col)
        parts = self._parts
        return lambda: (p[:, col] for p in parts)
