"""Cameras and rigs: golden projections, distortion round trips, readers/writers, validation."""

from __future__ import annotations

import dataclasses
import json
import tomllib

import numpy as np
import pytest

from ppp_toolkit.cameras import Camera, Rig, matrix_to_rodrigues, rodrigues_to_matrix, unit_scale
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.calibration import read_h36m_json, read_rig, read_toml, write_toml

H36M_SUBJECTS = ["S1", "S2", "S3", "S4", "S5", "S6", "S7", "S8", "S9", "S10", "S11"]


def simple_camera(dist=(0, 0, 0, 0, 0)) -> Camera:
    """fx=100, fy=200, c=(50, 60); R = 90 deg about z; t = (1, 0, 5)."""
    K = [[100.0, 0.0, 50.0], [0.0, 200.0, 60.0], [0.0, 0.0, 1.0]]
    R = [[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]
    return Camera(K, R, [1.0, 0.0, 5.0], dist, (640, 480), "simple")


@pytest.fixture(scope="module")
def h36m_json(data):
    return data / "cameras" / "h36m-camera-parameters.json"


@pytest.fixture(scope="module")
def p2s_toml(data):
    return data / "pose2sim-demo" / "calibration.toml"


@pytest.fixture(scope="module")
def s9(h36m_json) -> Rig:
    return read_h36m_json(h36m_json, "S9")


@pytest.fixture(scope="module")
def p2s(p2s_toml) -> Rig:
    return read_toml(p2s_toml)


def standing_person(n=200, seed=0):
    """Points a standing person near the origin covers (mm, z up): |x|,|y| <= 400, 0 <= z <= 1800."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-400, 400, n), rng.uniform(-400, 400, n), rng.uniform(0, 1800, n)])


# ---------------------------------------------------------------------- golden
def test_golden_projection_no_distortion():
    # X = (2, 0, 5): R X = (0, 2, 5), + t = (1, 2, 10); x = 0.1, y = 0.2
    # u = 100 * 0.1 + 50 = 60, v = 200 * 0.2 + 60 = 100
    cam = simple_camera()
    assert np.allclose(cam.project([2.0, 0.0, 5.0]), [60.0, 100.0], atol=1e-12)


def test_golden_projection_k1():
    # k1 = 0.5: r^2 = 0.05, radial = 1 + 0.5 * 0.05 = 1.025 -> (0.1025, 0.205) -> (60.25, 101.0)
    cam = simple_camera((0.5, 0, 0, 0, 0))
    assert np.allclose(cam.project([2.0, 0.0, 5.0]), [60.25, 101.0], atol=1e-12)
    assert np.allclose(cam.project([2.0, 0.0, 5.0], distort=False), [60.0, 100.0], atol=1e-12)


def test_golden_projection_p1():
    # p1 = 0.1: x_d = 0.1 + 2*0.1*0.1*0.2 = 0.104; y_d = 0.2 + 0.1*(0.05 + 2*0.04) = 0.213
    # -> u = 100*0.104 + 50 = 60.4, v = 200*0.213 + 60 = 102.6
    cam = simple_camera((0, 0, 0.1, 0, 0))
    assert np.allclose(cam.project([2.0, 0.0, 5.0]), [60.4, 102.6], atol=1e-12)


def test_golden_undistort_inverts_k1():
    cam = simple_camera((0.5, 0, 0, 0, 0))
    assert np.allclose(cam.undistort_points([60.25, 101.0]), [60.0, 100.0], atol=1e-9)
    assert np.allclose(cam.distort_points([60.0, 100.0]), [60.25, 101.0], atol=1e-12)


def test_short_distortion_is_padded_and_skew_used():
    cam = Camera([[100.0, 2.0, 50.0], [0.0, 200.0, 60.0], [0, 0, 1]], np.eye(3), [0, 0, 0], [0.1, 0.0])
    assert cam.dist.shape == (5,) and cam.dist[0] == 0.1
    X = np.array([0.3, -0.2, 2.0])
    h = cam.P @ np.append(X, 1.0)
    assert np.allclose(cam.project(X, distort=False), h[:2] / h[2], atol=1e-12)


# ---------------------------------------------------------------------- shapes
def test_project_batched_shapes(s9):
    cam = s9[0]
    J, F, V = 17, 6, 3
    X = standing_person(F * V * J).reshape(F, V, J, 3)
    full = cam.project(X)
    assert full.shape == (F, V, J, 2)
    assert cam.project(X[0, 0, 0]).shape == (2,)
    assert np.allclose(cam.project(X[0, 0]), full[0, 0])
    assert np.allclose(cam.project(X[:, 0]), full[:, 0])
    for f, v, j in [(0, 0, 0), (5, 2, 16), (3, 1, 7)]:
        assert np.allclose(cam.project(X[f, v, j]), full[f, v, j])
    # Rig: (J,3) -> (V,J,2); (F,J,3) -> (F,V,J,2); (A,F,J,3) -> (A,F,V,J,2); (3,) -> (V,2)
    Xf = X[:, 0]
    assert s9.project(Xf[0]).shape == (4, J, 2)
    out = s9.project(Xf)
    assert out.shape == (F, 4, J, 2)
    for v, c in enumerate(s9):
        assert np.allclose(out[:, v], c.project(Xf))
    assert s9.project(X.transpose(1, 0, 2, 3)).shape == (V, F, 4, J, 2)
    assert s9.project(Xf[0, 0]).shape == (4, 2)
    assert np.allclose(s9.project(Xf[0, 0]), out[0, :, 0])
    with pytest.raises(InputError, match=r"\(\.\.\., J, 3\)"):
        s9.project(np.zeros((5, 2)))


def test_behind_camera_and_nan_give_nan():
    cam = simple_camera((0.1, 0, 0, 0, 0))
    X = np.array([[2.0, 0.0, 5.0], [0.0, 0.0, -20.0], [np.nan, 0, 5.0]])  # middle: z_cam = -15
    uv = cam.project(X)
    assert np.isfinite(uv[0]).all() and np.isnan(uv[1]).all() and np.isnan(uv[2]).all()
    assert np.isnan(cam.undistort_points([np.nan, 3.0])).all()


# ---------------------------------------------------------------------- P matrices, centres
def _rigs(s9, p2s):
    return [s9, p2s, s9.in_units("m"), p2s.in_units("mm")]


def test_P_matches_undistorted_projection(s9, p2s):
    for rig in _rigs(s9, p2s):
        X = standing_person(50) * unit_scale("mm", rig.units)  # in the rig's units
        P = rig.P
        assert P.shape == (len(rig), 3, 4)
        uv = rig.project(X, distort=False)
        h = np.einsum("vij,nj->vni", P, np.column_stack([X, np.ones(len(X))]))
        expect = h[..., :2] / h[..., 2:]
        ok = h[..., 2] > 0
        assert np.allclose(uv[ok], expect[ok], rtol=0, atol=1e-9)
        for v, c in enumerate(rig):
            assert np.allclose(P[v], c.K @ np.column_stack([c.R, c.t]))


def test_centres(s9, p2s):
    for rig in _rigs(s9, p2s):
        C = rig.centers
        for c, x in zip(rig, C):
            assert np.allclose(c.R @ x + c.t, 0, atol=1e-9)
            assert np.allclose(c.P @ np.append(x, 1.0), 0, atol=1e-6)
    # H36M cameras stand a few metres from the origin, above the floor (z-up, mm)
    d = np.linalg.norm(s9.centers[:, :2], axis=1)
    assert np.all((d > 2500) & (d < 7000)) and np.all(s9.centers[:, 2] > 500)


# ---------------------------------------------------------------------- undistortion
def _grid(cam, n=81):
    w, h = cam.image_size
    u, v = np.meshgrid(np.linspace(0, w, n), np.linspace(0, h, n))
    return np.stack([u, v], axis=-1)


def test_undistort_redistort_whole_image_h36m(s9):
    for cam in s9:
        uv = _grid(cam)
        und = cam.undistort_points(uv)
        assert np.isfinite(und).all(), cam.name
        back = cam.distort_points(und)
        assert np.abs(back - uv).max() < 1e-6, cam.name
        # H36M lenses are strongly distorted at the corners: the correction is real
        assert np.abs(und - uv).max() > 5


def test_undistort_redistort_whole_image_pose2sim(p2s):
    for cam in p2s:
        assert tuple(cam.image_size) == (1088.0, 1920.0)  # portrait (w, h)
        uv = _grid(cam)
        und = cam.undistort_points(uv)
        assert np.isfinite(und).all(), cam.name
        assert np.abs(cam.distort_points(und) - uv).max() < 1e-6, cam.name


def test_undistort_of_projection_is_pinhole(s9):
    X = standing_person(300)
    uv = s9.project(X[None])  # (1, V, N, 2)
    ideal = s9.project(X[None], distort=False)
    assert np.abs(s9.undistort(uv) - ideal).max() < 1e-6
    assert np.abs(s9.distort(ideal) - uv).max() < 1e-6
    with pytest.raises(InputError, match="V=4"):
        s9.undistort(uv[:, :2])


def test_no_distortion_is_identity():
    cam = simple_camera()
    uv = np.array([[1.0, 2.0], [300.0, 400.0]])
    assert np.array_equal(cam.undistort_points(uv), uv)
    assert np.array_equal(cam.distort_points(uv), uv)


# ---------------------------------------------------------------------- Human3.6M JSON
@pytest.mark.parametrize("subject", H36M_SUBJECTS)
def test_h36m_subjects_see_the_capture_volume(h36m_json, subject):
    rig = read_h36m_json(h36m_json, subject)
    assert rig.units == "mm" and len(rig) == 4
    assert rig.names == sorted(rig.names) == ["54138969", "55011271", "58860488", "60457274"]
    for c in rig:
        expect = (1000, 1002) if c.name in ("54138969", "60457274") else (1000, 1000)
        assert tuple(c.image_size) == expect
    pts = np.vstack([[[0.0, 0.0, 900.0]], standing_person(100, seed=H36M_SUBJECTS.index(subject))])
    uv = rig.project(pts)  # (V, N, 2)
    for v, c in enumerate(rig):
        assert np.all(c.world_to_camera(pts)[:, 2] > 0), (subject, c.name)
        assert c.in_image(uv[v]).all(), (subject, c.name)


def test_h36m_values_match_json(h36m_json, s9):
    d = json.loads(h36m_json.read_text())
    c = s9[0]
    assert np.array_equal(c.K, np.array(d["intrinsics"][c.name]["calibration_matrix"]))
    assert np.array_equal(c.R, np.array(d["extrinsics"]["S9"][c.name]["R"]))
    assert np.array_equal(c.t, np.array(d["extrinsics"]["S9"][c.name]["t"]).reshape(3))
    assert np.array_equal(c.dist, np.array(d["intrinsics"][c.name]["distortion"]))
    assert read_rig(h36m_json, "S9").names == s9.names


def test_h36m_errors(h36m_json, tmp_path):
    with pytest.raises(InputError, match="no subject 'S99'.*S1"):
        read_h36m_json(h36m_json, "S99")
    d = json.loads(h36m_json.read_text())
    d["extrinsics"]["S9"]["55011271"]["R"] = (2 * np.eye(3)).tolist()
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match=r"bad\.json.*camera '55011271': R is not a rotation"):
        read_h36m_json(p, "S9")
    d = json.loads(h36m_json.read_text())
    d["intrinsics"]["54138969"]["calibration_matrix"][0][0] = 0.0
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match=r"bad\.json.*camera '54138969'.*zero focal length"):
        read_h36m_json(p, "S9")
    p.write_text("{}")
    with pytest.raises(InputError, match="intrinsics"):
        read_h36m_json(p, "S9")
    with pytest.raises(InputError, match="no such file"):
        read_h36m_json(tmp_path / "nope.json")
    with pytest.raises(InputError, match="unknown rig format"):
        read_rig(tmp_path / "rig.yaml")


# ---------------------------------------------------------------------- TOML
def test_toml_reader_values(p2s_toml, p2s):
    d = tomllib.loads(p2s_toml.read_text())
    assert p2s.units == "m" and p2s.names == ["cam_01", "cam_02", "cam_03", "cam_04"]
    c = p2s[0]
    assert np.array_equal(c.K, np.array(d["cam_01"]["matrix"]))
    assert np.array_equal(c.t, np.array(d["cam_01"]["translation"]))
    assert np.array_equal(c.dist[:4], np.array(d["cam_01"]["distortions"])) and c.dist[4] == 0
    assert np.allclose(c.R, rodrigues_to_matrix(d["cam_01"]["rotation"]))
    assert np.array_equal(c.rvec, np.array(d["cam_01"]["rotation"]))
    # the person is in front of every camera: cameras look at the origin region (metres)
    for cam in p2s:
        assert cam.world_to_camera(np.zeros(3))[2] > 0.5


def test_toml_round_trip_exact(p2s_toml, p2s, tmp_path):
    out = tmp_path / "calib.toml"
    write_toml(p2s, out)
    assert tomllib.loads(out.read_text()) == tomllib.loads(p2s_toml.read_text())
    again = read_toml(out)
    assert again.names == p2s.names and again.units == p2s.units
    for a, b in zip(again, p2s):
        for key in ("K", "R", "t", "dist", "image_size", "rvec"):
            assert np.array_equal(getattr(a, key), getattr(b, key)), key
    out2 = tmp_path / "calib2.toml"
    write_toml(again, out2)
    assert out2.read_bytes() == out.read_bytes()


def test_toml_round_trip_anipose_style(tmp_path):
    """anipose writes [cam_0] with name = "A" and 5 distortion values; keep all of it."""
    text = """
[cam_0]
name = "A"
size = [1280, 1024]
matrix = [[1000.0, 0.0, 640.0], [0.0, 1001.0, 512.0], [0.0, 0.0, 1.0]]
distortions = [-0.1, 0.01, 0.0, 0.0, 0.0]
rotation = [0.1, -0.2, 0.3]
translation = [100.0, -50.0, 2000.0]

[cam_1]
name = "B"
size = [1280, 1024]
matrix = [[1000.0, 0.0, 640.0], [0.0, 1001.0, 512.0], [0.0, 0.0, 1.0]]
distortions = [-0.1, 0.01, 0.001, 0.0, 0.002]
rotation = [0.0, 3.0, 0.0]
translation = [-100.0, -50.0, 2000.0]
custom = "kept"
"""
    src = tmp_path / "anipose.toml"
    src.write_text(text)
    rig = read_toml(src, units="mm")
    assert rig.units == "mm" and rig.names == ["A", "B"]
    out = tmp_path / "out.toml"
    write_toml(rig, out, units="mm")
    assert tomllib.loads(out.read_text()) == tomllib.loads(text)
    # in metres: translations / 1000, everything else the same
    write_toml(rig, tmp_path / "m.toml")
    m = read_toml(tmp_path / "m.toml")
    assert np.allclose(m.centers * 1000, rig.centers) and np.array_equal(m[1].R, rig[1].R)


def test_write_toml_of_h36m_rig(s9, tmp_path):
    out = tmp_path / "h36m.toml"
    write_toml(s9, out)  # mm -> metres
    back = read_toml(out)
    assert back.names == s9.names
    for a, b in zip(back, s9):
        assert np.allclose(a.R, b.R, atol=1e-12)
        assert np.allclose(a.t * 1000, b.t, atol=1e-9)
        assert np.array_equal(a.K, b.K) and np.array_equal(a.dist, b.dist)
    X = standing_person(20)
    assert np.allclose(back.in_units("mm").project(X), s9.project(X), atol=1e-6)


def test_toml_errors(tmp_path, p2s_toml):
    p = tmp_path / "bad.toml"
    p.write_text("[cam_01]\nname = 'x'\nmatrix = [[1.0,0,0],[0,1.0,0],[0,0,1]]\nrotation = [0.0, 0.0, 0.0]\n")
    with pytest.raises(InputError, match=r"bad\.toml: camera \[cam_01\]: missing key 'translation'"):
        read_toml(p)
    text = p2s_toml.read_text().replace("translation = [ 0.3211048899999996,", "translation = [ nan,")
    p.write_text(text)
    with pytest.raises(InputError, match=r"bad\.toml.*camera 'cam_01': t has non-finite"):
        read_toml(p)
    text = p2s_toml.read_text().replace("matrix = [ [ 1681.244873046875,", "matrix = [ [ 0.0,")
    p.write_text(text)
    with pytest.raises(InputError, match=r"camera 'cam_01': K has zero focal length"):
        read_toml(p)
    p.write_text("this is = not toml [")
    with pytest.raises(InputError, match="not valid TOML"):
        read_toml(p)
    p.write_text("[metadata]\nadjusted = false\n")
    with pytest.raises(InputError, match="no camera sections"):
        read_toml(p)
    with pytest.raises(InputError, match="unknown unit 'inch'"):
        read_toml(p2s_toml, units="inch")
    p.write_text(p2s_toml.read_text().replace("fisheye = false", "fisheye = true", 1))
    with pytest.raises(InputError, match="fisheye"):
        read_toml(p)


# ---------------------------------------------------------------------- validation
def _base():
    return dict(
        K=np.array([[1000.0, 0, 500], [0, 1000.0, 500], [0, 0, 1]]),
        R=np.eye(3),
        t=np.zeros(3),
        dist=np.zeros(5),
        image_size=(1000, 1000),
        name="camX",
    )


@pytest.mark.parametrize(
    "change,msg",
    [
        ({"R": 1.01 * np.eye(3)}, r"camera 'camX': R is not a rotation"),
        ({"R": np.diag([1.0, 1.0, -1.0])}, r"camera 'camX': R is not a rotation.*det = -1"),
        ({"R": np.eye(3) + 1e-5}, None),  # within the tolerance: accepted (re-orthonormalised)
        ({"R": np.eye(3) + 2e-3}, r"R is not a rotation.*1e-03|R is not a rotation.*0.001"),
        ({"t": [0.0, np.inf, 0.0]}, r"camera 'camX': t has non-finite"),
        ({"K": [[np.nan, 0, 500], [0, 1000.0, 500], [0, 0, 1]]}, r"camera 'camX': K has non-finite"),
        ({"K": [[0.0, 0, 500], [0, 1000.0, 500], [0, 0, 1]]}, r"camera 'camX': K has zero focal length"),
        ({"K": [[1000.0, 0, 500], [0, 0.0, 500], [0, 0, 1]]}, r"zero focal length"),
        ({"K": [[1000.0, 0, 500], [0, 1000.0, 500], [0, 0, 2]]}, r"camera 'camX': K must be"),
        ({"dist": [0.1, 0, 0, 0, 0, 0.3]}, r"camera 'camX': dist.*at most 5"),
        ({"dist": [np.nan, 0, 0, 0, 0]}, r"dist has non-finite"),
        ({"t": [1.0, 2.0]}, r"camera 'camX': t: expected shape \(3,\)"),
        ({"image_size": (-5, 100)}, r"camera 'camX': image_size must be positive"),
    ],
)
def test_camera_validation(change, msg):
    kw = _base()
    kw.update(change)
    if msg is None:
        assert "orthonormalized" in Camera(**kw).meta
        return
    with pytest.raises(InputError, match=msg):
        Camera(**kw)


def _rounded_rotation(rv, decimals=6):
    return np.round(rodrigues_to_matrix(rv), decimals)


def test_six_decimal_rotation_accepted_and_reorthonormalised():
    """Real calibration files (e.g. the Shelf/Campus calibration of 4D association) store R to 6 decimals."""
    from ppp_toolkit.cameras import ROTATION_TOLERANCE

    R6 = _rounded_rotation([0.54, 0.21, 0.36])  # |R^T R - I| = 1.12e-06, as the Shelf file
    err = np.abs(R6.T @ R6 - np.eye(3)).max()
    assert 1e-6 < err < ROTATION_TOLERANCE  # refused before issue 13
    kw = _base()
    kw.update(R=R6)
    cam = Camera(**kw)
    assert np.abs(cam.R.T @ cam.R - np.eye(3)).max() < 1e-12 and np.linalg.det(cam.R) > 0
    assert np.abs(cam.R - R6).max() < 1e-5
    info = cam.meta["orthonormalized"]
    assert info["max_abs_RtR_minus_I"] == pytest.approx(err)
    rig = Rig((cam, Camera(**_base())), "mm")
    assert list(rig.orthonormalized) == ["camX"]
    # an exact rotation is used exactly as given (bit-identical) and not flagged
    R = rodrigues_to_matrix([0.3, -0.1, 2.0])
    kw = _base()
    kw.update(R=R)
    c = Camera(**kw)
    assert np.array_equal(c.R, R) and "orthonormalized" not in c.meta
    # beyond the tolerance: refused, with the tolerance in the message
    kw = _base()
    kw.update(R=np.round(R, 2))
    with pytest.raises(InputError, match=r"R is not a rotation.*0\.001 is accepted"):
        Camera(**kw)


def test_shelf_style_json_calibration(h36m_json, tmp_path):
    """A hand-made calibration JSON whose rotations are written to 6 decimals is read, re-orthonormalised
    and the fix is recorded per camera."""
    d = json.loads(h36m_json.read_text())
    for cam in d["extrinsics"]["S9"].values():
        cam["R"] = np.round(np.asarray(cam["R"], float), 6).tolist()
    d["extrinsics"]["S9"]["55011271"]["R"] = _rounded_rotation([0.54, 0.21, 0.36]).tolist()  # 1.12e-06 off
    p = tmp_path / "shelf_like.json"
    p.write_text(json.dumps(d))
    rig = read_h36m_json(p, "S9")
    assert "55011271" in rig.orthonormalized
    for c in rig.cameras:
        tol = 1e-12 if c.name in rig.orthonormalized else 1e-6
        assert np.abs(c.R.T @ c.R - np.eye(3)).max() < tol


def test_camera_accepts_nearly_orthonormal_and_unknown_size():
    kw = _base()
    kw.update(R=rodrigues_to_matrix([0.3, -0.1, 2.0]) + 1e-9, image_size=(np.nan, np.nan))
    cam = Camera(**kw)
    assert cam.in_image([1e6, 1e6])  # unknown size: every finite pixel is inside
    assert not cam.in_image([np.nan, 1.0])


def test_unknown_units():
    cam = Camera(**_base())
    with pytest.raises(InputError, match=r"rig \(cameras camX\): unknown unit 'ft'; expected one of mm, cm, m"):
        Rig((cam,), "ft")
    with pytest.raises(InputError, match="unknown unit 'ft'"):
        Rig((cam,)).in_units("ft")
    with pytest.raises(InputError, match="unknown unit"):
        unit_scale("mm", "yard")
    assert unit_scale("m", "mm") == 1000.0 and unit_scale("mm", "m") == 0.001


def test_rig_helpers(s9):
    assert s9.index("58860488") == 2
    with pytest.raises(InputError, match="no camera 'zzz'"):
        s9.index("zzz")
    sub = s9.select([2, 0])
    assert sub.names == ["58860488", "54138969"]
    with pytest.raises(InputError, match="cannot select"):
        s9.select([7])
    with pytest.raises(InputError, match="at least one camera"):
        Rig(())
    arr = s9.to_arrays()
    back = Rig.from_arrays(
        arr["K"], arr["R"], arr["t"], arr["dist"], arr["image_size"], arr["camera_names"], arr["units"]
    )
    assert back.names == s9.names and np.array_equal(back.P, s9.P)


def test_world_and_pixel_rescaling(s9):
    X = standing_person(30)
    uv = s9.project(X)
    assert np.allclose(s9.in_units("m").project(X / 1000), uv, atol=1e-9)
    assert s9.in_units("mm") is s9
    # scaling the images by 2 scales the ideal pixels by 2
    cam = s9[1]
    assert np.allclose(cam.scaled(pixel_scale=2.0).project(X, distort=False), 2 * cam.project(X, distort=False))


def test_rodrigues_round_trip_and_stale_rvec():
    rng = np.random.default_rng(5)
    for _ in range(20):
        r = rng.normal(size=3)
        r *= rng.uniform(0, np.pi - 1e-3) / np.linalg.norm(r)
        R = rodrigues_to_matrix(r)
        assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1)
        assert np.allclose(matrix_to_rodrigues(R), r)
    cam = Camera(**dict(_base(), R=rodrigues_to_matrix([0.1, 0.2, 0.3]), rvec=[0.1, 0.2, 0.3]))
    assert cam.rvec is not None
    moved = dataclasses.replace(cam, R=np.eye(3))
    assert moved.rvec is None  # a Rodrigues vector that no longer describes R is dropped


def test_cameras_module_imports_no_io():
    """The geometry never imports I/O; the calibration readers and writer live in io.calibration."""
    import subprocess
    import sys

    code = (
        "import sys, ppp_toolkit.cameras as c; assert not [m for m in sys.modules if m.startswith('ppp_toolkit.io')]; "
        "assert not hasattr(c, 'read_rig') and not hasattr(c, 'write_toml')"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
