"""import_mocap: joint maps, units, axes, floor, centring, resampling; real CMU data end to end."""

from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.mocap import (
    UNITS_TO_MM,
    builtin_joint_maps,
    find_trials,
    import_mocap,
    joint_map_from_dict,
    limb_lengths,
    load_joint_map,
    resample,
    to_z_up,
    units_to_mm,
)

# The same tiny skeleton as tests/io/test_asf.py (length unit 1 = 1 inch, degrees).
TINY_ASF = """\
:version 1.10
:name tiny
:units
  mass 1.0
  length 1.0
  angle deg
:root
   order TX TY TZ RX RY RZ
   axis XYZ
   position 0 0 0
   orientation 0 0 0
:bonedata
  begin
     id 1
     name thigh
     direction 0 -1 0
     length 10
     axis 0 0 0 XYZ
    dof rx ry rz
  end
  begin
     id 2
     name shin
     direction 0 -1 0
     length 5
     axis 0 90 0 XYZ
    dof rx
  end
  begin
     id 3
     name arm
     direction 1 0 0
     length 4
     axis 0 0 0 XYZ
  end
:hierarchy
  begin
    root thigh arm
    thigh shin
  end
"""
TINY_AMC = (
    "1\nroot 1 2 3 0 0 0\nthigh 0 0 0\nshin 0\n2\nroot 0 0 0 0 90 0\nthigh 0 0 0\nshin 0\n"
    "3\nroot 0 0 0 0 0 0\nthigh 0 0 0\nshin 90\n4\nroot 0 0 0 0 0 0\nthigh 90 90 0\nshin 0\n"
)
# FK of TINY_AMC in ASF units, y-up (worked by hand in tests/io/test_asf.py)
SRC = {
    "root": [[1, 2, 3], [0, 0, 0], [0, 0, 0], [0, 0, 0]],
    "thigh": [[1, -8, 3], [0, -10, 0], [0, -10, 0], [-10, 0, 0]],
    "shin": [[1, -13, 3], [0, -15, 0], [-5, -10, 0], [-15, 0, 0]],
    "arm": [[5, 2, 3], [0, 0, -4], [4, 0, 0], [4, 0, 0]],
}
TINY_SKELETON = {
    "name": "tiny4",
    "joints": ["pelvis", "knee", "ankle", "hand"],
    "parents": {"pelvis": None, "knee": "pelvis", "ankle": "knee", "hand": "pelvis"},
}
TINY_MAP = {"pelvis": "root", "knee": "thigh", "ankle": "shin", "hand": "arm"}


@pytest.fixture
def tiny(tmp_path):
    d = tmp_path / "tiny"
    d.mkdir()
    (d / "tiny.asf").write_text(TINY_ASF)
    (d / "tiny_01.amc").write_text(TINY_AMC)
    sk = tmp_path / "tiny4.json"
    sk.write_text(json.dumps(TINY_SKELETON))
    jm = tmp_path / "map.json"
    jm.write_text(json.dumps(dict(TINY_MAP, skeleton=str(sk))))
    return d, jm, sk


def write_map(tmp_path, d, name="m.json"):
    p = tmp_path / name
    p.write_text(json.dumps(d))
    return p


# ------------------------------------------------------------------ units, axes, resampling
def test_units():
    assert units_to_mm("mm") == 1 and units_to_mm("cm") == 10 and units_to_mm("m") == 1000
    assert units_to_mm("inch") == 25.4
    assert math.isclose(units_to_mm("cmu") / 1000, 0.0254 / 0.45)  # metres = value * 0.0254 / 0.45
    with pytest.raises(InputError, match="unknown unit 'ft'; expected one of mm, cm, m, inch, cmu"):
        units_to_mm("ft")
    assert set(UNITS_TO_MM) == {"mm", "cm", "m", "inch", "cmu"}


def test_z_up_is_a_right_handed_rotation():
    E = np.eye(3)
    R = to_z_up(E).T  # columns = images of the basis vectors
    np.testing.assert_array_equal(R @ [0, 1, 0], [0, 0, 1])  # +y becomes +z
    assert np.isclose(np.linalg.det(R), 1.0) and np.allclose(R @ R.T, E)
    np.testing.assert_array_equal(to_z_up(np.array([1.0, 2, 3])), [1, -3, 2])
    np.testing.assert_array_equal(to_z_up(E, "z"), E)


