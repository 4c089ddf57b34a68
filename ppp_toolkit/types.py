"""The toolkit's domain types: 3D :class:`Poses` and 2D :class:`Predictions`.

Plain containers of numpy arrays (axes in the order F frames, V views, J joints, then
coordinates; millimetres inside the library), with the validation that is about the type
(shapes, finite values, confidences in [0, 1], per-frame labels) and raises
:class:`~ppp_toolkit.errors.InputError` naming the object (or file), the key, the expected
and the actual shape.  Reading and writing files lives in :mod:`ppp_toolkit.io.formats`
(which re-exports these names); the file keys are documented in ``data_specs/poses.md``
and ``data_specs/predictions.md``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .cameras import Rig
from .errors import InputError
from .skeleton import Skeleton


# ---------------------------------------------------------------------- array checks
def per_frame_labels(d, key, F, path, kind):
    """Per-frame labels ``d[key] (F,)`` as str (``kind="str"``) or int64 (``"int"``); None if absent."""
    if key not in d:
        return None
    a = d[key]
    if a.shape != (F,):
        raise InputError(f"{path}: key '{key}': expected shape ({F},) (one per frame), got {a.shape}")
    if kind == "str":
        return a.astype(str)
    if not np.issubdtype(a.dtype, np.integer):
        raise InputError(f"{path}: key '{key}': expected integers, got dtype {a.dtype}")
    return a.astype(np.int64)


def float_array(d, key, shape, path, allow_nan=True, value_range: list | None = None, check_values: bool = True):
    """Fetch ``d[key]`` and check its shape against ``shape`` (None = any size).
    ``value_range``: a list, set to ``[min, max]`` of the values ignoring NaN when NaN is
    allowed (the infinity check's reductions; :func:`nan_min_max`).  ``check_values=False``:
    the dtype and shape only (the caller checks the values: :func:`check_points`)."""
    if key not in d:
        raise InputError(f"{path}: missing key '{key}' (expected shape {fmt_shape(shape)})")
    a = d[key]
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise InputError(f"{path}: key '{key}': expected a float array, got dtype {a.dtype}")
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        raise InputError(f"{path}: key '{key}': expected shape {fmt_shape(shape)}, got {a.shape}")
    a = a.astype(np.float64, copy=False)  # the array was just read: no need to copy it again
    if not check_values:
        return a
    if not allow_nan and not np.all(np.isfinite(a)):
        raise InputError(f"{path}: key '{key}': contains NaN or infinite values")
    if allow_nan:
        lo, hi = nan_min_max(a)
        if lo == -np.inf or hi == np.inf:
            raise _infinite(path, key)
        if value_range is not None:
            value_range[:] = [lo, hi]
    return a


def _infinite(path, key) -> InputError:
    return InputError(f"{path}: key '{key}': contains infinite values (use NaN for missing)")


def nan_min_max(a: np.ndarray) -> tuple[float, float]:
    """``(min, max)`` of a float array ignoring NaN (NaN, NaN if empty or all NaN): two
    vectorised reductions over the array, no temporary copy."""
    if a.size == 0:
        return float("nan"), float("nan")
    with np.errstate(invalid="ignore"):
        return float(np.fmin.reduce(a, axis=None)), float(np.fmax.reduce(a, axis=None))


def has_inf(a: np.ndarray) -> bool:
    """Whether a float array holds +-inf (NaN ignored), without a temporary array."""
    lo, hi = nan_min_max(a)
    return lo == -np.inf or hi == np.inf


def missing_keypoints(kp: np.ndarray) -> np.ndarray:
    """``(...)`` bool: keypoints of ``kp (..., C)`` with any coordinate NaN."""
    kp = np.asarray(kp)
    if kp.shape[-1] == 0:
        return np.zeros(kp.shape[:-1], bool)
    m = np.isnan(kp[..., 0])
    for i in range(1, kp.shape[-1]):
        m |= np.isnan(kp[..., i])
    return m


def fmt_shape(shape):
    """``(None, 3)`` -> ``"(*, 3)"`` for messages."""
    return "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"


def check_fps(d, path) -> float:
    """``d["fps"]`` as a positive float (30 if absent)."""
    if "fps" not in d:
        return 30.0
    a = np.asarray(d["fps"])
    if a.ndim != 0 or not np.issubdtype(a.dtype, np.number):
        raise InputError(
            f"{path}: key 'fps': expected a number (frames per second), got dtype {a.dtype} shape {a.shape}"
        )
    f = float(a)
    if not np.isfinite(f) or f <= 0:
        raise InputError(f"{path}: key 'fps': expected a positive number, got {f}")
    return f


def check_array(path, key, a, shape, allow_nan=True) -> np.ndarray:
    """Validate an array about to be written (same rules as reading)."""
    try:
        a = np.asarray(a, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{path}: key '{key}': expected a float array, got {type(a).__name__}") from None
    return float_array({key: a}, key, shape, path, allow_nan)


def check_labels(path, obj, F) -> dict:
    """Validated ``subject``, ``action`` (str) and ``frame_index`` (int) of ``obj``, each ``(F,)`` or None."""
    out = {}
    for key, kind in (("subject", "str"), ("action", "str"), ("frame_index", "int")):
        v = getattr(obj, key)
        out[key] = None if v is None else per_frame_labels({key: np.asarray(v)}, key, F, path, kind)
    return out


#: confidences up to this are accepted and clipped to 1 (real OpenPose heatmap peaks exceed 1,
#: e.g. 1.04); above it a confidence file is refused (data_specs/predictions.md)
CONFIDENCE_CLIP_MAX = 1.1
#: largest distance from the world origin of a plausible 3D joint, mm (100 m); beyond it a
#: coordinate is invalid data, refused with the file, key, frame and joint (data_specs/poses.md)
WORLD_BOUND_MM = 1e5


def confidence_clipped(conf) -> int:
    """How many confidences lie in (1, :data:`CONFIDENCE_CLIP_MAX`] (clipped to 1 when read)."""
    with np.errstate(invalid="ignore"):
        return int(np.count_nonzero(np.asarray(conf) > 1))


def check_confidence(path, conf, kp, *, missing=None, inplace: bool = False, value_range=None) -> np.ndarray:
    """Confidence ``(F, V, J)`` in [0, 1]; NaN -> 0; 0 where a keypoint is NaN.

    Values in (1, :data:`CONFIDENCE_CLIP_MAX`] are clipped to 1 (count them with
    :func:`confidence_clipped`); values below 0 or above the bound are refused.
    ``missing``: :func:`missing_keypoints` of ``kp`` when the caller has it already;
    ``inplace``: ``conf`` is a fresh float64 array the result may overwrite (a reader's);
    ``value_range``: :func:`nan_min_max` of ``conf`` when the caller has it already."""
    lo, hi = nan_min_max(conf) if value_range is None else value_range
    check_confidence_range(path, lo, hi)
    missing = missing_keypoints(kp) if missing is None else missing
    out = conf if inplace and isinstance(conf, np.ndarray) and conf.dtype == np.float64 else np.array(conf, float)
    if hi > 1:
        np.minimum(out, 1.0, out=out)
    zero = np.isnan(out)
    zero |= missing
    np.copyto(out, 0.0, where=zero)
    return out


def load_point_checks() -> None:
    """Load :func:`check_points`' compiled twin from numba's disk cache (on a fresh install:
    compile it), on an empty problem with the argument types :func:`check_points` passes, so
    that a call afterwards does not wait for it.  The first compiled call of a process also
    sets numba's compiler up (~0.4 s): a streamed triangulate does it on its own thread while
    its first tasks read their frames (:func:`ppp_toolkit.stream.run_ahead`'s ``meanwhile``)."""
    from .types_kernels import scan_fix_points

    scan_fix_points(np.zeros((0, 2)), np.zeros(0))


def check_points(path, kp: np.ndarray, conf: np.ndarray | None, compiled: bool = False):
    """The read checks of 2D keypoints ``kp (F, V, J, 2)`` and confidences ``conf (F, V, J)``
    (float64 arrays of a read, shapes checked; None = every confidence 1), after which they are
    a :class:`Predictions`' arrays: :class:`InputError` for a +-inf coordinate or confidence
    (NaN marks a missing value) and for confidences outside [0, :data:`CONFIDENCE_CLIP_MAX`];
    then a point with a NaN coordinate gets both NaN and confidence 0, a NaN confidence 0,
    confidences in (1, 1.1] are clipped to 1.  Returns ``(kp, conf, n_clipped)``; the arrays
    are fixed in place where writeable (else copies).  ``compiled``: one pass of the numba
    twin (:func:`ppp_toolkit.types_kernels.scan_fix_points`) instead of numpy's reductions and
    masks; the same arrays, bit for bit, and the same messages."""
    F, V, J = kp.shape[:3]
    conf = np.ones((F, V, J)) if conf is None else conf
    if compiled:
        from .types_kernels import scan_fix_points

        kp = kp if kp.flags.writeable and kp.flags.c_contiguous else np.array(kp, np.float64)
        conf = conf if conf.flags.writeable and conf.flags.c_contiguous else np.array(conf, np.float64)
        # (fixes the arrays as it checks them: on an error below they are dropped)
        kp_inf, lo, hi, n_clipped = scan_fix_points(kp.reshape(-1, 2), conf.reshape(-1))
    else:
        kp_inf = has_inf(kp)
        lo, hi = nan_min_max(conf)
    if kp_inf:
        raise _infinite(path, "keypoints2d")
    if lo == -np.inf or hi == np.inf:
        raise _infinite(path, "confidence")
    check_confidence_range(path, lo, hi)
    if compiled:
        return kp, conf, int(n_clipped)
    missing = missing_keypoints(kp)
    n_clipped = confidence_clipped(conf) if hi > 1 else 0
    kp = kp if kp.flags.writeable else kp.copy()
    conf = check_confidence(path, conf, kp, missing=missing, inplace=conf.flags.writeable, value_range=(lo, hi))
    if missing.any():
        kp[missing] = np.nan  # a keypoint with one NaN coordinate is missing: both NaN
    return kp, conf, n_clipped


def check_confidence_range(path, lo: float, hi: float) -> None:
    """:class:`InputError` unless the confidences' ``lo, hi`` (NaN ignored; NaN = none) lie in
    [0, :data:`CONFIDENCE_CLIP_MAX`]."""
    if lo == lo and (lo < 0 or hi > CONFIDENCE_CLIP_MAX):
        raise InputError(
            f"{path}: key 'confidence': values must lie in [0, 1] (up to {CONFIDENCE_CLIP_MAX:g} is accepted "
            f"and clipped to 1), got min {lo:g}, max {hi:g}"
        )


def beyond_world_bound(X, bound: float = WORLD_BOUND_MM) -> np.ndarray:
    """``(..., J)`` bool: points of ``X (..., J, 3)`` (mm) farther than ``bound`` from the origin."""
    X = np.asarray(X, dtype=float)
    if not _may_exceed(X, bound):
        return np.zeros(X.shape[:-1], bool)
    with np.errstate(all="ignore"):
        far = np.abs(X).max(-1) > bound  # cheap test first (|x|_inf <= |x|_2)
        if far.any():
            far &= np.sqrt((X * X).sum(-1)) > bound
    return far


def _may_exceed(X: np.ndarray, bound: float) -> bool:
    """False when no coordinate of ``X`` exceeds ``bound`` in absolute value (NaN ignored):
    then no point is farther than ``bound`` (two reductions, no temporary array)."""
    lo, hi = nan_min_max(X)
    return bool(hi > bound or lo < -bound)


def check_world_bound(
    path, key, X, joint_names=None, bound: float = WORLD_BOUND_MM, units: str = "mm", value_range=None
) -> None:
    """Refuse 3D points ``X (..., J, 3)`` (mm) farther than ``bound`` from the origin (NaN ignored):
    :class:`InputError` naming the file, the key, the first such frame and joint and the bound.
    ``value_range``: ``(min, max)`` of ``X``'s coordinates (mm, NaN ignored) when the caller has it."""
    X = np.asarray(X, dtype=float)
    if value_range is not None:
        lo, hi = value_range
        if not (hi > bound or lo < -bound):
            return
    if X.size == 0 or not _may_exceed(X, bound):
        return
    with np.errstate(all="ignore"):
        far = np.abs(X).max(-1) > bound  # cheap test first (|x|_inf <= |x|_2)
        if not far.any():
            return
        far &= np.sqrt((X * X).sum(-1)) > bound
    if not far.any():
        return
    idx = np.argwhere(far)[0]
    n = int(far.sum())
    where = ", ".join(f"{ax} {int(i)}" for ax, i in zip(("frame", "view")[: X.ndim - 2], idx[:-1]))
    j = int(idx[-1])
    jn = f" ({joint_names[j]})" if joint_names is not None and j < len(joint_names) else ""
    d = float(np.linalg.norm(X[tuple(idx)]))
    raise InputError(
        f"{path}: key '{key}': {where + ', ' if where else ''}joint {j}{jn}: {d:.3g} mm from the origin exceeds "
        f"the physical bound {bound:g} mm ({n} such point(s)); not a plausible world coordinate "
        f"(file units {units}; see data_specs/poses.md)"
    )


# ---------------------------------------------------------------------- types
@dataclass
class Poses:
    """3D poses ``joints3d (F, J, 3)`` in millimetres, with per-frame labels.

    ``extra`` holds further arrays (e.g. ``filled (F, J)``, ``reproj_error (F, J)``);
    ``meta`` a JSON-able dict (e.g. method, lambdas); ``provenance`` the record of how the
    file was made.
    """

    joints3d: np.ndarray
    skeleton: Skeleton
    fps: float = 30.0
    subject: np.ndarray | None = None
    action: np.ndarray | None = None
    frame_index: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        return self.joints3d.shape[0]

    def labels(self, key: str) -> np.ndarray:
        """Per-frame labels ``(F,)`` for 'subject' or 'action' ('all' if absent)."""
        v = getattr(self, key)
        return v if v is not None else np.full(self.n_frames, "all")

    def select(self, mask) -> "Poses":
        sel = lambda a: None if a is None else a[mask]
        extra = {
            k: v[mask] if isinstance(v, np.ndarray) and v.shape[:1] == (self.n_frames,) else v
            for k, v in self.extra.items()
        }
        return Poses(
            self.joints3d[mask],
            self.skeleton,
            self.fps,
            sel(self.subject),
            sel(self.action),
            sel(self.frame_index),
            extra,
            dict(self.meta),
            dict(self.provenance),
        )


def validate_poses(poses: Poses, path="<poses>") -> None:
    """Raise :class:`InputError` if ``poses`` cannot be written as a valid poses file."""
    j = check_array(path, "joints3d", poses.joints3d, (None, None, 3))
    F, J, _ = j.shape
    if not isinstance(poses.skeleton, Skeleton):
        raise InputError(f"{path}: key 'skeleton': expected a Skeleton, got {type(poses.skeleton).__name__}")
    if poses.skeleton.n_joints != J:
        raise InputError(
            f"{path}: key 'joints3d': skeleton '{poses.skeleton.name}' has {poses.skeleton.n_joints} joints, got J = {J}"
        )
    check_fps({"fps": np.float64(poses.fps)}, path)
    check_labels(path, poses, F)


@dataclass
class Predictions:
    """2D predictions for ``triangulate``.

    ``keypoints2d (F, V, J, 2)`` pixels (NaN = missing), ``confidence (F, V, J)`` in [0, 1]
    (0 where NaN), the rig (``t`` in ``rig.units``), optional ground truth
    ``joints3d_gt (F, J, 3)`` in mm and ``keypoints2d_gt (F, V, J, 2)``.
    """

    keypoints2d: np.ndarray
    confidence: np.ndarray
    rig: Rig
    skeleton: Skeleton
    joints3d_gt: np.ndarray | None = None
    keypoints2d_gt: np.ndarray | None = None
    subject: np.ndarray | None = None
    action: np.ndarray | None = None
    frame_index: np.ndarray | None = None
    fps: float = 30.0
    extra: dict = field(default_factory=dict)
    meta: dict = field(default_factory=dict)
    provenance: dict = field(default_factory=dict)

    @property
    def shape(self):
        return self.keypoints2d.shape

    def gt_poses(self) -> Poses | None:
        if self.joints3d_gt is None:
            return None
        return Poses(self.joints3d_gt, self.skeleton, self.fps, self.subject, self.action, self.frame_index)


def validate_predictions(p: Predictions, path="<predictions>") -> np.ndarray:
    """Raise :class:`InputError` if ``p`` cannot be written as a valid predictions file.

    Returns the confidence to write ``(F, V, J)`` (1 where ``p.confidence`` is None, 0
    where a keypoint is NaN).
    """
    kp = check_array(path, "keypoints2d", p.keypoints2d, (None, None, None, 2))
    F, V, J, _ = kp.shape
    if not isinstance(p.rig, Rig):
        raise InputError(f"{path}: key 'rig': expected a Rig, got {type(p.rig).__name__}")
    if len(p.rig) != V:
        raise InputError(f"{path}: key 'K': rig has {len(p.rig)} cameras but keypoints2d has V = {V} views")
    if p.skeleton.n_joints != J:
        raise InputError(
            f"{path}: key 'keypoints2d': skeleton '{p.skeleton.name}' has {p.skeleton.n_joints} joints, got J = {J}"
        )
    conf = np.ones((F, V, J)) if p.confidence is None else check_array(path, "confidence", p.confidence, (F, V, J))
    conf = check_confidence(path, conf, kp)
    if p.joints3d_gt is not None:
        check_array(path, "joints3d_gt", p.joints3d_gt, (F, J, 3))
    if p.keypoints2d_gt is not None:
        check_array(path, "keypoints2d_gt", p.keypoints2d_gt, (F, V, J, 2))
    check_fps({"fps": np.float64(p.fps)}, path)
    check_labels(path, p, F)
    return conf
