"""``ppp convert openpose``: one OpenPose JSON folder per camera + calibration -> predictions file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import console, guard

convert_app = typer.Typer(
    help="Convert detector output into a predictions file (the input of `ppp triangulate`).",
    no_args_is_help=True,
)


@convert_app.command("openpose")
def openpose(
    cam_dirs: Annotated[
        list[Path],
        typer.Argument(
            help="One folder of OpenPose JSON per camera, in the calibration's camera order "
            "(or one folder holding the camera folders, taken in sorted order)."
        ),
    ],
    rig: Annotated[Path, typer.Option("--rig", help="Calibration: anipose/Pose2Sim TOML (or Human3.6M JSON).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output predictions file (.npz or .h5).")],
    keypoints: Annotated[
        str,
        typer.Option(
            "--keypoints",
            help="Detector keypoint layout: body25b, body25, coco17, halpe26 or a layout JSON file (data_specs/keypoint-layouts.md).",
        ),
    ] = "body25b",
    skeleton: Annotated[
        str,
        typer.Option(
            "--skeleton",
            help="Target skeleton: h36m17 (derived joints, needed by the HT prior) or native (the detector's own joints).",
        ),
    ] = "h36m17",
    min_confidence: Annotated[
        float, typer.Option("--min-confidence", help="Detector scores below this become missing (NaN, confidence 0).")
    ] = 0.0,
    fps: Annotated[
        float, typer.Option("--fps", help="Frame rate of the recording (OpenPose JSON does not store it).")
    ] = 30.0,
):
    """Read OpenPose/AlphaPose-style JSON (one file per frame, `people\\[i].pose_keypoints_2d`)."""
    with guard(flags={"keypoint layout": "--keypoints"}):
        from ppp_toolkit.io.formats import write_predictions
        from ppp_toolkit.io.openpose import read_openpose
        from ppp_toolkit.io.paths import check_input_files, check_outputs
        from ppp_toolkit.io.store import check_format

        check_format(out)
        check_input_files({"rig": rig})
        check_outputs({"out": out}, [*cam_dirs, rig])
        preds, info = read_openpose(cam_dirs, rig, keypoints, skeleton, min_confidence, fps)
        write_predictions(out, preds)
        summary(info, preds, out)


def summary(info: dict, preds, out, source: str = "openpose") -> None:
    """The table every ``ppp convert`` source prints."""
    from rich.table import Table

    F, V, J, _ = preds.keypoints2d.shape
    sel = info["person_selection"]
    t = Table(title=f"ppp convert {source} -> {out}")
    t.add_column("quantity")
    t.add_column("value", justify="right")
    t.add_row("frames x views x joints", f"{F} x {V} x {J}")
    t.add_row("frame indices", f"{info['frame_first']} .. {info['frame_last']} ({info['frame_rule']})")
    for cam, d in zip(info["camera_names"], info["cameras"]):
        t.add_row(f"  {cam}", Path(d).name)
    t.add_row("layout -> skeleton", f"{info['layout']} -> {info['skeleton']}")
    if "missing_frames" in info:
        t.add_row("files read / camera-frames missing", f"{info['files_read']} / {info['missing_frames']}")
    else:
        t.add_row("files read / missing", f"{info['files_read']} / {info['missing_files']}")
    t.add_row(
        "frames needing a person choice",
        f"{sel['frames_needing_choice']} of {F} (max {sel['max_people_in_a_view']} people in a view)",
    )
    t.add_row(
        "frames where the choice was not the first listed",
        f"{sel['frames_choice_not_first']} ({sel['views_choice_not_first']} views)",
    )
    t.add_row("views with no person", str(info["views_without_person"]))
    t.add_row("joints detected", f"{100 * info['detected_fraction']:.1f} %")
    if info.get("confidence_clipped"):
        t.add_row("scores above 1 (clipped)", str(info["confidence_clipped"]))
    console.print(t)
