"""Motion capture (CMU ASF/AMC, BVH) -> poses: joint maps, units, axes, floor, centring, resampling.

``import_mocap(sources, ...) -> Poses`` is what ``ppp import-mocap`` calls.  Per trial
(one AMC file, or one BVH file) it

1. runs forward kinematics (:mod:`.asf`, :mod:`.bvh`) for the source points the joint map
   names, and averages them into the target joints ``(F, J, 3)``;
2. converts the length unit to millimetres (ASF: from ``:units length``; BVH: ``units=``);
3. rotates the source's up axis (``+y`` for CMU and BVH) onto ``+z``: ``(x, y, z) ->
   (x, -z, y)``, a right-handed rotation of +90 degrees about x;
4. puts the feet on the floor: subtracts from z the minimum height of the floor joints
   (the ankles) over all source frames of the trial, so that minimum becomes 0 (frames whose
   lowest floor joint lies more than 10 robust standard deviations below the median of those
   per-frame minima are outliers and ignored: :func:`floor_offset`);
5. centres horizontally (unless ``center=False``): subtracts the median root (pelvis) x, y
   over all source frames of the trial;
6. resamples to ``fps``: when ``source_fps / fps`` is an integer ``s``, keeps every ``s``-th
   frame starting at frame 0 (``ceil(F / s)`` frames; exact source poses, bone lengths kept
   exactly); otherwise linearly interpolates joint positions at times ``k / fps``,
   ``k = 0 .. floor((F - 1) * fps / source_fps)``, and ``frame_index`` is the nearest source
   frame.

Trials are concatenated in order.  Every step is documented in ``data_specs/mocap.md``; joint
maps in ``data_specs/joint-map.md``.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from ..datafiles import builtin_json, builtin_names, read_user_json
from ..errors import InputError
from ..skeleton import BUILTIN_SKELETONS, Skeleton, load_skeleton
from ..types import WORLD_BOUND_MM, Poses, check_world_bound, validate_poses  # noqa: F401  (WORLD_BOUND_MM: documented bound)
from . import asf as _asf
from . import bvh as _bvh
from .store import provenance as make_provenance

# ----------------------------------------------------------------------------- units
UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "inch": 25.4, "cmu": 25.4 / 0.45}
"""Length units accepted by ``units=`` / ``--units``; ``cmu`` = 1/0.45 inch (the CMU unit)."""

FORMATS = ("auto", "asf", "bvh")
CMU_FPS = 120.0
"""AMC files do not store their frame rate; CMU records at 120 fps (override: ``source_fps``)."""
#: highest accepted output / source frame rate (mocap systems record at most a few hundred fps)
FPS_MAX = 1000.0
#: the most memory one trial's resampled joints may take
RESAMPLE_MAX_BYTES = 8 * 2**30
END_SITE = "End Site"
DEFAULT_MAPS = {"asf": "cmu-asf", "bvh": "cmu-bvh"}
PLAUSIBLE_FEMUR_MM = (250.0, 650.0)


def units_to_mm(unit: str) -> float:
    """Millimetres per one ``unit`` (mm, cm, m, inch, cmu)."""
    try:
        return UNITS_TO_MM[unit]
    except KeyError:
        raise InputError(f"units: unknown unit '{unit}'; expected one of {', '.join(UNITS_TO_MM)}") from None


def asf_units_to_mm(length_unit: float) -> float:
    """ASF ``:units length L``: lengths are in 1/L inch (CMU: L = 0.45), so mm = value * 25.4 / L."""
    return 25.4 / float(length_unit)


# ----------------------------------------------------------------------------- joint maps
@dataclass(frozen=True)
class SourceRef:
    """A point of the source skeleton.

    ``end``: ``None`` = the format's default (ASF bone -> its END point; BVH joint -> its
    ORIGIN); ``True`` = END point (ASF bone end / BVH End Site); ``False`` = START point
    (ASF: the bone's start = its parent's end; BVH: the joint origin).
    """

    name: str
    end: bool | None = None

    def label(self) -> str:
        if self.end is True:
            return f"{self.name}/{END_SITE}"
        if self.end is False:
            return f"{{joint: {self.name}, end: false}}"
        return self.name


@dataclass(frozen=True)
class JointMap:
    """Target joint -> source points (their mean).  See ``data_specs/joint-map.md``."""

    name: str
    joints: dict
    skeleton: str | None = None
    format: str | None = None
    units: str | None = None
    floor_joints: tuple[str, ...] | None = None
    description: str = ""
    source: str = ""


_META_KEYS = ("name", "description", "skeleton", "format", "units", "floor_joints", "joints")


def builtin_joint_maps() -> tuple[str, ...]:
    """Names of the joint maps shipped in ``ppp_toolkit/data/joint_maps``."""
    return builtin_names("joint_maps")


def load_joint_map(name_or_path) -> JointMap:
    """A built-in map by name (``cmu-asf``, ``cmu-bvh``) or a user's JSON file."""
    s = str(name_or_path)
    if s in builtin_joint_maps():
        return joint_map_from_dict(builtin_json("joint_maps", s), source=f"built-in joint map '{s}'", name=s)
    p = Path(s)
    if not p.is_file():
        raise InputError(f"joint map '{s}': not a built-in map ({', '.join(builtin_joint_maps())}) and no such file")
    jm = joint_map_from_dict(read_user_json(p, "joint map"), source=str(p), name=p.stem)
    sk = jm.skeleton
    if sk and sk not in BUILTIN_SKELETONS and not Path(sk).is_absolute() and (p.parent / sk).is_file():
        jm = replace(jm, skeleton=str(p.parent / sk))  # a relative skeleton path is relative to the map file
    return jm


