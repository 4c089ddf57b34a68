"""Labels encoded / decoded a distinct value at a time (io.store.encode_utf8 / decode_utf8)
give exactly what encoding / decoding every value one by one gives: values and dtype."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.io.store import decode_utf8, encode_utf8, read_arrays, write_arrays
from ppp_toolkit.stream import ChunkedH5Writer, FrameSource, read_frames


def _one_by_one(a):
    a = np.asarray(a)
    return np.array([x.decode("utf-8") if isinstance(x, bytes) else str(x) for x in a.ravel()], dtype=str).reshape(
        a.shape
    )


WORDS = ["S9", "walking", "Directions 1", "", "été", "日本語", "x" * 40]


def _labels(n, rng):
    return np.array(WORDS, dtype=str)[rng.integers(0, len(WORDS), n)]


@pytest.mark.parametrize("n", [0, 1, 63, 64, 65, 1000])
def test_encode_is_np_char_encode(n):
    u = _labels(n, np.random.default_rng(n))
    for a in (u, u.reshape(-1, 1) if n else u, np.array("été")):
        got, want = encode_utf8(a), np.char.encode(a, "utf-8")
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want)


@pytest.mark.parametrize("n", [0, 5, 64, 1000])
def test_decode_is_one_by_one(n):
    u = _labels(n, np.random.default_rng(n + 1))
    b = np.char.encode(u, "utf-8")
    cases = [
        b,  # fixed width bytes
        b.astype(object),  # h5py's variable-length strings
        np.array([x.encode() for x in u.tolist()], dtype=object).reshape(-1, 1) if n else b,
    ]
    if n:
        o = b.astype(object)
        o[-1] = b"tail\x00"  # a trailing NUL: kept, as one by one
        cases.append(o)
        o = b.astype(object)
        o[n // 2] = "été"  # a str among the bytes
        cases.append(o)
        o = b.astype(object)
        o[0] = 7  # not a string at all
        cases.append(o)
    for a in cases:
        got, want = decode_utf8(a), _one_by_one(a)
        assert got.dtype == want.dtype and got.shape == want.shape
        assert np.array_equal(got, want)


@pytest.mark.parametrize("n_runs", [1, 2, 15, 16, 17, 40])
def test_label_runs_convert_as_one_by_one(n_runs):
    """A label column (runs of one value: the run path, when the runs are at most 1/64 of the
    values) encodes and decodes to what every value one by one gives: values and dtype."""
    rng = np.random.default_rng(n_runs)
    u = np.repeat(_labels(n_runs, rng), 64 if n_runs < 40 else rng.integers(1, 80, n_runs))
    got, want = encode_utf8(u), np.char.encode(u, "utf-8")
    assert got.dtype == want.dtype and np.array_equal(got, want)
    for a in (want, want.astype(object), want.reshape(-1, 1)):
        got, ref = decode_utf8(a), _one_by_one(a)
        assert got.dtype == ref.dtype and got.shape == ref.shape and np.array_equal(got, ref)


def test_h5_round_trip_of_labels(tmp_path):
    u = _labels(5000, np.random.default_rng(3))
    write_arrays(tmp_path / "a.h5", {"subject": u, "joints3d": np.zeros((5000, 1, 3))})
    back = read_arrays(tmp_path / "a.h5")["subject"]
    assert back.dtype == np.array(u.tolist(), dtype=str).dtype and np.array_equal(back, u)
    with ChunkedH5Writer(tmp_path / "b.h5") as w:
        w.create("subject", (5000,), u.dtype)
        w.create("joints3d", (5000, 1, 3), np.float64)
        for a in range(0, 5000, 1500):
            w.write("subject", a, u[a : a + 1500])
            w.write("joints3d", a, np.zeros((len(u[a : a + 1500]), 1, 3)))
    assert np.array_equal(read_arrays(tmp_path / "b.h5")["subject"], u)
    src = FrameSource(tmp_path / "b.h5", "poses")
    part = read_frames(src.path, ["subject"], slice(1000, 3000), 5000)["subject"]
    assert np.array_equal(part, u[1000:3000])


@pytest.mark.parametrize("cset", ["utf-8", "ascii"])
def test_string_rows_read_fixed_width_are_the_vlen_values(tmp_path, cset):
    import h5py

    from ppp_toolkit.stream import _slab

    rng = np.random.default_rng(5)
    words = WORDS + ["y" * 31, "z" * 32, "w" * 33, "v" * 200] if cset == "utf-8" else ["a", "", "bb" * 20, "c" * 129]
    vals = np.array(words, dtype=object)[rng.integers(0, len(words), 3000)]
    b = np.array([x.encode() for x in vals], dtype=object)
    with h5py.File(tmp_path / "s.h5", "w") as f:
        f.create_dataset("s", data=b, dtype=h5py.string_dtype(cset), chunks=(700,))
        f.create_dataset("short", data=np.array([b"s9"] * 10, dtype=object), dtype=h5py.string_dtype(cset))
        f.create_dataset("n", data=np.arange(10))
    with h5py.File(tmp_path / "s.h5", "r") as f:
        ds = f["s"]
        for lo, hi in ((0, 3000), (100, 2900), (5, 5), (2990, 3000)):
            got, want = _slab(ds, lo, hi), ds[lo:hi]
            assert got.dtype.kind == "S" or got.size == 0
            assert [bytes(x) for x in got.tolist()] == list(want)
            assert np.array_equal(decode_utf8(got), decode_utf8(want))
        assert _slab(f["short"], 0, 10).dtype == np.dtype("S2")
        assert np.array_equal(_slab(f["n"], 2, 7), np.arange(2, 7))


@pytest.mark.parametrize("pattern", ["runs", "interleaved", "numbers"])
def test_labels_kept_by_the_label_pass_are_those_read(tmp_path, monkeypatch, pattern):
    import ppp_toolkit.stream as st

    monkeypatch.setattr(st, "LABEL_RUNS_MAX", 500)
    F = 5000
    g = np.arange(F)
    subject = {"runs": np.char.add("S", (g // 700).astype(str)), "interleaved": np.char.add("S", (g % 3).astype(str))}
    subject["numbers"] = g // 900
    action = np.array(["walk", "été", "x" * 50])[(g // 1100) % 3]
    path = tmp_path / "p.h5"
    write_arrays(path, {"joints3d": np.zeros((F, 1, 3)), "subject": subject[pattern], "action": action})
    src = FrameSource(path, "poses")
    st._LABEL_RUNS.clear()
    sels = [(0, F), (0, 1), (699, 701), (4999, 5000), (1234, 4321), (4000, 9000)]
    want = {ab: read_frames(path, ["subject", "action"], slice(*ab), F) for ab in sels}
    list(st.sequence_label_bytes(src, 1024))
    kept = {k for (_, k) in st._LABEL_RUNS}
    assert kept == {"runs": {"subject", "action"}, "interleaved": {"action"}, "numbers": {"action"}}[pattern]
    read = []
    rows = st._rows
    monkeypatch.setattr(st, "_rows", lambda ds, sel: read.append(ds.name) or rows(ds, sel))
    for ab, w in want.items():
        got = read_frames(path, ["subject", "action"], slice(*ab), F)
        for k in w:
            assert got[k].dtype == w[k].dtype and np.array_equal(got[k], w[k]), (ab, k)
    assert {x.strip("/") for x in read} == {"subject", "action"} - kept  # the kept ones are not read again
    write_arrays(path, {"joints3d": np.zeros((F, 1, 3)), "subject": subject[pattern], "action": action[::-1]})
    got = read_frames(path, ["action"], slice(0, F), F)["action"]
    assert np.array_equal(got, action[::-1])  # the file changed: read again
    st._LABEL_RUNS.clear()
