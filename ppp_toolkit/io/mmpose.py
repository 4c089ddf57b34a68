"""MMPose / RTMPose prediction JSON (``--save-predictions`` / ``--pred-out-dir``) -> Predictions.

The format and the rules are documented in ``data_specs/mmpose.md``.  One input per
camera, in the calibration's camera order:

- a **video file** written by ``demo/topdown_demo_with_mmdet.py --save-predictions``
  (``{"meta_info": {...}, "instance_info": [{"frame_id": n, "instances": [...]}, ...]}``)
  or by ``MMPoseInferencer`` (``--pred-out-dir``: a list ``[{"frame_id", "instances"}]``);
- or a **folder of image files**, one per frame (each ``{"meta_info", "instance_info":
  [instances]}`` or a bare list of instances); the frame index of a file is the last run of
  digits in its name, or the sorted order if any name has none (the OpenPose rule).

An instance is ``{"keypoints": [[x, y], ...] (K), "keypoint_scores": [s, ...] (K), "bbox",
"bbox_score"}``; other keys are ignored.  Several instances in a frame: one person per view
is chosen as for OpenPose (:func:`ppp_toolkit.association.select_people`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..association import PersonSelectionParams
from ..cameras import Rig
from ..errors import InputError
from ..types import Predictions
from .detections import (
    build_predictions,
    camera_inputs_and_rig,
    check_options,
    frames_from_names,
    load_any_layout,
)

#: keypoint counts -> the built-in layout picked by ``keypoints="auto"``
AUTO_LAYOUTS = {17: "coco17", 26: "halpe26", 133: "cocowholebody133"}


def _instances(path: Path, where: str, insts, n_keypoints: int | None) -> np.ndarray:
    """A list of MMPose instances -> ``(P, K, 3)`` ``[x, y, score]``."""
    if not isinstance(insts, list):
        raise InputError(f"{path}: {where}: expected a list of instances, got {type(insts).__name__}")
    out = []
    for i, inst in enumerate(insts):
        w = f"{where}[{i}]"
        if not isinstance(inst, dict) or "keypoints" not in inst:
            raise InputError(
                f"{path}: {w}: missing key 'keypoints' (an MMPose instance has keypoints, keypoint_scores)"
            )
        try:
            kp = np.asarray(inst["keypoints"], dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{path}: {w}.keypoints: expected a list of [x, y] numbers") from None
        if kp.ndim != 2 or kp.shape[1] not in (2, 3) or kp.shape[0] == 0:
            raise InputError(f"{path}: {w}.keypoints: expected shape (K, 2) ([x, y] per keypoint), got {kp.shape}")
        K = kp.shape[0]
        if "keypoint_scores" in inst:
            try:
                s = np.asarray(inst["keypoint_scores"], dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise InputError(f"{path}: {w}.keypoint_scores: expected a list of numbers") from None
            if s.shape != (K,):
                raise InputError(f"{path}: {w}.keypoint_scores: {s.size} scores for {K} keypoints")
        elif kp.shape[1] == 3:
            s = kp[:, 2]
        else:
            raise InputError(f"{path}: {w}: missing key 'keypoint_scores' (one score per keypoint)")
        if n_keypoints is not None and K != n_keypoints:
            raise InputError(
                f"{path}: {w}.keypoints: {K} keypoints, but the keypoint layout has {n_keypoints} "
                "(choose the layout with --keypoints)"
            )
        a = np.concatenate([kp[:, :2], s[:, None]], axis=1)
        if np.isinf(a).any():
            raise InputError(f"{path}: {w}: infinite keypoint values")
        out.append(a)
    if out and len({a.shape[0] for a in out}) > 1:
        raise InputError(f"{path}: {where}: instances with different numbers of keypoints")
    return np.stack(out) if out else np.zeros((0, n_keypoints or 0, 3))


def _load(path: Path):
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except IsADirectoryError:
        raise InputError(f"{path}: is a directory, expected an MMPose JSON file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"{path}: not valid JSON ({e})") from None


def _meta_keypoints(path: Path, d) -> int | None:
    """``meta_info.num_keypoints`` (or the size of ``keypoint_id2name``) when the file has it."""
    if not isinstance(d, dict) or not isinstance(d.get("meta_info"), dict):
        return None
    m = d["meta_info"]
    n = m.get("num_keypoints")
    if n is None and isinstance(m.get("keypoint_id2name"), dict):
        n = len(m["keypoint_id2name"])
    if n is None:
        return None
    try:
        return int(n)
    except (TypeError, ValueError):
        raise InputError(f"{path}: key 'meta_info.num_keypoints': expected an integer, got {n!r}") from None


def read_mmpose_file(path, n_keypoints: int | None = None) -> tuple[dict, str, int | None]:
    """One MMPose JSON -> ``({frame: (P, K, 3)}, kind, meta keypoint count)``.

    ``kind``: ``"video"`` (a list of ``{"frame_id", "instances"}``; the frame index is
    ``frame_id``) or ``"image"`` (one frame's instances, frame index 0).
    """
    path = Path(path)
    d = _load(path)
    meta_k = _meta_keypoints(path, d)
    if meta_k is not None and n_keypoints is not None and meta_k != n_keypoints:
        raise InputError(
            f"{path}: key 'meta_info.num_keypoints': {meta_k} keypoints, but the keypoint layout has "
            f"{n_keypoints} (choose the layout with --keypoints)"
        )
    where = "instance_info"
    if isinstance(d, dict):
        if "instance_info" not in d:
            raise InputError(
                f"{path}: missing key 'instance_info' (expected MMPose --save-predictions JSON: "
                '{"meta_info": ..., "instance_info": [...]} or a list of {"frame_id", "instances"})'
            )
        data = d["instance_info"]
    elif isinstance(d, list):
        data, where = d, "(top level)"
    else:
        raise InputError(f"{path}: expected a JSON object or list (MMPose predictions), got {type(d).__name__}")
    if not isinstance(data, list):
        raise InputError(f"{path}: {where}: expected a list, got {type(data).__name__}")
    if data and isinstance(data[0], dict) and "instances" in data[0]:
        frames: dict = {}
        for i, fr in enumerate(data):
            w = f"{where}[{i}]"
            if not isinstance(fr, dict) or "instances" not in fr:
                raise InputError(f"{path}: {w}: missing key 'instances' (expected {{'frame_id', 'instances'}})")
            fid = fr.get("frame_id", i)
            if (
                isinstance(fid, bool)
                or not isinstance(fid, (int, float))
                or not np.isfinite(fid)
                or abs(fid) > 2**53
                or float(fid) != int(fid)
                or fid < 0
            ):
                raise InputError(f"{path}: {w}.frame_id: expected an integer >= 0, got {fid!r}")
            fid = int(fid)
            if fid in frames:
                raise InputError(f"{path}: {w}.frame_id: frame {fid} is listed twice")
            frames[fid] = _instances(path, f"{w}.instances", fr["instances"], n_keypoints)
        return frames, "video", meta_k
    return {0: _instances(path, where, data, n_keypoints)}, "image", meta_k


def _camera_files(p: Path) -> list[Path]:
    if p.is_dir():
        fs = sorted(p.glob("*.json"))
        if not fs:
            raise InputError(f"{p}: no *.json files (expected one MMPose JSON per frame, or give the video's JSON)")
        return fs
    if p.suffix.lower() != ".json":
        raise InputError(f"{p}: expected an MMPose prediction .json file or a folder of them, got '{p.suffix}'")
    return [p]


def _guess_count(path: Path) -> int:
    """The keypoint count of an MMPose file (meta_info, else the first instance)."""
    d = _load(path)
    k = _meta_keypoints(path, d)
    if k is not None:
        return k
    data = d.get("instance_info") if isinstance(d, dict) else d
    stack = [data]
    while stack:
        x = stack.pop()
        if isinstance(x, dict) and "keypoints" in x and isinstance(x["keypoints"], list):
            return len(x["keypoints"])
        if isinstance(x, dict) and "instances" in x:
            stack.append(x["instances"])
        elif isinstance(x, list):
            stack.extend(reversed(x))
    raise InputError(f"{path}: no instance to tell the keypoint layout from; pass --keypoints")


def resolve_layout(keypoints, first_file: Path):
    """``keypoints`` (a layout name, a layout JSON or ``auto``) -> the layout."""
    if str(keypoints).lower() != "auto":
        return load_any_layout(keypoints)
    k = _guess_count(first_file)
    if k not in AUTO_LAYOUTS:
        raise InputError(
            f"{first_file}: {k} keypoints per instance: no built-in layout has that many "
            f"({', '.join(f'{n} {v}' for n, v in AUTO_LAYOUTS.items())}); pass --keypoints LAYOUT.json"
        )
    return load_any_layout(AUTO_LAYOUTS[k])


def read_mmpose(
    inputs,
    rig: Rig | str | Path,
    keypoints: str | Path = "auto",
    skeleton: str = "h36m17",
    min_confidence: float = 0.0,
    fps: float = 30.0,
    params: PersonSelectionParams | None = None,
    rig_units: str | None = None,
) -> tuple[Predictions, dict]:
    """Read one MMPose prediction JSON (or folder of per-image JSON) per camera into :class:`Predictions`.

    ``rig``: a :class:`Rig` or a calibration in any format of
    :func:`~ppp_toolkit.io.rigfiles.read_any_rig`, cameras matched to ``inputs`` in order.
    ``keypoints``: ``auto`` (17 -> coco17, 26 -> halpe26, 133 -> cocowholebody133, from
    ``meta_info.num_keypoints`` or the first instance), a built-in layout or a layout JSON.
    Returns the predictions (``(F, V, J, 2)`` px) and an info dict.
    """
    check_options(min_confidence, fps)
    ps, rig, rig_path = camera_inputs_and_rig(inputs, rig, "MMPose JSON file or folder", "MMPose inputs", rig_units)
    files = [_camera_files(p) for p in ps]
    layout = resolve_layout(keypoints, files[0][0])
    K = layout.n_keypoints
    per_camera: list[dict] = []
    rules = []
    # folders of per-image files: one frame rule for all of them (as for OpenPose folders)
    folder_nums = {v: frames_from_names([f.name for f in fs], "MMPose") for v, fs in enumerate(files) if ps[v].is_dir()}
    sorted_rule = any(rule == "sorted-order" for _, rule in folder_nums.values())
    n_files = 0
    for v, fs in enumerate(files):
        if ps[v].is_dir():
            nums = list(range(len(fs))) if sorted_rule else folder_nums[v][0]
            d: dict = {}
            for f, n in zip(fs, nums):
                fr, kind, _ = read_mmpose_file(f, K)
                if kind != "image" or len(fr) != 1:
                    raise InputError(
                        f"{f}: a folder's files must hold one image's instances each, got a video's frames"
                    )
                d[n] = fr[0]
            rules.append("sorted-order" if sorted_rule else "file-name")
        else:
            d, kind, _ = read_mmpose_file(fs[0], K)
            rules.append("frame_id" if kind == "video" else "single-image")
        n_files += len(fs)
        per_camera.append(d)
    rule = rules[0] if len(set(rules)) == 1 else ", ".join(rules)
    return build_predictions(
        per_camera,
        rig,
        layout,
        skeleton,
        source="mmpose",
        inputs=ps,
        rig_path=rig_path,
        fps=fps,
        min_confidence=min_confidence,
        frame_rule=rule,
        params=params,
        extra_info={"files_read": n_files},
    )
