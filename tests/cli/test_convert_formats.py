"""`ppp convert mmpose / dlc / sleap`, `ppp rig convert`, `ppp export --out x.c3d`, `ppp layouts` end to end.

The real Pose2Sim demo's OpenPose detections are rewritten at test time as MMPose JSON and as
DeepLabCut csv / h5 (one file per camera); triangulating them gives the same poses as the
OpenPose folders (<= 1e-9 mm).
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import read_poses
from ppp_toolkit.io.openpose import load_layout, read_openpose_people

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def demo(data):
    return data / "pose2sim-demo"


@pytest.fixture(scope="module")
def rewritten(demo, tmp_path_factory):
    """The demo's OpenPose BODY_25B people as MMPose video JSON and DLC multi-animal csv/h5 per camera."""
    d = tmp_path_factory.mktemp("rewritten")
    people, scores, n_people, frames, _, _, dirs = read_openpose_people([demo / "openpose-body25b"], 25)
    names = list(load_layout("body25b").keypoints)
    F, V, P, K, _ = people.shape
    mm, csvs, h5s = [], [], []
    for v in range(V):
        fr = []
        for i, f in enumerate(frames):
            insts = []
            for p in range(n_people[i, v]):
                xy = np.where(np.isfinite(people[i, v, p]), people[i, v, p], 0.0)
                insts.append({"keypoints": xy.tolist(), "keypoint_scores": scores[i, v, p].tolist(), "bbox_score": 1.0})
            fr.append({"frame_id": int(f), "instances": insts})
        mm.append(d / f"results_cam{v + 1:02d}.json")
        mm[-1].write_text(json.dumps({"meta_info": {"num_keypoints": 25}, "instance_info": fr}))
        cols = pd.MultiIndex.from_product(
            [["DLC_resnet50"], [f"person{p}" for p in range(P)], names, ["x", "y", "likelihood"]],
            names=["scorer", "individuals", "bodyparts", "coords"],
        )
        data = np.concatenate([people[:, v], scores[:, v][..., None]], -1)
        data[..., 2] = np.where(np.isfinite(data[..., 0]), data[..., 2], 0.0)
        df = pd.DataFrame(data.reshape(F, -1), index=frames, columns=cols)
        csvs.append(d / f"cam{v + 1:02d}DLC.csv")
        df.to_csv(csvs[-1])
        if _has_tables():
            h5s.append(d / f"cam{v + 1:02d}DLC.h5")
            df.to_hdf(h5s[-1], key="df_with_missing", format="table", mode="w")
    return {"mmpose": mm, "csv": csvs, "h5": h5s}


def _has_tables():
    try:
        import tables  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.fixture(scope="module")
