"""ppp_toolkit.detect: the parts that need no MediaPipe (layout, JSON writing, video checks,
boxes) and, with the `detect` extra, BlazePose on a short video the test writes itself."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ppp_toolkit.demo import ring_rig
from ppp_toolkit.detect import (
    LAYOUT,
    N_LANDMARKS,
    VideoInfo,
    camera_folder,
    check_videos,
    frame_file,
    openpose_frame,
    person_boxes,
)
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.calibration import write_toml
from ppp_toolkit.io.openpose import frame_number, load_layout, read_openpose
from ppp_toolkit.skeleton import load_skeleton


def _landmarks3d(F=6, seed=0):
    """A rough 33-landmark body (mm, z-up, standing at the origin) moving a little."""
    rng = np.random.default_rng(seed)
    lay = load_layout(LAYOUT)
    z = {"Nose": 1650, "Ear": 1640, "Eye": 1660, "Mouth": 1610, "Shoulder": 1450, "Elbow": 1150, "Wrist": 900}
    z |= {"Pinky": 820, "Index": 810, "Thumb": 840, "Hip": 950, "Knee": 500, "Ankle": 80, "Heel": 40, "FootIndex": 30}
    pts = []
    for n in lay.keypoints:
        side = 1.0 if n.startswith("L") else -1.0 if n.startswith("R") else 0.0
        key = next(k for k in z if k in n)
        width = {"Hip": 100, "Shoulder": 180, "Ear": 70}.get(key, 120 if side else 0)
        pts.append([side * width + rng.normal(0, 10), rng.normal(0, 10), z[key]])
    X = np.array(pts, float)
    return np.stack([X + [10.0 * f, 0, 0] for f in range(F)])


def _write_json(root: Path, rig, X, names=("cam01", "cam02", "cam03", "cam04")):
    F = X.shape[0]
    uv = rig.project(X.reshape(-1, 3)).reshape(len(rig), F, N_LANDMARKS, 2)
    for v, name in enumerate(names):
        d = camera_folder(root, name + ".mp4")
        d.mkdir(parents=True)
        for k in range(F):
            (d / frame_file(name + ".mp4", k)).write_text(
                json.dumps(openpose_frame(uv[v, k], np.full(N_LANDMARKS, 0.9)))
            )
    return [camera_folder(root, n + ".mp4") for n in names], uv


def test_layout_blazepose33_loads_and_maps_onto_h36m17():
    lay = load_layout("blazepose33")
    assert lay.n_keypoints == 33 and lay.native.n_joints == 33
    assert lay.keypoints[0] == "Nose" and lay.keypoints[11:13] == ("LShoulder", "RShoulder")
    assert lay.keypoints[23:25] == ("LHip", "RHip") and lay.keypoints[31:] == ("LFootIndex", "RFootIndex")
    assert lay.detector_names["LFootIndex"] == "left_foot_index"
    assert len(lay.targets["h36m17"]) == 17
    sk = load_skeleton("h36m17")
    assert set(lay.approximations["h36m17"]) >= {"pelvis", "spine", "thorax", "neck", "head"}
    kp = np.arange(66, dtype=float).reshape(1, 33, 2)
    out, c = lay.map(kp, np.full((1, 33), 0.8), "h36m17")
    i = {n: j for j, n in enumerate(lay.keypoints)}
    np.testing.assert_allclose(out[0, sk.index("pelvis")], (kp[0, i["LHip"]] + kp[0, i["RHip"]]) / 2)
    np.testing.assert_allclose(out[0, sk.index("r_wrist")], kp[0, i["RWrist"]])
    ears, sh = (kp[0, i["LEar"]] + kp[0, i["REar"]]) / 2, (kp[0, i["LShoulder"]] + kp[0, i["RShoulder"]]) / 2
    np.testing.assert_allclose(out[0, sk.index("neck")], 0.8 * ears + 0.2 * sh)
    np.testing.assert_allclose(out[0, sk.index("head")], 4 / 3 * ears - 1 / 3 * sh)
    assert np.all(c == pytest.approx(0.8))


def test_frame_file_names_follow_openpose_and_read_back_as_frame_numbers():
    assert frame_file("videos/cam01.mp4", 42) == "cam01_000000000042_keypoints.json"
    assert frame_number(Path(frame_file("cam01.mp4", 42))) == 42
    assert camera_folder("out", "a/b/cam03.mp4") == Path("out/cam03_json")
    assert openpose_frame(np.full((33, 2), np.nan), np.zeros(33)) == {"version": 1.3, "people": []}
    kp = np.zeros((33, 2)) + [10.0, 20.0]
    kp[3] = np.nan  # a landmark without a position: OpenPose's 0, 0, 0
    d = openpose_frame(kp, np.full(33, 1.5))  # scores are clipped into [0, 1]
    flat = d["people"][0]["pose_keypoints_2d"]
    assert len(flat) == 99 and flat[:3] == [10.0, 20.0, 1.0] and flat[9:12] == [0.0, 0.0, 0.0]


def test_json_written_reads_and_triangulates(tmp_path):
    from ppp_toolkit.workflows import triangulate_file

    rig = ring_rig(4)
    X = _landmarks3d()
    dirs, uv = _write_json(tmp_path / "det", rig, X)
    toml = tmp_path / "calib.toml"
    write_toml(rig, toml)
    p, info = read_openpose(dirs, toml, LAYOUT, "native")
    assert info["frame_rule"] == "file-name" and p.keypoints2d.shape == (6, 4, 33, 2)
    np.testing.assert_allclose(p.keypoints2d, uv.transpose(1, 0, 2, 3), atol=1e-3)
    from ppp_toolkit.triangulation import TriangulationConfig

    run = triangulate_file(
        dirs, tmp_path / "x.npz", TriangulationConfig(method="at"), rig=toml, keypoints=LAYOUT, skeleton="native"
    )
    assert np.nanmax(np.abs(run.poses.joints3d - X)) < 0.5  # mm (pixels rounded to 1e-3)
    run = triangulate_file(dirs, tmp_path / "h.npz", TriangulationConfig(method="ht"), rig=toml, keypoints=LAYOUT)
    assert run.poses.joints3d.shape == (6, 17, 3) and np.isfinite(run.poses.joints3d).all()


def _info(name, frames=100, fps=60.0, w=1088, h=1920):
    return VideoInfo(Path(name), frames, fps, w, h)


def test_check_videos_frame_count_rate_and_size_rules():
    rig = ring_rig(2, size=(1088, 1920))
    assert check_videos([_info("a.mp4"), _info("b.mp4")], rig) == []
    with pytest.raises(InputError, match=r"frame counts differ between the videos \(a.mp4 100, b.mp4 99\)"):
        check_videos([_info("a.mp4"), _info("b.mp4", frames=99)])
    with pytest.raises(InputError, match="frame rates differ"):
        check_videos([_info("a.mp4"), _info("b.mp4", fps=30.0)])
    check_videos([_info("a.mp4", fps=29.97), _info("b.mp4", fps=29.97002)])  # within the tolerance
    w = check_videos([_info("a.mp4", w=1080), _info("b.mp4")], rig)
    assert len(w) == 1 and "a.mp4: the video is 1080 x 1920 px" in w[0] and "1088 x 1920" in w[0]
    assert "no rescaling" in w[0]
    with pytest.raises(InputError, match="the calibration has 2 cameras"):
        check_videos([_info("a.mp4"), _info("b.mp4"), _info("c.mp4")], rig)
    with pytest.raises(InputError, match="same video is given twice"):
        check_videos([_info("a.mp4"), _info("a.mp4")])


def test_person_boxes_have_the_network_aspect_and_contain_the_landmarks():
    kp = np.array([[[100.0, 200.0], [140.0, 500.0], [np.nan, np.nan]]])
    b = person_boxes(kp, np.array([[0.9, 0.9, 0.0]]), aspect=0.75, margin=0.25)[0]
    w, h = b[2] - b[0], b[3] - b[1]
    assert w / h == pytest.approx(0.75) and h == pytest.approx(300 * 1.5)
    assert b[0] <= 100 and b[2] >= 140 and b[1] <= 200 and b[3] >= 500
    assert np.isnan(person_boxes(np.full((1, 3, 2), np.nan), np.zeros((1, 3)), 0.75)).all()


# ---------------------------------------------------------------------- with the extra
def _write_video(path: Path, frames, fps: float):
    cv2 = pytest.importorskip("cv2")
    h, w = frames[0].shape[:2]
    wr = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert wr.isOpened()
    for f in frames:
        wr.write(f)
    wr.release()
    return path


def demo_clip(data: Path, tmp: Path, n: int = 4):
    """The first ``n`` frames of the Pose2Sim demo's 4 videos, re-written by OpenCV (MJPG .avi)."""
    from ppp_toolkit.detect import iter_frames

    out = []
    for v in range(1, 5):
        src = data / "pose2sim-demo" / "videos" / f"cam0{v}.mp4"
        frames = [f for _, f in iter_frames(src, n)]
        out.append(_write_video(tmp / f"cam0{v}.avi", frames, 60.0))
    return out


