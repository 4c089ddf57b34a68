"""The score workflow (file in -> file out): a Python caller gets what the CLI writes."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.errors import InputError
from ppp_toolkit.io.formats import Poses, write_poses
from ppp_toolkit.metrics.board import thresholds
from ppp_toolkit.metrics.params import Params
from ppp_toolkit.metrics.workflow import check_file, leaderboard_files, score_files
from ppp_toolkit.simulate import synthetic_walk

runner = CliRunner()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("wf")
    gt = synthetic_walk(120, seed=0)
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
    return d


def _strip(d):
    return {k: v for k, v in d.items() if k not in ("time", "command")}


def test_python_caller_gets_the_cli_files(files):
    d = files
    res = score_files(
        d / "pred.npz", gt=d / "gt.npz", params=Params(R=(0.2, 0.3)), json_out=d / "py.json", csv_out=d / "py.csv"
    )
    r = runner.invoke(
        app,
        [
            "score",
            str(d / "pred.npz"),
            "--gt",
            str(d / "gt.npz"),
            "--R",
            "0.2",
            "--R",
            "0.3",
            "--json",
            str(d / "cli.json"),
            "--csv",
            str(d / "cli.csv"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert _strip(json.loads((d / "py.json").read_text())) == _strip(json.loads((d / "cli.json").read_text()))
    assert (d / "py.csv").read_bytes() == (d / "cli.csv").read_bytes()
    assert res.report["overall"]["ppp@0.3"] >= res.report["overall"]["ppp@0.2"]
    results = check_file(d / "py.json", thresholds({"mpjpe": 100, "ppp": [(0.2, 0.0)]}))
    assert [x.threshold.describe() for x in results] == ["mpjpe <= 100", "ppp@0.2 >= 0"] and all(
        x.passed for x in results
    )
    b = leaderboard_files([d / "py.json", d / "cli.json"], out=d / "b.md", sort="mpjpe")
    assert sorted(row["report"] for row in b.rows) == ["cli", "py"] and [row["rank"] for row in b.rows] == [1, 2]
    assert (d / "b.md").read_text().endswith("ppp, pck, auc, pcp, jdr in %; errors in mm.\n")


def test_library_messages_name_parameters(files):
    d = files
    with pytest.raises(InputError, match=r"^by must be one of"):
        score_files(d / "pred.npz", params=Params(by="camera"))
    with pytest.raises(InputError, match=r"needs a ground truth \(gt\)"):
        score_files(d / "pred.npz", params=Params(bone_reference="gt"))
    score_files(d / "pred.npz", json_out=d / "self.json")
    with pytest.raises(InputError, match=r"^sort: unknown column 'nope'"):
        leaderboard_files([d / "self.json"], sort="nope")
    with pytest.raises(InputError, match=r"has no field 'mpjpe' \(score with gt\)"):
        check_file(d / "self.json", thresholds({"mpjpe": 10}))
    # the CLI says the same with its flags
    r = runner.invoke(app, ["score", str(d / "pred.npz"), "--bone-ref", "gt"])
    assert r.exit_code == 2 and "needs a ground truth (--gt)" in r.output
    r = runner.invoke(app, ["check", str(d / "self.json"), "--max-mpjpe", "10"])
    assert r.exit_code == 1 and "has no field 'mpjpe' (score with --gt)" in r.output
