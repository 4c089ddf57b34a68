"""From videos to 2D keypoints: decode each camera's video (OpenCV), run MediaPipe BlazePose
on every frame, write OpenPose-style JSON (one folder per camera, one file per frame) that
every command reading OpenPose folders takes unchanged (``--keypoints blazepose33``).

Needs the optional extra ``detect`` (``pip install "ppp_toolkit[detect]"``: mediapipe
0.10.14, whose wheel bundles the BlazePose models, and opencv-python-headless).  Without
it :func:`require_detector` raises :class:`~ppp_toolkit.errors.MissingDependencyError`
with the install command.  The library never prints: progress goes to a callback, the
warnings are returned.

Rules (``data_specs/detect.md``)
--------------------------------
- **Frames are matched by index**: frame ``k`` of every video is frame ``k`` of the rig.
  Videos whose frame counts or frame rates disagree are refused before any work
  (:class:`~ppp_toolkit.errors.InputError`), and again after decoding if a container's
  declared count was wrong.
- **Pixels are kept as decoded**: keypoints are in the pixels of the decoded video
  (``u = x_norm * width``, ``v = y_norm * height``, MediaPipe's normalised coordinates);
  nothing is rescaled to the calibration's ``size``.  With a rig, a video whose
  ``width x height`` differs from the calibration's gives a warning (the Pose2Sim demo's
  cam01/cam02 are 1080 wide, the calibration says 1088; rescaling x by 1088/1080 fits
  neither camera clearly better, ``reports/detect.md``).
- **One person per view**: BlazePose (``mp.solutions.pose``, video mode) finds one person,
  then tracks it from frame to frame; it re-detects only when the track is lost.  With
  several people it follows the first one it locked onto, per view independently.
- **Confidence** = the landmark's ``visibility`` in [0, 1]; a frame without a person
  writes ``"people": []``.
- File names follow the OpenPose demo: ``<video stem>_json/<video stem>_<12-digit frame>_keypoints.json``.
"""

from __future__ import annotations

import json
import os
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .errors import InputError, MissingDependencyError

__all__ = [
    "INSTALL_HINT",
    "LAYOUT",
    "N_LANDMARKS",
    "DetectParams",
    "VideoInfo",
    "CameraDetections",
    "DetectRun",
    "require_detector",
    "probe_videos",
    "check_videos",
    "camera_folder",
    "frame_file",
    "openpose_frame",
    "PoseDetector",
    "iter_frames",
    "detect_video",
    "detect_videos",
    "person_boxes",
]

#: the install command of the optional extra (one line, shown by the CLI)
INSTALL_HINT = 'pip install "ppp_toolkit[detect]"  (mediapipe==0.10.14 + opencv-python-headless)'
#: the keypoint layout of the JSON written here (``ppp_toolkit/data/keypoint_layouts/blazepose33.json``)
LAYOUT = "blazepose33"
N_LANDMARKS = 33
#: relative tolerance of the frame-rate check
FPS_RTOL = 1e-3


def require_detector():
    """Return ``(mediapipe, cv2)`` or raise :class:`MissingDependencyError` naming the extra."""
    try:
        import cv2
    except ImportError:
        raise MissingDependencyError(
            f"`ppp detect` needs OpenCV and MediaPipe, which are not installed; install the `detect` extra: {INSTALL_HINT}"
        ) from None
    os.environ.setdefault("GLOG_minloglevel", "2")  # MediaPipe's C++ start-up log lines
    import warnings

    # MediaPipe 0.10.14 calls a protobuf API that protobuf 4.25 deprecates, on every first process();
    # this one message only (catch_warnings is not thread-safe, the cameras run in threads)
    warnings.filterwarnings("ignore", message=r"SymbolDatabase\.GetPrototype\(\) is deprecated", category=UserWarning)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import mediapipe as mp
        mp.solutions.pose  # noqa: B018 (the legacy solutions API bundles the models in 0.10.14)
    except (ImportError, AttributeError):
        raise MissingDependencyError(
            f"`ppp detect` needs MediaPipe 0.10.14 (its wheel bundles the BlazePose models), which is not "
            f"installed; install the `detect` extra: {INSTALL_HINT}"
        ) from None
    return mp, cv2


def _require_cv2():
    try:
        import cv2
    except ImportError:
        raise MissingDependencyError(
            f"reading videos needs OpenCV, which is not installed; install the `detect` extra: {INSTALL_HINT}"
        ) from None
    return cv2


