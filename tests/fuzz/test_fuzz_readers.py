"""Property-based fuzzing of every file reader (issue 13: nothing lost, nothing silent).

Each test starts from a small valid file (made here with the toolkit's own writers, by
hand, or from a few frames of the real data when ``$PPP_DATA`` is there), mutates it and
reads it: the reader returns or raises a one-line :class:`~ppp_toolkit.errors.PPPError`;
never another exception, never a hang (see :mod:`tests.fuzz.mutate`).  Budget:
``PPP_FUZZ_EXAMPLES`` examples per test.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from ppp_toolkit.demo import ring_rig
from ppp_toolkit.io import calibration, export, formats, mocap, openpose
from ppp_toolkit.io.asf import read_amc, read_asf
from ppp_toolkit.io.bvh import count_bvh_frames, forward_kinematics, read_bvh
from ppp_toolkit.io.store import read_arrays, write_arrays
from ppp_toolkit.metrics.schema import read_report
from ppp_toolkit.priors.bundle import load_prior
from ppp_toolkit.simulate import simulate_predictions, synthetic_walk

from .mutate import (
    FUZZ,
    byte_mutations,
    deep_json,
    json_mutations,
    must_not_crash,
    must_not_crash_forked,
    text_mutations,
)


# ============================================================================ base files
@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """Small valid inputs, made once per module with the toolkit's writers."""
    d = tmp_path_factory.mktemp("fuzz_base")
    poses = synthetic_walk(6, seed=1)
    rig = ring_rig(3)
    pred = simulate_predictions(poses, rig, "typical", seed=2)
    for suf in ("npz", "h5"):
        formats.write_poses(d / f"poses.{suf}", poses)
        formats.write_predictions(d / f"pred.{suf}", pred)
    from ppp_toolkit.workflows import triangulate_file

    triangulate_file(d / "pred.npz", d / "tri.npz")
    from ppp_toolkit.metrics.workflow import score_files

    score_files(d / "tri.npz", gt=d / "pred.npz", json_out=d / "report.json")
    shutil.copy(load_prior().path, d / "prior.h5")
    calibration.write_toml(rig.in_units("m"), d / "rig.toml")
    export.write_trc(d / "poses.trc", poses)
    export.write_csv(d / "poses.csv", poses)
    (d / "rig.json").write_text(json.dumps(_h36m_json(rig)))
    # OpenPose: 2 cameras x 2 frames, one person each (body25b = 25 keypoints)
    for v in range(2):
        cam = d / "op" / f"cam{v + 1:02d}_json"
        cam.mkdir(parents=True)
        for f in range(2):
            kp = []
            for j in range(25):
                kp += [400.0 + 7 * j + f, 300.0 + 11 * j - v, 0.9]
            doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": kp}]}
            (cam / f"cam{v + 1:02d}.{f:04d}_keypoints.json").write_text(json.dumps(doc))
    (d / "bvh").mkdir()
    (d / "bvh" / "t.bvh").write_text(TINY_BVH)
    return d


def _h36m_json(rig) -> dict:
    r = rig.in_units("mm")
    intr, ext = {}, {}
    for i, c in enumerate(r.cameras):
        cid = f"{1000 + i}"
        intr[cid] = {"calibration_matrix": c.K.tolist(), "distortion": [0.0] * 5, "image_size": [1000, 1000]}
        ext[cid] = {"R": c.R.tolist(), "t": c.t.reshape(3, 1).tolist()}
    return {"intrinsics": intr, "extrinsics": {"S9": ext}}


TINY_BVH = """HIERARCHY
ROOT Hips
{
  OFFSET 0.0 0.0 0.0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0.0 5.0 0.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0.0 3.0 0.0
    }
  }
  JOINT LeftUpLeg
  {
    OFFSET 1.0 0.0 0.0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0.0 -4.0 0.0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0.0 10.0 0.0 0.0 0.0 0.0 1.0 2.0 3.0 -1.0 0.5 0.0
0.1 10.0 0.1 1.0 0.0 0.0 1.5 2.0 3.0 -1.0 0.5 0.0
0.2 10.0 0.2 2.0 0.0 0.0 2.0 2.0 3.0 -1.0 0.5 0.0
"""


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz_work")


