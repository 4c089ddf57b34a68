"""`ppp leaderboard`: fixed columns, provenance, sorting; refuses mixed priors / thresholds."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import Poses, write_poses
from ppp_toolkit.simulate import synthetic_walk

runner = CliRunner()


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """Three reports of the same synthetic walk: small / large noise, and a different PCK threshold."""
    d = tmp_path_factory.mktemp("board")
    gt = synthetic_walk(200, seed=1)
    write_poses(d / "gt.npz", gt)
    out = {}
    for name, sigma, extra in (("small", 5, []), ("large", 30, []), ("pck100", 5, ["--pck-threshold", "100"])):
        X = gt.joints3d + np.random.default_rng(sigma).normal(0, sigma, gt.joints3d.shape)
        write_poses(
            d / f"{name}.npz",
            Poses(X, gt.skeleton, gt.fps, gt.subject, gt.action, gt.frame_index, meta={"method": f"m-{name}"}),
        )
        js = d / f"{name}.json"
        r = runner.invoke(app, ["score", str(d / f"{name}.npz"), "--gt", str(d / "gt.npz"), "--json", str(js), *extra])
        assert r.exit_code == 0, r.output
        out[name] = js
    return out


def board(*args):
    return runner.invoke(app, ["leaderboard", *map(str, args)])


def test_csv_columns_and_sort(reports, tmp_path):
    out = tmp_path / "board.csv"
    r = board(reports["large"], reports["small"], "--sort", "mpjpe", "--out", out)
    assert r.exit_code == 0, r.output
    rows = list(csv.reader(out.open()))
    assert rows[0] == [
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
    assert [x[1] for x in rows[1:]] == ["small", "large"] and [x[0] for x in rows[1:]] == ["1", "2"]
    assert rows[1][2] == "m-small" and rows[1][15] == "gt" and len(rows[1][16]) == 12
    assert float(rows[1][5]) < float(rows[2][5])
    # descending for shares
    r = board(reports["small"], reports["large"], "--sort", "ppp@0.2", "--out", out)
    rows = list(csv.reader(out.open()))
    assert float(rows[1][11]) >= float(rows[2][11])


def test_markdown(reports, tmp_path):
    out = tmp_path / "board.md"
    r = board(reports["small"], reports["large"], "--out", out)
    assert r.exit_code == 0, r.output
    text = out.read_text().splitlines()
    assert text[0].startswith("| rank | report | method | n_frames |") and text[1].startswith("|---|")
    assert len([t for t in text if t.startswith("| 1 ") or t.startswith("| 2 ")]) == 2
    assert "ppp leaderboard (2 reports)" in r.output


def test_mixed_thresholds_refused(reports, tmp_path):
    out = tmp_path / "b.csv"
    r = board(reports["small"], reports["pck100"], "--out", out)
    assert r.exit_code == 1, r.output
    assert "not comparable" in r.output and "pck_threshold_mm" in r.output and "150" in r.output
    assert not out.exists()
    r = board(reports["small"], reports["pck100"], "--allow-mixed", "--out", out)
    assert r.exit_code == 0, r.output
    assert "mixed:" in r.output


def test_mixed_priors_refused(reports, tmp_path):
    d = json.loads(reports["large"].read_text())
    d["prior"]["sha256"] = "0" * 64
    other = tmp_path / "other_prior.json"
    other.write_text(json.dumps(d))
    r = board(reports["small"], other)
    assert r.exit_code == 1 and "prior sha256" in r.output


def test_bad_input(reports, tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("[1, 2]")
    r = board(reports["small"], bad)
    assert r.exit_code == 1 and "not a ppp score report" in r.output
    r = board(reports["small"], "--sort", "speed")
    assert r.exit_code == 2 and "unknown column 'speed'" in r.output
    r = board(reports["small"], "--out", tmp_path / "b.txt")
    assert r.exit_code == 1 and ".md or .csv" in r.output


def test_shells_share_logic_through_the_library():
    """cli/leaderboard.py does not import cli/check.py: reading reports lives in ppp_toolkit.metrics."""
    import ast
    from pathlib import Path

    src = Path(__file__).resolve().parents[2] / "cli" / "leaderboard.py"
    mods = {n.module for n in ast.walk(ast.parse(src.read_text())) if isinstance(n, ast.ImportFrom)}
    assert not {"check", "cli.check", "ppp_toolkit.cli.check"} & {m for m in mods if m}
