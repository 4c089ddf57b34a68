"""Calibration formats: EasyMocap intri/extri YAML, OpenCV-style JSON/YAML, Human3.6M JSON out; round trips."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ppp_toolkit.cameras import Camera, Rig, rodrigues_to_matrix
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.calibration import read_toml
from ppp_toolkit.io.rigfiles import (
    RIG_FORMATS,
    load_opencv_yaml,
    read_any_rig,
    read_easymocap,
    read_opencv_rig,
    write_any_rig,
)

EASYMOCAP_INTRI = """%YAML:1.0
---
names:
  - "01"
  - "02"
K_01: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [1000.000000, 0.000000, 512.000000, 0.000000, 1001.000000, 384.000000, 0.000000, 0.000000, 1.000000]
dist_01: !!opencv-matrix
  rows: 1
  cols: 5
  dt: d
  data: [0.010000, -0.020000, 0.001000, 0.000000, 0.000000]
H_01: 768
W_01: 1024
K_02: !!opencv-matrix
  rows: 3
  cols: 3
  dt: d
  data: [900.000000, 0.000000, 500.000000, 0.000000, 900.000000, 400.000000, 0.000000, 0.000000, 1.000000]
dist_02: !!opencv-matrix
  rows: 1
  cols: 5
  dt: d
  data: [0.000000, 0.000000, 0.000000, 0.000000, 0.000000]
