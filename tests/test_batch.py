"""ppp_toolkit.batch: many inputs, one output each; the input and output rules; failures
recorded without stopping the others; results identical to one workflow call per file; the
per-input functions and records picklable (an engine maps them as tasks).  Synthetic data
(seeded walk, ring rig), no real data needed."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from ppp_toolkit import batch
from ppp_toolkit.demo import ring_rig
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.formats import read_poses, write_poses, write_predictions
from ppp_toolkit.io.store import read_arrays
from ppp_toolkit.metrics.params import Params
from ppp_toolkit.metrics.workflow import score_files
from ppp_toolkit.simulate import simulate_predictions, synthetic_walk
from ppp_toolkit.triangulation import TriangulationConfig
from ppp_toolkit.workflows import triangulate_file

AT = TriangulationConfig.from_options(method="at", backend="numpy")


@pytest.fixture(scope="module")
def preds(tmp_path_factory) -> Path:
    """preds/{a,b,c}.npz: 3 seeded simulations (24 frames, 4 ring cameras) of one walk; gt.npz its poses."""
    d = tmp_path_factory.mktemp("batch")
    walk = synthetic_walk(24, seed=3)
    (d / "preds").mkdir()
    for i, name in enumerate("abc"):
        write_predictions(d / "preds" / f"{name}.npz", simulate_predictions(walk, ring_rig(4), "typical", seed=i))
    write_poses(d / "gt.npz", walk)
    return d


def _arrays(path):
    """The arrays of a written file without its provenance (time, command)."""
    a = dict(read_arrays(path))
    a.pop("provenance", None)
    return a


def _same_arrays(x, y):
    a, b = _arrays(x), _arrays(y)
    assert sorted(a) == sorted(b)
    for k in a:
        if k == "meta":  # JSON: the same but for the timings of the run
            ma, mb = json.loads(str(a[k])), json.loads(str(b[k]))
            for m in (ma, mb):
                for t in ("seconds", "fps"):
                    m["summary"].pop(t, None)
            assert ma == mb
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# ----------------------------------------------------------------------------- inputs
def test_expand_files_folders_patterns(preds, tmp_path):
    p = preds / "preds"
    (p / "notes.txt").write_text("not an input")
    paths, folders = batch.expand_inputs([p])
    assert [x.name for x in paths] == ["a.npz", "b.npz", "c.npz"] and folders == [p]
    paths, folders = batch.expand_inputs([str(p / "[bc].npz"), p / "a.npz"])
    assert [x.name for x in paths] == ["b.npz", "c.npz", "a.npz"] and folders == []
    assert [x.name for x in batch.expand_inputs([str(p / "*")])[0]] == ["a.npz", "b.npz", "c.npz"]  # not notes.txt
    with pytest.raises(InputError, match=r"notes\*: the pattern matches no file \(\.npz, \.h5, \.hdf5\) or folder$"):
        batch.expand_inputs([str(p / "notes*")])
    (p / "notes.txt").unlink()
    with pytest.raises(InputError, match=r"^.*nothing/\*\.npz: the pattern matches no file"):
        batch.expand_inputs([str(tmp_path / "nothing" / "*.npz")])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=r"empty: no poses files in this folder \(\.npz, \.h5, \.hdf5\)$"):
        batch.expand_inputs([tmp_path / "empty"])
    with pytest.raises(InputError, match=r"missing\.npz: no such file or folder$"):
        batch.expand_inputs([tmp_path / "missing.npz"])
    with pytest.raises(InputError, match="no inputs given"):
        batch.expand_inputs([])


def test_recording_folders(tmp_path):
    """For triangulate, a folder whose sub-folders hold JSON is one recording (cameras by name);
    a folder of JSON files (one camera) is refused; a folder of recordings points at a pattern."""
    rec = tmp_path / "sessions" / "rec1"
    for cam in ("cam02_json", "cam01_json"):
        (rec / cam).mkdir(parents=True)
        (rec / cam / "f.0000.json").write_text("{}")
    paths, folders = batch.expand_inputs([rec], recordings=True)
    assert paths == [rec] and folders == [rec]
    assert [c.name for c in batch.recording_cameras(rec)] == ["cam01_json", "cam02_json"]
    with pytest.raises(InputError, match="a folder of JSON files is one camera's detections"):
        batch.expand_inputs([rec / "cam01_json"], recordings=True)
    with pytest.raises(InputError, match=r"a folder of recordings: give the pattern '.*sessions/\*'"):
        batch.expand_inputs([tmp_path / "sessions"], recordings=True)
    paths, _ = batch.expand_inputs([str(tmp_path / "sessions" / "*")], recordings=True)
    assert paths == [rec]
    (rec / "x.npz").write_bytes(b"")
    with pytest.raises(InputError, match="holds both predictions files"):
        batch.expand_inputs([rec], recordings=True)
    # without recordings (score) a folder stands for its files only
    assert batch.expand_inputs([rec])[0] == [rec / "x.npz"]


# ----------------------------------------------------------------------------- outputs
def test_plan_rules(preds, tmp_path):
    p = preds / "preds"
    files, folders = batch.expand_inputs([p])
    out, pairs = batch.plan_outputs(files, folders, tmp_path / "o", ".npz")
    assert [o for _, o in pairs] == [tmp_path / "o" / f"{n}.npz" for n in "abc"]
    other = tmp_path / "other"
    other.mkdir()
    (other / "A.npz").write_bytes(b"")
    with pytest.raises(
        InputError, match=r"a\.npz and .*A\.npz: both would write .*a\.npz \(same name 'a', ignoring case\)"
    ):
        batch.plan_outputs([p / "a.npz", other / "A.npz"], [], tmp_path / "o", ".npz")  # without case
    with pytest.raises(InputError, match=r"a\.npz: given twice"):
        batch.plan_outputs([p / "a.npz", p / "." / "a.npz"], [], tmp_path / "o", ".npz")
    with pytest.raises(InputError, match=r"^out_dir .*preds: inside the input folder"):
        batch.plan_outputs(files, folders, p, ".json")
    with pytest.raises(InputError, match=r"^out_dir .*preds/sub: inside the input folder"):
        batch.plan_outputs(files, folders, p / "sub", ".json")
    with pytest.raises(InputError, match=r"^out_dir .*a\.npz is also an input"):
        batch.plan_outputs([p / "a.npz"], [], p, ".npz")  # a pattern's files, the output = the input
    with pytest.raises(InputError, match=r"^out_dir .*gt\.npz: is a file; give a folder$"):
        batch.plan_outputs([p / "a.npz"], [], preds / "gt.npz", ".npz")
    (other / "combined.npz").write_bytes(b"")
    with pytest.raises(InputError, match="would overwrite the combined report"):
        batch.plan_outputs([other / "combined.npz"], [], tmp_path / "o", ".json", reserved=("combined",))
    (tmp_path / "o2" / "a.json").mkdir(parents=True)
    with pytest.raises(InputError, match=r"^out_dir .*a\.json: is a directory"):
        batch.plan_outputs([p / "a.npz"], [], tmp_path / "o2", ".json")


# ----------------------------------------------------------------------------- triangulate
def test_triangulate_many_equals_one_call_per_file(preds, tmp_path):
    out = tmp_path / "tri"
    seen = []
    res = batch.triangulate_many([preds / "preds"], out, AT, on_done=lambda i, n, r: seen.append((i, n, r.name)))
    assert seen == [(0, 3, "a"), (1, 3, "b"), (2, 3, "c")]
    assert not res.failed and [r.name for r in res.results] == ["a", "b", "c"]
    assert sorted(x.name for x in out.iterdir()) == ["a.npz", "b.npz", "c.npz"]
    for n in "abc":
        one = tmp_path / f"one_{n}.npz"
        run = triangulate_file(preds / "preds" / f"{n}.npz", one, AT)
        _same_arrays(out / f"{n}.npz", one)
        r = res.results["abc".index(n)]
        assert r.info["frames"] == 24 and r.info["views"] == 4 and r.info["method"] == "at"
        e = run.result.reproj_error
        assert r.info["mean_reproj_px"] == pytest.approx(float(e[np.isfinite(e)].mean()), rel=1e-12)


def test_triangulate_many_format_and_units(preds, tmp_path):
    res = batch.triangulate_many([preds / "preds" / "a.npz"], tmp_path / "t", AT, fmt="h5", units="m")
    assert res.results[0].output == str(tmp_path / "t" / "a.h5")
    mm = read_poses(batch.triangulate_many([preds / "preds" / "a.npz"], tmp_path / "u", AT).results[0].output)
    np.testing.assert_allclose(read_poses(tmp_path / "t" / "a.h5").joints3d, mm.joints3d, rtol=1e-12)


def test_a_failing_input_does_not_stop_the_others(preds, tmp_path):
    bad = tmp_path / "in"
    bad.mkdir()
    raw = (preds / "preds" / "a.npz").read_bytes()
    (bad / "a.npz").write_bytes(raw)
    (bad / "b_trunc.npz").write_bytes(raw[: len(raw) // 2])
    (bad / "c.npz").write_bytes(raw)
    out = tmp_path / "tri"
    res = batch.triangulate_many([bad], out, AT)
    assert [r.ok for r in res.results] == [True, False, True]
    (f,) = res.failed
    assert f.name == "b_trunc" and f.exit_code == 1 and "\n" not in f.error and f.error.startswith(str(bad))
    assert sorted(x.name for x in out.iterdir()) == ["a.npz", "c.npz"]  # nothing for the failed one
    with pytest.raises(InputError):  # --debug: the first error is raised
        batch.triangulate_many([bad / "b_trunc.npz"], tmp_path / "t2", AT, reraise=True)
    assert not (tmp_path / "t2").exists()


def test_bad_options_fail_before_any_input(preds, tmp_path):
    for kw, msg in (
        ({"fps": 0}, "^fps: "),
        ({"units": "km"}, "^units: "),
        ({"fmt": "xyz"}, "^--format must be one of"),
        ({"smooth": -1}, "^smooth: "),
        ({"smooth_order": 0}, "^smooth_order: "),
        ({"source": "nope"}, "^source: "),
    ):
        with pytest.raises(InputError, match=msg):
            batch.triangulate_many([preds / "preds"], tmp_path / "o", AT, **kw)
    assert not (tmp_path / "o").exists()


def test_per_input_function_and_record_pickle(preds, tmp_path):
    """What a Dask engine needs: a top-level function of picklable (input, output, kwargs) that
    returns a small picklable record."""
    kw = {"config": AT, "prior": None, "fmt": "npz"}
    fn, args = pickle.loads(pickle.dumps((batch.triangulate_one, (preds / "preds" / "a.npz", tmp_path / "a.npz", kw))))
    r = fn(*args)
    assert r.ok and (tmp_path / "a.npz").exists()
    back = pickle.loads(pickle.dumps(r))
    assert back == r and len(pickle.dumps(r)) < 4000
    s = batch.score_one(tmp_path / "a.npz", tmp_path / "a.json", {"gt": preds / "gt.npz", "params": Params()})
    assert (
        s.ok and pickle.loads(pickle.dumps(s)) == s and pickle.loads(pickle.dumps(batch.score_one)) is batch.score_one
    )


# ----------------------------------------------------------------------------- score
def test_score_many_and_the_combined_report(preds, tmp_path):
    tri = tmp_path / "tri"
    batch.triangulate_many([preds / "preds"], tri, AT)
    (tri / "broken.npz").write_bytes(b"not a zip")
    out = tmp_path / "rep"
    params = Params(R=(0.1, 0.2))
    res = batch.score_many([tri], out, gt=preds / "gt.npz", params=params, frames_csv=True)
    assert [r.ok for r in res.results] == [True, True, False, True]  # a, b, broken, c (by name)
    assert sorted(x.name for x in out.iterdir()) == [
        "a.csv", "a.json", "b.csv", "b.json", "c.csv", "c.json", "combined.csv", "combined.json",
    ]  # fmt: skip
    rep = json.loads((out / "combined.json").read_text())
    assert rep["format"] == "ppp-combined-report" and rep["format_version"] == 1 and rep["kind"] == "single-person"
    assert rep["counts"] == {"inputs": 4, "ok": 3, "failed": 1} and rep["failed"] == [str(tri / "broken.npz")]
    one = score_files(tri / "a.npz", gt=preds / "gt.npz", params=params, json_out=tmp_path / "one.json")
    fields = one.report["fields"]
    assert rep["columns"] == ["name", "input", "status", *fields, "pred_sha256", "report", "error"]
    assert rep["headline"] == ["n_frames", "mpjpe", "pa_mpjpe", "ppp@0.1", "ppp@0.2"]
    assert rep["gt"]["sha256"] == one.report["inputs"]["gt"]["sha256"]
    assert rep["params"]["R"] == [0.1, 0.2]
    rows = {r["name"]: r for r in rep["rows"]}
    assert [r["name"] for r in rep["rows"]] == ["a", "b", "broken", "c"]
    per_file = json.loads((out / "a.json").read_text())
    for f in fields:
        assert rows["a"][f] == one.report["overall"][f] == per_file["overall"][f]
    assert rows["a"]["report"] == str(out / "a.json") and rows["a"]["error"] is None
    assert rows["broken"]["status"] == "failed" and rows["broken"]["report"] is None
    assert all(rows["broken"][f] is None for f in fields) and "broken.npz" in rows["broken"]["error"]
    csv = (out / "combined.csv").read_text().splitlines()
    assert csv[0].split(",") == rep["columns"] and len(csv) == 5
    assert csv[3].startswith(f"broken,{tri / 'broken.npz'},failed,")
    # the per-frame table of an input is score_files' --csv
    score_files(tri / "a.npz", gt=preds / "gt.npz", params=params, csv_out=tmp_path / "one.csv")
    assert (out / "a.csv").read_text() == (tmp_path / "one.csv").read_text()


def test_score_many_up_front_errors(preds, tmp_path):
    tri = tmp_path / "tri"
    batch.triangulate_many([preds / "preds" / "a.npz"], tri, AT)
    with pytest.raises(InputError, match=r"^gt .*nope\.npz: no such file$"):
        batch.score_many([tri], tmp_path / "r", gt=tmp_path / "nope.npz")
    with pytest.raises(InputError):  # a bad threshold
        batch.score_many([tri], tmp_path / "r", gt=preds / "gt.npz", params=Params(R=(-1.0,)))
    with pytest.raises(InputError, match=r"^out_dir .*gt\.npz: is a file"):
        batch.score_many([tri], preds / "gt.npz", gt=preds / "gt.npz")
    assert not (tmp_path / "r").exists()


# ----------------------------------------------------------------------------- engines
def test_engines_run_the_inputs_as_tasks(preds, tmp_path):
    """The inputs as engine tasks (one per input): the local engine and a Dask LocalCluster of
    one worker process give the same outputs, records and combined report as the plain loop."""
    from ppp_toolkit.engine import get_engine

    bad = tmp_path / "in"
    bad.mkdir()
    for n in "ab":
        (bad / f"{n}.npz").write_bytes((preds / "preds" / f"{n}.npz").read_bytes())
    (bad / "c_bad.npz").write_bytes(b"broken")
    plain = batch.triangulate_many([bad], tmp_path / "plain", AT)
    runs = {"local": get_engine("local")}
    pytest.importorskip("distributed")
    runs["dask"] = get_engine("dask", workers=1)
    try:
        for name, eng in runs.items():
            seen = []
            res = batch.triangulate_many([bad], tmp_path / name, AT, engine=eng, on_done=lambda i, n, r: seen.append(i))
            assert seen == [0, 1, 2]
            assert [(r.input, r.output.replace(name, "plain"), r.ok, r.error) for r in res.results] == [
                (r.input, r.output, r.ok, r.error) for r in plain.results
            ]
            for n in "ab":
                _same_arrays(tmp_path / name / f"{n}.npz", tmp_path / "plain" / f"{n}.npz")
            assert not (tmp_path / name / "c_bad.npz").exists()
            sc = batch.score_many([tmp_path / name], tmp_path / f"rep_{name}", gt=preds / "gt.npz", engine=eng)
            assert [r.ok for r in sc.results] == [True, True]
            rows = json.loads(sc.combined_json.read_text())["rows"]
            ref = score_files(tmp_path / "plain" / "a.npz", gt=preds / "gt.npz").report["overall"]
            assert all(rows[0][f] == ref[f] for f in ref)
    finally:
        for eng in runs.values():
            eng.close()


def test_streamed_h5_inputs_in_a_batch(preds, tmp_path):
    """An .h5 predictions file written to .h5 is streamed by triangulate_file (issue 16 item 1):
    its record comes from the summary (no per-frame arrays kept) and its output is the single call's."""
    from ppp_toolkit.io.formats import read_predictions

    h5 = tmp_path / "in" / "a.h5"
    h5.parent.mkdir()
    write_predictions(h5, read_predictions(preds / "preds" / "a.npz"))
    res = batch.triangulate_many([h5], tmp_path / "o", AT, fmt="h5", chunk_frames=8)
    (r,) = res.results
    assert r.ok, r.error
    one = triangulate_file(h5, tmp_path / "one.h5", AT, fmt="h5", chunk_frames=8)
    _same_arrays(tmp_path / "o" / "a.h5", tmp_path / "one.h5")
    assert r.info["streamed"] and r.info["frames"] == 24 and r.info["views"] == 4 and r.info["joints"] == 17
    assert r.info["mean_reproj_px"] == pytest.approx(one.result.summary["mean_reproj_px"], rel=1e-12)