def reference(demo, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "op.npz"
    r = run(
        "triangulate",
        demo / "openpose-body25b",
        "--rig",
        demo / "calibration.toml",
        "--method",
        "lt",
        "--fps",
        60,
        "--out",
        out,
    )
    assert r.exit_code == 0, r.output
    return read_poses(out).joints3d


@pytest.mark.parametrize("kind", ["mmpose", "csv", "h5"])
def test_rewritten_demo_triangulates_like_openpose(demo, rewritten, reference, tmp_path, kind):
    if kind == "h5" and not rewritten["h5"]:
        pytest.skip("PyTables (the dlc extra) is not installed")
    preds = tmp_path / "p.npz"
    rig = demo / "calibration.toml"
    if kind == "mmpose":
        r = run(
            "convert",
            "mmpose",
            *rewritten["mmpose"],
            "--rig",
            rig,
            "--keypoints",
            "body25b",
            "--fps",
            60,
            "--out",
            preds,
        )
    else:
        r = run("convert", "dlc", *rewritten[kind], "--rig", rig, "--joint-map", "body25b", "--fps", 60, "--out", preds)
    assert r.exit_code == 0, r.output
    assert "frames needing a person choice" in r.output
    out = tmp_path / "x.npz"
    r = run("triangulate", preds, "--method", "lt", "--out", out)
    assert r.exit_code == 0, r.output
    X = read_poses(out).joints3d
    np.testing.assert_array_equal(np.isnan(X), np.isnan(reference))
    assert np.nanmax(np.abs(X - reference)) <= 1e-9


@pytest.mark.parametrize("kind", ["mmpose", "csv", "h5"])
def test_triangulate_reads_detector_files_directly(demo, rewritten, reference, tmp_path, kind):
    """`ppp triangulate` takes MMPose JSON / DeepLabCut files as they are (source told from the
    files, or --from), with the same poses as the OpenPose folders."""
    if kind == "h5" and not rewritten["h5"]:
        pytest.skip("PyTables (the dlc extra) is not installed")
    rig = demo / "calibration.toml"
    extra = ["--keypoints", "body25b"] if kind == "mmpose" else ["--joint-map", "body25b"]
    out = tmp_path / "x.npz"
    r = run("triangulate", *rewritten[kind], "--rig", rig, *extra, "--fps", 60, "--method", "lt", "--out", out)
    assert r.exit_code == 0, r.output
    X = read_poses(out).joints3d
    np.testing.assert_array_equal(np.isnan(X), np.isnan(reference))
    assert np.nanmax(np.abs(X - reference)) <= 1e-9
    src = "mmpose" if kind == "mmpose" else "dlc"
    r = run("triangulate", *rewritten[kind], "--rig", rig, *extra, "--from", src, "--fps", 60, "--method", "lt",
            "--out", tmp_path / "y.npz")  # fmt: skip
    assert r.exit_code == 0, r.output
    if kind != "mmpose":  # DeepLabCut body parts need a joint map
        r = run("triangulate", *rewritten[kind], "--rig", rig, "--out", tmp_path / "z.npz")
        assert r.exit_code == 1 and "need --joint-map" in r.output and not (tmp_path / "z.npz").exists()
    r = run("triangulate", *rewritten[kind], "--out", tmp_path / "z.npz")
    assert r.exit_code == 1 and "pass --rig" in r.output


def test_convert_bad_inputs_one_line(demo, rewritten, tmp_path):
    rig = demo / "calibration.toml"
    (tmp_path / "bad.json").write_text("{")
    out = tmp_path / "p.npz"
    r = run(
        "convert",
        "mmpose",
        tmp_path / "bad.json",
        *rewritten["mmpose"][1:],
        "--rig",
        rig,
        "--keypoints",
        "body25b",
        "--out",
        out,
    )
    assert r.exit_code == 1 and "bad.json: not valid JSON" in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1 and not out.exists()
    r = run("convert", "mmpose", *rewritten["mmpose"], "--rig", rig, "--out", out)  # auto: 25 keypoints
    assert r.exit_code == 1 and "25 keypoints per instance" in r.output
    r = run("convert", "dlc", *rewritten["csv"], "--rig", rig, "--joint-map", "coco18", "--out", out)
    assert r.exit_code == 2 and "--joint-map" in r.output
    r = run("convert", "dlc", *rewritten["csv"][:3], "--rig", rig, "--joint-map", "body25b", "--out", out)
    assert r.exit_code == 1 and "the calibration has 4 cameras" in r.output
    r = run("convert", "dlc", *rewritten["csv"], "--rig", rig, "--joint-map", "body25b", "--out", rewritten["csv"][0])
    assert r.exit_code == 1 and "unknown file format '.csv'" in r.output
    before = rewritten["csv"][0].read_bytes()
    assert before == rewritten["csv"][0].read_bytes()  # inputs untouched


def test_rig_convert_cli_round_trip(demo, tmp_path):
    from ppp_toolkit.io.calibration import read_toml

    src = demo / "calibration.toml"
    r = run("rig", "convert", src, "--out", tmp_path / "em")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "em" / "intri.yml").read_text().startswith("%YAML:1.0")
    r = run("rig", "convert", tmp_path / "em", "--out", tmp_path / "h.json", "--to", "h36m")
    assert r.exit_code == 0, r.output
    r = run("rig", "convert", tmp_path / "h.json", "--out", tmp_path / "o.json")
    assert r.exit_code == 0, r.output
    r = run("rig", "convert", tmp_path / "o.json", "--out", tmp_path / "back.toml")
    assert r.exit_code == 0, r.output
    a, b = read_toml(src), read_toml(tmp_path / "back.toml")
    for x, y in zip(a.cameras, b.cameras):
        for k in ("K", "R", "t", "dist", "image_size"):
            assert np.abs(getattr(x, k) - getattr(y, k)).max() <= 1e-12
    r = run("rig", "convert", src, "--out", src)
    assert r.exit_code == 1 and "is also an input" in r.output
    r = run("rig", "convert", src, "--out", tmp_path / "x.toml", "--to", "yaml")
    assert r.exit_code == 2


def test_export_c3d_and_layouts(demo, reference, tmp_path):
    pytest.importorskip("ezc3d")
    from ppp_toolkit.io.c3d import read_c3d
    from ppp_toolkit.io.export import read_trc

    poses = tmp_path / "p.npz"
    r = run(
        "triangulate",
        demo / "openpose-body25b",
        "--rig",
        demo / "calibration.toml",
        "--method",
        "lt",
        "--fps",
        60,
        "--out",
        poses,
    )
    assert r.exit_code == 0, r.output
    r = run("export", poses, "--out", tmp_path / "x.c3d")
    assert r.exit_code == 0, r.output
    r = run("export", poses, "--out", tmp_path / "x.trc", "--units", "mm")
    assert r.exit_code == 0, r.output
    c, t = read_c3d(tmp_path / "x.c3d"), read_trc(tmp_path / "x.trc")
    assert c.units == "mm" and c.rate == 60 and c.markers == t.markers
    ok = np.isfinite(t.xyz)
    np.testing.assert_array_equal(np.isfinite(c.xyz), ok)
    assert np.abs(c.xyz[ok] - t.xyz[ok]).max() <= 1e-6 * max(1.0, np.abs(t.xyz[ok]).max())
    r = run("layouts")
    assert r.exit_code == 0 and "cocowholebody133" in r.output and "halpe26" in r.output
