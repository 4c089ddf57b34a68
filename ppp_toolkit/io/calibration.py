"""Calibration files <-> :class:`~ppp_toolkit.cameras.Rig`: Human3.6M JSON, anipose / Pose2Sim TOML.

Readers: :func:`read_rig` (by extension), :func:`read_h36m_json`, :func:`read_toml`;
writer: :func:`write_toml` (atomic).  Fields and units are documented in
``data_specs/cameras.md``; TOML rotations are Rodrigues vectors (world -> camera),
translations in metres for Pose2Sim.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from ..cameras import UNIT_SCALE_TO_MM, Camera, Rig, matrix_to_rodrigues, rodrigues_to_matrix
from ..errors import InputError
from .atomic import atomic_write_bytes

H36M_IMAGE_SIZES = {"54138969": (1000, 1002), "60457274": (1000, 1002)}  # others 1000x1000


def _load_text(path: Path, what: str) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: cannot read {what} ({e})") from None


def read_h36m_json(path, subject: str = "S9") -> Rig:
    """Human3.6M calibration JSON -> :class:`Rig` (mm) of one subject's 4 cameras.

    Fields (see ``data_specs/cameras.md``): ``intrinsics[cam_id].calibration_matrix``
    (3x3), ``.distortion`` [k1,k2,p1,p2,k3], optional ``.image_size`` [w, h];
    ``extrinsics[subject][cam_id].R`` (3x3, world->camera) and ``.t`` (3x1, mm).
    Cameras are ordered by id.  Image sizes default to 1000x1000 (1000x1002 for
    cameras 54138969 and 60457274).
    """
    import json

    path = Path(path)
    try:
        d = json.loads(_load_text(path, "Human3.6M camera JSON"))
    except (json.JSONDecodeError, RecursionError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(d, dict) or "intrinsics" not in d or "extrinsics" not in d:
        raise InputError(f"{path}: expected keys 'intrinsics' and 'extrinsics' (Human3.6M camera JSON)")
    for key in ("intrinsics", "extrinsics"):
        if not isinstance(d[key], dict):
            raise InputError(f"{path}: key '{key}': expected an object {{id: ...}}, got {type(d[key]).__name__}")
    subject = str(subject)
    if subject not in d["extrinsics"]:
        raise InputError(
            f"{path}: key 'extrinsics': no subject '{subject}'; available: {', '.join(sorted(d['extrinsics']))}"
        )
    if not isinstance(d["extrinsics"][subject], dict):
        raise InputError(f"{path}: key 'extrinsics.{subject}': expected an object {{camera id: {{R, t}}}}")
    cams = []
    for cam_id in sorted(d["intrinsics"]):
        intr = d["intrinsics"][cam_id]
        ext = d["extrinsics"][subject].get(cam_id)
        if ext is None:
            raise InputError(f"{path}: key 'extrinsics.{subject}': camera '{cam_id}' missing")
        for what, v in ((f"intrinsics.{cam_id}", intr), (f"extrinsics.{subject}.{cam_id}", ext)):
            if not isinstance(v, dict):
                raise InputError(f"{path}: key '{what}': expected an object, got {type(v).__name__}")
        size = intr.get("image_size", H36M_IMAGE_SIZES.get(cam_id, (1000, 1000)))
        try:
            t = np.asarray(ext["t"], float)
            if t.size != 3:
                raise InputError(f"camera '{cam_id}': t: expected 3 values (3x1, mm), got shape {t.shape}")
            cams.append(
                Camera(
                    np.array(intr["calibration_matrix"], float),
                    np.array(ext["R"], float),
                    t.reshape(3),
                    np.array(intr.get("distortion", [0] * 5), float),
                    np.array(size, float),
                    cam_id,
                )
            )
        except KeyError as e:
            raise InputError(f"{path}: camera '{cam_id}' (subject {subject}): missing key {e}") from None
        except (TypeError, ValueError, OverflowError) as e:
            if isinstance(e, InputError):
                raise InputError(f"{path}: subject {subject}: {e}") from None
            raise InputError(f"{path}: camera '{cam_id}' (subject {subject}): bad value ({e})") from None
    if not cams:
        raise InputError(f"{path}: key 'intrinsics': no cameras")
    return Rig(tuple(cams), "mm")


TOML_CAMERA_KEYS = ("name", "size", "matrix", "distortions", "rotation", "translation", "fisheye")


def read_toml(path, units: str = "m") -> Rig:
    """anipose / Pose2Sim calibration TOML -> :class:`Rig` in the file's units.

    One table per camera: ``name``, ``size`` [w, h] px, ``matrix`` (3x3 K),
    ``distortions`` (4 or 5 OpenCV values), ``rotation`` (Rodrigues vector, world->camera),
    ``translation`` (3, in ``units``: metres for Pose2Sim), ``fisheye`` (must be false);
    plus an optional ``[metadata]`` table.  Everything needed to write the file back
    exactly is kept (:func:`write_toml`).
    """
    path = Path(path)
    if units not in UNIT_SCALE_TO_MM:
        raise InputError(f"{path}: unknown unit '{units}'; expected one of {', '.join(UNIT_SCALE_TO_MM)}")
    try:
        d = tomllib.loads(_load_text(path, "calibration TOML"))
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML ({e})") from None
    cams = []
    for key, sec in d.items():
        if key == "metadata" or not isinstance(sec, dict):
            continue
        where_ = f"{path}: camera [{key}]"
        for k in ("matrix", "rotation", "translation"):
            if k not in sec:
                raise InputError(f"{where_}: missing key '{k}'")
        if sec.get("fisheye", False):
            raise InputError(f"{where_}: fisheye calibrations are not supported")
        try:
            rvec = np.asarray(sec["rotation"], float)
            K = np.asarray(sec["matrix"], float)
            t = np.asarray(sec["translation"], float)
            dist = np.asarray(sec.get("distortions", [0.0] * 5), float).reshape(-1)
            size = np.asarray(sec.get("size", [np.nan, np.nan]), float)
        except (TypeError, ValueError, OverflowError) as e:
            raise InputError(f"{where_}: values must be numbers ({e})") from None
        if rvec.shape != (3,):
            raise InputError(
                f"{where_}: key 'rotation': expected a Rodrigues vector of 3 values, got shape {rvec.shape}"
            )
        if t.shape != (3,):
            raise InputError(f"{where_}: key 'translation': expected 3 values, got shape {t.shape}")
        if K.shape != (3, 3):
            raise InputError(f"{where_}: key 'matrix': expected a 3x3 matrix, got shape {K.shape}")
        if dist.size > 5:
            raise InputError(
                f"{where_}: key 'distortions': expected at most 5 values [k1,k2,p1,p2,k3], got {dist.size}"
            )
        if not np.all(np.isfinite(rvec)):
            raise InputError(f"{where_}: key 'rotation' has non-finite values ({rvec.tolist()})")
        meta = {
            "key": key,
            "n_dist": int(dist.size) if "distortions" in sec else None,
            "has_size": "size" in sec,
            "has_fisheye": "fisheye" in sec,
            "extra": {k: v for k, v in sec.items() if k not in TOML_CAMERA_KEYS},
        }
        try:
            cams.append(
                Camera(K, rodrigues_to_matrix(rvec), t, dist, size, str(sec.get("name", key)), rvec=rvec, meta=meta)
            )
        except InputError as e:
            raise InputError(f"{path}: [{key}] {e}") from None
    if not cams:
        raise InputError(
            f"{path}: no camera sections found (expected tables like [cam_01] with matrix, rotation, translation)"
        )
    md = d.get("metadata")
    return Rig(tuple(cams), units, {"metadata": md} if isinstance(md, dict) else {})


def _toml_key_ok(k: str) -> bool:
    return bool(k) and all(ch.isalnum() or ch in "_-" for ch in k)


def write_toml(rig: Rig, path, units: str = "m") -> None:
    """Write a :class:`Rig` as anipose / Pose2Sim TOML, translation in ``units`` (metres). Atomic.

    A rig read with :func:`read_toml` is written back exactly (same tables, keys and
    values; the Rodrigues vector of the file is kept while it still describes ``R``).
    """
    import tomli_w

    r = rig.in_units(units)
    doc = {}
    used = {"metadata"}
    for i, c in enumerate(r.cameras):
        key = c.meta.get("key") or c.name
        if not _toml_key_ok(key) or key in used:
            key = f"cam_{i:02d}"
            while key in used:
                key = key + "_"
        used.add(key)
        rvec = c.rvec if c.rvec is not None else matrix_to_rodrigues(c.R)
        needed = 1 + max([k for k in range(5) if c.dist[k] != 0], default=-1)
        sec = {"name": c.name}
        if c.meta.get("has_size", True) or not np.all(np.isnan(c.image_size)):
            sec["size"] = [float(x) for x in c.image_size]
        sec["matrix"] = [[float(x) for x in row] for row in c.K]
        if "n_dist" in c.meta:  # read from a TOML: as many values as the file had
            n_dist = None if c.meta["n_dist"] is None and needed == 0 else max(c.meta["n_dist"] or 0, needed)
        else:  # Pose2Sim style: 4 values unless k3 is used
            n_dist = 5 if needed == 5 else 4
        if n_dist is not None:
            sec["distortions"] = [float(x) for x in c.dist[:n_dist]]
        sec["rotation"] = [float(x) for x in rvec]
        sec["translation"] = [float(x) for x in c.t]
        if c.meta.get("has_fisheye", True):
            sec["fisheye"] = False
        sec.update(c.meta.get("extra", {}))
        doc[key] = sec
    if "metadata" in r.meta:
        doc["metadata"] = r.meta["metadata"]
    elif not any("key" in c.meta for c in r.cameras):  # not read from a TOML: Pose2Sim's default
        doc["metadata"] = {"adjusted": False, "error": 0.0}
    try:
        text = tomli_w.dumps(doc)
    except TypeError as e:
        raise InputError(f"{path}: cannot write the rig as TOML ({e})") from None
    atomic_write_bytes(path, text.encode("utf-8"))


def read_rig(path, subject: str | None = None, units: str | None = None) -> Rig:
    """Read a rig by extension: ``.toml`` (anipose/Pose2Sim, ``units`` default "m") or
    ``.json`` (Human3.6M, mm; ``subject`` default "S9")."""
    p = Path(path)
    if p.suffix.lower() == ".toml":
        return read_toml(p, units or "m")
    if p.suffix.lower() == ".json":
        if units not in (None, "mm"):
            raise InputError(f"{p}: Human3.6M camera JSON is in mm; cannot read it as '{units}'")
        return read_h36m_json(p, subject or "S9")
    raise InputError(f"{p}: unknown rig format '{p.suffix}'; expected .toml (anipose/Pose2Sim) or .json (Human3.6M)")
