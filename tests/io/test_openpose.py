"""OpenPose JSON folders -> Predictions: layouts, frame matching, people selection, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ppp_toolkit.association import select_people
from ppp_toolkit.cameras import Camera, Rig
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.calibration import write_toml
from ppp_toolkit.io.formats import read_predictions, write_predictions
from ppp_toolkit.io.openpose import (
    BUILTIN_LAYOUTS,
    frame_number,
    load_layout,
    load_predictions_any,
    read_openpose,
)
from ppp_toolkit.skeleton import load_skeleton


# ---------------------------------------------------------------- synthetic scene helpers
def look_at_camera(center, target=(0.0, 0.0, 1000.0), name="cam", f=1500.0):
    c = np.asarray(center, float)
    z = np.asarray(target, float) - c
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[f, 0, 500.0], [0, f, 500.0], [0, 0, 1]])
    return Camera(K, R, -R @ c, np.zeros(5), np.array([1000.0, 1000.0]), name)


def ring_rig(n=4, radius=4000.0):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return Rig(
        tuple(
            look_at_camera((radius * np.cos(t), radius * np.sin(t), 1500.0), name=f"cam_{i + 1:02d}")
            for i, t in enumerate(a)
        ),
        "mm",
    )


def body25b_pose(offset=(0.0, 0.0, 0.0), seed=0):
    """A plausible-ish BODY_25B pose (25, 3) mm standing at ``offset``, z-up."""
    lay = load_layout("body25b")
    p = {
        "Nose": (0, 80, 1650),
        "LEye": (30, 70, 1680),
        "REye": (-30, 70, 1680),
        "LEar": (70, 0, 1660),
        "REar": (-70, 0, 1660),
        "LShoulder": (180, 0, 1450),
        "RShoulder": (-180, 0, 1450),
        "LElbow": (230, 0, 1180),
        "RElbow": (-230, 0, 1180),
        "LWrist": (250, 50, 930),
        "RWrist": (-250, 50, 930),
        "LHip": (100, 0, 950),
        "RHip": (-100, 0, 950),
        "LKnee": (110, 20, 520),
        "RKnee": (-110, 20, 520),
        "LAnkle": (110, 0, 90),
        "RAnkle": (-110, 0, 90),
        "Neck": (0, 0, 1560),
        "Head": (0, 0, 1780),
        "LBigToe": (120, 150, 20),
        "LSmallToe": (160, 130, 20),
        "LHeel": (110, -50, 30),
        "RBigToe": (-120, 150, 20),
        "RSmallToe": (-160, 130, 20),
        "RHeel": (-110, -50, 30),
    }
    X = np.array([p[n] for n in lay.keypoints], float)
    return X + np.asarray(offset, float) + np.random.default_rng(seed).normal(0, 5, X.shape)


def write_cam_dirs(root: Path, per_view_people, frames=None, name="cam{v:02d}.{f:04d}.json", score=0.9):
    """per_view_people[v][f] = list of (25, 2) pixel arrays -> folders root/camNN_json/."""
    dirs = []
    for v, seq in enumerate(per_view_people):
        d = root / f"cam{v + 1:02d}_json"
        d.mkdir(parents=True, exist_ok=True)
        for i, people in enumerate(seq):
            f = frames[i] if frames is not None else i
            if people is None:
                continue
            ppl = []
            for uv in people:
                kp = np.concatenate([uv, np.full((len(uv), 1), score)], axis=1)
                kp[~np.isfinite(uv).all(1)] = 0.0
                ppl.append({"person_id": [-1], "pose_keypoints_2d": [float(x) for x in kp.ravel()]})
            (d / name.format(v=v + 1, f=f)).write_text(json.dumps({"version": 1.3, "people": ppl}))
        dirs.append(d)
    return dirs


def scene(tmp_path, n_frames=6, distractor_first_in_view=None, rig=None):
    rig = rig or ring_rig()
    X = np.stack([body25b_pose((10.0 * f, 0, 0), seed=f) for f in range(n_frames)])  # (F, 25, 3)
    uv = rig.project(X)  # (F, V, 25, 2)
    per_view = []
    for v in range(len(rig)):
        seq = []
        for f in range(n_frames):
            people = [uv[f, v]]
            if distractor_first_in_view == v:
                people = [uv[f, v] * 0.3 + 20.0] + people  # a small "person" in a corner, listed first
            seq.append(people)
        per_view.append(seq)
    dirs = write_cam_dirs(tmp_path / "json", per_view)
    toml = tmp_path / "calib.toml"
    write_toml(rig, toml)
    return rig, X, uv, dirs, toml


# ---------------------------------------------------------------- layouts
@pytest.mark.parametrize("name,n", [("body25b", 25), ("body25", 25), ("coco17", 17), ("halpe26", 26)])
def test_builtin_layouts_load_and_cover_h36m17(name, n):
    lay = load_layout(name)
    assert lay.n_keypoints == n
    assert lay.native.n_joints == n and lay.native.joint_names == lay.keypoints
    sk = lay.skeleton("h36m17")
    assert sk.joint_names == load_skeleton("h36m17").joint_names
    assert len(lay.targets["h36m17"]) == 17
    for cands in lay.targets["h36m17"]:
        for w in cands:
            assert abs(w.sum() - 1) < 1e-9


def test_layout_orders_match_openpose_and_coco():
    # spot checks of the published orders (OpenPose poseParameters, COCO, Halpe-FullBody)
    b25b = load_layout("body25b").keypoints
    assert (
        b25b[0] == "Nose"
        and b25b[5] == "LShoulder"
        and b25b[12] == "RHip"
        and b25b[17] == "Neck"
        and b25b[18] == "Head"
    )
    assert b25b[19:] == ("LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")
    b25 = load_layout("body25").keypoints
    assert b25[1] == "Neck" and b25[8] == "MidHip" and b25[9] == "RHip" and b25[15] == "REye" and b25[18] == "LEar"
    assert load_layout("coco17").keypoints == b25b[:17]  # BODY_25B starts with the 17 COCO keypoints
    h = load_layout("halpe26").keypoints
    assert h[:17] == b25b[:17] and h[17:20] == ("Head", "Neck", "Hip") and h[25] == "RHeel"


def test_map_derived_joints_golden():
    lay = load_layout("body25b")
    K = lay.n_keypoints
    kp = np.arange(K * 2, dtype=float).reshape(1, K, 2)
    conf = np.linspace(0.5, 0.9, K)[None]
    out, c = lay.map(kp, conf, "h36m17")
    sk = load_skeleton("h36m17")
    i = {n: j for j, n in enumerate(lay.keypoints)}
    np.testing.assert_allclose(out[0, sk.index("pelvis")], (kp[0, i["LHip"]] + kp[0, i["RHip"]]) / 2)
    np.testing.assert_allclose(out[0, sk.index("thorax")], (kp[0, i["LShoulder"]] + kp[0, i["RShoulder"]]) / 2)
    sp = (kp[0, i["LHip"]] + kp[0, i["RHip"]]) / 3 + (kp[0, i["LShoulder"]] + kp[0, i["RShoulder"]]) / 6
    np.testing.assert_allclose(out[0, sk.index("spine")], sp)
    np.testing.assert_allclose(out[0, sk.index("r_knee")], kp[0, i["RKnee"]])
    assert c[0, sk.index("pelvis")] == pytest.approx(min(conf[0, i["LHip"]], conf[0, i["RHip"]]))


def test_map_fallback_and_missing():
    lay = load_layout("body25")
    K = lay.n_keypoints
    i = {n: j for j, n in enumerate(lay.keypoints)}
    kp = np.random.default_rng(0).uniform(0, 100, (2, K, 2))
    conf = np.full((2, K), 0.8)
    kp[1, i["MidHip"]] = np.nan  # frame 1: MidHip missing -> mean of hips
    conf[1, i["MidHip"]] = 0
    kp[1, i["RHip"]] = np.nan  # ... and RHip missing too -> pelvis missing
    conf[1, i["RHip"]] = 0
    out, c = lay.map(kp, conf, "h36m17")
    sk = load_skeleton("h36m17")
    np.testing.assert_allclose(out[0, sk.index("pelvis")], kp[0, i["MidHip"]])
    assert np.isnan(out[1, sk.index("pelvis")]).all() and c[1, sk.index("pelvis")] == 0
    kp[1, i["RHip"]] = 5.0
    conf[1, i["RHip"]] = 0.7
    out, c = lay.map(kp, conf, "h36m17")
    np.testing.assert_allclose(out[1, sk.index("pelvis")], (kp[1, i["LHip"]] + kp[1, i["RHip"]]) / 2)
    assert c[1, sk.index("pelvis")] == pytest.approx(0.7)


def test_layout_file_errors(tmp_path):
    from importlib import resources

    d = json.loads(resources.files("ppp_toolkit").joinpath("data/keypoint_layouts/coco17.json").read_text())
    d["targets"]["h36m17"]["pelvis"] = {"LHip": 0.5, "RHip": 0.6}
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="sum to 1"):
        load_layout(p)
    d["targets"]["h36m17"]["pelvis"] = {"LHip": 0.5, "Belly": 0.5}
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="unknown keypoint 'Belly'"):
        load_layout(p)
    del d["targets"]["h36m17"]["pelvis"]
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="missing \\['pelvis'\\]"):
        load_layout(p)
    with pytest.raises(InputError, match="not a built-in layout"):
        load_layout("body99")


# ---------------------------------------------------------------- frames
@pytest.mark.parametrize(
    "name,n",
    [
        ("cam01.0042.json", 42),
        ("vid_000000000042_keypoints.json", 42),
        ("frame7.json", 7),
        ("cam03_json.json", 3),
        ("nodigits.json", None),
    ],
)
def test_frame_number_rule(name, n):
    assert frame_number(Path(name)) == n


def test_read_synthetic_scene_exact(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path)
    p, info = read_openpose(dirs, toml, "body25b", "native", fps=60)
    assert p.keypoints2d.shape == (6, 4, 25, 2)
    np.testing.assert_allclose(p.keypoints2d, uv, atol=1e-3)  # JSON floats
    np.testing.assert_allclose(p.confidence, 0.9)
    assert info["frame_rule"] == "file-name" and info["person_selection"]["frames_needing_choice"] == 0
    assert list(p.frame_index) == list(range(6)) and p.fps == 60
    assert p.rig.units == "m" and len(p.rig) == 4
    # round trip through a predictions file
    write_predictions(tmp_path / "p.npz", p)
    q = read_predictions(tmp_path / "p.npz")
    np.testing.assert_allclose(q.keypoints2d, p.keypoints2d)
    assert q.skeleton.joint_names == p.skeleton.joint_names and q.skeleton.parents == p.skeleton.parents
    assert q.extra["n_people"].shape == (6, 4)


def test_parent_folder_expands_to_camera_folders(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    p, info = read_openpose([tmp_path / "json"], toml)
    assert [Path(c).name for c in info["cameras"]] == ["cam01_json", "cam02_json", "cam03_json", "cam04_json"]
    assert p.skeleton.name == "h36m17" and p.keypoints2d.shape == (2, 4, 17, 2)


def test_missing_frames_become_nan(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path)
    (dirs[2] / "cam03.0004.json").unlink()
    p, info = read_openpose(dirs, toml, skeleton="native")
    assert info["missing_files"] == 1 and p.keypoints2d.shape[0] == 6
    assert np.isnan(p.keypoints2d[4, 2]).all() and (p.confidence[4, 2] == 0).all()
    assert np.isfinite(p.keypoints2d[4, [0, 1, 3]]).all()


def test_sorted_order_fallback(tmp_path):
    rig = ring_rig(2)
    X = np.stack([body25b_pose(seed=f) for f in range(3)])
    uv = rig.project(X)
    per_view = [[[uv[f, v]] for f in range(3)] for v in range(2)]
    dirs = write_cam_dirs(tmp_path, per_view, frames=["a", "b", "c"], name="frame_{f}.json")
    p, info = read_openpose(dirs, rig, skeleton="native")
    assert info["frame_rule"] == "sorted-order"
    np.testing.assert_allclose(p.keypoints2d, uv, atol=1e-3)


def test_min_confidence_and_zeros(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    f = dirs[0] / "cam01.0000.json"
    d = json.loads(f.read_text())
    kp = d["people"][0]["pose_keypoints_2d"]
    kp[2] = 0.2  # Nose score low
    kp[3:6] = [0, 0, 0]  # LEye undetected
    f.write_text(json.dumps(d))
    p, _ = read_openpose(dirs, toml, skeleton="native", min_confidence=0.3)
    assert np.isnan(p.keypoints2d[0, 0, 0]).all() and p.confidence[0, 0, 0] == 0
    assert np.isnan(p.keypoints2d[0, 0, 1]).all() and p.confidence[0, 0, 1] == 0
    assert p.confidence[0, 0, 2] == pytest.approx(0.9)
    p, _ = read_openpose(dirs, toml, skeleton="native", min_confidence=0.0)
    assert p.confidence[0, 0, 0] == pytest.approx(0.2)


# ---------------------------------------------------------------- people
def test_distractor_listed_first_is_rejected(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, distractor_first_in_view=1)
    p, info = read_openpose(dirs, toml, skeleton="native")
    sel = info["person_selection"]
    assert sel["frames_needing_choice"] == 6 and sel["frames_choice_not_first"] == 6
    assert sel["per_view_not_first"] == [0, 6, 0, 0]
    np.testing.assert_allclose(p.keypoints2d, uv, atol=1e-3)
    assert (p.extra["person_index"][:, 1] == 1).all()


def test_two_real_people_identity_kept_over_time():
    """Two consistent people; the detector's order swaps in some views and frames."""
    rig = ring_rig(3)
    F = 8
    A = np.stack([body25b_pose((0.0 + 15 * f, 0, 0), seed=f) for f in range(F)])
    B = np.stack([body25b_pose((900.0, 800.0 - 15 * f, 0), seed=100 + f) for f in range(F)])
    ua, ub = rig.project(A), rig.project(B)
    rng = np.random.default_rng(1)
    P = np.full((F, 3, 2, 25, 2), np.nan)
    swap = rng.random((F, 3)) < 0.5
    swap[0] = False  # frame 0: A first everywhere; A is also the more confident person
    P[:, :, 0] = np.where(swap[..., None, None], ub, ua)
    P[:, :, 1] = np.where(swap[..., None, None], ua, ub)
    S = np.empty((F, 3, 2, 25))
    S[:, :, 0] = np.where(swap, 0.6, 0.9)[..., None]
    S[:, :, 1] = np.where(swap, 0.9, 0.6)[..., None]
    choice, info = select_people(P, S, np.full((F, 3), 2), rig)
    assert info["frames_needing_choice"] == F
    expect = np.where(swap, 1, 0)  # where swapped, A is listed second
    np.testing.assert_array_equal(choice, expect)


