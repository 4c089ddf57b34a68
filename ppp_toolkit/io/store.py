"""Generic key -> array storage in ``.npz`` or ``.h5`` with the same keys.

- npz: a zip of ``.npy`` members; strings are numpy unicode arrays; never pickled.
- h5: one dataset per key at the root; strings stored as UTF-8 (``h5py.string_dtype``):
  arrays fixed-width (:func:`h5_string_width`: a label column reads and writes as plain
  bytes), a single string variable-length; scalars as 0-d datasets.
- Compression (one rule for every writer, :func:`write_arrays`): off by default (npz members
  stored, h5 datasets contiguous: writing runs at the speed of the disk); ``compress=True``
  (``--compress`` on the writing commands, or ``PPP_COMPRESS=1`` in the environment) gives
  the archival form: deflate in npz, gzip + shuffle in h5.  Readers read both.
- Reading a big file starts hashing it in a background thread (:func:`read_arrays`), from
  the same pages as the read, while it is parsed and validated: the provenance of an output
  made from it (:func:`provenance`) does not read it again.  Hashes are cached per process
  by (path, size, mtime, inode).
- ``provenance`` (a dict) is stored as a JSON string under the key ``provenance``;
  other dict-valued entries are stored as JSON strings too (``meta`` etc.).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import hashlib
import json
import os
import shlex
import struct
import sys
import threading
import zipfile
import zlib
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import InputError, where
from .atomic import atomic_path, create_h5, open_new

FORMATS = (".npz", ".h5", ".hdf5")
JSON_KEYS_SUFFIX = "_json"


#: environment variable giving the default of ``compress`` for every writer (1/0, true/false, yes/no, on/off)
COMPRESS_ENV = "PPP_COMPRESS"
_COMPRESS_OVERRIDE: list = [None]


def set_default_compress(flag: bool | None) -> None:
    """Set the process-wide default of ``compress`` (None: back to ``$PPP_COMPRESS``, else off).

    The CLI's ``--compress/--no-compress`` sets it for one command."""
    _COMPRESS_OVERRIDE[0] = None if flag is None else bool(flag)


def default_compress() -> bool:
    """Whether writers compress when not told: :func:`set_default_compress`, else ``$PPP_COMPRESS``, else no."""
    if _COMPRESS_OVERRIDE[0] is not None:
        return bool(_COMPRESS_OVERRIDE[0])
    v = os.environ.get(COMPRESS_ENV, "").strip().lower()
    if v in ("", "0", "false", "no", "off"):
        return False
    if v in ("1", "true", "yes", "on"):
        return True
    raise InputError(f"{COMPRESS_ENV}: expected 1 or 0 (true/false, yes/no, on/off), got {v!r}")


# SHA-256 of files read or hashed by this process: (real path, size, mtime_ns, inode) -> hex digest
_HASHES: dict = {}
_HASHES_LOCK = threading.Lock()


def _hash_key(path, st=None):
    st = st if st is not None else os.stat(path)
    return (os.path.realpath(path), st.st_size, st.st_mtime_ns, st.st_ino)


#: files at least this big keep their SHA-256 on disk between runs (:func:`_disk_digest`)
DISK_DIGEST_MIN_BYTES = 64 << 20
DIGEST_CACHE_ENV = "PPP_DIGEST_CACHE"


def _digest_dir() -> Path | None:
    """Where big files' digests are kept between runs: ``$PPP_DIGEST_CACHE`` (a folder; ``off``
    / ``0`` = nowhere), else ``$XDG_CACHE_HOME/ppp_toolkit/sha256``, else
    ``~/.cache/ppp_toolkit/sha256``."""
    v = os.environ.get(DIGEST_CACHE_ENV, "").strip()
    if v.lower() in ("0", "off", "false", "no", "none"):
        return None
    if v:
        return Path(v)
    base = os.environ.get("XDG_CACHE_HOME", "").strip() or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "ppp_toolkit" / "sha256"


def _disk_key(path, st) -> dict:
    # what changes whenever the bytes can have changed: the file (device, inode), its size, and
    # its modification and status-change times (ctime moves on every write and cannot be set back)
    return {"path": os.path.realpath(path), "dev": st.st_dev, "ino": st.st_ino, "size": st.st_size,
            "mtime_ns": st.st_mtime_ns, "ctime_ns": st.st_ctime_ns}  # fmt: skip


