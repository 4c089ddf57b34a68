"""``ppp detect``: videos (one per camera) -> OpenPose-style JSON folders (MediaPipe BlazePose).

Needs the ``detect`` extra; without it the command says how to install it (exit 1).
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import console, err_console, guard

#: library parameter names -> flags (for error messages)
FLAGS = {
    "out": "--out",
    "rig": "--rig",
    "workers": "--workers",
    "max_frames": "--max-frames",
    "min_detection_confidence": "--detect-conf",
    "min_tracking_confidence": "--track-conf",
}


class DetectBar:
    """One rich progress bar per camera with frames/s, fed by ``progress(camera, done, total)``."""

    def __init__(self, names):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        self.names = list(names)
        self.bar = Progress(
            TextColumn("detecting {task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            console=console,
            transient=True,
        )
        self.tasks: dict = {}
        self.t0: dict = {}

    def __call__(self, cam: int, done: int, total: int):
        import time

        if cam not in self.tasks:
            if not self.tasks:
                self.bar.start()
            self.tasks[cam] = self.bar.add_task(self.names[cam], total=total, rate="")
            self.t0[cam] = time.perf_counter()
        dt = time.perf_counter() - self.t0[cam]
        rate = f"{done / dt:.1f} frames/s" if dt > 0 else ""
        self.bar.update(self.tasks[cam], completed=done, rate=rate)

    def stop(self):
        if self.tasks:
            self.bar.stop()


@contextlib.contextmanager
def quiet_native_logs():
    """Silence what MediaPipe's C++ side writes to file descriptor 2 (TFLite / absl start-up
    lines) while the detector runs; our own messages are printed after."""
    import os
    import sys

    try:
        sys.stderr.flush()
        saved = os.dup(2)
    except (OSError, ValueError):
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def run_detection(videos, out, params, rig=None):
    """Detect with a progress bar, print the warnings and one line per camera; returns the run."""
    from ppp_toolkit.detect import detect_videos

    bar = DetectBar([Path(v).name for v in videos])
    try:
        with quiet_native_logs():
            run = detect_videos(videos, out, params, rig=rig, progress=bar)
    finally:
        bar.stop()
    for w in run.warnings:
        err_console.print(f"[bold yellow]warning:[/] {w}", highlight=False, soft_wrap=True)
    for c in run.cameras:
        console.print(
            f"{c.video.name}: person in {c.detected_frames} of {c.keypoints.shape[0]} frames, "
            f"{c.frames_per_second:.1f} frames/s -> {c.folder}",
            highlight=False,
            soft_wrap=True,
        )
    console.print(
        f"{len(run.cameras)} camera(s), {run.n_frames} frames each, {run.seconds:.1f} s with {run.workers} worker(s)"
        f"; layout blazepose33 (--keypoints blazepose33)",
        highlight=False,
        soft_wrap=True,
    )
    return run


def detect(
    videos: Annotated[
        list[Path], typer.Argument(help="One video per camera (same frame count and rate), in the calibration's order.")
    ],
    out: Annotated[
        Path,
        typer.Option("--out", "-o", help="Output folder: one <video>_json/ folder of OpenPose JSON per camera."),
    ],
    rig: Annotated[
        Optional[Path],
        typer.Option("--rig", help="Calibration: checks the camera count and warns when a video's size differs."),
    ] = None,
    workers: Annotated[
        int, typer.Option("--workers", help="Cameras processed at once (threads; 0 = one per camera, <= CPUs).")
    ] = 0,
    max_frames: Annotated[
        Optional[int], typer.Option("--max-frames", help="Only the first N frames of every video.")
    ] = None,
    static: Annotated[
        bool,
        typer.Option("--static/--track", help="Detect afresh on every frame instead of tracking the person (slower)."),
    ] = False,
    min_detection_confidence: Annotated[
        float, typer.Option("--detect-conf", help="MediaPipe person-detection threshold in [0, 1].")
    ] = 0.5,
    min_tracking_confidence: Annotated[
        float, typer.Option("--track-conf", help="MediaPipe tracking threshold in [0, 1].")
    ] = 0.5,
):
    """Detect 2D keypoints in videos (MediaPipe BlazePose, 33 landmarks); writes OpenPose JSON."""
    with guard(flags=FLAGS):
        from ppp_toolkit.detect import DetectParams

        params = DetectParams(
            min_detection_confidence=min_detection_confidence,
            min_tracking_confidence=min_tracking_confidence,
            static_image_mode=static,
            workers=workers,
            max_frames=max_frames,
        )
        run_detection(videos, out, params, rig=rig)


def detect_for_triangulate(videos, out, rig, keypoints):
    """``ppp triangulate --videos``: detect into ``<out stem>_detections/`` next to ``out``;
    returns ``(JSON folders, keypoint layout, frame rate of the videos)``."""
    from ppp_toolkit.detect import LAYOUT, DetectParams
    from ppp_toolkit.errors import InputError

    if not videos:
        raise InputError("--videos: give one video per camera (e.g. cam*.mp4)")
    if keypoints is not None and keypoints != LAYOUT:
        raise InputError(f"--keypoints: --videos detects with BlazePose ({LAYOUT}); leave --keypoints out")
    if rig is None:
        raise InputError("--rig: --videos needs the calibration (one camera per video, in order)")
    from ppp_toolkit.io.paths import check_outputs

    out = Path(out)
    check_outputs({"out": out}, [*videos, rig])  # before the long detection
    run = run_detection(videos, out.parent / f"{out.stem}_detections", DetectParams(), rig=rig)
    return run.folders, LAYOUT, run.videos[0].fps