def test_view_without_people(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=3, distractor_first_in_view=0)
    f = dirs[3] / "cam04.0001.json"
    f.write_text(json.dumps({"version": 1.3, "people": []}))
    p, info = read_openpose(dirs, toml, skeleton="native")
    assert info["views_without_person"] == 1
    assert np.isnan(p.keypoints2d[1, 3]).all()
    np.testing.assert_allclose(p.keypoints2d[1, 0], uv[1, 0], atol=1e-3)


# ---------------------------------------------------------------- bad input
def test_camera_count_mismatch(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    with pytest.raises(InputError, match="4 cameras .* 3 JSON folders"):
        read_openpose(dirs[:3], toml)


def test_json_without_people(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    f = dirs[1] / "cam02.0001.json"
    f.write_text(json.dumps({"version": 1.3, "persons": []}))
    with pytest.raises(InputError, match="cam02.0001.json: missing key 'people'"):
        read_openpose(dirs, toml)


def test_json_without_pose_keypoints(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    f = dirs[1] / "cam02.0001.json"
    f.write_text(json.dumps({"people": [{"face_keypoints_2d": []}]}))
    with pytest.raises(InputError, match="people\\[0\\]: missing key 'pose_keypoints_2d'"):
        read_openpose(dirs, toml)


def test_wrong_number_of_values(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    f = dirs[0] / "cam01.0000.json"
    f.write_text(json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 74}]}))
    with pytest.raises(InputError, match="not a multiple of 3"):
        read_openpose(dirs, toml)
    f.write_text(json.dumps({"people": [{"pose_keypoints_2d": [1.0] * 51}]}))
    with pytest.raises(InputError, match="17 keypoints, but the keypoint layout has 25"):
        read_openpose(dirs, toml)


