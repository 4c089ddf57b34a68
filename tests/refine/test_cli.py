"""``ppp refine`` end to end on real motion, and its bad-input behaviour (exit 1, no output)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app

runner = CliRunner()


@pytest.fixture(scope="module")
def preds_file(tmp_path_factory, data):
    """CMU subject 03 (60 frames at 5 fps) through the H36M S9 rig, hard detector errors."""
    d = tmp_path_factory.mktemp("refine_cli")
    cams = data / "cameras" / "h36m-camera-parameters.json"
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "03"), "--fps", "5", "--out", str(d / "s03.npz")])
    assert r.exit_code == 0, r.output
    r = runner.invoke(
        app, ["simulate", str(d / "s03.npz"), "--rig", str(cams), "--noise", "hard", "--out", str(d / "p03.npz")]
    )
    assert r.exit_code == 0, r.output
    return d, d / "p03.npz"


@pytest.fixture(scope="module")
def hm_file(preds_file):
    d, p = preds_file
    out = d / "hm.npz"
    r = runner.invoke(app, ["refine", "make-heatmaps", str(p), "--out", str(out), "--size", "32", "--max-frames", "40"])
    assert r.exit_code == 0, r.output
    assert "40" in r.output
    return out


def test_train_apply_triangulate(hm_file, tmp_path):
    pytest.importorskip("torch")
    model = tmp_path / "m.pt"
    r = runner.invoke(app, ["refine", "train", str(hm_file), "--out", str(model), "--epochs", "2", "--seed", "0"])
    assert r.exit_code == 0, r.output
    assert model.is_file() and "refine model" in r.output
    out = tmp_path / "refined.npz"
    r = runner.invoke(app, ["refine", "apply", str(hm_file), "--model", str(model), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "MVF refined" in r.output and "JDR" in r.output
    from ppp_toolkit.io.formats import read_predictions

    p = read_predictions(out)
    assert p.keypoints2d.shape == (40, 4, 17, 2) and p.joints3d_gt is not None
    assert p.provenance["inputs"][1]["path"] == str(model)
    import importlib.util

    if importlib.util.find_spec("ppp_toolkit.cli.triangulate") is not None:
        r = runner.invoke(app, ["triangulate", str(out), "--out", str(tmp_path / "poses.npz")])
        assert r.exit_code == 0, r.output


def test_train_with_ht_layer(hm_file, tmp_path):
    pytest.importorskip("torch")
    model = tmp_path / "ht.pt"
    r = runner.invoke(app, ["refine", "train", str(hm_file), "--out", str(model), "--epochs", "1", "--ht"])
    assert r.exit_code == 0, r.output
    assert "learned λ" in r.output


def _assert_fails(args, out, *needles):
    r = runner.invoke(app, args)
    assert r.exit_code == 1, r.output
    text = " ".join(r.output.split())
    for n in needles:
        assert n in text, text
    assert not out.exists()
    return r


def test_heatmaps_disagreeing_with_crop_info(hm_file, tmp_path):
    pytest.importorskip("torch")
    from ppp_toolkit.io.store import read_arrays, write_arrays

    a = read_arrays(hm_file)
    a["heatmap_size"] = np.array([64, 64])  # crop info says 64 x 64, heatmaps are 32 x 32
    bad = tmp_path / "bad.npz"
    write_arrays(bad, a)
    out = tmp_path / "m.pt"
    _assert_fails(["refine", "train", str(bad), "--out", str(out)], out, "heatmap_size", "32 x 32")


def _other_skeleton_model(path, channels=16):
    """A model trained for a 16-joint skeleton (h36m17 without the head)."""
    from ppp_toolkit.refine.train import RefineConfig, RefineModel, save_model
    from ppp_toolkit.skeleton import load_skeleton, skeleton_from_dict

    d = load_skeleton("h36m17").to_dict()
    d["name"] = "no_head16"
    d["joints"] = [j for j in d["joints"] if j != "head"]
    d["parents"] = {k: v for k, v in d["parents"].items() if k != "head"}
    d["frame"]["head"] = "neck"
    d["limbs_pcp"] = [l for l in d["limbs_pcp"] if "head" not in l]
    sk = skeleton_from_dict(d)
    save_model(path, RefineModel(sk, channels, RefineConfig()))


def test_model_from_another_skeleton(hm_file, tmp_path):
    pytest.importorskip("torch")
    m = tmp_path / "other.pt"
    _other_skeleton_model(m)
    out = tmp_path / "r.npz"
    _assert_fails(
        ["refine", "apply", str(hm_file), "--model", str(m), "--out", str(out)],
        out,
        "no_head16",
        "16 joints",
        "h36m17",
        "17 joints",
    )


def test_model_with_other_feature_channels_or_not_a_model(hm_file, tmp_path):
    torch = pytest.importorskip("torch")
    from ppp_toolkit.refine.train import RefineConfig, RefineModel, save_model
    from ppp_toolkit.skeleton import load_skeleton

    m = tmp_path / "c8.pt"
    save_model(m, RefineModel(load_skeleton("h36m17"), 8, RefineConfig()))
    out = tmp_path / "r.npz"
    _assert_fails(
        ["refine", "apply", str(hm_file), "--model", str(m), "--out", str(out)], out, "8 feature channels", "16"
    )
    junk = tmp_path / "junk.pt"
    torch.save({"weights": torch.zeros(3)}, junk)
    _assert_fails(
        ["refine", "apply", str(hm_file), "--model", str(junk), "--out", str(out)], out, "not a ppp refine model"
    )


def test_torch_missing(hm_file, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch", None)  # `import torch` now raises ImportError
    out = tmp_path / "m.pt"
    r = _assert_fails(
        ["refine", "train", str(hm_file), "--out", str(out)], out, "needs PyTorch", "pip install 'ppp_toolkit[refine]'"
    )
    assert "Traceback" not in r.output
    out2 = tmp_path / "r.npz"
    _assert_fails(["refine", "apply", str(hm_file), "--model", str(out), "--out", str(out2)], out2, "refine")


def test_make_heatmaps_bad_input(preds_file, tmp_path):
    d, p = preds_file
    from ppp_toolkit.io.store import read_arrays, write_arrays

    a = read_arrays(p)
    del a["keypoints2d_gt"]
    nogt = tmp_path / "nogt.npz"
    write_arrays(nogt, a)
    out = tmp_path / "hm.npz"
    _assert_fails(["refine", "make-heatmaps", str(nogt), "--out", str(out)], out, "keypoints2d_gt")
    r = runner.invoke(app, ["refine", "make-heatmaps", str(p), "--out", str(out), "--size", "4"])
    assert r.exit_code in (1, 2) and "--size" in r.output and "[8, 1024]" in r.output, r.output  # a usage error
    assert not out.exists()
    bad = tmp_path / "hm.txt"
    _assert_fails(["refine", "make-heatmaps", str(p), "--out", str(bad)], bad, ".npz")
