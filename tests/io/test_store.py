"""Key -> array storage (npz / h5), provenance, atomic writes."""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import os

import h5py
import numpy as np
import pytest

import ppp_toolkit
from ppp_toolkit.errors import InputError
from ppp_toolkit.io import store
from ppp_toolkit.io.atomic import atomic_path, atomic_write_text
from ppp_toolkit.io.store import file_sha256, get_json, get_str, provenance, read_arrays, write_arrays

FMTS = ["npz", "h5"]


def sample():
    return {
        "floats": np.arange(12, dtype=np.float64).reshape(3, 4) / 7,
        "float32": np.linspace(0, 1, 5, dtype=np.float32),
        "ints": np.array([1, -2, 3], dtype=np.int64),
        "bools": np.array([True, False, True]),
        "names": np.array(["pelvis", "Zoë", "测试"]),
        "title": "a 0-d string: ünïcode",
        "scalar": np.float64(2.5),
        "meta": {"method": "HT", "lambdas": {"1": 0.5}, "arr": np.arange(3), "n": np.int64(4)},
        "file": np.ones(2),  # a key np.savez would refuse (clashes with its argument name)
        "big": np.random.default_rng(0).normal(size=(100, 17, 3)),  # > 1024 values: compressed in h5
        "empty_names": np.array([], dtype=str),
        "skipped": None,
    }


@pytest.mark.parametrize("fmt", FMTS)
def test_round_trip_same_keys_and_values(tmp_path, fmt):
    p = tmp_path / f"x.{fmt}"
    data = sample()
    write_arrays(p, data)
    d = read_arrays(p)
    assert set(d) == set(data) - {"skipped"}
    for k in ("floats", "float32", "ints", "bools", "big", "file"):
        assert d[k].dtype == np.asarray(data[k]).dtype, k
        assert np.array_equal(d[k], data[k]), k
    assert d["names"].dtype.kind == "U" and d["names"].tolist() == ["pelvis", "Zoë", "测试"]
    assert get_str(d, "title", p) == "a 0-d string: ünïcode"
    assert float(d["scalar"]) == 2.5 and d["scalar"].shape == ()
    assert get_json(d, "meta", p) == {"method": "HT", "lambdas": {"1": 0.5}, "arr": [0, 1, 2], "n": 4}
    assert d["empty_names"].shape == (0,) and d["empty_names"].dtype.kind == "U"


def test_npz_and_h5_agree(tmp_path):
    write_arrays(tmp_path / "a.npz", sample())
    write_arrays(tmp_path / "a.h5", sample())
    a, b = read_arrays(tmp_path / "a.npz"), read_arrays(tmp_path / "a.h5")
    assert set(a) == set(b)
    for k in a:
        assert a[k].shape == b[k].shape and a[k].dtype.kind == b[k].dtype.kind, k
        assert np.array_equal(a[k], b[k]), k


def test_h5_layout_root_datasets_utf8(tmp_path):
    p = tmp_path / "x.h5"
    write_arrays(p, sample())
    with h5py.File(p, "r") as f:
        assert all(isinstance(v, h5py.Dataset) for v in f.values())  # all at the root, no groups
        for k in ("names", "title", "meta"):
            info = h5py.check_string_dtype(f[k].dtype)
            assert info is not None and info.encoding == "utf-8", k
        assert f["names"][1].decode("utf-8") == "Zoë"


def test_npz_is_never_pickled(tmp_path):
    p = tmp_path / "x.npz"
    write_arrays(p, {"a": np.arange(3)})
    with np.load(p, allow_pickle=False) as z:  # plain .npy members
        assert z.files == ["a"]
    with pytest.raises(InputError, match="key 'bad'.*object array"):
        write_arrays(p, {"bad": np.array([{"x": 1}, 2], dtype=object)})
    with pytest.raises(InputError, match="key 'ragged'"):
        write_arrays(p, {"ragged": [[1, 2], [3]]})


def test_bad_keys_and_formats(tmp_path):
    with pytest.raises(InputError, match="invalid key 'a/b'"):
        write_arrays(tmp_path / "x.h5", {"a/b": np.ones(2)})
    with pytest.raises(InputError, match=r"unknown file format '\.csv'; expected \.npz or \.h5"):
        write_arrays(tmp_path / "x.csv", {"a": 1})
    with pytest.raises(InputError, match="no such file"):
        read_arrays(tmp_path / "nope.npz")
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("fmt", FMTS)
def test_corrupt_files(tmp_path, fmt):
    p = tmp_path / f"x.{fmt}"
    p.write_bytes(b"this is not a real file" * 10)
    with pytest.raises(InputError, match=rf"x\.{fmt}: not an (\.npz|HDF5)"):
        read_arrays(p)
    # a real zip that is not an npz still fails with a reading error, never a traceback
    if fmt == "npz":
        import zipfile

        with zipfile.ZipFile(p, "w") as z:
            z.writestr("a.npy", b"not npy")
        with pytest.raises(InputError, match=r"x\.npz: cannot read as \.npz"):
            read_arrays(p)


def test_get_str_and_json_errors(tmp_path):
    d = {"s": np.array("{not json"), "a": np.arange(3)}
    with pytest.raises(InputError, match="f.npz: key 'a': expected a string"):
        get_str(d, "a", "f.npz")
    with pytest.raises(InputError, match="key 's': expected a JSON string"):
        get_json(d, "s", "f.npz")
    assert get_str(d, "missing", "f.npz", "dflt") == "dflt"