def test_resample_integer_ratio_picks_frames():
    x = np.arange(10, dtype=float)[:, None, None] * np.ones((1, 2, 3))
    out, idx, rule = resample(x, 120, 30)
    assert idx.tolist() == [0, 4, 8] and rule == "every 4th frame from frame 0"
    np.testing.assert_array_equal(out[:, 0, 0], [0, 4, 8])
    for F in (1, 3, 4, 5, 358, 994):
        assert resample(np.zeros((F, 1, 3)), 120, 30)[1].size == math.ceil(F / 4)
    out, idx, _ = resample(x, 120, 120)
    assert idx.tolist() == list(range(10))


def test_resample_other_ratio_interpolates():
    x = np.arange(10, dtype=float)[:, None, None] * np.ones((1, 1, 3))  # position = frame number
    out, idx, rule = resample(x, 100, 30)  # times k/30 s = source frames 0, 3.33, 6.67 (9.99 > 9)
    np.testing.assert_allclose(out[:, 0, 0], [0, 10 / 3, 20 / 3])
    assert idx.tolist() == [0, 3, 7] and rule.startswith("linear interpolation")
    out, idx, _ = resample(x, 120, 50)  # upsampling is interpolation too: source frames 0, 2.4, 4.8, 7.2
    np.testing.assert_allclose(out[:, 0, 0], [0, 2.4, 4.8, 7.2])
    with pytest.raises(InputError, match="fps must be > 0"):
        resample(x, 120, 0)


# ------------------------------------------------------------------ golden import
def test_golden_import(tiny):
    d, jm, _ = tiny
    p = import_mocap([d], joint_map=str(jm), fps=120)
    assert p.skeleton.joint_names == ("pelvis", "knee", "ankle", "hand") and p.fps == 120
    s = 25.4  # ':units length 1.0' -> 1 inch per unit
    # z-up: (x, y, z) -> (x, -z, y); floor: min ankle height = -15 in -> +15 in;
    # centre: median pelvis (x, -z) = median(1, 0, 0, 0), median(-3, 0, 0, 0) = (0, 0) in
    # (a median: the one displaced frame does not move the others).
    exp = {k: (np.array(v, float)[:, [0, 2, 1]] * [1, -1, 1] + [0, 0, 15]) * s for k, v in SRC.items()}
    np.testing.assert_allclose(p.joints3d[0, 2], np.array([1.0, -3.0, 2]) * s)  # frame 1 ankle, by hand
    for j, src in enumerate(("root", "thigh", "shin", "arm")):
        np.testing.assert_allclose(p.joints3d[:, j], exp[src], atol=1e-9, err_msg=src)
    assert p.subject.tolist() == ["tiny"] * 4 and p.action.tolist() == ["tiny_01"] * 4
    assert p.frame_index.tolist() == [0, 1, 2, 3]
    tr = p.meta["trials"][0]
    assert tr["n_frames_in"] == 4 and tr["n_frames_out"] == 4 and np.isclose(tr["floor_offset_mm"], -15 * s)
    np.testing.assert_allclose(tr["center_offset_mm"], [0.0, 0.0], atol=1e-12)


def test_golden_import_no_center_units_override_and_fps(tiny):
    d, jm, _ = tiny
    p = import_mocap([d], joint_map=str(jm), fps=60, center=False, units="cm", subject="S0")
    assert p.n_frames == 2 and p.frame_index.tolist() == [0, 2] and p.fps == 60
    np.testing.assert_allclose(p.joints3d[0, 0], [10, -30, 20 + 150])  # (1,2,3) cm -> (1,-3,2) cm, floor +15 cm
    assert set(p.subject) == {"S0"}