def _ref(v, where: str) -> tuple[SourceRef, ...]:
    if isinstance(v, str):
        if not v.strip():
            raise InputError(f"{where}: empty source joint name")
        if v.endswith("/" + END_SITE):
            return (SourceRef(v[: -len(END_SITE) - 1], True),)
        return (SourceRef(v),)
    if isinstance(v, list):
        if not v:
            raise InputError(f"{where}: an empty list (a list means the mean of several source joints)")
        out = []
        for k, x in enumerate(v):
            if isinstance(x, list):
                raise InputError(f"{where}[{k}]: nested lists are not allowed")
            out.extend(_ref(x, f"{where}[{k}]"))
        return tuple(out)
    if isinstance(v, dict):
        if "mean" in v:
            extra = set(v) - {"mean"}
            if extra:
                raise InputError(f"{where}: unknown keys {sorted(extra)} next to 'mean'")
            if not isinstance(v["mean"], list):
                raise InputError(f"{where}: 'mean' must be a list of source joints")
            return _ref(v["mean"], where + ".mean")
        if "joint" not in v or not isinstance(v["joint"], str):
            raise InputError(f"{where}: an object needs 'joint' (a source joint name) or 'mean' (a list)")
        extra = set(v) - {"joint", "end"}
        if extra:
            raise InputError(f"{where}: unknown keys {sorted(extra)}; allowed: joint, end")
        end = v.get("end")
        if end is not None and not isinstance(end, bool):
            raise InputError(f"{where}: 'end' must be true or false, got {end!r}")
        return (SourceRef(v["joint"], end),)
    raise InputError(f"{where}: expected a source joint name, a list of names or an object, got {type(v).__name__}")


def joint_map_from_dict(d, source: str = "<dict>", name: str = "custom") -> JointMap:
    """Build a :class:`JointMap` from its JSON form (flat ``{target: source}`` or with ``joints``)."""
    if not isinstance(d, dict):
        raise InputError(f"{source}: a joint map must be a JSON object, got {type(d).__name__}")
    if "joints" in d:
        if not isinstance(d["joints"], dict):
            raise InputError(f"{source}: key 'joints' must be an object {{target joint: source joint}}")
        unknown = sorted(set(d) - set(_META_KEYS))
        if unknown:
            raise InputError(f"{source}: unknown keys {unknown}; allowed: {', '.join(_META_KEYS)}")
        pairs = d["joints"]
    else:
        pairs = {k: v for k, v in d.items() if k not in _META_KEYS}
    if not pairs:
        raise InputError(f"{source}: the joint map maps no joints")
    joints = {str(t): _ref(v, f"{source}: joint '{t}'") for t, v in pairs.items()}
    fmt = d.get("format")
    if fmt is not None and fmt not in ("asf", "bvh"):
        raise InputError(f"{source}: key 'format' must be 'asf' or 'bvh', got {fmt!r}")
    units = d.get("units")
    if units is not None:
        if not isinstance(units, str) or units not in UNITS_TO_MM:
            raise InputError(f"{source}: key 'units' must be one of {', '.join(UNITS_TO_MM)}, got {units!r}")
    sk = d.get("skeleton")
    if sk is not None and not isinstance(sk, str):
        raise InputError(f"{source}: key 'skeleton' must be a skeleton name or a path, got {type(sk).__name__}")
    floor = d.get("floor_joints")
    if floor is not None:
        if not isinstance(floor, list) or not floor or not all(isinstance(x, str) for x in floor):
            raise InputError(f"{source}: key 'floor_joints' must be a non-empty list of target joint names")
        floor = tuple(floor)
    return JointMap(str(d.get("name", name)), joints, sk, fmt, units, floor, str(d.get("description", "")), source)


def check_map_targets(jmap: JointMap, skeleton: Skeleton) -> None:
    """Every target name must be a skeleton joint, and every skeleton joint must be mapped."""
    valid = skeleton.joint_names
    unknown = [t for t in jmap.joints if t not in valid]
    if unknown:
        raise InputError(
            f"{jmap.source}: target joint '{unknown[0]}' is not in skeleton '{skeleton.name}'; "
            f"valid target joints: {', '.join(valid)}"
        )
    missing = [t for t in valid if t not in jmap.joints]
    if missing:
        raise InputError(f"{jmap.source}: skeleton '{skeleton.name}' joints not mapped: {', '.join(missing)}")
    if jmap.floor_joints:
        bad = [t for t in jmap.floor_joints if t not in valid]
        if bad:
            raise InputError(
                f"{jmap.source}: floor joint '{bad[0]}' is not in skeleton '{skeleton.name}'; valid: {', '.join(valid)}"
            )


def _resolve_asf(ref: SourceRef, sk: _asf.AsfSkeleton) -> str:
    if ref.name == "root":
        return "root"
    if ref.name not in sk.bones:
        raise KeyError(ref.name)
    if ref.end is False:
        return sk.bones[ref.name].parent
    return ref.name


def _resolve_bvh(ref: SourceRef, b: _bvh.Bvh) -> str:
    name = f"{ref.name}/{END_SITE}" if ref.end is True else ref.name
    if name not in b.point_names:
        raise KeyError(name)
    return name


def resolve_sources(jmap: JointMap, skeleton: Skeleton, fmt: str, src, src_path) -> list[list[str]]:
    """Per target joint (skeleton order), the source point names FK must compute."""
    if fmt == "asf":
        valid = ("root",) + src.bone_names
        what = f"{Path(src.path).name} (ASF bones; a bone means its END point, 'root' the root position)"
        fn = _resolve_asf
    else:
        valid = src.point_names
        what = f"{Path(src.path).name} (BVH joints = their origins; End Sites as '<joint>/End Site')"
        fn = _resolve_bvh
    out = []
    for t in skeleton.joint_names:
        pts = []
        for ref in jmap.joints[t]:
            try:
                pts.append(fn(ref, src))
            except KeyError:
                raise InputError(
                    f"{jmap.source}: target '{t}' -> source '{ref.label()}' is not a joint of "
                    f"{src_path}; valid source names in {what}: {', '.join(valid)}"
                ) from None
        out.append(pts)
    return out


