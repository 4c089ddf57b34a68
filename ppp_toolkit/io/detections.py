"""What every per-camera 2D reader shares: frames across cameras, the person choice, the mapping.

The MMPose, DeepLabCut and SLEAP readers (:mod:`.mmpose`, :mod:`.dlc`, :mod:`.sleap`)
each turn one camera's file into ``{frame index: (P, K, 3) [x, y, score]}``; this module
does the rest exactly as :func:`ppp_toolkit.io.openpose.read_openpose` does for OpenPose
folders (``data_specs/openpose.md``):

- **frames**: the output frames are the sorted union of the cameras' frame indices; a
  camera without a frame gets NaN / confidence 0 there (counted as ``missing_frames``);
- **missing keypoints**: a NaN coordinate, a score ``<= 0`` or below ``min_confidence``
  -> NaN with confidence 0; scores above 1 are clipped to 1 (counted);
- **several people**: one person per view and frame by
  :func:`ppp_toolkit.association.select_people` (geometry across views + continuity);
- **keypoints -> skeleton**: :meth:`~ppp_toolkit.io.openpose.KeypointLayout.map` with one
  definition per joint and frame across views.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..association import PersonSelectionParams, select_people
from ..cameras import Rig
from ..errors import InputError
from ..types import Predictions
from .store import provenance as make_provenance

_DIGITS = re.compile(r"(\d+)")


def frame_number_of(name: str) -> int | None:
    """The frame index in a name: its last run of digits (``img_0042.png`` -> 42); None if none."""
    stem = Path(str(name)).name
    stem = stem.rsplit(".", 1)[0] if "." in stem else stem
    m = _DIGITS.findall(stem)
    return int(m[-1]) if m else None


def check_options(min_confidence: float, fps: float) -> None:
    """The option ranges every reader checks before reading a file."""
    if not (0.0 <= float(min_confidence) <= 1.0):
        raise InputError(f"--min-confidence must lie in [0, 1], got {min_confidence}")
    if not (np.isfinite(float(fps)) and float(fps) > 0):
        raise InputError(f"--fps must be > 0, got {fps}")


def check_camera_files(paths, what: str) -> list[Path]:
    """The per-camera inputs exist and are distinct (same path, or the same bytes, twice is refused)."""
    ps = [Path(p) for p in paths]
    if not ps:
        raise InputError(f"no {what} given (one per camera, in the calibration's camera order)")
    seen: dict = {}
    for v, p in enumerate(ps):
        if not p.exists():
            raise InputError(f"{p}: no such file or folder")
        key = p.resolve()
        if key in seen:
            raise InputError(
                f"{p}: the same {what} is given for camera {seen[key] + 1} and camera {v + 1}; give one per camera"
            )
        seen[key] = v
    sig: dict = {}
    for v, p in enumerate(ps):
        if p.is_file():
            b = p.read_bytes()
            if b in sig:
                raise InputError(
                    f"{p}: holds the same bytes as {ps[sig[b]]} (camera {sig[b] + 1}); the cameras must see the "
                    f"scene from different views: give one {what} per camera"
                )
            sig[b] = v
    return ps


def camera_inputs_and_rig(inputs, rig, what: str, noun: str, rig_units: str | None = None):
    """The per-camera input paths (:func:`check_camera_files`) and the :class:`Rig` (a Rig, or a
    calibration in any format of :func:`~ppp_toolkit.io.rigfiles.read_any_rig`), one camera per
    input, in order (``what``: one input, ``noun``: several, for the messages).  Returns
    ``(paths, rig, rig_path or None)``."""
    from .rigfiles import read_any_rig

    ps = check_camera_files(inputs, what)
    rig_path = None
    if not isinstance(rig, Rig):
        rig_path = Path(rig)
        rig, _ = read_any_rig(rig_path, units=rig_units)
    if len(ps) != len(rig):
        raise InputError(
            f"{rig_path or 'rig'}: the calibration has {len(rig)} cameras ({', '.join(rig.names)}) but "
            f"{len(ps)} {noun} were given; give one per camera, in the calibration's order"
        )
    return ps, rig, rig_path


def stack_people(per_camera: list[dict], n_keypoints: int, min_confidence: float = 0.0):
    """Per-camera ``{frame: (P, K, 3)}`` -> padded arrays over the union of frames.

    Returns ``(people (F, V, P, K, 2) px NaN = missing, scores (F, V, P, K) in [0, 1],
    n_people (F, V) int64, frames (F,) int64, stats dict)``.
    """
    frames = np.array(sorted(set().union(*[set(d) for d in per_camera])), dtype=np.int64)
    pos = {int(f): i for i, f in enumerate(frames)}
    F, V = len(frames), len(per_camera)
    pmax = max([1] + [len(a) for d in per_camera for a in d.values()])
    people = np.full((F, V, pmax, n_keypoints, 2), np.nan)
    scores = np.zeros((F, V, pmax, n_keypoints))
    n_people = np.zeros((F, V), dtype=np.int64)
    present = 0
    for v, d in enumerate(per_camera):
        for f, a in d.items():
            present += 1
            P = len(a)
            n_people[pos[int(f)], v] = P
            if P:
                people[pos[int(f)], v, :P] = a[..., :2]
                scores[pos[int(f)], v, :P] = a[..., 2]
    scores = np.where(np.isfinite(scores), scores, 0.0)
    bad = (scores <= 0) | (scores < min_confidence) | ~np.isfinite(people).all(-1)
    people[bad] = np.nan
    clipped = int(np.count_nonzero(~bad & (scores > 1)))
    scores = np.where(bad, 0.0, np.clip(scores, 0.0, 1.0))
    stats = {"confidence_clipped": clipped, "missing_frames": int(F * V - present)}
    return people, scores, n_people, frames, stats


def build_predictions(
    per_camera: list[dict],
    rig: Rig,
    layout,
    skeleton: str,
    *,
    source: str,
    inputs: list,
    rig_path: Path | None,
    fps: float,
    min_confidence: float,
    frame_rule: str,
    params: PersonSelectionParams | None = None,
    extra_info: dict | None = None,
    extra_params: dict | None = None,
) -> tuple[Predictions, dict]:
    """Choose one person per (frame, view), map onto ``skeleton`` and make :class:`Predictions`.

    ``per_camera``: one ``{frame index: (P, K, 3) [x, y, score]}`` per camera of ``rig``
    (in the rig's order); ``layout``: the :class:`~ppp_toolkit.io.openpose.KeypointLayout`
    of the K keypoints; ``source``: the format name (``meta.source`` and the meta key).
    Returns the predictions and an info dict (the same fields as ``read_openpose``'s).
    """
    if len(per_camera) != len(rig):
        raise InputError(
            f"{rig_path or 'rig'}: the calibration has {len(rig)} cameras ({', '.join(rig.names)}) but "
            f"{len(per_camera)} detection files were given; give one per camera, in the calibration's order"
        )
    sk = layout.skeleton(skeleton)
    people, scores, n_people, frames, stats = stack_people(per_camera, layout.n_keypoints, min_confidence)
    if not n_people.any() or not (scores > 0).any():
        raise InputError(
            f"{', '.join(str(p) for p in inputs)}: no detected keypoint in any frame of any camera; nothing to read"
        )
    choice, sel = select_people(people, scores, n_people, rig, params)
    F, V = n_people.shape
    fi = np.arange(F)[:, None]
    vi = np.arange(V)[None, :]
    c0 = np.maximum(choice, 0)
    kp = np.where((choice >= 0)[..., None, None], people[fi, vi, c0], np.nan)
    sc = np.where((choice >= 0)[..., None], scores[fi, vi, c0], 0.0)
    kp2, conf = layout.map(kp, sc, skeleton, view_axis=1)
    info = {
        "cameras": [str(p) for p in inputs],
        "camera_names": rig.names,
        "frames": int(F),
        "frame_first": int(frames[0]) if F else None,
        "frame_last": int(frames[-1]) if F else None,
        "frame_rule": frame_rule,
        "missing_frames": stats["missing_frames"],
        "views_without_person": int((choice < 0).sum()),
        "layout": layout.name,
        "skeleton": sk.name,
        "min_confidence": float(min_confidence),
        "person_selection": sel,
        "detected_fraction": float((conf > 0).mean()) if conf.size else 0.0,
        **(extra_info or {}),
    }
    if stats["confidence_clipped"]:
        info["confidence_clipped"] = stats["confidence_clipped"]
    prov = make_provenance(
        inputs=[*inputs, *([rig_path] if rig_path else [])],
        params={
            "source": source,
            "keypoints": layout.name,
            "skeleton": sk.name,
            "min_confidence": float(min_confidence),
            "fps": float(fps),
            "person_selection": sel["params"],
            **(extra_params or {}),
        },
    )
    meta = {"source": source, source: {k: v for k, v in info.items() if k != "cameras"}}
    if "confidence_clipped" in info:
        meta["confidence_clipped"] = info["confidence_clipped"]
    preds = Predictions(
        keypoints2d=kp2,
        confidence=conf,
        rig=rig,
        skeleton=sk,
        frame_index=frames,
        fps=float(fps),
        extra={"n_people": n_people, "person_index": choice},
        meta=meta,
        provenance=prov,
    )
    return preds, info


def frames_from_names(names: list, what: str) -> tuple[list[int], str]:
    """Frame indices for a list of names: their last digits, or the position if any name lacks
    digits or two share an index (rule ``file-name`` or ``sorted-order``)."""
    nums = [frame_number_of(n) for n in names]
    if None not in nums and len(set(nums)) == len(nums):
        return [int(n) for n in nums if n is not None], "file-name"
    return list(range(len(names))), "sorted-order"


def builtin_layouts() -> tuple[str, ...]:
    """Names of the keypoint layouts shipped in ``ppp_toolkit/data/keypoint_layouts``."""
    from .openpose import BUILTIN_LAYOUTS

    return BUILTIN_LAYOUTS


def load_any_layout(name_or_path):
    """A keypoint layout: any built-in one (incl. ``cocowholebody133``) or a layout JSON file."""
    from .openpose import load_layout

    return load_layout(name_or_path)


# ============================================================================ joint maps (named keypoints)
def _weights(where: str, spec, idx: dict, names) -> list:
    """A definition (name, weight dict, list of those, or null) -> candidate weight vectors."""
    if spec is None:
        return []
    cands = spec if isinstance(spec, list) else [spec]
    ws = []
    for c in cands:
        if isinstance(c, str):
            c = {c: 1.0}
        if not isinstance(c, dict) or not c:
            raise InputError(f"{where}: expected a body-part name, a {{name: weight}} object, a list of those or null")
        w = np.zeros(len(names))
        for k, v in c.items():
            if k not in idx:
                raise InputError(f"{where}: body part '{k}' is not in the file (its body parts: {', '.join(names)})")
            try:
                w[idx[k]] = float(v)
            except (TypeError, ValueError):
                raise InputError(f"{where}: weight of '{k}' must be a number, got {v!r}") from None
        if abs(w.sum() - 1.0) > 1e-6:
            raise InputError(f"{where}: weights must sum to 1, got {w.sum():g}")
        ws.append(w)
    return ws


def load_joint_map(name_or_path) -> tuple[dict, str]:
    """A 2D joint map: a JSON file (``data_specs/keypoint-layouts.md``, "Joint maps for named
    body parts") or a built-in keypoint layout name (the body parts carry its keypoint names).
    Returns ``(the parsed map or {"layout": name}, its source for messages)``."""
    from ..datafiles import read_user_json

    s = str(name_or_path)
    if s.lower() in builtin_layouts():
        return {"layout": s.lower()}, f"built-in keypoint layout '{s.lower()}'"
    p = Path(s)
    if not p.is_file():
        raise InputError(
            f"joint map '{s}': no such file and not a built-in keypoint layout ({', '.join(builtin_layouts())})"
        )
    d = read_user_json(p, "joint map")
    if not isinstance(d, dict):
        raise InputError(f"{p}: expected a JSON object (joint map with keys name, target, joints)")
    if "keypoints" in d and "native" in d:  # a full keypoint layout file
        return {"layout": str(p)}, str(p)
    return d, str(p)


def layout_for_names(joint_map, names, file: str):
    """The keypoint layout for a file whose keypoints are called ``names`` (in file order).

    Returns ``(layout, columns)``: ``columns[k]`` is the file's index of the layout's k-th
    keypoint.  A joint map ``{"name", "target", "joints": {joint: definition}}`` uses every
    body part of the file (definitions as in keypoint layouts; ``null`` = never available);
    a keypoint layout (built-in name or layout file) needs each of its keypoints in the file.
    """
    from ..skeleton import load_skeleton, skeleton_from_dict
    from .openpose import KeypointLayout

    d, src = load_joint_map(joint_map) if not isinstance(joint_map, dict) else (joint_map, "joint map")
    names = [str(n) for n in names]
    idx = {n: i for i, n in enumerate(names)}
    if len(idx) != len(names):
        raise InputError(f"{file}: body part names must be unique, got {', '.join(names)}")
    if "layout" in d:
        layout = load_any_layout(d["layout"])
        missing = [k for k in layout.keypoints if k not in idx]
        if missing:
            raise InputError(
                f"{file}: body parts {', '.join(missing)} of keypoint layout '{layout.name}' are not in the file "
                f"(its body parts: {', '.join(names)}); write a joint map JSON for these names"
            )
        return layout, np.array([idx[k] for k in layout.keypoints], dtype=np.int64)
    for key in ("target", "joints"):
        if key not in d:
            raise InputError(f"{src}: missing key '{key}' (a joint map has name, target, joints)")
    target = str(d["target"])
    sk = load_skeleton(target)
    jm = d["joints"]
    if not isinstance(jm, dict):
        raise InputError(f"{src}: key 'joints': expected an object {{joint: definition}}")
    missing = [j for j in sk.joint_names if j not in jm]
    extra = [j for j in jm if j not in sk.joint_names]
    if missing or extra:
        raise InputError(
            f"{src}: key 'joints': must list every joint of '{target}' (null = not available); "
            f"missing {missing}, unknown {extra}"
        )
    per_joint = [_weights(f"{src}: key 'joints.{j}' ({file})", jm[j], idx, names) for j in sk.joint_names]
    if not any(per_joint):
        raise InputError(f"{src}: key 'joints': no joint is defined")
    nat = d.get("native")
    name = str(d.get("name", Path(src).stem))
    if nat is not None:
        if not isinstance(nat, dict):
            raise InputError(f"{src}: key 'native': expected a skeleton object (parents, left_right, ...)")
        native = skeleton_from_dict({**nat, "name": name, "joints": names}, source=f"{src}: key 'native'")
    else:  # no tree given: a star on the first body part (only usable through the target)
        native = skeleton_from_dict(
            {
                "name": name,
                "joints": names,
                "parents": {n: (None if i == 0 else names[0]) for i, n in enumerate(names)},
            },
            source=src,
        )
    kind = "joint-map" if nat is None else "joint-map+native"
    layout = KeypointLayout(
        name, tuple(names), native, {target: per_joint}, dict(d.get("approximations") or {}), {}, kind
    )
    return layout, np.arange(len(names), dtype=np.int64)


def check_native(layout, skeleton: str, src) -> None:
    """A joint map without a ``native`` tree cannot give ``--skeleton native``."""
    if skeleton == "native" and layout.source == "joint-map":
        raise InputError(
            f"joint map '{src}': --skeleton native needs a 'native' tree in the joint map (parents of the body parts)"
        )
