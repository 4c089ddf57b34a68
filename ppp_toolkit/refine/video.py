"""The SimpleBaseline backbone on videos: person crops (boxes from BlazePose's landmarks) ->
heatmaps (+ features) -> the heatmap file that ``ppp refine apply`` / MVF read.

Per camera and frame: BlazePose (:mod:`ppp_toolkit.detect`) finds the person; the box
around its landmarks (grown by ``margin`` per side, widened to the network's aspect) is
cut out and resized to the network input (``W_in x H_in``, bilinear, zero outside the image),
normalised as for ImageNet and run through the backbone; heatmaps are ``W_in/4 x H_in/4``.
The file's ``crop`` is the box in image pixels, so ``data_specs/heatmaps.md``'s bookkeeping
maps cells back exactly.  A frame without a person uses the previous box of that camera
(the whole image, fitted to the aspect, before the first detection).

The 17 heatmaps are read in the joint order ``joints``: ``coco17`` (the published COCO
SimpleBaseline checkpoints, the default) or ``h36m17`` (a network trained on Human3.6M).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], np.float32)
JOINT_ORDERS = ("coco17", "h36m17")


@dataclass(frozen=True)
class VideoHeatmapParams:
    """``input_size`` ``(W_in, H_in)`` px of the network (SimpleBaseline COCO: 192 x 256);
    ``margin``: box growth per side (fraction of the landmarks' extent); ``joints``: the
    order of the network's heatmaps; ``depth``: ResNet depth (None = from the weights);
    ``features``: also store the last deconvolution's features (256 channels: large);
    ``batch_size``: crops per forward pass; ``max_frames``: the first N frames only."""

    input_size: tuple[int, int] = (192, 256)
    margin: float = 0.25
    joints: str = "coco17"
    depth: int | None = None
    features: bool = False
    batch_size: int = 16
    max_frames: int | None = None

    def validate(self) -> None:
        w, h = self.input_size
        if int(w) != w or int(h) != h or w < 32 or h < 32 or w % 32 or h % 32 or w > 2048 or h > 2048:
            raise InputError(
                f"input_size: expected W x H, multiples of 32 (the ResNet stride) in [32, 2048], got {w} x {h}"
            )
        if not (0.0 <= self.margin <= 2.0):
            raise InputError(f"margin: expected a value in [0, 2], got {self.margin}")
        if self.joints not in JOINT_ORDERS:
            raise InputError(f"joints: expected one of {', '.join(JOINT_ORDERS)}, got '{self.joints}'")
        from .backbone import DEPTHS

        if self.depth is not None and self.depth not in DEPTHS:
            raise InputError(
                f"depth: expected one of {', '.join(map(str, DEPTHS))} (or none: from the weights), got {self.depth}"
            )
        if int(self.batch_size) != self.batch_size or self.batch_size < 1:
            raise InputError(f"batch_size: expected an integer >= 1, got {self.batch_size}")
        if self.max_frames is not None and (int(self.max_frames) != self.max_frames or self.max_frames < 1):
            raise InputError(f"max_frames: expected an integer >= 1, got {self.max_frames}")


def joint_skeleton(joints: str):
    """The skeleton of the network's 17 heatmaps: COCO-17's native tree or h36m17."""
    if joints == "coco17":
        from ..io.openpose import load_layout

        return load_layout("coco17").native
    from ..skeleton import load_skeleton

    return load_skeleton("h36m17")


def crop_image(frame_bgr: np.ndarray, box, size) -> np.ndarray:
    """Cut ``box`` ``[x0, y0, x1, y1]`` (pixel edges) out of a BGR frame, resized to ``size``
    ``(W_in, H_in)``, RGB, ImageNet-normalised, ``(3, H_in, W_in)`` float32 (0 outside the image)."""
    import cv2

    x0, y0, x1, y1 = (float(v) for v in box)
    W, H = size
    sx, sy = (x1 - x0) / W, (y1 - y0) / H
    # input pixel c covers [x0 + c sx, x0 + (c + 1) sx] (image pixel u's centre is at u): c = (u - x0) / sx - 0.5
    M = np.array([[1 / sx, 0, -x0 / sx - 0.5], [0, 1 / sy, -y0 / sy - 0.5]], np.float64)
    img = cv2.warpAffine(frame_bgr, M, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    rgb = img[..., ::-1].astype(np.float32) / 255.0
    return ((rgb - IMAGENET_MEAN) / IMAGENET_STD).transpose(2, 0, 1)


def _full_box(w: int, h: int, aspect: float) -> np.ndarray:
    bw, bh = max(w, h * aspect), max(h, w / aspect)
    return np.array([w / 2 - bw / 2, h / 2 - bh / 2, w / 2 + bw / 2, h / 2 + bh / 2])


def video_heatmaps(videos, rig, weights, params: VideoHeatmapParams | None = None, detect_params=None, progress=None):
    """Heatmaps of the SimpleBaseline backbone on person crops of one video per camera.

    Args:
        videos: one video per camera, in the order of ``rig``'s cameras.
        rig: a :class:`~ppp_toolkit.cameras.Rig` or a calibration file.
        weights: the backbone's weights (a SimpleBaseline state dict or a TorchScript file).
        params: :class:`VideoHeatmapParams`; detect_params: the detector's
            :class:`~ppp_toolkit.detect.DetectParams`.
        progress: ``progress(camera_index, frames_done, frames_total)``.

    Returns:
        ``(HeatmapData, info)``: heatmaps ``(F, V, 17, H_in/4, W_in/4)``, crops ``(F, V, 4)``
        px, the rig and skeleton, ``keypoints2d`` = BlazePose's landmarks mapped onto the
        skeleton (informational); ``info`` has the warnings, timings and frames with a person.
    """
    import torch

    from ..detect import DetectParams, PoseDetector, check_videos, iter_frames, person_boxes, probe_videos
    from ..io.openpose import load_layout
    from .backbone import load_backbone, run_backbone
    from .data import HeatmapData

    params = params or VideoHeatmapParams()
    params.validate()
    dp = detect_params or DetectParams()
    dp.validate()
    if weights is None:
        raise InputError(
            "weights: the SimpleBaseline backbone needs trained weights (a published checkpoint such as "
            "pose_resnet_50 COCO 256x192, or your own); it does not run with random weights"
        )
    vids = [Path(v) for v in videos]
    if not hasattr(rig, "cameras"):
        from ..io.rigfiles import read_any_rig

        rig = read_any_rig(Path(rig))[0]
    infos = probe_videos(vids)
    warnings = check_videos(infos, rig)
    net = load_backbone(weights, params.depth, 17)
    sk = joint_skeleton(params.joints)
    bp = load_layout("blazepose33")
    W_in, H_in = params.input_size
    aspect = W_in / H_in
    n = infos[0].frames if params.max_frames is None else min(infos[0].frames, params.max_frames)
    hms, feats, crops, kps, found = [], [], [], [], []
    t0 = time.perf_counter()
    for v, vid in enumerate(vids):
        boxes, kp_v, sc_v, imgs = [], [], [], []
        last = _full_box(infos[v].width, infos[v].height, aspect)
        with PoseDetector(dp) as det:
            for k, frame in iter_frames(vid, n):
                kp, sc = det.detect(frame)
                b = person_boxes(kp, sc, aspect, params.margin)
                if np.isfinite(b).all():
                    last = b
                boxes.append(last)
                kp_v.append(kp)
                sc_v.append(sc)
                imgs.append(crop_image(frame, last, (W_in, H_in)))
                if len(imgs) >= params.batch_size:
                    h, f = run_backbone(net, np.stack(imgs), params.batch_size)
                    hms.append((v, h))
                    if params.features:
                        feats.append((v, f.astype(np.float16)))
                    imgs = []
                if progress is not None:
                    progress(v, k + 1, n)
        if imgs:
            h, f = run_backbone(net, np.stack(imgs), params.batch_size)
            hms.append((v, h))
            if params.features:
                feats.append((v, f.astype(np.float16)))
        if len(boxes) != n:
            raise InputError(f"{vid}: decoded {len(boxes)} frames, expected {n} (the file declares {infos[v].frames})")
        crops.append(np.stack(boxes))
        kps.append((np.stack(kp_v), np.stack(sc_v)))
        found.append(int(np.isfinite(np.stack(kp_v)[..., 0]).any(-1).sum()))
    seconds = time.perf_counter() - t0
    V = len(vids)
    hm = np.stack([np.concatenate([h for vv, h in hms if vv == v]) for v in range(V)], 1)
    fe = np.stack([np.concatenate([f for vv, f in feats if vv == v]) for v in range(V)], 1) if params.features else None
    kp = np.stack([k for k, _ in kps], 1)
    sc = np.stack([s for _, s in kps], 1)
    if params.joints == "coco17":
        kp2, _ = load_layout("coco17").map(_blaze_to_coco(kp, bp), _blaze_to_coco_scores(sc, bp), "native")
    else:
        kp2, _ = bp.map(kp, sc, "h36m17", view_axis=1)
    d = HeatmapData(
        heatmaps=hm.astype(np.float32),
        crop=np.stack(crops, 1),
        rig=rig,
        skeleton=sk,
        features=None if fe is None else fe.astype(np.float32),
        keypoints2d=kp2,
        frame_index=np.arange(n, dtype=np.int64),
        fps=float(infos[0].fps),
        meta={
            "source": "ppp refine heatmaps",
            "backbone": f"SimpleBaseline ResNet-{getattr(net, 'depth', 'scripted')}",
            "joints": params.joints,
            "input_size": [W_in, H_in],
            "detector": "mediapipe-blazepose (person boxes)",
        },
    )
    torch_threads = torch.get_num_threads()
    info = {
        "warnings": warnings,
        "seconds": seconds,
        "frames": n,
        "frames_with_person": found,
        "crops_per_second": n * V / seconds if seconds > 0 else float("nan"),
        "torch_threads": torch_threads,
        "depth": getattr(net, "depth", None),
    }
    return d, info


def _blaze_to_coco(kp, bp):
    """BlazePose landmarks -> the 17 COCO keypoints (same names: nose, eyes, ears, limbs)."""
    from ..io.openpose import load_layout

    idx = [bp.keypoints.index(n) for n in load_layout("coco17").keypoints]
    return kp[..., idx, :]


def _blaze_to_coco_scores(sc, bp):
    from ..io.openpose import load_layout

    idx = [bp.keypoints.index(n) for n in load_layout("coco17").keypoints]
    return sc[..., idx]