def _disk_entry(key: dict) -> Path | None:
    d = _digest_dir()
    if d is None:
        return None
    name = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:40]
    return d / f"{name}.json"


def _disk_digest(path, st) -> str | None:
    """The SHA-256 kept for ``path`` by an earlier run, if the file has not changed since
    (:func:`_disk_key`); None for a small file, an unknown or changed one, or no cache."""
    if st.st_size < DISK_DIGEST_MIN_BYTES:
        return None
    key = _disk_key(path, st)
    entry = _disk_entry(key)
    if entry is None:
        return None
    try:
        rec = json.loads(entry.read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(rec, dict) or rec.get("key") != key or not isinstance(rec.get("sha256"), str):
        return None
    return rec["sha256"]


def _keep_digest(path, st, digest: str) -> None:
    """Keep a big file's digest for later runs (written atomically; never an error): only if the
    file is unchanged since ``st``, the stat taken before it was read."""
    if st.st_size < DISK_DIGEST_MIN_BYTES:
        return
    with contextlib.suppress(OSError, ValueError):
        key = _disk_key(path, st)
        if _disk_key(path, os.stat(path)) != key:
            return  # it changed while it was read: the digest may be of neither version
        entry = _disk_entry(key)
        if entry is None:
            return
        entry.parent.mkdir(parents=True, exist_ok=True)
        tmp = entry.with_name(f".{entry.name}.{os.getpid()}.{threading.get_ident()}.tmp")
        tmp.write_text(json.dumps({"key": key, "sha256": digest}))
        os.replace(tmp, entry)


def _remember_hash(key, digest: str) -> None:
    with _HASHES_LOCK:
        if len(_HASHES) > 4096:
            _HASHES.clear()
        _HASHES[key] = digest


def _after_fork_in_child() -> None:
    # a hash being computed by a thread of the parent would never finish in the child
    global _HASHES_LOCK
    _HASHES_LOCK = threading.Lock()
    for k in [k for k, v in _HASHES.items() if not isinstance(v, str)]:
        del _HASHES[k]


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


def clear_hash_cache() -> None:
    """Forget the hashes this process has computed (the next :func:`file_sha256` reads the file)."""
    with _HASHES_LOCK:
        _HASHES.clear()


def file_sha256(path) -> str:
    """SHA-256 (hex) of a file's bytes; a file this process has read (or hashed) since it last
    changed (same path, size, mtime and inode) is not read again."""
    try:
        key = _hash_key(path)
    except OSError:
        key = None
    if key is not None:
        with _HASHES_LOCK:
            hit = _HASHES.get(key)
        if isinstance(hit, _PendingHash):
            hit = hit.result()
            if hit is not None:
                _remember_hash(key, hit)
        if hit is not None:
            return hit
    st = None
    with contextlib.suppress(OSError):
        st = os.stat(path)
        hit = _disk_digest(path, st)
        if hit is not None:
            if key is not None:
                _remember_hash(key, hit)
            return hit
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 24), b""):
            h.update(chunk)
    digest = h.hexdigest()
    if key is not None:
        _remember_hash(key, digest)
    if st is not None:
        _keep_digest(path, st, digest)
    return digest


def provenance(inputs=(), command: str | None = None, params: dict | None = None, seed=None) -> dict:
    """Provenance record written into every output file.

    ``{"toolkit": "ppp_toolkit", "version", "command", "time" (UTC ISO 8601),
    "inputs": [{"path", "sha256"}], "params", "seed"}``.  A directory input gets a
    SHA-256 over its files (relative names and contents); an input that does not exist is
    recorded with ``"sha256": null``.  ``command`` defaults to ``ppp`` + ``sys.argv[1:]``.
    """
    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    ins = []
    for p in inputs:
        p = Path(p)
        if p.is_file():
            ins.append({"path": str(p), "sha256": file_sha256(p)})
        elif p.is_dir():
            ins.append({"path": str(p), "sha256": _dir_sha256(p)})
        else:
            ins.append({"path": str(p), "sha256": None})
    return {
        "toolkit": "ppp_toolkit",
        "version": __version__,
        "command": command if command is not None else shlex.join(["ppp"] + sys.argv[1:]),
        "time": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "inputs": ins,
        "params": params or {},
        "seed": seed,
    }


