"""ASF/AMC reader + forward kinematics: golden values worked by hand, errors, real CMU data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.asf import count_amc_frames, forward_kinematics, read_amc, read_asf

# A 3-bone skeleton.  root -> thigh (down 10) -> shin (down 5), root -> arm (+x 4, no dof).
# shin's local axis frame is rotated 90 deg about y (C = Ry(90)), so its rx motion turns
# about C @ x = -z in the global rest frame.
TINY_ASF = """\
# tiny test skeleton
:version 1.10
:name tiny
:units
  mass 1.0
  length 1.0
  angle deg
:documentation
  hand-written for tests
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
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 2
     name shin
     direction 0 -1 0
     length 5
     axis 0 90 0 XYZ
    dof rx
    limits (-10.0 170.0)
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

TINY_AMC = """\
#!OML:ASF tiny.asf
:FULLY-SPECIFIED
:DEGREES
1
root 1 2 3 0 0 0
thigh 0 0 0
shin 0
2
root 0 0 0 0 90 0
thigh 0 0 0
shin 0
3
root 0 0 0 0 0 0
thigh 0 0 0
shin 90
4
root 0 0 0 0 0 0
thigh 90 90 0
shin 0
"""

# Expected positions worked by hand (rotations: Rx(90) y->z, Ry(90) x->-z z->x, Rz(90) x->y).
# frame 1: translation only.
# frame 2: root Ry(90): thigh/shin point along -y (unchanged), arm (4,0,0) -> (0,0,-4).
# frame 3: shin rx=90 in its frame C=Ry(90): C Rx(90) C^T = rotation of -90 deg about z,
#          which takes the shin direction (0,-1,0) to (-1,0,0): shin end = (0,-10,0) + 5*(-1,0,0).
# frame 4: thigh dof rx ry rz = 90 90 0 -> M = Rz(0) Ry(90) Rx(90) (rx applied first):
#          (0,-1,0) -Rx(90)-> (0,0,-1) -Ry(90)-> (-1,0,0); the shin follows the thigh.
GOLDEN = {
    "root": [[1, 2, 3], [0, 0, 0], [0, 0, 0], [0, 0, 0]],
    "thigh": [[1, -8, 3], [0, -10, 0], [0, -10, 0], [-10, 0, 0]],
    "shin": [[1, -13, 3], [0, -15, 0], [-5, -10, 0], [-15, 0, 0]],
    "arm": [[5, 2, 3], [0, 0, -4], [4, 0, 0], [4, 0, 0]],
}


def write(tmp_path: Path, asf=TINY_ASF, amc=TINY_AMC, name="tiny"):
    a = tmp_path / f"{name}.asf"
    m = tmp_path / f"{name}_01.amc"
    a.write_text(asf)
    m.write_text(amc)
    return a, m


def test_read_asf_fields(tmp_path):
    a, _ = write(tmp_path)
    sk = read_asf(a)
    assert sk.name == "tiny" and sk.length_unit == 1.0 and sk.angle_unit == "deg"
    assert sk.bone_names == ("thigh", "arm", "shin")  # parents before children
    assert sk.bones["shin"].parent == "thigh" and sk.bones["arm"].parent == "root"
    assert sk.bones["thigh"].dof == ("rx", "ry", "rz") and sk.bones["arm"].dof == ()
    np.testing.assert_allclose(sk.bones["shin"].axis, [0, 90, 0])
    assert sk.channels() == {"root": ("tx", "ty", "tz", "rx", "ry", "rz"), "thigh": ("rx", "ry", "rz"), "shin": ("rx",)}


def test_golden_fk(tmp_path):
    a, m = write(tmp_path)
    sk = read_asf(a)
    mo = read_amc(m, sk)
    assert mo.n_frames == 4 and mo.frame_numbers.tolist() == [1, 2, 3, 4]
    pos = forward_kinematics(sk, mo)
    for k, v in GOLDEN.items():
        np.testing.assert_allclose(pos[k], v, atol=1e-9, err_msg=k)


def test_dof_order_is_rotation_order(tmp_path):
    # 'dof ry rx' with values (90, 90): ry applied first -> M = Rx(90) Ry(90):
    # (0,-1,0) -Ry-> (0,-1,0) -Rx-> (0,0,-1): thigh end (0,0,-10).
    asf = TINY_ASF.replace(
        "dof rx ry rz\n    limits (-160.0 20.0)\n           (-70.0 70.0)\n           (-60.0 70.0)", "dof ry rx"
    )
    amc = ":DEGREES\n1\nroot 0 0 0 0 0 0\nthigh 90 90\nshin 0\n"
    a, m = write(tmp_path, asf, amc)
    pos = forward_kinematics(read_asf(a), read_amc(m, read_asf(a)), ["thigh"])
    np.testing.assert_allclose(pos["thigh"], [[0, 0, -10]], atol=1e-9)


def test_root_order_and_radians(tmp_path):
    # root channels listed as RZ RY RX TX TY TZ; angles in radians: rz = pi/2 turns the arm to +y.
    asf = TINY_ASF.replace("order TX TY TZ RX RY RZ", "order RZ RY RX TX TY TZ").replace("angle deg", "angle rad")
    amc = "1\nroot 1.5707963267948966 0 0 1 2 3\nthigh 0 0 0\nshin 0\n"
    a, m = write(tmp_path, asf, amc)
    sk = read_asf(a)
    pos = forward_kinematics(sk, read_amc(m, sk), ["arm", "root"])
    np.testing.assert_allclose(pos["root"], [[1, 2, 3]], atol=1e-9)
    np.testing.assert_allclose(pos["arm"], [[1, 6, 3]], atol=1e-9)


