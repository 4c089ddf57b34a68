"""Pictures: the library functions write PNGs; a missing matplotlib gives the install hint; `ppp plot`."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit import plot as pl
from ppp_toolkit.cli.main import app
from ppp_toolkit.errors import InputError, MissingDependencyError
from ppp_toolkit.io.formats import Poses, Predictions, write_poses, write_predictions
from ppp_toolkit.skeleton import load_skeleton

from .io.test_openpose import ring_rig

pytest.importorskip("matplotlib")
PNG = b"\x89PNG\r\n\x1a\n"
runner = CliRunner()


def standing(F=5):
    sk = load_skeleton("h36m17")
    base = {
        "pelvis": (0, 0, 950),
        "r_hip": (-100, 0, 940),
        "r_knee": (-110, 20, 520),
        "r_ankle": (-110, 0, 90),
        "l_hip": (100, 0, 940),
        "l_knee": (110, 20, 520),
        "l_ankle": (110, 0, 90),
        "spine": (0, 0, 1150),
        "thorax": (0, 0, 1400),
        "neck": (0, 10, 1540),
        "head": (0, 20, 1640),
        "l_shoulder": (180, 0, 1420),
        "l_elbow": (230, 0, 1150),
        "l_wrist": (250, 50, 900),
        "r_shoulder": (-180, 0, 1420),
        "r_elbow": (-230, 0, 1150),
        "r_wrist": (-250, 50, 900),
    }
    X = np.array([base[n] for n in sk.joint_names], float)
    return np.stack([X + [20.0 * f, 0, 0] for f in range(F)]), sk


def is_png(path):
    return path.is_file() and path.read_bytes()[:8] == PNG and path.stat().st_size > 5000


def test_parse_frames():
    assert list(pl.parse_frames("0:100:10", 100)) == list(range(0, 100, 10))
    assert list(pl.parse_frames("2,4", 10)) == [2, 4]
    assert list(pl.parse_frames(None, 3)) == [0, 1, 2]
    assert list(pl.parse_frames("::4", 9)) == [0, 4, 8]
    with pytest.raises(InputError, match="out of range"):
        pl.parse_frames("5,20", 10)
    with pytest.raises(InputError, match="start:stop:step"):
        pl.parse_frames("a:b", 10)
    with pytest.raises(InputError, match="selects no frame"):
        pl.parse_frames("50:60", 10)


def test_library_pngs(tmp_path):
    X, sk = standing()
    a = pl.plot_skeletons_3d(
        X, sk, [0, 2, 4], tmp_path / "s.png", gt=X + 30, plausible=np.array([1, 0, np.nan, 1, 1.0])
    )
    assert is_png(a)
    rig = ring_rig(3)
    uv = rig.project(X)
    b = pl.plot_reprojection(
        uv + 3.0,
        uv,
        sk,
        tmp_path / "r.png",
        frame=1,
        camera_names=rig.names,
        image_sizes=np.stack([c.image_size for c in rig.cameras]),
    )
    assert is_png(b)
    c = pl.plot_ppp_curves([("lt", [0.1, 0.2], [0.5, 0.8]), ("ht", [0.1, 0.2], [70, 95.0])], tmp_path / "c.png")
    assert is_png(c)
    d = pl.plot_joint_errors(["a", "b"], {"x": [1, 2], "y": [2, 3]}, tmp_path / "d.png")
    assert is_png(d)
    assert not list(tmp_path.glob(".*"))  # no temporary files left


def test_up_axis_rotation():
    X, sk = standing()
    Y = X[..., [1, 2, 0]]  # a y-up world (Pose2Sim TRC style): up = world y
    R = pl._display_rotation(Y, sk, up=(0, 1, 0))
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)


def test_missing_matplotlib(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    X, sk = standing()
    with pytest.raises(MissingDependencyError, match=r"pip install 'ppp_toolkit\[plot\]'"):
        pl.plot_skeletons_3d(X, sk, [0], tmp_path / "s.png")
    assert not (tmp_path / "s.png").exists()


def _files(tmp_path, F=5):
    X, sk = standing(F)
    write_poses(tmp_path / "p.npz", Poses(X, sk, 30.0, frame_index=np.arange(F)))
    rig = ring_rig(3)
    uv = rig.project(X)
    write_predictions(tmp_path / "pred.npz", Predictions(uv + 2.0, np.ones(uv.shape[:-1]), rig, sk))
    return X, sk


def test_cli_plot(tmp_path):
    _files(tmp_path)
    rep = {
        "format": "ppp-report",
        "format_version": 1,
        "params": {"R": [0.1, 0.2]},
        "fields": ["ppp@0.1", "ppp@0.2"],
        "overall": {"ppp@0.1": 0.6, "ppp@0.2": 0.9},
        "pred_meta": {"method": "ht"},
        "ppp_label": "self-referenced PPP",
    }
    (tmp_path / "r.json").write_text(json.dumps(rep))
    out = tmp_path / "figs"
    r = runner.invoke(
        app,
        [
            "plot",
            str(tmp_path / "p.npz"),
            "--preds2d",
            str(tmp_path / "pred.npz"),
            "--report",
            str(tmp_path / "r.json"),
            "--frames",
            "0:5:2",
            "--out",
            str(out),
            "--max-reproj",
            "2",
        ],
    )
    assert r.exit_code == 0, r.output
    assert is_png(out / "skeletons3d.png") and is_png(out / "ppp_curves.png")
    assert sorted(p.name for p in out.glob("reprojection_*.png")) == [
        "reprojection_00000.png",
        "reprojection_00002.png",
    ]


def test_cli_plot_errors(tmp_path):
    _files(tmp_path)
    out = tmp_path / "figs"
    r = runner.invoke(app, ["plot", str(tmp_path / "p.npz"), "--frames", "0:99:50", "--out", str(out)])
    assert r.exit_code == 0  # a slice is clipped to the frames there are (here: frame 0)
    r = runner.invoke(app, ["plot", str(tmp_path / "p.npz"), "--frames", "7", "--out", str(out)])
    assert r.exit_code == 2 and "out of range" in r.output  # an option value out of range: a usage error
    (tmp_path / "bad.json").write_text(json.dumps({"format": "other"}))
    r = runner.invoke(app, ["plot", str(tmp_path / "p.npz"), "--report", str(tmp_path / "bad.json"), "--out", str(out)])
    assert r.exit_code == 1 and "not a ppp score report" in r.output
    r = runner.invoke(app, ["plot", str(tmp_path / "missing.npz"), "--out", str(out)])
    assert r.exit_code == 1 and "no such file" in r.output


def test_panel_titles_name_the_selected_rows(tmp_path, monkeypatch):
    """--frames selects rows of the file; each panel is titled with that row (and the file's
    frame_index when it differs), the same numbers `ppp plot` prints."""
    titles: list[str] = []

    def capture(fig, path):
        titles.extend(ax.get_title() for ax in fig.axes if ax.get_title())
        if fig._suptitle is not None:
            titles.append(fig._suptitle.get_text())
        import matplotlib.pyplot as plt

        plt.close(fig)
        return path

    monkeypatch.setattr(pl, "save_figure", capture)
    X, sk = standing(F=8)
    labels = np.arange(8) * 4  # e.g. 120 fps mocap rows kept at 30 fps
    pl.plot_skeletons_3d(X, sk, pl.parse_frames("0:8:3", 8), tmp_path / "s.png", frame_labels=labels)
    assert titles == [
        "frame 0: plausibility unknown",
        "frame 3 (frame_index 12): plausibility unknown",
        "frame 6 (frame_index 24): plausibility unknown",
    ]
    titles.clear()
    pl.plot_skeletons_3d(X, sk, [2], tmp_path / "s.png", frame_labels=np.arange(8))
    assert titles == ["frame 2: plausibility unknown"]
