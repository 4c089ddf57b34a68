"""Heatmap files (the input of ``ppp refine``) and the heatmap benchmark built from predictions.

File format: ``data_specs/heatmaps.md``.  In short (``.npz`` or ``.h5``)::

    heatmaps       (F, V, J, H, W) float   per-joint heatmaps of every view's crop
    crop           (F, V, 4)       float   crop box [x0, y0, x1, y1] in image pixels (edges)
    heatmap_size   (2,)            int     [W, H] the crops were resized to (must equal heatmaps)
    features       (F, V, C, H', W') float optional feature maps (same crops)
    K, R, t, dist, image_size, camera_names, units       the rig (as predictions files)
    skeleton, joint_names                                 the skeleton
    keypoints2d_gt (F, V, J, 2) px, joints3d_gt (F, J, 3) (rig units)   optional truth
    keypoints2d    (F, V, J, 2) px  optional: the detections the heatmaps were rendered from
    subject, action, frame_index (F,), fps, meta, provenance, sim_errors (F, V, J)

numpy only: reading/writing and the benchmark rendering need no torch.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..cameras import Rig, unit_scale
from ..errors import InputError
from ..io.formats import skeleton_entry
from ..io.rigarrays import rig_from_arrays
from ..io.store import get_json, get_str, read_arrays, write_arrays
from ..io.store import provenance as make_provenance
from ..skeleton import Skeleton, resolve_skeleton
from ..types import Predictions, check_world_bound, float_array, per_frame_labels

FORMAT = "ppp-heatmaps"
ASPECT_RTOL = 0.02


@dataclass
class HeatmapData:
    """Heatmaps (+ features) of every (frame, view) with the crop bookkeeping and cameras.

    ``heatmaps (F, V, J, H, W)`` float32, ``crop (F, V, 4)`` px, ``features (F, V, C, H', W')``
    float32 or None, ``rig``, ``skeleton``, optional ``keypoints2d_gt (F, V, J, 2)`` px,
    ``joints3d_gt (F, J, 3)`` mm, ``keypoints2d (F, V, J, 2)`` px (rendered detections).
    """

    heatmaps: np.ndarray
    crop: np.ndarray
    rig: Rig
    skeleton: Skeleton
    features: np.ndarray | None = None
    keypoints2d_gt: np.ndarray | None = None
    joints3d_gt: np.ndarray | None = None
    keypoints2d: np.ndarray | None = None
    subject: np.ndarray | None = None
    action: np.ndarray | None = None
    frame_index: np.ndarray | None = None
    fps: float = 30.0
    extra: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.heatmaps.shape[0]

    @property
    def hw(self) -> tuple[int, int]:
        return tuple(self.heatmaps.shape[-2:])

    def select(self, idx) -> "HeatmapData":
        idx = np.asarray(idx)
        s = lambda a: None if a is None else a[idx]  # noqa: E731
        extra = {
            k: (v[idx] if isinstance(v, np.ndarray) and v.shape[:1] == (self.n_frames,) else v)
            for k, v in self.extra.items()
        }
        return HeatmapData(
            self.heatmaps[idx],
            self.crop[idx],
            self.rig,
            self.skeleton,
            s(self.features),
            s(self.keypoints2d_gt),
            s(self.joints3d_gt),
            s(self.keypoints2d),
            s(self.subject),
            s(self.action),
            s(self.frame_index),
            self.fps,
            extra,
            dict(self.meta),
            dict(self.provenance),
        )


def validate_crops(crop: np.ndarray, hw: tuple[int, int], where: str = "") -> None:
    """Check crop boxes ``(F, V, 4)`` against a heatmap size ``(H, W)`` (aspect within 2 %)."""
    H, W = hw
    w = crop[..., 2] - crop[..., 0]
    h = crop[..., 3] - crop[..., 1]
    if not np.all(np.isfinite(crop)):
        raise InputError(f"{where}key 'crop': contains NaN or infinite values")
    if np.any(w <= 0) or np.any(h <= 0):
        f, v = np.argwhere((w <= 0) | (h <= 0))[0]
        raise InputError(
            f"{where}key 'crop': frame {f}, view {v}: box {crop[f, v].tolist()} has no area "
            "(expected [x0, y0, x1, y1] with x1 > x0, y1 > y0)"
        )
    ratio = (w / h) / (W / H)
    bad = np.abs(ratio - 1) > ASPECT_RTOL
    if np.any(bad):
        f, v = np.argwhere(bad)[0]
        raise InputError(
            f"{where}key 'crop': frame {f}, view {v}: the crop is {w[f, v]:.1f} x {h[f, v]:.1f} px (aspect "
            f"{w[f, v] / h[f, v]:.3f}) but the heatmaps are {W} x {H} (aspect {W / H:.3f}); the heatmap size "
            "disagrees with the crop info"
        )


def write_heatmaps(path, d: HeatmapData, prov: dict | None = None, float16: bool = True) -> None:
    """Write a heatmap file (atomic); heatmaps/features as float16 unless ``float16=False``."""
    dt = np.float16 if float16 else np.float32
    H, W = d.hw
    data = dict(d.rig.to_arrays())
    s = unit_scale("mm", d.rig.units)
    data.update(
        {
            "format": FORMAT,
            "heatmaps": d.heatmaps.astype(dt),
            "crop": d.crop.astype(np.float64),
            "heatmap_size": np.array([W, H], dtype=np.int64),
            "features": None if d.features is None else d.features.astype(dt),
            "skeleton": skeleton_entry(d.skeleton),
            "joint_names": np.array(d.skeleton.joint_names),
            "keypoints2d_gt": d.keypoints2d_gt,
            "joints3d_gt": None if d.joints3d_gt is None else d.joints3d_gt * s,
            "keypoints2d": d.keypoints2d,
            "subject": d.subject,
            "action": d.action,
            "frame_index": d.frame_index,
            "fps": np.float64(d.fps),
            "meta": d.meta or {},
            "provenance": prov if prov is not None else (d.provenance or make_provenance()),
        }
    )
    for k, v in d.extra.items():
        data.setdefault(k, v)
    write_arrays(path, data)


def read_heatmaps(path) -> HeatmapData:
    """Read and validate a heatmap file (``data_specs/heatmaps.md``)."""
    d = read_arrays(path)
    where = f"{path}: "
    if "heatmaps" not in d:
        raise InputError(f"{where}missing key 'heatmaps' (expected shape (F, V, J, H, W)); is this a heatmap file?")
    hm = d["heatmaps"]
    if hm.ndim != 5 or not np.issubdtype(hm.dtype, np.floating):
        raise InputError(
            f"{where}key 'heatmaps': expected a float array of shape (F, V, J, H, W), got {hm.dtype} {hm.shape}"
        )
    F, V, J, H, W = hm.shape
    if V < 2:
        raise InputError(f"{where}key 'heatmaps': need at least 2 views, got V = {V}")
    hm = hm.astype(np.float32)
    if not np.all(np.isfinite(hm)):
        raise InputError(f"{where}key 'heatmaps': contains NaN or infinite values")
    crop = float_array(d, "crop", (F, V, 4), path, allow_nan=False)
    if "heatmap_size" in d:
        hs = np.asarray(d["heatmap_size"]).reshape(-1)
        if hs.shape != (2,) or int(hs[0]) != W or int(hs[1]) != H:
            raise InputError(
                f"{where}key 'heatmap_size': the crop info says heatmaps of {hs.tolist()} (W, H), "
                f"but key 'heatmaps' is {W} x {H} (shape {hm.shape})"
            )
    validate_crops(crop, (H, W), where)
    feats = None
    if "features" in d:
        fe = d["features"]
        if fe.ndim != 5 or fe.shape[:2] != (F, V):
            raise InputError(f"{where}key 'features': expected shape ({F}, {V}, C, H', W'), got {fe.shape}")
        if abs((fe.shape[4] / fe.shape[3]) / (W / H) - 1) > ASPECT_RTOL:
            raise InputError(
                f"{where}key 'features': maps of {fe.shape[4]} x {fe.shape[3]} do not cover the same crop "
                f"as the {W} x {H} heatmaps (aspect differs)"
            )
        feats = fe.astype(np.float32)
        if not np.all(np.isfinite(feats)):
            raise InputError(f"{where}key 'features': contains NaN or infinite values")
    rig = rig_from_arrays(d, path, V, what="heatmaps")
    units = rig.units
    sk = resolve_skeleton(get_str(d, "skeleton", path), d.get("joint_names"), source=str(path))
    if sk.n_joints != J:
        raise InputError(f"{where}key 'heatmaps': skeleton '{sk.name}' has {sk.n_joints} joints, got J = {J}")
    gt2 = float_array(d, "keypoints2d_gt", (F, V, J, 2), path) if "keypoints2d_gt" in d else None
    gt3 = float_array(d, "joints3d_gt", (F, J, 3), path) * unit_scale(units, "mm") if "joints3d_gt" in d else None
    if gt3 is not None:
        check_world_bound(path, "joints3d_gt", gt3, sk.joint_names, units=units)
    kp = float_array(d, "keypoints2d", (F, V, J, 2), path) if "keypoints2d" in d else None
    standard = {
        "format",
        "heatmaps",
        "crop",
        "heatmap_size",
        "features",
        "K",
        "R",
        "t",
        "dist",
        "image_size",
        "camera_names",
        "units",
        "skeleton",
        "joint_names",
        "keypoints2d_gt",
        "joints3d_gt",
        "keypoints2d",
        "subject",
        "action",
        "frame_index",
        "fps",
        "meta",
        "provenance",
    }
    extra = {k: v for k, v in d.items() if k not in standard}
    return HeatmapData(
        hm,
        crop,
        rig,
        sk,
        feats,
        gt2,
        gt3,
        kp,
        per_frame_labels(d, "subject", F, path, "str"),
        per_frame_labels(d, "action", F, path, "str"),
        per_frame_labels(d, "frame_index", F, path, "int"),
        float(d["fps"]) if "fps" in d else 30.0,
        extra,
        get_json(d, "meta", path, {}),
        get_json(d, "provenance", path, {}),
    )


# ---------------------------------------------------------------------- the benchmark
def boxes_from_keypoints(kp, image_size=None, margin: float = 0.25, aspect: float = 1.0, min_size: float = 32.0):
    """Crop boxes ``(F, V, 4)`` around 2D keypoints ``(F, V, J, 2)`` (numpy).

    The box is the keypoints' bounding box grown by ``margin`` of its larger side on
    every side, then widened to ``width / height == aspect`` about its centre (so heatmap
    cells are square for a ``W / H == aspect`` heatmap).  Missing keypoints (NaN) are
    ignored; a view with none gets the whole image (or a ``min_size`` box at 0).
    """
    import warnings

    import numpy as np

    kp = np.asarray(kp, dtype=float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN views
        lo = np.nanmin(kp, axis=-2)
        hi = np.nanmax(kp, axis=-2)
    c = (lo + hi) / 2
    side = np.maximum(hi - lo, 0)
    big = np.maximum(side.max(-1), min_size) * (1 + 2 * margin)
    w = big * max(aspect, 1.0)
    h = w / aspect
    box = np.stack([c[..., 0] - w / 2, c[..., 1] - h / 2, c[..., 0] + w / 2, c[..., 1] + h / 2], axis=-1)
    bad = ~np.isfinite(box).all(-1)
    if bad.any():
        if image_size is not None:
            size = np.asarray(image_size, float)  # (V, 2)
            full = np.concatenate([np.full_like(size, -0.5), size - 0.5], -1)
            full = np.broadcast_to(full, box.shape)
        else:
            full = np.broadcast_to(np.array([0, 0, min_size, min_size / aspect]), box.shape)
        box = np.where(bad[..., None], full, box)
    return box


#: heatmap size bounds (cells; square crops) and other ranges of :class:`RenderParams`
HEATMAP_SIZE_MIN = 8
HEATMAP_SIZE_MAX = 1024
CHANNELS_MAX = 4096
MARGIN_MAX = 10.0
#: the most memory :func:`render_benchmark` may allocate for heatmaps + features
RENDER_MAX_BYTES = 32 * 2**30


def _gib(b: float) -> float:
    return b / 2**30


@dataclass
class RenderParams:
    """How ``make-heatmaps`` turns a predictions file into heatmaps and features.

    - heatmaps: a Gaussian of ``sigma`` cells and height = the detection's confidence at
      the detection (clipped into the crop), plus ``|N(0, heatmap_noise)|`` background;
      a missing detection gives background only;
    - features (an idealised backbone): ``channels`` channels; joint ``j`` has a fixed
      random unit code ``e_j`` (seeded by ``code_seed``); the map is
      ``sum_j g_j e_j exp(-d_j^2 / 2 feature_sigma^2) + N(0, feature_noise)`` with ``d_j``
      the distance to joint ``j``'s *true* location and ``g_j = 1``, or
      ``occluded_gain`` where the simulated detector made a gross error (outlier / swap /
      miss: the part is hard to see in that view, so its features are weaker too);
    - crops: square boxes around the true 2D keypoints grown by ``margin`` on each side
      (a person detector's box), resized to ``size x size`` cells.
    """

    size: int = 64
    sigma: float = 2.0
    heatmap_noise: float = 0.02
    channels: int = 16
    feature_sigma: float = 2.0
    feature_noise: float = 0.1
    occluded_gain: float = 0.5
    margin: float = 0.2
    code_seed: int = 0

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Every range checked before any work (InputError naming the option and its range)."""
        fin = lambda x: isinstance(x, (int, float, np.integer, np.floating)) and bool(np.isfinite(x))  # noqa: E731
        is_int = lambda x: isinstance(x, (int, np.integer)) and not isinstance(x, bool)  # noqa: E731
        if not is_int(self.size) or not (HEATMAP_SIZE_MIN <= self.size <= HEATMAP_SIZE_MAX):
            per = _gib(4.0 * 17 * float(self.size) ** 2) if fin(self.size) else float("nan")
            raise InputError(
                f"size: expected an integer in [{HEATMAP_SIZE_MIN}, {HEATMAP_SIZE_MAX}] cells, got {self.size!r}"
                + (
                    f" (that would need {per:.3g} GiB per frame and view for 17 heatmaps alone)"
                    if fin(per) and self.size > HEATMAP_SIZE_MAX
                    else ""
                )
            )
        for name, lo, strict in (
            ("sigma", 0.0, True),
            ("feature_sigma", 0.0, True),
            ("heatmap_noise", 0.0, False),
            ("feature_noise", 0.0, False),
            ("occluded_gain", 0.0, False),
            ("margin", 0.0, False),
        ):
            v = getattr(self, name)
            if not fin(v) or (v <= lo if strict else v < lo):
                rng = "> 0" if strict else ">= 0"
                raise InputError(f"{name}: expected a finite value {rng}, got {v!r}")
        if self.margin > MARGIN_MAX:
            raise InputError(
                f"margin: expected a value in [0, {MARGIN_MAX:g}] (fraction of the box side), got {self.margin!r}"
            )
        if not is_int(self.channels) or not (0 <= self.channels <= CHANNELS_MAX):
            raise InputError(
                f"channels: expected an integer in [0, {CHANNELS_MAX}] (0 = no features), got {self.channels!r}"
            )
        if not is_int(self.code_seed) or self.code_seed < 0:
            raise InputError(f"code_seed: expected an integer >= 0, got {self.code_seed!r}")

    def bytes_needed(self, F: int, V: int, J: int) -> float:
        """Bytes of the heatmaps and features :func:`render_benchmark` allocates (float32)."""
        return 4.0 * F * V * (J + self.channels) * float(self.size) ** 2

    def to_dict(self) -> dict:
        from dataclasses import asdict

        return asdict(self)


def joint_codes(J: int, C: int, seed: int = 0) -> np.ndarray:
    """``(J, C)`` random unit codes (seeded) carried by the idealised feature maps."""
    rng = np.random.default_rng(seed)
    e = rng.standard_normal((J, C))
    return e / np.linalg.norm(e, axis=1, keepdims=True)


def _gauss_maps(xy: np.ndarray, H: int, W: int, sigma: float) -> np.ndarray:
    """``(..., N, 2)`` heatmap coordinates -> ``(..., N, H, W)`` unit Gaussians (NaN -> 0), float32."""
    ok = np.isfinite(xy).all(-1)
    xy0 = np.where(ok[..., None], xy, 0.0)
    xs = np.arange(W, dtype=np.float32)
    ys = np.arange(H, dtype=np.float32)
    gx = np.exp(-((xs - xy0[..., 0:1]) ** 2) / (2 * sigma**2)).astype(np.float32)
    gy = np.exp(-((ys - xy0[..., 1:2]) ** 2) / (2 * sigma**2)).astype(np.float32)
    return gy[..., :, None] * gx[..., None, :] * ok[..., None, None]


def image_to_cells(uv: np.ndarray, crop: np.ndarray, H: int, W: int) -> np.ndarray:
    """numpy twin of :func:`heatmaps.image_to_heatmap`: ``(F, V, J, 2)`` px -> cells."""
    sx = (crop[..., 2] - crop[..., 0]) / W
    sy = (crop[..., 3] - crop[..., 1]) / H
    x = (uv[..., 0] - crop[..., None, 0]) / sx[..., None] - 0.5
    y = (uv[..., 1] - crop[..., None, 1]) / sy[..., None] - 0.5
    return np.stack([x, y], -1)


def cells_to_image(xy: np.ndarray, crop: np.ndarray, H: int, W: int) -> np.ndarray:
    sx = (crop[..., 2] - crop[..., 0]) / W
    sy = (crop[..., 3] - crop[..., 1]) / H
    return np.stack(
        [
            crop[..., None, 0] + (xy[..., 0] + 0.5) * sx[..., None],
            crop[..., None, 1] + (xy[..., 1] + 0.5) * sy[..., None],
        ],
        -1,
    )


def render_benchmark(pred: Predictions, params: RenderParams | None = None, seed: int = 0) -> HeatmapData:
    """Heatmaps + idealised features from a predictions file with ``keypoints2d_gt``.

    See :class:`RenderParams`.  Deterministic given ``seed`` (noise) and ``code_seed``.
    """
    from ..simulate import ERR_MISSED, ERR_OUTLIER, ERR_SWAP_BODY, ERR_SWAP_LIMB

    p = params or RenderParams()
    if pred.keypoints2d_gt is None:
        raise InputError(
            "make-heatmaps: the predictions file has no 'keypoints2d_gt' (true 2D keypoints); the "
            "benchmark renders features at the true locations (use `ppp simulate` output)"
        )
    p.validate()
    from ..simulate import check_seed

    check_seed(seed)
    F, V, J, _ = pred.keypoints2d.shape
    need = p.bytes_needed(F, V, J)
    if need > RENDER_MAX_BYTES:
        raise InputError(
            f"size: {p.size} x {p.size} cells for {F} frames x {V} views x ({J} joints + {p.channels} channels) "
            f"would need {_gib(need):.3g} GiB (limit {_gib(RENDER_MAX_BYTES):g} GiB); use a smaller size, fewer "
            f"channels or fewer frames (stride / max_frames)"
        )
    H = W = int(p.size)
    rng = np.random.default_rng(seed)
    gt = pred.keypoints2d_gt
    crop = boxes_from_keypoints(gt, np.stack([c.image_size for c in pred.rig.cameras]), margin=p.margin, aspect=1.0)
    det = image_to_cells(pred.keypoints2d, crop, H, W)
    det = np.clip(det, 0.0, W - 1.0)  # a detector sees only its crop
    conf = np.where(np.isfinite(det).all(-1), pred.confidence, 0.0).astype(np.float32)
    hm = _gauss_maps(det, H, W, p.sigma) * conf[..., None, None]
    if p.heatmap_noise > 0:
        hm += np.abs(rng.standard_normal(hm.shape, dtype=np.float32)) * np.float32(p.heatmap_noise)
    feats = None
    if p.channels > 0:
        codes = joint_codes(J, p.channels, p.code_seed).astype(np.float32)  # (J, C)
        g = np.ones((F, V, J), np.float32)
        flags = pred.extra.get("sim_errors")
        if flags is not None:
            gross = (np.asarray(flags) & (ERR_OUTLIER | ERR_SWAP_LIMB | ERR_SWAP_BODY | ERR_MISSED)) != 0
            g = np.where(gross, np.float32(p.occluded_gain), g)
        gcell = image_to_cells(gt, crop, H, W)
        feats = np.empty((F, V, p.channels, H, W), np.float32)
        for f0 in range(0, F, 64):  # chunks keep the (f, V, J, H, W) blobs small
            sl = slice(f0, min(F, f0 + 64))
            blobs = _gauss_maps(gcell[sl], H, W, p.feature_sigma) * g[sl, ..., None, None]
            feats[sl] = np.einsum("fvjhw,jc->fvchw", blobs, codes)
        if p.feature_noise > 0:
            feats += rng.standard_normal(feats.shape, dtype=np.float32) * np.float32(p.feature_noise)
    kp = cells_to_image(det, crop, H, W)
    kp = np.where(np.isfinite(pred.keypoints2d).all(-1, keepdims=True), kp, np.nan)
    extra = {}
    if "sim_errors" in pred.extra:
        extra["sim_errors"] = np.asarray(pred.extra["sim_errors"])
    meta = {"benchmark": True, "render": p.to_dict(), "seed": int(seed), "source_meta": pred.meta}
    return HeatmapData(
        hm,
        crop,
        pred.rig,
        pred.skeleton,
        feats,
        gt,
        pred.joints3d_gt,
        kp,
        pred.subject,
        pred.action,
        pred.frame_index,
        pred.fps,
        extra,
        meta,
    )
