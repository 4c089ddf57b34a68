"""Generic key -> array storage in ``.npz`` or ``.h5`` with the same keys.

- npz: ``np.savez_compressed``; strings are numpy unicode arrays; never pickled.
- h5: one dataset per key at the root; strings stored as UTF-8 (``h5py.string_dtype``);
  scalars as 0-d datasets.
- ``provenance`` (a dict) is stored as a JSON string under the key ``provenance``;
  other dict-valued entries are stored as JSON strings too (``meta`` etc.).
"""

from __future__ import annotations

import datetime as _dt
import hashlib
import json
import shlex
import sys
import zipfile
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import InputError, where
from .atomic import atomic_path

FORMATS = (".npz", ".h5", ".hdf5")
JSON_KEYS_SUFFIX = "_json"


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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


def _write_npz(f, items: dict) -> None:
    """Like ``np.savez_compressed`` but any key name is allowed (``file``...) and nothing is pickled."""
    with zipfile.ZipFile(f, mode="w", compression=zipfile.ZIP_DEFLATED, allowZip64=True) as zf:
        for k, a in items.items():
            with zf.open(k + ".npy", "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(a), allow_pickle=False)


def write_arrays(path, data: dict) -> None:
    """Write ``{key: array|str|dict}`` atomically to ``.npz`` or ``.h5``.

    Arrays keep their dtype (numbers, bools, strings); ``str`` -> 0-d string; ``dict`` ->
    0-d JSON string; ``None`` values are skipped.  Bad keys or values raise
    :class:`InputError` before anything is written.
    """
    suf = check_format(path)
    items = {_check_key(k, path): _to_storable(v, k, path) for k, v in data.items() if v is not None}
    with atomic_path(path) as tmp:
        if suf == ".npz":
            with open(tmp, "wb") as f:
                _write_npz(f, items)
        else:
            import h5py

            with h5py.File(tmp, "w") as f:
                for k, a in items.items():
                    if a.dtype.kind == "U":
                        f.create_dataset(
                            k,
                            data=np.char.encode(a, "utf-8") if a.ndim else a.item().encode("utf-8"),
                            dtype=h5py.string_dtype("utf-8"),
                        )
                    else:
                        f.create_dataset(k, data=a, compression="gzip" if a.ndim and a.size > 1024 else None)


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


def read_arrays(path) -> dict:
    """Read every key of an ``.npz`` / ``.h5`` file into numpy (strings as ``str`` arrays)."""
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
    out = {}
    try:
        if suf == ".npz":
            with np.load(path, allow_pickle=False) as z:
                for k in z.files:
                    a = z[k]
                    out[k] = np.char.decode(a, "utf-8") if a.dtype.kind == "S" else a
        else:
            import h5py

            with h5py.File(path, "r") as f:
                for k, ds in f.items():
                    if not isinstance(ds, h5py.Dataset):
                        continue
                    a = read_h5_dataset(ds, path, k)
                    if isinstance(a, bytes):
                        a = np.array(a.decode("utf-8"))
                    elif isinstance(a, np.ndarray) and a.dtype.kind in ("O", "S"):
                        a = np.array(
                            [x.decode("utf-8") if isinstance(x, bytes) else str(x) for x in a.ravel()], dtype=str
                        ).reshape(a.shape)
                    out[k] = np.asarray(a)
    except InputError:
        raise
    except Exception as e:  # corrupt / not an npz / not an h5
        raise InputError(f"{path}: cannot read as {suf} ({type(e).__name__}: {e})") from None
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
