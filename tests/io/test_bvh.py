"""BVH reader + forward kinematics: golden values worked by hand, errors, the real CMU BVH."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.bvh import count_bvh_frames, forward_kinematics, read_bvh

# Hips (6 channels, rotation order Z X Y) -> Knee (0,-10,0; Z Y X) -> End Site (0,-5,0)
#      -> Arm (4,0,0; X Y Z, unindented lines) -> End Site (2,0,0)
TINY_BVH = """\
HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Knee
  {
    OFFSET 0 -10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 -5 0
    }
  }
  JOINT Arm
  {
OFFSET 4 0 0
CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 2 0 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0083333
1 2 3 0 0 0 0 0 0 0 0 0
0 0 0 90 0 0 0 0 0 0 0 0
0 0 0 0 0 0 90 0 90 90 90 0
"""

# Worked by hand (R_local = product of the rotation channels in listed order):
# frame 1: translation (1,2,3) only.
# frame 2: root Zrotation 90: (0,-10,0) -> (10,0,0); (4,0,0) -> (0,4,0); children follow.
# frame 3: Knee Z=90, Y=0, X=90: R = Rz(90) Rx(90); End (0,-5,0) -Rx-> (0,0,-5) -Rz-> (0,0,-5).
#          Arm X=90, Y=90, Z=0: R = Rx(90) Ry(90); End (2,0,0) -Ry-> (0,0,-2) -Rx-> (0,2,0).
GOLDEN = {
    "Hips": [[1, 2, 3], [0, 0, 0], [0, 0, 0]],
    "Knee": [[1, -8, 3], [10, 0, 0], [0, -10, 0]],
    "Knee/End Site": [[1, -13, 3], [15, 0, 0], [0, -10, -5]],
    "Arm": [[5, 2, 3], [0, 4, 0], [4, 0, 0]],
    "Arm/End Site": [[7, 2, 3], [0, 6, 0], [4, 2, 0]],
}


def write(tmp_path, text=TINY_BVH, name="tiny_01.bvh"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_parse(tmp_path):
    b = read_bvh(write(tmp_path))
    assert b.point_names == ("Hips", "Knee", "Knee/End Site", "Arm", "Arm/End Site")
    assert b.n_frames == 3 and b.motion.shape == (3, 12) and b.fps == 120.0
    assert b.joints[1].channels == ("zrotation", "yrotation", "xrotation") and b.joints[1].first_channel == 6
    assert b.joints[2].end_site and b.joints[2].parent == 1
    assert count_bvh_frames(b.path) == 3


def test_golden_fk(tmp_path):
    pos = forward_kinematics(read_bvh(write(tmp_path)))
    for k, v in GOLDEN.items():
        np.testing.assert_allclose(pos[k], v, atol=1e-9, err_msg=k)


def test_position_channels_replace_offset(tmp_path):
    # Knee gets a Yposition channel: its translation is (0, channel, 0) instead of the OFFSET (0,-10,0).
    text = TINY_BVH.replace(
        "CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 4 Yposition Zrotation Yrotation Xrotation"
    )
    text = text.split("MOTION")[0] + "MOTION\nFrames: 1\nFrame Time: 0.01\n0 0 0 0 0 0 -7 0 0 0 0 0 0\n"
    pos = forward_kinematics(read_bvh(write(tmp_path, text)), ["Knee", "Knee/End Site"])
    np.testing.assert_allclose(pos["Knee"], [[0, -7, 0]])
    np.testing.assert_allclose(pos["Knee/End Site"], [[0, -12, 0]])


@pytest.mark.parametrize(
    "edit, msg",
    [
        (("90 0 0 0 0 0 0 0 0\n", "90 0 0 0 0 0 0 0\n"), "line 29 (frame 2): expected 12 channel values, got 11"),
        (("Frames: 3", "Frames: 4"), "'Frames: 4' but the MOTION section holds 3 frames"),
        (("1 2 3 0", "1 x 3 0"), "line 28 (frame 1): 'x' is not a number"),
        (("CHANNELS 3 Xrotation", "CHANNELS 3 Wrotation"), "unknown or repeated channel 'wrotation'"),
        (
            ("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 2 Zrotation Yrotation Xrotation"),
            "declares 2 channels but names 3",
        ),
        (("HIERARCHY", "HIERARCH"), "not a BVH file"),
        (("Frame Time: 0.0083333", "Frame Tme: 0.0083333"), "MOTION must be followed by"),
        (("MOTION", "MOTIONS"), "no MOTION section"),
    ],
)
def test_bvh_errors_name_file(tmp_path, edit, msg):
    p = write(tmp_path, TINY_BVH.replace(*edit, 1))
    with pytest.raises(InputError) as e:
        read_bvh(p)
    assert str(p) in str(e.value) and msg in str(e.value)


def test_unknown_point(tmp_path):
    b = read_bvh(write(tmp_path))
    with pytest.raises(InputError, match="unknown joint 'Head'; valid: Hips, Knee, Knee/End Site"):
        forward_kinematics(b, ["Head"])


def test_real_cmu_bvh(data):
    p = data / "cmu-bvh" / "131_01.bvh"
    b = read_bvh(p)
    assert b.n_frames == 994 == count_bvh_frames(p) and b.fps == 120.0
    assert "Head/End Site" in b.point_names and b.motion.shape == (994, 96)
    pos = forward_kinematics(b, ["RightHip", "RightKnee", "LeftHip", "LeftKnee"])
    mm = 25.4 / 0.45
    for side, ref in (("Right", 406.9), ("Left", 411.5)):
        fem = np.linalg.norm(pos[f"{side}Knee"] - pos[f"{side}Hip"], axis=1) * mm
        assert np.ptp(fem) < 0.1 and abs(np.median(fem) / ref - 1) < 0.03
