"""OpenPose-style JSON folders (one folder per camera, one file per frame) -> Predictions.

The format and every rule below are documented in ``data_specs/openpose.md``; the keypoint
layouts (detector joint order, native tree, mapping onto h36m17) in
``data_specs/keypoint-layouts.md``.

Rules
-----
- **Cameras <-> folders**: folders are matched to the calibration's cameras *in order*
  (the order given on the command line vs the order of the camera sections in the TOML).
  A different count is an :class:`InputError`.  A single folder that holds no ``*.json``
  but sub-folders that do stands for its sorted sub-folders.
- **Frames**: the frame index of a file is the *last run of digits* in its name without
  the extension (``cam01.0042.json`` -> 42, ``vid_000000000042_keypoints.json`` -> 42).
  If any folder has a file without digits or two files with the same index, every folder
  falls back to *sorted order* (file ``i`` = frame ``i``).  The frames of the result are
  the sorted union over cameras; a camera without a file for a frame gets NaN there.
- **Missing keypoints**: OpenPose writes ``0, 0, 0`` for an undetected keypoint; those,
  and scores below ``min_confidence``, become NaN with confidence 0.
- **Several people**: one person per view and frame is chosen by
  :func:`ppp_toolkit.association.select_people` (this module only reads).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..association import PersonSelectionParams, select_people
from ..cameras import Rig
from ..datafiles import builtin_json, builtin_names, read_user_json
from ..errors import InputError
from ..skeleton import Skeleton, load_skeleton, skeleton_from_dict
from ..types import Predictions
from .formats import read_predictions
from .store import provenance as make_provenance

#: the keypoint layouts shipped as data (``ppp_toolkit/data/keypoint_layouts/*.json``)
BUILTIN_LAYOUTS = builtin_names("keypoint_layouts")
NATIVE = "native"
_DIGITS = re.compile(r"(\d+)")


# ============================================================================ layouts
@dataclass(frozen=True, eq=False)
class KeypointLayout:
    """A detector's keypoint order, its native skeleton and its maps onto target skeletons.

    ``targets[name]`` is a list (one entry per target joint, in the target's joint order)
    of candidate weight vectors ``(C_j, K)``: the first candidate whose keypoints are all
    present gives the joint (``sum_k w_k x_k``, confidence = min of the used scores).
    """

    name: str
    keypoints: tuple[str, ...]
    native: Skeleton
    targets: dict = field(default_factory=dict)
    approximations: dict = field(default_factory=dict)
    detector_names: dict = field(default_factory=dict)
    source: str = ""

    @property
    def n_keypoints(self) -> int:
        return len(self.keypoints)

    def skeleton(self, target: str = "h36m17") -> Skeleton:
        """The skeleton of ``target`` ('native' = the detector's own joints and tree)."""
        if target == NATIVE:
            return self.native
        if target not in self.targets:
            raise InputError(
                f"keypoint layout '{self.name}': no mapping onto skeleton '{target}'; "
                f"available: {', '.join([NATIVE] + sorted(self.targets))}"
            )
        return load_skeleton(target)

    def map(
        self,
        keypoints2d: np.ndarray,
        confidence: np.ndarray,
        target: str = "h36m17",
        view_axis: int | None = None,
        min_views: int = 2,
    ):
        """Map detector keypoints ``(..., K, 2)`` + scores ``(..., K)`` onto ``target``.

        Returns ``(..., J, 2)`` pixels and ``(..., J)`` confidences (NaN / 0 where no
        candidate definition had all its keypoints).  Derived joints are weighted sums of
        2D points (exact for affine cameras; the perspective error is a fraction of a
        pixel for body-sized offsets at several metres).

        ``view_axis``: the axis of the leading shape that holds the views (1 for
        ``(F, V, K, 2)``).  Then a joint uses *one* definition in all views of a frame -
        the first candidate complete in at least ``min_views`` views (views where it is
        incomplete get NaN) - so that every view's ray points at the same 3D point.  With
        ``view_axis=None`` every point takes its own first complete candidate.
        """
        kp = np.asarray(keypoints2d, dtype=float)
        conf = np.asarray(confidence, dtype=float)
        if kp.shape[-2:] != (self.n_keypoints, 2) or conf.shape != kp.shape[:-1]:
            raise InputError(
                f"keypoint layout '{self.name}': expected keypoints (..., {self.n_keypoints}, 2) and scores (..., "
                f"{self.n_keypoints}), got {kp.shape} and {conf.shape}"
            )
        if target == NATIVE:
            return kp.copy(), conf.copy()
        sk = self.skeleton(target)
        lead = kp.shape[:-2]
        if view_axis is not None:
            view_axis = view_axis % len(lead) if lead else None
        present = np.isfinite(kp).all(-1) & (conf > 0)
        kp0 = np.where(present[..., None], kp, 0.0)
        conf0 = np.where(present, conf, 0.0)
        out = np.full(lead + (sk.n_joints, 2), np.nan)
        oc = np.zeros(lead + (sk.n_joints,))
        for j, cands in enumerate(self.targets[target]):
            done = np.zeros(lead, dtype=bool)
            for w in cands:
                sup = np.nonzero(w)[0]
                complete = present[..., sup].all(-1)
                if view_axis is None:
                    ok = complete & ~done
                    claimed = ok
                else:
                    enough = complete.sum(axis=view_axis, keepdims=True) >= min_views
                    claimed = np.broadcast_to(enough, lead) & ~done  # the frame uses this definition
                    ok = claimed & complete
                if not claimed.any():
                    continue
                val = np.tensordot(kp0[..., sup, :], w[sup], axes=([-2], [0]))
                c = conf0[..., sup].min(-1)
                out[..., j, :] = np.where(ok[..., None], val, out[..., j, :])
                oc[..., j] = np.where(ok, c, oc[..., j])
                done |= claimed
        return out, oc

    def map3d(self, joints3d: np.ndarray, target: str = "h36m17") -> np.ndarray:
        """Map triangulated detector joints ``(..., K, 3)`` (mm) onto ``target`` in 3D.

        The same definitions as :meth:`map`, applied to 3D points: each frame takes the
        first candidate whose keypoints are all finite.  Exact for derived joints (a mean
        of 3D points *is* the 3D mean), and a joint such as mid-ears works even when no
        single view sees both ears - triangulate ``native`` with LT/AT, then call this.
        Returns ``(..., J, 3)`` (NaN where no candidate is complete).
        """
        X = np.asarray(joints3d, dtype=float)
        if X.shape[-2:] != (self.n_keypoints, 3):
            raise InputError(
                f"keypoint layout '{self.name}': expected joints (..., {self.n_keypoints}, 3), got {X.shape}"
            )
        if target == NATIVE:
            return X.copy()
        sk = self.skeleton(target)
        present = np.isfinite(X).all(-1)
        X0 = np.where(present[..., None], X, 0.0)
        out = np.full(X.shape[:-2] + (sk.n_joints, 3), np.nan)
        for j, cands in enumerate(self.targets[target]):
            done = np.zeros(X.shape[:-2], dtype=bool)
            for w in cands:
                sup = np.nonzero(w)[0]
                ok = present[..., sup].all(-1) & ~done
                if ok.any():
                    out[..., j, :] = np.where(
                        ok[..., None], np.tensordot(X0[..., sup, :], w[sup], axes=([-2], [0])), out[..., j, :]
                    )
                    done |= ok
        return out


def _layout_from_dict(d: dict, source: str) -> KeypointLayout:
    try:
        return _parse_layout(d, source)
    except InputError:
        raise
    except (TypeError, ValueError, AttributeError, KeyError, OverflowError) as e:
        # a value of the wrong JSON type (a list where an object is expected, ...)
        raise InputError(
            f"{source}: not a keypoint layout ({type(e).__name__}: {e}); expected name, keypoints (a list of "
            "names), native (an object), targets ({skeleton: {joint: keypoint | {keypoint: weight}}})"
        ) from None


def _parse_layout(d: dict, source: str) -> KeypointLayout:
    def fail(msg):
        raise InputError(f"{source}: {msg}")

    for key in ("name", "keypoints", "native"):
        if key not in d:
            fail(f"missing key '{key}' (a keypoint layout needs name, keypoints, native, targets)")
    names = [str(x) for x in d["keypoints"]]
    if len(set(names)) != len(names):
        fail("key 'keypoints': names must be unique")
    idx = {n: i for i, n in enumerate(names)}
    nat = dict(d["native"])
    nat.setdefault("name", str(d["name"]))
    nat["joints"] = names
    native = skeleton_from_dict(nat, source=f"{source}: key 'native'")
    targets = {}
    for tname, tmap in (d.get("targets") or {}).items():
        sk = load_skeleton(tname)
        missing = [j for j in sk.joint_names if j not in tmap]
        extra = [j for j in tmap if j not in sk.joint_names]
        if missing or extra:
            fail(f"key 'targets.{tname}': must define every joint of '{tname}'; missing {missing}, unknown {extra}")
        per_joint = []
        for jn in sk.joint_names:
            spec = tmap[jn]
            cands = spec if isinstance(spec, list) else [spec]
            ws = []
            for c in cands:
                if isinstance(c, str):
                    c = {c: 1.0}
                if not isinstance(c, dict) or not c:
                    fail(
                        f"key 'targets.{tname}.{jn}': expected a keypoint name, a {{name: weight}} dict or a list of those"
                    )
                w = np.zeros(len(names))
                for k, v in c.items():
                    if k not in idx:
                        fail(f"key 'targets.{tname}.{jn}': unknown keypoint '{k}'; valid: {', '.join(names)}")
                    w[idx[k]] = float(v)
                if abs(w.sum() - 1.0) > 1e-6:
                    fail(f"key 'targets.{tname}.{jn}': weights must sum to 1, got {w.sum():g}")
                ws.append(w)
            per_joint.append(ws)
        targets[tname] = per_joint
    return KeypointLayout(
        str(d["name"]),
        tuple(names),
        native,
        targets,
        dict(d.get("approximations") or {}),
        dict(d.get("detector_names") or {}),
        str(d.get("source", "")),
    )


def load_layout(name_or_path: str | Path = "body25b") -> KeypointLayout:
    """Load a built-in keypoint layout (:data:`BUILTIN_LAYOUTS`: ``body25b``, ``body25``, ``coco17``,
    ``halpe26``, ``cocowholebody133``, ...) or a layout JSON file."""
    if isinstance(name_or_path, KeypointLayout):
        return name_or_path
    s = str(name_or_path)
    if s.lower() in BUILTIN_LAYOUTS:
        s = s.lower()
        return _layout_from_dict(builtin_json("keypoint_layouts", s), f"built-in keypoint layout '{s}'")
    p = Path(s)
    if not p.is_file():
        raise InputError(
            f"keypoint layout '{s}': not a built-in layout ({', '.join(BUILTIN_LAYOUTS)}) and no such file"
        )
    d = read_user_json(p)
    if not isinstance(d, dict):
        raise InputError(f"{p}: expected a JSON object (keypoint layout)")
    return _layout_from_dict(d, str(p))


# ============================================================================ reading
def frame_number(path: Path) -> int | None:
    """Frame index of an OpenPose JSON file: the last run of digits in its stem (None if none)."""
    m = _DIGITS.findall(Path(path).name[: -len(".json")] if str(path).endswith(".json") else Path(path).stem)
    return int(m[-1]) if m else None


def expand_camera_dirs(paths) -> list[Path]:
    """The camera folders for ``paths`` (one parent folder of camera folders is expanded)."""
    dirs = [Path(p) for p in paths]
    for d in dirs:
        if not d.exists():
            raise InputError(f"{d}: no such folder")
        if not d.is_dir():
            raise InputError(f"{d}: expected a folder of OpenPose JSON files (one per frame), got a file")
    if len(dirs) == 1 and not any(dirs[0].glob("*.json")):
        subs = sorted(s for s in dirs[0].iterdir() if s.is_dir() and any(s.glob("*.json")))
        if subs:
            return subs
    for d in dirs:
        if not any(d.glob("*.json")):
            raise InputError(f"{d}: no *.json files (expected one OpenPose JSON per frame)")
    return dirs


def check_distinct_dirs(dirs: list[Path]) -> None:
    """Refuse the same folder given for two cameras (by resolved path, or identical file contents)."""
    seen: dict = {}
    for v, d in enumerate(dirs):
        key = Path(d).resolve()
        if key in seen:
            raise InputError(
                f"{d}: the same OpenPose folder is given for camera {seen[key] + 1} and camera {v + 1}; "
                "give one folder per camera"
            )
        seen[key] = v
    # copies of one folder under other names: same file names and the same bytes
    sig = {}
    for v, d in enumerate(dirs):
        fs = sorted(Path(d).glob("*.json"))
        try:
            key = tuple((f.name, f.stat().st_size, f.read_bytes()) for f in fs[:3]) + (len(fs),)
        except OSError:
            continue
        if key in sig and len(fs) > 0:
            w = sig[key]
            if _same_files(Path(dirs[w]), Path(d)):
                raise InputError(
                    f"{d}: holds the same OpenPose files as {dirs[w]} (camera {w + 1}); the cameras must see the "
                    "scene from different views: give one folder per camera"
                )
        sig.setdefault(key, v)


def _same_files(a: Path, b: Path) -> bool:
    fa, fb = sorted(a.glob("*.json")), sorted(b.glob("*.json"))
    if [f.name for f in fa] != [f.name for f in fb]:
        return False
    return all(x.read_bytes() == y.read_bytes() for x, y in zip(fa, fb))


def _frame_table(dirs: list[Path]):
    """Per camera the list of files and their frame indices; the rule used."""
    files = [sorted(d.glob("*.json")) for d in dirs]
    nums = [[frame_number(f) for f in fs] for fs in files]
    parsed = all(None not in ns and len(set(ns)) == len(ns) for ns in nums)
    if not parsed:
        nums = [list(range(len(fs))) for fs in files]
    return files, nums, ("file-name" if parsed else "sorted-order")


def _read_people(path: Path, n_keypoints: int, key: str = "pose_keypoints_2d") -> np.ndarray:
    """One OpenPose JSON -> ``(P, K, 3)`` array ``[x, y, score]`` (P may be 0)."""
    try:
        d = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    if not isinstance(d, dict) or "people" not in d:
        raise InputError(
            f'{path}: missing key \'people\' (expected an OpenPose JSON: {{"people": [{{"{key}": [...]}}]}})'
        )
    people = d["people"]
    if not isinstance(people, list):
        raise InputError(f"{path}: key 'people': expected a list, got {type(people).__name__}")
    out = np.zeros((len(people), n_keypoints, 3))
    for i, p in enumerate(people):
        if not isinstance(p, dict) or key not in p:
            raise InputError(f"{path}: people[{i}]: missing key '{key}'")
        v = p[key]
        if not isinstance(v, list):
            raise InputError(f"{path}: people[{i}].{key}: expected a list of numbers")
        if len(v) % 3 != 0:
            raise InputError(
                f"{path}: people[{i}].{key}: length {len(v)} is not a multiple of 3 (x, y, score per keypoint)"
            )
        if len(v) != 3 * n_keypoints:
            raise InputError(
                f"{path}: people[{i}].{key}: {len(v) // 3} keypoints, but the keypoint layout has {n_keypoints} "
                f"(choose the layout with --keypoints)"
            )
        try:
            out[i] = np.asarray(v, dtype=float).reshape(n_keypoints, 3)
        except (TypeError, ValueError, OverflowError):
            raise InputError(f"{path}: people[{i}].{key}: values must be numbers") from None
    if not np.all(np.isfinite(out)):
        raise InputError(f"{path}: non-finite keypoint values")
    return out


def read_openpose_people(dirs, n_keypoints: int, min_confidence: float = 0.0, stats: dict | None = None):
    """Read camera folders into padded arrays.

    Returns ``(people (F, V, P, K, 2) px NaN = missing, scores (F, V, P, K), n_people (F, V) int,
    frame_index (F,) int, rule str, files_read int)``; P = the most people in any file (>= 1).
    """
    dirs = expand_camera_dirs(dirs)
    files, nums, rule = _frame_table(dirs)
    frames = np.array(sorted(set().union(*[set(n) for n in nums])), dtype=np.int64)
    pos = {int(f): i for i, f in enumerate(frames)}
    F, V = len(frames), len(dirs)
    raw = {}
    pmax = 1
    for v, (fs, ns) in enumerate(zip(files, nums)):
        for f, n in zip(fs, ns):
            a = _read_people(f, n_keypoints)
            raw[(pos[n], v)] = a
            pmax = max(pmax, len(a))
    people = np.full((F, V, pmax, n_keypoints, 2), np.nan)
    scores = np.zeros((F, V, pmax, n_keypoints))
    n_people = np.zeros((F, V), dtype=np.int64)
    for (fi, v), a in raw.items():
        P = len(a)
        n_people[fi, v] = P
        people[fi, v, :P] = a[..., :2]
        scores[fi, v, :P] = a[..., 2]
    bad = (scores <= 0) | (scores < min_confidence) | ~np.isfinite(people).all(-1)
    bad |= (people[..., 0] == 0) & (people[..., 1] == 0)
    people[bad] = np.nan
    if stats is not None:  # heatmap peaks slightly above 1 (1.04 seen) are clipped to 1: counted
        stats["confidence_clipped"] = int(np.count_nonzero(~bad & (scores > 1)))
    scores = np.where(bad, 0.0, np.clip(scores, 0.0, 1.0))
    return people, scores, n_people, frames, rule, sum(len(fs) for fs in files), dirs


# ============================================================================ top level
@dataclass
class PeopleFolders:
    """What :func:`read_people_folders` read: the rig (and its file), the layout and target
    skeleton, ``people (F, V, P, K, 2)`` px, ``scores (F, V, P, K)``, ``n_people (F, V)``,
    ``frames (F,)``, the frame rule, files read, the camera folders and reading stats."""

    rig: Rig
    rig_path: Path | None
    layout: "KeypointLayout"
    skeleton: Skeleton
    people: np.ndarray
    scores: np.ndarray
    n_people: np.ndarray
    frames: np.ndarray
    rule: str
    n_files: int
    cam_dirs: list
    stats: dict


def read_people_folders(dirs, rig, keypoints, skeleton, min_confidence, fps) -> PeopleFolders:
    """The steps every reader of OpenPose folders shares: options checked, the calibration
    (any supported format) with one camera per folder, the layout, every person of every
    file (:func:`read_openpose_people`); at least one person somewhere."""
    if not (0.0 <= float(min_confidence) <= 1.0):
        raise InputError(f"--min-confidence must lie in [0, 1], got {min_confidence}")
    if not (float(fps) > 0):
        raise InputError(f"--fps must be > 0, got {fps}")
    rig_path = None
    if not isinstance(rig, Rig):
        from .rigfiles import read_any_rig

        rig_path = Path(rig)
        rig = read_any_rig(rig_path)[0]  # any supported calibration format
    layout = load_layout(keypoints)
    sk = layout.skeleton(skeleton)
    cam_dirs = expand_camera_dirs(dirs)
    check_distinct_dirs(cam_dirs)
    if len(cam_dirs) != len(rig):
        raise InputError(
            f"{rig_path or 'rig'}: the calibration has {len(rig)} cameras ({', '.join(rig.names)}) but "
            f"{len(cam_dirs)} JSON folders were given ({', '.join(d.name for d in cam_dirs)}); "
            "give one folder per camera, in the calibration's order"
        )
    stats: dict = {}
    people, scores, n_people, frames, rule, n_files, cam_dirs = read_openpose_people(
        cam_dirs, layout.n_keypoints, min_confidence, stats
    )
    if not n_people.any():
        raise InputError(
            f"{', '.join(str(d) for d in cam_dirs)}: no person in any of the {n_files} OpenPose JSON files "
            "(every 'people' list is empty); nothing to read"
        )
    return PeopleFolders(rig, rig_path, layout, sk, people, scores, n_people, frames, rule, n_files, cam_dirs, stats)


def read_openpose(
    dirs,
    rig: Rig | str | Path,
    keypoints: str | Path | KeypointLayout = "body25b",
    skeleton: str = "h36m17",
    min_confidence: float = 0.0,
    fps: float = 30.0,
    params: PersonSelectionParams | None = None,
) -> tuple[Predictions, dict]:
    """Read one OpenPose JSON folder per camera into :class:`Predictions`.

    ``rig``: a :class:`Rig` or a calibration file (``.toml`` anipose/Pose2Sim, ``.json``
    Human3.6M); its cameras are matched to ``dirs`` in order.  ``keypoints``: the detector
    layout (built-in name or JSON file).  ``skeleton``: a target of the layout (``h36m17``)
    or ``native`` (the detector's own joints).  ``min_confidence``: scores below become NaN
    with confidence 0.  Returns the predictions ``(F, V, J, 2)`` px and an info dict (frames,
    rule, people selection counts).
    """
    r = read_people_folders(dirs, rig, keypoints, skeleton, min_confidence, fps)
    rig, rig_path, layout, sk, stats = r.rig, r.rig_path, r.layout, r.skeleton, r.stats
    people, scores, n_people, frames, rule, n_files, cam_dirs = (
        r.people, r.scores, r.n_people, r.frames, r.rule, r.n_files, r.cam_dirs
    )  # fmt: skip
    choice, sel = select_people(people, scores, n_people, rig, params)
    F, V, P, K, _ = people.shape
    fi = np.arange(F)[:, None]
    vi = np.arange(V)[None, :]
    c0 = np.maximum(choice, 0)
    kp = np.where((choice >= 0)[..., None, None], people[fi, vi, c0], np.nan)
    sc = np.where((choice >= 0)[..., None], scores[fi, vi, c0], 0.0)
    kp2, conf = layout.map(kp, sc, skeleton, view_axis=1)
    missing_files = int(F * V - n_files)
    info = {
        "cameras": [str(d) for d in cam_dirs],
        "camera_names": rig.names,
        "frames": int(F),
        "frame_first": int(frames[0]) if F else None,
        "frame_last": int(frames[-1]) if F else None,
        "frame_rule": rule,
        "files_read": int(n_files),
        "missing_files": missing_files,
        "views_without_person": int((choice < 0).sum()),
        "layout": layout.name,
        "skeleton": sk.name,
        "min_confidence": float(min_confidence),
        "person_selection": sel,
        "detected_fraction": float((conf > 0).mean()) if conf.size else 0.0,
    }
    if stats.get("confidence_clipped"):
        info["confidence_clipped"] = stats["confidence_clipped"]
    prov = make_provenance(
        inputs=[*cam_dirs, *([rig_path] if rig_path else [])],
        params={
            "keypoints": layout.name,
            "skeleton": sk.name,
            "min_confidence": float(min_confidence),
            "fps": float(fps),
            "person_selection": sel["params"],
        },
    )
    preds = Predictions(
        keypoints2d=kp2,
        confidence=conf,
        rig=rig,
        skeleton=sk,
        frame_index=frames,
        fps=float(fps),
        extra={"n_people": n_people, "person_index": choice},
        meta={
            "source": "openpose-json",
            "openpose": {k: v for k, v in info.items() if k != "cameras"},
            **({"confidence_clipped": info["confidence_clipped"]} if "confidence_clipped" in info else {}),
        },
        provenance=prov,
    )
    return preds, info


#: 2D sources ``load_predictions_any`` reads (``auto``: from the paths)
SOURCES = ("auto", "predictions", "openpose", "mmpose", "dlc", "sleap")


def detect_source(paths: list[Path]) -> str:
    """The 2D source of ``paths`` (one entry per camera, or one predictions file):
    ``predictions`` (one ``.npz``/``.h5``), ``dlc`` (``.csv``, or several ``.h5``), ``sleap``
    (``.slp``), ``mmpose`` (``.json`` files, or folders whose JSON have no ``people`` key),
    ``openpose`` (folders of JSON with ``people``)."""
    sufs = {p.suffix.lower() for p in paths if p.is_file()}
    if len(paths) == 1 and paths[0].is_file() and sufs <= {".npz", ".h5", ".hdf5"}:
        return "predictions"
    if sufs and any(p.is_dir() for p in paths):
        return "mixed"
    if sufs == {".slp"}:
        return "sleap"
    if sufs and sufs <= {".csv", ".h5", ".hdf5"}:
        return "dlc"
    if sufs == {".json"}:
        return "mmpose"
    if not sufs:
        first = next((p for p in paths if p.is_dir()), None)
        js = sorted(first.glob("*.json"))[:1] if first is not None else []
        if js:
            try:
                d = json.loads(js[0].read_text())
            except (OSError, ValueError, RecursionError):
                return "openpose"  # its reader names the file and the problem
            if isinstance(d, dict) and "people" not in d and ("instance_info" in d or "keypoints" in str(d)[:2000]):
                return "mmpose"
            if isinstance(d, list):
                return "mmpose"
        return "openpose"
    return "unknown"


def load_predictions_any(
    paths,
    rig: Rig | str | Path | None = None,
    keypoints: str | Path | KeypointLayout | None = None,
    skeleton: str = "h36m17",
    min_confidence: float = 0.0,
    fps: float = 30.0,
    source: str = "auto",
    joint_map=None,
) -> Predictions:
    """Predictions from a predictions file (``.npz``/``.h5``) or from one detector output per
    camera: OpenPose JSON folders, MMPose/RTMPose JSON (files or folders), DeepLabCut
    ``.h5``/``.csv`` or SLEAP ``.slp`` (``source``: one of :data:`SOURCES`; ``auto`` tells them
    apart by :func:`detect_source`).

    ``paths``: one path or a list.  A single predictions file is read with
    :func:`~ppp_toolkit.io.formats.read_predictions` (``rig`` must then be None; the layout
    options are ignored); detector outputs need ``rig`` (the calibration, cameras in the order
    of ``paths``).  ``keypoints``: the detector's layout (None: ``body25b`` for OpenPose,
    ``auto`` for MMPose); ``joint_map``: DeepLabCut/SLEAP body-part names -> the skeleton's
    joints (a joint map JSON or a layout name).
    """
    # option ranges first (before any file is read), whatever the input kind
    if not (0.0 <= float(min_confidence) <= 1.0):
        raise InputError(f"--min-confidence must lie in [0, 1], got {min_confidence}")
    if not (np.isfinite(float(fps)) and float(fps) > 0):
        raise InputError(f"--fps must be > 0, got {fps}")
    if source not in SOURCES:
        raise InputError(f"source: expected one of {', '.join(SOURCES)}, got '{source}'")
    ps = [Path(paths)] if isinstance(paths, (str, Path)) else [Path(p) for p in paths]
    if not ps:
        raise InputError("no predictions given (a predictions file or one detector output per camera)")
    missing = [p for p in ps if not p.exists()]
    if missing:
        raise InputError(f"{missing[0]}: no such file" + (" or folder" if len(ps) > 1 else ""))
    kind = detect_source(ps) if source == "auto" else source
    if kind == "mixed":
        f = next(p for p in ps if p.is_file())
        raise InputError(f"{f}: give either one predictions file or one detector output per camera, not a mix")
    if kind in ("predictions", "unknown") and len(ps) == 1 and ps[0].is_file():
        if rig is not None:
            raise InputError(f"{ps[0]}: --rig is for detector outputs; a predictions file carries its own cameras")
        return read_predictions(ps[0])
    if kind == "unknown":
        raise InputError(
            f"{ps[0]}: cannot tell the 2D source of these files ({', '.join(sorted({p.suffix or '(none)' for p in ps}))}); "
            f"pass --from openpose|mmpose|dlc|sleap"
        )
    if kind == "predictions":
        raise InputError(f"{ps[1]}: give one predictions file, or one detector output per camera with --rig")
    if rig is None:
        raise InputError(
            f"{ps[0]}: {kind} detections need the calibration: pass --rig (one camera per input, in order)"
        )
    if kind == "openpose":
        files = [p for p in ps if p.is_file()]
        if files:
            raise InputError(f"{files[0]}: OpenPose input is one JSON folder per camera, not a file")
        preds, _ = read_openpose(ps, rig, keypoints or "body25b", skeleton, min_confidence, fps)
        return preds
    if kind == "mmpose":
        from .mmpose import read_mmpose

        preds, _ = read_mmpose(ps, rig, keypoints or "auto", skeleton, min_confidence, fps)
        return preds
    if joint_map is None:
        raise InputError(f"{ps[0]}: {kind} body parts need --joint-map (a joint map JSON or a layout name)")
    if kind == "dlc":
        from .dlc import read_dlc

        preds, _ = read_dlc(ps, rig, joint_map, skeleton, min_confidence, fps)
        return preds
    from .sleap import read_sleap

    preds, _ = read_sleap(ps, rig, joint_map, skeleton, min_confidence, fps)
    return preds
