"""How the toolkit's compiled (numba) kernels are made: :data:`NJIT_OPTIONS`, the ``njit``
options of :mod:`ppp_toolkit.triangulation.kernels` and :mod:`ppp_toolkit.types_kernels`
(compiled once per installation and kept on disk where numba can; a read-only install with no
writable cache directory compiles them once per process instead of failing at import)."""

from __future__ import annotations


def _probe():  # pragma: no cover - never called; only its source file is looked at
    pass


def cache_available() -> bool:
    """True when numba can keep compiled kernels on disk for the toolkit's files (next to
    them, or in the user-wide cache directory)."""
    try:
        from numba.core.caching import FunctionCache

        FunctionCache(_probe)
        return True
    except Exception:  # numba: RuntimeError("cannot cache function ...: no locator available")
        return False


#: ``njit(**NJIT_OPTIONS)``: disk cache when available, the GIL released, numpy's error model
NJIT_OPTIONS = dict(cache=cache_available(), nogil=True, error_model="numpy")
