"""``ppp import-mocap`` end to end on the real CMU data, and its bad-input paths (exit 1, no output)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import read_poses

runner = CliRunner()


def run(*args):
    return runner.invoke(app, ["import-mocap", *map(str, args)])


def test_import_asf_folder_and_bvh(data, tmp_path):
    out = tmp_path / "poses.h5"
    r = run(data / "cmu-asfamc" / "35", data / "cmu-bvh" / "131_01.bvh", "--out", out)
    assert r.exit_code == 0, r.output
    p = read_poses(out)
    assert p.skeleton.name == "h36m17" and p.fps == 30 and p.n_frames == 90 + 249
    assert p.subject.tolist() == ["35"] * 90 + ["131"] * 249
    assert p.action.tolist() == ["35_01"] * 90 + ["131_01"] * 249
    assert p.frame_index[:3].tolist() == [0, 4, 8] and p.frame_index[90:93].tolist() == [0, 4, 8]
    assert p.provenance["version"] and len(p.provenance["inputs"]) == 3  # .asf, .amc, .bvh with sha256
    assert [t["n_frames_in"] for t in p.meta["trials"]] == [358, 994]
    # the summary: subjects, frames in/out, fps, femur/tibia medians
    for s in ("35", "131", "358", "994", "120->30", "429.7", "418.3", "406.9", "411.5", "femur"):
        assert s in r.output, s


def test_options_fps_no_center_subject(data, tmp_path):
    out = tmp_path / "p.npz"
    d = data / "cmu-asfamc" / "35"
    r = run(d / "35.asf", d / "35_01.amc", "--out", out, "--fps", 120, "--no-center", "--subject", "S35")
    assert r.exit_code == 0, r.output
    p = read_poses(out)
    assert p.n_frames == 358 and p.fps == 120 and set(p.subject) == {"S35"}
    assert np.abs(p.joints3d[:, 0, :2].mean(0)).max() > 30  # not centred
    assert p.meta["center"] is False


def test_user_joint_map_and_units(data, tmp_path):
    m = {
        "skeleton": "h36m17",
        "pelvis": "Hips",
        "r_hip": "RightHip",
        "r_knee": "RightKnee",
        "r_ankle": "RightAnkle",
        "l_hip": "LeftHip",
        "l_knee": "LeftKnee",
        "l_ankle": "LeftAnkle",
        "spine": "Chest",
        "thorax": ["Chest2", "lowerneck"],
        "neck": "Head",
        "head": {"joint": "Head", "end": True},
        "l_shoulder": "LeftShoulder",
        "l_elbow": "LeftElbow",
        "l_wrist": "LeftWrist",
        "r_shoulder": "RightShoulder",
        "r_elbow": "RightElbow",
        "r_wrist": "RightWrist",
    }
    jm = tmp_path / "map.json"
    jm.write_text(json.dumps(m))
    out = tmp_path / "p.h5"
    bvh = data / "cmu-bvh" / "131_01.bvh"
    r = run(bvh, "--out", out, "--joint-map", jm)  # the map states no unit: --units is required
    assert r.exit_code == 1 and "declare no length unit; pass --units" in r.output and not out.exists()
    r = run(bvh, "--out", out, "--joint-map", jm, "--units", "cmu")
    assert r.exit_code == 0, r.output
    ref = tmp_path / "ref.h5"
    assert run(bvh, "--out", ref).exit_code == 0
    np.testing.assert_allclose(read_poses(out).joints3d, read_poses(ref).joints3d, atol=1e-9)
    r = run(bvh, "--out", out, "--joint-map", jm, "--units", "inch")  # 2.2x too small: a warning
    assert r.exit_code == 0 and "implausible" in r.output


# ------------------------------------------------------------------ bad input: exit 1, message names the file, no output
@pytest.fixture
def copy35(data, tmp_path):
    d = tmp_path / "35"
    shutil.copytree(data / "cmu-asfamc" / "35", d)
    d.chmod(0o755)
    for f in d.iterdir():
        f.chmod(0o644)
    return d


def _fails(args, out, *needles, code=1):
    r = run(*args, "--out", out)
    assert r.exit_code == code, r.output
    for n in needles:
        assert n in r.output, (n, r.output)
    assert "Traceback" not in r.output
    assert not out.exists() and not list(out.parent.glob(f".{out.name}*"))  # no output, no temp file


def test_truncated_amc_frame(copy35, tmp_path):
    amc = copy35 / "35_01.amc"
    lines = amc.read_text().splitlines()
    amc.write_text("\n".join(lines[:-3]) + "\n")  # the last frame loses its last 3 bone lines
    _fails([copy35], tmp_path / "o.h5", "35_01.amc", "frame 358 of 358", "is missing (truncated frame?)")


def test_truncated_amc_line(copy35, tmp_path):
    amc = copy35 / "35_01.amc"
    t = amc.read_text()
    k = t.rindex("rfemur")
    amc.write_text(t[:k] + "rfemur 1.5\n")  # the file ends in the middle of a line
    _fails([copy35], tmp_path / "o.h5", "35_01.amc", "bone 'rfemur' expects 3 values (rx ry rz), got 1")


def test_amc_bone_not_in_asf(copy35, tmp_path):
    amc = copy35 / "35_01.amc"
    amc.write_text(amc.read_text().replace("rtibia", "rknee", 1))
    _fails([copy35], tmp_path / "o.h5", "35_01.amc", "bone 'rknee' is not in the ASF 35.asf")


def test_bvh_wrong_channel_count(data, tmp_path):
    b = tmp_path / "131_01.bvh"
    lines = (data / "cmu-bvh" / "131_01.bvh").read_text().splitlines()
    k = lines.index("MOTION") + 3 + 9  # frame 10
    lines[k] = lines[k].rsplit(" ", 1)[0]
    b.write_text("\n".join(lines) + "\n")
    _fails([b], tmp_path / "o.h5", "131_01.bvh", f"line {k + 1} (frame 10): expected 96 channel values, got 95")


@pytest.mark.parametrize(
    "edit, needle",
    [
        (
            ("r_knee", "r_kneecap"),
            "target joint 'r_kneecap' is not in skeleton 'h36m17'; valid target joints: pelvis, r_hip",
        ),
        (("rfemur", "rthigh"), "source 'rthigh' is not a joint of"),
    ],
)
def test_joint_map_unknown_joints(data, tmp_path, edit, needle):
    # the built-in cmu-asf mapping in flat form, with one name broken
    m = json.loads(
        json.dumps(
            {
                "pelvis": "root",
                "r_hip": "rhipjoint",
                "r_knee": "rfemur",
                "r_ankle": "rtibia",
                "l_hip": "lhipjoint",
                "l_knee": "lfemur",
                "l_ankle": "ltibia",
                "spine": "lowerback",
                "thorax": "thorax",
                "neck": "upperneck",
                "head": "head",
                "l_shoulder": "lclavicle",
                "l_elbow": "lhumerus",
                "l_wrist": "lradius",
                "r_shoulder": "rclavicle",
                "r_elbow": "rhumerus",
                "r_wrist": "rradius",
            }
        ).replace(*edit)
    )
    jm = tmp_path / "map.json"
    jm.write_text(json.dumps(m))
    _fails([data / "cmu-asfamc" / "35", "--joint-map", jm], tmp_path / "o.h5", str(jm), needle)
    if edit[0] == "rfemur":  # lists the valid source names
        r = run(data / "cmu-asfamc" / "35", "--joint-map", jm, "--out", tmp_path / "o.h5")
        assert "valid source names in 35.asf" in r.output and "root, lhipjoint, rhipjoint" in r.output


def test_empty_folder(tmp_path):
    e = tmp_path / "empty"
    e.mkdir()
    _fails([e], tmp_path / "o.h5", str(e), "holds no .asf/.amc or .bvh files")


def test_bad_options(data, tmp_path):
    d = data / "cmu-asfamc" / "35"
    _fails([d], tmp_path / "o.csv", "unknown file format '.csv'")
    _fails([d, "--units", "feet"], tmp_path / "o.h5", "unknown unit 'feet'", code=2)
    _fails([d, "--fps", 0], tmp_path / "o.h5", "--fps must be > 0", code=2)
    _fails([d, "--format", "c3d"], tmp_path / "o.h5", "format must be one of auto, asf, bvh", code=2)
    _fails([d, "--joint-map", "nope"], tmp_path / "o.h5", "not a built-in map (cmu-asf, cmu-bvh)")
