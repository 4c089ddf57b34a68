"""`ppp triangulate` end to end on real data (CMU subject 35 through the Human3.6M S9 rig)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import read_poses, read_predictions, write_predictions
from ppp_toolkit.priors.bundle import load_prior

runner = CliRunner()


@pytest.fixture(scope="module")
def setup(data, tmp_path_factory):
    """Subject 35 imported, a prior fitted on it (a smoke-test prior), typical + clean predictions."""
    d = tmp_path_factory.mktemp("tri")
    poses = d / "s35.h5"
    rig = data / "cameras" / "h36m-camera-parameters.json"
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "35"), "--out", str(poses)])
    assert r.exit_code == 0, r.output
    prior = d / "prior.h5"
    r = runner.invoke(app, ["fit-prior", str(poses), "--out", str(prior), "--lambdas", "0.3,0,0.03"])
    assert r.exit_code == 0, r.output
    preds = {}
    for noise in ("typical", "clean"):
        preds[noise] = d / f"pred_{noise}.npz"
        r = runner.invoke(
            app,
            ["simulate", str(poses), "--rig", str(rig), "--noise", noise, "--seed", "1", "--out", str(preds[noise])],
        )
        assert r.exit_code == 0, r.output
    return {"dir": d, "poses": poses, "prior": prior, "preds": preds}


def _mpjpe(out, gt):
    return float(np.nanmean(np.linalg.norm(read_poses(out).joints3d - gt, axis=-1)))


@pytest.mark.parametrize("method", ["lt", "at", "ht"])
def test_triangulate_methods(setup, method, tmp_path):
    out = tmp_path / "p3.npz"
    args = ["triangulate", str(setup["preds"]["typical"]), "--out", str(out), "--method", method]
    if method == "ht":
        args += ["--prior", str(setup["prior"])]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "NaN frames" in r.output and "mean reprojection error, 54138969" in r.output and "frames/s" in r.output
    pr = read_predictions(setup["preds"]["typical"])
    P = read_poses(out)
    F = pr.keypoints2d.shape[0]
    assert P.joints3d.shape == (F, 17, 3)
    assert P.extra["filled"].shape == (F, 17) and P.extra["n_views"].shape == (F, 17)
    assert P.extra["reproj_error"].shape == (F, 4, 17)
    np.testing.assert_array_equal(P.subject, pr.subject)
    np.testing.assert_array_equal(P.frame_index, pr.frame_index)
    assert P.meta["method"] == method and "summary" in P.meta and "per_joint" in P.meta
    assert "joints3d_gt" not in P.extra
    if method == "ht":
        assert (
            P.meta["lambdas"] == [0.3, 0.0, 0.03]
            and P.meta["hops"] == [0, 1, 2]
            and P.meta["dims"] == [load_prior(setup["prior"]).dims[h] for h in (0, 1, 2)]
        )
        assert P.meta["prior"]["sha256"] and P.meta["robust"] is True and P.meta["rooting"] == "self"
        shas = [i["path"] for i in P.provenance["inputs"]]
        assert str(setup["prior"]) in shas
    err = _mpjpe(out, pr.joints3d_gt)
    assert err < {"lt": 90, "at": 60, "ht": 40}[method]


def test_clean_input_is_exact_for_at_and_close_for_ht(setup, tmp_path):
    pr = read_predictions(setup["preds"]["clean"])
    out = tmp_path / "at.h5"
    assert (
        runner.invoke(app, ["triangulate", str(setup["preds"]["clean"]), "--out", str(out), "--method", "at"]).exit_code
        == 0
    )
    assert _mpjpe(out, pr.joints3d_gt) < 1e-6
    out = tmp_path / "ht.h5"
    r = runner.invoke(
        app,
        [
            "triangulate",
            str(setup["preds"]["clean"]),
            "--out",
            str(out),
            "--prior",
            str(setup["prior"]),
            "--lambdas",
            "0,0,0",
            "--units",
            "m",
        ],
    )
    assert r.exit_code == 0, r.output
    assert _mpjpe(out, pr.joints3d_gt) < 1e-6


def test_options_and_plain_ht(setup, tmp_path):
    out = tmp_path / "o.npz"
    r = runner.invoke(
        app,
        [
            "triangulate",
            str(setup["preds"]["typical"]),
            "--out",
            str(out),
            "--prior",
            str(setup["prior"]),
            "--no-robust",
            "--rooting",
            "at",
            "--hops",
            "0,2",
            "--lambdas",
            "0.1,0.05",
            "--dims",
            "20,10",
            "--min-views",
            "3",
            "--up",
            "z",
        ],
    )
    assert r.exit_code == 0, r.output
    m = read_poses(out).meta
    assert m["up"] == [0.0, 0.0, 1.0]
    assert (
        m["robust"] is False
        and m["rooting"] == "at"
        and m["hops"] == [0, 2]
        and m["dims"] == [20, 10]
        and m["min_views"] == 3
    )


def test_threads_and_numpy_backend(setup, tmp_path):
    """--threads 1 gives the same file content as all cores; --backend numpy agrees to 1e-6 mm."""
    outs = {}
    for name, extra in (("all", []), ("one", ["--threads", "1"]), ("numpy", ["--backend", "numpy"])):
        outs[name] = tmp_path / f"{name}.npz"
        r = runner.invoke(
            app,
            ["triangulate", str(setup["preds"]["typical"]), "--out", str(outs[name]), "--prior", str(setup["prior"])]
            + extra,
        )
        assert r.exit_code == 0, r.output
        assert "thread(s)" in r.output
    a, b, c = (read_poses(outs[k]) for k in ("all", "one", "numpy"))
    assert a.meta["summary"]["backend"] == "numba" and c.meta["summary"]["backend"] == "numpy"
    assert b.meta["summary"]["threads"] == 1
    np.testing.assert_array_equal(a.joints3d, b.joints3d)
    np.testing.assert_allclose(a.joints3d, c.joints3d, atol=1e-6)


def _fails(args, match, code=1):
    r = runner.invoke(app, args)
    assert r.exit_code == code, r.output
    assert match in r.output, r.output


def test_bad_inputs(setup, tmp_path, data):
    pred = str(setup["preds"]["typical"])
    out = tmp_path / "bad.npz"
    base = ["triangulate", pred, "--out", str(out), "--prior", str(setup["prior"])]
    _fails(base + ["--lambdas", "1,2"], "one λ per hop", code=2)
    _fails(base + ["--hops", "0,1", "--lambdas", "1,2,3"], "one λ per hop", code=2)
    r = runner.invoke(app, base + ["--method", "xyz"])  # a usage error (exit 2) listing the registry's methods
    assert r.exit_code == 2 and all(f"'{m}'" in r.output for m in ("lt", "at", "ht"))
    _fails(base + ["--min-views", "9"], "--min-views: 9 exceeds", code=2)  # the library's parameter shown as its flag
    _fails(base + ["--up", "sideways"], "--up", code=2)
    r = runner.invoke(app, base + ["--backend", "gpu"])  # a usage error listing the choices
    assert r.exit_code == 2 and "'numba'" in r.output and "'numpy'" in r.output
    _fails(base + ["--threads", "-2"], "--threads: expected >= 0", code=2)
    pr = read_predictions(pred)
    # fewer than 2 cameras
    one = tmp_path / "one.npz"
    write_predictions(
        one,
        replace(
            pr,
            keypoints2d=pr.keypoints2d[:, :1],
            confidence=pr.confidence[:, :1],
            rig=pr.rig.select([0]),
            keypoints2d_gt=None,
        ),
    )
    _fails(["triangulate", str(one), "--out", str(out), "--method", "at"], "at least 2 views")
    # all-NaN input
    nan = tmp_path / "nan.npz"
    write_predictions(nan, replace(pr, keypoints2d=np.full_like(pr.keypoints2d, np.nan), keypoints2d_gt=None))
    _fails(["triangulate", str(nan), "--out", str(out), "--method", "at"], "no finite 2D point")
    # a prior for another skeleton
    import json

    from ppp_toolkit.priors.bundle import load_prior
    from ppp_toolkit.skeleton import skeleton_from_dict

    bundle = load_prior(setup["prior"])
    d = json.loads(bundle.skeleton.to_json().replace('"head"', '"top"'))
    d["name"] = "renamed"
    bundle.skeleton = skeleton_from_dict(d)
    other = tmp_path / "other_prior.h5"
    bundle.save(other)
    _fails(["triangulate", pred, "--out", str(out), "--prior", str(other)], "fitted for skeleton 'renamed'")
    # NaN camera in the file
    from ppp_toolkit.io.store import read_arrays, write_arrays

    arr = read_arrays(pred)
    arr["t"] = arr["t"].copy()
    arr["t"][1, 0] = np.nan
    badcam = tmp_path / "badcam.npz"
    write_arrays(badcam, arr)
    _fails(["triangulate", str(badcam), "--out", str(out), "--method", "at"], "key 't': contains NaN")
    assert not out.exists()


def test_bad_inputs_views_and_joints(setup, tmp_path):
    from ppp_toolkit.io.store import read_arrays, write_arrays
    from ppp_toolkit.skeleton import skeleton_from_dict

    pred = str(setup["preds"]["typical"])
    out = tmp_path / "bad.npz"
    arr = read_arrays(pred)
    # keypoints and cameras disagreeing on V
    a = dict(arr)
    for k in ("K", "R", "t", "dist", "image_size", "camera_names"):
        a[k] = a[k][:3]
    bad = tmp_path / "v.npz"
    write_arrays(bad, a)
    _fails(["triangulate", str(bad), "--out", str(out), "--method", "at"], "3 cameras but keypoints2d has V = 4")
    # J not matching the prior's skeleton (a 16-joint skeleton)
    pr = read_predictions(pred)
    sk = pr.skeleton
    names = list(sk.joint_names[:16])
    small = skeleton_from_dict(
        {
            "name": "other16",
            "joints": names,
            "parents": {n: (sk.joint_names[q] if q >= 0 else None) for n, q in zip(names, sk.parents[:16])},
        }
    )
    p16 = tmp_path / "j16.npz"
    write_predictions(
        p16,
        replace(
            pr,
            keypoints2d=pr.keypoints2d[:, :, :16],
            confidence=pr.confidence[:, :, :16],
            skeleton=small,
            joints3d_gt=None,
            keypoints2d_gt=None,
            extra={},
        ),
    )
    _fails(
        ["triangulate", str(p16), "--out", str(out), "--prior", str(setup["prior"])],
        "fitted for skeleton 'h36m17' (17 joints)",
    )
    assert not out.exists()
