"""The fast I/O of the store (issue 16 item 0): uncompressed by default, ``compress`` as an
option (argument, ``$PPP_COMPRESS``, ``--compress``), the one-pass npz reader (== ``np.load``
bit for bit, old compressed files included), the hash computed alongside reading."""

from __future__ import annotations

import hashlib
import json
import os
import zipfile

import h5py
import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io import store
from ppp_toolkit.io.store import file_sha256, read_arrays, write_arrays


@pytest.fixture(autouse=True)
def _no_env(monkeypatch):
    monkeypatch.delenv(store.COMPRESS_ENV, raising=False)
    store.set_default_compress(None)
    yield
    store.set_default_compress(None)


def data():
    rng = np.random.default_rng(3)
    return {
        "joints3d": rng.normal(size=(300, 17, 3)) * 1000,
        "conf": rng.uniform(size=(300, 4, 17)).astype(np.float32),
        "fortran": np.asfortranarray(rng.normal(size=(40, 30))),
        "big_endian": np.arange(2000, dtype=">f8"),
        "n_views": rng.integers(0, 5, size=(300, 17)).astype(np.int16),
        "filled": rng.uniform(size=(300, 17)) > 0.5,
        "names": np.array(["pelvis", "Zoë", "测试"]),
        "title": "ünïcode",
        "scalar": np.float64(2.5),
        "empty": np.zeros((0, 17, 3)),
        "meta": {"a": 1},
    }


def same(a: dict, b: dict) -> None:
    assert sorted(a) == sorted(b)
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        assert x.dtype == y.dtype and x.shape == y.shape, k
        assert x.tobytes() == y.tobytes(), k  # bit for bit (NaN payloads, -0.0)


def _members(p):
    with zipfile.ZipFile(p) as zf:
        return {i.filename: i.compress_type for i in zf.infolist()}


@pytest.mark.parametrize("fmt", ["npz", "h5"])
def test_compressed_and_uncompressed_read_back_identical(tmp_path, fmt):
    d = data()
    d["joints3d"][5, 3] = np.nan
    d["joints3d"][6, 2, 1] = -0.0
    plain, packed = tmp_path / f"plain.{fmt}", tmp_path / f"packed.{fmt}"
    write_arrays(plain, d)
    write_arrays(packed, d, compress=True)
    a, b = read_arrays(plain), read_arrays(packed)
    same(a, b)
    np.testing.assert_array_equal(a["joints3d"], d["joints3d"])
    assert packed.stat().st_size < plain.stat().st_size
    if fmt == "npz":
        assert set(_members(plain).values()) == {zipfile.ZIP_STORED}
        assert set(_members(packed).values()) == {zipfile.ZIP_DEFLATED}
    else:
        with h5py.File(plain) as f:
            assert f["joints3d"].compression is None
        with h5py.File(packed) as f:
            assert f["joints3d"].compression == "gzip" and f["joints3d"].shuffle


def test_default_from_env_and_override(tmp_path, monkeypatch):
    d = {"a": np.arange(5000.0)}
    write_arrays(tmp_path / "0.npz", d)
    assert _members(tmp_path / "0.npz") == {"a.npy": zipfile.ZIP_STORED}
    monkeypatch.setenv(store.COMPRESS_ENV, "1")
    assert store.default_compress()
    write_arrays(tmp_path / "1.npz", d)
    assert _members(tmp_path / "1.npz") == {"a.npy": zipfile.ZIP_DEFLATED}
    write_arrays(tmp_path / "2.npz", d, compress=False)  # the argument wins
    assert _members(tmp_path / "2.npz") == {"a.npy": zipfile.ZIP_STORED}
    store.set_default_compress(False)
    write_arrays(tmp_path / "3.npz", d)
    assert _members(tmp_path / "3.npz") == {"a.npy": zipfile.ZIP_STORED}
    store.set_default_compress(None)
    monkeypatch.setenv(store.COMPRESS_ENV, "maybe")
    with pytest.raises(InputError, match="PPP_COMPRESS: expected 1 or 0"):
        write_arrays(tmp_path / "4.npz", d)
    assert not (tmp_path / "4.npz").exists()


