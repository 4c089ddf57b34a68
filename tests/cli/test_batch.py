"""`ppp triangulate` / `ppp score` with several inputs and --out-dir, end to end on the real data:
CMU subject 35 simulated through the H36M S9 rig (two seeds = two submissions) and the Pose2Sim
demo's OpenPose folders cut into recordings, each batch with one deliberately corrupt input
(exit 1, the others written and identical to one run per file, the failed input listed, nothing
written for it); the usage rules of the new options."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.store import read_arrays

runner = CliRunner()
H36M = "h36m-camera-parameters.json"


def ppp(*args, cwd=None):
    return runner.invoke(app, [str(a) for a in args])


def _arrays(path):
    a = dict(read_arrays(path))
    a.pop("provenance")
    meta = json.loads(str(a.pop("meta")))
    for t in ("seconds", "fps"):
        meta["summary"].pop(t, None)
    return a, meta


def _same_output(x, y):
    (a, ma), (b, mb) = _arrays(x), _arrays(y)
    assert sorted(a) == sorted(b) and ma == mb
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _lines(text):
    return [s.strip() for s in text.splitlines() if s.strip()]


@pytest.fixture(scope="module")
def sims(data, tmp_path_factory):
    """preds/{s0,s1}.npz: subject 35 simulated with seeds 0 and 1 (45 frames, 4 views), plus
    preds/s2_corrupt.npz (the first half of s0's bytes)."""
    d = tmp_path_factory.mktemp("batch_cli")
    r = ppp("import-mocap", data / "cmu-asfamc" / "35", "--out", d / "poses.h5")
    assert r.exit_code == 0, r.output
    (d / "preds").mkdir()
    for s in (0, 1):
        r = ppp(
            "simulate", d / "poses.h5", "--rig", data / "cameras" / H36M, "--stride", "2", "--seed", s,
            "--out", d / "preds" / f"s{s}.npz",
        )  # fmt: skip
        assert r.exit_code == 0, r.output
    raw = (d / "preds" / "s0.npz").read_bytes()
    (d / "preds" / "s2_corrupt.npz").write_bytes(raw[: len(raw) // 2])
    return d


def test_triangulate_then_score_a_batch_with_a_corrupt_file(sims, tmp_path):
    d = sims
    tri = tmp_path / "tri"
    before = sorted(p.name for p in (d / "preds").iterdir())
    r = ppp("triangulate", d / "preds", "--out-dir", tri, "--method", "at")
    assert r.exit_code == 1, r.output
    lines = _lines(r.output)
    bad = d / "preds" / "s2_corrupt.npz"
    err = [x for x in lines if x.startswith("error:")]
    assert len(err) == 2 and err[0].startswith(f"error: {bad}: ") and "Traceback" not in r.output
    assert err[1] == f"error: 1 of 3 input(s) failed, nothing written for them: {bad}"
    assert any(x.startswith(f"[1/3] {d / 'preds' / 's0.npz'} -> {tri / 's0.npz'}: 45 frames, at") for x in lines)
    assert sorted(p.name for p in tri.iterdir()) == ["s0.npz", "s1.npz"]  # nothing for the corrupt one
    assert sorted(p.name for p in (d / "preds").iterdir()) == before
    # each output = the single-input command's output
    for s in ("s0", "s1"):
        one = tmp_path / f"one_{s}.npz"
        r1 = ppp("triangulate", d / "preds" / f"{s}.npz", "--out", one, "--method", "at")
        assert r1.exit_code == 0, r1.output
        _same_output(tri / f"{s}.npz", one)

    # score every submission against the same ground truth; a corrupt submission among them
    shutil.copy(bad, tri / "s2_corrupt.npz")
    rep = tmp_path / "rep"
    r = ppp("score", f"{tri}/*.npz", "--gt", d / "preds" / "s0.npz", "--out-dir", rep, "--R", "0.1", "--R", "0.2")
    assert r.exit_code == 1, r.output
    err = [x for x in _lines(r.output) if x.startswith("error:")]
    assert len(err) == 2 and err[0].startswith(f"error: {tri / 's2_corrupt.npz'}: ")
    assert err[1] == f"error: 1 of 3 input(s) failed, no report for them: {tri / 's2_corrupt.npz'}"
    assert "ppp@0.1" in r.output and "failed" in r.output and f"wrote combined report: {rep}" in r.output
    assert sorted(p.name for p in rep.iterdir()) == ["combined.csv", "combined.json", "s0.json", "s1.json"]
    comb = json.loads((rep / "combined.json").read_text())
    assert [(x["name"], x["status"]) for x in comb["rows"]] == [("s0", "ok"), ("s1", "ok"), ("s2_corrupt", "failed")]
    assert comb["failed"] == [str(tri / "s2_corrupt.npz")]
    for s in ("s0", "s1"):
        one = tmp_path / f"one_{s}.json"
        r1 = ppp("score", tri / f"{s}.npz", "--gt", d / "preds" / "s0.npz", "--R", "0.1", "--R", "0.2", "--json", one)
        assert r1.exit_code == 0, r1.output
        a, b = json.loads((rep / f"{s}.json").read_text()), json.loads(one.read_text())
        assert a["overall"] == b["overall"] and a["fields"] == b["fields"] and a["inputs"] == b["inputs"]
        row = next(x for x in comb["rows"] if x["name"] == s)
        assert all(row[f] == b["overall"][f] for f in b["fields"])
    # two different submissions score differently; the mm errors are those of simulated typical noise
    m0, m1 = (next(x for x in comb["rows"] if x["name"] == s)["mpjpe"] for s in ("s0", "s1"))
    assert m0 != m1 and 5 < m0 < 100 and 5 < m1 < 100


def test_openpose_recordings(data, tmp_path):
    """Recording folders (one JSON folder per camera inside) of the Pose2Sim demo: frames 0-29,
    30-59 and a recording with one truncated JSON file; a pattern over them."""
    src = data / "pose2sim-demo" / "openpose-body25b"
    rig = data / "pose2sim-demo" / "calibration.toml"
    for name, sl in (("rec1", slice(0, 30)), ("rec2", slice(30, 60)), ("rec3_bad", slice(60, 70))):
        for cam in sorted(src.iterdir()):
            out = tmp_path / "sess" / name / cam.name
            out.mkdir(parents=True)
            for f in sorted(cam.iterdir())[sl]:
                shutil.copy(f, out / f.name)
    broken = sorted((tmp_path / "sess" / "rec3_bad" / "cam02_json").iterdir())[3]
    broken.write_text(broken.read_text()[:40])
    tri = tmp_path / "tri"
    r = ppp("triangulate", f"{tmp_path}/sess/*", "--rig", rig, "--out-dir", tri, "--method", "at")
    assert r.exit_code == 1, r.output
    err = [x for x in _lines(r.output) if x.startswith("error:")]
    assert err[0].startswith(f"error: {broken}: not valid JSON") and len(err) == 2
    assert err[1].endswith(f"failed, nothing written for them: {tmp_path / 'sess' / 'rec3_bad'}")
    assert sorted(p.name for p in tri.iterdir()) == ["rec1.npz", "rec2.npz"]
    cams = sorted((tmp_path / "sess" / "rec2").iterdir())
    one = tmp_path / "one.npz"
    r1 = ppp("triangulate", *cams, "--rig", rig, "--out", one, "--method", "at")
    assert r1.exit_code == 0, r1.output
    (a, _), (b, _) = _arrays(tri / "rec2.npz"), _arrays(one)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert a["joints3d"].shape == (30, 17, 3)
    # a camera folder alone, and the folder of recordings itself, are refused with a hint
    for arg, msg in (
        (cams[0], "a folder of JSON files is one camera's detections"),
        (tmp_path / "sess", "a folder of recordings: give the pattern"),
    ):
        r = ppp("triangulate", arg, "--rig", rig, "--out-dir", tmp_path / "t2")
        assert r.exit_code == 1 and msg in r.output and len(_lines(r.output)) == 1, r.output
    assert not (tmp_path / "t2").exists()


def test_all_inputs_fail(sims, tmp_path):
    bad = sims / "preds" / "s2_corrupt.npz"
    r = ppp("triangulate", bad, "--out-dir", tmp_path / "tri", "--method", "at")
    assert r.exit_code == 1 and not (tmp_path / "tri").exists(), r.output
    r = ppp("score", bad, "--gt", sims / "preds" / "s0.npz", "--out-dir", tmp_path / "rep")
    assert r.exit_code == 1, r.output
    assert sorted(p.name for p in (tmp_path / "rep").iterdir()) == ["combined.csv", "combined.json"]
    comb = json.loads((tmp_path / "rep" / "combined.json").read_text())
    assert comb["counts"] == {"inputs": 1, "ok": 0, "failed": 1} and comb["columns"][:3] == ["name", "input", "status"]


def test_name_clash_and_folder_rules(sims, tmp_path):
    d = sims
    (tmp_path / "other").mkdir()
    shutil.copy(d / "preds" / "s0.npz", tmp_path / "other" / "s0.npz")
    cases = [
        (["triangulate", d / "preds" / "s0.npz", tmp_path / "other" / "s0.npz", "--out-dir", tmp_path / "o"],
         "both would write"),
        (["triangulate", d / "preds", "--out-dir", d / "preds" / "out"], "--out-dir"),
        (["score", tmp_path / "other", "--gt", d / "preds" / "s0.npz", "--out-dir", tmp_path / "other"], "--out-dir"),
        (["score", f"{tmp_path}/none*.npz", "--out-dir", tmp_path / "o"], "the pattern matches no file"),
    ]  # fmt: skip
    for argv, msg in cases:
        r = ppp(*argv)
        assert r.exit_code == 1 and msg in r.output and len(_lines(r.output)) == 1, (argv, r.output)
    assert not (tmp_path / "o").exists() and not (d / "preds" / "out").exists()
    assert sorted(p.name for p in (tmp_path / "other").iterdir()) == ["s0.npz"]


@pytest.mark.parametrize(
    "argv,msg",
    [
        ("triangulate {p}/s0.npz --out x.npz --out-dir o", "--out and --out-dir exclude each other"),
        ("triangulate {p}/s0.npz {p}/s1.npz --out x.npz", "2 predictions files: give --out-dir DIR"),
        ("triangulate {p}/*.npz --out x.npz", "a glob pattern stands for several inputs"),
        ("triangulate {p}/s0.npz", "missing option '--out'"),
        ("triangulate {p}/s0.npz --out-dir o --videos", "--videos runs one recording"),
        ("triangulate {p}/s0.npz --out-dir o --fps 0", "--fps"),
        ("triangulate {p}/s0.npz --out-dir o --format xyz", "--format"),
        ("score {p}/s0.npz {p}/s1.npz --gt {p}/s0.npz", "2 poses files: give --out-dir DIR"),
        ("score {p}/*.npz --gt {p}/s0.npz", "a glob pattern stands for several inputs"),
        ("score {p}/s0.npz --out-dir o --json r.json", "--json names one file"),
        ("score {p}/s0.npz --out-dir o --csv r.csv", "--csv names one file"),
        ("score {p}/s0.npz --frames-csv", "--frames-csv is for --out-dir"),
        ("score {p}/s0.npz --out-dir o --R -1", "--R"),
    ],
)
def test_usage_errors(sims, tmp_path, monkeypatch, argv, msg):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, argv.format(p=sims / "preds").split())
    assert r.exit_code == 2, r.output
    (line,) = _lines(r.output)
    assert msg in line, line
    assert list(tmp_path.iterdir()) == []


def test_single_input_with_out_dir_and_formats(sims, tmp_path):
    """One input with --out-dir is a batch of one; --format / --units apply to every output;
    --frames-csv writes the per-frame tables."""
    r = ppp("triangulate", sims / "preds" / "s1.npz", "--out-dir", tmp_path / "t", "--method", "at", "--format", "trc")
    assert r.exit_code == 0, r.output
    assert [p.name for p in (tmp_path / "t").iterdir()] == ["s1.trc"]
    one = tmp_path / "one.trc"
    assert ppp("triangulate", sims / "preds" / "s1.npz", "--out", one, "--method", "at").exit_code == 0
    strip = lambda p: [x for x in p.read_text().splitlines()[1:]]  # noqa: E731 (line 1 names the file)
    assert strip(tmp_path / "t" / "s1.trc") == strip(one)
    r = ppp("triangulate", sims / "preds" / "s1.npz", "--out-dir", tmp_path / "t", "--method", "at")
    assert r.exit_code == 0
    r = ppp("score", tmp_path / "t" / "s1.npz", "--gt", sims / "preds" / "s1.npz", "--out-dir", tmp_path / "r",
            "--frames-csv")  # fmt: skip
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in (tmp_path / "r").iterdir())
    assert names == ["combined.csv", "combined.json", "s1.csv", "s1.json"]
    one_csv = tmp_path / "one.csv"
    r = ppp("score", tmp_path / "t" / "s1.npz", "--gt", sims / "preds" / "s1.npz", "--csv", one_csv)
    assert r.exit_code == 0 and (tmp_path / "r" / "s1.csv").read_text() == one_csv.read_text()


def test_people_files_in_a_batch(data, tmp_path):
    """A people file in a batch is triangulated per person (as one people file with --out is),
    and tracks are scored against a people ground truth (the multi-person combined report)."""
    from ppp_toolkit.io.formats import write_poses
    from ppp_toolkit.simulate import synthetic_walk

    walks = []
    for s in range(2):
        walks.append(tmp_path / f"w{s}.npz")
        write_poses(walks[-1], synthetic_walk(20, seed=s, radius_mm=300.0, subject=f"w{s}"))
    rig = data / "pose2sim-demo" / "calibration.toml"
    (tmp_path / "scenes").mkdir()
    for seed in (1, 2):
        scene = tmp_path / "scenes" / f"scene{seed}.npz"
        r = ppp("simulate", *walks, "--rig", rig, "--seed", seed, "--out", scene)
        assert r.exit_code == 0, r.output
    tri = tmp_path / "tri"
    r = ppp("triangulate", tmp_path / "scenes", "--out-dir", tri)
    assert r.exit_code == 0, r.output
    assert "person track(s)" in r.output
    one = tmp_path / "one.npz"
    assert ppp("triangulate", tmp_path / "scenes" / "scene2.npz", "--out", one).exit_code == 0
    a, b = read_arrays(tri / "scene2.npz"), read_arrays(one)
    np.testing.assert_array_equal(a["joints3d"], b["joints3d"])
    np.testing.assert_array_equal(a["person"], b["person"])
    rep = tmp_path / "rep"
    r = ppp(
        "score", tri / "scene1.npz", tri / "scene2.npz", "--gt", tmp_path / "scenes" / "scene1.npz", "--out-dir", rep
    )
    assert r.exit_code == 0, r.output
    comb = json.loads((rep / "combined.json").read_text())
    assert comb["kind"] == "multi-person"
    assert comb["headline"] == ["n_frames", "recall", "mpjpe", "pcp", "pcp_strict", "id_switches"]
    assert [x["status"] for x in comb["rows"]] == ["ok", "ok"]
