"""Streaming (issue 16 item 1): an .h5 input read, processed and written a frame range at a
time gives exactly (bit for bit) what the in-memory path gives, atomically."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.formats import read_predictions, write_predictions
from ppp_toolkit.io.store import read_arrays
from ppp_toolkit.stream import ChunkedH5Writer, frame_ranges
from ppp_toolkit.triangulation import TriangulationConfig
from ppp_toolkit.workflows import triangulate_file


@pytest.fixture(scope="module")
def preds_h5(data, tmp_path_factory):
    """CMU 03 (4 trials = 4 sequences, 2,522 frames at 30 fps) through the H36M S9 rig, typical noise."""
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app

    d = tmp_path_factory.mktemp("stream")
    runner = CliRunner()
    poses = d / "s03.h5"
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "03"), "--out", str(poses)])
    assert r.exit_code == 0, r.output
    preds = d / "p03.h5"
    rig = data / "cameras" / "h36m-camera-parameters.json"
    r = runner.invoke(app, ["simulate", str(poses), "--rig", str(rig), "--seed", "1", "--out", str(preds)])
    assert r.exit_code == 0, r.output
    return preds


def _same(a_path, b_path):
    """Every array equal (dtype and bits, NaN where NaN), the meta equal but for the timings
    (the temporal stage's too); returns ``(meta, provenance)`` of the second file."""
    A, B = read_arrays(a_path), read_arrays(b_path)
    assert set(A) == set(B)
    for k in A:
        if k in ("meta", "provenance"):
            continue
        assert A[k].dtype == B[k].dtype, k
        assert np.array_equal(A[k], B[k], equal_nan=A[k].dtype.kind == "f"), k
    ma, mb = json.loads(str(A["meta"])), json.loads(str(B["meta"]))
    for m in (ma, mb):
        for k in ("seconds", "fps"):
            m["summary"].pop(k)
        if "temporal" in m["summary"]:
            m["summary"]["temporal"].pop("seconds")
    assert ma == mb
    return ma, json.loads(str(B["provenance"]))


CASES = [
    ("lt", "numba", {}),
    ("at", "numba", {}),
    ("at", "numba", {"robust": True}),
    ("ht", "numba", {}),
    ("ht", "numpy", {}),
    ("ht", "numba", {"adapt": False, "robust": False}),
]


@pytest.mark.parametrize("method,backend,opts", CASES)
def test_streamed_triangulation_is_bit_identical(preds_h5, tmp_path, method, backend, opts):
    cfg = TriangulationConfig.from_options(method=method, backend=backend, chunk_frames=512, block_frames=128, **opts)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = triangulate_file(preds_h5, tmp_path / "a" / "p.h5", cfg, chunk_frames=0)
    seen = []
    b = triangulate_file(preds_h5, tmp_path / "b" / "p.h5", cfg, chunk_frames=600, progress=lambda d, t: seen.append(d))
    assert a.result.stream == {} and a.result.poses is not None
    assert b.result.poses is None and b.result.stream["tasks"] == 3  # 600 -> 1024 frames (a multiple of 512)
    assert b.result.stream["chunk_frames"] == 1024 and seen == [1024, 2048, 2522]
    _, prov = _same(tmp_path / "a" / "p.h5", tmp_path / "b" / "p.h5")
    assert prov["params"]["stream"]["chunk_frames"] == 1024 and prov["params"]["stream"]["engine"]["engine"] == "local"
    sa, sb = dict(a.result.summary), dict(b.result.summary)
    for k in ("seconds", "fps", "seconds_at", "seconds_ht", "threads"):
        sa.pop(k), sb.pop(k)
    assert sa == sb
    assert b.result.stream["gt_mpjpe_mm"] == pytest.approx(
        float(np.nanmean(np.linalg.norm(a.result.poses - a.predictions.joints3d_gt, axis=-1))), rel=1e-9
    )


@pytest.mark.parametrize("suffix,units", [("trc", "m"), ("csv", "mm"), ("csv", "m")])
def test_streamed_text_outputs_are_byte_identical(preds_h5, tmp_path, suffix, units):
    cfg = TriangulationConfig.from_options(method="ht", chunk_frames=512)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    triangulate_file(preds_h5, tmp_path / "a" / f"p.{suffix}", cfg, chunk_frames=0, units=units)
    triangulate_file(preds_h5, tmp_path / "b" / f"p.{suffix}", cfg, chunk_frames=512, units=units)
    assert (tmp_path / "a" / f"p.{suffix}").read_bytes() == (tmp_path / "b" / f"p.{suffix}").read_bytes()


def test_yaw_carried_into_a_chunk_without_hips_or_shoulders(preds_h5, tmp_path):
    """A whole chunk with no hip or shoulder takes the last yaw of the chunk before (as in memory)."""
    p = read_predictions(preds_h5)
    sk = p.skeleton
    kp, conf = p.keypoints2d.copy(), p.confidence.copy()
    torso = [sk.fid(n) for n in ("left_hip", "right_hip", "left_shoulder", "right_shoulder")]
    kp[512:1024, :, torso] = np.nan
    conf[512:1024, :, torso] = 0.0
    p.keypoints2d, p.confidence = kp, conf
    src = tmp_path / "holes.h5"
    write_predictions(src, p)
    cfg = TriangulationConfig.from_options(method="ht", chunk_frames=512, block_frames=128)
    a = triangulate_file(src, tmp_path / "a.h5", cfg, chunk_frames=0)
    b = triangulate_file(src, tmp_path / "b.h5", cfg, chunk_frames=512)
    assert a.result.summary["borrowed_yaw_frames"] >= 512 and b.result.stream["reruns"] == 1
    _same(tmp_path / "a.h5", tmp_path / "b.h5")


def test_bad_chunk_names_the_frames_and_writes_nothing(preds_h5, tmp_path):
    src = tmp_path / "bad.h5"
    import h5py

    write_predictions(src, read_predictions(preds_h5))
    with h5py.File(src, "r+") as f:  # an inf in the last chunk only
        f["keypoints2d"][2100, 0, 3, 0] = np.inf
    out = tmp_path / "out.h5"
    with pytest.raises(InputError, match=r"bad\.h5 \(frames 2048-2521\): key 'keypoints2d': contains infinite"):
        triangulate_file(src, out, TriangulationConfig(method="at", chunk_frames=1024), chunk_frames=1024)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["bad.h5"]


def test_interrupt_leaves_nothing(preds_h5, tmp_path):
    out = tmp_path / "out.h5"

    def stop(done, total):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        triangulate_file(
            preds_h5, out, TriangulationConfig(method="at", chunk_frames=1024), chunk_frames=1024, progress=stop
        )
    assert list(tmp_path.iterdir()) == []


def test_whole_sequence_methods_and_npz_outputs_use_the_in_memory_path(preds_h5, tmp_path):
    r = triangulate_file(preds_h5, tmp_path / "p.npz", TriangulationConfig(method="at"), chunk_frames=512)
    assert r.result.stream == {} and r.result.poses is not None
    # sht streams (tests/test_stream_sht.py) but online (temporal_lag) or with --smooth
    from ppp_toolkit.workflows import stream_eligible

    assert stream_eligible(preds_h5, "h5", TriangulationConfig(method="sht"), 0.0, 512)
    assert not stream_eligible(preds_h5, "h5", TriangulationConfig(method="sht", temporal_lag=5), 0.0, 512)
    assert not stream_eligible(preds_h5, "h5", TriangulationConfig(method="sht"), 3.0, 512)


def test_chunked_writer_is_atomic(tmp_path):
    out = tmp_path / "x.h5"
    with pytest.raises(RuntimeError):
        with ChunkedH5Writer(out) as w:
            w.create("a", (10, 3), np.float64)
            w.write("a", 0, np.ones((5, 3)))
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    with ChunkedH5Writer(out) as w:
        w.create("a", (10, 3), np.float64)
        w.create("s", (10,), np.dtype("<U4"))
        for a, b in frame_ranges(10, 4):
            w.write("a", a, np.arange(a, b)[:, None] * np.ones(3))
            w.write("s", a, np.array([f"f{i}" for i in range(a, b)]))
        w.put("meta", {"k": 1})
    d = read_arrays(out)
    np.testing.assert_array_equal(d["a"][:, 0], np.arange(10.0))
    assert d["s"].tolist() == [f"f{i}" for i in range(10)] and json.loads(str(d["meta"])) == {"k": 1}


@pytest.mark.parametrize(
    "labels,width",
    [
        (["a"] * 5 + ["walk"] * 4, 8),  # the narrowest width: 8 bytes
        (["a"] * 5 + ["seq_long_label_\u00e9"] * 5, 32),  # widened once: 17 bytes of UTF-8 -> 32
        (["\u00e9"] * 3 + [""] * 4, 8),
        (["a"] * 5 + ["x" * 300] * 3, None),  # beyond 256 bytes: variable-length
    ],
)
def test_chunked_writer_strings_have_the_dtype_of_a_whole_array_write(tmp_path, labels, width):
    """Label columns are fixed-width UTF-8 (the next power of two >= the longest value, >= 8),
    variable-length beyond 256 bytes; written a few rows at a time (widened as longer values
    come) they end with the dtype and values of one whole-array write."""
    import h5py

    from ppp_toolkit.io.store import write_arrays

    lab = np.array(labels)
    with ChunkedH5Writer(tmp_path / "c.h5") as w:
        w.create("s", (len(lab),), lab.dtype)
        for a, b in frame_ranges(len(lab), 4):
            w.write("s", a, lab[a:b])
    write_arrays(tmp_path / "d.h5", {"s": lab})
    for name in ("c.h5", "d.h5"):
        with h5py.File(tmp_path / name) as f:
            info = h5py.check_string_dtype(f["s"].dtype)
            assert info.encoding == "utf-8" and info.length == width, name
            assert set(f) == {"s"}  # (no dataset left over from the widening)
        assert read_arrays(tmp_path / name)["s"].tolist() == labels


def test_frame_ranges():
    assert frame_ranges(10, 4) == [(0, 4), (4, 8), (8, 10)]
    assert frame_ranges(10, 3, multiple=4) == [(0, 4), (4, 8), (8, 10)]
    assert frame_ranges(0, 4) == []


def test_balanced_ranges_end_together_on_the_threads():
    from ppp_toolkit.stream import balanced_ranges

    # 200k frames, 32,768-frame tasks on 2 threads, boundaries on 20,480: 6 ranges, not frame_ranges' 5
    r = balanced_ranges(200_000, 32_768, 20_480, 2)
    assert r == [(0, 40960), (40960, 81920), (81920, 122880), (122880, 163840), (163840, 184320), (184320, 200000)]
    assert len(frame_ranges(200_000, 32_768, 20_480)) == 5
    assert balanced_ranges(10, 4, 1, 1) == frame_ranges(10, 4)  # one thread: frame_ranges
    assert balanced_ranges(5, 100, 1, 2) == [(0, 3), (3, 5)]  # shorter than one range: split between the threads
    assert balanced_ranges(3, 1, 4, 2) == [(0, 3)] and balanced_ranges(0, 4, 1, 2) == []
    for n in range(1, 200, 7):
        for chunk, m, k in ((1, 1, 2), (3, 2, 2), (7, 5, 3), (64, 1, 4), (10, 4, 2)):
            r = balanced_ranges(n, chunk, m, k)
            assert r[0][0] == 0 and r[-1][1] == n and all(a < b for a, b in r)
            assert all(r[i][1] == r[i + 1][0] for i in range(len(r) - 1)) and all(a % m == 0 for a, _ in r)
            assert max(b - a for a, b in r) <= max(m, -(-chunk // m) * m)  # never longer than frame_ranges'
            units = -(-n // m)
            assert len(r) == units or len(r) % k == 0  # a multiple of the threads where there are enough pieces
            sizes = [-(-(b - a) // m) for a, b in r]
            assert (
                sizes == sorted(sizes, reverse=True) and sizes[0] - sizes[-1] <= 1
            )  # longer first, as equal as can be


def test_default_chunk_holds_about_as_many_points_whatever_the_views():
    from ppp_toolkit.stream import DEFAULT_CHUNK_FRAMES, MIN_DEFAULT_CHUNK, default_chunk

    assert default_chunk(4 * 17) == DEFAULT_CHUNK_FRAMES == 65536 and default_chunk(2 * 17) == DEFAULT_CHUNK_FRAMES
    assert default_chunk(9 * 17) == 65536 * 68 // 153 == 29127
    assert default_chunk(100 * 133) == MIN_DEFAULT_CHUNK and default_chunk(0) == DEFAULT_CHUNK_FRAMES


def test_local_tasks_share_the_cores_and_the_default_chunk(monkeypatch):
    from ppp_toolkit.stream import DEFAULT_CHUNK_FRAMES, MAX_LOCAL_TASKS
    from ppp_toolkit.triangulation.backends import numba as nb
    from ppp_toolkit.workflows import _local_tasks

    monkeypatch.setattr(nb, "available_cores", lambda: 8)
    cfg = TriangulationConfig(method="ht")
    at_once, threads, chunk = _local_tasks(None, cfg, None)  # 8 cores: 4 tasks of 2 kernel threads
    assert (at_once, threads) == (MAX_LOCAL_TASKS, 8 // MAX_LOCAL_TASKS) and chunk == DEFAULT_CHUNK_FRAMES // at_once
    assert _local_tasks("local", cfg, 5000) == (4, 2, None)  # a given chunk is each task's
    assert _local_tasks(None, TriangulationConfig(method="ht", threads=1), None) == (1, 1, DEFAULT_CHUNK_FRAMES)
    assert _local_tasks(None, TriangulationConfig(method="ht", threads=3), None)[:2] == (3, 1)
    assert _local_tasks("dask", cfg, None) == (1, 0, None)  # a worker runs its own tasks
    assert _local_tasks(None, TriangulationConfig(method="ht", backend="numpy"), None) == (1, 0, None)


def test_run_ahead_keeps_order_and_errors_and_runs_one_task_ahead():
    import threading

    from ppp_toolkit.stream import run_ahead

    started, main = [], threading.get_ident()

    def fn(t):
        started.append((t, threading.get_ident() != main))
        if t == 3:
            raise ValueError("task 3")
        return t * 10

    assert list(run_ahead(fn, [0, 1, 2])) == [0, 10, 20] and all(other for _, other in started)
    assert list(run_ahead(fn, [5])) == [50] and list(run_ahead(fn, [])) == []
    started.clear()
    it = run_ahead(fn, [0, 1, 2, 3, 4])
    got = [next(it), next(it), next(it)]  # 3 is computed (and fails) while 2 is handed out
    assert got == [0, 10, 20]
    with pytest.raises(ValueError, match="task 3"):
        next(it)
    assert [t for t, _ in started] == [0, 1, 2, 3]  # 4 never started
    started.clear()
    it = run_ahead(fn, [0, 1, 2, 4])
    assert next(it) == 0
    it.close()  # the caller stops: at most the task in flight (1) ran, not 2
    assert [t for t, _ in started] in ([0], [0, 1])
    made = []

    def lazy():
        for t in range(10):
            made.append(t)
            yield t

    it = run_ahead(lambda t: t, lazy(), 2)
    assert next(it) == 0 and len(made) <= 4  # two at once and the next one: the tasks are made as threads free up
    assert list(it) == list(range(1, 10))


def test_run_ahead_meanwhile_runs_on_the_callers_thread_while_the_first_tasks_run():
    """``meanwhile`` runs once, on the caller's thread, after the first tasks started and before
    their results are awaited (with one task: before it); its error stops the run."""
    import threading

    from ppp_toolkit.stream import run_ahead

    main, log = threading.get_ident(), []
    gate = threading.Event()

    def fn(t):
        log.append(("task", t))
        if t == 0:
            assert gate.wait(10)  # the first task finishes only once meanwhile has run
        return t

    def meanwhile():
        log.append(("meanwhile", threading.get_ident() == main))
        gate.set()

    assert list(run_ahead(fn, [0, 1, 2], 2, meanwhile)) == [0, 1, 2]
    assert log.count(("meanwhile", True)) == 1  # (and before result 0 was awaited: else the gate times out)
    log.clear()
    assert list(run_ahead(lambda t: log.append(("task", t)) or t, [7], 2, meanwhile)) == [7]
    assert log == [("meanwhile", True), ("task", 7)]

    def fails():
        raise ValueError("meanwhile failed")

    with pytest.raises(ValueError, match="meanwhile failed"):
        list(run_ahead(lambda t: t, [0, 1, 2, 3], 1, fails))


def test_score_reads_only_the_ground_truth_of_a_predictions_file(preds_h5, poses_h5, tmp_path):
    """A predictions file as ground truth: its joints3d_gt is read, its 2D keys are not (an inf in
    its confidences does not stop the score, in memory or streamed); without joints3d_gt, one error."""
    import h5py

    from ppp_toolkit.metrics.workflow import score_files

    gt = tmp_path / "gt.h5"
    write_predictions(gt, read_predictions(preds_h5))
    with h5py.File(gt, "r+") as f:
        f["confidence"][5, 0, 0] = np.inf
    good = score_files(poses_h5, gt=preds_h5, chunk_frames=0).report
    assert good["overall"]["mpjpe"] > 0
    for chunk in (0, 700):
        assert score_files(poses_h5, gt=gt, chunk_frames=chunk).report["overall"] == good["overall"]
    with h5py.File(gt, "r+") as f:
        del f["joints3d_gt"]
    for chunk in (0, 700):
        with pytest.raises(InputError, match=r"gt\.h5: a predictions file without key 'joints3d_gt'"):
            score_files(poses_h5, gt=gt, chunk_frames=chunk)


# ---------------------------------------------------------------------- score
@pytest.fixture(scope="module")
def poses_h5(preds_h5, tmp_path_factory):
    out = tmp_path_factory.mktemp("stream_score") / "p3.h5"
    triangulate_file(preds_h5, out, TriangulationConfig(method="at"), chunk_frames=0)
    return out


def _score_pair(tmp_path, pred, chunk=700, **kw):
    from ppp_toolkit.metrics.workflow import score_files

    a = score_files(pred, json_out=tmp_path / "a.json", csv_out=tmp_path / "a.csv", chunk_frames=0, **kw)
    b = score_files(pred, json_out=tmp_path / "b.json", csv_out=tmp_path / "b.csv", chunk_frames=chunk, **kw)
    ja, jb = (json.loads((tmp_path / f"{n}.json").read_text()) for n in "ab")
    ja.pop("time"), jb.pop("time")
    sa, sb = ja.pop("stream"), jb.pop("stream")  # how each ran: in memory / streamed
    assert sa["chunk_frames"] == 0 and sa["tasks"] == 1  # a: read whole; b: streamed (or its in-memory fallback)
    assert sb["chunk_frames"] == b.stream.get("chunk_frames", 0) and sb["tasks"] == b.stream.get("tasks", 1)
    return a, b, ja, jb


@pytest.mark.parametrize("by", ["action", "sequence"])
@pytest.mark.parametrize("inputs", ["gt_predictions", "gt_and_2d", "no_gt_self_by_sequence"])
def test_streamed_score_is_bit_identical(preds_h5, poses_h5, tmp_path, by, inputs):
    from ppp_toolkit.metrics.params import Params

    kw: dict = {"gt": preds_h5}
    if inputs == "gt_and_2d":
        kw["preds2d"] = preds_h5
    if inputs == "no_gt_self_by_sequence":
        kw = {}
    params = Params(by=by, self_reference_by="sequence")
    a, b, ja, jb = _score_pair(tmp_path, poses_h5, params=params, **kw)
    assert a.stream == {} and b.frames is None and b.stream["tasks"] == 3  # 4 sequences, ~700 frames a task
    assert ja == jb
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


@pytest.mark.parametrize("with_gt", [True, False])
def test_streamed_score_of_unlabelled_files(preds_h5, poses_h5, tmp_path, with_gt):
    """Files without subject / action labels are one sequence: the streamed score labels it as
    evaluate() does (it used to fail: 'IndexError: list assignment index out of range') and
    equals the in-memory score."""
    import shutil

    import h5py

    pred, gt = tmp_path / "p.h5", tmp_path / "g.h5"
    shutil.copy(poses_h5, pred)
    shutil.copy(preds_h5, gt)
    for f in (pred, gt):
        with h5py.File(f, "r+") as h:
            del h["subject"], h["action"]
    from ppp_toolkit.metrics.params import Params

    kw = {"gt": gt} if with_gt else {"params": Params(self_reference_by="sequence")}  # (both streamable)
    a, b, ja, jb = _score_pair(tmp_path, pred, **kw)
    assert b.stream["tasks"] == 1 and ja == jb
    assert [r["group"] for r in ja["groups"]["rows"]][0] == "all"
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()


def test_streamed_score_unsorted_sequences_and_interleaved_fallback(preds_h5, poses_h5, tmp_path):
    """Sequences stored in reverse label order stream (same report); interleaved ones are scored in memory."""
    from ppp_toolkit.io.formats import read_poses, write_poses

    P, G = read_poses(poses_h5), read_predictions(preds_h5)
    F = P.n_frames
    lab = np.char.add(P.subject, P.action)
    starts = [0, *(np.flatnonzero(lab[1:] != lab[:-1]) + 1).tolist(), F]
    orders = {
        "rev": np.concatenate([np.arange(a, b) for a, b in zip(starts[:-1], starts[1:])][::-1]),  # last trial first
        "mix": np.argsort(np.arange(F) % 7, kind="stable"),  # every 7th frame: the trials interleaved
    }
    for name, idx in orders.items():
        write_poses(tmp_path / f"{name}_p.h5", P.select(idx))
        write_poses(tmp_path / f"{name}_g.h5", G.gt_poses().select(idx))
        a, b, ja, jb = _score_pair(tmp_path, tmp_path / f"{name}_p.h5", gt=tmp_path / f"{name}_g.h5")
        assert ja == jb
        assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
        assert (b.stream != {}) == (name == "rev")


def test_streamed_score_no_ground_truth_frame_is_one_error(preds_h5, poses_h5, tmp_path):
    from ppp_toolkit.errors import DataError
    from ppp_toolkit.io.formats import read_poses, write_poses
    from ppp_toolkit.metrics.workflow import score_files

    g = read_poses(poses_h5)
    g.joints3d = np.full_like(g.joints3d, np.nan)
    write_poses(tmp_path / "g.h5", g)
    with pytest.raises(DataError, match=r"0 of 2522 frames have ground truth"):
        score_files(
            poses_h5, gt=tmp_path / "g.h5", json_out=tmp_path / "r.json", csv_out=tmp_path / "r.csv", chunk_frames=700
        )
    assert sorted(x.name for x in tmp_path.iterdir()) == ["g.h5"]


# ---------------------------------------------------------------------- simulate
@pytest.fixture(scope="module")
def tiled_poses(preds_h5, tmp_path_factory):
    """CMU 03 (the ground truth of ``preds_h5``) tiled 4 times, each tile its own subjects: 10,088 frames."""
    from ppp_toolkit.io.formats import write_poses
    from ppp_toolkit.types import Poses

    g = read_predictions(preds_h5)
    k = 4
    subj = np.concatenate([np.char.add(g.subject, f"_{i}") for i in range(k)])
    p = Poses(np.concatenate([g.joints3d_gt] * k), g.skeleton, g.fps, subj, np.concatenate([g.action] * k),
              np.concatenate([g.frame_index] * k))  # fmt: skip
    out = tmp_path_factory.mktemp("tiled") / "s03x4.h5"
    write_poses(out, p)
    return out


@pytest.mark.parametrize(
    "opts", [[], ["--convention", "openpose", "--noise", "hard", "--seed", "7"], ["--stride", "3"]]
)
def test_streamed_simulate_is_bit_identical(data, tiled_poses, tmp_path, opts):
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app

    rig = data / "cameras" / "h36m-camera-parameters.json"
    runner = CliRunner()
    for name, chunk in (("m", "0"), ("s", "5000")):  # 5000 -> 8192 frames: 2 ranges
        r = runner.invoke(app, ["simulate", str(tiled_poses), "--rig", str(rig), "--out", str(tmp_path / f"{name}.h5"),
                                "--chunk-frames", chunk, *opts])  # fmt: skip
        assert r.exit_code == 0, r.output
        assert ("frames/s (" in r.output) == (name == "s")  # the streamed summary has a speed row
    A, B = read_arrays(tmp_path / "m.h5"), read_arrays(tmp_path / "s.h5")
    assert set(A) == set(B)
    for k in A:
        if k != "provenance":
            assert A[k].dtype == B[k].dtype and np.array_equal(A[k], B[k], equal_nan=A[k].dtype.kind == "f"), k
    pa, pb = (json.loads(str(X["provenance"])) for X in (A, B))
    assert pb["params"].pop("stream")["chunk_frames"] == min(8192, len(A["keypoints2d"]))
    assert pa["params"] == pb["params"] and pa["seed"] == pb["seed"]


def test_streamed_simulate_all_nan_is_one_error(data, tiled_poses, tmp_path):
    from ppp_toolkit.io.calibration import read_rig
    from ppp_toolkit.io.formats import read_poses, write_poses
    from ppp_toolkit.workflows import simulate_file

    p = read_poses(tiled_poses)
    p.joints3d = np.full_like(p.joints3d, np.nan)
    write_poses(tmp_path / "nan.h5", p)
    rig = read_rig(data / "cameras" / "h36m-camera-parameters.json", "S9")
    with pytest.raises(InputError, match="all 10088 frames are NaN"):
        simulate_file(tmp_path / "nan.h5", rig, tmp_path / "o.h5", chunk_frames=4096)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["nan.h5"]


@pytest.mark.parametrize("max_runs", [1_000_000, 0])
def test_first_pass_sample_from_the_label_runs_or_a_second_pass(tmp_path, monkeypatch, max_runs):
    """The frames the streamed first pass reads = calibrate.sample_frames over the whole file
    (contiguous trials and interleaved labels; from the runs of pass 1, or by a second pass)."""
    from ppp_toolkit import workflows
    from ppp_toolkit.sequences import sequence_ids
    from ppp_toolkit.stream import FrameSource
    from ppp_toolkit.triangulation.calibrate import sample_frames

    monkeypatch.setattr(workflows, "MAX_LABEL_RUNS", max_runs)
    rng = np.random.default_rng(0)
    for trial in range(4):
        if trial % 2:
            lab = np.repeat(rng.choice(["a", "b", "c", "d"], size=20), rng.integers(1, 400, 20))
        else:
            lab = rng.choice(["a", "b", "c"], size=int(rng.integers(1, 3000)))
        F = len(lab)
        p = tmp_path / f"x{trial}.h5"
        with ChunkedH5Writer(p) as w:
            w.create("keypoints2d", (F, 2, 1, 2), np.float64)
            w.create("subject", (F,), np.dtype("<U4"))
            w.write("subject", 0, lab)
        labels, counts, sub, ids = workflows._sequence_counts(FrameSource(p, "predictions"), 700)
        sid, names = sequence_ids(lab, None, F)
        ref = sample_frames(sid)
        assert labels == names and counts.tolist() == np.bincount(sid).tolist()
        np.testing.assert_array_equal(sub, ref)
        np.testing.assert_array_equal(ids, sid[ref])


def test_empty_predictions_file_gets_the_in_memory_message(preds_h5, tmp_path):
    """A 0-frame .h5 goes the in-memory way: the same one-line error as before, nothing written."""
    import h5py

    from ppp_toolkit.errors import PPPError

    src = tmp_path / "empty.h5"
    d = read_arrays(preds_h5)
    with h5py.File(src, "w") as f:
        for k, v in d.items():
            if v.ndim and v.shape[0] == 2522:
                v = v[:0]
            f.create_dataset(k, data=np.char.encode(v, "utf-8") if v.dtype.kind == "U" else v)
    msgs = []
    for chunk in (0, 1024):
        with pytest.raises(PPPError) as e:
            triangulate_file(src, tmp_path / f"o{chunk}.h5", TriangulationConfig(method="at"), chunk_frames=chunk)
        msgs.append(str(e.value))
    assert msgs[0] == msgs[1]
    assert sorted(x.name for x in tmp_path.iterdir()) == ["empty.h5"]


@pytest.mark.parametrize("method,suffix", [("at", "h5"), ("ht", "h5"), ("ht", "trc")])
def test_streamed_smooth_is_bit_identical(data, tiled_poses, tmp_path, method, suffix):
    """--smooth streamed: each sequence smoothed whole, the errors recomputed in 8,192-frame blocks
    (10,088 frames, 16 sequences: blocks straddle sequences) == in memory."""
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app

    preds = tmp_path / "p.h5"
    rig = data / "cameras" / "h36m-camera-parameters.json"
    r = CliRunner().invoke(app, ["simulate", str(tiled_poses), "--rig", str(rig), "--seed", "3", "--out", str(preds)])
    assert r.exit_code == 0, r.output
    cfg = TriangulationConfig.from_options(method=method, chunk_frames=512, block_frames=128)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = triangulate_file(preds, tmp_path / "a" / f"s.{suffix}", cfg, chunk_frames=0, smooth=6.0)
    b = triangulate_file(preds, tmp_path / "b" / f"s.{suffix}", cfg, chunk_frames=600, smooth=6.0)
    assert b.result.stream["tasks"] == 10 and a.smooth == b.smooth and b.smooth["sequences"] == 16
    if suffix == "trc":
        assert (tmp_path / "a" / "s.trc").read_bytes() == (tmp_path / "b" / "s.trc").read_bytes()
        return
    _, prov = _same(tmp_path / "a" / "s.h5", tmp_path / "b" / "s.h5")
    assert prov["params"]["smooth"] == a.smooth
    assert b.result.stream["gt_mpjpe_mm"] == pytest.approx(
        float(np.nanmean(np.linalg.norm(a.result.poses - a.predictions.joints3d_gt, axis=-1))), rel=1e-9
    )


def test_an_engine_made_from_a_name_is_closed_a_given_one_is_not(preds_h5, tmp_path, monkeypatch):
    """The streamed triangulate and score make their engine when given a name, and close it at
    the end, also on an error (a Dask cluster would otherwise outlive the call); an Engine the
    caller hands in stays open for the caller."""
    from ppp_toolkit import engine as E
    from ppp_toolkit.metrics.workflow import score_files

    made = []

    class Spy(E.LocalEngine):
        closed = 0

        def close(self):
            self.closed += 1

    real = E.get_engine

    def spy_get_engine(name="local", scheduler=None, workers=None):
        real(name, scheduler, workers)  # the usual checks
        made.append(Spy())
        return made[-1]

    monkeypatch.setattr(E, "get_engine", spy_get_engine)
    cfg = TriangulationConfig(method="at", chunk_frames=1024)
    triangulate_file([preds_h5], tmp_path / "a.h5", cfg, chunk_frames=700, engine="local")
    score_files(tmp_path / "a.h5", gt=preds_h5, json_out=tmp_path / "a.json", chunk_frames=700, engine="local")
    assert len(made) == 2 and all(e.closed == 1 for e in made)
    import ppp_toolkit.metrics.workflow as W

    def broken(task):
        raise InputError("a task failed")

    with monkeypatch.context() as m:  # an error inside the run: closed all the same
        m.setattr(W, "score_chunk", broken)
        with pytest.raises(InputError, match="a task failed"):
            score_files(tmp_path / "a.h5", gt=preds_h5, json_out=tmp_path / "c.json", chunk_frames=700, engine="local")
    assert len(made) == 3 and made[-1].closed == 1 and not (tmp_path / "c.json").exists()
    mine = Spy()
    triangulate_file([preds_h5], tmp_path / "b.h5", cfg, chunk_frames=700, engine=mine)
    score_files(tmp_path / "b.h5", gt=preds_h5, json_out=tmp_path / "b.json", chunk_frames=700, engine=mine)
    assert mine.closed == 0 and len(made) == 3


def test_first_pass_in_blocks_is_the_first_pass_at_once(preds_h5, monkeypatch):
    """The first pass solves its sampled frames a block at a time (bounded memory whatever the
    number of sequences): the robust scale, the median squared confidence and which joints are
    usable are those of solving all the frames at once, and every joint agrees to 1e-9 mm (the
    stacked solves round differently by batch size: ~1e-12 here).  The in-memory and streamed
    paths both solve in these blocks, so they stay identical to each other."""
    from ppp_toolkit.triangulation import pipeline

    p = read_predictions(preds_h5)
    sub = np.arange(0, len(p.keypoints2d), 3)
    samples = pipeline.SampledFrames.of_arrays(p.keypoints2d, p.confidence, sub)
    args = (samples, p.rig, 2, "isotropic", True, True, 0.01, "cauchy", 3, "angle")
    monkeypatch.setattr(pipeline, "FIRST_PASS_BLOCK", 10**9)
    whole = pipeline._first_pass_sample(*args)
    monkeypatch.setattr(pipeline, "FIRST_PASS_BLOCK", 97)  # 841 frames: 9 blocks, the last short
    blocks = pipeline._first_pass_sample(*args)
    assert whole["scale_info"]["points"] > 0 and whole["scale"] == blocks["scale"]
    assert whole["scale_info"] == blocks["scale_info"] and whole["c2_median"] == blocks["c2_median"]
    assert np.isfinite(whole["X"]).mean() > 0.9 and np.array_equal(np.isnan(whole["X"]), np.isnan(blocks["X"]))
    np.testing.assert_allclose(blocks["X"], whole["X"], rtol=0, atol=1e-9)
    assert np.array_equal(whole["usable"], blocks["usable"])


def test_streamed_first_pass_reads_one_block_of_sampled_frames_at_a_time(preds_h5, tmp_path, monkeypatch):
    """The streamed first pass reads its sampled frames (512 a sequence: their number grows with
    the sequences, not the frames) FIRST_PASS_BLOCK at a time, and its robust scale, median
    confidence and output are those of the in-memory path, bit for bit, with the medians taken
    from temporary files (spill.COLLECT_MAX small)."""
    from ppp_toolkit import spill
    from ppp_toolkit.triangulation import pipeline

    cfg = TriangulationConfig.from_options(method="ht")
    triangulate_file([preds_h5], tmp_path / "mem.npz", cfg)
    monkeypatch.setattr(pipeline, "FIRST_PASS_BLOCK", 300)
    monkeypatch.setattr(spill, "COLLECT_MAX", 1000)
    seen = []
    real = pipeline.SampledFrames.of_reader

    def spy(read, sub, V, J, rig):
        return real(lambda sel: seen.append(len(sel)) or read(sel), sub, V, J, rig)

    monkeypatch.setattr(pipeline.SampledFrames, "of_reader", staticmethod(spy))
    triangulate_file([preds_h5], tmp_path / "s.h5", cfg, chunk_frames=700)
    assert max(seen) <= 300 and len(seen) >= 8 and len(seen) % 2 == 0  # its blocks, twice (scale, then solve)
    monkeypatch.setattr(pipeline, "FIRST_PASS_BLOCK", 8192)
    triangulate_file([preds_h5], tmp_path / "whole.h5", cfg, chunk_frames=700)
    _same(tmp_path / "whole.h5", tmp_path / "s.h5")  # arrays bit for bit, the meta (robust scale...) equal
    _same(tmp_path / "mem.npz", tmp_path / "s.h5")


def test_heap_is_trimmed_only_past_the_free_memory_kept(monkeypatch):
    """release_freed_memory hands the heap back (malloc_trim) only once more than `keep` bytes
    of it are free; keep=0 trims every time."""
    import sys

    import ppp_toolkit.stream as st

    if not sys.platform.startswith("linux"):
        pytest.skip("glibc only")
    trims = []

    class Libc:
        def malloc_trim(self, pad):
            trims.append(pad)

    monkeypatch.setattr("ctypes.CDLL", lambda name: Libc())
    free = {"n": 100 << 20}
    monkeypatch.setattr(st, "_heap_free_bytes", lambda libc: free["n"])
    st.release_freed_memory(keep=256 << 20)
    assert trims == []
    free["n"] = 300 << 20
    st.release_freed_memory(keep=256 << 20)
    assert trims == [0]
    free["n"] = 0
    st.release_freed_memory(keep=0)
    assert trims == [0, 0]


def test_task_source_is_made_once_per_file_and_again_when_it_changes(tmp_path):
    import os

    from ppp_toolkit.io.store import write_arrays
    from ppp_toolkit.stream import task_source

    path = tmp_path / "p.h5"
    write_arrays(path, {"joints3d": np.zeros((10, 1, 3)), "subject": np.array(["a"] * 10)})
    a = task_source(path, "poses")
    assert task_source(path, "poses") is a and a.n_frames == 10
    assert task_source(path, "poses", ("subject",)) is not a  # another kind of read: its own
    write_arrays(path, {"joints3d": np.zeros((12, 1, 3))})  # replaced (a new inode, size)
    os.utime(path, ns=(0, 0))
    b = task_source(path, "poses")
    assert b is not a and b.n_frames == 12
