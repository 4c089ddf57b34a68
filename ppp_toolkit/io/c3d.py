"""3D poses <-> C3D (Vicon Nexus, Visual3D, OpenSim's C3D import) through ``ezc3d``.

``ezc3d`` is an optional dependency (the ``[c3d]`` extra), imported only here.  Layout
(``data_specs/trc-csv.md``, "C3D"):

- one 3D point (marker) per joint, named by the joint (``POINT:LABELS``), in the joint order;
- ``POINT:RATE`` = the poses' fps, ``POINT:UNITS`` = ``"mm"`` (or ``"m"``);
- frames: the contiguous range from the first to the last ``frame_index`` (a C3D file is
  uniformly sampled; frames missing in between are written as missing points);
  ``TRIAL:ACTUAL_START_FIELD`` = first frame index + 1 (C3D counts from 1, like TRC's ``Frame#``);
- a missing joint (NaN) is a missing point (residual -1; ezc3d reads it back as NaN);
- coordinates are stored as 32-bit floats (the C3D float format): about 7 significant digits.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cameras import unit_scale
from ..errors import InputError, MissingDependencyError
from ..types import Poses
from .atomic import atomic_path

C3D_UNITS = ("mm", "m")


def _ezc3d():
    try:
        import ezc3d
    except ImportError:
        raise MissingDependencyError(
            "writing C3D files needs ezc3d: pip install 'ppp_toolkit[c3d]' (or ezc3d)"
        ) from None
    return ezc3d


def _frames(poses: Poses) -> np.ndarray:
    if poses.frame_index is None:
        return np.arange(poses.n_frames, dtype=np.int64)
    return np.asarray(poses.frame_index, dtype=np.int64)


def c3d_points(poses: Poses, units: str = "mm") -> tuple[np.ndarray, int]:
    """``(points (4, J, N) homogeneous in `units`, first frame index)``, N = the contiguous frame range."""
    if units not in C3D_UNITS:
        raise InputError(f"--units must be one of {', '.join(C3D_UNITS)} for C3D, got '{units}'")
    X = np.asarray(poses.joints3d, dtype=float) * unit_scale("mm", units)
    F, J, _ = X.shape
    if F == 0:
        raise InputError("poses: no frames to write to C3D")
    fi = _frames(poses)
    if np.any(np.diff(fi) <= 0):
        raise InputError("poses: key 'frame_index' must increase strictly to write a C3D file (uniform sampling)")
    first = int(fi[0])
    N = int(fi[-1]) - first + 1
    pts = np.full((4, J, N), np.nan)
    pts[3] = 1.0
    pts[:3, :, fi - first] = X.transpose(2, 1, 0)
    return pts, first


def write_c3d(path, poses: Poses, units: str = "mm", marker_names=None) -> None:
    """Write ``poses`` (``joints3d (F, J, 3)`` mm) as a C3D file (atomic), coordinates in ``units``."""
    ezc3d = _ezc3d()
    names = list(marker_names) if marker_names is not None else list(poses.skeleton.joint_names)
    J = poses.joints3d.shape[1]
    if len(names) != J or len(set(names)) != J or not all(names):
        raise InputError(f"marker names: expected {J} unique non-empty names (one per joint), got {names}")
    fps = float(poses.fps)
    if not (np.isfinite(fps) and fps > 0):
        raise InputError(f"poses fps must be > 0 for a C3D file, got {fps}")
    pts, first = c3d_points(poses, units)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [fps]
    c["parameters"]["POINT"]["LABELS"]["value"] = names
    c["parameters"]["POINT"]["UNITS"]["value"] = [units]
    c["data"]["points"] = pts
    c.add_parameter("TRIAL", "ACTUAL_START_FIELD", [first + 1, 0])
    with atomic_path(path) as tmp:
        c.write(str(tmp))


@dataclass
class C3DData:
    """A C3D file's points: ``xyz (N, M, 3)`` in ``units`` (NaN = missing), ``markers``,
    ``rate`` Hz, ``first_frame`` (the frame index of the first row: ``ACTUAL_START_FIELD`` - 1)."""

    markers: list
    xyz: np.ndarray
    units: str
    rate: float
    first_frame: int

    def in_mm(self) -> np.ndarray:
        return self.xyz * unit_scale(self.units, "mm", what=f"C3D units '{self.units}'")

    @property
    def frame_index(self) -> np.ndarray:
        return self.first_frame + np.arange(self.xyz.shape[0], dtype=np.int64)


def read_c3d(path) -> C3DData:
    """Read the points of a C3D file (any writer; the one written by :func:`write_c3d` round-trips)."""
    ezc3d = _ezc3d()
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: no such file")
    try:
        c = ezc3d.c3d(str(p))
    except Exception as e:  # noqa: BLE001 (ezc3d raises RuntimeError / IOError variants)
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"{p}: not a C3D file ezc3d can read ({msg})") from None
    prm = c["parameters"]["POINT"]
    units = str(prm["UNITS"]["value"][0]).strip() if "UNITS" in prm and prm["UNITS"]["value"] else "mm"
    rate = float(np.asarray(prm["RATE"]["value"]).reshape(-1)[0])
    labels = [str(x).strip() for x in prm["LABELS"]["value"]]
    pts = np.asarray(c["data"]["points"], dtype=float)
    start = 1
    if "TRIAL" in c["parameters"] and "ACTUAL_START_FIELD" in c["parameters"]["TRIAL"]:
        start = int(np.asarray(c["parameters"]["TRIAL"]["ACTUAL_START_FIELD"]["value"]).reshape(-1)[0])
    return C3DData(labels, pts[:3].transpose(2, 1, 0), units, rate, start - 1)