# ----------------------------------------------------------------------------- geometry
def to_z_up(x: np.ndarray, up: str = "y") -> np.ndarray:
    """Rotate ``(..., 3)`` so the source ``up`` axis becomes +z (right-handed, det +1).

    ``up='y'``: ``(x, y, z) -> (x, -z, y)`` (+90 degrees about x); ``up='z'``: unchanged.
    """
    if up == "z":
        return x.copy()
    if up != "y":
        raise InputError(f"source up axis must be 'y' or 'z', got '{up}'")
    return np.stack([x[..., 0], -x[..., 2], x[..., 1]], axis=-1)


#: a frame whose lowest floor joint is more than this many robust standard deviations
#: (1.4826 x MAD of the per-frame lowest heights) below their median is an outlier for the floor
FLOOR_OUTLIER_SIGMAS = 10.0


def floor_offset(joints: np.ndarray, floor_idx) -> float:
    """Floor height: the minimum z of the floor joints over all frames, ignoring frames whose
    lowest floor joint is an outlier (more than :data:`FLOOR_OUTLIER_SIGMAS` robust standard
    deviations below the median of the per-frame lowest heights), so that one bad frame does
    not lift or sink every other.  ``joints (F, J, 3)`` -> scalar (same unit)."""
    return floor_from_lows(floor_lows(joints, floor_idx))


def floor_lows(joints: np.ndarray, floor_idx) -> np.ndarray:
    """Per frame, the lowest z of the floor joints ``(F,)`` (NaN where none is finite): what
    :func:`floor_offset` needs of each frame (a streamed import keeps only these)."""
    z = joints[:, list(floor_idx), 2]
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # frames without a finite floor joint
            return np.nanmin(z, axis=1)  # (F,)


def floor_from_lows(lows: np.ndarray) -> float:
    """:func:`floor_offset` from the per-frame lowest heights ``(F,)`` of :func:`floor_lows`."""
    return floor_from_low_blocks(lambda: iter([lows]))


def floor_from_low_blocks(blocks) -> float:
    """:func:`floor_from_lows` of the lowest heights given a block at a time
    (:data:`ppp_toolkit.spill.Blocks`; a long trial's, kept in a file): the finite ones'
    median and MAD by :func:`ppp_toolkit.spill.median` (``np.median``'s, bit for bit), then the
    lowest not more than :data:`FLOOR_OUTLIER_SIGMAS` robust deviations below the median."""
    from .. import spill

    low = spill.filtered(blocks, np.isfinite)
    if not any(len(x) for x in low()):
        return float("nan")  # all NaN: the caller's error path
    med = spill.median(low)
    sigma = 1.4826 * spill.median(spill.transformed(low, lambda x: np.abs(x - med)))
    bound = med - FLOOR_OUTLIER_SIGMAS * sigma
    return float(min(float(x[x >= bound].min()) for x in low() if (x >= bound).any()))


def center_offset(joints: np.ndarray, root: int) -> np.ndarray:
    """Median horizontal (x, y) position of the root joint over all frames -> ``(2,)``
    (a median: one bad frame does not move the others)."""
    return np.nanmedian(joints[:, root, :2], axis=0)


def joints_from_points(pos: dict, pts: list, sk: Skeleton, scale: float, source_up: str) -> np.ndarray:
    """Target joints ``(F, J, 3)`` mm, z-up, from the FK points ``pos {name: (F, 3)}`` (source
    units) and the joint map's source points per target joint ``pts`` (their mean)."""
    F = len(next(iter(pos.values())))
    J = np.empty((F, sk.n_joints, 3))
    for j, ps in enumerate(pts):
        J[:, j] = pos[ps[0]] if len(ps) == 1 else np.mean([pos[p] for p in ps], axis=0)
    return to_z_up(J * scale, source_up)


def check_plausible(joints: np.ndarray, where, names, source_frames=None) -> None:
    """Refuse source joint positions ``(F, J, 3)`` mm farther than :data:`WORLD_BOUND_MM` from the
    mocap origin (a corrupt channel), naming the file, the frame and the joint."""
    try:
        check_world_bound(where, "motion", joints, names)
    except InputError as e:
        raise InputError(str(e).replace("see data_specs/poses.md", "see data_specs/mocap.md")) from None


def resample(joints: np.ndarray, source_fps: float, fps: float):
    """Resample ``joints (F, J, 3)`` from ``source_fps`` to ``fps`` (the rule of the module docstring).

    Returns ``(joints_out (F', J, 3), frame_index (F',) int64, rule str)``.
    """
    if not (fps > 0 and source_fps > 0):
        raise InputError(f"fps must be > 0 (got fps={fps}, source fps={source_fps})")
    F = joints.shape[0]
    r = source_fps / fps
    step = round(r)
    if step >= 1 and abs(r - step) < 1e-6:
        idx = np.arange(0, F, step, dtype=np.int64)
        rule = "all frames" if step == 1 else f"every {step}th frame from frame 0"
        return joints[idx], idx, rule
    n = int(math.floor((F - 1) / r + 1e-9)) + 1
    u = np.arange(n) * r
    i0 = np.minimum(np.floor(u).astype(np.int64), F - 1)
    i1 = np.minimum(i0 + 1, F - 1)
    w = (u - i0)[:, None, None]
    out = (1.0 - w) * joints[i0] + w * joints[i1]
    return out, np.minimum(np.rint(u).astype(np.int64), F - 1), f"linear interpolation at k/{fps:g} s"


# ----------------------------------------------------------------------------- discovery
@dataclass
class Trial:
    """One motion to import: an AMC with its ASF, or a BVH file."""

    format: str
    motion: Path
    skeleton_file: Path | None
    subject: str
    action: str

    @property
    def files(self) -> list[Path]:
        return [p for p in (self.skeleton_file, self.motion) if p is not None]


def _ext(p: Path) -> str:
    return p.suffix.lower()


