"""Poses and predictions files: round trips, units, provenance, atomicity, validation messages."""

from __future__ import annotations

import numpy as np
import pytest

import ppp_toolkit
from ppp_toolkit.cameras import Camera, Rig
from ppp_toolkit.errors import InputError
from ppp_toolkit.io import formats
from ppp_toolkit.io.formats import Poses, Predictions, read_poses, read_predictions, write_poses, write_predictions
from ppp_toolkit.io.store import provenance, read_arrays, write_arrays
from ppp_toolkit.skeleton import load_skeleton

FMTS = ["npz", "h5"]
F, V, J = 6, 3, 17


def ring_rig(V=V, units="mm") -> Rig:
    """V cameras on a 4 m circle at 1.5 m height looking at (0, 0, 1 m); world z up, mm."""
    cams = []
    for i in range(V):
        a = 2 * np.pi * i / V
        c = np.array([4000 * np.cos(a), 4000 * np.sin(a), 1500.0])
        z = np.array([0, 0, 1000.0]) - c
        z /= np.linalg.norm(z)
        x = np.cross(z, [0, 0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        K = np.array([[1100.0, 0, 500], [0, 1100.0, 480], [0, 0, 1]])
        cams.append(Camera(K, R, -R @ c, [-0.1, 0.05, 1e-3, -1e-3, 0.0], (1000, 960), f"c{i}"))
    rig = Rig(tuple(cams), "mm")
    return rig.in_units(units)


@pytest.fixture(scope="module")
def sk():
    return load_skeleton("h36m17")


def joints(seed=0, F=F):
    rng = np.random.default_rng(seed)
    return rng.normal(0, 250, (F, J, 3)) + [0, 0, 1000.0]


def full_poses(sk) -> Poses:
    X = joints()
    X[2, 5] = np.nan  # a missing joint survives the trip
    return Poses(
        X,
        sk,
        fps=120.0,
        subject=np.array(["01", "01", "35", "35", "49", "49"]),
        action=np.array(["walk"] * 3 + ["jump"] * 3),
        frame_index=np.arange(10, 10 + F),
        extra={"filled": np.zeros((F, J), bool), "reproj_error": np.ones((F, J))},
        meta={"method": "HT", "lambdas": {"1": 0.3}},
        provenance=provenance(command="ppp test", params={"a": 1}, seed=3),
    )


def full_predictions(sk, units="mm") -> Predictions:
    rig = ring_rig(units=units)
    X = joints(1)
    kp = rig.in_units("mm").project(X)
    rng = np.random.default_rng(2)
    conf = rng.uniform(0.2, 1.0, (F, V, J))
    kp[0, 1, 3] = np.nan
    return Predictions(
        kp + rng.normal(0, 2, kp.shape),
        conf,
        rig,
        sk,
        joints3d_gt=X,
        keypoints2d_gt=kp,
        subject=np.array(["S9"] * F),
        action=np.array(["walking"] * F),
        frame_index=np.arange(F) * 2,
        fps=50.0,
        extra={"heat": np.ones((F, V, J))},
        meta={"preset": "typical"},
        provenance=provenance(command="ppp simulate"),
    )


# ---------------------------------------------------------------------- round trips
@pytest.mark.parametrize("fmt", FMTS)
@pytest.mark.parametrize("units", ["mm", "m"])
def test_poses_round_trip(tmp_path, sk, fmt, units):
    p = tmp_path / f"poses.{fmt}"
    P = full_poses(sk)
    write_poses(p, P, units=units)
    Q = read_poses(p, skeleton=sk)
    assert np.allclose(Q.joints3d, P.joints3d, equal_nan=True, rtol=1e-12, atol=1e-9)
    assert np.isnan(Q.joints3d[2, 5]).all()
    assert Q.skeleton.same_as(sk) and Q.fps == 120.0
    assert Q.subject.tolist() == P.subject.tolist() and Q.action.tolist() == P.action.tolist()
    assert np.array_equal(Q.frame_index, P.frame_index) and Q.frame_index.dtype == np.int64
    assert set(Q.extra) == {"filled", "reproj_error"}
    assert Q.extra["filled"].dtype == bool and np.array_equal(Q.extra["reproj_error"], P.extra["reproj_error"])
    assert Q.meta == P.meta and Q.provenance == P.provenance
    raw = read_arrays(p)
    assert str(raw["units"]) == units
    scale = 1.0 if units == "mm" else 1e-3  # the file holds the unit it states
    assert np.allclose(raw["joints3d"], P.joints3d * scale, equal_nan=True)
    assert raw["joint_names"].tolist() == list(sk.joint_names) and str(raw["skeleton"]) == "h36m17"


@pytest.mark.parametrize("fmt", FMTS)
@pytest.mark.parametrize("units", ["mm", "m"])
def test_predictions_round_trip(tmp_path, sk, fmt, units):
    p = tmp_path / f"pred.{fmt}"
    P = full_predictions(sk, units)
    write_predictions(p, P)
    Q = read_predictions(p)
    assert np.allclose(Q.keypoints2d, P.keypoints2d, equal_nan=True)
    assert Q.confidence[0, 1, 3] == 0  # NaN keypoint -> confidence 0
    ok = ~np.isnan(P.keypoints2d).any(-1)
    assert np.array_equal(Q.confidence[ok], P.confidence[ok])
    assert Q.rig.units == units and Q.rig.names == P.rig.names
    for a, b in zip(Q.rig, P.rig):
        for key in ("K", "R", "t", "dist", "image_size"):
            assert np.array_equal(getattr(a, key), getattr(b, key)), key
    assert np.allclose(Q.joints3d_gt, P.joints3d_gt, rtol=1e-12, atol=1e-9)  # back in mm
    assert np.allclose(Q.keypoints2d_gt, P.keypoints2d_gt, equal_nan=True)
    assert Q.subject.tolist() == ["S9"] * F and Q.action.tolist() == ["walking"] * F
    assert np.array_equal(Q.frame_index, P.frame_index) and Q.fps == 50.0
    assert set(Q.extra) == {"heat"} and Q.meta == {"preset": "typical"} and Q.provenance == P.provenance
    raw = read_arrays(p)
    scale = 1.0 if units == "mm" else 1e-3
    assert np.allclose(raw["joints3d_gt"], P.joints3d_gt * scale)  # written in the rig's units
    gt = Q.gt_poses()
    assert gt.joints3d.shape == (F, J, 3) and gt.subject.tolist() == ["S9"] * F


def test_minimal_files_and_defaults(tmp_path, sk):
    """Only the required keys: confidence defaults to 1 (0 where a keypoint is NaN), fps 30."""
    rig = ring_rig()
    kp = rig.project(joints(3))
    kp[1, 0, 4, 0] = np.nan  # one coordinate missing is a missing keypoint
    arr = rig.to_arrays()
    p = tmp_path / "min.npz"
    write_arrays(
        p,
        {
            "keypoints2d": kp,
            "K": arr["K"],
            "R": arr["R"],
            "t": arr["t"],
            "units": "mm",
            "joint_names": np.array(sk.joint_names),
        },
    )
    Q = read_predictions(p)
    assert Q.confidence.shape == (F, V, J) and Q.fps == 30.0
    assert Q.confidence[1, 0, 4] == 0 and np.isnan(Q.keypoints2d[1, 0, 4]).all()
    assert (np.delete(Q.confidence.reshape(-1), np.ravel_multi_index((1, 0, 4), (F, V, J))) == 1).all()
    assert np.array_equal(Q.rig[0].dist, np.zeros(5)) and Q.rig.names == ["cam0", "cam1", "cam2"]
    assert Q.skeleton.same_as(sk) and Q.joints3d_gt is None and Q.meta == {} and Q.provenance == {}
    # confidence None on write -> 1 (0 where NaN)
    write_predictions(tmp_path / "w.h5", Predictions(kp, None, rig, sk))
    assert np.array_equal(read_predictions(tmp_path / "w.h5").confidence, Q.confidence)


def test_custom_skeleton_is_embedded(tmp_path):
    d = load_skeleton("h36m17").to_dict()
    d["name"] = "my17"
    from ppp_toolkit.skeleton import skeleton_from_dict

    mine = skeleton_from_dict(d)
    write_poses(tmp_path / "p.npz", Poses(joints(), mine))
    Q = read_poses(tmp_path / "p.npz")
    assert Q.skeleton.name == "my17" and Q.skeleton.same_as(mine)


# ---------------------------------------------------------------------- provenance
@pytest.mark.parametrize("fmt", FMTS)
def test_provenance_present(tmp_path, sk, fmt):
    src = tmp_path / "input.bin"
    src.write_bytes(b"source data")
    prov = provenance(inputs=[src], command="ppp triangulate input.bin", params={"method": "HT"}, seed=0)
    p = tmp_path / f"out.{fmt}"
    write_poses(p, Poses(joints(), sk), prov=prov)
    Q = read_poses(p)
    assert Q.provenance["version"] == ppp_toolkit.__version__
    assert Q.provenance["command"] == "ppp triangulate input.bin" and Q.provenance["time"]
    assert Q.provenance["inputs"][0]["sha256"] == prov["inputs"][0]["sha256"] and len(prov["inputs"][0]["sha256"]) == 64
    # without an explicit record a default one is still written
    write_predictions(tmp_path / f"pr.{fmt}", Predictions(ring_rig().project(joints()), None, ring_rig(), sk))
    pr = read_predictions(tmp_path / f"pr.{fmt}").provenance
    assert {"toolkit", "version", "command", "time", "inputs", "params", "seed"} <= set(pr)


# ---------------------------------------------------------------------- atomic
def test_invalid_write_leaves_no_file(tmp_path, sk):
    p = tmp_path / "bad.npz"
    with pytest.raises(InputError, match=r"bad\.npz: key 'joints3d': skeleton 'h36m17' has 17 joints, got J = 16"):
        write_poses(p, Poses(joints()[:, :16], sk))
    with pytest.raises(InputError, match=r"key 'subject': expected shape \(6,\)"):
        write_poses(p, Poses(joints(), sk, subject=np.array(["a"])))
    with pytest.raises(InputError, match="key 'confidence'"):
        P = full_predictions(sk)
        P.confidence = P.confidence + 1
        write_predictions(p, P)
    with pytest.raises(InputError, match=r"key 'K': rig has 3 cameras but keypoints2d has V = 2"):
        P = full_predictions(sk)
        P.keypoints2d = P.keypoints2d[:, :2]
        write_predictions(p, P)
    with pytest.raises(InputError, match="units must be one of"):
        write_poses(p, Poses(joints(), sk), units="cm")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("fmt", FMTS)
def test_crash_during_write_leaves_no_file(tmp_path, sk, fmt, monkeypatch):
    def boom(path, data):
        from ppp_toolkit.io.atomic import atomic_path

        with atomic_path(path) as tmp:
            tmp.write_bytes(b"half a file")
            raise OSError("no space left on device")

    monkeypatch.setattr(formats, "write_arrays", boom)
    with pytest.raises(OSError):
        write_predictions(tmp_path / f"x.{fmt}", full_predictions(sk))
    assert list(tmp_path.iterdir()) == []


# ---------------------------------------------------------------------- validation on read
def good_pred_dict(sk):
    rig = ring_rig()
    d = dict(rig.to_arrays())
    d.update(
        keypoints2d=rig.project(joints()),
        confidence=np.full((F, V, J), 0.9),
        skeleton="h36m17",
        joint_names=np.array(sk.joint_names),
    )
    return d


def _bad_R(d):
    d["R"] = d["R"].copy()
    d["R"][1] *= 1.5


def _set(key, value):
    return lambda d: d.__setitem__(key, value(d) if callable(value) else value)


PRED_CASES = [
    (
        "keypoints2d shape",
        _set("keypoints2d", lambda d: d["keypoints2d"][..., 0]),
        r"key 'keypoints2d': expected shape \(\*, \*, \*, 2\), got \(6, 3, 17\)",
    ),
    (
        "keypoints2d dtype",
        _set("keypoints2d", np.full((F, V, J, 2), "x")),
        r"key 'keypoints2d': expected a float array, got dtype <U1",
    ),
    (
        "V mismatch K",
        _set("K", lambda d: d["K"][:2]),
        r"key 'K': expected shape \(3, 3, 3\) \(one per view\), got \(2, 3, 3\)",
    ),
    ("R shape", _set("R", lambda d: d["R"][:2]), r"key 'R': expected shape \(3, 3, 3\), got \(2, 3, 3\)"),
    ("missing units", lambda d: d.pop("units"), r"missing key 'units'"),
    ("bad units", _set("units", "inch"), r"key 'units': expected one of 'mm', 'cm', 'm', got 'inch'"),
    (
        "confidence > 1",
        _set("confidence", np.full((F, V, J), 1.5)),
        r"key 'confidence': values must lie in \[0, 1\] \(up to 1.1 is accepted and clipped to 1\), got min 1.5, max 1.5",
    ),
    ("confidence < 0", _set("confidence", lambda d: d["confidence"] - 1.0), r"key 'confidence'.*min -0.1"),
    (
        "confidence shape",
        _set("confidence", np.ones((F, V))),
        r"key 'confidence': expected shape \(6, 3, 17\), got \(6, 3\)",
    ),
    (
        "inf keypoints",
        lambda d: d["keypoints2d"].__setitem__((0, 0, 0, 0), np.inf),
        r"key 'keypoints2d': contains infinite values \(use NaN for missing\)",
    ),
    ("nan in K", lambda d: d["K"].__setitem__((0, 0, 2), np.nan), r"key 'K': contains NaN or infinite"),
    (
        "J mismatch",
        lambda d: d.update(keypoints2d=d["keypoints2d"][:, :, :15], confidence=d["confidence"][:, :, :15]),
        r"key 'keypoints2d': skeleton 'h36m17' has 17 joints, got J = 15",
    ),
    ("bad R", _bad_R, r"camera 'c1': R is not a rotation"),
    (
        "one view",
        lambda d: d.update(keypoints2d=d["keypoints2d"][:, :1], confidence=d["confidence"][:, :1]),
        r"need at least 2 views",
    ),
    (
        "camera names",
        _set("camera_names", np.array(["a", "b"])),
        r"key 'camera_names': expected shape \(3,\), got \(2,\)",
    ),
    (
        "frame labels",
        _set("subject", np.array(["S9"] * 4)),
        r"key 'subject': expected shape \(6,\) \(one per frame\), got \(4,\)",
    ),
    (
        "float frame index",
        _set("frame_index", np.arange(F) * 1.5),
        r"key 'frame_index': expected integers, got dtype float64",
    ),
    ("bad fps", _set("fps", np.float64(-1)), r"key 'fps': expected a positive number, got -1"),
    ("unknown skeleton", _set("skeleton", "coco99"), r"key 'skeleton'.*coco99"),
    (
        "gt shape",
        _set("joints3d_gt", np.zeros((F, J, 2))),
        r"key 'joints3d_gt': expected shape \(6, 17, 3\), got \(6, 17, 2\)",
    ),
]


@pytest.mark.parametrize("fmt", FMTS)
@pytest.mark.parametrize("label,mutate,msg", PRED_CASES, ids=[c[0] for c in PRED_CASES])
def test_predictions_validation(tmp_path, sk, fmt, label, mutate, msg):
    d = good_pred_dict(sk)
    mutate(d)
    p = tmp_path / f"bad_{label.replace(' ', '_')}.{fmt}"
    write_arrays(p, d)
    with pytest.raises(InputError, match=msg) as e:
        read_predictions(p)
    assert str(e.value).startswith(str(p)), str(e.value)  # names the file first
    assert "\n" not in str(e.value)


POSES_CASES = [
    ("shape", _set("joints3d", np.zeros((F, J))), r"key 'joints3d': expected shape \(\*, \*, 3\), got \(6, 17\)"),
    ("missing", lambda d: d.pop("joints3d"), r"missing key 'joints3d' \(expected shape \(\*, \*, 3\)\)"),
    ("missing units", lambda d: d.pop("units"), r"missing key 'units' \(expected 'mm' or 'm'\)"),
    ("bad units", _set("units", "cm"), r"key 'units': expected 'mm' or 'm', got 'cm'"),
    (
        "units not a string",
        _set("units", np.ones(2)),
        r"key 'units': expected a string, got dtype float64 shape \(2,\)",
    ),
    (
        "J mismatch",
        _set("joints3d", np.zeros((F, 16, 3))),
        r"key 'joints3d': skeleton 'h36m17' has 17 joints, got J = 16",
    ),
    ("inf", _set("joints3d", np.full((F, J, 3), np.inf)), r"key 'joints3d': contains infinite values"),
    ("no skeleton", lambda d: (d.pop("skeleton"), d.pop("joint_names")), r"neither 'skeleton' nor 'joint_names'"),
    (
        "bad embedded skeleton",
        _set("skeleton", '{"name": "x", "joints": ["a"], "parents": {"a": "b"}}'),
        r"unknown parent 'b'",
    ),
    ("bad meta", _set("meta", "not json"), r"key 'meta': expected a JSON string"),
]


@pytest.mark.parametrize("fmt", FMTS)
@pytest.mark.parametrize("label,mutate,msg", POSES_CASES, ids=[c[0] for c in POSES_CASES])
def test_poses_validation(tmp_path, sk, fmt, label, mutate, msg):
    d = {"joints3d": joints(), "units": "mm", "skeleton": "h36m17", "joint_names": np.array(sk.joint_names)}
    mutate(d)
    p = tmp_path / f"bad.{fmt}"
    write_arrays(p, d)
    with pytest.raises(InputError, match=msg) as e:
        read_poses(p)
    assert str(p) in str(e.value)


def test_expected_skeleton_mismatch(tmp_path, sk):
    d = sk.to_dict()
    d["name"] = "other"
    d["parents"]["head"] = "thorax"
    from ppp_toolkit.skeleton import skeleton_from_dict

    write_poses(tmp_path / "p.npz", Poses(joints(), skeleton_from_dict(d)))
    with pytest.raises(InputError, match="differs from the expected 'h36m17'"):
        read_poses(tmp_path / "p.npz", skeleton=sk)


def test_poses_select(sk):
    P = full_poses(sk)
    Q = P.select(P.subject == "35")
    assert Q.n_frames == 2 and Q.extra["filled"].shape == (2, J) and Q.frame_index.tolist() == [12, 13]
    assert Poses(joints(), sk).labels("subject").tolist() == ["all"] * F