def test_joint_map_forms(tiny, tmp_path):
    d, _, sk = tiny
    m = {
        "skeleton": str(sk),
        "joints": {
            "pelvis": "root",
            "knee": ["thigh", "shin"],
            "ankle": {"joint": "shin", "end": False},
            "hand": {"mean": ["arm", "root"]},
        },
    }
    p = import_mocap([d], joint_map=str(write_map(tmp_path, m)), fps=120, center=False)
    q = import_mocap([d], joint_map=str(tiny[1]), fps=120, center=False)
    P, Q = p.joints3d, q.joints3d  # Q = pelvis, knee(thigh end), ankle(shin end), hand(arm end)
    # the floor joint (ankle) differs, so compare after removing each file's floor offset
    P = P + [0, 0, p.meta["trials"][0]["floor_offset_mm"]]
    Q = Q + [0, 0, q.meta["trials"][0]["floor_offset_mm"]]
    np.testing.assert_allclose(P[:, 1], (Q[:, 1] + Q[:, 2]) / 2, atol=1e-9)  # mean of two bone ends
    np.testing.assert_allclose(P[:, 2], Q[:, 1], atol=1e-9)  # shin start = thigh end
    np.testing.assert_allclose(P[:, 3], (Q[:, 3] + Q[:, 0]) / 2, atol=1e-9)


def test_builtin_maps():
    assert {"cmu-asf", "cmu-bvh"} <= set(builtin_joint_maps())
    a, b = load_joint_map("cmu-asf"), load_joint_map("cmu-bvh")
    assert a.skeleton == b.skeleton == "h36m17" and a.format == "asf" and b.format == "bvh" and b.units == "cmu"
    assert a.joints["r_knee"][0].name == "rfemur" and b.joints["head"][0].name == "Head" and b.joints["head"][0].end


@pytest.mark.parametrize(
    "m, msg",
    [
        (
            dict(TINY_MAP, elbow="arm"),
            "target joint 'elbow' is not in skeleton 'tiny4'; valid target joints: pelvis, knee, ankle, hand",
        ),
        (dict(TINY_MAP, hand="hand"), "target 'hand' -> source 'hand' is not a joint of"),
        ({"pelvis": "root", "knee": "thigh"}, "joints not mapped: ankle, hand"),
        (dict(TINY_MAP, hand=[]), "an empty list"),
        (dict(TINY_MAP, hand={"joint": "arm", "side": 1}), "unknown keys ['side']"),
        (dict(TINY_MAP, floor_joints=["toe"]), "floor joint 'toe' is not in skeleton"),
        (dict(TINY_MAP, format="bvh"), "joint map is for BVH files"),
    ],
)
def test_joint_map_errors(tiny, tmp_path, m, msg):
    d, _, sk = tiny
    p = write_map(tmp_path, dict(m, skeleton=str(sk)))
    with pytest.raises(InputError) as e:
        import_mocap([d], joint_map=str(p))
    assert msg in str(e.value) and str(p) in str(e.value)


def test_unknown_source_lists_valid_names(tiny, tmp_path):
    d, _, sk = tiny
    p = write_map(tmp_path, dict(TINY_MAP, skeleton=str(sk), knee="femur"))
    with pytest.raises(InputError, match=r"valid source names in tiny.asf .*: root, thigh, arm, shin"):
        import_mocap([d], joint_map=str(p))


