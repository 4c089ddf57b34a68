"""Fuzzing of the readers added after the first fuzz pass: MMPose JSON, DeepLabCut CSV, EasyMocap
YAML and OpenCV JSON calibrations, people files (multi-person npz).  Same property as
``test_fuzz_readers``: return, or one :class:`~ppp_toolkit.errors.PPPError`; never another
exception, never a hang.  Budget: ``PPP_FUZZ_EXAMPLES`` examples per test."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ppp_toolkit.demo import ring_rig
from ppp_toolkit.io import rigfiles
from ppp_toolkit.io.dlc import read_dlc
from ppp_toolkit.io.mmpose import read_mmpose
from ppp_toolkit.io.people import read_people, write_people
from ppp_toolkit.people import PeoplePredictions
from ppp_toolkit.skeleton import load_skeleton

from .mutate import FUZZ, byte_mutations, json_mutations, must_not_crash, text_mutations


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    import pandas as pd

    d = tmp_path_factory.mktemp("fuzz_new_base")
    rig = ring_rig(2)
    rigfiles.write_easymocap(rig, d / "intri.yml")
    rigfiles.write_opencv_rig(rig, d / "rig_opencv.json", units="mm")
    (d / "rig.toml").write_text("")  # replaced below
    from ppp_toolkit.io.calibration import write_toml

    write_toml(rig.in_units("m"), d / "rig.toml")
    names = ["nose", "left_eye", "right_eye", "left_ear", "right_ear", "left_shoulder", "right_shoulder",
             "left_elbow", "right_elbow", "left_wrist", "right_wrist", "left_hip", "right_hip", "left_knee",
             "right_knee", "left_ankle", "right_ankle"]  # fmt: skip
    for v in range(2):
        frames = []
        for f in range(3):
            xy = [[400.0 + 9 * j + f, 300.0 + 13 * j - v] for j in range(17)]
            frames.append({"frame_id": f, "instances": [{"keypoints": xy, "keypoint_scores": [0.9] * 17}]})
        (d / f"mm{v}.json").write_text(json.dumps({"meta_info": {"num_keypoints": 17}, "instance_info": frames}))
        cols = pd.MultiIndex.from_product(
            [["DLC"], names, ["x", "y", "likelihood"]], names=["scorer", "bodyparts", "coords"]
        )
        vals = np.array([[400.0 + 9 * j + f, 300.0 + 13 * j - v, 0.9] for f in range(3) for j in range(17)]).reshape(
            3, -1
        )
        pd.DataFrame(vals, columns=cols).to_csv(d / f"dlc{v}.csv")
    sk = load_skeleton("h36m17")
    F, V, P, J = 3, 2, 2, sk.n_joints
    rng = np.random.default_rng(0)
    kp = 500 + 50 * rng.standard_normal((F, V, P, J, 2))
    kp[:, :, 1, :5] = np.nan
    conf = np.where(np.isfinite(kp[..., 0]), 0.8, 0.0)
    gt = rng.normal(0, 300, (F, 2, J, 3)) + [0, 0, 1000]
    people = PeoplePredictions(kp, conf, rig, sk, fps=30.0, joints3d_gt=gt, gt_person=np.zeros((F, V, P), int))
    write_people(d / "people.npz", people)
    return d


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_new_work")


def _put(work: Path, name: str, data: bytes) -> Path:
    p = work / name
    p.write_bytes(data)
    return p


@FUZZ
@given(data=st.data())
def test_mmpose_json(base, work, data):
    raw = (base / "mm0.json").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, json_mutations, json_mutations, byte_mutations)))
    p = _put(work, "mm0.json", data.draw(how(raw)))
    q = _put(work, "mm1.json", (base / "mm1.json").read_bytes())
    must_not_crash(read_mmpose, [p, q], ring_rig(2), "coco17")


@FUZZ
@given(data=st.data())
def test_dlc_csv(base, work, data):
    raw = (base / "dlc0.csv").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    p = _put(work, "dlc0.csv", data.draw(how(raw)))
    q = _put(work, "dlc1.csv", (base / "dlc1.csv").read_bytes())
    must_not_crash(read_dlc, [p, q], ring_rig(2), "coco17")


@FUZZ
@given(data=st.data())
def test_easymocap_yaml(base, work, data):
    which = data.draw(st.sampled_from(("intri.yml", "extri.yml")))
    other = "extri.yml" if which == "intri.yml" else "intri.yml"
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    _put(work, which, data.draw(how((base / which).read_bytes())))
    _put(work, other, (base / other).read_bytes())
    must_not_crash(rigfiles.read_any_rig, work / "intri.yml")


@FUZZ
@given(data=st.data())
def test_opencv_json(base, work, data):
    raw = (base / "rig_opencv.json").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, json_mutations, json_mutations, byte_mutations)))
    p = _put(work, "rig_opencv.json", data.draw(how(raw)))
    must_not_crash(rigfiles.read_any_rig, p)


@FUZZ
@given(data=st.data())
def test_people_file(base, work, data):
    raw = (base / "people.npz").read_bytes()
    p = _put(work, "people.npz", data.draw(byte_mutations(raw)))
    must_not_crash(read_people, p)


@FUZZ
@given(data=st.data())
def test_people_file_values(base, work, data):
    from ppp_toolkit.io.store import read_arrays, write_arrays

    a = read_arrays(base / "people.npz")
    key = data.draw(st.sampled_from(sorted(a)))
    bad = data.draw(
        st.sampled_from(
            (None, np.nan, np.inf, 1e308, -1, "x", np.zeros((2, 2)), np.zeros((3, 2, 2, 17)), np.ones((3, 2, 9), int))
        )
    )
    if bad is None:
        a.pop(key)
    else:
        a[key] = np.asarray(bad)
    write_arrays(work / "pv.npz", a)
    must_not_crash(read_people, work / "pv.npz")