@pytest.fixture(scope="module")
def mocap_base(data, tmp_path_factory) -> Path:
    """A few frames of CMU subject 35 (ASF + AMC) and of BVH 131_01, cut at test time."""
    d = tmp_path_factory.mktemp("fuzz_mocap")
    shutil.copy(data / "cmu-asfamc" / "35" / "35.asf", d / "35.asf")
    amc = (data / "cmu-asfamc" / "35" / "35_01.amc").read_bytes().split(b"\n")
    starts = [i for i, ln in enumerate(amc) if ln.strip().isdigit()]
    (d / "35_01.amc").write_bytes(b"\n".join(amc[: starts[3]]) + b"\n")
    lines = (data / "cmu-bvh" / "131_01.bvh").read_text().splitlines()
    k = lines.index("MOTION")
    (d / "131_01.bvh").write_text(
        "\n".join(lines[:k] + ["MOTION", "Frames: 4", lines[k + 2]] + lines[k + 3 : k + 7]) + "\n"
    )
    return d


def _put(work: Path, name: str, data: bytes) -> Path:
    p = work / name
    p.write_bytes(data)
    return p


# ============================================================================ npz / h5
ARRAY_READERS = {
    "poses.npz": formats.read_poses,
    "poses.h5": formats.read_poses,
    "pred.npz": formats.read_predictions,
    "pred.h5": formats.read_predictions,
    "tri.npz": formats.read_poses,
}


@pytest.mark.parametrize("name", sorted(ARRAY_READERS))
@FUZZ
@given(data=st.data())
def test_arrays_bytes(base, work, name, data):
    """Byte mutations of npz / h5 files (also read as plain key -> array stores)."""
    raw = (base / name).read_bytes()
    p = _put(work, name, data.draw(byte_mutations(raw)))
    # libhdf5 can hang in C on a corrupt file (see must_not_crash_forked): h5 runs in a child
    run = must_not_crash_forked if name.endswith(".h5") else must_not_crash
    run(read_arrays, p)
    run(ARRAY_READERS[name], p)


def _value_mutation(draw, a: np.ndarray):
    kind = draw(
        st.sampled_from(
            ("nan", "inf", "huge", "neg", "empty", "scalar", "string", "bool", "int", "reshape", "extra_dim", "json")
        )
    )
    if kind in ("nan", "inf", "huge", "neg"):
        if a.dtype.kind not in "fiub" or a.size == 0:
            return np.array(np.nan)
        b = np.array(a, dtype=float)
        flat = b.reshape(-1)
        i = draw(st.integers(0, flat.size - 1))
        flat[i] = {"nan": np.nan, "inf": np.inf, "huge": 1e308, "neg": -1.0}[kind]
        return b
    if kind == "empty":
        return np.zeros((0,) + a.shape[1:], dtype=a.dtype) if a.ndim else np.array([], dtype=a.dtype)
    if kind == "scalar":
        return np.array(draw(st.sampled_from((0.0, -1.0, np.nan, 1e308, 2**62))))
    if kind == "string":
        return np.array(draw(st.sampled_from(("", "mm", "km", "h36m17", "{", "[1, 2]", "null", "\udcff"[:0] + "é"))))
    if kind == "bool":
        return np.ones(a.shape, dtype=bool)
    if kind == "int":
        return np.full(a.shape, 2**62, dtype=np.int64)
    if kind == "reshape":
        return a.reshape(-1)
    if kind == "extra_dim":
        return a[..., None]
    return np.array(json.dumps(draw(st.sampled_from(([], {}, None, 1, "x", {"a": [1, {}]})))))


