"""`ppp detect` and `ppp triangulate --videos`: bad videos (exit 1, one line, nothing written),
the missing extra (exit 1, the install command), and with MediaPipe the real thing."""

from __future__ import annotations

import builtins
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from tests.test_detect import _write_video, demo_clip

runner = CliRunner()


def _gray(tmp: Path, name: str, n: int, fps: float = 30.0, size=(64, 96)):
    return _write_video(tmp / name, [np.full((size[1], size[0], 3), 90, np.uint8) for _ in range(n)], fps)


def _one_line_error(r, code=1):
    assert r.exit_code == code, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in r.output, r.output
    return lines[0]


def test_frame_count_mismatch_exit_1_nothing_written(tmp_path):
    a, b = _gray(tmp_path, "a.avi", 5), _gray(tmp_path, "b.avi", 4)
    before = {p: p.read_bytes() for p in (a, b)}
    r = runner.invoke(app, ["detect", str(a), str(b), "--out", str(tmp_path / "det")])
    line = _one_line_error(r)
    assert "frame counts differ between the videos (a.avi 5, b.avi 4)" in line
    assert not (tmp_path / "det").exists() and {p: p.read_bytes() for p in (a, b)} == before


def test_frame_rate_mismatch_exit_1(tmp_path):
    a, b = _gray(tmp_path, "a.avi", 4, 30.0), _gray(tmp_path, "b.avi", 4, 25.0)
    line = _one_line_error(runner.invoke(app, ["detect", str(a), str(b), "--out", str(tmp_path / "det")]))
    assert "frame rates differ between the videos (a.avi 30 fps, b.avi 25 fps)" in line
    r = runner.invoke(
        app, ["triangulate", "--videos", str(a), str(b), "--rig", "x.toml", "--out", str(tmp_path / "x.npz")]
    )
    assert r.exit_code == 1 and not (tmp_path / "x_detections").exists()


def test_bad_video_paths_exit_1(tmp_path):
    txt = tmp_path / "notes.mp4"
    txt.write_text("not a video")
    assert "no such video file" in _one_line_error(
        runner.invoke(app, ["detect", str(tmp_path / "none.mp4"), "--out", str(tmp_path / "d")])
    )
    assert "cannot open" in _one_line_error(runner.invoke(app, ["detect", str(txt), "--out", str(tmp_path / "d")]))
    a = _gray(tmp_path, "a.avi", 3)
    assert "is a file" in _one_line_error(runner.invoke(app, ["detect", str(a), "--out", str(txt)]))
    assert not (tmp_path / "d").exists()


@pytest.fixture
def no_mediapipe(monkeypatch):
    real = builtins.__import__

    def fake(name, *a, **k):
        if name == "mediapipe" or name.startswith("mediapipe."):
            raise ImportError("No module named 'mediapipe'")
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)


def test_missing_extra_says_how_to_install(tmp_path, no_mediapipe):
    a, b = _gray(tmp_path, "a.avi", 3), _gray(tmp_path, "b.avi", 3)
    line = _one_line_error(runner.invoke(app, ["detect", str(a), str(b), "--out", str(tmp_path / "det")]))
    assert 'pip install "ppp_toolkit[detect]"' in line and "mediapipe==0.10.14" in line
    assert not (tmp_path / "det").exists()
    toml = tmp_path / "c.toml"
    from ppp_toolkit.demo import ring_rig
    from ppp_toolkit.io.calibration import write_toml

    write_toml(ring_rig(2, size=(64, 96)), toml)
    r = runner.invoke(
        app, ["triangulate", "--videos", str(a), str(b), "--rig", str(toml), "--out", str(tmp_path / "x.npz")]
    )
    assert 'pip install "ppp_toolkit[detect]"' in _one_line_error(r)
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "x_detections").exists()


def test_detect_video_without_a_person_writes_empty_frames(tmp_path):
    pytest.importorskip("mediapipe")
    a, b = _gray(tmp_path, "a.avi", 3), _gray(tmp_path, "b.avi", 3)
    r = runner.invoke(app, ["detect", str(a), str(b), "--out", str(tmp_path / "det"), "--workers", "1"])
    assert r.exit_code == 0, r.output
    assert "a.avi: person in 0 of 3 frames" in r.output
    for name in ("a", "b"):
        files = sorted((tmp_path / "det" / f"{name}_json").glob("*.json"))
        assert [f.name for f in files] == [f"{name}_{k:012d}_keypoints.json" for k in range(3)]
        assert all(json.loads(f.read_text()) == {"version": 1.3, "people": []} for f in files)


def test_triangulate_videos_end_to_end(data, tmp_path):
    pytest.importorskip("mediapipe")
    vids = demo_clip(data, tmp_path, n=3)
    out = tmp_path / "x.npz"
    calib = data / "pose2sim-demo" / "calibration.toml"
    r = runner.invoke(
        app, ["triangulate", "--videos", *map(str, vids), "--rig", str(calib), "--method", "at", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    assert "warning: cam01.avi: the video is 1080 x 1920 px" in r.output
    from ppp_toolkit.io.formats import read_poses

    p = read_poses(out)
    assert p.joints3d.shape == (3, 17, 3) and np.isfinite(p.joints3d).all() and p.fps == 60.0
    assert sorted(x.name for x in (tmp_path / "x_detections").iterdir()) == [
        "cam01_json",
        "cam02_json",
        "cam03_json",
        "cam04_json",
        "detect.json",
    ]


@pytest.mark.parametrize("flag", ["--workers", "--max-frames", "--detect-conf", "--track-conf"])
def test_numeric_options_refuse_minus_one(tmp_path, flag):
    r = runner.invoke(app, ["detect", str(tmp_path / "a.mp4"), "--out", str(tmp_path / "d"), flag, "-1"])
    line = _one_line_error(r, code=2)
    assert line.startswith(f"error: {flag}:") and not (tmp_path / "d").exists()
