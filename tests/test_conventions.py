"""Joint conventions: golden values by hand, rigid-motion equivariance, identity, bad files, simulate."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.cameras import Rig
from ppp_toolkit.conventions import builtin_conventions, convention_from_dict, load_convention
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.calibration import read_rig
from ppp_toolkit.simulate import place_poses, simulate_predictions, synthetic_walk
from ppp_toolkit.skeleton import load_skeleton

SK = load_skeleton("h36m17")
IX = {n: i for i, n in enumerate(SK.joint_names)}


def tiny_pose() -> np.ndarray:
    """One frame (1, 17, 3) mm facing +y (right = +x, z up); every joint a distinct point."""
    X = np.zeros((1, SK.n_joints, 3))
    pts = {
        "pelvis": (0, -30, 1000),
        "r_hip": (100, 0, 900),
        "l_hip": (-100, 0, 900),
        "r_knee": (100, 0, 480),
        "l_knee": (-100, 10, 480),
        "r_ankle": (100, -20, 80),
        "l_ankle": (-100, 0, 80),
        "spine": (0, -20, 1120),
        "thorax": (0, 0, 1340),
        "neck": (0, 20, 1550),
        "head": (0, 40, 1650),
        "r_shoulder": (180, 0, 1400),
        "l_shoulder": (-180, 0, 1400),
        "r_elbow": (200, 0, 1120),
        "l_elbow": (-200, 0, 1120),
        "r_wrist": (210, 30, 870),
        "l_wrist": (-210, 30, 870),
    }
    for n, p in pts.items():
        X[0, IX[n]] = p
    return X


def rot_z(deg: float) -> np.ndarray:
    a = np.deg2rad(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


# ------------------------------------------------------------------ built-ins and golden values
def test_builtins():
    assert {"mocap", "openpose"} <= set(builtin_conventions())
    m = load_convention("mocap")
    assert m.is_identity and m.joints == {} and m.skeleton.same_as(SK)
    op = load_convention("openpose")
    assert not op.is_identity and op.skeleton.name == "h36m17"
    assert set(op.joints) == {"pelvis", "r_hip", "l_hip", "spine", "thorax", "neck", "l_shoulder", "r_shoulder"}
    for w, _ in op.joints.values():
        assert sum(w.values()) == pytest.approx(1.0, abs=1e-12)
    X = tiny_pose()
    assert m.apply(X) is X  # identity: the very same array


def test_openpose_golden_tiny_pose():
    """By hand: hips +60 up, 35 out; pelvis = mean of the offset hips; shoulders +25; neck nose-like."""
    X = tiny_pose()
    Y = load_convention("openpose").apply(X)[0]
    exp = {
        "r_hip": (135, 0, 960),
        "l_hip": (-135, 0, 960),
        "pelvis": (0, 0, 960),  # mean of (135, 0, 960) and (-135, 0, 960)
        "r_shoulder": (180, 0, 1425),
        "l_shoulder": (-180, 0, 1425),
        "thorax": (0, 0, 1425),  # mean of the offset shoulders
        "spine": (0, 0, 2 / 3 * 960 + 1 / 3 * 1425),  # 2/3 pelvis + 1/3 thorax of the convention = 1115
        "neck": (0, 30 + 90, 1600),  # mean of neck and head, 90 mm forward (+y)
    }
    for n, p in exp.items():
        np.testing.assert_allclose(Y[IX[n]], p, atol=1e-9, err_msg=n)
    assert Y[IX["spine"], 2] == pytest.approx(1115.0)
    for n in ("r_knee", "l_knee", "r_ankle", "l_ankle", "head", "r_elbow", "l_elbow", "r_wrist", "l_wrist"):
        assert Y[IX[n]].tobytes() == X[0, IX[n]].tobytes(), n  # not listed: untouched
    # the same pose turned to face +x (rotate +90 deg about z maps +y to -x): offsets follow the body
    Q = rot_z(-90)  # +y -> +x
    Z = load_convention("openpose").apply(X @ Q.T)[0]
    np.testing.assert_allclose(Z[IX["r_hip"]], (0, -135, 960), atol=1e-9)  # right is now -y
    np.testing.assert_allclose(Z[IX["neck"]], (120, 0, 1600), atol=1e-9)  # forward is now +x


def test_custom_golden(tmp_path):
    f = tmp_path / "lab.json"
    f.write_text(
        json.dumps(
            {
                "skeleton": "h36m17",
                "joints": {
                    "pelvis": {"from": {"r_hip": 0.75, "l_hip": 0.25}, "offset_mm": [10, 20, 30]},
                    "head": {"from": {"head": 2.0, "neck": -1.0}},  # extrapolation: weights may be negative
                    "r_wrist": {"offset_mm": [0, -5, 0]},  # "from" defaults to the joint itself
                },
            }
        )
    )
    c = load_convention(f)
    assert c.name == "lab"  # the file stem
    Y = c.apply(tiny_pose())[0]
    np.testing.assert_allclose(Y[IX["pelvis"]], (0.75 * 100 - 0.25 * 100 + 10, 20, 900 + 30), atol=1e-9)
    np.testing.assert_allclose(Y[IX["head"]], (0, 60, 1750), atol=1e-9)
    np.testing.assert_allclose(Y[IX["r_wrist"]], (210, 25, 870), atol=1e-9)
    d = c.to_dict()
    assert d["joints"]["pelvis"] == {"from": {"r_hip": 0.75, "l_hip": 0.25}, "offset_mm": [10.0, 20.0, 30.0]}
    assert list(d["joints"]) == ["pelvis", "head", "r_wrist"]  # skeleton order
    json.dumps(d)  # JSON-ready


def test_all_outputs_from_original_joints():
    """A chain (thorax from shoulders, shoulders moved) uses the ORIGINAL shoulders, not the moved ones."""
    c = convention_from_dict(
        {
            "skeleton": "h36m17",
            "joints": {"l_shoulder": {"offset_mm": [0, 0, 100]}, "thorax": {"from": {"l_shoulder": 1.0}}},
        }
    )
    X = tiny_pose()
    Y = c.apply(X)[0]
    np.testing.assert_allclose(Y[IX["thorax"]], X[0, IX["l_shoulder"]])
    np.testing.assert_allclose(Y[IX["l_shoulder"]], X[0, IX["l_shoulder"]] + (0, 0, 100))


def test_openpose_spine_thorax_consistent_with_its_own_points():
    """On any pose: thorax = mean of the output shoulders, pelvis = mean of the output hips minus their
    outward parts, spine = 2/3 output pelvis + 1/3 output thorax (as body25b.json defines them)."""
    X = synthetic_walk(200, seed=5).joints3d
    Y = load_convention("openpose").apply(X)
    np.testing.assert_allclose(Y[:, IX["thorax"]], 0.5 * (Y[:, IX["l_shoulder"]] + Y[:, IX["r_shoulder"]]), atol=1e-9)
    np.testing.assert_allclose(Y[:, IX["pelvis"]], 0.5 * (Y[:, IX["l_hip"]] + Y[:, IX["r_hip"]]), atol=1e-9)
    np.testing.assert_allclose(Y[:, IX["spine"]], 2 / 3 * Y[:, IX["pelvis"]] + 1 / 3 * Y[:, IX["thorax"]], atol=1e-9)
    # hips: 60 mm higher and 2 x 35 mm wider along the body's right axis
    np.testing.assert_allclose(Y[:, [IX["r_hip"], IX["l_hip"]], 2] - X[:, [IX["r_hip"], IX["l_hip"]], 2], 60, atol=1e-9)


# ------------------------------------------------------------------ properties
@pytest.mark.parametrize("deg, t", [(0, (0, 0, 0)), (37, (1200, -300, 0)), (-150, (-5, 7000, 250)), (180, (0, 0, 0))])
def test_rigid_motion_equivariance(deg, t):
    """Rotate the pose about the up axis and translate it: the convention's output moves with it."""
    c = load_convention("openpose")
    X = synthetic_walk(120, seed=2).joints3d
    Q, t = rot_z(deg), np.asarray(t, float)
    np.testing.assert_allclose(c.apply(X @ Q.T + t), c.apply(X) @ Q.T + t, atol=1e-8)


