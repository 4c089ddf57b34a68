"""Helpers shared by the ASF/AMC and BVH readers: rotations over frames, fast text scanning.

Rotations
---------
``axis_rotation(axis, angles)`` gives the right-handed rotation matrices ``(F, 3, 3)`` about
one coordinate axis (``'x' | 'y' | 'z'``) for ``angles (F,)`` in radians (column vectors,
``v' = R @ v``).  ``matmul_chain([A, B, C]) = A @ B @ C`` over stacks ``(F, 3, 3)``.

Text scanning
-------------
``scan_lines(body)`` finds, with numpy over the bytes of a text block, every line that holds
at least one whitespace-separated token: its line number (0-based within ``body``), its
token count and the byte span of its first token; ``token_codes`` looks those first tokens
up in a list of names, ``blank_spans`` blanks them out.  The readers use these to check
every line of a motion block (one value per channel) without a Python loop over frames,
then parse all numbers with one ``np.fromstring`` call.
"""

from __future__ import annotations

import numpy as np

# ASCII whitespace as Python's bytes regex ``\s`` sees it: space \t \n \v \f \r
_WS = np.zeros(256, dtype=bool)
_WS[[9, 10, 11, 12, 13, 32]] = True


def axis_rotation(axis: str, angles: np.ndarray) -> np.ndarray:
    """Rotations about ``axis`` ('x', 'y' or 'z'): ``angles (F,)`` radians -> ``(F, 3, 3)``."""
    a = np.asarray(angles, dtype=np.float64).reshape(-1)
    i = "xyz".index(axis.lower())
    j, k = (i + 1) % 3, (i + 2) % 3
    c, s = np.cos(a), np.sin(a)
    R = np.zeros((a.shape[0], 3, 3))
    R[:, i, i] = 1.0
    R[:, j, j] = c
    R[:, k, k] = c
    R[:, j, k] = -s
    R[:, k, j] = s
    return R


def matmul_chain(mats) -> np.ndarray:
    """``mats[0] @ mats[1] @ ...`` for stacks ``(F, 3, 3)`` (identity if empty is not allowed)."""
    out = mats[0]
    for m in mats[1:]:
        out = np.matmul(out, m)
    return out


def scan_lines(body: bytes):
    """Lines of ``body`` that hold tokens, found with numpy over the bytes.

    Returns ``(buf, line_no, n_tokens, first_start, first_end)``: ``buf`` the bytes as a
    ``uint8`` array, then per non-blank line ``(L,)``: its 0-based line number within
    ``body``, its token count and the byte span ``[first_start, first_end)`` of its first token.
    """
    buf = np.frombuffer(body, dtype=np.uint8)
    empty = np.zeros(0, np.int64)
    if buf.size == 0:
        return buf, empty, empty, empty, empty
    ws = _WS[buf]
    prev_ws = np.empty_like(ws)
    prev_ws[0] = True
    prev_ws[1:] = ws[:-1]
    starts = np.flatnonzero(~ws & prev_ws)
    if starts.size == 0:
        return buf, empty, empty, empty, empty
    newlines = np.flatnonzero(buf == 10)
    tok_line = np.searchsorted(newlines, starts)  # newlines before each token = its line
    brk = np.flatnonzero(np.diff(tok_line)) + 1
    first = np.concatenate([[0], brk])
    n_tok = np.diff(np.concatenate([first, [tok_line.size]]))
    fs = starts[first]
    wpos = np.concatenate([np.flatnonzero(ws), [buf.size]])
    fe = wpos[np.searchsorted(wpos, fs)]
    return buf, tok_line[first].astype(np.int64), n_tok.astype(np.int64), fs, fe


def token_codes(buf: np.ndarray, start: np.ndarray, end: np.ndarray, names) -> np.ndarray:
    """Index into ``names`` of each token ``buf[start:end]`` (-1 if not among ``names``), vectorised."""
    enc = [n.encode("latin-1") for n in names]
    w = max(len(n) for n in enc) + 1  # a longer token, cut to w bytes, can match no name
    if start.size == 0:
        return np.zeros(0, np.int64)
    k = np.arange(w)
    idx = start[:, None] + k
    ok = idx < end[:, None]
    chars = np.where(ok, buf[np.minimum(idx, buf.size - 1)], 0).astype(np.uint8)
    toks = np.ascontiguousarray(chars).view(f"S{w}").ravel()
    known = np.array(enc, dtype=f"S{w}")
    order = np.argsort(known)
    ks = known[order]
    pos = np.minimum(np.searchsorted(ks, toks), len(ks) - 1)
    return np.where(ks[pos] == toks, order[pos], -1).astype(np.int64)


def blank_spans(buf: np.ndarray, start: np.ndarray, end: np.ndarray) -> bytes:
    """A copy of ``buf`` with the byte spans ``[start, end)`` replaced by spaces."""
    out = buf.copy()
    n = end - start
    if n.size:
        idx = np.repeat(start - (np.cumsum(n) - n), n) + np.arange(int(n.sum()))
        out[idx] = 32
    return out.tobytes()


def parse_numbers(text: bytes, expected: int):
    """Parse whitespace-separated numbers; returns ``(F,)`` array or ``None`` if any token is
    not a number or the count differs from ``expected`` (the caller then locates the error)."""
    try:
        vals = np.fromstring(text, dtype=np.float64, sep=" ")
    except ValueError:
        return None
    if vals.size != expected:
        return None
    return vals


def first_bad_number(lines: list[bytes], skip_first: list[bool]):
    """(line index, token) of the first token that is not a number, or ``None``."""
    for i, line in enumerate(lines):
        toks = line.split()
        for t in toks[1 if skip_first[i] else 0 :]:
            try:
                float(t)
            except ValueError:
                return i, t.decode("latin-1")
    return None