def test_detect_videos_on_a_written_clip_then_triangulate(data, tmp_path):
    pytest.importorskip("mediapipe")
    from ppp_toolkit.detect import detect_videos
    from ppp_toolkit.triangulation import TriangulationConfig
    from ppp_toolkit.workflows import triangulate_file

    vids = demo_clip(data, tmp_path)
    calib = data / "pose2sim-demo" / "calibration.toml"
    seen = []
    run = detect_videos(vids, tmp_path / "det", rig=calib, progress=lambda v, k, n: seen.append((v, k, n)))
    assert run.n_frames == 4 and [c.detected_frames for c in run.cameras] == [4, 4, 4, 4]
    assert len(run.warnings) == 2 and "cam01.avi" in run.warnings[0]  # 1080 wide vs 1088
    assert sorted(seen)[-1] == (3, 4, 4)
    files = sorted((tmp_path / "det" / "cam01_json").glob("*.json"))
    assert [f.name for f in files][0] == "cam01_000000000000_keypoints.json" and len(files) == 4
    man = json.loads((tmp_path / "det" / "detect.json").read_text())
    assert man["keypoints"] == "blazepose33" and man["frames"] == 4 and man["provenance"]["inputs"][0]["sha256"]
    res = triangulate_file(
        run.folders, tmp_path / "x.npz", TriangulationConfig(method="at"), rig=calib, keypoints=LAYOUT, fps=60
    )
    # the same person as the shipped OpenPose detections, triangulated: within a few cm at the pelvis
    op = triangulate_file(
        sorted((data / "pose2sim-demo" / "openpose-body25b").glob("cam0*_json")),
        tmp_path / "op.npz",
        TriangulationConfig(method="at"),
        rig=calib,
        fps=60,
    )
    d = np.linalg.norm(res.poses.joints3d - op.poses.joints3d[:4], axis=-1)
    assert np.median(d[:, 0]) < 60.0  # mm, pelvis
    # a re-run over the same folder replaces its own files; a foreign JSON file is refused
    (tmp_path / "det" / "cam01_json" / "other_000000000099_keypoints.json").write_text("{}")
    with pytest.raises(InputError, match="would not replace"):
        detect_videos(vids, tmp_path / "det", rig=calib)
