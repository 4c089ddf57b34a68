"""3D poses out to the formats other tools read: TRC (OpenSim, Pose2Sim) and tidy CSV.

Layouts are documented in ``data_specs/trc-csv.md``.

- :func:`write_trc` / :func:`read_trc`: OpenSim marker files (tab separated; the header
  lines ``PathFileType``, ``DataRate CameraRate NumFrames NumMarkers Units OrigDataRate
  OrigDataStartFrame OrigNumFrames``, marker names, ``X1 Y1 Z1 ...``), laid out as
  Pose2Sim writes them.  Missing values are written as empty fields.
- :func:`write_csv`: one row per (frame, joint): ``frame, time, joint, x, y, z, method, units``.
- :func:`write_poses_as`: pick the writer from the suffix (``.npz``/``.h5``/``.trc``/``.csv``).

Inside the library poses are millimetres; ``units`` says what the file holds.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..cameras import unit_scale
from ..errors import InputError
from ..types import Poses
from .atomic import atomic_write_text
from .formats import write_poses

EXPORT_FORMATS = ("npz", "h5", "trc", "csv", "c3d")
EXPORT_UNITS = ("mm", "m")
_SUFFIX = {".npz": "npz", ".h5": "h5", ".hdf5": "h5", ".trc": "trc", ".csv": "csv", ".c3d": "c3d"}
#: Pose2Sim's ``zup2yup`` for OpenSim (y-up): TRC (X, Y, Z) = world (Y, Z, X); a proper rotation
ZUP_TO_YUP = np.array([1, 2, 0])
#: its inverse: world (X, Y, Z) = TRC (Z, X, Y)
YUP_TO_ZUP = np.array([2, 0, 1])
TRC_HEADER_KEYS = (
    "DataRate",
    "CameraRate",
    "NumFrames",
    "NumMarkers",
    "Units",
    "OrigDataRate",
    "OrigDataStartFrame",
    "OrigNumFrames",
)


def format_from_path(path, fmt: str | None = None) -> str:
    """The export format: ``fmt`` if given (checked against the suffix), else from the suffix."""
    suf = Path(path).suffix.lower()
    if fmt is not None:
        fmt = fmt.lower()
        if fmt not in EXPORT_FORMATS:
            raise InputError(f"--format must be one of {', '.join(EXPORT_FORMATS)}, got '{fmt}'")
        if suf in _SUFFIX and _SUFFIX[suf] != fmt:
            raise InputError(f"{path}: suffix '{suf}' does not match --format {fmt}")
        if suf not in _SUFFIX:
            raise InputError(f"{path}: expected the suffix .{fmt} for --format {fmt}, got '{suf or '(none)'}'")
        return fmt
    if suf not in _SUFFIX:
        raise InputError(
            f"{path}: unknown output format '{suf or '(no suffix)'}'; expected .npz, .h5, .trc, .csv or .c3d"
        )
    return _SUFFIX[suf]


def _check_units(units: str) -> None:
    if units not in EXPORT_UNITS:
        raise InputError(f"--units must be 'mm' or 'm', got '{units}'")


def _frame_index(poses: Poses) -> np.ndarray:
    if poses.frame_index is not None:
        return np.asarray(poses.frame_index, dtype=np.int64)
    return np.arange(poses.n_frames, dtype=np.int64)


def _fmt(a: np.ndarray, precision: int = 10) -> np.ndarray:
    """Numbers as strings with ``precision`` significant digits; NaN -> empty string."""
    s = np.char.mod(f"%.{precision}g", np.asarray(a, dtype=float))
    return np.where(np.isfinite(a), s, "")


# ============================================================================ TRC
def trc_text(
    poses: Poses, units: str = "m", name: str = "poses.trc", marker_names=None, precision: int = 10, y_up: bool = False
) -> str:
    """The TRC file content for ``poses`` (``joints3d`` mm) written in ``units``.

    ``y_up``: write a z-up world y-up, as Pose2Sim does for OpenSim (``ZUP_TO_YUP``).
    """
    _check_units(units)
    X = np.asarray(poses.joints3d, dtype=float) * unit_scale("mm", units)
    if y_up:
        X = X[..., ZUP_TO_YUP]
    F, J, _ = X.shape
    names = list(marker_names) if marker_names is not None else list(poses.skeleton.joint_names)
    if len(names) != J:
        raise InputError(f"marker names: expected {J} (one per joint), got {len(names)}")
    for n in names:
        if any(c in n for c in "\t\r\n") or not n:
            raise InputError(f"marker name {n!r}: must be non-empty without tabs or newlines")
    fps = float(poses.fps)
    if not fps > 0:
        raise InputError(f"poses fps must be > 0 for a TRC file, got {fps}")
    fi = _frame_index(poses)
    start = int(fi[0]) if F else 0
    lines = _trc_header(name, fps, F, names, units, start)
    rows = _trc_rows(X, fi, fps, precision)
    return "\n".join(lines + rows) + "\n"


def _trc_header(name, fps: float, F: int, names, units: str, start: int) -> list:
    """The five header lines of a TRC file."""
    rate = f"{fps:g}"
    J = len(names)
    return [
        f"PathFileType\t4\t(X/Y/Z)\t{name}",
        "\t".join(TRC_HEADER_KEYS),
        "\t".join([rate, rate, str(F), str(J), units, rate, str(start), str(F)]),
        "\t".join(["Frame#", "Time"] + [f"{n}\t\t" for n in names]),
        "\t".join(["", ""] + [f"{a}{j + 1}" for j in range(J) for a in "XYZ"]),
    ]


def _trc_rows(X: np.ndarray, fi: np.ndarray, fps: float, precision: int = 10) -> list:
    """The data lines of frames ``X (n, J, 3)`` (file units, axes as written) with frame indices ``fi (n,)``."""
    n, J, _ = X.shape
    body = _fmt(X.reshape(n, 3 * J), precision)
    frames = (fi + 1).astype(str)
    times = np.char.mod("%.10g", fi / fps)
    return ["\t".join([frames[i], times[i], *body[i]]) for i in range(n)]


def write_trc(path, poses: Poses, units: str = "m", marker_names=None, precision: int = 10, y_up: bool = False) -> None:
    """Write an OpenSim TRC file (atomic).  ``Frame#`` = frame index + 1, ``Time`` = frame index / fps.

    ``y_up``: rotate a z-up world to OpenSim's y-up as Pose2Sim does (TRC X, Y, Z = world Y, Z, X).
    """
    atomic_write_text(path, trc_text(poses, units, Path(path).name, marker_names, precision, y_up))


@dataclass
class TRCData:
    """A TRC file: ``xyz (F, M, 3)`` in ``units`` (NaN = missing), ``frame (F,)`` (the file's
    ``Frame#``), ``time (F,)`` s, ``markers`` names, ``rate`` Hz and the raw header fields."""

    markers: list
    frame: np.ndarray
    time: np.ndarray
    xyz: np.ndarray
    units: str
    rate: float
    header: dict = field(default_factory=dict)

    def in_mm(self) -> np.ndarray:
        return self.xyz * unit_scale(self.units, "mm", what=f"TRC units '{self.units}'")

    def marker(self, name: str) -> np.ndarray:
        if name not in self.markers:
            raise InputError(f"TRC: no marker '{name}'; markers: {', '.join(self.markers)}")
        return self.xyz[:, self.markers.index(name)]


def read_trc(path) -> TRCData:
    """Read a TRC file (as written by OpenSim, Pose2Sim or :func:`write_trc`)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (TRC expected)") from None
    lines = text.splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise InputError(f"{path}: not a TRC file (first line must start with 'PathFileType')")
    keys = lines[1].rstrip("\r").split("\t")
    vals = lines[2].rstrip("\r").split("\t")
    header = {k.strip(): v.strip() for k, v in zip(keys, vals)}
    for k in ("DataRate", "NumFrames", "NumMarkers", "Units"):
        if k not in header:
            raise InputError(f"{path}: header line 2 has no '{k}' (got {', '.join(keys)})")
    try:
        rate = float(header["DataRate"])
        n_frames = int(header["NumFrames"])
        n_markers = int(header["NumMarkers"])
    except ValueError:
        raise InputError(f"{path}: header line 3: DataRate/NumFrames/NumMarkers must be numbers, got {vals}") from None
    units = header["Units"]
    if units not in ("mm", "m", "cm"):
        raise InputError(f"{path}: header 'Units': expected mm, cm or m, got '{units}'")
    names_line = lines[3].rstrip("\r").split("\t")
    if names_line[:2] != ["Frame#", "Time"]:
        raise InputError(f"{path}: line 4 must start with 'Frame#<TAB>Time', got {names_line[:2]}")
    markers = [n.strip() for n in names_line[2:] if n.strip()]
    if len(markers) != n_markers:
        raise InputError(f"{path}: header says NumMarkers = {n_markers}, but line 4 names {len(markers)} markers")
    data_lines = [ln for ln in lines[5:] if ln.strip()]
    if len(data_lines) != n_frames:
        raise InputError(f"{path}: header says NumFrames = {n_frames}, but the file has {len(data_lines)} data rows")
    ncol = 2 + 3 * n_markers
    arr = np.full((n_frames, ncol), np.nan)
    for i, ln in enumerate(data_lines):
        cells = ln.rstrip("\r").split("\t")
        if len(cells) > ncol and all(c.strip() == "" for c in cells[ncol:]):
            cells = cells[:ncol]
        if len(cells) < ncol:
            cells = cells + [""] * (ncol - len(cells))  # trailing empty (missing) markers
        if len(cells) != ncol:
            raise InputError(
                f"{path}: data row {i + 1} has {len(cells)} columns, expected {ncol} (Frame#, Time, 3 x {n_markers})"
            )
        try:
            arr[i] = [float(c) if c.strip() != "" else np.nan for c in cells]
        except ValueError:
            raise InputError(f"{path}: data row {i + 1}: non-numeric value") from None
    return TRCData(
        markers, arr[:, 0].astype(np.int64), arr[:, 1], arr[:, 2:].reshape(n_frames, n_markers, 3), units, rate, header
    )


# ============================================================================ CSV
def csv_text(poses: Poses, units: str = "mm", method: str | None = None, precision: int = 10) -> str:
    """Tidy CSV: one row per (frame, joint): ``frame,time,joint,x,y,z,method,units`` (multi-person
    poses, with ``extra["person"]``: a ``person`` column after ``frame``)."""
    _check_units(units)
    X = np.asarray(poses.joints3d, dtype=float) * unit_scale("mm", units)
    fi = _frame_index(poses)
    fps = float(poses.fps)
    meth = method if method is not None else str(poses.meta.get("method", "")) if poses.meta else ""
    person = (poses.extra or {}).get("person")
    return _csv_rows(X, fi, fps, poses.skeleton.joint_names, meth, units, person, precision, header=True)


def _csv_rows(X, fi, fps, joint_names, meth, units, person=None, precision: int = 10, header: bool = True) -> str:
    """CSV lines of frames ``X (n, J, 3)`` (file units) with frame indices ``fi (n,)`` (and the header)."""
    import pandas as pd

    F, J, _ = X.shape
    df = pd.DataFrame(
        {
            "frame": np.repeat(fi, J),
            "time": np.repeat(fi / fps, J) if fps > 0 else np.nan,
            "joint": np.tile(np.array(joint_names), F),
            "x": X[..., 0].ravel(),
            "y": X[..., 1].ravel(),
            "z": X[..., 2].ravel(),
            "method": meth,
            "units": units,
        }
    )
    if person is not None:
        df.insert(1, "person", np.repeat(np.asarray(person, np.int64), J))
    buf = io.StringIO()
    df.to_csv(buf, index=False, header=header, float_format=f"%.{precision}g", lineterminator="\n")
    return buf.getvalue()


def write_csv(path, poses: Poses, units: str = "mm", method: str | None = None) -> None:
    """Write the tidy CSV (atomic); missing values are empty fields."""
    atomic_write_text(path, csv_text(poses, units, method))


def read_csv_poses(path):
    """Read a tidy CSV back: ``(joints3d (F, J, 3) in the file's units, frame (F,), joint names, units)``."""
    import pandas as pd

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        df = pd.read_csv(path)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError, ValueError, OverflowError) as e:
        msg = " ".join(str(e).split())
        raise InputError(f"{path}: not a poses CSV ({type(e).__name__}: {msg})") from None
    need = ["frame", "joint", "x", "y", "z", "units"]
    miss = [c for c in need if c not in df.columns]
    if miss:
        raise InputError(f"{path}: missing columns {miss} (expected frame,time,joint,x,y,z,method,units)")
    fr = pd.to_numeric(df["frame"], errors="coerce").to_numpy(float)
    bad = ~np.isfinite(fr) | (fr != np.round(fr)) | (np.abs(fr) > 2**62)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(f"{path}: line {i + 2}: column 'frame': expected a whole number, got {df['frame'].iloc[i]!r}")
    for c in ("x", "y", "z"):
        v = pd.to_numeric(df[c], errors="coerce")
        bad = (v.isna() & df[c].notna()).to_numpy()
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise InputError(f"{path}: line {i + 2}: column '{c}': expected a number or empty, got {df[c].iloc[i]!r}")
    for c in ("joint", "units"):
        empty = df[c].isna().to_numpy()
        if empty.any():
            raise InputError(f"{path}: line {int(np.flatnonzero(empty)[0]) + 2}: column '{c}' is empty")
    unit_set = sorted(set(df["units"].astype(str)))
    if len(unit_set) > 1:
        raise InputError(f"{path}: column 'units': expected one unit for the whole file, got {unit_set}")
    fvals = df["frame"].to_numpy() if df["frame"].dtype.kind in "iu" else fr.astype(np.int64)
    joints = list(dict.fromkeys(df["joint"].astype(str)))
    frames = np.array(sorted(np.unique(fvals)), dtype=np.int64)
    X = np.full((len(frames), len(joints), 3), np.nan)
    fi = np.searchsorted(frames, fvals)
    jindex = {j: k for k, j in enumerate(joints)}
    ji = np.array([jindex[j] for j in df["joint"].astype(str)], dtype=np.int64)
    if len(np.unique(fi * len(joints) + ji)) != len(df):
        raise InputError(f"{path}: a (frame, joint) pair appears on more than one line")
    X[fi, ji] = df[["x", "y", "z"]].apply(pd.to_numeric, errors="coerce").to_numpy(float)
    units = str(df["units"].iloc[0]) if len(df) else "mm"
    return X, frames, joints, units


# ============================================================================ dispatch
def person_path(path, person: int) -> Path:
    """The file of one person of a multi-person export: ``x.trc`` -> ``x_person<k>.trc``."""
    p = Path(path)
    return p.with_name(f"{p.stem}_person{person}{p.suffix}")


def write_poses_as(
    path,
    poses: Poses,
    format: str | None = None,
    units: str = "mm",
    method: str | None = None,
    prov: dict | None = None,
    y_up: bool = False,
) -> str:
    """Write ``poses`` (mm) to ``path`` as npz / h5 / trc / csv / c3d (from ``format`` or the suffix;
    multi-person poses (``extra["person"]``): one TRC / C3D per person, :func:`person_path`;
    C3D through ezc3d, the ``c3d`` extra: :func:`ppp_toolkit.io.c3d.write_c3d`).

    ``units``: 'mm' or 'm' (what the file holds).  ``method`` goes into the CSV ``method``
    column and the npz/h5 ``meta``.  ``y_up`` (TRC only): rotate a z-up world to OpenSim's
    y-up as Pose2Sim does.  Returns the format used.  Atomic: no partial file.
    """
    fmt = format_from_path(path, format)
    _check_units(units)
    if y_up and fmt != "trc":
        raise InputError(f"{path}: --y-up applies to TRC files only (got format {fmt})")
    if method is not None:
        poses = Poses(
            poses.joints3d,
            poses.skeleton,
            poses.fps,
            poses.subject,
            poses.action,
            poses.frame_index,
            dict(poses.extra),
            {**(poses.meta or {}), "method": method},
            dict(poses.provenance),
        )
    person = (poses.extra or {}).get("person")
    if person is not None and fmt in ("trc", "c3d"):  # one file per person (TRC/C3D hold one subject)
        from .atomic import atomic_group

        with atomic_group():
            for k in np.unique(person):
                one = poses.select(np.asarray(person) == k)
                one.extra.pop("person", None)
                write_poses_as(person_path(path, int(k)), one, fmt, units, method, prov, y_up)
        return fmt
    if fmt in ("npz", "h5"):
        write_poses(path, poses, units=units, prov=prov)
    elif fmt == "trc":
        write_trc(path, poses, units=units, y_up=y_up)
    elif fmt == "c3d":
        from .c3d import write_c3d

        write_c3d(path, poses, units)
    else:
        write_csv(path, poses, units=units, method=method)
    return fmt


# ============================================================================ streamed
class PosesStreamWriter:
    """A poses output written a frame range at a time, atomically (``with`` block: renamed into
    place at the end, nothing on an error or ``Ctrl-C``): ``h5`` (a chunked poses file with the
    keys of :func:`~ppp_toolkit.io.formats.write_poses`), ``trc`` or ``csv`` (the text
    :func:`trc_text` / :func:`csv_text` would write, byte for byte).

    ``rows(start, joints3d_mm, labels, extra)`` in frame order (``labels``: ``subject``,
    ``action``, ``frame_index`` of the rows or None; ``extra``: per-frame arrays, h5 only;
    ``checked=True``: the joints are known finite or NaN, e.g. a triangulation's rows after
    its world-bound test, and are not checked again), then ``finish(meta, provenance)`` (h5:
    the ``meta`` / ``provenance`` keys).
    """

    def __init__(self, path, fmt: str, n_frames: int, skeleton, fps: float, units: str, method=None,
                 labels_from=(), y_up: bool = False, marker_names=None):  # fmt: skip
        from ..types import check_fps

        _check_units(units)
        if fmt not in ("h5", "trc", "csv"):
            raise InputError(f"{path}: a streamed output is .h5, .trc or .csv, got format {fmt}")
        if y_up and fmt != "trc":
            raise InputError(f"{path}: --y-up applies to TRC files only (got format {fmt})")
        check_fps({"fps": np.float64(fps)}, path)
        self.path = Path(path)
        self.fmt = fmt
        self.F = int(n_frames)
        self.sk = skeleton
        self.fps = float(fps)
        self.units = units
        self.method = method
        self.labels = [k for k in ("subject", "action", "frame_index") if k in labels_from]
        self.y_up = y_up
        self.names = list(marker_names) if marker_names is not None else list(skeleton.joint_names)
        self.scale = unit_scale("mm", units)
        self.done = 0
        self._ctx: Any = None
        self._h5: Any = None
        self._fh: Any = None

    def __enter__(self):
        if self.fmt == "h5":
            from ..stream import ChunkedH5Writer

            self._h5 = ChunkedH5Writer(self.path)
            self._h5.__enter__()
            self._h5.create("joints3d", (self.F, self.sk.n_joints, 3), np.float64)
            return self
        if self.fmt == "trc" and not self.fps > 0:
            raise InputError(f"poses fps must be > 0 for a TRC file, got {self.fps}")
        from .atomic import atomic_path, open_new

        self._ctx = atomic_path(self.path)
        tmp = self._ctx.__enter__()
        try:
            self._fh = open_new(tmp, "w", newline="")
        except BaseException as e:
            self._ctx.__exit__(type(e), e, e.__traceback__)
            raise
        return self

    def __exit__(self, et, ev, tb):
        if self._h5 is not None:
            return self._h5.__exit__(et, ev, tb)
        try:
            if self._fh is not None:
                self._fh.close()
        finally:
            if self._ctx is not None:
                self._ctx.__exit__(et, ev, tb)
        return False

    def rows(self, start: int, joints3d, labels=None, extra=None, checked: bool = False) -> None:
        labels = labels or {}
        X = np.asarray(joints3d, dtype=np.float64)
        if self.scale != 1:
            X = X * self.scale
        n = len(X)
        if start != self.done:
            raise InputError(f"{self.path}: rows {start}-{start + n - 1} written out of order (next is {self.done})")
        fi = labels.get("frame_index")
        fi = np.arange(start, start + n, dtype=np.int64) if fi is None else np.asarray(fi, np.int64)
        if self.fmt == "h5":
            h = self._h5
            from ..types import check_array, float_array

            shape = (None, self.sk.n_joints, 3)
            if checked:  # the shape only
                float_array({"joints3d": X}, "joints3d", shape, self.path, check_values=False)
            else:
                check_array(self.path, "joints3d", X, shape)
            h.write("joints3d", start, X)
            for k in self.labels:
                v = labels.get(k)
                if v is None:
                    continue
                if k not in h.f:
                    h.create(k, (self.F,), np.asarray(v).dtype)
                h.write(k, start, v)
            for k, v in (extra or {}).items():
                v = np.asarray(v)
                if k not in h.f:
                    h.create(k, (self.F,) + v.shape[1:], v.dtype)
                h.write(k, start, v)
        elif self.fmt == "trc":
            if start == 0:
                lines = _trc_header(self.path.name, self.fps, self.F, self.names, self.units, int(fi[0]) if n else 0)
                self._fh.write("\n".join(lines) + "\n")
            Xw = X[..., ZUP_TO_YUP] if self.y_up else X
            rows = _trc_rows(Xw, fi, self.fps)
            if rows:
                self._fh.write("\n".join(rows) + "\n")
        else:
            meth = self.method if self.method is not None else ""
            self._fh.write(_csv_rows(X, fi, self.fps, self.names, meth, self.units, None, header=start == 0))
        self.done = start + n

    def finish(self, meta: dict | None = None, prov: dict | None = None) -> None:
        if self.done != self.F:
            raise InputError(f"{self.path}: {self.done} of {self.F} frames written")
        if self.fmt == "trc" and self.F == 0:
            self._fh.write("\n".join(_trc_header(self.path.name, self.fps, 0, self.names, self.units, 0)) + "\n")
        if self.fmt == "csv" and self.F == 0:
            self._fh.write(_csv_rows(np.zeros((0, len(self.names), 3)), np.zeros(0, np.int64), self.fps, self.names,
                                     self.method or "", self.units))  # fmt: skip
        if self.fmt != "h5":
            return
        from .formats import skeleton_entry
        from .store import provenance as make_provenance

        h = self._h5
        meta = dict(meta or {})
        if self.method is not None:
            meta["method"] = self.method
        h.put("units", self.units)
        h.put("skeleton", skeleton_entry(self.sk))
        h.put("joint_names", np.array(self.sk.joint_names))
        h.put("fps", np.float64(self.fps))
        h.put("meta", meta)
        h.put("provenance", prov if prov is not None else make_provenance())


def export_stream(
    src_path, out, fmt: str, units: str, method=None, prov=None, y_up: bool = False, chunk_frames=None, progress=None
):
    """``ppp export`` of an ``.h5`` poses file, a frame range at a time (bounded memory; the same
    file :func:`write_poses_as` writes from :func:`~ppp_toolkit.io.formats.read_poses`, for h5 /
    TRC / CSV outputs of single-person poses).  Returns ``(frames, skeleton, fps, meta,
    missing_fraction)``."""
    from ..stream import DEFAULT_CHUNK_FRAMES, FrameSource, check_chunk_frames, frame_ranges, read_poses_frames

    chunk = check_chunk_frames(DEFAULT_CHUNK_FRAMES if chunk_frames is None else chunk_frames)
    src = FrameSource(src_path, "poses")
    F = src.n_frames
    if "person" in src.frame_keys:
        raise InputError(f"{src_path}: multi-person poses are exported in memory")
    head = read_poses_frames(src, slice(0, min(F, 1)))
    meta = dict(head.meta or {})
    if method is not None:
        meta["method"] = method
    missing = 0
    extras = [k for k in src.frame_keys if k not in ("joints3d", "subject", "action", "frame_index")]
    with PosesStreamWriter(
        out, fmt, F, head.skeleton, head.fps, units, method, labels_from=src.frame_keys, y_up=y_up
    ) as w:
        for a, b in frame_ranges(F, chunk):
            p = read_poses_frames(src, slice(a, b), head.skeleton)
            labels = {"subject": p.subject, "action": p.action, "frame_index": p.frame_index}
            w.rows(a, p.joints3d, labels, {k: p.extra[k] for k in extras} if fmt == "h5" else None)
            missing += int(np.isnan(p.joints3d).any(-1).sum())
            if progress is not None:
                progress(b, F)
        w.finish(meta, prov)
    frac = missing / (F * head.skeleton.n_joints) if F else float("nan")
    return F, head.skeleton, head.fps, meta, frac
