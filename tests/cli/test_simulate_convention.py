"""`ppp simulate --convention` end to end on real data: CMU subject 35 through the Human3.6M S9 rig."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.conventions import load_convention
from ppp_toolkit.io.formats import read_predictions
from ppp_toolkit.priors.canonical import canonical_rotations

runner = CliRunner()


@pytest.fixture(scope="module")
def s35(data, tmp_path_factory):
    """Subject 35 (one walking trial, 90 frames at 30 fps) imported by `ppp import-mocap`."""
    out = tmp_path_factory.mktemp("conv") / "s35.h5"
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "35"), "--out", str(out)])
    assert r.exit_code == 0, r.output
    return out


@pytest.fixture(scope="module")
def h36m(data):
    return data / "cameras" / "h36m-camera-parameters.json"


def _sim(s35, h36m, out, *extra):
    return runner.invoke(
        app,
        [
            "simulate",
            str(s35),
            "--rig",
            str(h36m),
            "--subject",
            "S9",
            "--noise",
            "typical",
            "--seed",
            "0",
            "--out",
            str(out),
            *extra,
        ],
    )


@pytest.fixture(scope="module")
def runs(s35, h36m, tmp_path_factory):
    d = tmp_path_factory.mktemp("conv_runs")
    res = {}
    for name, extra in (
        ("default", []),
        ("mocap", ["--convention", "mocap"]),
        ("openpose", ["--convention", "openpose"]),
    ):
        r = _sim(s35, h36m, d / f"{name}.npz", *extra)
        assert r.exit_code == 0, r.output
        res[name] = (r.output, read_predictions(d / f"{name}.npz"))
    return res


def test_mocap_default_bit_identical(runs):
    out, a = runs["default"]
    _, b = runs["mocap"]
    assert "mocap (identity)" in out
    for k in ("keypoints2d", "confidence", "joints3d_gt", "keypoints2d_gt"):
        assert getattr(a, k).tobytes() == getattr(b, k).tobytes(), k
    assert a.extra["sim_errors"].tobytes() == b.extra["sim_errors"].tobytes()
    assert b.meta["convention"]["name"] == "mocap" and b.provenance["params"]["convention"] == "mocap"


def test_openpose_end_to_end(runs):
    out, op = runs["openpose"]
    _, mo = runs["mocap"]
    assert "openpose (8 joints moved)" in out
    assert op.keypoints2d.shape == mo.keypoints2d.shape
    m = op.meta["convention"]
    assert m["name"] == "openpose" and m["definition"] == load_convention("openpose").to_dict()
    assert op.provenance["params"]["convention"] == "openpose"
    sk = op.skeleton
    ix = {n: i for i, n in enumerate(sk.joint_names)}
    # the offsets, seen in the body frame of the mocap pose (rows right, forward, up)
    R = canonical_rotations(mo.joints3d_gt, sk)
    d = np.einsum("fij,fkj->fki", R, op.joints3d_gt - mo.joints3d_gt)
    np.testing.assert_allclose(d[:, ix["r_hip"]], np.broadcast_to([35, 0, 60], d[:, 0].shape), atol=1e-6)
    np.testing.assert_allclose(d[:, ix["l_hip"]], np.broadcast_to([-35, 0, 60], d[:, 0].shape), atol=1e-6)
    np.testing.assert_allclose(d[:, ix["l_shoulder"], 2], 25, atol=1e-6)
    # real CMU hips: ~2 x 35 mm wider (the hips' across-body axis is close to the body's right)
    w = lambda X: np.median(np.linalg.norm(X[:, ix["r_hip"]] - X[:, ix["l_hip"]], axis=-1))
    assert 60 < w(op.joints3d_gt) - w(mo.joints3d_gt) <= 70
    # the MidHip pelvis: mean of the detector hips, below the CMU root
    np.testing.assert_allclose(op.joints3d_gt[:, 0], op.joints3d_gt[:, [ix["r_hip"], ix["l_hip"]]].mean(1), atol=1e-9)
    assert np.median(mo.joints3d_gt[:, 0, 2] - op.joints3d_gt[:, 0, 2]) > 20
    # the 2D points follow the convention: the clean projections moved, untouched joints did not
    moved = np.linalg.norm(op.keypoints2d_gt - mo.keypoints2d_gt, axis=-1)
    assert np.all(moved[..., ix["r_knee"]] == 0) and np.median(moved[..., ix["r_hip"]]) > 5


def test_convention_file(s35, h36m, tmp_path):
    f = tmp_path / "lab.json"
    f.write_text(
        json.dumps(
            {"skeleton": "h36m17", "description": "head 30 mm forward", "joints": {"head": {"offset_mm": [0, 30, 0]}}}
        )
    )
    out = tmp_path / "p.npz"
    r = _sim(s35, h36m, out, "--convention", str(f))
    assert r.exit_code == 0, r.output
    p = read_predictions(out)
    assert p.meta["convention"]["name"] == "lab"
    shas = {i["path"]: i["sha256"] for i in p.provenance["inputs"]}
    assert str(f) in shas and shas[str(f)]


def _renamed_skeleton(tmp_path):
    from ppp_toolkit.skeleton import load_skeleton

    d = json.loads(load_skeleton("h36m17").to_json().replace('"head"', '"top"'))
    d["name"] = "renamed"
    (tmp_path / "renamed.json").write_text(json.dumps(d))
    return {"skeleton": "renamed.json", "joints": {"top": {"offset_mm": [0, 10, 0]}}}


@pytest.mark.parametrize(
    "content, match",
    [
        (
            {"skeleton": "h36m17", "joints": {"nose": {"offset_mm": [0, 90, 0]}}},
            "key 'joints.nose': unknown joint 'nose'",
        ),
        (
            {"skeleton": "h36m17", "joints": {"pelvis": {"from": {"r_hip": 0.5, "l_hip": 0.4}}}},
            "key 'joints.pelvis.from': weights must sum to 1, got 0.9",
        ),
        (
            {"skeleton": "h36m17", "joints": {"r_hip": {"offset_mm": [35, 60]}}},
            "key 'joints.r_hip.offset_mm': expected 3 finite numbers",
        ),
        ({"skeleton": "mpii16", "joints": {}}, "key 'skeleton': unknown skeleton 'mpii16'"),
        ("RENAMED", "the convention is for skeleton 'renamed', the poses in"),
        ("NOT JSON", "joint convention is not valid JSON"),
        ("NAME", "convention 'opnepose': not a built-in convention"),
    ],
)
def test_bad_convention_exit_1_one_line_no_output(s35, h36m, tmp_path, content, match):
    f = tmp_path / "conv.json"
    if content == "RENAMED":
        content = _renamed_skeleton(tmp_path)
    if content == "NOT JSON":
        f.write_text('{"skeleton": "h36m17", "joints": ')
    elif content != "NAME":
        f.write_text(json.dumps(content))
    arg = "opnepose" if content == "NAME" else str(f)
    before = {p: p.read_bytes() for p in (s35, f) if p.exists()}
    out = tmp_path / "pred.npz"
    r = _sim(s35, h36m, out, "--convention", arg)
    assert r.exit_code == (2 if content == "NAME" else 1), r.output  # an unknown name is a usage error
    assert match in r.output, r.output
    assert "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1, r.output
    if content != "NAME":
        assert str(f) in r.output
    assert not out.exists() and not list(tmp_path.glob(".pred*"))
    assert all(p.read_bytes() == b for p, b in before.items())