"""


def _extri(r1, r2, rot1=None):
    rot1 = rodrigues_to_matrix(r1) if rot1 is None else rot1
    m = lambda key, a: (
        f"{key}: !!opencv-matrix\n  rows: {np.atleast_2d(a).shape[0]}\n  cols: {np.atleast_2d(a).shape[1]}\n  dt: d\n"
        f"  data: [{', '.join(f'{x:.6f}' for x in np.ravel(a))}]\n"
    )
    return (
        '%YAML:1.0\n---\nnames:\n  - "01"\n  - "02"\n'
        + m("R_01", np.reshape(r1, (3, 1)))
        + m("Rot_01", rot1)
        + m("T_01", np.array([[0.1], [0.2], [3.0]]))
        + m("R_02", np.reshape(r2, (3, 1)))
        + m("Rot_02", rodrigues_to_matrix(r2))
        + m("T_02", np.array([[-0.5], [0.1], [2.5]]))
    )


@pytest.fixture
def easymocap(tmp_path):
    d = tmp_path / "calib"
    d.mkdir()
    (d / "intri.yml").write_text(EASYMOCAP_INTRI, newline="\r\n")  # EasyMocap writes \r\n
    (d / "extri.yml").write_text(_extri([0.1, -0.2, 0.05], [0.0, 1.2, 0.0]), newline="\r\n")
    return d


def _cmp(a: Rig, b: Rig) -> float:
    assert a.names == b.names
    ra, rb = a.in_units("mm"), b.in_units("mm")
    m = 0.0
    for x, y in zip(ra.cameras, rb.cameras):
        for k in ("K", "R", "t", "dist"):
            m = max(m, float(np.abs(getattr(x, k) - getattr(y, k)).max()))
        np.testing.assert_array_equal(np.isnan(x.image_size), np.isnan(y.image_size))
    return m


def test_opencv_yaml_loader_header_and_matrix(easymocap):
    d = load_opencv_yaml(easymocap / "intri.yml")
    assert d["names"] == ["01", "02"]  # names stay strings ("01", not 1)
    assert d["K_01"].shape == (3, 3) and d["K_01"][1, 1] == 1001.0
    assert d["dist_01"].shape == (1, 5)


def test_easymocap_read(easymocap):
    rig = read_easymocap(easymocap)
    assert rig.units == "m" and rig.names == ["01", "02"]
    c = rig.cameras[0]
    np.testing.assert_allclose(c.R, rodrigues_to_matrix([0.1, -0.2, 0.05]), atol=1e-15)  # R_ (Rodrigues) is used
    np.testing.assert_array_equal(c.image_size, [1024, 768])
    np.testing.assert_array_equal(c.t, [0.1, 0.2, 3.0])
    assert np.isnan(rig.cameras[1].image_size).all()
    # the same through either file's path and the dispatcher
    assert read_any_rig(easymocap / "extri.yml")[1] == "easymocap"
    assert _cmp(read_any_rig(easymocap / "intri.yml")[0], rig) == 0


def test_easymocap_errors(easymocap):
    (easymocap / "extri.yml").write_text(_extri([0.1, -0.2, 0.05], [0, 1.2, 0], rot1=np.eye(3)))
    with pytest.raises(InputError, match=r"extri.yml: keys 'R_01' \(Rodrigues vector\) and 'Rot_01'"):
        read_easymocap(easymocap)
    (easymocap / "extri.yml").write_text('%YAML:1.0\n---\nnames:\n  - "01"\n')
    with pytest.raises(InputError, match=r"extri.yml: key 'names': no extrinsics for cameras 02"):
        read_easymocap(easymocap)
    (easymocap / "extri.yml").write_text(
        "%YAML:1.0\n---\nT_01: !!opencv-matrix\n  rows: 3\n  cols: 1\n  dt: d\n  data: [1, 2]\n"
    )
    with pytest.raises(InputError, match=r"extri.yml: line 3: !!opencv-matrix: 3x1 needs 3 values, got 2"):
        read_easymocap(easymocap)
    (easymocap / "extri.yml").write_text("%YAML:1.0\n---\nnames: [\n")
    with pytest.raises(InputError, match=r"extri.yml: not valid YAML"):
        read_easymocap(easymocap)
    (easymocap / "extri.yml").unlink()
    with pytest.raises(InputError, match=r"extri.yml: no such file \(an EasyMocap calibration is a folder"):
        read_easymocap(easymocap / "intri.yml")


def test_easymocap_rounded_rotation_is_reorthonormalised(easymocap):
    """Only Rot_ given, to 4 decimals (|R^T R - I| ~ 1e-4 > 1e-6): replaced by its polar factor, recorded."""
    R0 = rodrigues_to_matrix([0.3, -0.2, 1.1])
    m = lambda key, a, fmt: (
        f"{key}: !!opencv-matrix\n  rows: {a.shape[0]}\n  cols: {a.shape[1]}\n  dt: d\n"
        f"  data: [{', '.join(format(x, fmt) for x in np.ravel(a))}]\n"
    )
    text = '%YAML:1.0\n---\nnames:\n  - "01"\n  - "02"\n' + m("Rot_01", R0, ".4f") + m("T_01", np.ones((3, 1)), ".1f")
    text += m("Rot_02", np.eye(3), ".1f") + m("T_02", np.ones((3, 1)), ".1f")
    (easymocap / "extri.yml").write_text(text)
    rig = read_easymocap(easymocap)
    R = rig.cameras[0].R
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12
    assert np.abs(R - R0).max() < 1e-4
    assert list(rig.orthonormalized) == ["01"]


def test_opencv_single_camera_files_and_units(tmp_path):
    a = {
        "name": "left",
        "camera_matrix": [[800, 0, 320], [0, 800, 240], [0, 0, 1]],
        "dist_coeffs": [0.1, 0, 0, 0],
        "rvec": [0, 0, 0],
        "tvec": [0, 0, 0],
        "image_size": [640, 480],
        "units": "mm",
    }
    b = {"K": [[800, 0, 320], [0, 800, 240], [0, 0, 1]], "R": np.eye(3).tolist(), "t": [-100, 0, 0]}
    (tmp_path / "left.json").write_text(json.dumps(a))
    (tmp_path / "right.yml").write_text(
        "%YAML:1.0\n---\nunits: mm\n" + "\n".join(f"{k}: {json.dumps(v)}" for k, v in b.items()) + "\n"
    )
    rig = read_opencv_rig([tmp_path / "left.json", tmp_path / "right.yml"])
    assert rig.names == ["left", "right"] and rig.units == "mm"
    np.testing.assert_array_equal(rig.cameras[1].t, [-100, 0, 0])
    (tmp_path / "nounit.json").write_text(json.dumps(b))
    with pytest.raises(InputError, match=r"nounit.json: no key 'units' .*pass --units"):
        read_opencv_rig(tmp_path / "nounit.json")
    assert read_opencv_rig(tmp_path / "nounit.json", units="m").units == "m"
    bad = dict(b, R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]], units="mm")
    (tmp_path / "bad.json").write_text(json.dumps(bad))
    with pytest.raises(InputError, match=r"bad.json: camera 'bad': R is not a rotation"):
        read_opencv_rig(tmp_path / "bad.json")
    (tmp_path / "nok.json").write_text(json.dumps({"t": [0, 0, 0], "units": "mm"}))
    with pytest.raises(InputError, match=r"nok.json: camera 'nok': missing key 'K'"):
        read_opencv_rig(tmp_path / "nok.json")


@pytest.fixture
def demo_rig(data):
    return read_toml(data / "pose2sim-demo" / "calibration.toml")


@pytest.mark.parametrize("fmt", ["easymocap", "h36m", "opencv-json", "opencv-yaml", "toml"])
def test_round_trip_every_format(demo_rig, tmp_path, fmt):
    """TOML -> fmt -> Rig equals the TOML's rig to 1e-12 (mm), and fmt -> every other -> back as well."""
    name = {"easymocap": "em", "h36m": "h.json", "opencv-json": "o.json", "opencv-yaml": "o.yaml", "toml": "t.toml"}
    files = write_any_rig(demo_rig, tmp_path / name[fmt], fmt)
    back, got = read_any_rig(files[0])
    assert got == fmt
    assert _cmp(back, demo_rig) <= 1e-12
    for other in RIG_FORMATS:
        f2 = write_any_rig(back, tmp_path / f"x_{other}" / name[other], other)
        again, _ = read_any_rig(f2[0])
        assert _cmp(again, demo_rig) <= 1e-12, (fmt, other)