def test_equivariance_with_a_rotated_up():
    """A y-up world: rotating the pose and its up together gives the rotated output."""
    c = load_convention("openpose")
    X = synthetic_walk(60, seed=4).joints3d
    Q = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # z -> y
    np.testing.assert_allclose(c.apply(X @ Q.T, up=Q @ [0, 0, 1.0]), c.apply(X) @ Q.T, atol=1e-8)


def test_forward_is_the_walking_direction():
    """synthetic_walk faces its direction of travel: the 90 mm neck push points along the velocity."""
    w = synthetic_walk(300, seed=1)
    Y = load_convention("openpose").apply(w.joints3d)
    push = Y[:, IX["neck"]] - 0.5 * (w.joints3d[:, IX["neck"]] + w.joints3d[:, IX["head"]])
    v = np.gradient(w.joints3d[:, IX["pelvis"]], axis=0)
    cos = np.sum(push * v, -1) / np.linalg.norm(push, axis=-1) / np.linalg.norm(v, axis=-1)
    np.testing.assert_allclose(np.linalg.norm(push, axis=-1), 90.0, atol=1e-9)
    assert np.median(cos) > 0.9


def test_forward_on_real_walk(data):
    """CMU subject 35 walks: the body frame's forward agrees with the pelvis's ground velocity."""
    from ppp_toolkit.io.mocap import import_mocap

    X = import_mocap([data / "cmu-asfamc" / "35"], fps=30).joints3d
    Y = load_convention("openpose").apply(X)
    push = Y[:, IX["neck"]] - 0.5 * (X[:, IX["neck"]] + X[:, IX["head"]])
    v = np.gradient(X[:, IX["pelvis"]], axis=0)
    v[:, 2] = 0
    assert np.mean(np.sum(push * v, -1) > 0) > 0.95


