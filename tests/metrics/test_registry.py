"""The metric registry: one row per metric drives fields, CSV columns, check flags, board columns."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.metrics import registry
from ppp_toolkit.metrics.board import board_columns, thresholds
from ppp_toolkit.metrics.params import Params
from ppp_toolkit.metrics.registry import Metric, check_metrics, get, metric_names, output_fields
from ppp_toolkit.metrics.scoring import evaluate, frame_table, summarize
from ppp_toolkit.metrics.stats import fin_sum, num, ratio
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.testing import standing_pose

SK = load_skeleton("h36m17")


def test_fixed_orders():
    p = Params(R=(0.1, 0.2))
    assert output_fields(p, has_gt=True, has_2d=True, has_ppp=True) == [
        "n_frames",
        "n_frames_nan",
        "n_joints_nan",
        "mpjpe",
        "rr_mpjpe",
        "pa_mpjpe",
        "n_mpjpe",
        "pck@150",
        "auc",
        "ppp@0.1",
        "ppp_bones@0.1",
        "ppp@0.2",
        "ppp_bones@0.2",
        "ppp_angles",
        "n_frames_unevaluable",
        "pcp",
        "jdr",
        "bone_cv",
        "jitter",
        "bone_stable@0.1",
        "bone_stable@0.2",
    ]
    assert output_fields(p, has_gt=False, has_2d=False, has_ppp=False) == [
        "n_frames",
        "n_frames_nan",
        "n_joints_nan",
        "bone_cv",
        "jitter",
        "bone_stable@0.1",
        "bone_stable@0.2",
    ]
    assert board_columns([0.2, 0.3]) == [
        "rank",
        "report",
        "method",
        "n_frames",
        "n_frames_nan",
        "mpjpe",
        "rr_mpjpe",
        "pa_mpjpe",
        "n_mpjpe",
        "pck",
        "auc",
        "ppp@0.2",
        "ppp@0.3",
        "ppp_angles",
        "pcp",
        "jdr",
        "bone_reference",
        "prior_sha256",
        "params_sha256",
        "pred_sha256",
        "gt_sha256",
        "version",
        "time",
    ]
    assert [m.flag for m in check_metrics()] == [
        "--max-mpjpe",
        "--max-rr-mpjpe",
        "--max-pa-mpjpe",
        "--max-n-mpjpe",
        "--min-pck",
        "--min-auc",
        "--min-ppp-angles",
        "--min-jdr",
        "--min-pcp",
        "--max-nan-frames",
        "--min-ppp",
        "--max-bone-cv",
        "--max-jitter",
        "--min-bone-stable",
    ]


def test_rows_are_consistent():
    registry.validate_rows()
    for m in registry.METRICS:
        assert m.op == ("max" if m.lower_is_better else "min")
        assert m.percent == (m.unit == "share")
    with pytest.raises(InputError, match="unique"):
        registry.validate_rows(registry.METRICS + (registry.METRICS[0],))


def test_unknown_metric_lists_the_choices():
    with pytest.raises(
        InputError,
        match="unknown metric 'mpjpee'; metrics: n_frames, n_frames_nan, .*, jdr, bone_cv, jitter, bone_stable$",
    ):
        get("mpjpee")
    with pytest.raises(InputError, match="metrics: .*pa_mpjpe"):
        thresholds({"mpjpee": 3})
    assert get("ppp@0.25").key == "ppp" and get("pck@150").key == "pck"
    assert metric_names()[0] == "n_frames" and len(set(metric_names())) == len(metric_names())


def test_docs_list_every_metric():
    """data_specs/report.md carries the registry's table (registry.docs_table()) verbatim."""
    spec = (Path(__file__).resolve().parents[2] / "data_specs" / "report.md").read_text(encoding="utf-8")
    assert registry.docs_table() in spec


# ----------------------------------------------------------------------------- adding a metric
def _max_error_row() -> Metric:
    """A new metric as a contributor writes it: the per-frame computation + one row."""

    def per_frame(fm):  # (F,) mm: the worst joint of each frame
        with np.errstate(invalid="ignore"):
            return np.nanmax(np.where(np.isfinite(fm.err), fm.err, np.nan), 1)

    def acc(fm, g):
        s, n = fin_sum(per_frame(fm), g)
        return {"maxerr_sum": s, "maxerr_n": n}

    return Metric(
        "max_error",
        "mean over frames of the largest joint error",
        "Max joint error",
        "mm",
        True,
        lambda S, p, j, ri: num(ratio(S["maxerr_sum"], S["maxerr_n"])),
        needs="gt",
        flag="--max-max-error",
        board=True,
        accumulate=acc,
        frame=lambda fm, r: {"max_error": per_frame(fm)},
    )


def test_adding_a_row_reaches_report_csv_check_and_board(monkeypatch):
    """Hand-worked: 2 frames, frame 0 one joint off by 30 mm, frame 1 two joints off by 10 and 40 mm
    -> max errors 30 and 40, mean 35 mm; MPJPE = (30 + 10 + 40) / 34."""
    rows = registry.METRICS
    monkeypatch.setattr(registry, "METRICS", rows[:9] + (_max_error_row(),) + rows[9:])
    gt = np.concatenate([standing_pose(SK), standing_pose(SK)])
    pred = gt.copy()
    pred[0, 3, 0] += 30.0
    pred[1, 5, 1] += 10.0
    pred[1, 12, 2] += 40.0
    fm = evaluate(pred, SK, gt=gt)
    rep = summarize(fm)
    assert rep.fields.index("max_error") == rep.fields.index("auc") + 1
    assert rep.overall["max_error"] == pytest.approx(35.0)
    assert rep.overall["mpjpe"] == pytest.approx(80.0 / 34)
    np.testing.assert_allclose(frame_table(fm)["max_error"], [30.0, 40.0])
    assert "--max-max-error" in [m.flag for m in check_metrics()]
    assert thresholds({"max_error": 36})[0].describe() == "max_error <= 36"
    assert "max_error" in board_columns([0.2])
    assert replace(_max_error_row(), flag=None).flag is None