def test_fk_subset_matches_full(tmp_path):
    a, m = write(tmp_path)
    sk = read_asf(a)
    mo = read_amc(m, sk)
    full = forward_kinematics(sk, mo)
    part = forward_kinematics(sk, mo, ["shin"])
    assert list(part) == ["shin"]
    np.testing.assert_array_equal(part["shin"], full["shin"])


def test_bone_order_may_vary_between_frames(tmp_path):
    amc = "1\nshin 0\nroot 1 2 3 0 0 0\nthigh 0 0 0\n2\nroot 0 0 0 0 90 0\nshin 0\nthigh 0 0 0\n"
    a, m = write(tmp_path, amc=amc)
    sk = read_asf(a)
    pos = forward_kinematics(sk, read_amc(m, sk))
    np.testing.assert_allclose(pos["arm"], [[5, 2, 3], [0, 0, -4]], atol=1e-9)


@pytest.mark.parametrize(
    "amc, msg",
    [
        (
            TINY_AMC.rstrip("\n").rsplit("\n", 1)[0] + "\n",
            "frame 4 of 4 (line 16): bone 'shin' is missing (truncated frame?)",
        ),
        (TINY_AMC.replace("thigh 90 90 0", "thigh 90 90"), "bone 'thigh' expects 3 values (rx ry rz), got 2"),
        (TINY_AMC.replace("shin 90", "foot 90"), "bone 'foot' is not in the ASF tiny.asf"),
        (TINY_AMC.replace("shin 90", "shin abc"), "'abc' is not a number"),
        (TINY_AMC.replace("3\nroot", "3\nshin 0\nroot"), "bone 'shin' appears 2 times"),
        (":FULLY-SPECIFIED\n", "no frames found"),
    ],
)
def test_amc_errors_name_file_and_line(tmp_path, amc, msg):
    a, m = write(tmp_path, amc=amc)
    with pytest.raises(InputError) as e:
        read_amc(m, read_asf(a))
    assert str(m) in str(e.value) and msg in str(e.value)


@pytest.mark.parametrize(
    "edit, msg",
    [
        (("dof rx\n", "dof rx l\n"), "dof 'l' is not supported"),
        (("    thigh shin\n", "    thigh shin knee\n"), "unknown bone 'knee'"),
        (("     length 5\n", ""), "bone 'shin' has no 'length'"),
        (("    root thigh arm\n", "    root thigh\n"), "not connected to the root in :hierarchy: arm"),
        ((":bonedata", ":nobones"), "not an ASF file"),
        (("axis 0 90 0 XYZ", "axis 0 90 0 XYQ"), "permutation of XYZ"),
    ],
)
def test_asf_errors(tmp_path, edit, msg):
    a, _ = write(tmp_path, asf=TINY_ASF.replace(*edit))
    with pytest.raises(InputError) as e:
        read_asf(a)
    assert str(a) in str(e.value) and msg in str(e.value)


# ------------------------------------------------------------------ real CMU data
CMU_FRAMES = {"01": (14, 54857), "03": (4, 10082), "35": (1, 358), "49": (3, 2957)}
CMU_FEMUR = {"01": (419.6, 404.0), "03": (389.9, 404.2), "35": (429.7, 418.3), "49": (384.9, 387.1)}
CMU_TIBIA = {"01": (423.8, 422.8), "03": (436.2, 431.2), "35": (451.1, 447.4), "49": (460.1, 452.6)}
MM = 25.4 / 0.45


@pytest.mark.parametrize("subject", sorted(CMU_FRAMES))
def test_cmu_frame_counts_light(data, subject):
    amcs = sorted((data / "cmu-asfamc" / subject).glob("*.amc"))
    n, frames = CMU_FRAMES[subject]
    assert len(amcs) == n
    assert sum(count_amc_frames(p) for p in amcs) == frames


@pytest.mark.parametrize("subject", ["35", "49"])
def test_cmu_full_parse_and_bone_lengths(data, subject):
    d = data / "cmu-asfamc" / subject
    sk = read_asf(d / f"{subject}.asf")
    assert sk.length_unit == 0.45 and len(sk.bones) == 30
    total = 0
    for amc in sorted(d.glob("*.amc")):
        mo = read_amc(amc, sk)
        total += mo.n_frames
        pos = forward_kinematics(sk, mo, ["rhipjoint", "rfemur", "rtibia", "lhipjoint", "lfemur", "ltibia"])
        for side, k in (("r", 0), ("l", 1)):
            fem = np.linalg.norm(pos[f"{side}femur"] - pos[f"{side}hipjoint"], axis=1) * MM
            tib = np.linalg.norm(pos[f"{side}tibia"] - pos[f"{side}femur"], axis=1) * MM
            assert np.ptp(fem) < 0.1 and np.ptp(tib) < 0.1  # constant over time
            assert abs(np.median(fem) / CMU_FEMUR[subject][k] - 1) < 0.03
            assert abs(np.median(tib) / CMU_TIBIA[subject][k] - 1) < 0.03
    assert total == CMU_FRAMES[subject][1]