def test_nan_joints():
    X = np.repeat(tiny_pose(), 3, axis=0)
    X[1, IX["l_wrist"]] = np.nan  # not a source of any listed joint, not in the body frame
    X[2, IX["l_hip"]] = np.nan  # a source of pelvis/spine/l_hip and of the body frame
    c = load_convention("openpose")
    X_before = X.copy()
    Y = c.apply(X)
    np.testing.assert_array_equal(X, X_before)  # the input is not modified
    ref = c.apply(X[:1])[0]
    np.testing.assert_array_equal(np.isnan(Y[1]).any(-1), [IX["l_wrist"] == j for j in range(SK.n_joints)])
    np.testing.assert_allclose(np.delete(Y[1], IX["l_wrist"], 0), np.delete(ref, IX["l_wrist"], 0))
    nan2 = np.isnan(Y[2]).any(-1)
    # every joint with an offset needs the body frame (undefined); unlisted joints are copied
    assert set(np.array(SK.joint_names)[nan2]) == {
        "pelvis",
        "r_hip",
        "l_hip",
        "spine",
        "thorax",
        "neck",
        "l_shoulder",
        "r_shoulder",
    }
    assert np.isfinite(X).sum() - np.isfinite(Y).sum() == 3 * (8 - 1)  # l_hip was NaN already


def test_wrong_shape():
    with pytest.raises(InputError, match=r"convention 'openpose': expected joints \(F, 17, 3\)"):
        load_convention("openpose").apply(np.zeros((4, 16, 3)))


# ------------------------------------------------------------------ bad files
GOOD = {"skeleton": "h36m17", "joints": {"pelvis": {"from": {"r_hip": 0.5, "l_hip": 0.5}, "offset_mm": [0, 0, 60]}}}


def _with(**joint):
    d = json.loads(json.dumps(GOOD))
    d["joints"]["pelvis"].update(joint)
    return d