# ---------------------------------------------------------------------- atomic writes
@pytest.mark.parametrize("fmt", FMTS)
def test_failing_write_leaves_nothing(tmp_path, fmt, monkeypatch):
    p = tmp_path / f"out.{fmt}"
    if fmt == "npz":

        def boom(f, items, *a):
            f.write(b"partial")
            raise RuntimeError("disk full")

        monkeypatch.setattr(store, "_write_npz", boom)
    else:
        real = h5py.Group.create_dataset
        calls = []

        def boom(self, name, *a, **k):
            calls.append(name)
            if len(calls) == 2:
                raise RuntimeError("disk full")
            return real(self, name, *a, **k)

        monkeypatch.setattr(h5py.Group, "create_dataset", boom)
    with pytest.raises(RuntimeError, match="disk full"):
        write_arrays(p, {"a": np.ones(3), "b": np.zeros(3)})
    assert list(tmp_path.iterdir()) == []  # no file, no temporary file


def test_failing_rewrite_keeps_old_file(tmp_path, monkeypatch):
    p = tmp_path / "out.npz"
    write_arrays(p, {"a": np.ones(3)})
    before = p.read_bytes()

    def boom(f, items, *a):
        raise KeyboardInterrupt

    monkeypatch.setattr(store, "_write_npz", boom)
    with pytest.raises(KeyboardInterrupt):
        write_arrays(p, {"a": np.zeros(3)})
    assert p.read_bytes() == before
    assert [x.name for x in tmp_path.iterdir()] == ["out.npz"]


def test_atomic_path_permissions_and_text(tmp_path):
    p = tmp_path / "sub" / "note.txt"
    atomic_write_text(p, "héllo")
    assert p.read_text(encoding="utf-8") == "héllo"
    mask = os.umask(0)
    os.umask(mask)
    assert p.stat().st_mode & 0o777 == 0o666 & ~mask  # not mkstemp's 0600
    with atomic_path(tmp_path / "x.png") as tmp:
        assert tmp.suffix == ".png" and tmp.parent == tmp_path and tmp.name.startswith(".x.png.")
        tmp.write_bytes(b"1")
    assert (tmp_path / "x.png").read_bytes() == b"1"


def test_temporary_files_are_written_without_truncation(tmp_path, monkeypatch):
    """Writers open atomic_path's empty temporary file without O_TRUNC (open_new: "r+"; create_h5:
    the h5 file created in its place, "x"): ext4 flushes a truncated-then-written file at close."""
    from ppp_toolkit.io.atomic import create_h5, open_new

    with atomic_path(tmp_path / "a.bin") as tmp:
        tmp.write_bytes(b"abcdef")  # (empty in use: written here to see that open_new keeps it)
        with open_new(tmp) as f:
            f.write(b"xy")
    assert (tmp_path / "a.bin").read_bytes() == b"xycdef"
    with atomic_path(tmp_path / "b.csv") as tmp, open_new(tmp, "w", newline="") as f:
        f.write("a,b\r\n1,2\n")
    assert (tmp_path / "b.csv").read_bytes() == b"a,b\r\n1,2\n"
    with pytest.raises(ValueError, match="mode 'wb' or 'w'"):
        open_new(tmp_path / "a.bin", "ab")
    modes = []
    real = h5py.File
    monkeypatch.setattr(h5py, "File", lambda p, mode="r", **k: modes.append(mode) or real(p, mode, **k))
    with atomic_path(tmp_path / "c.h5") as tmp:
        with create_h5(tmp) as f:
            f["x"] = np.arange(3)
    assert modes == ["x"]
    monkeypatch.setattr(h5py, "File", real)
    with h5py.File(tmp_path / "c.h5", "r") as f:
        assert f["x"][:].tolist() == [0, 1, 2]
    write_arrays(tmp_path / "d.npz", {"a": np.arange(4)})
    write_arrays(tmp_path / "d.h5", {"a": np.arange(4)})
    assert read_arrays(tmp_path / "d.npz")["a"].tolist() == read_arrays(tmp_path / "d.h5")["a"].tolist() == [0, 1, 2, 3]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a.bin", "b.csv", "c.h5", "d.h5", "d.npz"]


# ---------------------------------------------------------------------- provenance
def test_provenance_record(tmp_path):
    f = tmp_path / "in.bin"
    f.write_bytes(b"abc")
    d = tmp_path / "folder"
    d.mkdir()
    (d / "a.txt").write_text("1")
    prov = provenance(inputs=[f, d, tmp_path / "missing.npz"], command="ppp simulate x", params={"sigma": 2.0}, seed=7)
    assert prov["toolkit"] == "ppp_toolkit" and prov["version"] == ppp_toolkit.__version__
    assert prov["command"] == "ppp simulate x" and prov["params"] == {"sigma": 2.0} and prov["seed"] == 7
    t = dt.datetime.fromisoformat(prov["time"])
    assert t.tzinfo is not None and abs((dt.datetime.now(dt.timezone.utc) - t).total_seconds()) < 60
    ins = prov["inputs"]
    assert ins[0] == {"path": str(f), "sha256": hashlib.sha256(b"abc").hexdigest()}
    assert ins[0]["sha256"] == file_sha256(f)
    assert len(ins[1]["sha256"]) == 64
    assert ins[2] == {"path": str(tmp_path / "missing.npz"), "sha256": None}
    json.dumps(prov)  # JSON-able
    assert provenance(inputs=f)["inputs"][0]["sha256"] == ins[0]["sha256"]  # a single path works too
    assert provenance()["command"].startswith("ppp")


def test_text_file_with_npz_or_h5_suffix_is_refused_clearly(tmp_path):
    from ppp_toolkit.errors import InputError
    from ppp_toolkit.io.store import read_arrays

    for name, what in (("bad.npz", "not an .npz file"), ("bad.h5", "not an HDF5")):
        p = tmp_path / name
        p.write_text("garbage")
        with pytest.raises(InputError, match=what):
            read_arrays(p)