def test_map_file_errors(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        load_joint_map(bad)
    with pytest.raises(InputError, match="not a built-in map \\(cmu-asf, cmu-bvh"):
        load_joint_map("nope")
    with pytest.raises(InputError, match="key 'units' must be one of"):
        joint_map_from_dict({"a": "b", "units": "feet"})


def test_skeleton_path_relative_to_map(tiny, tmp_path, monkeypatch):
    d, _, sk = tiny
    p = write_map(tmp_path, dict(TINY_MAP, skeleton=sk.name))
    monkeypatch.chdir(d)  # not the map's folder
    assert import_mocap([d], joint_map=str(p)).skeleton.name == "tiny4"


def test_skeleton_conflict(tiny):
    d, jm, _ = tiny
    with pytest.raises(InputError, match="targets skeleton .* but --skeleton is 'h36m17'"):
        import_mocap([d], joint_map=str(jm), skeleton="h36m17")


# ------------------------------------------------------------------ discovery
def test_find_trials(tiny, tmp_path):
    d, _, _ = tiny
    (d / "tiny_02.amc").write_text(TINY_AMC)
    t = find_trials([d])
    assert [(x.format, x.action, x.subject) for x in t] == [("asf", "tiny_01", "tiny"), ("asf", "tiny_02", "tiny")]
    # explicit files: an .amc given before its .asf still pairs with it; duplicates are dropped
    t = find_trials([d / "tiny_02.amc", d / "tiny.asf", d / "tiny_01.amc", d / "tiny_02.amc"], subject="X")
    assert [(x.action, x.subject, x.skeleton_file.name) for x in t] == [
        ("tiny_02", "X", "tiny.asf"),
        ("tiny_01", "X", "tiny.asf"),
    ]
    # a folder of subject folders
    assert [x.action for x in find_trials([tmp_path])] == ["tiny_01", "tiny_02"]
    b = tmp_path / "131_07.bvh"
    b.write_text("HIERARCHY\n")
    assert [(x.format, x.subject, x.action) for x in find_trials([b])] == [("bvh", "131", "131_07")]


@pytest.mark.parametrize(
    "case, msg",
    [
        ("empty", "folder holds no .asf/.amc or .bvh files"),
        ("two_asf", "must hold exactly one .asf skeleton, found 2"),
        ("no_amc", "holds tiny.asf but no .amc trials"),
        ("amc_only", "needs its .asf skeleton"),
        ("asf_only", "given without any .amc motion"),
        ("missing", "no such file or folder"),
        ("txt", "unknown mocap file type '.txt'"),
    ],
)
def test_find_trials_errors(tiny, tmp_path, case, msg):
    d, _, _ = tiny
    e = tmp_path / "e"
    e.mkdir()
    src = {
        "empty": [e],
        "missing": [tmp_path / "nothing"],
        "amc_only": [d / "tiny_01.amc"],
        "asf_only": [d / "tiny.asf"],
        "txt": [tmp_path / "map.json"],
    }.get(case)
    if case == "two_asf":
        (d / "other.asf").write_text(TINY_ASF)
        src = [d]
    if case == "no_amc":
        shutil.copy(d / "tiny.asf", e / "tiny.asf")
        src = [e]
    if case == "txt":
        (tmp_path / "x.txt").write_text("")
        src = [tmp_path / "x.txt"]
    with pytest.raises(InputError, match=msg):
        find_trials(src)


def test_bvh_needs_units_without_map_units(tmp_path):
    b = tmp_path / "t_01.bvh"
    b.write_text(
        "HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xposition Yposition Zposition\n"
        " JOINT Foot\n {\n  OFFSET 0 -10 0\n  End Site\n  {\n   OFFSET 0 0 5\n  }\n }\n}\n"
        "MOTION\nFrames: 2\nFrame Time: 0.5\n0 20 0\n0 30 0\n"
    )
    sk = tmp_path / "s.json"
    sk.write_text(
        json.dumps({"name": "s2", "joints": ["pelvis", "l_ankle"], "parents": {"pelvis": None, "l_ankle": "pelvis"}})
    )
    m = write_map(tmp_path, {"skeleton": str(sk), "pelvis": "Hips", "l_ankle": "Foot/End Site"})
    with pytest.raises(InputError, match=r"t_01.bvh: BVH files declare no length unit; pass --units"):
        import_mocap([b], joint_map=str(m))
    p = import_mocap([b], joint_map=str(m), units="cm", fps=2, center=False)
    # Hips (0,20,0) cm -> z-up (0,0,200) mm; ankle end site (0,10,5) cm -> (0,-50,100) mm; floor = 100 mm
    np.testing.assert_allclose(p.joints3d[0], [[0, 0, 100], [0, -50, 0]])
    np.testing.assert_allclose(p.joints3d[1], [[0, 0, 200], [0, -50, 100]])
    assert p.meta["trials"][0]["source_fps"] == 2.0


# ------------------------------------------------------------------ real CMU data
REF = {  # femur R/L, tibia R/L (mm), from shared/data/README.md
    "01": ((419.6, 404.0), (423.8, 422.8)),
    "03": ((389.9, 404.2), (436.2, 431.2)),
    "35": ((429.7, 418.3), (451.1, 447.4)),
    "49": ((384.9, 387.1), (460.1, 452.6)),
    "131": ((406.9, 411.5), None),
}
FRAMES_120 = {"35": [358], "49": None, "131": [994]}
# h36m17 bones that are one rigid segment of the CMU skeleton (spine->thorax and thorax->neck span
# several CMU bones with joints between them, so their length varies by design)
RIGID = [
    ("pelvis", "r_hip"),
    ("r_hip", "r_knee"),
    ("r_knee", "r_ankle"),
    ("pelvis", "l_hip"),
    ("l_hip", "l_knee"),
    ("l_knee", "l_ankle"),
    ("pelvis", "spine"),
    ("neck", "head"),
    ("thorax", "l_shoulder"),
    ("l_shoulder", "l_elbow"),
    ("l_elbow", "l_wrist"),
    ("thorax", "r_shoulder"),
    ("r_shoulder", "r_elbow"),
    ("r_elbow", "r_wrist"),
]


def check_real(p, subject):
    sk = p.skeleton
    J = p.joints3d
    assert np.all(np.isfinite(J))
    L = limb_lengths(p)[subject]
    (fr, fl), tib = REF[subject]
    assert abs(L["femur_r"] / fr - 1) < 0.03 and abs(L["femur_l"] / fl - 1) < 0.03
    if tib:
        assert abs(L["tibia_r"] / tib[0] - 1) < 0.03 and abs(L["tibia_l"] / tib[1] - 1) < 0.03
    for side in ("femur", "tibia"):
        assert abs(L[f"{side}_r"] / L[f"{side}_l"] - 1) < 0.05
    for a, b in RIGID:
        for act in np.unique(p.action):
            m = p.action == act
            n = np.linalg.norm(J[m, sk.index(b)] - J[m, sk.index(a)], axis=-1)
            assert np.ptp(n) < 0.1, (a, b, act, np.ptp(n))
    ank = J[:, [sk.index("r_ankle"), sk.index("l_ankle")], 2]
    assert ank.min() > -20.0
    for act in np.unique(p.action):
        m = p.action == act
        assert abs(ank[m].min()) < 20.0  # feet on the floor in every trial
        assert np.all(np.abs(np.median(J[m, 0, :2], 0)) < 30.0)  # centred (median over the kept frames)
    assert np.median(J[:, sk.index("head"), 2] - J[:, 0, 2]) > 300  # z is up


def test_real_35_49_131(data):
    for src, subject in (
        (data / "cmu-asfamc" / "35", "35"),
        (data / "cmu-asfamc" / "49", "49"),
        (data / "cmu-bvh" / "131_01.bvh", "131"),
    ):
        p = import_mocap([src])
        assert p.fps == 30 and p.skeleton.name == "h36m17"
        n_in = [t["n_frames_in"] for t in p.meta["trials"]]
        if FRAMES_120[subject]:
            assert n_in == FRAMES_120[subject]
        assert sum(n_in) == {"35": 358, "49": 2957, "131": 994}[subject]
        assert p.n_frames == sum(math.ceil(n / 4) for n in n_in)
        assert set(p.subject) == {subject}
        first = p.action == p.action[0]
        assert p.frame_index[first][:3].tolist() == [0, 4, 8]
        check_real(p, subject)


def test_real_01_03_one_trial_each(data):
    for subject, trial in (("01", "01_14"), ("03", "03_02")):
        d = data / "cmu-asfamc" / subject
        p = import_mocap([d / f"{subject}.asf", d / f"{trial}.amc"])
        assert p.action[0] == trial and p.subject[0] == subject
        check_real(p, subject)


def test_real_deterministic_and_center_option(data):
    src = [data / "cmu-asfamc" / "35"]
    a, b = import_mocap(src), import_mocap(src)
    np.testing.assert_array_equal(a.joints3d, b.joints3d)
    c = import_mocap(src, center=False)
    off = a.meta["trials"][0]["center_offset_mm"]
    np.testing.assert_allclose(c.joints3d[..., :2] - off, a.joints3d[..., :2], atol=1e-9)
    np.testing.assert_allclose(c.joints3d[..., 2], a.joints3d[..., 2])


def test_one_corrupt_frame_does_not_move_the_others(tmp_path):
    """Issue 13: centring by the median pelvis; a translation beyond 1e5 mm refused naming the frame."""
    from tests.io.test_bvh import TINY_BVH

    def bvh(rows, name):
        head = TINY_BVH.split("MOTION")[0]
        body = "MOTION\nFrames: %d\nFrame Time: 0.0083333\n" % len(rows) + "\n".join(rows) + "\n"
        p = tmp_path / name
        p.write_text(head + body)
        return p

    ok = ["%d 0 0 0 0 0 0 0 0 0 0 0" % (i % 3) for i in range(9)]
    glitch = list(ok)
    glitch[4] = "500 0 0 0 0 0 0 0 0 0 0 0"  # one displaced (but plausible) frame
    m = write_map(
        tmp_path, {"skeleton": str(_two_joint_skeleton(tmp_path)), "pelvis": "Hips", "l_ankle": "Knee/End Site"}
    )
    a = import_mocap([bvh(ok, "a_01.bvh")], joint_map=str(m), units="cm", fps=120)
    b = import_mocap([bvh(glitch, "b_01.bvh")], joint_map=str(m), units="cm", fps=120)
    keep = np.arange(9) != 4
    np.testing.assert_array_equal(a.joints3d[keep], b.joints3d[keep])
    sunk = list(ok)
    sunk[5] = "0 -500 0 0 0 0 0 0 0 0 0 0"  # one frame 5 m below the floor (within the world bound)
    c = import_mocap([bvh(sunk, "s_01.bvh")], joint_map=str(m), units="cm", fps=120)
    keep = np.arange(9) != 5
    np.testing.assert_array_equal(a.joints3d[keep], c.joints3d[keep])  # the floor is not moved
    assert c.joints3d[5, :, 2].max() == pytest.approx(a.joints3d[5, :, 2].max() - 5000.0)
    bad = list(ok)
    bad[6] = "1e30 0 0 0 0 0 0 0 0 0 0 0"
    with pytest.raises(InputError, match=r"c_01\.bvh: key 'motion': frame 6, joint 0 \(pelvis\).*100000 mm"):
        import_mocap([bvh(bad, "c_01.bvh")], joint_map=str(m), units="cm", fps=120)
    bad = list(ok)
    bad[2] = "0 0 0 1e30 0 0 0 0 0 0 0 0"
    with pytest.raises(InputError, match=r"d_01\.bvh: MOTION frame 3, joint 'Hips', channel zrotation"):
        import_mocap([bvh(bad, "d_01.bvh")], joint_map=str(m), units="cm", fps=120)
    with pytest.raises(InputError, match=r"--fps: expected a value in \(0, 1000\].*GiB per second"):
        import_mocap([bvh(ok, "a_01.bvh")], joint_map=str(m), units="cm", fps=1e9)


def _two_joint_skeleton(tmp_path):
    sk = tmp_path / "s2.json"
    sk.write_text(
        json.dumps({"name": "s2", "joints": ["pelvis", "l_ankle"], "parents": {"pelvis": None, "l_ankle": "pelvis"}})
    )
    return sk


def test_amc_corrupt_values_refused(tiny):
    d, jm, _ = tiny
    (d / "tiny_01.amc").write_text(TINY_AMC.replace("shin 90", "shin 1e30"))
    with pytest.raises(InputError, match=r"tiny_01\.amc: frame 3, bone 'shin', channel rx: value 1e\+30"):
        import_mocap([d], joint_map=str(jm), fps=120)
    (d / "tiny_01.amc").write_text(TINY_AMC.replace("root 1 2 3", "root 1e30 2 3"))
    with pytest.raises(InputError, match=r"key 'motion': frame 0, joint 0 \(pelvis\).*100000 mm"):
        import_mocap([d], joint_map=str(jm), fps=120)
