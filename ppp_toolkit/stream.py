"""Streaming over frames: chunked h5 readers and an atomic chunked h5 writer.

Chunked h5 is the scalable format of the toolkit (npz stays for small files): a command
whose input is an ``.h5`` predictions or poses file reads it a frame range at a time,
processes the range (a *task*: the path, the range, the parameters, run by
:func:`ppp_toolkit.engine.get_engine`'s ``map`` in task order) and writes the output range by
range into a temporary h5 file that is renamed into place at the end (atomic: nothing
partial on an error or ``Ctrl-C``).  Working memory depends on the chunk size, not on the
number of frames.

- :func:`is_h5` / :func:`frame_count`: whether a path is an h5 file, its ``F``;
- :func:`read_predictions_frames` / :func:`read_poses_frames`: a frame range (a slice, or
  sorted frame indices) of a predictions / poses h5 file, validated by exactly the rules of
  :func:`~ppp_toolkit.io.formats.read_predictions` / ``read_poses`` (messages name the file
  and the frame range);
- :func:`read_frames` / :func:`read_small`: raw arrays of a frame range / the keys that are
  not per frame;
- :func:`frame_ranges`: the ``(start, stop)`` ranges of a chunk size;
- :class:`ChunkedH5Writer`: an atomic h5 file written a frame range at a time (datasets
  chunked along frames; the writers' ``compress`` rule);
- :class:`Progress`: frames/s and ETA for a progress callback.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError

#: frames per task of a streamed command (``--chunk-frames``)
DEFAULT_CHUNK_FRAMES = 65536
#: bytes per h5 chunk of a streamed output dataset (rows of frames)
H5_CHUNK_BYTES = 1 << 20
_H5_SUFFIXES = (".h5", ".hdf5")


#: the points (views x joints) of a frame :data:`DEFAULT_CHUNK_FRAMES` is sized for: 4 views, 17 joints
CHUNK_REFERENCE_POINTS = 68
#: the fewest frames of a default chunk, however many points a frame has
MIN_DEFAULT_CHUNK = 4096


def default_chunk(points_per_frame: int) -> int:
    """The default chunk of a streamed command whose frames have ``points_per_frame`` 2D points
    (views x joints): :data:`DEFAULT_CHUNK_FRAMES` up to 68 points (4 views, 17 joints), fewer
    frames for bigger frames so that a chunk holds about as many bytes (9 views x 17 joints:
    29,127), at least :data:`MIN_DEFAULT_CHUNK`."""
    p = max(1, int(points_per_frame))
    return max(MIN_DEFAULT_CHUNK, min(DEFAULT_CHUNK_FRAMES, DEFAULT_CHUNK_FRAMES * CHUNK_REFERENCE_POINTS // p))


def is_h5(path) -> bool:
    """Whether ``path`` is an existing h5 file (by suffix and signature)."""
    p = Path(path)
    if p.suffix.lower() not in _H5_SUFFIXES or not p.is_file():
        return False
    import h5py

    return bool(h5py.is_hdf5(p))


#: environment variable giving the default of ``chunk_frames`` (an int; 0 = read inputs whole)
CHUNK_ENV = "PPP_CHUNK_FRAMES"


def default_chunk_frames() -> int:
    """``$PPP_CHUNK_FRAMES`` when set (0 = in memory), else :data:`DEFAULT_CHUNK_FRAMES`."""
    import os

    v = os.environ.get(CHUNK_ENV, "").strip()
    if not v:
        return DEFAULT_CHUNK_FRAMES
    try:
        n = int(v)
    except ValueError:
        raise InputError(f"{CHUNK_ENV}: expected an integer >= 0 (0 = read inputs whole), got {v!r}") from None
    if n < 0:
        raise InputError(f"{CHUNK_ENV}: expected an integer >= 0 (0 = read inputs whole), got {v!r}")
    return n


def check_chunk_option(n) -> int:
    """A ``chunk_frames`` option resolved: None -> :func:`default_chunk_frames`; 0 (in memory) or an int >= 1."""
    if n is None:
        return default_chunk_frames()
    if n != 0:
        check_chunk_frames(n)
    return int(n)


def check_chunk_frames(n) -> int:
    """``chunk_frames`` as an int >= 1 (InputError naming the parameter otherwise)."""
    try:
        v = int(n)
    except (TypeError, ValueError):
        raise InputError(f"chunk_frames: expected an integer >= 1, got {n!r}") from None
    if v != n or v < 1:
        raise InputError(f"chunk_frames: expected an integer >= 1, got {n!r}")
    return v


def frame_ranges(n_frames: int, chunk: int, multiple: int = 1) -> list[tuple[int, int]]:
    """``[(start, stop), ...]`` covering ``n_frames`` in pieces of ``chunk`` frames rounded up
    to a multiple of ``multiple`` (the last piece shorter)."""
    c = max(int(multiple), -(-int(chunk) // int(multiple)) * int(multiple))
    return [(a, min(int(n_frames), a + c)) for a in range(0, int(n_frames), c)]


def balanced_ranges(n_frames: int, chunk: int, multiple: int = 1, at_once: int = 1) -> list[tuple[int, int]]:
    """Ranges covering ``n_frames`` for ``at_once`` tasks run at once (:func:`run_ahead`): none
    longer than :func:`frame_ranges`' pieces of ``chunk`` (rounded up to a multiple of
    ``multiple``), every boundary a multiple of ``multiple``, their number a multiple of
    ``at_once`` where there are enough pieces of ``multiple`` frames, lengths as equal as those
    pieces allow, the longer first.  With ``at_once`` threads taking the next range when free,
    the last ranges end together: ``frame_ranges(200000, 40960)`` gives 5 ranges, 3 on one
    thread of 2 and 2 on the other, while this gives 6 (4 of 40,960 and 2 of 20,480 / 17,920
    frames at ``multiple`` 20,480), and a file shorter than one range is split between the
    threads.  ``at_once`` 1: :func:`frame_ranges`."""
    n, m, k = int(n_frames), max(1, int(multiple)), max(1, int(at_once))
    if n <= 0 or k == 1:
        return frame_ranges(n, chunk, m)
    c = max(m, -(-int(chunk) // m) * m)
    units = -(-n // m)  # pieces of m frames (the last one shorter)
    per = c // m
    tasks = -(-units // per)
    tasks = min(units, -(-tasks // k) * k)
    base, extra = divmod(units, tasks)
    out, a = [], 0
    for i in range(tasks):
        b = min(n, a + (base + (i < extra)) * m)
        out.append((a, b))
        a = b
    return out


def _decode(a):
    """A value read from an h5 file with its strings as ``str`` (as
    :func:`~ppp_toolkit.io.store.read_arrays` decodes them: each distinct label once)."""
    if isinstance(a, bytes):
        return np.array(a.decode("utf-8"))
    a = np.asarray(a)
    if a.dtype.kind in ("O", "S"):
        from .io.store import decode_utf8

        return decode_utf8(a)
    return a


def _open(path):
    import h5py

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    try:
        # no chunk cache: a streamed read touches each chunk once, and without the cache HDF5
        # copies an uncompressed chunk's rows straight into the array (a slab read ~25 % and
        # the first pass's sampled rows ~45 % less CPU); compressed datasets get one (_dataset)
        return h5py.File(p, "r", rdcc_nbytes=0)
    except OSError as e:
        raise InputError(f"{p}: cannot read as .h5 ({type(e).__name__}: {e})") from None


#: chunk cache of a compressed dataset read by :func:`_dataset` (sampled rows: each chunk inflated once)
_COMPRESSED_CACHE_BYTES = 8 << 20


def _dataset(f, key: str):
    """Dataset ``key`` of a file opened by :func:`_open`; a filtered (e.g. gzip) one reopened with
    a chunk cache, so that rows read one at a time do not inflate their chunk each time."""
    import h5py

    ds = f[key]
    if not isinstance(ds, h5py.Dataset) or ds.chunks is None or ds.id.get_create_plist().get_nfilters() == 0:
        return ds
    dapl = h5py.h5p.create(h5py.h5p.DATASET_ACCESS)
    chunk_bytes = int(np.prod(ds.chunks, dtype=np.int64)) * ds.dtype.itemsize
    dapl.set_chunk_cache(521, max(_COMPRESSED_CACHE_BYTES, 2 * chunk_bytes), 0.75)
    return h5py.Dataset(h5py.h5d.open(f.id, key.encode(), dapl))


def frame_count(path, key: str) -> int:
    """``F``: the first dimension of dataset ``key`` of an h5 file."""
    with _open(path) as f:
        if key not in f:
            raise InputError(f"{path}: missing key '{key}'")
        return int(f[key].shape[0]) if f[key].ndim else 0


def read_small(path, frame_keys=()) -> dict:
    """Every dataset of an h5 file except those in ``frame_keys`` (read whole, decoded as
    :func:`~ppp_toolkit.io.store.read_arrays` does)."""
    from .io.store import read_h5_dataset

    out = {}
    with _open(path) as f:
        for k, ds in f.items():
            if k in frame_keys or not hasattr(ds, "shape"):
                continue
            out[k] = _decode(read_h5_dataset(ds, path, k))
    return out


def _string_slab(ds, lo: int, hi: int):
    """Rows ``lo:hi`` of a 1-D variable-length string dataset as a fixed-width ``S`` array of
    their UTF-8 bytes (its width the longest value).  None when ``ds`` is not such a dataset.

    Read as h5py's ``bytes`` objects and packed by numpy.  Not with HDF5's own conversion to
    fixed-width strings (a ``C_S1`` memory type): as fast, but HDF5 2.0 leaks the vlen buffers
    of that conversion, ~49 MiB a label per million rows (the label pass of a 10M-frame
    triangulate held 1 GB more than at 1M)."""
    import h5py

    info = h5py.check_string_dtype(ds.dtype)
    if info is None or info.length is not None or ds.ndim != 1 or hi <= lo:
        return None
    return ds[lo:hi].astype(bytes)  # (all empty: S1)


def _slab(ds, lo: int, hi: int):
    """Rows ``lo:hi`` of an h5 dataset (strings: :func:`_string_slab`)."""
    s = _string_slab(ds, lo, hi)
    return ds[lo:hi] if s is None else s


def _rows(ds, sel):
    """Rows ``sel`` (a slice, or sorted unique indices) of an h5 dataset.  (Strings come as h5py
    gives them: :func:`_string_slab` is for the label pass only; read here, whole sequences at
    a time, it raised ``ppp score``'s peak RSS at 1M frames from 0.91 to 1.08 GB.)"""
    if isinstance(sel, slice):
        return ds[sel]
    idx = np.asarray(sel, np.int64)
    if idx.size == 0:
        return ds[0:0]
    lo, hi = int(idx[0]), int(idx[-1]) + 1
    if hi - lo <= 8 * idx.size:  # dense: one slab, then the rows
        return ds[lo:hi][idx - lo]
    return ds[idx]


#: most runs of one value kept per label key by :func:`sequence_label_bytes` (more: not kept)
LABEL_RUNS_MAX = 100_000
#: (file, key) -> (file identity, run starts, run values): the subject / action labels of the
#: files whose labels :func:`sequence_label_bytes` went through, as runs of one value (a few per
#: sequence), so that :func:`read_frames` gives a range's labels without reading them again
_LABEL_RUNS: dict = {}
#: most (file, key) entries kept in :data:`_LABEL_RUNS`
_LABEL_FILES_MAX = 64


def _identity(path) -> tuple:
    import os

    st = os.stat(path)
    return (st.st_size, st.st_mtime_ns, st.st_ino, st.st_dev)


def _label_key(path, key: str) -> tuple:
    import os

    return (os.path.abspath(path), key)


class _Runs:
    """Runs of one value of a label dataset, gathered a range at a time (in order)."""

    def __init__(self) -> None:
        self.starts: list = []
        self.values: list = []
        self.n = 0
        self.last = None
        self.ok = True

    def add(self, a: int, s) -> None:
        if not self.ok or len(s) == 0:
            return
        from .io.store import value_runs

        st, _ = value_runs(s)
        v = s[st]
        if self.last is not None and v[0] == self.last:
            st, v = st[1:], v[1:]
        self.starts.append(st + a)
        self.values.append(v)
        self.n += len(st)
        if len(v):
            self.last = v[-1]
        if self.n > LABEL_RUNS_MAX:
            self.ok, self.starts, self.values = False, [], []

    def keep(self, path, key: str, ident: tuple) -> None:
        if self.ok and self.starts:
            if len(_LABEL_RUNS) >= _LABEL_FILES_MAX:  # (a batch of many files: keep the latest)
                _LABEL_RUNS.clear()
            _LABEL_RUNS[_label_key(path, key)] = (ident, np.concatenate(self.starts), np.concatenate(self.values))


def _cached_label_rows(path, key: str, sel, n_frames: int):
    """Rows ``sel`` (a slice) of label ``key`` as bytes, from :data:`_LABEL_RUNS` (None when not kept)."""
    if key not in ("subject", "action") or not isinstance(sel, slice) or sel.step not in (None, 1) or not _LABEL_RUNS:
        return None
    ent = _LABEL_RUNS.get(_label_key(path, key))
    if ent is None or ent[0] != _identity(path):
        return None
    _, starts, values = ent
    lo, hi, _ = sel.indices(int(n_frames))
    if not lo < hi or int(starts[0]) != 0:
        return None
    i0 = int(np.searchsorted(starts, lo, "right")) - 1
    i1 = int(np.searchsorted(starts, hi, "left"))
    edges = np.concatenate([[lo], starts[i0 + 1 : i1], [hi]])
    return np.repeat(values[i0:i1], np.diff(edges))


def read_frames(path, keys, sel, n_frames: int) -> dict:
    """Rows ``sel`` of the per-frame datasets ``keys`` (those present whose first dimension
    is ``n_frames``), decoded as :func:`~ppp_toolkit.io.store.read_arrays` does.  The labels
    of a file whose labels :func:`sequence_label_bytes` went through in this process come
    from the runs it kept (the same values, not read again)."""
    out = {}
    with _open(path) as f:
        for k in keys:
            if k in f and f[k].ndim and f[k].shape[0] == n_frames:
                try:
                    cached = _cached_label_rows(path, k, sel, n_frames)
                    if cached is not None:
                        out[k] = _decode(cached)
                        continue
                    out[k] = _decode(_rows(_dataset(f, k), sel))
                except (OSError, ValueError, RuntimeError) as e:
                    raise InputError(
                        f"{path}: key '{k}': cannot read frames {_sel_text(sel)} ({type(e).__name__}: {e}); "
                        "the file is truncated or corrupt"
                    ) from None
    return out


def _sel_text(sel) -> str:
    if isinstance(sel, slice):
        return f"{sel.start}-{sel.stop - 1}"
    idx = np.asarray(sel)
    return f"{int(idx[0])}-{int(idx[-1])} ({idx.size} sampled)" if idx.size else "(none)"


#: the per-frame keys of a predictions file / a poses file (data_specs/predictions.md, poses.md)
PREDICTION_FRAME_KEYS = (
    "keypoints2d",
    "confidence",
    "joints3d_gt",
    "keypoints2d_gt",
    "subject",
    "action",
    "frame_index",
)
POSES_FRAME_KEYS = ("joints3d", "subject", "action", "frame_index")
GROUND_TRUTH_FRAME_KEYS = ("joints3d_gt", "subject", "action", "frame_index")
_RIG_KEYS = ("K", "R", "t", "dist", "image_size", "camera_names", "units", "skeleton", "joint_names")


class FrameSource:
    """A predictions or poses h5 file read a frame range at a time: the keys that are not per
    frame are read once (``small``), the per-frame keys per range (``kind``: ``"predictions"``,
    ``"poses"``, or ``"ground_truth"``: a predictions file's ``joints3d_gt`` and labels only;
    extra per-frame arrays of a poses file are read too).  ``skip``: per-frame
    keys a command does not use, not read at all (e.g. ``keypoints2d_gt`` for triangulate:
    ~1/3 of a predictions file's bytes); the main key (``keypoints2d`` / ``joints3d``) is
    always read."""

    def __init__(self, path, kind: str = "predictions", skip: tuple = ()):
        self.path = Path(path)
        self.kind = kind
        main = {"predictions": "keypoints2d", "ground_truth": "joints3d_gt"}.get(kind, "joints3d")
        with _open(self.path) as f:
            if main not in f and kind == "ground_truth":
                from .io.formats import no_ground_truth

                raise no_ground_truth(self.path)
            if main not in f:
                raise InputError(f"{self.path}: missing key '{main}'")
            self.n_frames = int(f[main].shape[0]) if f[main].ndim else 0
            self.frame_keys = tuple(
                k for k in f if hasattr(f[k], "shape") and f[k].ndim and f[k].shape[0] == self.n_frames
            )
        extras: tuple = ()
        if kind == "ground_truth":  # a predictions file's joints3d_gt and labels; not its 2D keys
            extras = tuple(k for k in self.frame_keys if k not in GROUND_TRUTH_FRAME_KEYS and k not in _RIG_KEYS)
            self.frame_keys = tuple(k for k in self.frame_keys if k in GROUND_TRUTH_FRAME_KEYS)
        elif kind == "predictions":
            # only these are per frame in a predictions file (a rig of F cameras is not); other
            # per-frame arrays (e.g. sim_errors) are extras no streamed command uses: not read
            extras = tuple(k for k in self.frame_keys if k not in PREDICTION_FRAME_KEYS and k not in _RIG_KEYS)
            self.frame_keys = tuple(k for k in self.frame_keys if k in PREDICTION_FRAME_KEYS)
        else:
            self.frame_keys = tuple(
                k for k in self.frame_keys if k not in ("joint_names", "meta", "provenance", "skeleton", "units", "fps")
            )
        unused = tuple(k for k in skip if k in self.frame_keys and k != main)
        self.frame_keys = tuple(k for k in self.frame_keys if k not in unused)
        self.small = read_small(self.path, self.frame_keys + extras + unused)

    def arrays(self, sel) -> dict:
        """Every key for the frames ``sel``: the small keys and the rows of the per-frame ones."""
        return {**self.small, **read_frames(self.path, self.frame_keys, sel, self.n_frames)}

    def where(self, sel) -> str:
        return f"{self.path} (frames {_sel_text(sel)})"


#: (path, kind, skip) -> (file identity, FrameSource) of the tasks this process ran (:func:`task_source`)
_TASK_SOURCES: dict = {}
#: most entries kept in :data:`_TASK_SOURCES`
_TASK_SOURCES_MAX = 8


def task_source(path, kind: str = "predictions", skip: tuple = ()) -> FrameSource:
    """The :class:`FrameSource` of a task's input, made once per process and file (its keys
    found and its small keys read once, not in each of a run's tasks: ~10 ms a task, and h5py
    calls are serialised between threads); made again when the file changed (size, mtime,
    inode)."""
    key = (str(Path(path).resolve()), kind, tuple(skip))
    ident = _identity(path) if Path(path).is_file() else None
    hit = _TASK_SOURCES.get(key)
    if hit is not None and ident is not None and hit[0] == ident:
        return hit[1]
    src = FrameSource(path, kind, skip)
    if len(_TASK_SOURCES) >= _TASK_SOURCES_MAX:
        _TASK_SOURCES.clear()
    _TASK_SOURCES[key] = (ident, src)
    return src


def read_predictions_frames(source: FrameSource, sel, compiled: bool = False):
    """:class:`~ppp_toolkit.types.Predictions` of the frames ``sel`` (validated as
    :func:`~ppp_toolkit.io.formats.read_predictions` does; messages name the range).
    ``compiled``: the points checked by the numba twin (:func:`~ppp_toolkit.types.check_points`)."""
    from .io.formats import predictions_from_arrays

    return predictions_from_arrays(source.arrays(sel), source.where(sel), compiled)


def read_ground_truth_frames(source: FrameSource, sel):
    """The ground truth of the frames ``sel`` of a predictions file (a ``"ground_truth"``
    :class:`FrameSource`), validated as :func:`~ppp_toolkit.io.formats.read_ground_truth`
    does; messages name the range."""
    from .io.formats import ground_truth_from_arrays

    return ground_truth_from_arrays(source.arrays(sel), source.where(sel))


def read_poses_frames(source: FrameSource, sel, skeleton=None):
    """:class:`~ppp_toolkit.types.Poses` of the frames ``sel`` (validated as
    :func:`~ppp_toolkit.io.formats.read_poses` does; messages name the range)."""
    from .io.formats import poses_from_arrays

    return poses_from_arrays(source.arrays(sel), source.where(sel), skeleton)


def label_chunks(source: FrameSource, chunk: int):
    """``(start, stop, subject, action)`` per range of ``chunk`` frames (None where absent)."""
    keys = [k for k in ("subject", "action") if k in source.frame_keys]
    for a, b in frame_ranges(source.n_frames, chunk):
        d = read_frames(source.path, keys, slice(a, b), source.n_frames) if keys else {}
        yield a, b, d.get("subject"), d.get("action")


def sequence_label_bytes(source: FrameSource, chunk: int):
    """``(start, stop, labels)`` per range of ``chunk`` frames: the
    :func:`~ppp_toolkit.sequences.sequence_labels` of the range as UTF-8 bytes (``"S"``; their
    sort order is the strings'), without decoding every frame's label."""
    from .io.store import encode_utf8

    keys = [k for k in ("subject", "action") if k in source.frame_keys]
    ident = _identity(source.path)
    runs = {k: _Runs() for k in keys}
    with _open(source.path) as f:
        for a, b in frame_ranges(source.n_frames, chunk):
            parts = []
            for k in ("subject", "action"):
                if k not in keys:
                    parts.append(np.full(b - a, b"all", dtype="S3"))
                    continue
                raw = np.asarray(_slab(_dataset(f, k), a, b))
                if raw.dtype.kind == "O":
                    s = raw.astype("S")
                    if not np.array_equal(np.frompyfunc(len, 1, 1)(raw).astype(np.int64), np.char.str_len(s)):
                        s = encode_utf8(_decode(raw))
                    runs[k].ok = False  # (read_frames decodes these its own way)
                elif raw.dtype.kind == "S":
                    s = raw
                    runs[k].add(a, s)
                else:
                    s = encode_utf8(raw.astype(str))
                    runs[k].ok = False  # (numbers: read_frames gives them as numbers)
                parts.append(s)
            yield a, b, np.char.add(np.char.add(parts[0], b"/"), parts[1])
    for k, r in runs.items():  # the whole file went through: its labels are known
        r.keep(source.path, k, ident)


# ---------------------------------------------------------------------- writer
class ChunkedH5Writer:
    """An h5 file written a frame range at a time, atomically (a temporary file in the same
    folder, renamed onto ``path`` when the ``with`` block ends without an error; removed
    otherwise, a ``KeyboardInterrupt`` included).

    ``create(key, shape, dtype)`` declares a dataset (chunked along its first axis; gzip +
    shuffle when ``compress``, the rule of :func:`~ppp_toolkit.io.store.write_arrays`; a
    ``str`` dataset fixed-width, widened as longer values are written, so that it ends with
    the dtype :func:`~ppp_toolkit.io.store.create_h5_strings` gives the whole array),
    ``write(key, start, rows)`` fills rows, ``put(key, value)`` writes a whole value
    (strings, JSON dicts, small arrays) as :func:`~ppp_toolkit.io.store.write_arrays` does.
    Values read back by :func:`~ppp_toolkit.io.store.read_arrays` are those written.
    """

    def __init__(self, path, compress: bool | None = None):
        from .io.store import check_format, default_compress

        self.path = Path(path)
        if check_format(self.path) == ".npz":
            raise InputError(f"{self.path}: a streamed output is an .h5 file")
        self.compress = default_compress() if compress is None else bool(compress)
        self._ctx: Any = None
        self.f: Any = None

    def __enter__(self):
        from .io.atomic import atomic_path, create_h5

        self._ctx = atomic_path(self.path)
        tmp = self._ctx.__enter__()
        try:
            self.f = create_h5(tmp)
        except BaseException as e:
            self._ctx.__exit__(type(e), e, e.__traceback__)
            raise
        return self

    def __exit__(self, et, ev, tb):
        try:
            if self.f is not None:
                self.f.close()
        finally:
            ctx, self._ctx = self._ctx, None
            if ctx is not None:
                if et is None:
                    ctx.__exit__(None, None, None)
                else:
                    ctx.__exit__(et, ev, tb)
        return False

    def create(self, key: str, shape, dtype) -> None:
        import h5py

        from .io.store import h5_string_width

        shape = tuple(int(s) for s in shape)
        dt = np.dtype(dtype)
        if dt.kind == "U":  # fixed-width, widened by write() to the longest value (h5_string_width)
            dt = h5py.string_dtype("utf-8", h5_string_width(0))
            row = 64
        else:
            row = max(1, int(np.prod(shape[1:], dtype=np.int64)) * dt.itemsize)
        kw = {}
        if shape and shape[0] > 0:
            kw["chunks"] = (max(1, min(shape[0], H5_CHUNK_BYTES // row)),) + shape[1:]
            if self.compress and int(np.prod(shape)) > 1024 and np.dtype(dtype).kind != "U":
                kw.update(compression="gzip", shuffle=True)
        self.f.create_dataset(key, shape=shape, dtype=dt, **kw)

    def write(self, key: str, start: int, rows) -> None:
        a = np.asarray(rows)
        if a.dtype.kind == "U":
            from .io.store import encode_utf8

            a = encode_utf8(a)
            self._fit_strings(key, a.dtype.itemsize)
            a = a.astype(self.f[key].dtype)  # (h5py's UTF-8 string dtype: not an ASCII S array)
        self.f[key][start : start + len(a)] = a

    def _fit_strings(self, key: str, nbytes: int) -> None:
        """Make string dataset ``key`` wide enough for values of ``nbytes`` UTF-8 bytes: the
        width :func:`~ppp_toolkit.io.store.h5_string_width` gives for the longest value written
        so far (variable-length beyond its limit), the rows written so far copied over a chunk
        at a time.  So the dataset ends with the dtype a whole-array write of its values gives."""
        import h5py

        from .io.store import h5_string_width

        ds = self.f[key]
        width = h5py.check_string_dtype(ds.dtype).length
        if width is None or nbytes <= width:
            return
        w = h5_string_width(nbytes)
        dt = h5py.string_dtype("utf-8", w)
        tmp = f"{key}.widening"
        new = self.f.create_dataset(tmp, shape=ds.shape, dtype=dt, chunks=ds.chunks)
        step = ds.chunks[0] if ds.chunks else max(1, len(ds))
        for a in range(0, len(ds), step):
            part = ds[a : a + step]
            new[a : a + len(part)] = part.astype(dt)
        del self.f[key]
        self.f.move(tmp, key)

    def put(self, key: str, value) -> None:
        from .io.store import _check_key, _to_storable, create_h5_strings

        if value is None:
            return
        a = _to_storable(value, key, self.path)
        _check_key(key, self.path)
        if a.dtype.kind == "U":
            create_h5_strings(self.f, key, a)
        elif self.compress and a.ndim and a.size > 1024:
            self.f.create_dataset(key, data=a, compression="gzip", shuffle=True)
        else:
            self.f.create_dataset(key, data=a)


#: free heap memory a process keeps between tasks (:func:`release_freed_memory`)
KEEP_FREE_BYTES = 256 << 20


def release_freed_memory(keep: int | None = None) -> None:
    """Hand the heap's free pages back to the system after a task (glibc ``malloc_trim``, every
    arena; nothing elsewhere) once more than ``keep`` bytes (None: :data:`KEEP_FREE_BYTES`)
    of it are free.  A task's arrays differ in size from task to task, and glibc's growing
    mmap threshold then keeps their freed memory in the heap (and, with tasks on threads, in
    each thread's arena): without this the peak RSS of a streamed sht crept up with the number
    of tasks (1M frames 948 MiB, 3M 1,365 MiB).  Up to ``keep`` bytes stay, for the next task
    to reuse: trimming every time had the next task fault the same pages in again (a 1M-frame
    AT: 0.8 s of system time, 100-200 MiB free after each task).  (A 10M-frame AT run's growth,
    1,403 MiB against 762 at 1M, was HDF5's string-conversion leak, not this: see
    :func:`_string_slab`.)"""
    import ctypes
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc
        return
    keep = KEEP_FREE_BYTES if keep is None else int(keep)
    if keep > 0 and _heap_free_bytes(libc) <= keep:
        return
    try:
        libc.malloc_trim(0)
    except AttributeError:  # not glibc
        pass


def _heap_free_bytes(libc) -> int:
    """Free bytes in glibc's heap, every arena (``mallinfo2().fordblks``, glibc >= 2.33);
    a huge number when unknown (so the heap is trimmed)."""
    import ctypes

    fields = ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks", "keepcost")

    class MallInfo2(ctypes.Structure):
        _fields_ = [(n, ctypes.c_size_t) for n in fields]

    try:
        fn = libc.mallinfo2
    except AttributeError:
        return 1 << 62
    fn.restype = MallInfo2
    return int(fn().fordblks)


#: most tasks the local engine runs at once on threads (each holds its frames)
MAX_LOCAL_TASKS = 4


def local_at_once(threads: int = 0) -> int:
    """How many tasks a streamed command runs at once on the local engine
    (:func:`run_ahead`): one per core (``threads``; 0 = the cores this process may use), at
    most :data:`MAX_LOCAL_TASKS`."""
    from .triangulation.backends.numba import available_cores

    n = available_cores() if threads == 0 else int(threads)
    return max(1, min(n, MAX_LOCAL_TASKS))


def chunk_is_default(chunk_frames) -> bool:
    """Whether a command's ``chunk_frames`` option was left to it (None, and no
    ``$PPP_CHUNK_FRAMES``): then it may split :data:`DEFAULT_CHUNK_FRAMES` between the tasks
    it runs at once."""
    import os

    return chunk_frames is None and not os.environ.get(CHUNK_ENV, "").strip()


def run_ahead(fn, tasks, ahead: int = 1, meanwhile=None):
    """``fn(task)`` for each task, in order, with ``ahead`` tasks computed at once on threads
    (their compiled kernels and large numpy steps release the GIL): while the caller works on
    task k's result (adding its counts, writing its rows), tasks k+1 .. k+ahead are read and
    computed.  ``tasks`` is consumed lazily (a task is made when a thread is free for it).
    Values and errors are those of ``(fn(t) for t in tasks)``; an error in a task is raised
    when that task's result is reached.  At most ``ahead + 1`` tasks' results are held, and the
    freed memory is handed back after each (:func:`release_freed_memory`).  For
    the local engine (on Dask, the workers run the tasks); ``fn`` must be thread-safe.
    ``meanwhile()`` (optional) runs on the caller's thread once the first tasks are started,
    before their results are awaited (with fewer than 2 tasks: before the first, which runs
    on the caller's thread): work of the caller's that then overlaps their reads."""
    import collections
    import itertools
    from concurrent.futures import ThreadPoolExecutor

    it = iter(tasks)
    head = list(itertools.islice(it, 2))
    if len(head) < 2:
        if meanwhile is not None:
            meanwhile()
        yield from (fn(t) for t in head)
        return
    it = itertools.chain(head, it)
    with ThreadPoolExecutor(max_workers=max(1, int(ahead)), thread_name_prefix="ppp-ahead") as ex:
        running = collections.deque(ex.submit(fn, t) for t in itertools.islice(it, max(1, int(ahead))))
        try:
            if meanwhile is not None:
                meanwhile()
            while running:
                cur = running.popleft().result()
                running.extend(ex.submit(fn, t) for t in itertools.islice(it, 1))
                yield cur
                del cur
                release_freed_memory()  # the task's arrays, freed by this thread and the workers
        finally:
            for f in running:  # stopped early (an error, Ctrl-C): the tasks not started are dropped
                f.cancel()


# ---------------------------------------------------------------------- progress
class Progress:
    """Wraps a ``progress(done, total)`` callback (or None) and keeps the rate: ``fps`` (frames
    per second since the start) and ``eta_s`` (seconds left at that rate)."""

    def __init__(self, callback=None):
        self.callback = callback
        self.t0 = time.perf_counter()
        self.done = 0
        self.total = 0

    def __call__(self, done: int, total: int) -> None:
        self.done, self.total = int(done), int(total)
        if self.callback is not None:
            self.callback(done, total)

    @property
    def fps(self) -> float:
        dt = time.perf_counter() - self.t0
        return self.done / dt if dt > 0 else float("nan")

    @property
    def eta_s(self) -> float:
        r = self.fps
        return (self.total - self.done) / r if r and r == r and r > 0 else float("nan")


def engine_for(engine=None, scheduler=None, workers=None):
    """An engine (:func:`ppp_toolkit.engine.get_engine`): ``engine`` may already be one, or a
    name (None = ``"local"``)."""
    from .engine import Engine, get_engine

    if isinstance(engine, Engine):
        return engine
    return get_engine(engine or "local", scheduler=scheduler, workers=workers)