@pytest.mark.parametrize("saver", [np.savez, np.savez_compressed], ids=["savez", "savez_compressed"])
def test_files_of_numpy_and_old_toolkit_files_read_as_np_load(tmp_path, saver):
    d = {k: v for k, v in data().items() if isinstance(v, np.ndarray)}
    p = tmp_path / "np.npz"
    saver(p, **d)
    got = read_arrays(p)
    with np.load(p) as z:
        ref = {k: z[k] for k in z.files}
    same(got, ref)
    # the toolkit's own old (compressed) files
    old, new = tmp_path / "old.npz", tmp_path / "new.npz"
    write_arrays(old, data(), compress=True)
    write_arrays(new, data())
    same(read_arrays(old), read_arrays(new))


def test_fast_reader_equals_np_load_and_arrays_are_writable(tmp_path):
    p = tmp_path / "a.npz"
    write_arrays(p, data())
    got = read_arrays(p)
    with np.load(p) as z:
        ref = {k: z[k] for k in z.files}
    same(got, ref)
    assert got["fortran"].flags.f_contiguous
    for v in got.values():
        assert v.flags.writeable and v.flags.owndata or v.base is not None
    got["joints3d"] *= 2  # a fresh array, not a view of the file
    same(read_arrays(p), ref)


def test_corrupt_stored_member_is_refused_like_before(tmp_path):
    p = tmp_path / "a.npz"
    write_arrays(p, {"a": np.arange(10000.0)})
    b = bytearray(p.read_bytes())
    b[5000] ^= 0xFF  # inside the array data
    p.write_bytes(bytes(b))
    with pytest.raises(InputError, match=r"cannot read as \.npz \(BadZipFile: Bad CRC-32"):
        read_arrays(p)


def test_truncated_stored_npz_refused(tmp_path):
    p = tmp_path / "a.npz"
    write_arrays(p, {"a": np.arange(10000.0), "b": np.ones(3)})
    raw = p.read_bytes()
    p.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(InputError):
        read_arrays(p)


