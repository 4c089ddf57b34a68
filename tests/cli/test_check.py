"""`ppp check`: thresholds on a score report -> exit 0 (all hold) / 3 (any fails) / 1 (bad input)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import Poses, write_poses
from ppp_toolkit.simulate import synthetic_walk

runner = CliRunner()


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    """A report of a noisy synthetic walk against its ground truth (R = 0.2 and 0.3)."""
    d = tmp_path_factory.mktemp("check")
    gt = synthetic_walk(300, seed=0)
    noisy = Poses(
        gt.joints3d + np.random.default_rng(0).normal(0, 8, gt.joints3d.shape),
        gt.skeleton,
        gt.fps,
        gt.subject,
        gt.action,
        gt.frame_index,
    )
    write_poses(d / "gt.npz", gt)
    write_poses(d / "pred.npz", noisy)
    js = d / "report.json"
    r = runner.invoke(
        app, ["score", str(d / "pred.npz"), "--gt", str(d / "gt.npz"), "--R", "0.2", "--R", "0.3", "--json", str(js)]
    )
    assert r.exit_code == 0, r.output
    return js


def overall(report):
    return json.loads(report.read_text())["overall"]


def check(*args):
    return runner.invoke(app, ["check", *map(str, args)])


def test_all_hold(report):
    o = overall(report)
    r = check(
        report,
        "--max-mpjpe",
        o["mpjpe"] + 1,
        "--max-pa-mpjpe",
        100,
        "--min-pck",
        0.9,
        "--min-ppp",
        f"0.3={o['ppp@0.3'] - 0.01:.4f}",
        "--min-pcp",
        0.5,
        "--max-nan-frames",
        0,
    )
    assert r.exit_code == 0, r.output
    assert "mpjpe <=" in r.output and "ppp@0.3 >=" in r.output and "pass" in r.output
    assert "all 6 threshold(s) hold" in r.output


def test_one_fails_exit_3(report):
    o = overall(report)
    r = check(report, "--max-mpjpe", 25, "--min-ppp", "0.2=1")
    assert r.exit_code == 3, r.output
    assert "FAIL" in r.output and "1 of 2 threshold(s) failed" in r.output
    assert f"got {o['ppp@0.2']:.4g}" in r.output
    assert check(report, "--max-mpjpe", o["mpjpe"] / 2).exit_code == 3


def test_generic_field_thresholds(report):
    o = overall(report)
    assert check(report, "--min", f"ppp_bones@0.3={o['ppp_bones@0.3']}", "--max", "rr_mpjpe=1000").exit_code == 0
    assert check(report, "--max", f"auc={o['auc'] / 2}").exit_code == 3


@pytest.mark.parametrize(
    "args,msg",
    [
        (["--min-ppp", "0.25=0.5"], "has no 'ppp@0.25'"),  # R not scored
        (["--min-jdr", "0.5"], "has no field 'jdr'"),  # no --preds2d
        (["--min-ppp", "0.2"], "expected R=VALUE"),
        ([], "no thresholds given"),
    ],
)
def test_bad_thresholds_exit_1(report, args, msg):
    r = check(report, *args)
    assert r.exit_code == (2 if msg == "expected R=VALUE" else 1), r.output  # a malformed value: usage error
    assert msg in r.output


def test_not_a_report(tmp_path):
    a = tmp_path / "a.json"
    a.write_text(json.dumps({"hello": 1}))
    r = check(a, "--max-mpjpe", 25)
    assert r.exit_code == 1 and "not a ppp score report" in r.output
    b = tmp_path / "b.json"
    b.write_text("not json{")
    r = check(b, "--max-mpjpe", 25)
    assert r.exit_code == 1 and "not a JSON report" in r.output
    r = check(tmp_path / "missing.json", "--max-mpjpe", 25)
    assert r.exit_code == 1 and "no such report file" in r.output
