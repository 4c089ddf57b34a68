"""Streamed mocap import (issue 16 item 1): the AMC text a block of frames at a time
(io.asf.iter_amc) and import_mocap_h5 writing a chunked h5 poses file atomically, bit for bit
what the in-memory import writes, on the real CMU files."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io import asf as A
from ppp_toolkit.io.formats import write_poses
from ppp_toolkit.io.mocap import import_mocap, import_mocap_h5, limb_lengths
from ppp_toolkit.io.store import read_arrays


@pytest.fixture(scope="module")
def cmu(data):
    d = data / "cmu-asfamc"
    if not (d / "03").is_dir() or not (d / "49").is_dir():
        pytest.skip(f"the CMU mocap data is not in {d}")
    return d


def _same_file(a, b):
    x, y = read_arrays(a), read_arrays(b)
    assert x.keys() == y.keys()
    for k in x:
        if k == "provenance":  # the time differs
            continue
        assert x[k].dtype == y[k].dtype and x[k].shape == y[k].shape, k
        assert np.array_equal(x[k], y[k], equal_nan=x[k].dtype.kind == "f"), k


@pytest.mark.parametrize("block_bytes", [20_000, 200_000])
def test_iter_amc_blocks_equal_read_amc(cmu, block_bytes):
    sk = A.read_asf(next((cmu / "49").glob("*.asf")))
    for amc in sorted((cmu / "49").glob("*.amc")):
        ref = A.read_amc(amc, sk)
        blocks = list(A.iter_amc(amc, sk, block_bytes=block_bytes))
        assert len(blocks) > 1
        assert np.array_equal(np.concatenate([b.frame_numbers for b in blocks]), ref.frame_numbers)
        for k in ref.values:
            assert np.array_equal(np.concatenate([b.values[k] for b in blocks]), ref.values[k])
        fk, parts = A.forward_kinematics(sk, ref), [A.forward_kinematics(sk, b) for b in blocks]
        for k in fk:
            assert np.array_equal(np.concatenate([p[k] for p in parts]), fk[k])
        assert A.count_amc_frames(amc) == ref.n_frames


def test_iter_amc_error_names_file_line_and_frame(cmu, tmp_path):
    src = cmu / "49"
    sk = A.read_asf(next(src.glob("*.asf")))
    text = (src / "49_19.amc").read_bytes().split(b"\n")
    i = next(n for n, line in enumerate(text) if line.strip() == b"800")  # frame 800's first bone line after it
    text[i + 3] = text[i + 3].replace(b" ", b" x", 1)
    bad = tmp_path / "49_19.amc"
    bad.write_bytes(b"\n".join(text))
    with pytest.raises(InputError) as whole:
        A.read_amc(bad, sk)
    with pytest.raises(InputError) as streamed:
        list(A.iter_amc(bad, sk, block_bytes=30_000))
    assert str(streamed.value) == str(whole.value)
    assert f"line {i + 4} (frame 800 of 957)" in str(whole.value)


@pytest.mark.parametrize(
    "subjects, kw",
    [
        (["03", "35", "49", "bvh"], {}),  # every 4th frame (120 -> 30 fps), ASF/AMC + BVH
        (["49"], {"fps": 7.0, "center": False}),  # linear interpolation
        (["03"], {"fps": 120.0}),  # all frames
    ],
)
def test_import_h5_equals_in_memory(cmu, data, tmp_path, subjects, kw):
    srcs = [cmu / s if s != "bvh" else data / "cmu-bvh" / "131_01.bvh" for s in subjects]
    poses = import_mocap(srcs, **kw)
    write_poses(tmp_path / "mem.h5", poses, prov=poses.provenance)
    seen = []
    got = import_mocap_h5(
        srcs, tmp_path / "stream.h5", block_bytes=40_000, progress_frames=lambda *a: seen.append(a[:3]), **kw
    )
    total = sum(t.stat().st_size for t in (p for s in srcs for p in ([s] if s.is_file() else s.glob("*.amc"))))
    assert seen[-1][1:] == (total, total) and [x[1] for x in seen] == sorted(x[1] for x in seen)  # bytes, in order
    assert 0 <= seen[-1][0] <= sum(r["n_frames_in"] for r in got.meta["trials"])  # source frames done so far
    _same_file(tmp_path / "mem.h5", tmp_path / "stream.h5")
    assert got.n_frames == poses.n_frames and got.limbs == limb_lengths(poses)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mem.h5", "stream.h5"]  # no spill left


@pytest.mark.parametrize("subjects, kw", [(["03", "49"], {}), (["49"], {"fps": 7.0, "center": False})])
def test_import_h5_with_its_medians_from_files_equals_in_memory(cmu, tmp_path, monkeypatch, subjects, kw):
    """Trials longer than spill.COLLECT_MAX frames (here 300) keep their per-frame values for the
    floor, the centre, the femur check and the limb lengths in temporary files: the medians (a
    radix selection over the files) and so the output are those of the in-memory import."""
    from ppp_toolkit import spill

    srcs = [cmu / s for s in subjects]
    poses = import_mocap(srcs, **kw)
    write_poses(tmp_path / "mem.h5", poses, prov=poses.provenance)
    monkeypatch.setattr(spill, "COLLECT_MAX", 300)
    made = []
    real = spill.SpilledColumns.__init__
    monkeypatch.setattr(spill.SpilledColumns, "__init__", lambda self, *a: made.append(a) or real(self, *a))
    got = import_mocap_h5(srcs, tmp_path / "stream.h5", block_bytes=40_000, **kw)
    assert len(made) >= 4  # lows, roots, femurs of a long trial; a subject's limb lengths
    _same_file(tmp_path / "mem.h5", tmp_path / "stream.h5")
    assert got.meta == poses.meta and got.limbs == limb_lengths(poses)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mem.h5", "stream.h5"]


def test_import_h5_error_writes_nothing(cmu, tmp_path):
    src = tmp_path / "s"
    src.mkdir()
    for f in (cmu / "49").iterdir():
        (src / f.name).write_bytes(f.read_bytes())
    amc = src / "49_20.amc"  # the last trial: its error comes after the others were parsed
    amc.write_bytes(amc.read_bytes()[:-300])  # truncated
    out = tmp_path / "out" / "p.h5"
    with pytest.raises(InputError, match=r"49_20.amc: line \d+ \(frame 898 of 898\): .*\(truncated line\?\)$"):
        import_mocap_h5([src], out, block_bytes=50_000)
    assert not out.exists() and not out.parent.exists()
    assert sorted(p.name for p in src.iterdir()) == sorted(p.name for p in (cmu / "49").iterdir())


def test_cli_h5_equals_npz(cmu, tmp_path):
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app
    from ppp_toolkit.io.formats import read_poses

    r1 = CliRunner().invoke(app, ["import-mocap", str(cmu / "49"), "--out", str(tmp_path / "p.h5")])
    r2 = CliRunner().invoke(app, ["import-mocap", str(cmu / "49"), "--out", str(tmp_path / "p.npz")])
    assert r1.exit_code == 0 and r2.exit_code == 0, r1.output + r2.output
    a, b = read_poses(tmp_path / "p.h5"), read_poses(tmp_path / "p.npz")
    assert np.array_equal(a.joints3d, b.joints3d) and a.meta == b.meta
    assert np.array_equal(a.subject, b.subject) and np.array_equal(a.frame_index, b.frame_index)
    t1 = [x for x in r1.output.splitlines() if "49" in x]
    t2 = [x for x in r2.output.splitlines() if "49" in x]
    assert t1[-1].split()[:6] == t2[-1].split()[:6]  # the same summary row (limb lengths included)


def test_iter_bvh_blocks_equal_read_bvh(data, tmp_path):
    from ppp_toolkit.io import bvh as B

    p = data / "cmu-bvh" / "131_01.bvh"
    if not p.is_file():
        pytest.skip(f"{p} is missing")
    ref = B.read_bvh(p)
    blocks = list(B.iter_bvh(p, block_bytes=70_000))
    assert len(blocks) > 5 and all(b.joints is blocks[0].joints for b in blocks)
    assert np.array_equal(np.concatenate([b.motion for b in blocks]), ref.motion)
    fk, parts = B.forward_kinematics(ref), [B.forward_kinematics(b) for b in blocks]
    assert all(np.array_equal(np.concatenate([q[k] for q in parts]), fk[k]) for k in fk)
    # a bad value late in the file: the same message (file line, frame) as the whole-file reader
    lines = p.read_bytes().split(b"\n")
    i = len(lines) - 40
    lines[i] = lines[i].replace(b" ", b" x", 1)
    bad = tmp_path / "131_01.bvh"
    bad.write_bytes(b"\n".join(lines))
    with pytest.raises(InputError) as whole:
        B.read_bvh(bad)
    with pytest.raises(InputError) as streamed:
        list(B.iter_bvh(bad, block_bytes=70_000))
    assert str(streamed.value) == str(whole.value) and f"line {i + 1} (frame" in str(whole.value)
    # fewer frames than declared: the same message, after the last block
    short = tmp_path / "short.bvh"
    short.write_bytes(b"\n".join(p.read_bytes().split(b"\n")[:-30]) + b"\n")
    with pytest.raises(InputError) as whole:
        B.read_bvh(short)
    with pytest.raises(InputError) as streamed:
        list(B.iter_bvh(short, block_bytes=70_000))
    assert str(streamed.value) == str(whole.value) and "'Frames: 994' but the MOTION section holds" in str(whole.value)
