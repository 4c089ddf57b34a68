"""Training: determinism, model files, and MVF clearly improving detections on real motion."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from ppp_toolkit.errors import InputError  # noqa: E402
from ppp_toolkit.metrics import jdr as J  # noqa: E402
from ppp_toolkit.refine.ht_layer import numpy_equivalent  # noqa: E402
from ppp_toolkit.refine.train import RefineConfig, load_model, run, save_model, train  # noqa: E402


def _jdr(kp, d):
    return J.jdr(J.detected(kp, d.keypoints2d_gt, J.head_size_2d(d.keypoints2d_gt, d.skeleton)))


@pytest.fixture(scope="module")
def trained(bench01):
    _, d = bench01
    return train(d, RefineConfig(matching="dot", views="all", epochs=3, batch_size=8, lr=0.02, seed=0))


def test_mvf_improves_jdr_on_held_out_subject(trained, bench03):
    """Train on CMU subject 01, test on 03 (hard detector errors): JDR up by > 5 points."""
    model, hist = trained
    _, d = bench03
    r = run(model, d)
    raw, ref = _jdr(r["raw_keypoints"], d), _jdr(r["keypoints"], d)
    assert ref > raw + 0.05, (raw, ref)
    e_raw = np.nanmean(np.linalg.norm(r["raw_keypoints"] - d.keypoints2d_gt, axis=-1))
    e_ref = np.nanmean(np.linalg.norm(r["keypoints"] - d.keypoints2d_gt, axis=-1))
    assert e_ref < e_raw
    assert hist["epochs"][-1]["loss"] < hist["epochs"][0]["loss"]


def test_training_is_deterministic(bench01):
    _, d = bench01
    d = d.select(np.arange(16))
    cfg = RefineConfig(matching="fcl", views="most-conf", epochs=1, batch_size=4, seed=3)
    a, _ = train(d, cfg)
    b, _ = train(d, RefineConfig(matching="fcl", views="most-conf", epochs=1, batch_size=4, seed=3))
    for (k, x), (_, y) in zip(a.state_dict().items(), b.state_dict().items()):
        assert torch.equal(x, y), k


def test_model_file_round_trip(tmp_path, trained, bench03):
    model, hist = trained
    _, d = bench03
    p = tmp_path / "m.pt"
    save_model(p, model, history=hist)
    m2, info = load_model(p)
    r1, r2 = run(model, d.select(np.arange(4))), run(m2, d.select(np.arange(4)))
    np.testing.assert_array_equal(r1["keypoints"], r2["keypoints"])
    assert info["config"]["matching"] == "dot" and len(info["history"]["epochs"]) == 3


def test_end_to_end_with_ht_layer(bench01, bench03, tmp_path):
    """MVF + HT trained with the full loss: every term present, λ stays positive, the model
    file keeps the HT layer, and the 3D output is close to numpy HT on the refined keypoints."""
    from ppp_toolkit.io.formats import Predictions
    from ppp_toolkit.triangulation import triangulate

    _, d = bench01
    d = d.select(np.arange(24))
    cfg = RefineConfig(ht=True, epochs=1, batch_size=8, lr=0.02)
    model, hist = train(d, cfg)
    e = hist["epochs"][0]
    assert {"mse", "pj", "bl", "ja"} <= set(e)
    assert all(v > 0 for v in model.ht.lambdas.values())
    save_model(tmp_path / "ht.pt", model, history=hist)
    m2, _ = load_model(tmp_path / "ht.pt")
    _, dv = bench03
    dv = dv.select(np.arange(8))
    r = run(m2, dv)
    assert r["joints3d"].shape == (8, 17, 3)
    np.testing.assert_allclose(run(model, dv)["joints3d"], r["joints3d"])
    # the layer with λ learned is still the same solver as triangulate's HT
    p = Predictions(r["keypoints"], r["confidence"] ** float(np.exp(m2.ht.log_conf_power.item())), dv.rig, dv.skeleton)
    X = triangulate(
        p,
        "ht",
        lambdas=[m2.ht.lambdas[s] for s in m2.ht.hops],
        hops=m2.ht.hops,
        up=m2.ht.up,
        irls_cg_steps=0,
        **numpy_equivalent(),
    ).poses
    assert np.abs(X - r["joints3d"]).max() < 1e-3  # float32 keypoints through float64 solves


def test_untrainable_inputs(bench03):
    _, d = bench03
    import dataclasses

    with pytest.raises(InputError, match="keypoints2d_gt"):
        train(dataclasses.replace(d, keypoints2d_gt=None), RefineConfig(epochs=1))
    with pytest.raises(InputError, match="--matching"):
        train(d, RefineConfig(matching="cosine"))


def test_checkpoint_and_validation_loss(bench01, bench03, tmp_path):
    _, d = bench01
    _, dv = bench03
    ck = tmp_path / "ck.pt"
    model, hist = train(
        d.select(np.arange(8)), RefineConfig(epochs=2, batch_size=4), checkpoint=ck, val=dv.select(np.arange(4))
    )
    assert ck.is_file()
    m2, info = load_model(ck)
    assert len(info["history"]["epochs"]) == 2 and all("val_loss" in e for e in hist["epochs"])
    for (k, x), (_, y) in zip(model.state_dict().items(), m2.state_dict().items()):
        assert torch.equal(x, y), k