def _dir_sha256(p: Path) -> str:
    h = hashlib.sha256()
    for f in sorted(x for x in p.rglob("*") if x.is_file()):
        h.update(str(f.relative_to(p)).encode())
        h.update(file_sha256(f).encode())
    return h.hexdigest()


def check_format(path) -> str:
    suf = Path(path).suffix.lower()
    if suf not in FORMATS:
        raise InputError(f"{path}: unknown file format '{suf}'; expected .npz or .h5")
    return suf


#: below this many values, strings are encoded / decoded one by one (no np.unique)
_DISTINCT_MIN = 64


def encode_utf8(a) -> np.ndarray:
    """``np.char.encode(a, "utf-8")`` of a ``str`` array (any shape; the same ``S`` array, its
    width the longest encoding), each distinct value encoded once: a file's labels repeat
    for every frame, and encoding 65,536 of them one by one takes ~30 ms against ~3 ms."""
    a = np.asarray(a)
    if a.ndim == 0 or a.size < _DISTINCT_MIN:
        return np.char.encode(a, "utf-8")
    runs = _few_runs(a.ravel())
    if runs is not None:
        starts, lengths = runs
        return np.repeat(encode_utf8(a.ravel()[starts]), lengths).reshape(a.shape)
    values, inverse = np.unique(a.ravel(), return_inverse=True)
    return np.char.encode(values, "utf-8")[inverse.ravel()].reshape(a.shape)


#: a 1-D array's runs of equal values are "few" (converted a run at a time) when there are at
#: most 1/FEW_RUNS as many as values: a label column, one run per sequence
FEW_RUNS = 64