@dataclass(frozen=True)
class DetectParams:
    """Every setting of the detector (written into the output's ``detect.json``).

    ``model_complexity``: BlazePose model (1 = "full", the one bundled in the 0.10.14
    wheel; 0 and 2 are downloaded by MediaPipe on first use); ``min_detection_confidence``,
    ``min_tracking_confidence``: MediaPipe's thresholds; ``smooth_landmarks``: MediaPipe's
    temporal landmark filter (video mode); ``static_image_mode``: detect afresh on every
    frame instead of tracking; ``workers``: cameras processed at once (0 = one thread per
    camera, at most the CPU count); ``max_frames``: stop after this many frames (None = all).
    """

    model_complexity: int = 1
    min_detection_confidence: float = 0.5
    min_tracking_confidence: float = 0.5
    smooth_landmarks: bool = True
    static_image_mode: bool = False
    workers: int = 0
    max_frames: int | None = None

    def validate(self) -> None:
        if self.model_complexity not in (0, 1, 2):
            raise InputError(f"model_complexity: expected 0, 1 or 2, got {self.model_complexity}")
        for k in ("min_detection_confidence", "min_tracking_confidence"):
            v = getattr(self, k)
            if not (0.0 <= float(v) <= 1.0):
                raise InputError(f"{k}: expected a value in [0, 1], got {v}")
        if int(self.workers) != self.workers or self.workers < 0:
            raise InputError(f"workers: expected an integer >= 0 (0 = one per camera), got {self.workers}")
        if self.max_frames is not None and (int(self.max_frames) != self.max_frames or self.max_frames < 1):
            raise InputError(f"max_frames: expected an integer >= 1, got {self.max_frames}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class VideoInfo:
    """What OpenCV says about a video: ``frames`` (declared count), ``fps``, ``width``, ``height`` px."""

    path: Path
    frames: int
    fps: float
    width: int
    height: int


@dataclass
class CameraDetections:
    """One camera's detections: ``keypoints (F, 33, 2)`` px (NaN = no person), ``scores (F, 33)``
    (visibility; 0 = no person), the ``folder`` written, ``seconds`` and ``fps`` of detection."""

    video: Path
    folder: Path
    keypoints: np.ndarray
    scores: np.ndarray
    seconds: float
    frames_per_second: float

    @property
    def detected_frames(self) -> int:
        return int(np.isfinite(self.keypoints[..., 0]).any(-1).sum())


@dataclass
class DetectRun:
    """What :func:`detect_videos` did: per camera its detections, the videos' info, the
    ``warnings`` (one line each, for the caller to show), the wall time, the manifest path."""

    cameras: list[CameraDetections]
    videos: list[VideoInfo]
    warnings: list[str] = field(default_factory=list)
    seconds: float = 0.0
    workers: int = 1
    manifest: Path | None = None

    @property
    def folders(self) -> list[Path]:
        return [c.folder for c in self.cameras]

    @property
    def n_frames(self) -> int:
        return int(self.cameras[0].keypoints.shape[0]) if self.cameras else 0


# ---------------------------------------------------------------------- videos
def probe_videos(videos) -> list[VideoInfo]:
    """Open every video with OpenCV and read its frame count, rate and size (no decoding)."""
    cv2 = _require_cv2()
    out = []
    for v in videos:
        p = Path(v)
        if not p.exists():
            raise InputError(f"{p}: no such video file")
        if p.is_dir():
            raise InputError(f"{p}: is a directory, expected a video file")
        cap = cv2.VideoCapture(str(p))
        try:
            if not cap.isOpened():
                raise InputError(f"{p}: OpenCV cannot open this file as a video")
            n = int(round(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
            fps = float(cap.get(cv2.CAP_PROP_FPS))
            w = int(round(cap.get(cv2.CAP_PROP_FRAME_WIDTH)))
            h = int(round(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        finally:
            cap.release()
        if n <= 0 or w <= 0 or h <= 0:
            raise InputError(f"{p}: not a readable video (OpenCV reports {n} frames of {w} x {h} px)")
        out.append(VideoInfo(p, n, fps, w, h))
    return out


def check_videos(infos: list[VideoInfo], rig=None) -> list[str]:
    """Refuse videos that cannot be matched frame by frame; return warnings.

    Raises :class:`InputError` when the frame counts or the frame rates differ (frames are
    matched by index), or when ``rig`` has another number of cameras.  Returns one warning
    per video whose size differs from its calibrated camera's ``image_size`` (the rule:
    pixels are kept as decoded).
    """
    if not infos:
        raise InputError("no video given: give one video per camera")
    names = [i.path.name for i in infos]
    if len(set(Path(i.path).resolve() for i in infos)) != len(infos):
        raise InputError("the same video is given twice; give one video per camera")
    counts = [i.frames for i in infos]
    if len(set(counts)) > 1:
        raise InputError(
            "frame counts differ between the videos ("
            + ", ".join(f"{n} {c}" for n, c in zip(names, counts))
            + "); frames are matched by index across cameras: trim the videos to the same frames"
        )
    rates = [i.fps for i in infos]
    if any(not np.isfinite(r) or r <= 0 for r in rates) or (max(rates) - min(rates)) > FPS_RTOL * max(rates):
        raise InputError(
            "frame rates differ between the videos ("
            + ", ".join(f"{n} {r:g} fps" for n, r in zip(names, rates))
            + "); frames are matched by index across cameras: give videos recorded at one rate"
        )
    warnings = []
    if rig is not None:
        if len(rig) != len(infos):
            raise InputError(
                f"rig: the calibration has {len(rig)} cameras ({', '.join(rig.names)}) but {len(infos)} videos "
                "were given; give one video per camera, in the calibration's order"
            )
        for i, cam in zip(infos, rig.cameras):
            w, h = cam.image_size
            if np.isfinite(w) and np.isfinite(h) and (int(round(w)) != i.width or int(round(h)) != i.height):
                warnings.append(
                    f"{i.path.name}: the video is {i.width} x {i.height} px but camera '{cam.name}' is calibrated "
                    f"for {w:.0f} x {h:.0f}; keypoints are kept in the decoded video's pixels (no rescaling)"
                )
    return warnings


def camera_folder(out, video) -> Path:
    """The JSON folder of a video: ``<out>/<video stem>_json`` (as the OpenPose demo names it)."""
    return Path(out) / f"{Path(video).stem}_json"


def frame_file(video, k: int) -> str:
    """The JSON file name of frame ``k``: ``<stem>_<k:012d>_keypoints.json`` (OpenPose's name;
    ``read_openpose`` takes the last run of digits as the frame index)."""
    return f"{Path(video).stem}_{int(k):012d}_keypoints.json"


def openpose_frame(keypoints: np.ndarray, scores: np.ndarray) -> dict:
    """One frame's OpenPose JSON: ``keypoints (33, 2)`` px and ``scores (33,)``; no person
    (NaN keypoints) -> ``"people": []``."""
    kp = np.asarray(keypoints, float)
    if not np.isfinite(kp).any():
        return {"version": 1.3, "people": []}
    sc = np.asarray(scores, float)
    flat = []
    for (x, y), s in zip(kp, sc):
        if np.isfinite(x) and np.isfinite(y):
            flat += [round(float(x), 3), round(float(y), 3), round(float(np.clip(s, 0.0, 1.0)), 5)]
        else:
            flat += [0.0, 0.0, 0.0]
    return {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": flat}]}


def iter_frames(video, max_frames: int | None = None):
    """Yield ``(k, frame)`` BGR ``(H, W, 3)`` uint8 frames of a video, in order."""
    cv2 = _require_cv2()
    cap = cv2.VideoCapture(str(video))
    if not cap.isOpened():
        raise InputError(f"{video}: OpenCV cannot open this file as a video")
    k = 0
    try:
        while max_frames is None or k < max_frames:
            ok, frame = cap.read()
            if not ok:
                break
            yield k, frame
            k += 1
    finally:
        cap.release()


class PoseDetector:
    """BlazePose on one stream of frames (keeps its track from frame to frame); use one per camera.

    ``detect(frame_bgr)`` -> ``(keypoints (33, 2) px, scores (33,))`` (NaN / 0 when no person).
    """

    def __init__(self, params: DetectParams | None = None):
        mp, cv2 = require_detector()
        self.params = params or DetectParams()
        self._cv2 = cv2
        p = self.params
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self._pose = mp.solutions.pose.Pose(
                static_image_mode=p.static_image_mode,
                model_complexity=p.model_complexity,
                smooth_landmarks=p.smooth_landmarks,
                min_detection_confidence=p.min_detection_confidence,
                min_tracking_confidence=p.min_tracking_confidence,
            )

    def detect(self, frame_bgr: np.ndarray):
        import warnings

        h, w = frame_bgr.shape[:2]
        rgb = self._cv2.cvtColor(frame_bgr, self._cv2.COLOR_BGR2RGB)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # protobuf's GetPrototype deprecation, once per process
            r = self._pose.process(rgb)
        if r.pose_landmarks is None:
            return np.full((N_LANDMARKS, 2), np.nan), np.zeros(N_LANDMARKS)
        lm = r.pose_landmarks.landmark
        kp = np.array([[p.x * w, p.y * h] for p in lm], dtype=float)
        sc = np.clip(np.array([p.visibility for p in lm], dtype=float), 0.0, 1.0)
        return kp, sc

    def close(self):
        self._pose.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def detect_video(video, params: DetectParams | None = None, progress=None):
    """BlazePose on every frame of one video.

    Returns ``(keypoints (F, 33, 2) px NaN = no person, scores (F, 33), seconds)``.
    ``progress(frames_done)`` after each frame.
    """
    params = params or DetectParams()
    kps, scs = [], []
    t0 = time.perf_counter()
    with PoseDetector(params) as det:
        for k, frame in iter_frames(video, params.max_frames):
            kp, sc = det.detect(frame)
            kps.append(kp)
            scs.append(sc)
            if progress is not None:
                progress(k + 1)
    sec = time.perf_counter() - t0
    if not kps:
        raise InputError(f"{video}: no frame could be decoded")
    return np.stack(kps), np.stack(scs), sec


def _check_outputs(out: Path, folders: list[Path], videos, n_frames: int) -> None:
    from .io.paths import check_outputs

    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"out {out}: is a file; give a folder for the JSON folders")
    check_outputs({"out": out}, list(videos), folders=("out",))
    for v, d in zip(videos, folders):
        for x in videos:
            if d.resolve() == Path(x).resolve():
                raise InputError(f"out {out}: {d} is also an input; choose another folder")
        if d.exists() and not d.is_dir():
            raise InputError(f"out {out}: {d} is a file, not a folder; choose another folder")
        if d.is_dir():
            ours = {frame_file(v, k) for k in range(n_frames)}
            stale = sorted(f.name for f in d.glob("*.json") if f.name not in ours)
            if stale:
                raise InputError(
                    f"out {out}: {d} already holds {len(stale)} JSON file(s) this run would not replace "
                    f"(e.g. {stale[0]}); they would be read as frames: choose another folder or remove them"
                )


def detect_videos(
    videos,
    out,
    params: DetectParams | None = None,
    rig=None,
    progress=None,
) -> DetectRun:
    """Detect 2D keypoints in one video per camera and write OpenPose JSON folders.

    Args:
        videos: one video per camera (in the calibration's order when ``rig`` is given).
        out: the folder that receives ``<stem>_json/`` per camera and ``detect.json`` (the
            manifest: videos with SHA-256, sizes, frame rate, parameters, warnings, timing).
        params: :class:`DetectParams`.
        rig: a :class:`~ppp_toolkit.cameras.Rig` or a calibration file: checks the camera
            count and compares image sizes (warnings).
        progress: ``progress(camera_index, frames_done, frames_total)``, called from the
            worker threads.

    Returns:
        :class:`DetectRun`.  Every file is written atomically, all together at the end
        (nothing on error).  Raises :class:`InputError` for mismatched videos and
        :class:`MissingDependencyError` without the ``detect`` extra.
    """
    from .io.atomic import atomic_group, atomic_write_text
    from .io.store import provenance

    params = params or DetectParams()
    params.validate()
    vids = [Path(v) for v in (videos if isinstance(videos, (list, tuple)) else [videos])]
    rig_path = None
    if rig is not None and not hasattr(rig, "cameras"):
        from .io.rigfiles import read_any_rig

        rig_path = Path(rig)
        if rig_path.is_dir():
            raise InputError(f"rig {rig_path}: is a directory, expected a calibration file")
        rig = read_any_rig(rig_path)[0]
    infos = probe_videos(vids)
    warnings = check_videos(infos, rig)
    n_decl = infos[0].frames if params.max_frames is None else min(infos[0].frames, params.max_frames)
    stems = [v.stem for v in vids]
    if len(set(stems)) != len(stems):
        raise InputError(
            "two videos have the same name (" + ", ".join(stems) + "); their JSON folders would collide: rename one"
        )
    out = Path(out)
    folders = [camera_folder(out, v) for v in vids]
    _check_outputs(out, folders, vids, n_decl)
    require_detector()

    V = len(vids)
    workers = params.workers or min(V, os.cpu_count() or 1)
    lock = threading.Lock()

    def one(v: int):
        cb = None
        if progress is not None:

            def cb(k, v=v):
                with lock:
                    progress(v, k, n_decl)

        return detect_video(vids[v], params, cb)

    t0 = time.perf_counter()
    if workers <= 1 or V == 1:
        results = [one(v) for v in range(V)]
    else:
        with ThreadPoolExecutor(max_workers=workers) as ex:
            results = list(ex.map(one, range(V)))
    seconds = time.perf_counter() - t0
    decoded = [r[0].shape[0] for r in results]
    if len(set(decoded)) > 1:
        raise InputError(
            "decoded frame counts differ between the videos ("
            + ", ".join(f"{v.name} {n}" for v, n in zip(vids, decoded))
            + ", although the files declare "
            + str(infos[0].frames)
            + "); frames are matched by index across cameras"
        )
    cams = [
        CameraDetections(vids[v], folders[v], r[0], r[1], r[2], r[0].shape[0] / r[2] if r[2] > 0 else float("nan"))
        for v, r in enumerate(results)
    ]
    manifest = out / "detect.json"
    prov = provenance(inputs=[*vids, *([rig_path] if rig_path else [])], params=params.to_dict())
    info = {
        "format": "ppp-detect",
        "detector": "mediapipe-blazepose",
        "mediapipe_version": _mp_version(),
        "keypoints": LAYOUT,
        "pixel_rule": "as decoded (u = x_norm * width, v = y_norm * height); no rescaling to the calibration",
        "frame_rule": "frame k of every video = frame k (matched by index)",
        "frames": int(decoded[0]),
        "fps": float(infos[0].fps),
        "videos": [
            {
                "path": str(i.path),
                "folder": str(c.folder),
                "width": i.width,
                "height": i.height,
                "frames_declared": i.frames,
                "frames_detected": c.detected_frames,
                "seconds": round(c.seconds, 3),
                "frames_per_second": round(c.frames_per_second, 2),
            }
            for i, c in zip(infos, cams)
        ],
        "workers": int(workers),
        "seconds": round(seconds, 3),
        "warnings": warnings,
        "provenance": prov,
    }
    with atomic_group():
        for c in cams:
            for k in range(c.keypoints.shape[0]):
                atomic_write_text(
                    c.folder / frame_file(c.video, k), json.dumps(openpose_frame(c.keypoints[k], c.scores[k]))
                )
        atomic_write_text(manifest, json.dumps(info, indent=1))
    return DetectRun(cams, infos, warnings, seconds, int(workers), manifest)


def _mp_version() -> str | None:
    try:
        import mediapipe as mp

        return str(mp.__version__)
    except ImportError:  # pragma: no cover
        return None


def person_boxes(keypoints: np.ndarray, scores: np.ndarray, aspect: float, margin: float = 0.25, min_score=0.3):
    """Person boxes ``(..., 4)`` ``[x0, y0, x1, y1]`` px around detected landmarks.

    ``keypoints (..., K, 2)``, ``scores (..., K)``: the box of the landmarks with a score of
    at least ``min_score`` (all finite ones if none), grown by ``margin`` of its size per
    side, then widened or heightened about its centre to the ``aspect`` (width / height)
    of the network input (as SimpleBaseline's own crops).  NaN where no landmark.
    """
    import warnings

    kp = np.asarray(keypoints, float)
    sc = np.asarray(scores, float)
    ok = np.isfinite(kp).all(-1)
    good = ok & (sc >= min_score)
    use = np.where(good.any(-1, keepdims=True), good, ok)
    x = np.where(use, kp[..., 0], np.nan)
    y = np.where(use, kp[..., 1], np.nan)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rows
        x0, x1 = np.nanmin(x, -1), np.nanmax(x, -1)
        y0, y1 = np.nanmin(y, -1), np.nanmax(y, -1)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    w = np.maximum(x1 - x0, 1.0) * (1 + 2 * margin)
    h = np.maximum(y1 - y0, 1.0) * (1 + 2 * margin)
    w, h = np.maximum(w, h * aspect), np.maximum(h, w / aspect)
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], -1)
