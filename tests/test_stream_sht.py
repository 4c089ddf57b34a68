"""``--method sht`` streamed (issue 16 item 1): per-frame HT streamed as for ``ht``, then the
temporal stage in tasks of whole sequences (runs of the toolkit's one sequence rule), a sequence
longer than a task solved on its own (held whole, or window by window from the file): the file
written is the in-memory path's, bit for bit.  Plus the two cheaper steps of ``stream_chunk``."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ppp_toolkit.io.formats import read_predictions, write_predictions
from ppp_toolkit.sequences import split_runs
from ppp_toolkit.triangulation import TriangulationConfig
from ppp_toolkit.triangulation import pipeline as pl
from ppp_toolkit.triangulation import spatiotemporal as st
from ppp_toolkit.workflows import triangulate_file
from tests.test_stream import _same as _same_files


@pytest.fixture(scope="module")
def p03(data, tmp_path_factory):
    """CMU 03 (4 trials, 2,522 frames at 30 fps) through the H36M S9 rig, typical noise."""
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app

    d = tmp_path_factory.mktemp("sht_stream")
    runner = CliRunner()
    r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "03"), "--out", str(d / "s03.h5")])
    assert r.exit_code == 0, r.output
    rig = data / "cameras" / "h36m-camera-parameters.json"
    r = runner.invoke(app, ["simulate", str(d / "s03.h5"), "--rig", str(rig), "--seed", "1", "--out", str(d / "p.h5")])
    assert r.exit_code == 0, r.output
    return read_predictions(d / "p.h5")


def _with_gaps(p):
    """Frames without any detection inside a sequence (bridged) and at a sequence's start (NaN)."""
    kp, conf = p.keypoints2d.copy(), p.confidence.copy()
    for a, b in ((400, 405), (1520, 1523), (108, 111)):
        kp[a:b] = np.nan
        conf[a:b] = 0.0
    return replace(p, keypoints2d=kp, confidence=conf)