@pytest.mark.parametrize("name", ["poses.npz", "pred.h5", "tri.npz"])
@FUZZ
@given(data=st.data())
def test_arrays_values(base, work, name, data):
    """Key-level mutations (a key dropped, or its value: NaN / inf / 1e308 / wrong dtype / shape)."""
    d = read_arrays(base / name)
    keys = sorted(d)
    for _ in range(data.draw(st.integers(1, 3))):
        k = data.draw(st.sampled_from(keys))
        if data.draw(st.booleans()):
            d.pop(k, None)
        elif k in d:
            d[k] = _value_mutation(data.draw, d[k])
    p = work / name
    write_arrays(p, d)
    must_not_crash(ARRAY_READERS[name], p)


# ============================================================================ prior bundle
@FUZZ
@given(data=st.data())
def test_prior_bytes(base, work, data):
    p = _put(work, "prior.h5", data.draw(byte_mutations((base / "prior.h5").read_bytes())))
    must_not_crash_forked(load_prior, p)


@FUZZ
@given(data=st.data())
def test_prior_values(base, work, data):
    """Attribute and dataset mutations of the bundle (via h5py)."""
    import h5py

    p = work / "prior.h5"
    shutil.copy(base / "prior.h5", p)
    with h5py.File(p, "a") as f:
        names = []
        f.visit(lambda n: names.append(n) if isinstance(f[n], h5py.Dataset) else None)
        attrs = sorted(f.attrs)
        for _ in range(data.draw(st.integers(1, 3))):
            if data.draw(st.booleans()) and attrs:
                a = data.draw(st.sampled_from(attrs))
                if data.draw(st.booleans()):
                    f.attrs.pop(a, None)
                else:
                    f.attrs[a] = data.draw(
                        st.sampled_from(("", "{", "[]", "{}", '{"1": "x"}', '{"a": 1}', "null", -1, 2**40, np.nan))
                    )
            elif names:
                n = data.draw(st.sampled_from(names))
                if n not in f:
                    continue
                old = f[n][()]
                del f[n]
                if data.draw(st.booleans()):
                    new = _value_mutation(data.draw, np.asarray(old)) if not isinstance(old, bytes) else np.array(1.0)
                    f[n] = np.char.encode(new, "utf-8") if new.dtype.kind == "U" else new
    must_not_crash(load_prior, p)


# ============================================================================ JSON reports
@FUZZ
@given(data=st.data())
def test_report(base, work, data):
    raw = (base / "report.json").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, json_mutations, byte_mutations)))
    p = _put(work, "report.json", data.draw(how(raw)))
    must_not_crash(read_report, p)


def test_report_deep_nesting(work):
    """A deeply nested JSON (RecursionError inside json) is a one-line InputError."""
    must_not_crash(read_report, _put(work, "deep.json", deep_json()))


# ============================================================================ rigs
@FUZZ
@given(data=st.data())
def test_rig_toml(base, work, data):
    raw = (base / "rig.toml").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    p = _put(work, "rig.toml", data.draw(how(raw)))
    must_not_crash(calibration.read_rig, p)


@FUZZ
@given(data=st.data())
def test_rig_h36m_json(base, work, data):
    raw = (base / "rig.json").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, json_mutations, json_mutations, byte_mutations)))
    p = _put(work, "rig.json", data.draw(how(raw)))
    must_not_crash(calibration.read_rig, p)


def test_rig_json_deep_nesting(work):
    must_not_crash(calibration.read_rig, _put(work, "deep_rig.json", deep_json()))


# ============================================================================ OpenPose JSON folders
@FUZZ
@given(data=st.data())
def test_openpose(base, work, data):
    dst = work / "op"
    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(base / "op", dst)
    files = sorted(dst.rglob("*.json"))
    f = data.draw(st.sampled_from(files))
    how = data.draw(st.sampled_from((text_mutations, json_mutations, json_mutations, byte_mutations)))
    f.write_bytes(data.draw(how(f.read_bytes())))
    if data.draw(st.integers(0, 9)) == 0:  # sometimes a file goes missing or becomes a folder
        f.unlink()
        if data.draw(st.booleans()):
            f.mkdir()
    dirs = sorted(p for p in dst.iterdir() if p.is_dir())
    must_not_crash(openpose.read_openpose, dirs, ring_rig(2), "body25b")