def value_runs(flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, lengths)`` ``(n_runs,)`` of the runs of equal values of a 1-D array, in order
    (none for an empty array): one linear pass."""
    if flat.size == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    starts = np.concatenate([np.zeros(1, np.int64), np.flatnonzero(flat[1:] != flat[:-1]) + 1])
    return starts, np.diff(np.concatenate([starts, [flat.size]]))


def _few_runs(flat: np.ndarray):
    """:func:`value_runs` of a 1-D array when they are few (:data:`FEW_RUNS`), else None: the
    values of a run are then converted once (a linear pass, not a sort)."""
    starts, lengths = value_runs(flat)
    return (starts, lengths) if FEW_RUNS * len(starts) <= flat.size else None


def decode_utf8(a) -> np.ndarray:
    """A ``str`` array of UTF-8 strings read from a file: ``a`` an ``S`` array or an object
    array of ``bytes`` / ``str`` (h5py's variable-length strings), any shape.  The result is
    what decoding every value one by one gives (``np.array([...], dtype=str)``: its width the
    longest string), each distinct value decoded once.  Values with a trailing NUL byte, or
    of other types, take the one-by-one path (``str(x)`` for a non-``bytes`` value)."""
    a = np.asarray(a)
    if a.dtype.kind == "U":
        return a
    flat = a.ravel()
    b = None
    if a.dtype.kind == "S":
        b = flat
    elif a.dtype.kind == "O" and flat.size >= _DISTINCT_MIN and isinstance(flat[0], bytes):
        try:  # one fixed-width copy, if no value loses a trailing NUL byte (or is not bytes/ASCII str)
            s = flat.astype("S")
            if np.array_equal(np.frompyfunc(len, 1, 1)(flat).astype(np.int64), np.char.str_len(s)):
                b = s
        except (TypeError, ValueError, UnicodeError):
            pass
    if b is None or b.size < _DISTINCT_MIN:
        return np.array(
            [x.decode("utf-8") if isinstance(x, bytes) else str(x) for x in flat.tolist()], dtype=str
        ).reshape(a.shape)
    runs = _few_runs(b)
    if runs is not None:
        starts, lengths = runs
        return np.repeat(decode_utf8(b[starts]), lengths).reshape(a.shape)
    values, inverse = np.unique(b, return_inverse=True)
    text = np.array([x.decode("utf-8") for x in values.tolist()], dtype=str)
    return text[inverse.ravel()].reshape(a.shape)


#: string arrays are stored fixed-width in h5 up to this many UTF-8 bytes a value (longer:
#: variable-length; :func:`h5_string_width`)
H5_FIXED_STRING_MAX = 256


def h5_string_width(nbytes: int) -> int | None:
    """The width in bytes of an h5 string array whose longest value is ``nbytes`` bytes of
    UTF-8: the next power of two >= max(8, ``nbytes``), or None (variable-length) beyond
    :data:`H5_FIXED_STRING_MAX`.  Fixed-width strings are read and written as one block of
    bytes (h5py's variable-length strings are a Python object a row: 0.4 s per million rows of
    a label, each way); the width depends only on the longest value, so a file written a
    frame range at a time (:class:`~ppp_toolkit.stream.ChunkedH5Writer`) stores its labels
    with the dtype a whole-array write gives."""
    n = max(8, int(nbytes))
    w = 1 << (n - 1).bit_length()
    return w if w <= H5_FIXED_STRING_MAX else None


def create_h5_strings(f, key: str, a, **kw):
    """Dataset ``key`` of h5 file ``f`` holding the ``str`` array ``a`` (any shape) as UTF-8:
    fixed-width (:func:`h5_string_width`) or, for a 0-d value or longer values,
    variable-length.  ``kw``: ``create_dataset``'s other arguments (chunks)."""
    import h5py

    a = np.asarray(a)
    if a.ndim == 0:
        return f.create_dataset(key, data=a.item().encode("utf-8"), dtype=h5py.string_dtype("utf-8"), **kw)
    enc = encode_utf8(a)
    w = h5_string_width(enc.dtype.itemsize)
    dt = h5py.string_dtype("utf-8", w)  # (converted to it: h5py writes a plain S array as ASCII)
    return f.create_dataset(key, data=enc.astype(dt), dtype=dt, **kw)


def _to_storable(v, key="?", path=None):
    if isinstance(v, dict):
        return np.array(json.dumps(v, default=_json_default))
    if isinstance(v, str):
        return np.array(v)
    try:
        a = np.asarray(v)
    except ValueError as e:  # ragged lists
        raise InputError(f"{where(path, key)}cannot store value as an array ({e})") from None
    if a.dtype == object:
        if not all(isinstance(x, str) for x in a.ravel()):
            raise InputError(
                f"{where(path, key)}cannot store an object array (types "
                f"{sorted({type(x).__name__ for x in a.ravel()})}); use numbers, bools or strings"
            )
        a = a.astype(str)
    if a.dtype.kind == "S":
        a = np.char.decode(a, "utf-8")
    if a.dtype.kind not in "biufU":
        raise InputError(f"{where(path, key)}unsupported dtype {a.dtype}; use numbers, bools or strings")
    return a


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, (set, frozenset)):
        return sorted(o, key=str)
    if hasattr(o, "__dataclass_fields__"):
        import dataclasses

        return dataclasses.asdict(o)
    return str(o)


def _check_key(k, path) -> str:
    if not isinstance(k, str) or not k or "/" in k or k.startswith(".") or "\x00" in k:
        raise InputError(f"{path}: invalid key {k!r}: keys must be non-empty strings without '/'")
    return k