def _bvh_subject(p: Path) -> str:
    return p.stem.split("_", 1)[0] if "_" in p.stem else p.stem


def _is_asf_skeleton(p: Path) -> bool:
    if _ext(p) == ".asf":
        return True
    if _ext(p) == ".amc":
        return False
    with open(p, "rb") as f:
        return b":bonedata" in f.read(1 << 16).lower()


def _scan_folder(p: Path, fmt: str, depth: int = 0) -> list[Trial]:
    files = sorted(x for x in p.iterdir() if x.is_file())
    asfs = [f for f in files if _ext(f) == ".asf"] if fmt in ("auto", "asf") else []
    amcs = [f for f in files if _ext(f) == ".amc"] if fmt in ("auto", "asf") else []
    bvhs = [f for f in files if _ext(f) == ".bvh"] if fmt in ("auto", "bvh") else []
    trials: list[Trial] = []
    if asfs or amcs:
        if len(asfs) != 1:
            raise InputError(
                f"{p}: a subject folder must hold exactly one .asf skeleton, found {len(asfs)}"
                + (
                    f" ({', '.join(a.name for a in asfs)}); pass the .asf and its .amc files explicitly"
                    if asfs
                    else " next to its .amc files"
                )
            )
        if not amcs:
            raise InputError(f"{p}: folder holds {asfs[0].name} but no .amc trials")
        trials += [Trial("asf", a, asfs[0], p.name, a.stem) for a in amcs]
    trials += [Trial("bvh", b, None, _bvh_subject(b), b.stem) for b in bvhs]
    if not trials and depth == 0:
        for sub in sorted(x for x in p.iterdir() if x.is_dir()):
            trials += _scan_folder(sub, fmt, 1)
    if not trials and depth == 0:
        kinds = {"auto": ".asf/.amc or .bvh", "asf": ".asf/.amc", "bvh": ".bvh"}[fmt]
        raise InputError(f"{p}: folder holds no {kinds} files (nor do its subfolders)")
    return trials


def find_trials(sources, fmt: str = "auto", subject: str | None = None) -> list[Trial]:
    """Turn SRC arguments (folders, .asf + .amc files, .bvh files) into trials, in order.

    A folder holds one ``.asf`` and its ``.amc`` trials (subject = folder name) and/or ``.bvh``
    files, or (one level down) subfolders that do.  Explicit ``.amc`` files pair with the last
    ``.asf`` given before them (or the first one given, if none came before); subject = the
    ``.asf`` file's stem.  BVH subject = the file stem up to the first ``_`` (``131_01`` ->
    ``131``).  ``subject`` overrides all.  ``fmt``: 'auto' (by extension), 'asf' or 'bvh'.
    """
    if fmt not in FORMATS:
        raise InputError(f"format must be one of {', '.join(FORMATS)}, got '{fmt}'")
    sources = [Path(s) for s in sources]
    if not sources:
        raise InputError("no mocap sources given")
    trials: list[Trial] = []
    pending_amc: list[tuple[int, Path]] = []
    first_asf: Path | None = None
    cur_asf: Path | None = None
    n_explicit_amc = 0
    for p in sources:
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        if p.is_dir():
            trials += _scan_folder(p, fmt)
            continue
        e = _ext(p)
        kind = fmt
        if fmt == "auto":
            if e in (".asf", ".amc"):
                kind = "asf"
            elif e == ".bvh":
                kind = "bvh"
            else:
                raise InputError(
                    f"{p}: unknown mocap file type '{e or '(none)'}'; expected .asf, .amc or .bvh "
                    "(or pass --format asf|bvh)"
                )
        if kind == "bvh":
            trials.append(Trial("bvh", p, None, _bvh_subject(p), p.stem))
        elif _is_asf_skeleton(p):
            cur_asf = p
            first_asf = first_asf or p
        elif cur_asf is None:
            n_explicit_amc += 1
            pending_amc.append((len(trials), p))
            trials.append(None)  # placeholder, filled once an .asf is seen
        else:
            n_explicit_amc += 1
            trials.append(Trial("asf", p, cur_asf, cur_asf.stem, p.stem))
    for k, a in pending_amc:
        if first_asf is None:
            raise InputError(f"{a}: an .amc motion needs its .asf skeleton; pass the .asf too (or the folder)")
        trials[k] = Trial("asf", a, first_asf, first_asf.stem, a.stem)
    if first_asf is not None and not n_explicit_amc:
        raise InputError(f"{first_asf}: an .asf skeleton was given without any .amc motion")
    seen, out = set(), []
    for t in trials:
        key = t.motion.resolve()
        if key in seen:
            continue
        seen.add(key)
        if subject is not None:
            t.subject = subject
        out.append(t)
    return out


# ----------------------------------------------------------------------------- import
@dataclass
class MocapParams:
    """Every knob of :func:`import_mocap`, written into the output's provenance."""

    format: str = "auto"
    joint_map: str | None = None
    units: str | None = None
    fps: float = 30.0
    source_fps: float | None = None
    skeleton: str | None = None
    subject: str | None = None
    center: bool = True
    source_up: str = "y"


def _pick_skeleton(params: MocapParams, maps: list[JointMap]) -> Skeleton:
    stated = {m.skeleton for m in maps if m.skeleton}
    if params.skeleton is not None:
        for m in maps:
            if m.skeleton and m.skeleton != params.skeleton:
                raise InputError(
                    f"{m.source}: the joint map targets skeleton '{m.skeleton}' but --skeleton is '{params.skeleton}'"
                )
        return load_skeleton(params.skeleton)
    if len(stated) > 1:
        raise InputError(f"joint maps target different skeletons: {', '.join(sorted(stated))}")
    return load_skeleton(stated.pop() if stated else "h36m17")


def _floor_joints(sk: Skeleton, jmap: JointMap) -> list[int]:
    if jmap.floor_joints:
        return [sk.index(n) for n in jmap.floor_joints]
    ankles = [i for i, n in enumerate(sk.joint_names) if "ankle" in n.lower()]
    return ankles or list(range(sk.n_joints))


