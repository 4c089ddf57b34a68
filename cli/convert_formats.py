"""``ppp convert mmpose | dlc | sleap``: per-camera 2D detector output + calibration -> predictions file.

Added to the ``convert`` group in ``cli/main.py`` next to ``ppp convert openpose``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import guard
from .convert import summary

RigOpt = Annotated[
    Path,
    typer.Option(
        "--rig",
        help="Calibration: anipose/Pose2Sim TOML, Human3.6M JSON, OpenCV-style JSON/YAML or an EasyMocap folder "
        "(intri.yml, extri.yml); cameras in the order of the inputs.",
    ),
]
RigUnitsOpt = Annotated[
    Optional[str],
    typer.Option(
        "--rig-units", help="Unit of the calibration's translations where the file does not state it (mm, cm, m)."
    ),
]
OutOpt = Annotated[Path, typer.Option("--out", "-o", help="Output predictions file (.npz or .h5).")]
SkeletonOpt = Annotated[
    str,
    typer.Option(
        "--skeleton",
        help="Target skeleton: h36m17 (derived joints, needed by the HT prior) or native (the detector's own joints).",
    ),
]
MinConfOpt = Annotated[
    float, typer.Option("--min-confidence", help="Scores below this become missing (NaN, confidence 0).")
]
FpsOpt = Annotated[float, typer.Option("--fps", help="Frame rate of the recording (the files do not store it).")]
JointMapOpt = Annotated[
    str,
    typer.Option(
        "--joint-map",
        help="Body-part names -> skeleton joints: a joint map JSON (see data_specs) or a built-in keypoint "
        "layout whose keypoint names the body parts carry (see `ppp layouts`).",
    ),
]


def _write(out: Path, inputs: list, rig: Path, read):
    from ppp_toolkit.io.formats import write_predictions
    from ppp_toolkit.io.paths import check_input_files, check_outputs
    from ppp_toolkit.io.store import check_format

    check_format(out)
    if not rig.is_dir():
        check_input_files({"rig": rig})
    check_outputs({"out": out}, [*inputs, rig])
    preds, info = read()
    write_predictions(out, preds)
    return preds, info


def mmpose(
    inputs: Annotated[
        list[Path],
        typer.Argument(
            help="Per camera, in the calibration's order: one MMPose/RTMPose prediction JSON of the camera's video "
            "(--save-predictions / --pred-out-dir), or a folder of per-image prediction JSON."
        ),
    ],
    rig: RigOpt,
    out: OutOpt,
    keypoints: Annotated[
        str,
        typer.Option(
            "--keypoints",
            help="Keypoint layout: auto (17 coco17, 26 halpe26, 133 cocowholebody133), a built-in name or a layout JSON.",
        ),
    ] = "auto",
    skeleton: SkeletonOpt = "h36m17",
    min_confidence: MinConfOpt = 0.0,
    fps: FpsOpt = 30.0,
    rig_units: RigUnitsOpt = None,
):
    """Read MMPose/RTMPose prediction JSON (data_specs/mmpose.md); several people: one chosen per view as for OpenPose."""
    with guard(flags={"keypoint layout": "--keypoints"}):
        from ppp_toolkit.io.mmpose import read_mmpose

        preds, info = _write(
            out,
            inputs,
            rig,
            lambda: read_mmpose(inputs, rig, keypoints, skeleton, min_confidence, fps, rig_units=rig_units),
        )
        summary(info, preds, out, "mmpose")


def dlc(
    files: Annotated[
        list[Path],
        typer.Argument(help="One DeepLabCut .h5 or .csv per camera, in the calibration's camera order."),
    ],
    rig: RigOpt,
    out: OutOpt,
    joint_map: JointMapOpt,
    skeleton: SkeletonOpt = "h36m17",
    min_confidence: MinConfOpt = 0.0,
    fps: FpsOpt = 30.0,
    rig_units: RigUnitsOpt = None,
):
    """Read DeepLabCut / anipose 2D output (data_specs/dlc-sleap.md); likelihood -> confidence."""
    with guard(flags={"joint map": "--joint-map", "keypoint layout": "--joint-map"}):
        from ppp_toolkit.io.dlc import read_dlc

        preds, info = _write(
            out,
            files,
            rig,
            lambda: read_dlc(files, rig, joint_map, skeleton, min_confidence, fps, rig_units=rig_units),
        )
        summary(info, preds, out, "dlc")


def sleap(
    files: Annotated[
        list[Path],
        typer.Argument(help="One SLEAP .slp (or analysis .h5) per camera, in the calibration's camera order."),
    ],
    rig: RigOpt,
    out: OutOpt,
    joint_map: JointMapOpt,
    skeleton: SkeletonOpt = "h36m17",
    min_confidence: MinConfOpt = 0.0,
    fps: FpsOpt = 30.0,
    video: Annotated[
        Optional[int], typer.Option("--video", min=0, help="Index of the camera's video in files that hold several.")
    ] = None,
    rig_units: RigUnitsOpt = None,
):
    """Read SLEAP labels through sleap-io (the sleap extra; data_specs/dlc-sleap.md)."""
    with guard(flags={"joint map": "--joint-map", "keypoint layout": "--joint-map"}):
        from ppp_toolkit.io.sleap import read_sleap

        preds, info = _write(
            out,
            files,
            rig,
            lambda: read_sleap(files, rig, joint_map, skeleton, min_confidence, fps, video, rig_units=rig_units),
        )
        summary(info, preds, out, "sleap")
