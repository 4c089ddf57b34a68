"""Mutation strategies and the one property every reader must hold (issue 13).

A fuzz case starts from a small valid file and mutates it: byte flips / inserts / deletes /
truncations for every format, token-level mutations for text formats (numbers replaced by
nan / inf / 1e308 / -1 / huge ints / nothing, lines dropped / duplicated / swapped), value
mutations of the parsed tree for JSON and of the stored arrays for npz / h5.  The property
(:func:`must_not_crash`): the reader returns normally or raises a
:class:`~ppp_toolkit.errors.PPPError` with a one-line message; any other exception, or an
example running longer than :data:`HANG_S` seconds, fails.

Budget: ``PPP_FUZZ_EXAMPLES`` examples per test (default :data:`DEFAULT_EXAMPLES`);
examples are derandomized, so a run is deterministic.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
from datetime import timedelta

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from ppp_toolkit.errors import PPPError

DEFAULT_EXAMPLES = 25
EXAMPLES = int(os.environ.get("PPP_FUZZ_EXAMPLES", DEFAULT_EXAMPLES))
HANG_S = 20.0  # wall-clock limit of one example (the deadline below catches slow ones first)

FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=timedelta(seconds=2),
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
)

NASTY_NUMBERS = (
    b"nan",
    b"NaN",
    b"-nan",
    b"inf",
    b"-inf",
    b"Infinity",
    b"1e308",
    b"-1e308",
    b"1e999",
    b"-1",
    b"0",
    b"-0",
    b"1e-320",
    b"99999999999999999999999999999",
    b"4294967297",
    b"-2147483649",
    b"",
    b"x",
    b"0x1f",
    b"1.2.3",
    b"--1",
    b'"1"',
    b"[]",
    b"{}",
    b"null",
    b"true",
)
NUMBER = re.compile(rb"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
WORD = re.compile(rb"[A-Za-z_][A-Za-z0-9_]*")


class Blob(bytes):
    """Mutated file contents with a short repr (Hypothesis prints every draw of a failing case)."""

    def __repr__(self) -> str:
        head = bytes(self[:80])
        return f"Blob({len(self)} bytes, starts {head!r})"


class Hang(Exception):
    """An example ran past :data:`HANG_S` (not a PPPError: it fails the property)."""


@contextlib.contextmanager
def time_limit(seconds: float = HANG_S):
    def boom(signum, frame):
        raise Hang(f"reader ran for more than {seconds} s")

    old = signal.signal(signal.SIGALRM, boom)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


def must_not_crash(fn, *args, **kwargs):
    """Call ``fn``; a :class:`PPPError` is fine (one line), anything else propagates (fails)."""
    try:
        with time_limit():
            return fn(*args, **kwargs)
    except PPPError as e:
        msg = str(e)
        assert msg.strip(), f"{type(e).__name__} with an empty message"
        assert "\n" not in msg.strip(), f"message is not one line: {msg!r}"
        return None


def _child(conn, fn, args, kwargs):
    try:
        must_not_crash(fn, *args, **kwargs)
        conn.send(None)
    except BaseException as e:  # noqa: BLE001 (reported to the parent)
        conn.send(f"{type(e).__name__}: {e}")


def must_not_crash_forked(fn, *args, **kwargs):
    """:func:`must_not_crash` in a forked child, for readers that may hang inside C code
    (libhdf5 on some corrupt files) where SIGALRM cannot interrupt them."""
    import multiprocessing as mp

    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, fn, args, kwargs))
    proc.start()
    child.close()
    ready = parent.poll(HANG_S)
    if not ready:
        proc.kill()
        proc.join()
        raise Hang(f"{getattr(fn, '__name__', fn)} did not return within {HANG_S} s (stuck in C code?)")
    err = parent.recv() if ready else None
    proc.join()
    assert err is None, err


# ----------------------------------------------------------------------------- bytes
@st.composite
def byte_mutations(draw, base: bytes, max_ops: int = 3) -> bytes:
    """1..max_ops random byte edits of ``base``: flip a bit, set, insert, delete, truncate."""
    data = bytearray(base)
    for _ in range(draw(st.integers(1, max_ops))):
        op = draw(st.sampled_from(("flip", "set", "insert", "delete", "truncate")))
        n = len(data)
        if n == 0:
            data += draw(st.binary(min_size=1, max_size=8))
            continue
        i = draw(st.integers(0, n - 1))
        if op == "flip":
            data[i] ^= 1 << draw(st.integers(0, 7))
        elif op == "set":
            data[i] = draw(st.sampled_from((0, 0xFF, 0x80, 0x7F, ord("\n"), ord("["), ord("{"), ord('"'))))
        elif op == "insert":
            data[i:i] = draw(st.binary(min_size=1, max_size=16))
        elif op == "delete":
            del data[i : i + draw(st.integers(1, 64))]
        else:
            del data[i:]
    return Blob(data)


# ----------------------------------------------------------------------------- text
@st.composite
def text_mutations(draw, base: bytes, max_ops: int = 3) -> bytes:
    """1..max_ops token / line edits of a text file (plus, sometimes, a byte edit)."""
    data = base
    for _ in range(draw(st.integers(1, max_ops))):
        op = draw(
            st.sampled_from(
                ("number", "number", "all_numbers", "word", "drop_line", "dup_line", "swap_lines", "cut_line", "bytes")
            )
        )
        if op in ("number", "word", "all_numbers"):
            rx = WORD if op == "word" else NUMBER
            ms = list(rx.finditer(data))
            if not ms:
                continue
            new = draw(st.sampled_from(NASTY_NUMBERS + (b"", b"x", b"ROOT", b"End", b"MOTION", b"{", b"}")))
            if op == "all_numbers":
                data = rx.sub(lambda m: new, data)
                continue
            m = ms[draw(st.integers(0, len(ms) - 1))]
            data = data[: m.start()] + new + data[m.end() :]
            continue
        if op == "bytes":
            data = draw(byte_mutations(data, 1))
            continue
        lines = data.split(b"\n")
        i = draw(st.integers(0, len(lines) - 1))
        if op == "drop_line":
            del lines[i : i + draw(st.integers(1, 3))]
        elif op == "dup_line":
            lines[i:i] = [lines[i]] * draw(st.integers(1, 3))
        elif op == "swap_lines":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        else:  # cut a line in the middle
            lines[i] = lines[i][: draw(st.integers(0, max(len(lines[i]) - 1, 0)))]
        data = b"\n".join(lines)
    return Blob(data)


# ----------------------------------------------------------------------------- JSON trees
json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(-(2**70), 2**70)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=6), kids, max_size=4),
    max_leaves=8,
)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


@st.composite
def json_mutations(draw, base: bytes, max_ops: int = 3) -> bytes:
    """Parse ``base``, then replace / delete / duplicate 1..max_ops nodes of the tree; dump."""
    tree = json.loads(base)
    for _ in range(draw(st.integers(1, max_ops))):
        paths = list(_paths(tree))
        p = paths[draw(st.integers(0, len(paths) - 1))]
        op = draw(st.sampled_from(("replace", "replace", "delete", "wrap", "empty")))
        if not p:
            if op == "replace":
                tree = draw(json_values)
            continue
        parent = tree
        for k in p[:-1]:
            parent = parent[k]
        k = p[-1]
        if op == "replace":
            parent[k] = draw(json_values)
        elif op == "delete":
            del parent[k]
        elif op == "wrap":
            parent[k] = [parent[k]]
        else:
            parent[k] = type(parent[k])() if isinstance(parent[k], (list, dict, str)) else None
    return Blob(json.dumps(tree, allow_nan=True).encode())


def deep_json(depth: int = 100_000) -> bytes:
    """A JSON document nested ``depth`` deep (json.loads raises RecursionError on it)."""
    return b"[" * depth + b"]" * depth