def limb_lengths(poses: Poses) -> dict[str, dict[str, float]]:
    """Median femur (hip->knee) and tibia (knee->ankle) lengths in mm per subject.

    Keys ``femur_r, femur_l, tibia_r, tibia_l`` (only those whose joints ``r_hip`` ... exist).
    """
    names = poses.skeleton.joint_names
    subj = poses.labels("subject")
    out: dict[str, dict[str, float]] = {}
    for s in dict.fromkeys(subj.tolist()):
        m = subj == s
        d = {}
        for limb, (a, b) in (("femur", ("hip", "knee")), ("tibia", ("knee", "ankle"))):
            for side in ("r", "l"):
                ja, jb = f"{side}_{a}", f"{side}_{b}"
                if ja in names and jb in names:
                    v = poses.joints3d[m, names.index(jb)] - poses.joints3d[m, names.index(ja)]
                    d[f"{limb}_{side}"] = float(np.nanmedian(np.linalg.norm(v, axis=-1)))
        out[s] = d
    return out


def _load(trial: Trial, cache: dict) -> tuple:
    if trial.format == "asf":
        key = trial.skeleton_file.resolve()
        if key not in cache:
            cache[key] = _asf.read_asf(trial.skeleton_file)
        sk = cache[key]
        return sk, _asf.read_amc(trial.motion, sk)
    return (_bvh.read_bvh(trial.motion),)


def _setup(sources, format, joint_map, units, fps, source_fps, skeleton, subject, center, source_up):
    """Validate the options, find the trials, load the joint maps and the target skeleton
    (before any heavy work) -> ``(params, trials, maps {format: JointMap}, skeleton)``."""
    params = MocapParams(
        format,
        None if isinstance(joint_map, JointMap) else joint_map,
        units,
        float(fps),
        source_fps,
        skeleton,
        subject,
        bool(center),
        source_up,
    )
    if not fps > 0:
        raise InputError(f"--fps must be > 0, got {fps}")
    if not fps <= FPS_MAX:
        per_s = fps * 17 * 3 * 8 / 2**30
        raise InputError(
            f"--fps: expected a value in (0, {FPS_MAX:g}] frames per second, got {fps:g} "
            f"(that would need {per_s:.3g} GiB per second of motion for 17 joints)"
        )
    if source_fps is not None and not (0 < source_fps <= FPS_MAX):
        raise InputError(f"--source-fps: expected a value in (0, {FPS_MAX:g}] frames per second, got {source_fps:g}")
    if units is not None:
        units_to_mm(units)
    if source_up not in ("y", "z"):
        raise InputError(f"source up axis must be 'y' or 'z', got '{source_up}'")
    trials = find_trials(sources, format, subject)
    maps: dict[str, JointMap] = {}
    user_map = joint_map if isinstance(joint_map, JointMap) else (load_joint_map(joint_map) if joint_map else None)
    for t in trials:
        if t.format not in maps:
            m = user_map or load_joint_map(DEFAULT_MAPS[t.format])
            if m.format is not None and m.format != t.format:
                raise InputError(
                    f"{m.source}: joint map is for {m.format.upper()} files but {t.motion} is {t.format.upper()}"
                )
            maps[t.format] = m
    sk = _pick_skeleton(params, list(maps.values()))
    for m in maps.values():
        check_map_targets(m, sk)
    # check every unit before any heavy work
    for t in trials:
        if t.format == "bvh" and units is None and maps["bvh"].units is None:
            raise InputError(
                f"{t.motion}: BVH files declare no length unit; pass --units "
                f"({', '.join(UNITS_TO_MM)}; CMU BVH files use cmu)"
            )
    return params, trials, maps, sk


def _femur_warning(motion, fem: float, unit_desc: str) -> list[str]:
    """The import's unit check: a warning when a trial's median femur ``fem`` (mm) is not an adult's."""
    lo, hi = PLAUSIBLE_FEMUR_MM
    if lo <= fem <= hi:
        return []
    return [
        f"{motion}: median femur {fem:.0f} mm is implausible for an adult "
        f"(expected {lo:.0f}-{hi:.0f} mm); check --units (source unit: {unit_desc})"
    ]


def _import_record(trials, maps, center, records, warnings, params) -> tuple[dict, dict]:
    """The imported poses' ``meta`` and provenance (the in-memory and the streamed import)."""
    files = list(dict.fromkeys(p for t in trials for p in t.files))
    meta = {
        "source": "mocap",
        "units": "mm",
        "up": "z",
        "joint_maps": {k: {"name": m.name, "source": m.source} for k, m in maps.items()},
        "center": bool(center),
        "trials": records,
        "warnings": warnings,
    }
    return meta, make_provenance(inputs=files, params={k: v for k, v in vars(params).items()})