# ============================================================================ BVH / ASF / AMC
@FUZZ
@given(data=st.data())
def test_bvh_tiny(base, work, data):
    raw = (base / "bvh" / "t.bvh").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    p = _put(work, "t.bvh", data.draw(how(raw)))
    must_not_crash(count_bvh_frames, p)
    b = must_not_crash(read_bvh, p)
    if b is not None:
        must_not_crash(forward_kinematics, b)


@FUZZ
@given(data=st.data())
def test_bvh_cmu(mocap_base, work, data):
    raw = (mocap_base / "131_01.bvh").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    d = work / "bvh_cmu"
    d.mkdir(exist_ok=True)
    p = _put(d, "131_01.bvh", data.draw(how(raw)))
    b = must_not_crash(read_bvh, p)
    if b is not None:
        must_not_crash(forward_kinematics, b)
    must_not_crash(mocap.import_mocap, [p], format="bvh")


@FUZZ
@given(data=st.data())
def test_asf(mocap_base, work, data):
    raw = (mocap_base / "35.asf").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    p = _put(work, "35.asf", data.draw(how(raw)))
    asf = must_not_crash(read_asf, p)
    if asf is not None:
        must_not_crash(read_amc, mocap_base / "35_01.amc", asf)


@FUZZ
@given(data=st.data())
def test_amc(mocap_base, work, data):
    asf = read_asf(mocap_base / "35.asf")
    raw = (mocap_base / "35_01.amc").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    p = _put(work, "35_01.amc", data.draw(how(raw)))
    must_not_crash(read_amc, p, asf)


@FUZZ
@given(data=st.data())
def test_import_mocap_asfamc(mocap_base, work, data):
    d = work / "35"
    d.mkdir(exist_ok=True)
    name = data.draw(st.sampled_from(("35.asf", "35_01.amc")))
    other = "35_01.amc" if name == "35.asf" else "35.asf"
    shutil.copy(mocap_base / other, d / other)
    how = data.draw(st.sampled_from((text_mutations, byte_mutations)))
    (d / name).write_bytes(data.draw(how((mocap_base / name).read_bytes())))
    must_not_crash(mocap.import_mocap, [d], format="asf")


# ============================================================================ TRC / CSV
@FUZZ
@given(data=st.data())
def test_trc(base, work, data):
    raw = (base / "poses.trc").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    p = _put(work, "poses.trc", data.draw(how(raw)))
    t = must_not_crash(export.read_trc, p)
    if t is not None:
        must_not_crash(t.in_mm)


@FUZZ
@given(data=st.data())
def test_csv_poses(base, work, data):
    raw = (base / "poses.csv").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, text_mutations, byte_mutations)))
    p = _put(work, "poses.csv", data.draw(how(raw)))
    must_not_crash(export.read_csv_poses, p)


# ============================================================================ JSON data files
@FUZZ
@given(data=st.data())
def test_keypoint_layout(work, data):
    from importlib import resources

    raw = resources.files("ppp_toolkit").joinpath("data/keypoint_layouts/body25b.json").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, json_mutations, json_mutations)))
    p = _put(work, "layout.json", data.draw(how(raw)))
    must_not_crash(openpose.load_layout, p)


@FUZZ
@given(data=st.data())
def test_joint_map(work, data):
    from importlib import resources

    raw = resources.files("ppp_toolkit").joinpath("data/joint_maps/cmu-bvh.json").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, json_mutations, json_mutations)))
    p = _put(work, "map.json", data.draw(how(raw)))
    must_not_crash(mocap.load_joint_map, p)


