"""SLEAP 2D output (``.slp``, or an analysis ``.h5``) per camera, read with ``sleap-io`` -> Predictions.

``sleap-io`` is an optional dependency (the ``[sleap]`` extra), imported only when a file is
read.  Rules (``data_specs/dlc-sleap.md``):

- one file per camera, in the calibration's camera order; a file with several videos
  needs ``video`` (the index of the camera's video in the file);
- a labelled frame's ``frame_idx`` is the frame index; frames are matched across cameras
  as for OpenPose (sorted union, a camera without the frame gets NaN);
- instances: predicted instances with their point scores (-> confidence), user-labelled
  instances with confidence 1 (a user instance replaces the prediction it was made from);
  invisible points are missing; several instances: one person per view, as for OpenPose;
- node names -> skeleton: a joint map, as for DeepLabCut.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..association import PersonSelectionParams
from ..cameras import Rig
from ..errors import InputError, MissingDependencyError
from ..types import Predictions
from .detections import (
    build_predictions,
    camera_inputs_and_rig,
    check_native,
    check_options,
    layout_for_names,
)


def _sio():
    try:
        import sleap_io
    except ImportError:
        raise MissingDependencyError(
            "reading SLEAP files needs sleap-io: pip install 'ppp_toolkit[sleap]' (or sleap-io)"
        ) from None
    return sleap_io


def read_sleap_file(path, joint_map, video: int | None = None):
    """One SLEAP file -> ``(frames {frame_idx: (P, K, 3)}, layout, node names)``."""
    sio = _sio()
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such file" if not path.exists() else f"{path}: is a directory, expected a file")
    if path.suffix.lower() not in (".slp", ".h5", ".hdf5"):
        raise InputError(f"{path}: expected a SLEAP .slp (or analysis .h5) file, got '{path.suffix or '(no suffix)'}'")
    try:
        # the videos are not needed (and often not where the file says): do not open them
        kw = {"open_videos": False} if path.suffix.lower() == ".slp" else {}
        labels = sio.load_file(str(path), **kw)
    except Exception as e:  # noqa: BLE001 (sleap-io raises many kinds on a malformed file)
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"{path}: not a SLEAP file sleap-io can read ({type(e).__name__}: {msg})") from None
    if not hasattr(labels, "labeled_frames"):
        raise InputError(f"{path}: holds no labels (sleap-io read a {type(labels).__name__})")
    if not labels.skeletons:
        raise InputError(f"{path}: no skeleton in the file")
    if len(labels.skeletons) > 1:
        raise InputError(f"{path}: {len(labels.skeletons)} skeletons; expected one (one body model per file)")
    nodes = [str(n) for n in labels.skeletons[0].node_names]
    vids = list(labels.videos)
    if video is None:
        if len(vids) > 1:
            raise InputError(f"{path}: {len(vids)} videos in the file; pick the camera's video with --video INDEX")
        vid = vids[0] if vids else None
    else:
        if not 0 <= int(video) < len(vids):
            raise InputError(f"--video {video}: {path} has {len(vids)} videos (0 .. {len(vids) - 1})")
        vid = vids[int(video)]
    layout, use = layout_for_names(joint_map, nodes, str(path))
    frames: dict = {}
    for lf in labels.labeled_frames:
        if vid is not None and lf.video is not vid:
            continue
        fidx = int(lf.frame_idx)
        replaced = {id(getattr(i, "from_predicted", None)) for i in lf.instances}
        people = []
        for inst in lf.instances:
            if isinstance(inst, sio.PredictedInstance):
                if id(inst) in replaced:
                    continue
                a = np.asarray(inst.numpy(scores=True), dtype=float)
            else:
                xy = np.asarray(inst.numpy(), dtype=float)
                a = np.concatenate([xy, np.isfinite(xy).all(-1, keepdims=True).astype(float)], axis=-1)
            if a.shape != (len(nodes), 3):
                raise InputError(
                    f"{path}: frame {fidx}: an instance has {a.shape[0]} points, the skeleton {len(nodes)}"
                )
            people.append(a)
        arr = np.stack(people) if people else np.zeros((0, len(nodes), 3))
        if np.isinf(arr).any():
            raise InputError(f"{path}: frame {fidx}: infinite point values")
        if fidx in frames:
            raise InputError(f"{path}: frame {fidx} is labelled twice for the same video")
        frames[fidx] = arr[:, use, :]
    if not frames:
        raise InputError(f"{path}: no labelled frame for the camera's video")
    return frames, layout, nodes


def read_sleap(
    files,
    rig: Rig | str | Path,
    joint_map,
    skeleton: str = "h36m17",
    min_confidence: float = 0.0,
    fps: float = 30.0,
    video: int | None = None,
    params: PersonSelectionParams | None = None,
    rig_units: str | None = None,
) -> tuple[Predictions, dict]:
    """Read one SLEAP file per camera into :class:`Predictions` (see the module docstring)."""
    check_options(min_confidence, fps)
    ps, rig, rig_path = camera_inputs_and_rig(files, rig, "SLEAP file", "SLEAP files", rig_units)
    per_camera = []
    layout = None
    for p in ps:
        frames, lay, _ = read_sleap_file(p, joint_map, video)
        if layout is not None and lay.keypoints != layout.keypoints:
            raise InputError(f"{p}: nodes {', '.join(lay.keypoints)} differ from the first camera's")
        layout = layout or lay
        per_camera.append(frames)
    assert layout is not None
    check_native(layout, skeleton, joint_map)
    return build_predictions(
        per_camera,
        rig,
        layout,
        skeleton,
        source="sleap",
        inputs=ps,
        rig_path=rig_path,
        fps=fps,
        min_confidence=min_confidence,
        frame_rule="frame_idx",
        params=params,
        extra_info={"files_read": len(ps), "joint_map": str(joint_map)},
        extra_params={"joint_map": str(joint_map)},
    )