def import_mocap(
    sources,
    *,
    format: str = "auto",
    joint_map: str | JointMap | None = None,
    units: str | None = None,
    fps: float = 30.0,
    source_fps: float | None = None,
    skeleton: str | None = None,
    subject: str | None = None,
    center: bool = True,
    source_up: str = "y",
    progress: Callable[[int, int, str], None] | None = None,
) -> Poses:
    """Import mocap trials into one :class:`~ppp_toolkit.types.Poses` (mm, z-up).

    Parameters
    ----------
    sources : folders / files (see :func:`find_trials`).
    format : 'auto' | 'asf' | 'bvh'.
    joint_map : built-in name, JSON path or :class:`JointMap`; ``None`` = ``cmu-asf`` for ASF
        trials and ``cmu-bvh`` for BVH trials.
    units : source length unit (mm, cm, m, inch, cmu).  ASF: ``None`` = from ``:units length``
        (a value overrides the file).  BVH: ``None`` = the joint map's ``units`` (``cmu`` for the
        built-in ``cmu-bvh``); required when the map states none.
    fps : output rate; source_fps : source rate (ASF default 120, BVH default 1/Frame Time).
    skeleton : target skeleton (name or JSON path); ``None`` = the map's, else ``h36m17``.
    subject : overrides every trial's subject id.
    center : subtract the mean pelvis x, y of each trial.
    source_up : the source's up axis ('y' for CMU and BVH; 'z' = already z-up).
    progress : called as ``progress(done, total, action)`` after each trial.

    Returns ``Poses`` with ``joints3d (F, J, 3)`` mm, ``fps``, ``subject``/``action``
    ``(F,)`` str, ``frame_index (F,)`` (0-based source frame of each output frame), ``meta``
    (per-trial record under ``meta['trials']``) and ``provenance``.
    """
    params, trials, maps, sk = _setup(
        sources, format, joint_map, units, fps, source_fps, skeleton, subject, center, source_up
    )
    cache: dict = {}
    chunks, subj, act, fidx, records, warnings = [], [], [], [], [], []
    root = sk.root
    for n, t in enumerate(trials):
        jmap = maps[t.format]
        loaded = _load(t, cache)
        src = loaded[0]
        pts = resolve_sources(jmap, sk, t.format, src, t.skeleton_file if t.format == "asf" else t.motion)
        needed = list(dict.fromkeys(p for ps in pts for p in ps))
        if t.format == "asf":
            motion = loaded[1]
            if motion.n_frames == 0:
                raise InputError(f"{t.motion}: no frames")
            pos = _asf.forward_kinematics(src, motion, needed)
            if units is None:
                scale, unit_desc = asf_units_to_mm(src.length_unit), f"1/{src.length_unit:g} inch (ASF :units length)"
            else:
                scale, unit_desc = units_to_mm(units), f"{units} (--units)"
            sfps = float(source_fps) if source_fps else CMU_FPS
            F = motion.n_frames
        else:
            if src.n_frames == 0:
                raise InputError(f"{t.motion}: no frames")
            pos = _bvh.forward_kinematics(src, needed)
            u = units or jmap.units
            scale = units_to_mm(u)
            unit_desc = f"{u} ({'--units' if units else 'joint map ' + jmap.name})"
            sfps = float(source_fps) if source_fps else src.fps
            F = src.n_frames
        J = joints_from_points(pos, pts, sk, scale, source_up)
        check_plausible(J, t.motion, sk.joint_names)
        n_out = int(F * fps / sfps) + 1
        if n_out * sk.n_joints * 3 * 8 > RESAMPLE_MAX_BYTES:
            raise InputError(
                f"{t.motion}: resampling {F} frames at {sfps:g} fps to {fps:g} fps gives {n_out} frames, "
                f"{n_out * sk.n_joints * 24 / 2**30:.3g} GiB (limit {RESAMPLE_MAX_BYTES / 2**30:g} GiB); use a lower --fps"
            )
        fl = floor_offset(J, _floor_joints(sk, jmap))
        J[..., 2] -= fl
        c = center_offset(J, root) if center else np.zeros(2)
        J[..., :2] -= c
        out, idx, rule = resample(J, sfps, fps)
        chunks.append(out)
        fidx.append(idx)
        subj += [t.subject] * len(idx)
        act += [t.action] * len(idx)
        rec = {
            "action": t.action,
            "subject": t.subject,
            "format": t.format,
            "files": [str(p) for p in t.files],
            "joint_map": jmap.name,
            "units": unit_desc,
            "mm_per_unit": scale,
            "source_fps": sfps,
            "fps": float(fps),
            "n_frames_in": int(F),
            "n_frames_out": int(len(idx)),
            "resampling": rule,
            "floor_offset_mm": fl,
            "center_offset_mm": [float(c[0]), float(c[1])],
        }
        records.append(rec)
        if "r_hip" in sk.joint_names and "r_knee" in sk.joint_names:
            fem = float(np.median(np.linalg.norm(J[:, sk.index("r_knee")] - J[:, sk.index("r_hip")], axis=-1)))
            warnings += _femur_warning(t.motion, fem, unit_desc)
        if progress is not None:
            progress(n + 1, len(trials), t.action)
    meta, prov = _import_record(trials, maps, center, records, warnings, params)
    return Poses(
        np.concatenate(chunks, axis=0),
        sk,
        float(fps),
        np.array(subj),
        np.array(act),
        np.concatenate(fidx).astype(np.int64),
        {},
        meta,
        prov,
    )


# ----------------------------------------------------------------------------- streamed import
#: output frames written per piece by :func:`import_mocap_h5`
WRITE_BLOCK_FRAMES = 65536


@dataclass
class MocapImport:
    """What :func:`import_mocap_h5` wrote (the output itself stays on disk): the output's
    ``meta`` and ``provenance``, its frame count, ``fps``, skeleton, and the per-subject median
    limb lengths of :func:`limb_lengths` (computed from the written frames)."""

    path: str
    n_frames: int
    fps: float
    skeleton: Skeleton
    meta: dict
    provenance: dict
    limbs: dict