def test_not_json_and_not_folder(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    (dirs[0] / "cam01.0000.json").write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        read_openpose(dirs, toml)
    with pytest.raises(InputError, match="no such folder"):
        read_openpose([tmp_path / "nope"] * 4, toml)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError, match="no \\*.json files"):
        read_openpose([empty] + dirs[1:], toml)


def test_load_predictions_any(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    p = load_predictions_any(dirs, rig=toml, skeleton="native")
    assert p.keypoints2d.shape == (2, 4, 25, 2)
    write_predictions(tmp_path / "p.npz", p)
    q = load_predictions_any(tmp_path / "p.npz")
    np.testing.assert_allclose(q.keypoints2d, p.keypoints2d)
    with pytest.raises(InputError, match="--rig"):
        load_predictions_any(dirs)
    with pytest.raises(InputError, match="carries its own cameras"):
        load_predictions_any(tmp_path / "p.npz", rig=toml)
    with pytest.raises(InputError, match="not a mix"):
        load_predictions_any([tmp_path / "p.npz", dirs[0]], rig=toml)


def test_all_builtin_layouts_listed():
    assert {"body25b", "body25", "coco17", "halpe26", "cocowholebody133"} <= set(BUILTIN_LAYOUTS)
    for name in BUILTIN_LAYOUTS:  # every shipped layout loads
        assert load_layout(name).name


def test_map_uses_one_definition_per_frame_across_views():
    """An ear missing in one view must not switch that view to another neck definition."""
    lay = load_layout("body25")  # neck: 0.4 LEar + 0.4 REar + 0.2 Neck, else 0.8 LEar + 0.2 Neck, else REar, Nose
    K = lay.n_keypoints
    i = {n: j for j, n in enumerate(lay.keypoints)}
    rng = np.random.default_rng(0)
    kp = rng.uniform(0, 100, (2, 3, K, 2))  # (F, V, K, 2)
    conf = np.full((2, 3, K), 0.8)
    kp[0, 2, i["LEar"]] = np.nan  # frame 0: LEar missing in view 2 only -> 2 views still complete
    conf[0, 2, i["LEar"]] = 0
    kp[1, 1:, i["REar"]] = np.nan  # frame 1: REar missing in views 1 and 2 -> only 1 view complete
    conf[1, 1:, i["REar"]] = 0
    sk = load_skeleton("h36m17")
    n = sk.index("neck")
    out, c = lay.map(kp, conf, "h36m17", view_axis=1)
    blend = 0.4 * kp[..., i["LEar"], :] + 0.4 * kp[..., i["REar"], :] + 0.2 * kp[..., i["Neck"], :]
    lear = 0.8 * kp[..., i["LEar"], :] + 0.2 * kp[..., i["Neck"], :]
    rear = 0.8 * kp[..., i["REar"], :] + 0.2 * kp[..., i["Neck"], :]
    np.testing.assert_allclose(out[0, :2, n], blend[0, :2])
    assert np.isnan(out[0, 2, n]).all() and c[0, 2, n] == 0  # not the fallback
    np.testing.assert_allclose(out[1, :, n], lear[1])  # frame 1: the first fallback, in every view
    out2, _ = lay.map(kp, conf, "h36m17")  # per point: view 2 of frame 0 takes its own fallback
    np.testing.assert_allclose(out2[0, 2, n], rear[0, 2])


def test_map3d_matches_map_for_linear_definitions():
    lay = load_layout("coco17")
    rng = np.random.default_rng(3)
    X = rng.normal(0, 300, (4, 17, 3))
    X[1, 3] = np.nan  # LEar missing in frame 1 -> REar fallback
    Y = lay.map3d(X, "h36m17")
    sk = load_skeleton("h36m17")
    i = {n: j for j, n in enumerate(lay.keypoints)}
    S = (X[:, i["LShoulder"]] + X[:, i["RShoulder"]]) / 2
    np.testing.assert_allclose(Y[0, sk.index("neck")], 0.4 * X[0, i["LEar"]] + 0.4 * X[0, i["REar"]] + 0.2 * S[0])
    np.testing.assert_allclose(Y[1, sk.index("neck")], 0.8 * X[1, i["REar"]] + 0.2 * S[1])
    np.testing.assert_allclose(Y[:, sk.index("pelvis")], (X[:, i["LHip"]] + X[:, i["RHip"]]) / 2)
    # 2D map of an affine projection = projection of the 3D map
    uv = X[..., :2] * 0.5 + 10
    out, _ = lay.map(uv, np.where(np.isfinite(X).all(-1), 0.9, 0.0), "h36m17")
    np.testing.assert_allclose(out, Y[..., :2] * 0.5 + 10, equal_nan=True)


def test_empty_or_partial_person_does_not_win(tmp_path):
    """A listed person with no (or few) usable keypoints must not beat the real one by constraining nothing."""
    rig = ring_rig(4)
    X = np.stack([body25b_pose((10.0 * f, 0, 0), seed=f) for f in range(3)])
    uv = rig.project(X)
    empty = np.full((25, 2), np.nan)  # written as 0, 0, 0
    partial = uv[0, 1].copy() + 40.0
    partial[3:] = np.nan  # 3 keypoints only, off by 40 px
    per_view = [[[uv[f, v]] for f in range(3)] for v in range(4)]
    per_view[1] = [[empty, uv[0, 1]], [partial, uv[1, 1]], [uv[2, 1]]]
    dirs = write_cam_dirs(tmp_path, per_view)
    p, info = read_openpose(dirs, rig, skeleton="native")
    np.testing.assert_array_equal(p.extra["person_index"][:, 1], [1, 1, 0])
    np.testing.assert_allclose(p.keypoints2d, uv, atol=1e-3)


# ---------------------------------------------------------------- useless input (issue 13)
def test_no_person_in_any_file_refused(tmp_path):
    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    for d in dirs:
        for f in d.glob("*.json"):
            f.write_text(json.dumps({"version": 1.3, "people": []}))
    with pytest.raises(InputError, match=r"no person in any of the 8 OpenPose JSON files"):
        read_openpose(dirs, toml)


def test_same_folder_for_every_camera_refused(tmp_path):
    import shutil

    rig, X, uv, dirs, toml = scene(tmp_path, n_frames=2)
    with pytest.raises(InputError, match=r"the same OpenPose folder is given for camera 1 and camera 2"):
        read_openpose([dirs[0]] * 4, toml)
    copy = tmp_path / "copy_json"
    shutil.copytree(dirs[0], copy)
    with pytest.raises(InputError, match=r"copy_json: holds the same OpenPose files as .*cam01_json \(camera 1\)"):
        read_openpose([dirs[0], dirs[1], dirs[2], copy], toml)


def test_scores_slightly_above_one_clipped_and_counted(tmp_path):
    rig = ring_rig()
    X = np.stack([body25b_pose((10.0 * f, 0, 0), seed=f) for f in range(2)])
    uv = rig.project(X)
    dirs = write_cam_dirs(tmp_path / "json", [[[uv[f, v]] for f in range(2)] for v in range(4)], score=1.04)
    toml = tmp_path / "calib.toml"
    write_toml(rig, toml)
    p, info = read_openpose(dirs, toml, skeleton="native")
    assert p.confidence.max() == 1.0
    assert info["confidence_clipped"] == p.meta["confidence_clipped"] == 2 * 4 * 25