@pytest.mark.parametrize(
    "content, match",
    [
        (
            {"skeleton": "h36m17", "joints": {"nose": {"offset_mm": [0, 90, 0]}}},
            "key 'joints.nose': unknown joint 'nose'",
        ),
        (_with(**{"from": {"r_hip": 0.5, "mid_hip": 0.5}}), "key 'joints.pelvis.from': unknown joint 'mid_hip'"),
        (_with(**{"from": {"r_hip": 0.5, "l_hip": 0.6}}), "key 'joints.pelvis.from': weights must sum to 1, got 1.1"),
        (
            _with(**{"from": {"r_hip": "half", "l_hip": 0.5}}),
            "key 'joints.pelvis.from.r_hip': expected a finite number",
        ),
        (_with(**{"from": {}}), "key 'joints.pelvis.from': expected a joint name or a non-empty object"),
        (_with(offset_mm=[0, 60]), "key 'joints.pelvis.offset_mm': expected 3 finite numbers"),
        (_with(offset_mm=[0, "up", 60]), "key 'joints.pelvis.offset_mm': expected 3 finite numbers"),
        (_with(offset_mm=60), "key 'joints.pelvis.offset_mm': expected 3 finite numbers"),
        (_with(offset=[0, 0, 60]), "key 'joints.pelvis': unknown key 'offset'"),
        ({**GOOD, "skeleton": "coco17"}, "key 'skeleton': unknown skeleton 'coco17'"),
        ({"joints": {}}, "missing key 'skeleton'"),
        ({"skeleton": "h36m17"}, "missing key 'joints'"),
        ({**GOOD, "joint": {}}, "unknown key 'joint'"),
        ({**GOOD, "joints": []}, "key 'joints': expected an object"),
        ({"skeleton": "h36m17", "joints": {"pelvis": [0, 0, 60]}}, "key 'joints.pelvis': expected an object"),
        ({**GOOD, "notes": 3}, "key 'notes': expected a string or a list of strings"),
        ([1, 2], "expected a JSON object"),
    ],
)
def test_bad_convention_file(tmp_path, content, match):
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(content))
    with pytest.raises(InputError, match=match) as e:
        load_convention(f)
    msg = str(e.value)
    assert msg.startswith(f"{f}: ") and "\n" not in msg


def test_not_json_and_no_such_name(tmp_path):
    f = tmp_path / "broken.json"
    f.write_text('{"skeleton": "h36m17", "joints": {')
    with pytest.raises(InputError, match="joint convention is not valid JSON"):
        load_convention(f)
    with pytest.raises(InputError, match=r"convention 'openpos': not a built-in convention \(mocap, openpose"):
        load_convention("openpos")


def test_skeleton_path_relative_to_file_and_mismatch(tmp_path, h36m_rig):
    """A convention for another skeleton (a renamed h36m17) is refused for h36m17 poses."""
    d = json.loads(SK.to_json().replace('"head"', '"top"'))
    d["name"] = "renamed"
    (tmp_path / "renamed.json").write_text(json.dumps(d))
    f = tmp_path / "conv.json"
    f.write_text(json.dumps({"skeleton": "renamed.json", "joints": {"top": {"offset_mm": [0, 10, 0]}}}))
    c = load_convention(f)
    assert c.skeleton.name == "renamed"
    with pytest.raises(InputError, match="the convention is for skeleton 'renamed', the poses use skeleton 'h36m17'"):
        simulate_predictions(synthetic_walk(10), h36m_rig, "clean", convention=f)


# ------------------------------------------------------------------ simulate
@pytest.fixture(scope="module")
def h36m_rig(data):
    return read_rig(data / "cameras" / "h36m-camera-parameters.json", "S9")


@pytest.fixture(scope="module")
def walk():
    return synthetic_walk(400, seed=3)