def _write_npz(f, items: dict, compress: bool = False) -> None:
    """Like ``np.savez`` (``compress``: ``np.savez_compressed``) but any key name is allowed
    (``file``...) and nothing is pickled."""
    mode = zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED
    with zipfile.ZipFile(f, mode="w", compression=mode, allowZip64=True) as zf:
        for k, a in items.items():
            with zf.open(k + ".npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(a), allow_pickle=False)


def write_arrays(path, data: dict, compress: bool | None = None) -> None:
    """Write ``{key: array|str|dict}`` atomically to ``.npz`` or ``.h5``.

    Arrays keep their dtype (numbers, bools, strings); ``str`` -> 0-d string; ``dict`` ->
    0-d JSON string; ``None`` values are skipped.  Bad keys or values raise
    :class:`InputError` before anything is written.  ``compress`` (None =
    :func:`default_compress`: off unless ``$PPP_COMPRESS`` or ``--compress``): deflate the
    npz members / gzip + shuffle the h5 datasets of more than 1024 values (smaller, several
    times slower to write); off, the bytes are stored as they are.  The values read back are
    the same either way.
    """
    suf = check_format(path)
    items = {_check_key(k, path): _to_storable(v, k, path) for k, v in data.items() if v is not None}
    compress = default_compress() if compress is None else bool(compress)
    with atomic_path(path) as tmp:
        if suf == ".npz":
            with open_new(tmp) as f:
                _write_npz(f, items, compress)
        else:
            with create_h5(tmp) as f:
                for k, a in items.items():
                    if a.dtype.kind == "U":
                        create_h5_strings(f, k, a)
                    elif compress and a.ndim and a.size > 1024:
                        f.create_dataset(k, data=a, compression="gzip", shuffle=True)
                    else:
                        f.create_dataset(k, data=a)


# An h5 dataset may declare far more data than the file stores (unwritten chunks read as the
# fill value): a few kB could ask for gigabytes.  Deflate expands at most ~1032:1, so a
# dataset that would expand more than this (beyond a small allowance) is refused unread.
H5_MAX_EXPANSION = 4096
H5_SMALL_BYTES = 64 << 20


def read_h5_dataset(ds, path, key: str):
    """``ds[()]`` after checking that the size it declares is backed by the file's storage."""
    declared = int(ds.size) * int(ds.dtype.itemsize)
    if declared > H5_SMALL_BYTES:
        stored = int(ds.id.get_storage_size())
        if declared > H5_MAX_EXPANSION * stored + H5_SMALL_BYTES:
            raise InputError(
                f"{where(path, key)}declares shape {ds.shape} ({declared} bytes) but the file stores only "
                f"{stored} bytes of it; the file is truncated or corrupt"
            )
    return ds[()]


def array_names(path) -> set:
    """The keys of an ``.npz`` / ``.h5`` file without reading their data (a file that cannot be
    listed this way goes through :func:`read_arrays`, whose messages name the problem)."""
    path = Path(path)
    try:
        if path.is_file() and path.suffix.lower() == ".npz":
            import zipfile

            with zipfile.ZipFile(path) as z:
                return {n[:-4] if n.endswith(".npy") else n for n in z.namelist()}
        if path.is_file() and path.suffix.lower() in (".h5", ".hdf5"):
            import h5py

            with h5py.File(path, "r") as f:
                return set(f.keys())
    except Exception:  # noqa: BLE001 (corrupt files: read_arrays below gives the one-line error)
        pass
    return set(read_arrays(path))


def read_arrays(path, keys=None) -> dict:
    """Read every key of an ``.npz`` / ``.h5`` file into numpy (strings as ``str`` arrays).

    ``keys``: read only these (those present; the other members are not read), e.g. to look
    at one small key of a big file."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: no such file")
    suf = check_format(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a {suf} file")
    import zipfile

    if suf == ".npz" and not zipfile.is_zipfile(path):
        raise InputError(f"{path}: not an .npz file (an npz is a zip archive of .npy arrays)")
    if suf != ".npz":
        import h5py

        if not h5py.is_hdf5(path):
            raise InputError(f"{path}: not an HDF5 (.h5) file")
    want = None if keys is None else {str(k) for k in keys}
    st = path.stat()
    if st.st_size >= BACKGROUND_HASH_BYTES and want is None:
        _hash_in_background(path, st)  # for provenance(), while the file is parsed and validated
    out: dict = {}
    try:
        if suf == ".npz":
            fast = _read_npz_fast(path, want)
            if fast is not None:
                return fast
            with np.load(path, allow_pickle=False) as z:
                for k in z.files:
                    if want is not None and k not in want:
                        continue
                    a = z[k]
                    out[k] = np.char.decode(a, "utf-8") if a.dtype.kind == "S" else a
        else:
            import h5py

            with h5py.File(path, "r") as f:
                for k, ds in f.items():
                    if not isinstance(ds, h5py.Dataset) or (want is not None and k not in want):
                        continue
                    a = read_h5_dataset(ds, path, k)
                    if isinstance(a, bytes):
                        a = np.array(a.decode("utf-8"))
                    elif isinstance(a, np.ndarray) and a.dtype.kind in ("O", "S"):
                        a = decode_utf8(a)
                    out[k] = np.asarray(a)
    except InputError:
        raise
    except Exception as e:  # corrupt / not an npz / not an h5
        raise InputError(f"{path}: cannot read as {suf} ({type(e).__name__}: {e})") from None
    return out


# ---------------------------------------------------------------------- hashing alongside reading
#: inputs of at least this size are hashed by a background thread from the moment they are read
BACKGROUND_HASH_BYTES = 4 << 20
_CHUNK = 1 << 26  # 64 MiB: hashed / copied pieces, dropped from the mapping once done


class _PendingHash:
    """The SHA-256 of a file being computed by a background thread (hashlib releases the GIL):
    started when the file is opened for reading, so that hashing runs while it is parsed and
    validated; :func:`file_sha256` waits for it."""

    def __init__(self, path, st):
        import mmap

        self.key = _hash_key(path, st)
        self._path, self._st = path, st
        self._done = threading.Event()
        self.digest: str | None = None
        with open(path, "rb") as f:
            self._mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        t = threading.Thread(target=self._run, daemon=True, name="ppp-sha256")
        t.start()

    def _run(self):
        import mmap

        mm = self._mm
        try:
            h = hashlib.sha256()
            mv = memoryview(mm)
            for i in range(0, len(mm), _CHUNK):
                n = min(_CHUNK, len(mm) - i)
                h.update(mv[i : i + n])
                if hasattr(mmap, "MADV_DONTNEED"):
                    with contextlib.suppress(OSError, ValueError):
                        mm.madvise(mmap.MADV_DONTNEED, i, n)  # keep the resident set small
            mv.release()
            self.digest = h.hexdigest()
            _keep_digest(self._path, self._st, self.digest)
        except Exception:  # noqa: BLE001 (file_sha256 then hashes the file itself)
            self.digest = None
        finally:
            with contextlib.suppress(Exception):
                mm.close()
            self._done.set()

    def result(self) -> str | None:
        self._done.wait()
        return self.digest


def _hash_in_background(path, st) -> None:
    """Start hashing ``path`` (stat ``st``) unless its hash is known or being computed."""
    if st.st_size == 0:
        return
    key = _hash_key(path, st)
    with _HASHES_LOCK:
        if key in _HASHES:
            return
    kept = _disk_digest(path, st)
    if kept is not None:  # an earlier run read it: not read again
        _remember_hash(key, kept)
        return
    try:
        pending = _PendingHash(path, st)
    except (OSError, ValueError):
        return
    with _HASHES_LOCK:
        if len(_HASHES) > 4096:
            _HASHES.clear()
        _HASHES.setdefault(key, pending)


# ---------------------------------------------------------------------- npz: one pass over a mapping
class _Unusual(Exception):
    """The fast npz reader met something it leaves to ``np.load`` (and its messages)."""


_LOCAL_HEADER = struct.Struct("<4s2B4HL2L2H")


def _npy_header(prefix):
    """``(shape, fortran_order, dtype, header_length)`` of a ``.npy`` starting with ``prefix``."""
    import io

    fp = io.BytesIO(bytes(prefix))
    version = np.lib.format.read_magic(fp)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
    else:
        raise _Unusual("npy version")
    if dtype.hasobject or dtype.itemsize == 0:
        raise _Unusual("dtype")
    return shape, fortran, dtype, fp.tell()


def _npy_prefix_length(first) -> int:
    """Bytes of the magic + header of a ``.npy`` from its first 12 bytes."""
    first = bytes(first)
    if len(first) < 12 or first[:6] != b"\x93NUMPY":
        raise _Unusual("magic")
    if first[6] == 1:
        return 10 + struct.unpack("<H", first[8:10])[0]
    return 12 + struct.unpack("<I", first[8:12])[0]


def _nbytes(shape, dtype) -> int:
    import math

    return math.prod(shape) * dtype.itemsize


def _empty_for(shape, fortran, dtype, nbytes):
    """A fresh byte buffer of ``nbytes`` and the array of ``shape`` / ``dtype`` over it."""
    raw = np.empty(nbytes, np.uint8)
    arr = raw.view(dtype).reshape(shape[::-1] if fortran else shape)
    return raw, (arr.T if fortran else arr)


def _stored_member(mm, start: int, size: int):
    """The array of a stored ``.npy`` member at ``mm[start:start + size]`` (copied out) and its CRC-32."""
    import mmap

    if size < 12:
        raise _Unusual("size")
    plen = _npy_prefix_length(mm[start : start + 12])
    if plen < 12 or plen > size:
        raise _Unusual("header")
    prefix = mm[start : start + plen]
    shape, fortran, dtype, hlen = _npy_header(prefix)
    nbytes = _nbytes(shape, dtype)
    if hlen != plen or plen + nbytes != size:
        raise _Unusual("size")
    raw, arr = _empty_for(shape, fortran, dtype, nbytes)
    crc = zlib.crc32(prefix)
    src = np.frombuffer(mm, np.uint8, count=nbytes, offset=start + plen) if nbytes else raw
    for i in range(0, nbytes, _CHUNK):
        j = min(i + _CHUNK, nbytes)
        raw[i:j] = src[i:j]
        crc = zlib.crc32(raw[i:j], crc)
        if hasattr(mmap, "MADV_DONTNEED"):
            lo = (start + plen + i) // mmap.PAGESIZE * mmap.PAGESIZE
            with contextlib.suppress(OSError, ValueError):
                mm.madvise(mmap.MADV_DONTNEED, lo, start + plen + j - lo)
    del src
    return arr, crc


def _read_npz_fast(path: Path, want: set | None = None):
    """Every member of an npz of stored ``.npy`` members (what :func:`write_arrays` writes by
    default), copied from a memory mapping of the file into fresh arrays (no read buffers),
    each member's CRC-32 checked; None for anything else (compressed members included: left to
    ``np.load``, whose messages the caller reports)."""
    import mmap

    out: dict = {}
    try:
        with open(path, "rb") as f:
            if os.fstat(f.fileno()).st_size < 22:
                return None
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
            with zipfile.ZipFile(f) as zf:
                infos = sorted(zf.infolist(), key=lambda i: i.header_offset)
    except (zipfile.BadZipFile, ValueError, OSError, OverflowError, struct.error, EOFError):
        return None
    try:
        names = [i.filename for i in infos]
        if len(set(names)) != len(names):
            raise _Unusual("duplicate")
        for info in infos:
            if want is not None and info.filename[:-4] not in want:
                continue
            if (
                not info.filename.endswith(".npy")
                or info.flag_bits & 0x1
                or info.compress_type != zipfile.ZIP_STORED
                or info.compress_size != info.file_size
            ):
                raise _Unusual("member")
            off = info.header_offset
            fields = _LOCAL_HEADER.unpack(mm[off : off + _LOCAL_HEADER.size])
            if fields[0] != b"PK\x03\x04":
                raise _Unusual("local header")
            start = off + _LOCAL_HEADER.size + fields[-2] + fields[-1]
            if start + info.compress_size > len(mm):
                raise _Unusual("truncated")
            arr, crc = _stored_member(mm, start, info.file_size)
            if crc != info.CRC:
                raise _Unusual("crc")
            out[info.filename[:-4]] = np.char.decode(arr, "utf-8") if arr.dtype.kind == "S" else arr
    except (_Unusual, ValueError, OSError, OverflowError, struct.error, zlib.error, MemoryError):
        return None
    finally:
        with contextlib.suppress(BufferError):
            mm.close()
    return out


def get_str(d: dict, key: str, path, default=None) -> str | None:
    """The 0-d string stored under ``key`` (``default`` if absent); InputError otherwise."""
    if key not in d:
        return default
    a = d[key]
    if a.dtype.kind not in ("U", "S") or a.ndim != 0:
        raise InputError(f"{path}: key '{key}': expected a string, got dtype {a.dtype} shape {a.shape}")
    return str(a)


def get_json(d: dict, key: str, path, default=None):
    """The JSON value stored as a string under ``key`` (``default`` if absent)."""
    s = get_str(d, key, path)
    if s is None:
        return default
    try:
        return json.loads(s)
    except json.JSONDecodeError:
        raise InputError(f"{path}: key '{key}': expected a JSON string") from None