@pytest.fixture(scope="module")
def many_short(p03, tmp_path_factory):
    """Many short sequences: the 4 trials, each cut by ``frame_index`` jumps every 150 frames
    (same labels: the runs come from the jumps, as in a tiled file), with gaps."""
    fi = p03.frame_index.astype(np.int64) + 10**6 * (np.arange(len(p03.frame_index)) // 150)
    out = tmp_path_factory.mktemp("sht_short") / "p.h5"
    write_predictions(out, replace(_with_gaps(p03), frame_index=fi))
    return out


@pytest.fixture(scope="module")
def one_long(p03, tmp_path_factory):
    """One sequence of 2,522 frames (one label, contiguous frame_index), with gaps."""
    F = len(p03.keypoints2d)
    q = replace(_with_gaps(p03), subject=np.full(F, "S"), action=np.full(F, "A"), frame_index=np.arange(F))
    out = tmp_path_factory.mktemp("sht_long") / "p.h5"
    write_predictions(out, q)
    return out


def _same(a_path, b_path):
    """:func:`tests.test_stream._same` for an sht output: its summary has the temporal stage's."""
    meta, prov = _same_files(a_path, b_path)
    assert "temporal" in meta["summary"]
    return meta, prov


def _pair(src, tmp_path, chunk, **opts):
    cfg = TriangulationConfig.from_options(method="sht", chunk_frames=512, block_frames=128, **opts)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = triangulate_file(src, tmp_path / "a" / "s.h5", cfg, chunk_frames=0)
    seen: list = []
    b = triangulate_file(src, tmp_path / "b" / "s.h5", cfg, chunk_frames=chunk, progress=lambda d, t: seen.append(d))
    assert a.result.stream == {} and b.result.poses is None and b.result.stream["tasks"] >= 2
    meta, prov = _same(tmp_path / "a" / "s.h5", tmp_path / "b" / "s.h5")
    sa, sb = dict(a.result.summary), dict(b.result.summary)
    for s in (sa, sb):
        for k in ("seconds", "fps", "seconds_at", "seconds_ht", "threads"):
            s.pop(k)
        s["temporal"] = {k: v for k, v in s["temporal"].items() if k != "seconds"}
    assert sa == sb
    assert prov["params"]["temporal"] == a.result.params["temporal"]
    assert b.result.stream["gt_mpjpe_mm"] == pytest.approx(
        float(np.nanmean(np.linalg.norm(a.result.poses - a.predictions.joints3d_gt, axis=-1))), rel=1e-9
    )
    assert seen[-1] == len(a.result.poses)
    return a, b, meta


@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_streamed_sht_many_short_sequences_is_bit_identical(many_short, tmp_path, backend):
    """(a) 20 runs of <= 150 frames (the 4 trials cut at every 150th frame) in tasks of <= 400
    frames (several runs a task), whose bounds fall inside the per-frame stage's 1,024-frame
    chunks; gaps bridged, a NaN start kept."""
    a, b, meta = _pair(many_short, tmp_path, 400, backend=backend)
    tp = a.result.summary["temporal"]
    assert tp["sequences"] == 20 and tp["bridged_frames"] == 8
    assert np.isnan(a.result.poses[108:111]).all() and a.result.filled[400:405].all()


def test_streamed_sht_one_sequence_longer_than_the_chunk(one_long, tmp_path):
    """(b) one 2,522-frame sequence, tasks of 600 frames: the run is one task, held whole
    (<= PLANES_CACHE_FRAMES frames), written 600 frames at a time."""
    a, b, _ = _pair(one_long, tmp_path, 600, temporal_window=512, temporal_overlap=48)
    tp = a.result.summary["temporal"]
    # 3 rounds of ceil(2522 / (512 - 2 * 48)) windows; the frames 108-110 are inside the sequence now: bridged
    assert tp["sequences"] == 1 and tp["windows"] == 3 * 7 and tp["bridged_frames"] == 11


def test_streamed_sht_long_sequence_solved_window_by_window_from_the_file(one_long, tmp_path, monkeypatch):
    """(b) beyond PLANES_CACHE_FRAMES (here lowered to 1,000, for both paths) the run's detections are read
    from the file a window (and the d̄ sample) at a time: the same windows, the same bits."""
    monkeypatch.setattr(st, "PLANES_CACHE_FRAMES", 1000)
    reads: list = []
    orig = pl._temporal_inputs

    def counted(preds, sp, what):
        reads.append((len(preds.keypoints2d), what))
        return orig(preds, sp, what)

    monkeypatch.setattr(pl, "_temporal_inputs", counted)
    a, b, _ = _pair(one_long, tmp_path, 600, temporal_window=256, temporal_overlap=32)
    assert a.result.summary["temporal"]["windows"] == 3 * 14
    windows = [n for n, w in reads if n <= 256 + 32]
    assert len(windows) >= 3 * 14 and any("sampled" in w for _, w in reads)  # the windows, d̄'s sample
    assert max(n for n, w in reads if "sampled" not in w) <= 600  # the run itself is never read whole


@pytest.mark.parametrize("block", [1, 7, 100, 5000])
def test_temporal_runs_are_split_runs(block):
    """The runs found a block at a time == split_runs over the whole file (labels + frame_index jumps)."""
    rng = np.random.default_rng(block)
    F = 3000
    lab = np.repeat(np.array([b"a/1", b"b/1", b"a/1", b"c/2"]), [700, 5, 1500, 795])
    fi = np.arange(F) * 2
    fi[rng.choice(F, 40, replace=False)] += rng.integers(-50, 50, 40)
    ids = np.unique(lab, return_inverse=True)[1]
    want = split_runs(F, ids, fi)
    blocks = [(a, min(F, a + block), lab[a : a + block], fi[a : a + block]) for a in range(0, F, block)]
    assert pl.temporal_runs(iter(blocks)) == want
    no_fi = [(a, b, x, None) for a, b, x, _ in blocks]
    assert pl.temporal_runs(iter(no_fi)) == split_runs(F, ids, None)
    tasks = pl.temporal_tasks(want, 600)
    assert [r for t in tasks for r in t[3]] == want
    for kind, a, b, rr in tasks:
        assert (a, b) == (rr[0][0], rr[-1][1])
        assert (kind == "long") == (b - a > 600) and (kind == "runs" or len(rr) == 1)


def _drop_far_reference(kp, conf, rig):
    """The loop over cameras _drop_far_outside had (the reference for its one-pass version)."""
    far = np.zeros(kp.shape[:3], bool)
    with np.errstate(invalid="ignore"):
        for v, cam in enumerate(rig.cameras):
            u, w = kp[:, v, :, 0], kp[:, v, :, 1]
            W, H = cam.image_size
            if np.isfinite(W) and np.isfinite(H):
                m = pl.FAR_OUTSIDE_IMAGE_SIZES
                far[:, v] = (u < -m * W) | (u > (m + 1) * W) | (w < -m * H) | (w > (m + 1) * H)
            else:
                far[:, v] = (np.abs(u) > pl.FAR_PIXELS_UNKNOWN_SIZE) | (np.abs(w) > pl.FAR_PIXELS_UNKNOWN_SIZE)
    kp = kp.copy()
    kp[far] = np.nan
    return kp, np.where(far, 0.0, conf), int(far.sum())


def test_drop_far_outside_and_gt_error_match_their_references():
    class Cam:
        def __init__(self, size):
            self.image_size = size

    class Rig:
        cameras = [Cam((1000.0, 1000.0)), Cam((np.nan, np.nan)), Cam((1002.0, 998.0))]

    rng = np.random.default_rng(0)
    kp = rng.uniform(-12000, 13000, (500, 3, 17, 2))
    kp[rng.random((500, 3, 17)) < 0.05] = np.nan
    kp[3, 1, 2, 1] = -2e6
    kp[4, 1, 5, 0] = 1e6  # exactly the bound: kept
    conf = rng.random((500, 3, 17))
    got, want = pl._drop_far_outside(kp, conf, Rig()), _drop_far_reference(kp, conf, Rig())
    assert got[2] == want[2] > 0 and np.isnan(got[0][3, 1, 2]).all() and np.isfinite(got[0][4, 1, 5]).all()
    assert np.array_equal(got[0], want[0], equal_nan=True) and np.array_equal(got[1], want[1])
    inside = np.clip(kp, 0, 900)
    same = pl._drop_far_outside(inside, conf, Rig())
    assert same[0] is inside and same[1] is conf and same[2] == 0
    wide = inside.copy()
    wide[:, 1] = 5e5  # beyond the other cameras' bounds, within this one's (no image size): none far
    same = pl._drop_far_outside(wide, conf, Rig())
    assert same[0] is wide and same[2] == 0 == _drop_far_reference(wide, conf, Rig())[2]
    P = rng.normal(0, 1000, (300, 17, 3))
    G = P + rng.normal(0, 30, P.shape)
    P[rng.random((300, 17)) < 0.1] = np.nan
    d = np.linalg.norm(P - G, axis=-1)
    ok = np.isfinite(d)
    assert pl._gt_error_sum(P, G) == (float(d[ok].sum()), float(ok.sum()))


def test_streamed_sht_interrupted_leaves_nothing(many_short, tmp_path):
    """Ctrl-C in the temporal stage: no output, no temporary folder."""
    cfg = TriangulationConfig.from_options(method="sht", chunk_frames=512)
    calls: list = []

    def progress(done, total):
        calls.append(done)
        if len(calls) == 4:  # the per-frame stage reports 3 chunks; this is the temporal stage's first task
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        triangulate_file(many_short, tmp_path / "s.h5", cfg, chunk_frames=1024, progress=progress)
    assert list(tmp_path.iterdir()) == []


def test_cli_streams_sht_and_prints_its_temporal_row(many_short, tmp_path):
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app

    runner = CliRunner()
    for name, chunk in (("m", "0"), ("s", "400")):
        r = runner.invoke(app, ["triangulate", str(many_short), "--method", "sht", "--out", str(tmp_path / f"{name}.h5"),
                                "--chunk-frames", chunk], env={"COLUMNS": "240"})  # fmt: skip
        assert r.exit_code == 0, r.output
        assert "temporal term (sht)" in r.output and "20 sequence(s)" in r.output
    meta, _ = _same(tmp_path / "m.h5", tmp_path / "s.h5")
    assert meta["temporal"]["window"] == 2048


def test_streamed_sht_on_dask_workers_is_bit_identical(many_short, tmp_path):
    """--engine dask: the per-frame chunks and the temporal tasks of whole runs run on 2 worker
    processes (they read the input and the per-frame stage's file themselves): the same file."""
    pytest.importorskip("distributed", reason="the [dask] extra is not installed")
    from distributed.utils_test import cluster

    from ppp_toolkit.engine import get_engine

    cfg = TriangulationConfig.from_options(method="sht", chunk_frames=512)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    triangulate_file(many_short, tmp_path / "a" / "s.h5", cfg, chunk_frames=0)
    with cluster(nworkers=2) as (s, _), get_engine("dask", scheduler=s["address"], workers=2) as eng:
        b = triangulate_file(many_short, tmp_path / "b" / "s.h5", cfg, chunk_frames=400, engine=eng)
    assert b.result.stream["engine"]["engine"] == "dask" and b.result.stream["temporal_tasks"] == 9
    _, prov = _same(tmp_path / "a" / "s.h5", tmp_path / "b" / "s.h5")
    assert prov["params"]["stream"]["temporal_tasks"] == 9  # 20 runs in tasks of <= 400 frames