def test_mocap_is_bit_identical(walk, h36m_rig, tmp_path):
    """Default, 'mocap' and an explicit identity file give the same arrays, bit for bit, and the
    ground truth is exactly the placed poses (no convention arithmetic on it)."""
    ident = tmp_path / "ident.json"
    ident.write_text(json.dumps({"skeleton": "h36m17", "joints": {"head": {"from": "head", "offset_mm": [0, 0, 0]}}}))
    runs = [
        simulate_predictions(walk, h36m_rig, "typical", seed=9, **kw)
        for kw in ({}, {"convention": "mocap"}, {"convention": ident})
    ]
    placed, _ = place_poses(walk, h36m_rig.in_units("mm"))
    assert runs[0].joints3d_gt.tobytes() == placed.tobytes()
    for r in runs[1:]:
        for k in ("keypoints2d", "confidence", "joints3d_gt", "keypoints2d_gt"):
            assert getattr(r, k).tobytes() == getattr(runs[0], k).tobytes(), k
        assert r.extra["sim_errors"].tobytes() == runs[0].extra["sim_errors"].tobytes()
    assert runs[1].meta["convention"]["name"] == "mocap" and runs[1].meta["convention"]["definition"]["joints"] == {}
    assert runs[2].meta["convention"]["name"] == "ident"


def test_simulate_openpose(walk, h36m_rig):
    a = simulate_predictions(walk, h36m_rig, "typical", seed=9)
    b = simulate_predictions(walk, h36m_rig, "typical", seed=9, convention="openpose")
    conv = load_convention("openpose")
    # applied after placement in the rig world; GT and clean projections follow the convention
    np.testing.assert_array_equal(b.joints3d_gt, conv.apply(a.joints3d_gt, up=a.meta["placement"]["up"]))
    np.testing.assert_array_equal(b.keypoints2d_gt, h36m_rig.in_units("mm").project(b.joints3d_gt))
    moved = [IX[n] for n in conv.joints]
    same = [j for j in range(SK.n_joints) if j not in moved]
    assert b.joints3d_gt[:, same].tobytes() == a.joints3d_gt[:, same].tobytes()
    assert np.all(np.linalg.norm(b.joints3d_gt[:, moved] - a.joints3d_gt[:, moved], axis=-1) > 1)
    # same seed: the same noise draws (the Gaussian error of an untouched point is identical)
    ok = (a.extra["sim_errors"] == 0) & (b.extra["sim_errors"] == 0)
    np.testing.assert_allclose(
        (b.keypoints2d - b.keypoints2d_gt)[ok], (a.keypoints2d - a.keypoints2d_gt)[ok], atol=1e-9
    )
    m = b.meta["convention"]
    assert m["name"] == "openpose" and m["up"] == [0.0, 0.0, 1.0]
    assert m["definition"] == conv.to_dict()
    json.dumps(b.meta)


def test_simulate_uses_the_rigs_up(walk, h36m_rig):
    """A y-up copy of the rig: the convention is applied with the placement's up (+y)."""
    Q = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # z -> y
    rig_mm = h36m_rig.in_units("mm")
    rot = Rig(tuple(replace(c, R=c.R @ Q.T, rvec=None) for c in rig_mm.cameras), "mm")
    a = simulate_predictions(walk, rig_mm, "typical", seed=5, convention="openpose")
    b = simulate_predictions(walk, rot, "typical", seed=5, convention="openpose")
    np.testing.assert_allclose(b.joints3d_gt, a.joints3d_gt @ Q.T, atol=1e-6)
    np.testing.assert_allclose(b.keypoints2d, a.keypoints2d, atol=1e-6)
    assert b.meta["convention"]["up"] == [0.0, 1.0, 0.0]


def test_simulate_no_center(walk, h36m_rig):
    """--no-center: the poses are taken as given; up from --up or from the cameras."""
    placed, _ = place_poses(walk, h36m_rig.in_units("mm"))
    from ppp_toolkit.types import Poses

    p = Poses(placed, walk.skeleton, walk.fps, walk.subject, walk.action, walk.frame_index)
    a = simulate_predictions(walk, h36m_rig, "clean", convention="openpose")
    b = simulate_predictions(p, h36m_rig, "clean", center=False, convention="openpose")
    c = simulate_predictions(p, h36m_rig, "clean", center=False, up="z", convention="openpose")
    np.testing.assert_array_equal(b.joints3d_gt, a.joints3d_gt)
    np.testing.assert_array_equal(c.joints3d_gt, a.joints3d_gt)