def _trial_blocks(
    t: Trial, cache: dict, jmap: JointMap, sk: Skeleton, units, source_fps, source_up, block_bytes, on_bytes=None
):
    """``(info, blocks)`` of one trial: ``info`` = (scale, unit_desc, source fps), ``blocks`` an
    iterator of its target joints ``(F_b, J, 3)`` mm z-up, a block of frames at a time
    (:func:`~ppp_toolkit.io.asf.iter_amc`, :func:`~ppp_toolkit.io.bvh.iter_bvh`)."""
    if t.format == "asf":
        key = t.skeleton_file.resolve()
        if key not in cache:
            cache[key] = _asf.read_asf(t.skeleton_file)
        src = cache[key]
        pts = resolve_sources(jmap, sk, "asf", src, t.skeleton_file)
        if units is None:
            scale, unit_desc = asf_units_to_mm(src.length_unit), f"1/{src.length_unit:g} inch (ASF :units length)"
        else:
            scale, unit_desc = units_to_mm(units), f"{units} (--units)"
        sfps = float(source_fps) if source_fps else CMU_FPS
        motions = _asf.iter_amc(t.motion, src, block_bytes, on_bytes)
        fk = lambda m, needed: _asf.forward_kinematics(src, m, needed)
    else:
        blocks_ = _bvh.iter_bvh(t.motion, block_bytes, on_bytes)
        src = next(blocks_, None)
        if src is None:
            raise InputError(f"{t.motion}: no frames")
        pts = resolve_sources(jmap, sk, "bvh", src, t.motion)
        u = units or jmap.units
        scale = units_to_mm(u)
        unit_desc = f"{u} ({'--units' if units else 'joint map ' + jmap.name})"
        sfps = float(source_fps) if source_fps else src.fps
        motions = itertools.chain([src], blocks_)
        fk = lambda m, needed: _bvh.forward_kinematics(m, needed)
    needed = list(dict.fromkeys(p for ps in pts for p in ps))

    def blocks():
        for m in motions:
            yield joints_from_points(fk(m, needed), pts, sk, scale, source_up)

    return (scale, unit_desc, sfps), blocks()


def _check_plausible_at(J: np.ndarray, frame0: int, where, names) -> None:
    """:func:`check_plausible` on a block whose first frame is the trial's ``frame0``."""
    try:
        check_plausible(J, where, names)
    except InputError as e:
        import re

        msg = re.sub(r"frame (\d+)", lambda m: f"frame {int(m.group(1)) + frame0}", str(e), count=1)
        raise InputError(msg) from None