@pytest.mark.parametrize("fmt", ["npz", "h5"])
def test_hash_of_a_big_input_computed_once_and_right(tmp_path, fmt, monkeypatch):
    p = tmp_path / f"big.{fmt}"
    write_arrays(p, {"a": np.random.default_rng(0).normal(size=(store.BACKGROUND_HASH_BYTES // 8 + 10,))})
    store.clear_hash_cache()
    read_arrays(p)
    calls = []
    real_open = open

    def spy(path, *a, **k):
        calls.append(str(path))
        return real_open(path, *a, **k)

    monkeypatch.setattr("builtins.open", spy)
    h = file_sha256(p)
    monkeypatch.undo()
    assert str(p) not in calls  # not read a second time
    assert h == hashlib.sha256(p.read_bytes()).hexdigest()
    assert store.provenance([p], command="x")["inputs"] == [{"path": str(p), "sha256": h}]


def test_hash_cache_follows_changes(tmp_path):
    p = tmp_path / "a.npz"
    write_arrays(p, {"a": np.arange(10.0)})
    h1 = file_sha256(p)
    write_arrays(p, {"a": np.arange(11.0)})  # a new file (atomic rename): new inode, mtime, size
    h2 = file_sha256(p)
    assert h1 != h2 == hashlib.sha256(p.read_bytes()).hexdigest()
    # rewritten in place with the same size: a new mtime
    st = os.stat(p)
    raw = bytearray(p.read_bytes())
    raw[-30] ^= 1
    p.write_bytes(bytes(raw))
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    assert file_sha256(p) == hashlib.sha256(p.read_bytes()).hexdigest() != h2


@pytest.mark.parametrize("fmt", ["npz", "h5"])
@pytest.mark.parametrize("compress", [False, True])
def test_read_only_some_keys(tmp_path, fmt, compress):
    p = tmp_path / f"a.{fmt}"
    write_arrays(p, data(), compress=compress)
    got = read_arrays(p, keys=("title", "n_views", "absent"))
    assert sorted(got) == ["n_views", "title"]
    same(got, {k: v for k, v in read_arrays(p).items() if k in got})


def test_after_fork_the_child_drops_the_parents_pending_hashes(tmp_path):
    """What ``os.register_at_fork`` runs in a child: a hash being computed by a thread of the
    parent would never finish there, so it is forgotten and computed afresh (no real fork here:
    forking a process with threads is what the test would warn about)."""
    p = tmp_path / "big.npz"
    write_arrays(p, {"a": np.zeros(store.BACKGROUND_HASH_BYTES // 8 + 10)})
    store.clear_hash_cache()
    read_arrays(p)
    pending = [v for v in store._HASHES.values() if not isinstance(v, str)]
    store._after_fork_in_child()
    assert not [v for v in store._HASHES.values() if not isinstance(v, str)]
    assert file_sha256(p) == hashlib.sha256(p.read_bytes()).hexdigest()
    for v in pending:
        v.result()  # the parent's thread itself finishes


def test_big_files_digest_kept_between_runs_and_dropped_on_change(tmp_path, monkeypatch):
    """A big input's SHA-256 is kept on disk (``$PPP_DIGEST_CACHE``), so a later run (here: a
    cleared in-process cache) does not read the file again; any change to the file (size, mtime,
    ctime, inode) is a miss, and a wrong entry is never used."""
    cache = tmp_path / "cache"
    monkeypatch.setenv(store.DIGEST_CACHE_ENV, str(cache))
    monkeypatch.setattr(store, "DISK_DIGEST_MIN_BYTES", 1 << 10)
    p = tmp_path / "big.h5"
    write_arrays(p, {"a": np.random.default_rng(1).normal(size=4096)})
    truth = hashlib.sha256(p.read_bytes()).hexdigest()
    store.clear_hash_cache()
    assert file_sha256(p) == truth and len(list(cache.iterdir())) == 1
    store.clear_hash_cache()
    opened = []
    real_open = open
    monkeypatch.setattr("builtins.open", lambda path, *a, **k: (opened.append(str(path)), real_open(path, *a, **k))[1])
    assert file_sha256(p) == truth and str(p) not in opened  # from the kept digest: the file is not read
    store._hash_in_background(p, os.stat(p))  # nor hashed in the background
    monkeypatch.undo()
    monkeypatch.setenv(store.DIGEST_CACHE_ENV, str(cache))
    monkeypatch.setattr(store, "DISK_DIGEST_MIN_BYTES", 1 << 10)
    assert not [v for v in store._HASHES.values() if not isinstance(v, str)]
    # changed in place, same size, mtime set back: ctime moved, so the kept digest is not used
    st = os.stat(p)
    raw = bytearray(p.read_bytes())
    raw[-30] ^= 1
    p.write_bytes(bytes(raw))
    os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))
    store.clear_hash_cache()
    assert file_sha256(p) == hashlib.sha256(bytes(raw)).hexdigest() != truth
    # a tampered entry (another key) is ignored; off = no cache at all
    for e in cache.iterdir():
        rec = json.loads(e.read_text())
        rec["key"]["size"] += 1
        e.write_text(json.dumps(rec))
    store.clear_hash_cache()
    assert file_sha256(p) == hashlib.sha256(bytes(raw)).hexdigest()
    monkeypatch.setenv(store.DIGEST_CACHE_ENV, "off")
    assert store._digest_dir() is None
    small = tmp_path / "small.npz"
    write_arrays(small, {"a": np.arange(3.0)})
    monkeypatch.setenv(store.DIGEST_CACHE_ENV, str(tmp_path / "c2"))
    monkeypatch.setattr(store, "DISK_DIGEST_MIN_BYTES", 64 << 20)
    file_sha256(small)
    assert not (tmp_path / "c2").exists()  # small files are not kept