# ============================================================================ giant declared sizes
GIANT_SHAPES = [(10**12, 17, 3), (2 * 10**7, 17, 3), (2**40,), (6, 17, 3, 10**7), (0, 17, 3)]


@pytest.mark.parametrize("shape", GIANT_SHAPES, ids=str)
def test_h5_declared_size(base, work, shape):
    """A tiny h5 whose 'joints3d' declares gigabytes (unwritten chunks) is refused, fast."""
    import time

    import h5py

    p = work / "giant.h5"
    shutil.copy(base / "poses.h5", p)
    with h5py.File(p, "a") as f:
        del f["joints3d"]
        chunks = tuple(min(s, 64) for s in shape) if all(shape) else None
        f.create_dataset("joints3d", shape=shape, dtype="f8", chunks=chunks, compression="gzip" if chunks else None)
    t = time.perf_counter()
    must_not_crash(formats.read_poses, p)
    assert time.perf_counter() - t < 5


@pytest.mark.parametrize("shape", GIANT_SHAPES, ids=str)
@pytest.mark.parametrize("stored", [True, False], ids=["stored", "deflated"])
def test_npz_declared_size(base, work, shape, stored):
    """An npz member whose .npy header declares a giant shape over the real data."""
    import time
    import zipfile

    d = read_arrays(base / "poses.npz")
    p = work / "giant.npz"
    mode = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED
    with zipfile.ZipFile(p, "w", compression=mode) as zf:
        for k, a in d.items():
            with zf.open(k + ".npy", "w", force_zip64=True) as fh:
                if k == "joints3d":
                    hdr = {"descr": np.lib.format.dtype_to_descr(a.dtype), "fortran_order": False, "shape": shape}
                    np.lib.format.write_array_header_1_0(fh, hdr)
                    fh.write(np.ascontiguousarray(a).tobytes())
                else:
                    np.lib.format.write_array(fh, np.asanyarray(a), allow_pickle=False)
    t = time.perf_counter()
    must_not_crash(formats.read_poses, p)
    assert time.perf_counter() - t < 5


@FUZZ
@given(data=st.data())
def test_skeleton_json(work, data):
    from importlib import resources

    from ppp_toolkit.skeleton import load_skeleton

    raw = resources.files("ppp_toolkit").joinpath("data/skeletons/h36m17.json").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, json_mutations, json_mutations)))
    must_not_crash(load_skeleton, _put(work, "skeleton.json", data.draw(how(raw))))


@FUZZ
@given(data=st.data())
def test_noise_model_json(work, data):
    from importlib import resources

    from ppp_toolkit.simulate import load_noise_model

    raw = resources.files("ppp_toolkit").joinpath("data/noise/typical.json").read_bytes()
    how = data.draw(st.sampled_from((text_mutations, json_mutations, json_mutations)))
    must_not_crash(load_noise_model, _put(work, "noise.json", data.draw(how(raw))))


@pytest.mark.parametrize("reader", ["layout", "joint_map", "skeleton", "openpose"])
def test_json_deep_nesting(work, reader):
    """json raises RecursionError on deep nesting: every JSON reader turns it into InputError."""
    from ppp_toolkit.skeleton import load_skeleton

    p = _put(work, f"deep_{reader}.json", deep_json())
    if reader == "openpose":
        d = work / "deep_op" / "cam01_json"
        d.mkdir(parents=True, exist_ok=True)
        (d / "cam01.0000_keypoints.json").write_bytes(deep_json())
        d2 = work / "deep_op" / "cam02_json"
        d2.mkdir(exist_ok=True)
        (d2 / "cam02.0000_keypoints.json").write_bytes(deep_json())
        must_not_crash(openpose.read_openpose, [d, d2], ring_rig(2), "body25b")
        return
    fn = {"layout": openpose.load_layout, "joint_map": mocap.load_joint_map, "skeleton": load_skeleton}[reader]
    must_not_crash(fn, p)
