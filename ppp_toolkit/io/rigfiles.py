"""More calibration formats: EasyMocap ``intri.yml``/``extri.yml``, OpenCV-style JSON/YAML, H36M JSON out.

Layouts are documented in ``data_specs/cameras.md`` (the anipose / Pose2Sim TOML and the
Human3.6M JSON readers live in :mod:`.calibration`).  This module adds

- :func:`load_opencv_yaml`: OpenCV ``FileStorage`` YAML (``%YAML:1.0`` header,
  ``!!opencv-matrix`` nodes with ``rows``/``cols``/``dt``/``data``) parsed with PyYAML
  through a loader that knows the header and the matrix tag;
- :func:`read_easymocap` / :func:`write_easymocap`: EasyMocap's ``intri.yml`` (``names``,
  ``K_<cam>``, ``dist_<cam>``, optional ``H_<cam>``/``W_<cam>``) and ``extri.yml``
  (``R_<cam>`` Rodrigues 3x1, ``Rot_<cam>`` 3x3, ``T_<cam>`` 3x1, metres);
- :func:`read_opencv_rig` / :func:`write_opencv_rig`: one JSON or YAML file holding one
  camera (``K``, ``dist``, ``R`` or ``rvec``, ``t``) or a ``cameras`` list, with ``units``;
- :func:`write_h36m_json`: the Human3.6M layout read by :func:`.calibration.read_h36m_json`;
- :func:`read_any_rig` / :func:`write_any_rig`: every supported format, by name or by path.

Inside the library a :class:`~ppp_toolkit.cameras.Rig` keeps the file's unit; every
rotation goes through :class:`~ppp_toolkit.cameras.Camera`, so the rotation tolerance and
the polar re-orthonormalisation of ``data_specs/cameras.md`` apply to every format.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..cameras import UNIT_SCALE_TO_MM, Camera, Rig, matrix_to_rodrigues, rodrigues_to_matrix
from ..errors import InputError, MissingDependencyError
from .atomic import atomic_group, atomic_write_text
from .calibration import read_h36m_json, read_toml, write_toml

#: every rig format :func:`read_any_rig` / :func:`write_any_rig` know
RIG_FORMATS = ("toml", "easymocap", "h36m", "opencv-json", "opencv-yaml")
#: the largest difference between a file's Rodrigues vector and its rotation matrix when it gives both
#: (EasyMocap writes both with 6 decimals)
RVEC_R_TOLERANCE = 1e-4
EASYMOCAP_FILES = ("intri.yml", "extri.yml")


# ============================================================================ OpenCV FileStorage YAML
class _MatrixError(Exception):
    pass


def _yaml():
    try:
        import yaml
    except ImportError:  # pragma: no cover (pyyaml is a core dependency)
        raise MissingDependencyError("reading YAML calibrations needs PyYAML: pip install pyyaml") from None
    return yaml


def _loader():
    """A PyYAML loader for OpenCV FileStorage YAML: scalars stay strings (camera names such as
    ``01`` are not turned into numbers; numbers are converted where they are used) and
    ``!!opencv-matrix`` / ``!!opencv-nd-matrix`` nodes become float arrays."""
    yaml = _yaml()

    class OpenCVLoader(yaml.BaseLoader):
        pass

    def matrix(loader, node):
        m = loader.construct_mapping(node, deep=True)
        line = node.start_mark.line + 1
        for k in ("rows", "cols", "data"):
            if k not in m:
                raise _MatrixError(f"line {line}: !!opencv-matrix without '{k}' (expected rows, cols, dt, data)")
        try:
            rows, cols = int(m["rows"]), int(m["cols"])
            data = np.asarray(m["data"], dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise _MatrixError(f"line {line}: !!opencv-matrix: rows, cols and data must be numbers") from None
        if rows < 0 or cols < 0 or data.size != rows * cols:
            raise _MatrixError(
                f"line {line}: !!opencv-matrix: {rows}x{cols} needs {rows * cols} values, got {data.size}"
            )
        return data.reshape(rows, cols)

    def nd_matrix(loader, node):
        m = loader.construct_mapping(node, deep=True)
        line = node.start_mark.line + 1
        try:
            sizes = [int(x) for x in m["sizes"]]
            data = np.asarray(m["data"], dtype=float).reshape(-1)
        except (KeyError, TypeError, ValueError):
            raise _MatrixError(f"line {line}: !!opencv-nd-matrix needs numeric sizes and data") from None
        if int(np.prod(sizes)) != data.size:
            raise _MatrixError(f"line {line}: !!opencv-nd-matrix: sizes {sizes} need {int(np.prod(sizes))} values")
        return data.reshape(sizes)

    OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-matrix", matrix)
    OpenCVLoader.add_constructor("tag:yaml.org,2002:opencv-nd-matrix", nd_matrix)
    return OpenCVLoader


def load_opencv_yaml(path) -> dict:
    """Parse an OpenCV FileStorage YAML (or plain YAML) file into a dict (matrices as arrays).

    The ``%YAML:1.0`` first line OpenCV writes (not valid YAML 1.1) is dropped before parsing.
    Every failure is one :class:`InputError` naming the file (and the line).
    """
    yaml = _yaml()
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a directory, expected a YAML file") from None
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text file (YAML expected)") from None
    if text.lstrip().startswith("%YAML"):  # OpenCV's "%YAML:1.0" directive (not YAML 1.1): a comment, same lines
        text = "#" + text.lstrip()
    try:
        d = yaml.load(text, Loader=_loader())  # noqa: S506 (a BaseLoader subclass: no object construction)
    except _MatrixError as e:
        raise InputError(f"{p}: {e}") from None
    except yaml.YAMLError as e:
        msg = " ".join(str(e).split())
        raise InputError(f"{p}: not valid YAML ({msg})") from None
    if not isinstance(d, dict):
        raise InputError(f"{p}: expected a YAML mapping of keys (OpenCV FileStorage), got {type(d).__name__}")
    return d


def _fmt_num(x: float) -> str:
    """A float as YAML text that reads back to the same double."""
    x = float(x)
    if not np.isfinite(x):
        raise InputError(f"cannot write the non-finite value {x} to a calibration file")
    return repr(x)


def _cv_matrix(key: str, a) -> str:
    a = np.atleast_2d(np.asarray(a, dtype=float))
    data = ", ".join(_fmt_num(v) for v in a.reshape(-1))
    return f"{key}: !!opencv-matrix\n  rows: {a.shape[0]}\n  cols: {a.shape[1]}\n  dt: d\n  data: [{data}]\n"


# ============================================================================ numbers from files
def _array(where: str, key: str, v, shapes: tuple) -> np.ndarray:
    """``v`` as a float array reshaped to the first shape of ``shapes`` whose size matches."""
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{where}: key '{key}': values must be numbers") from None
    for s in shapes:
        if a.size == int(np.prod(s)):
            return a.reshape(s)
    want = " or ".join("x".join(map(str, s)) for s in shapes)
    raise InputError(f"{where}: key '{key}': expected {want} values, got shape {a.shape}")


def _units(where: str, u) -> str:
    u = str(u)
    if u not in UNIT_SCALE_TO_MM:
        raise InputError(f"{where}: unknown unit '{u}'; expected one of {', '.join(UNIT_SCALE_TO_MM)}")
    return u


def _camera(where: str, name: str, K, R, t, dist, size, rvec=None) -> Camera:
    try:
        return Camera(K, R, t, dist, size, name, rvec=rvec)
    except InputError as e:
        raise InputError(f"{where}: {e}") from None


def _check_rvec_R(where: str, rkey: str, mkey: str, rvec: np.ndarray, R: np.ndarray) -> None:
    if not np.all(np.isfinite(rvec)):
        raise InputError(f"{where}: key '{rkey}' has non-finite values ({rvec.tolist()})")
    diff = float(np.abs(rodrigues_to_matrix(rvec) - R).max()) if np.all(np.isfinite(R)) else np.inf
    if diff > RVEC_R_TOLERANCE:
        raise InputError(
            f"{where}: keys '{rkey}' (Rodrigues vector) and '{mkey}' (matrix) describe different rotations "
            f"(max difference {diff:.2e}; expected <= {RVEC_R_TOLERANCE:g})"
        )


# ============================================================================ EasyMocap
def easymocap_paths(path) -> tuple[Path, Path]:
    """``(intri.yml, extri.yml)`` for a folder holding them or the path of either file."""
    p = Path(path)
    folder = p if p.is_dir() or p.suffix == "" else p.parent
    return folder / EASYMOCAP_FILES[0], folder / EASYMOCAP_FILES[1]


def read_easymocap(path, units: str = "m") -> Rig:
    """EasyMocap ``intri.yml`` + ``extri.yml`` -> :class:`Rig` (units ``units``, metres by EasyMocap's convention).

    ``path``: the folder holding both files, or either file (the other is its sibling).
    intri: ``names`` (camera order), ``K_<cam>`` 3x3, ``dist_<cam>`` 1x5 (or 5x1, 1x4, 4x1),
    optional ``H_<cam>`` / ``W_<cam>`` image height / width.  extri: ``R_<cam>`` 3x1 Rodrigues
    vector (world -> camera; used, as EasyMocap's own reader does), ``Rot_<cam>`` 3x3 (checked
    against ``R_`` to :data:`RVEC_R_TOLERANCE`, used when ``R_`` is absent), ``T_<cam>`` 3x1.
    """
    intri_p, extri_p = easymocap_paths(path)
    for f in (intri_p, extri_p):
        if not f.is_file():
            raise InputError(f"{f}: no such file (an EasyMocap calibration is a folder with intri.yml and extri.yml)")
    intri, extri = load_opencv_yaml(intri_p), load_opencv_yaml(extri_p)
    units = _units(str(extri_p), units)
    names = intri.get("names")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
        raise InputError(f"{intri_p}: key 'names': expected a list of camera names (strings), got {names!r}")
    if len(set(names)) != len(names):
        raise InputError(f"{intri_p}: key 'names': camera names must be unique")
    ex_names = extri.get("names")
    if ex_names is not None:
        if not isinstance(ex_names, list):
            raise InputError(f"{extri_p}: key 'names': expected a list of camera names")
        missing = [n for n in names if n not in ex_names]
        if missing:
            raise InputError(
                f"{extri_p}: key 'names': no extrinsics for cameras {', '.join(missing)} of {intri_p.name}"
            )
    cams = []
    for n in names:
        for f, d, key in ((intri_p, intri, f"K_{n}"), (extri_p, extri, f"T_{n}")):
            if key not in d:
                raise InputError(f"{f}: missing key '{key}' (camera '{n}')")
        if f"R_{n}" not in extri and f"Rot_{n}" not in extri:
            raise InputError(f"{extri_p}: missing key 'R_{n}' (Rodrigues vector) or 'Rot_{n}' (matrix) of camera '{n}'")
        K = _array(str(intri_p), f"K_{n}", intri[f"K_{n}"], ((3, 3),))
        dist = (
            _array(str(intri_p), f"dist_{n}", intri[f"dist_{n}"], ((4,), (5,))).reshape(-1)
            if f"dist_{n}" in intri
            else np.zeros(5)
        )
        if dist.size > 5:
            raise InputError(f"{intri_p}: key 'dist_{n}': expected at most 5 values [k1,k2,p1,p2,k3]")
        size = np.array([np.nan, np.nan])
        if f"H_{n}" in intri and f"W_{n}" in intri:
            try:
                size = np.array([float(intri[f"W_{n}"]), float(intri[f"H_{n}"])])
            except (TypeError, ValueError):
                raise InputError(f"{intri_p}: keys 'W_{n}'/'H_{n}': image width/height must be numbers") from None
        t = _array(str(extri_p), f"T_{n}", extri[f"T_{n}"], ((3,),))
        rvec = _array(str(extri_p), f"R_{n}", extri[f"R_{n}"], ((3,),)) if f"R_{n}" in extri else None
        Rm = _array(str(extri_p), f"Rot_{n}", extri[f"Rot_{n}"], ((3, 3),)) if f"Rot_{n}" in extri else None
        if rvec is not None and Rm is not None:
            _check_rvec_R(str(extri_p), f"R_{n}", f"Rot_{n}", rvec, Rm)
        if rvec is not None and not np.all(np.isfinite(rvec)):
            raise InputError(f"{extri_p}: key 'R_{n}' has non-finite values ({rvec.tolist()})")
        R = rodrigues_to_matrix(rvec) if rvec is not None else Rm
        cams.append(_camera(f"{extri_p.parent}", n, K, R, t, dist, size, rvec))
    return Rig(tuple(cams), units)


def write_easymocap(rig: Rig, path, units: str = "m") -> tuple[Path, Path]:
    """Write ``intri.yml`` and ``extri.yml`` (OpenCV FileStorage YAML, translations in ``units``,
    metres by default) into the folder ``path`` (or next to ``path`` if it names either file).

    Both files are written together (atomic, all or none); numbers are written so that they
    read back to the same doubles.  Returns the two paths.
    """
    intri_p, extri_p = easymocap_paths(path)
    r = rig.in_units(_units("--out-units", units))
    names = r.names
    if len(set(names)) != len(names):
        raise InputError(f"rig: camera names must be unique for EasyMocap (keys K_<name>), got {', '.join(names)}")
    for n in names:
        if not n or any(c in n for c in ' :"\n\t#'):
            raise InputError(f"rig: camera name {n!r} cannot be an EasyMocap key (no spaces, quotes or colons)")
    head = "%YAML:1.0\n---\n"
    names_block = "names:\n" + "".join(f'  - "{n}"\n' for n in names)
    intri = [head, names_block]
    extri = [head, names_block]
    for c in r.cameras:
        intri.append(_cv_matrix(f"K_{c.name}", c.K))
        intri.append(_cv_matrix(f"dist_{c.name}", c.dist[None, :]))
        if np.all(np.isfinite(c.image_size)):
            w, h = c.image_size
            intri.append(f"H_{c.name}: {int(h) if float(h).is_integer() else _fmt_num(h)}\n")
            intri.append(f"W_{c.name}: {int(w) if float(w).is_integer() else _fmt_num(w)}\n")
        rvec = c.rvec if c.rvec is not None else matrix_to_rodrigues(c.R)
        extri.append(_cv_matrix(f"R_{c.name}", np.asarray(rvec).reshape(3, 1)))
        extri.append(_cv_matrix(f"Rot_{c.name}", c.R))
        extri.append(_cv_matrix(f"T_{c.name}", c.t.reshape(3, 1)))
    with atomic_group():
        atomic_write_text(intri_p, "".join(intri))
        atomic_write_text(extri_p, "".join(extri))
    return intri_p, extri_p


# ============================================================================ OpenCV-style JSON / YAML
_K_KEYS = ("K", "camera_matrix", "cameraMatrix", "intrinsic_matrix", "mtx")
_DIST_KEYS = ("dist", "dist_coeffs", "distCoeffs", "distortion", "D")
_T_KEYS = ("t", "tvec", "T", "translation")


def _first(d: dict, keys: tuple):
    for k in keys:
        if k in d:
            return k, d[k]
    return None, None


def _opencv_camera(where: str, d, name: str) -> Camera:
    if not isinstance(d, dict):
        raise InputError(f"{where}: camera '{name}': expected an object with K, dist, R or rvec, t")
    name = str(d.get("name", name))
    w = f"{where}: camera '{name}'"
    kk, K = _first(d, _K_KEYS)
    if kk is None:
        raise InputError(f"{w}: missing key 'K' (3x3 camera matrix; also read: {', '.join(_K_KEYS[1:])})")
    tk, t = _first(d, _T_KEYS)
    if tk is None:
        raise InputError(f"{w}: missing key 't' (world -> camera translation; also read: {', '.join(_T_KEYS[1:])})")
    if "R" not in d and "rvec" not in d:
        raise InputError(f"{w}: missing key 'R' (3x3 world -> camera rotation) or 'rvec' (Rodrigues vector)")
    K = _array(w, kk, K, ((3, 3),))
    t = _array(w, tk, t, ((3,),))
    dk, dist = _first(d, _DIST_KEYS)
    dist = np.zeros(5) if dk is None else _array(w, dk, dist, ((0,), (4,), (5,)))
    rvec = _array(w, "rvec", d["rvec"], ((3,),)) if "rvec" in d else None
    Rm = _array(w, "R", d["R"], ((3, 3),)) if "R" in d else None
    if rvec is not None and Rm is not None:
        _check_rvec_R(w, "rvec", "R", rvec, Rm)
    if rvec is not None and not np.all(np.isfinite(rvec)):
        raise InputError(f"{w}: key 'rvec' has non-finite values ({rvec.tolist()})")
    R = Rm if Rm is not None else rodrigues_to_matrix(rvec)
    if "image_size" in d:
        size = _array(w, "image_size", d["image_size"], ((2,),))
    elif "width" in d and "height" in d:
        size = _array(w, "width/height", [d["width"], d["height"]], ((2,),))
    else:
        size = np.array([np.nan, np.nan])
    return _camera(where, name, K, R, t, dist, size, rvec)


def _load_json(p: Path):
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a directory, expected a file") from None
    except UnicodeDecodeError:
        raise InputError(f"{p}: not a text file (JSON expected)") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{p}: not valid JSON ({e})") from None


def read_opencv_rig(paths, units: str | None = None) -> Rig:
    """OpenCV-style calibration file(s) (JSON, or YAML incl. OpenCV FileStorage) -> :class:`Rig`.

    Each file holds one camera (keys ``K``, ``dist``, ``R`` or ``rvec``, ``t``, optional
    ``image_size`` [w, h] and ``name``; name default: the file's stem) or several under
    ``cameras`` (a list, or an object keyed by name), and the unit of ``t`` under ``units``
    (``mm``, ``cm`` or ``m``).  ``units``: the unit for files that do not state one (a file
    that states another unit is refused).  Several files are joined in the order given.
    """
    ps = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not ps:
        raise InputError("no calibration file given")
    cams: list[Camera] = []
    rig_units = None
    for p in ps:
        d = load_opencv_yaml(p) if p.suffix.lower() in (".yml", ".yaml") else _load_json(p)
        if not isinstance(d, dict):
            raise InputError(
                f"{p}: expected an object with K, dist, R or rvec, t (or 'cameras'), got {type(d).__name__}"
            )
        u = d.get("units")
        if u is None:
            if units is None:
                raise InputError(
                    f"{p}: no key 'units' (the unit of t: mm, cm or m); state it in the file or pass --units"
                )
            u = units
        u = _units(f"{p}: key 'units'", u)
        if units is not None and u != units:
            raise InputError(f"{p}: key 'units' says '{u}' but '{units}' was asked for")
        if rig_units is not None and u != rig_units:
            raise InputError(f"{p}: key 'units' is '{u}' but the previous files are in '{rig_units}'")
        rig_units = u
        if "cameras" in d:
            cs = d["cameras"]
            if isinstance(cs, dict):
                items = list(cs.items())
            elif isinstance(cs, list):
                items = [(f"cam_{i:02d}", c) for i, c in enumerate(cs)]
            else:
                raise InputError(f"{p}: key 'cameras': expected a list or an object of cameras")
            if not items:
                raise InputError(f"{p}: key 'cameras': no cameras")
            cams += [_opencv_camera(str(p), c, str(n)) for n, c in items]
        else:
            cams.append(_opencv_camera(str(p), d, p.stem))
    names = [c.name for c in cams]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise InputError(f"{ps[0]}: camera names must be unique; repeated: {', '.join(dup)}")
    return Rig(tuple(cams), rig_units or "mm")


def _opencv_dict(rig: Rig, units: str) -> dict:
    r = rig.in_units(_units("--out-units", units))
    cams = []
    for c in r.cameras:
        rvec = c.rvec if c.rvec is not None else matrix_to_rodrigues(c.R)
        cam = {"name": c.name}
        if np.all(np.isfinite(c.image_size)):
            cam["image_size"] = [float(x) for x in c.image_size]
        cam["K"] = [[float(x) for x in row] for row in c.K]
        cam["dist"] = [float(x) for x in c.dist]
        cam["R"] = [[float(x) for x in row] for row in c.R]
        cam["rvec"] = [float(x) for x in rvec]
        cam["t"] = [float(x) for x in c.t]
        cams.append(cam)
    return {"units": units, "cameras": cams}


def write_opencv_rig(rig: Rig, path, units: str | None = None) -> None:
    """Write the OpenCV-style rig file (``.json``, or ``.yml``/``.yaml`` plain YAML): ``units``
    and a ``cameras`` list with ``name``, ``image_size``, ``K``, ``dist`` (5), ``R``, ``rvec``, ``t``.

    ``units``: of ``t`` (default: the rig's).  Atomic; the numbers read back to the same doubles.
    """
    p = Path(path)
    d = _opencv_dict(rig, units or rig.units)
    if p.suffix.lower() in (".yml", ".yaml"):
        text = _yaml().safe_dump(d, sort_keys=False, default_flow_style=None, width=1000)
    else:
        text = json.dumps(d, indent=1) + "\n"
    atomic_write_text(p, text)


# ============================================================================ Human3.6M JSON out
def write_h36m_json(rig: Rig, path, subject: str = "S9") -> None:
    """Write the rig in the Human3.6M camera JSON layout (mm) for ``subject`` (atomic).

    ``intrinsics[name]``: ``calibration_matrix``, ``distortion`` (5), ``image_size`` (when known);
    ``extrinsics[subject][name]``: ``R``, ``t`` (3x1, mm).  The reader orders the cameras by name.
    """
    r = rig.in_units("mm")
    names = r.names
    if len(set(names)) != len(names):
        raise InputError(f"rig: camera names must be unique for Human3.6M JSON, got {', '.join(names)}")
    intr, ext = {}, {}
    for c in r.cameras:
        e = {"calibration_matrix": [[float(x) for x in row] for row in c.K], "distortion": [float(x) for x in c.dist]}
        if np.all(np.isfinite(c.image_size)):
            e["image_size"] = [float(x) for x in c.image_size]
        intr[c.name] = e
        ext[c.name] = {"R": [[float(x) for x in row] for row in c.R], "t": [[float(x)] for x in c.t]}
    atomic_write_text(path, json.dumps({"intrinsics": intr, "extrinsics": {str(subject): ext}}, indent=1) + "\n")


# ============================================================================ any format
def rig_format_of(path, fmt: str | None = None, *, reading: bool = True) -> str:
    """The rig format of ``path``: ``fmt`` if given, else from the path (and, reading, the content).

    ``.toml`` -> toml; a folder, ``intri.yml`` or ``extri.yml`` -> easymocap; other
    ``.yml``/``.yaml`` -> opencv-yaml; ``.json`` -> h36m when it has ``intrinsics`` and
    ``extrinsics`` (reading), else opencv-json (writing Human3.6M JSON needs ``fmt='h36m'``).
    """
    p = Path(path)
    if fmt is not None:
        if fmt not in RIG_FORMATS:
            raise InputError(f"format: expected one of {', '.join(RIG_FORMATS)}, got '{fmt}'")
        return fmt
    suf = p.suffix.lower()
    if p.is_dir() or (not reading and suf == ""):
        return "easymocap"
    if p.name.lower() in EASYMOCAP_FILES or p.name.lower() in ("intri.yaml", "extri.yaml"):
        return "easymocap"
    if suf == ".toml":
        return "toml"
    if suf in (".yml", ".yaml"):
        return "opencv-yaml"
    if suf == ".json":
        if reading and p.is_file():
            try:
                d = json.loads(p.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, json.JSONDecodeError):
                d = None
            if isinstance(d, dict) and "intrinsics" in d and "extrinsics" in d:
                return "h36m"
        return "opencv-json"
    raise InputError(
        f"{p}: unknown calibration format '{suf or '(no suffix)'}'; expected .toml (anipose/Pose2Sim), "
        ".json (Human3.6M or OpenCV-style), .yml/.yaml (OpenCV-style) or an EasyMocap folder (intri.yml, extri.yml)"
    )


def read_any_rig(
    paths, fmt: str | None = None, units: str | None = None, subject: str | None = None
) -> tuple[Rig, str]:
    """Read a calibration in any supported format; returns ``(rig, format)``.

    ``paths``: one path (or several OpenCV-style files).  ``units``: the translation unit where
    the format does not fix it (TOML default ``m``; EasyMocap default ``m``; OpenCV files: their
    ``units`` key); Human3.6M JSON is mm.  ``subject``: Human3.6M subject (default ``S9``).
    """
    ps = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not ps:
        raise InputError("no calibration given")
    for p in ps:
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
    f = rig_format_of(ps[0], fmt)
    if len(ps) > 1 and f not in ("opencv-json", "opencv-yaml"):
        raise InputError(f"{ps[1]}: several calibration files are joined only for OpenCV-style files (got {f})")
    if f == "toml":
        return read_toml(ps[0], units or "m"), f
    if f == "h36m":
        if units not in (None, "mm"):
            raise InputError(f"{ps[0]}: Human3.6M camera JSON is in mm; cannot read it as '{units}'")
        return read_h36m_json(ps[0], subject or "S9"), f
    if f == "easymocap":
        return read_easymocap(ps[0], units or "m"), f
    return read_opencv_rig(ps, units), f


def write_any_rig(rig: Rig, path, fmt: str | None = None, units: str | None = None, subject: str = "S9") -> list[Path]:
    """Write ``rig`` to ``path`` in ``fmt`` (default: from the path, see :func:`rig_format_of`).

    ``units``: of the written translations (TOML and EasyMocap default ``m``, OpenCV the rig's;
    Human3.6M JSON is always mm).  Returns the files written.
    """
    f = rig_format_of(path, fmt, reading=False)
    p = Path(path)
    if f == "toml":
        write_toml(rig, p, _units("--out-units", units or "m"))
        return [p]
    if f == "h36m":
        if units not in (None, "mm"):
            raise InputError(f"--out-units: Human3.6M camera JSON is in mm, got '{units}'")
        write_h36m_json(rig, p, subject)
        return [p]
    if f == "easymocap":
        return list(write_easymocap(rig, p, units or "m"))
    write_opencv_rig(rig, p, units)
    return [p]