def test_toml_easymocap_toml_is_exact(demo_rig, tmp_path):
    write_any_rig(demo_rig, tmp_path / "em", "easymocap")
    rig, _ = read_any_rig(tmp_path / "em")
    write_any_rig(rig, tmp_path / "back.toml")
    again = read_toml(tmp_path / "back.toml")
    for a, b in zip(again.cameras, demo_rig.cameras):
        np.testing.assert_array_equal(a.rvec, b.rvec)  # the Rodrigues vector travels unchanged
        np.testing.assert_array_equal(a.t, b.t)


def test_h36m_round_trip(data, tmp_path):
    rig, fmt = read_any_rig(data / "cameras" / "h36m-camera-parameters.json", subject="S11")
    assert fmt == "h36m"
    write_any_rig(rig, tmp_path / "h.json", "h36m", subject="S11")
    back, _ = read_any_rig(tmp_path / "h.json", subject="S11")
    assert _cmp(back, rig) == 0
    write_any_rig(rig, tmp_path / "r.toml", units="m")
    assert _cmp(read_any_rig(tmp_path / "r.toml")[0], rig) <= 1e-12


def test_unknown_format(tmp_path):
    (tmp_path / "x.txt").write_text("")
    with pytest.raises(InputError, match="unknown calibration format '.txt'"):
        read_any_rig(tmp_path / "x.txt")
    cam = Camera(np.eye(3), np.eye(3), np.zeros(3), name="a b")
    with pytest.raises(InputError, match="cannot be an EasyMocap key"):
        write_any_rig(Rig((cam,), "mm"), tmp_path / "em", "easymocap")