def _resample_plan(F: int, source_fps: float, fps: float):
    """The resampling rule of :func:`resample` for ``F`` source frames, without the frames:
    ``(step or None, n_out, rule)``; ``step``: every ``step``-th frame; None: interpolation."""
    if not (fps > 0 and source_fps > 0):
        raise InputError(f"fps must be > 0 (got fps={fps}, source fps={source_fps})")
    r = source_fps / fps
    step = round(r)
    if step >= 1 and abs(r - step) < 1e-6:
        return step, -(-F // step), "all frames" if step == 1 else f"every {step}th frame from frame 0"
    n = int(math.floor((F - 1) / r + 1e-9)) + 1
    return None, n, f"linear interpolation at k/{fps:g} s"


def import_mocap_h5(
    sources,
    out,
    *,
    format: str = "auto",
    joint_map: str | JointMap | None = None,
    units: str | None = None,
    fps: float = 30.0,
    source_fps: float | None = None,
    skeleton: str | None = None,
    subject: str | None = None,
    center: bool = True,
    source_up: str = "y",
    progress: Callable[[int, int, str], None] | None = None,
    block_bytes: int = _asf.AMC_BLOCK_BYTES,
    compress: bool | None = None,
    progress_frames: Callable[[int, int, int, str], None] | None = None,
) -> MocapImport:
    """:func:`import_mocap` written straight into a chunked ``.h5`` poses file ``out``, in
    bounded memory: the AMC text is parsed a block of frames at a time (``block_bytes``), and
    the output is written atomically (nothing at ``out`` on an error or Ctrl-C).  The file
    holds the same arrays, labels and ``meta`` as ``write_poses(out, import_mocap(...))``, bit
    for bit.

    Two passes per trial, since the floor and the centre are medians over all its frames:
    the first runs the forward kinematics block by block, keeps per source frame the lowest
    floor-joint height and the root's x, y (24 bytes a frame), and spills the source frames
    the resampling needs (every ``s``-th, or all of them for interpolation) to a temporary
    file beside ``out``; the second subtracts the offsets, resamples and writes.  A trial of
    more than :data:`ppp_toolkit.spill.COLLECT_MAX` source frames keeps those values in a
    temporary file too, and so do the limb lengths of a subject's output frames (their medians
    exact: :mod:`ppp_toolkit.spill`): the memory held does not grow with the frames.
    ``progress(done, total, action)``: trials done (first pass) out of all trials;
    ``progress_frames(source_frames_done, bytes_done, bytes_total, action)`` after each block
    (bytes of the motion files: a rate and an ETA for one long trial too).
    """
    import tempfile

    from ..spill import FrameValues, median, nanmedian
    from ..stream import ChunkedH5Writer
    from .formats import skeleton_entry

    params, trials, maps, sk = _setup(
        sources, format, joint_map, units, fps, source_fps, skeleton, subject, center, source_up
    )
    out = Path(out)
    cache: dict = {}
    root = sk.root
    names = sk.joint_names
    row_bytes = sk.n_joints * 3 * 8
    plans, records, warnings = [], [], []
    spill_dir = out.parent if out.parent.is_dir() else None
    sizes = [t.motion.stat().st_size for t in trials]
    bytes_total, bytes_before, frames_done = sum(sizes), 0, 0
    with tempfile.TemporaryFile(prefix=f".{out.name}.", suffix=".spill", dir=spill_dir) as spill:
        for n, t in enumerate(trials):
            jmap = maps[t.format]
            floor_idx = _floor_joints(sk, jmap)
            on_bytes = None
            if progress_frames is not None:
                on_bytes = lambda b, t=t, base=bytes_before: progress_frames(
                    frames_done, base + b, bytes_total, t.action
                )
            (scale, unit_desc, sfps), blocks = _trial_blocks(
                t, cache, jmap, sk, units, source_fps, source_up, block_bytes, on_bytes
            )
            step = _resample_plan(1, sfps, fps)[0]  # the kept frames depend on the rule only
            # per source frame for the trial's medians: in memory up to spill.COLLECT_MAX frames, then in a file
            lows, roots, fems = (FrameValues(w, spill_dir) for w in (1, 2, 1))
            F = 0
            base = spill.tell()
            for J in blocks:
                _check_plausible_at(J, F, t.motion, names)
                lows.append(floor_lows(J, floor_idx))
                roots.append(J[:, root, :2])
                if "r_hip" in names and "r_knee" in names:
                    fems.append(np.linalg.norm(J[:, sk.index("r_knee")] - J[:, sk.index("r_hip")], axis=-1))
                keep = J if step is None else J[(-F) % step :: step]
                spill.write(np.ascontiguousarray(keep).tobytes())
                F += len(J)
                frames_done += len(J)
            if F == 0:
                raise InputError(f"{t.motion}: no frames")
            step, n_out, rule = _resample_plan(F, sfps, fps)
            fl = floor_from_low_blocks(lows.column())
            if not center:
                c = np.zeros(2)
            elif roots.spilled:
                c = np.array([nanmedian(roots.column(0)), nanmedian(roots.column(1))])
            else:
                c = np.nanmedian(roots.array(), axis=0)
            lows.close()
            roots.close()
            plans.append((t, base, F, sfps, step, n_out, fl, c))
            records.append(
                {
                    "action": t.action,
                    "subject": t.subject,
                    "format": t.format,
                    "files": [str(p) for p in t.files],
                    "joint_map": jmap.name,
                    "units": unit_desc,
                    "mm_per_unit": scale,
                    "source_fps": sfps,
                    "fps": float(fps),
                    "n_frames_in": int(F),
                    "n_frames_out": int(n_out),
                    "resampling": rule,
                    "floor_offset_mm": fl,
                    "center_offset_mm": [float(c[0]), float(c[1])],
                }
            )
            if fems.n:
                # the median femur before the offsets are subtracted (the in-memory import takes it after:
                # the same to ~1e-13 mm; it only decides this warning, printed to 1 mm)
                warnings += _femur_warning(t.motion, median(fems.column()), unit_desc)
            fems.close()
            bytes_before += sizes[n]
            if progress is not None:
                progress(n + 1, len(trials), t.action)
        meta, prov = _import_record(trials, maps, center, records, warnings, params)
        total = sum(p[5] for p in plans)
        limb_pairs = [
            (f"{limb}_{side}", names.index(f"{side}_{a}"), names.index(f"{side}_{b}"))
            for limb, (a, b) in (("femur", ("hip", "knee")), ("tibia", ("knee", "ankle")))
            for side in ("r", "l")
            if f"{side}_{a}" in names and f"{side}_{b}" in names
        ]
        lengths: dict[str, FrameValues] = {}  # subject -> per output frame, the limbs' lengths
        with ChunkedH5Writer(out, compress=compress) as w:
            w.create("joints3d", (total, sk.n_joints, 3), np.float64)
            w.create("subject", (total,), np.dtype("U1"))
            w.create("action", (total,), np.dtype("U1"))
            w.create("frame_index", (total,), np.int64)
            w.put("units", "mm")
            w.put("skeleton", skeleton_entry(sk))
            w.put("joint_names", np.array(names))
            w.put("fps", np.float64(fps))
            w.put("meta", meta)
            w.put("provenance", prov)
            at = 0
            for t, base, F, sfps, step, n_out, fl, c in plans:
                per = lengths.setdefault(t.subject, FrameValues(max(1, len(limb_pairs)), spill_dir))
                for k0 in range(0, n_out, WRITE_BLOCK_FRAMES):
                    k1 = min(n_out, k0 + WRITE_BLOCK_FRAMES)
                    if step is not None:  # the spilled rows are the output frames
                        J = _read_rows(spill, base, k0, k1, row_bytes, sk.n_joints)
                        J[..., 2] -= fl
                        J[..., :2] -= c
                        block = J
                        idx = np.arange(k0 * step, k1 * step, step, dtype=np.int64)[: k1 - k0]
                    else:  # interpolation between the spilled source frames, as resample() does
                        r = sfps / fps
                        u = np.arange(k0, k1) * r
                        i0 = np.minimum(np.floor(u).astype(np.int64), F - 1)
                        i1 = np.minimum(i0 + 1, F - 1)
                        lo_, hi_ = int(i0.min()), int(i1.max()) + 1
                        J = _read_rows(spill, base, lo_, hi_, row_bytes, sk.n_joints)
                        J[..., 2] -= fl
                        J[..., :2] -= c
                        wgt = (u - i0)[:, None, None]
                        block = (1.0 - wgt) * J[i0 - lo_] + wgt * J[i1 - lo_]
                        idx = np.minimum(np.rint(u).astype(np.int64), F - 1)
                    validate_poses(
                        Poses(
                            block, sk, float(fps), np.full(len(block), t.subject), np.full(len(block), t.action), idx
                        ),
                        out,
                    )
                    w.write("joints3d", at, np.asarray(block, dtype=np.float64))
                    w.write("subject", at, np.full(len(block), t.subject))
                    w.write("action", at, np.full(len(block), t.action))
                    w.write("frame_index", at, idx)
                    if limb_pairs:
                        per.append(np.stack([np.linalg.norm(block[:, jb] - block[:, ja], axis=-1)
                                             for _, ja, jb in limb_pairs], axis=1))  # fmt: skip
                    at += len(block)
    limbs = {}
    for s, per in lengths.items():
        limbs[s] = {}
        for i, (k, _, _) in enumerate(limb_pairs if per.n else ()):
            limbs[s][k] = nanmedian(per.column(i))
        per.close()
    return MocapImport(str(out), int(total), float(fps), sk, meta, prov, limbs)


def _read_rows(f, base: int, a: int, b: int, row_bytes: int, n_joints: int) -> np.ndarray:
    """Rows ``[a, b)`` of the spilled ``(N, J, 3)`` float64 frames starting at byte ``base``."""
    f.seek(base + a * row_bytes)
    data = f.read((b - a) * row_bytes)
    return np.frombuffer(data, dtype=np.float64).reshape(b - a, n_joints, 3).copy()
