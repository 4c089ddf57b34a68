"""MMPose JSON, DeepLabCut h5/csv, SLEAP (sleap-io) readers on small hand-made fixtures."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from ppp_toolkit.cameras import Camera, Rig
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.detections import layout_for_names, load_any_layout
from ppp_toolkit.io.dlc import read_dlc, read_dlc_file
from ppp_toolkit.io.mmpose import read_mmpose, read_mmpose_file

COCO = load_any_layout("coco17")


def _rig(V=3):
    """V cameras on a circle of 3 m radius at 1 m height, looking at (0, 0, 1000) mm (z up)."""
    cams = []
    for v in range(V):
        a = 2 * np.pi * v / V
        c = np.array([3000 * np.sin(a), -3000 * np.cos(a), 1000.0])
        z = -c + [0, 0, 1000.0]
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        cams.append(Camera(np.array([[1000, 0, 500], [0, 1000, 500], [0, 0, 1.0]]), R, -R @ c, name=f"c{v}"))
    return Rig(tuple(cams), "mm")


def _body(F=4, offset=(0, 0, 0)):
    """F frames of 17 COCO points (mm) of a standing person near the origin."""
    rng = np.random.default_rng(0)
    X = rng.normal(0, 150, (17, 3)) + [0, 0, 1000] + np.asarray(offset)
    return np.stack([X + [10 * f, 0, 0] for f in range(F)])


def _mmpose_video(rig, bodies, frame_ids, path, v):
    """A topdown_demo_with_mmdet --save-predictions file for camera v (several people per frame)."""
    frames = []
    for i, fid in enumerate(frame_ids):
        insts = []
        for X in bodies:
            uv = rig.project(X[i])[v]
            insts.append(
                {"keypoints": uv.tolist(), "keypoint_scores": [0.9] * 17, "bbox": [[0, 0, 1, 1]], "bbox_score": 0.9}
            )
        frames.append({"frame_id": fid, "instances": insts})
    path.write_text(json.dumps({"meta_info": {"dataset_name": "coco", "num_keypoints": 17}, "instance_info": frames}))
    return path


def test_mmpose_video_files_single_and_multi_person(tmp_path):
    rig = _rig()
    X = _body()
    files = [_mmpose_video(rig, [X], [1, 2, 3, 4], tmp_path / f"results_cam{v}.json", v) for v in range(3)]
    p, info = read_mmpose(files, rig, skeleton="native")
    assert info["layout"] == "coco17" and info["frame_rule"] == "frame_id"
    np.testing.assert_array_equal(p.frame_index, [1, 2, 3, 4])
    np.testing.assert_allclose(p.keypoints2d, rig.project(X), atol=1e-9)
    np.testing.assert_array_equal(p.confidence, 0.9)
    # a second (decoy) person listed first in one camera: the geometric choice keeps the real one
    decoy = _body(offset=(800, 600, 0))
    files[1] = _mmpose_video(rig, [decoy[::-1], X], [1, 2, 3, 4], tmp_path / "results_cam1.json", 1)
    p2, info2 = read_mmpose(files, rig, skeleton="native")
    assert info2["person_selection"]["frames_needing_choice"] == 4
    np.testing.assert_array_equal(p2.extra["person_index"][:, 1], 1)
    np.testing.assert_allclose(p2.keypoints2d, p.keypoints2d, atol=1e-9)
    # h36m17 through the coco17 definitions
    p3, _ = read_mmpose(files, rig)
    assert p3.skeleton.name == "h36m17" and p3.keypoints2d.shape == (4, 3, 17, 2)


def test_mmpose_inferencer_list_and_image_folders(tmp_path):
    rig = _rig()
    X = _body(3)
    ins = []
    for v in range(3):
        d = tmp_path / f"cam{v}"
        d.mkdir()
        for f in range(3):  # MMPoseInferencer --pred-out-dir on images: one list of instances per image
            uv = rig.project(X[f])[v]
            inst = [{"keypoints": uv.tolist(), "keypoint_scores": [1.0] * 17}]
            (d / f"img_{f + 10:04d}.json").write_text(json.dumps(inst))
        ins.append(d)
    p, info = read_mmpose(ins, rig, skeleton="native")
    np.testing.assert_array_equal(p.frame_index, [10, 11, 12])
    assert info["frame_rule"] == "file-name"
    np.testing.assert_allclose(p.keypoints2d, rig.project(X), atol=1e-9)
    # the inferencer's video output: a bare list of {frame_id, instances}, 0-based
    fr, kind, _ = read_mmpose_file(_write(tmp_path / "v.json", [{"frame_id": 0, "instances": []}]), 17)
    assert kind == "video" and fr[0].shape == (0, 17, 3)


def _write(p, obj):
    p.write_text(json.dumps(obj))
    return p


@pytest.mark.parametrize(
    "obj, msg",
    [
        ({"meta_info": {}}, r"missing key 'instance_info'"),
        (
            {"instance_info": [{"frame_id": 0, "instances": [{"keypoint_scores": [1]}]}]},
            r"instance_info\[0\]\.instances\[0\]: missing key 'keypoints'",
        ),
        (
            {
                "instance_info": [
                    {"frame_id": 0, "instances": [{"keypoints": [[1, 2]] * 5, "keypoint_scores": [1] * 5}]}
                ]
            },
            r"5 keypoints, but the keypoint layout has 17",
        ),
        (
            {
                "instance_info": [
                    {"frame_id": 0, "instances": [{"keypoints": [[1, 2]] * 17, "keypoint_scores": [1] * 3}]}
                ]
            },
            r"keypoint_scores: 3 scores for 17 keypoints",
        ),
        (
            {"instance_info": [{"frame_id": 0, "instances": [{"keypoints": [[1, 2]] * 17}]}]},
            r"missing key 'keypoint_scores'",
        ),
        ({"instance_info": [{"frame_id": "a", "instances": []}]}, r"frame_id: expected an integer >= 0"),
        (
            {"instance_info": [{"frame_id": 1, "instances": []}, {"frame_id": 1, "instances": []}]},
            r"frame 1 is listed twice",
        ),
        (
            {"meta_info": {"num_keypoints": 26}, "instance_info": []},
            r"meta_info.num_keypoints': 26 keypoints, but the keypoint layout has 17",
        ),
        (
            {
                "instance_info": [
                    {"frame_id": 0, "instances": [{"keypoints": [["x", 2]] * 17, "keypoint_scores": [1] * 17}]}
                ]
            },
            r"keypoints: expected a list of \[x, y\] numbers",
        ),
    ],
)
def test_mmpose_bad_files(tmp_path, obj, msg):
    p = _write(tmp_path / "bad.json", obj)
    with pytest.raises(InputError, match=r"bad.json: .*" + msg):
        read_mmpose_file(p, 17)


def test_mmpose_not_json_and_counts(tmp_path):
    (tmp_path / "a.json").write_text("{")
    with pytest.raises(InputError, match=r"a.json: not valid JSON"):
        read_mmpose_file(tmp_path / "a.json", 17)
    rig = _rig()
    X = _body()
    files = [_mmpose_video(rig, [X], [0, 1, 2, 3], tmp_path / f"c{v}.json", v) for v in range(2)]
    with pytest.raises(InputError, match=r"the calibration has 3 cameras .* but 2 MMPose inputs"):
        read_mmpose(files, rig)
    with pytest.raises(InputError, match=r"the same MMPose JSON file or folder is given for camera 1 and camera 2"):
        read_mmpose([files[0], files[0], files[1]], rig)


def test_wholebody_layout_body_part():
    lay = load_any_layout("cocowholebody133")
    assert lay.n_keypoints == 133 and lay.keypoints[:17] == COCO.keypoints
    assert lay.keypoints[17:23] == ("LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")
    # the h36m17 mapping uses the body part only: equal to coco17's on the same 17 points
    rng = np.random.default_rng(1)
    kp = rng.uniform(0, 1000, (2, 3, 133, 2))
    conf = rng.uniform(0.1, 1, (2, 3, 133))
    a, ca = lay.map(kp, conf, view_axis=1)
    b, cb = COCO.map(kp[..., :17, :], conf[..., :17], view_axis=1)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(ca, cb)


# ---------------------------------------------------------------- DeepLabCut
def _dlc_frame(uv, lik, names, scorer="DLC_resnet50_humanJan1shuffle1_100000", index=None, individuals=None):
    if individuals is None:
        cols = pd.MultiIndex.from_product(
            [[scorer], names, ["x", "y", "likelihood"]], names=["scorer", "bodyparts", "coords"]
        )
        data = np.concatenate([uv, lik[..., None]], -1).reshape(len(uv), -1)
    else:
        cols = pd.MultiIndex.from_product(
            [[scorer], individuals, names, ["x", "y", "likelihood"]],
            names=["scorer", "individuals", "bodyparts", "coords"],
        )
        data = np.concatenate([uv, lik[..., None]], -1).reshape(len(uv), -1)
    return pd.DataFrame(data, columns=cols, index=index if index is not None else np.arange(len(uv)))


DLC_NAMES = [
    "snout",
    "shoulder_l",
    "shoulder_r",
    "hip_l",
    "hip_r",
    "knee_l",
    "knee_r",
    "ankle_l",
    "ankle_r",
    "elbow_l",
    "elbow_r",
    "wrist_l",
    "wrist_r",
    "ear_l",
    "ear_r",
    "tail",
]
JOINT_MAP = {
    "name": "my-dlc-human",
    "target": "h36m17",
    "joints": {
        "pelvis": {"hip_l": 0.5, "hip_r": 0.5},
        "r_hip": "hip_r",
        "r_knee": "knee_r",
        "r_ankle": "ankle_r",
        "l_hip": "hip_l",
        "l_knee": "knee_l",
        "l_ankle": "ankle_l",
        "spine": {"hip_l": 1 / 3, "hip_r": 1 / 3, "shoulder_l": 1 / 6, "shoulder_r": 1 / 6},
        "thorax": {"shoulder_l": 0.5, "shoulder_r": 0.5},
        "neck": [
            {"ear_l": 0.4, "ear_r": 0.4, "shoulder_l": 0.1, "shoulder_r": 0.1},
            {"snout": 0.8, "shoulder_l": 0.1, "shoulder_r": 0.1},
        ],
        "head": None,
        "l_shoulder": "shoulder_l",
        "l_elbow": "elbow_l",
        "l_wrist": "wrist_l",
        "r_shoulder": "shoulder_r",
        "r_elbow": "elbow_r",
        "r_wrist": "wrist_r",
    },
}


def test_dlc_csv_and_h5_with_joint_map(tmp_path):
    pytest.importorskip("tables")
    rig = _rig()
    rng = np.random.default_rng(2)
    X = rng.normal(0, 200, (5, len(DLC_NAMES), 3)) + [0, 0, 1000]
    uv = rig.project(X)  # (F, V, B, 2)
    lik = rng.uniform(0.2, 1.0, (5, 3, len(DLC_NAMES)))
    jm = tmp_path / "map.json"
    jm.write_text(json.dumps(JOINT_MAP))
    csvs, h5s = [], []
    for v in range(3):
        df = _dlc_frame(uv[:, v], lik[:, v], DLC_NAMES)
        df.to_csv(tmp_path / f"cam{v}DLC.csv")
        df.to_hdf(tmp_path / f"cam{v}DLC.h5", key="df_with_missing", format="table", mode="w")
        csvs.append(tmp_path / f"cam{v}DLC.csv")
        h5s.append(tmp_path / f"cam{v}DLC.h5")
    head = (tmp_path / "cam0DLC.csv").read_text().splitlines()[:3]
    assert [h.split(",")[0] for h in head] == ["scorer", "bodyparts", "coords"]  # the documented 3 header rows
    p, info = read_dlc(csvs, rig, jm)
    q, _ = read_dlc(h5s, rig, jm)
    np.testing.assert_array_equal(p.keypoints2d, q.keypoints2d)
    np.testing.assert_array_equal(p.confidence, q.confidence)
    sk = p.skeleton
    np.testing.assert_allclose(p.keypoints2d[:, :, sk.index("r_knee")], uv[:, :, DLC_NAMES.index("knee_r")])
    np.testing.assert_allclose(p.confidence[:, :, sk.index("r_knee")], lik[:, :, DLC_NAMES.index("knee_r")])
    mid = 0.5 * (uv[:, :, 3] + uv[:, :, 4])
    np.testing.assert_allclose(p.keypoints2d[:, :, sk.index("pelvis")], mid)
    assert np.isnan(p.keypoints2d[:, :, sk.index("head")]).all()  # null = not available
    # --skeleton native needs a tree in the joint map
    with pytest.raises(InputError, match=r"--skeleton native needs a 'native' tree"):
        read_dlc(csvs, rig, jm, skeleton="native")


def test_dlc_multi_animal_and_labelled_index(tmp_path):
    rig = _rig()
    X = _body(3)
    uv = rig.project(X)  # (F, V, 17, 2)
    decoy = rig.project(_body(3, offset=(900, 500, 0)))
    files = []
    for v in range(3):
        both = np.stack([decoy[:, v], uv[:, v]], 1)  # (F, 2 individuals, 17, 2)
        lik = np.ones(both.shape[:-1])
        if v == 2:  # the decoy is not seen in camera 3
            both[:, 0] = np.nan
        idx = [f"labeled-data/cam{v}/img{f:03d}.png" for f in (7, 8, 9)]
        df = _dlc_frame(both, lik, list(COCO.keypoints), index=idx, individuals=["a", "b"])
        df.to_csv(tmp_path / f"c{v}.csv")
        files.append(tmp_path / f"c{v}.csv")
    p, info = read_dlc(files, rig, "coco17", skeleton="native")
    np.testing.assert_array_equal(p.frame_index, [7, 8, 9])
    np.testing.assert_allclose(p.keypoints2d, uv, atol=1e-9)
    np.testing.assert_array_equal(p.extra["n_people"][:, 2], 1)


@pytest.mark.parametrize(
    "text, msg",
    [
        ("a,b\n1,2\n", r"expected the DeepLabCut header rows 'scorer', 'bodyparts', 'coords'"),
        ("scorer,s,s\nbodyparts,a,a\ncoords,x,z\n0,1,2\n", r"level 'coords': no 'y' column"),
        ("scorer,s,s,s\nbodyparts,a,a,a\ncoords,x,y,q\n0,1,2,3\n", r"unknown coordinates \['q'\]"),
        ("scorer,s,s,s\nbodyparts,a,a,a\ncoords,x,y,likelihood\n0,1,zz,1\n", r"values must be numbers"),
        ("scorer,s,s,s\nbodyparts,a,a,a\ncoords,x,y,likelihood\n0,1,inf,1\n", r"infinite values"),
    ],
)
def test_dlc_bad_csv(tmp_path, text, msg):
    (tmp_path / "bad.csv").write_text(text)
    with pytest.raises(InputError, match=r"bad.csv: .*" + msg):
        read_dlc_file(tmp_path / "bad.csv", {"target": "h36m17", "joints": {}})


def test_joint_map_errors(tmp_path):
    names = ["a", "b"]
    with pytest.raises(InputError, match=r"missing key 'target'"):
        layout_for_names({"joints": {}}, names, "f.csv")
    with pytest.raises(InputError, match=r"must list every joint of 'h36m17'"):
        layout_for_names({"target": "h36m17", "joints": {"pelvis": "a"}}, names, "f.csv")
    jm = {j: None for j in load_any_layout("coco17").skeleton("h36m17").joint_names}
    with pytest.raises(InputError, match=r"body part 'zz' is not in the file \(its body parts: a, b\)"):
        layout_for_names({"target": "h36m17", "joints": {**jm, "pelvis": "zz"}}, names, "f.csv")
    with pytest.raises(InputError, match=r"weights must sum to 1"):
        layout_for_names({"target": "h36m17", "joints": {**jm, "pelvis": {"a": 0.5}}}, names, "f.csv")
    with pytest.raises(InputError, match=r"body parts .* of keypoint layout 'coco17' are not in the file"):
        layout_for_names("coco17", names, "f.csv")
    with pytest.raises(InputError, match=r"joint map 'nope.json': no such file"):
        layout_for_names("nope.json", names, "f.csv")


# ---------------------------------------------------------------- SLEAP
def test_sleap_slp_written_by_sleap_io(tmp_path):
    sio = pytest.importorskip("sleap_io")
    from ppp_toolkit.io.sleap import read_sleap

    rig = _rig()
    X = _body(3)
    uv = rig.project(X)
    sk = sio.Skeleton(list(COCO.keypoints))
    files = []
    for v in range(3):
        vid = sio.Video(filename=f"cam{v}.mp4", open_backend=False)
        lfs = []
        for f in range(3):
            pts = np.concatenate([uv[f, v], np.full((17, 1), 0.8)], 1)
            if v == 0 and f == 1:
                pts[3] = [np.nan, np.nan, 0.0]
            lfs.append(
                sio.LabeledFrame(
                    video=vid,
                    frame_idx=f + 5,
                    instances=[sio.PredictedInstance.from_numpy(pts, skeleton=sk, score=0.9)],
                )
            )
        sio.save_file(sio.Labels(labeled_frames=lfs, videos=[vid], skeletons=[sk]), str(tmp_path / f"cam{v}.slp"))
        files.append(tmp_path / f"cam{v}.slp")
    p, info = read_sleap(files, rig, "coco17", skeleton="native")
    np.testing.assert_array_equal(p.frame_index, [5, 6, 7])
    ok = np.isfinite(p.keypoints2d).all(-1)
    assert not ok[1, 0, 3] and ok.sum() == 3 * 3 * 17 - 1
    np.testing.assert_allclose(p.keypoints2d[ok], uv[ok], atol=1e-9)
    np.testing.assert_allclose(p.confidence[ok], 0.8)
    (tmp_path / "x.slp").write_bytes(b"not hdf5")
    with pytest.raises(InputError, match=r"x.slp: not a SLEAP file sleap-io can read"):
        read_sleap([tmp_path / "x.slp", files[1], files[2]], rig, "coco17")
