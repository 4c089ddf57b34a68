"""`ppp simulate` with several poses files (a people file) and `ppp score` of tracks against it."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import write_poses
from ppp_toolkit.io.people import is_people_file, read_people, write_people
from ppp_toolkit.people import PeoplePredictions
from ppp_toolkit.simulate import synthetic_walk
from ppp_toolkit.skeleton import load_skeleton
from ppp_toolkit.testing import standing_pose
from ppp_toolkit.types import Poses
from tests.test_simulate_people import ring_rig

runner = CliRunner()


@pytest.fixture(scope="module")
def walk_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("walks")
    paths = []
    for s in range(2):
        p = d / f"w{s}.npz"
        write_poses(p, synthetic_walk(30, seed=s, radius_mm=300.0, subject=f"w{s}"))
        paths.append(p)
    return paths


def test_simulate_several_files_and_people(walk_files, data, tmp_path):
    rig = data / "pose2sim-demo" / "calibration.toml"
    out = tmp_path / "scene.npz"
    r = runner.invoke(app, ["simulate", *map(str, walk_files), "--rig", str(rig), "--out", str(out), "--seed", "2"])
    assert r.exit_code == 0, r.output
    assert "people (ground truth)" in r.output and "ghosts / partial people" in r.output
    assert is_people_file(out)
    sc = read_people(out)
    assert sc.keypoints2d.shape[:2] == (30, 4) and sc.joints3d_gt.shape == (30, 2, 17, 3)
    assert sc.meta["scene"]["ghost_rate"] == 0.02 and sc.meta["seed"] == 2
    out2 = tmp_path / "split.h5"
    r = runner.invoke(
        app,
        ["simulate", str(walk_files[0]), "--people", "3", "--crossing", "--rig", str(rig), "--out", str(out2)],
    )
    assert r.exit_code == 0, r.output
    sc2 = read_people(out2)
    assert sc2.joints3d_gt.shape == (10, 3, 17, 3) and sc2.meta["scene"]["paths"] == "cross"
    r = runner.invoke(app, ["simulate", *map(str, walk_files), "--people", "2", "--rig", str(rig), "--out", str(out2)])
    assert r.exit_code != 0 and "--people" in r.output and "Traceback" not in r.output


def test_one_file_keeps_the_single_person_output(walk_files, data, tmp_path):
    from ppp_toolkit.io.formats import read_predictions

    rig = data / "pose2sim-demo" / "calibration.toml"
    out = tmp_path / "one.npz"
    r = runner.invoke(app, ["simulate", str(walk_files[0]), "--rig", str(rig), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert not is_people_file(out)
    assert read_predictions(out).keypoints2d.shape == (30, 4, 17, 2)
    # a scene option with one poses file is refused, not ignored
    r = runner.invoke(app, ["simulate", str(walk_files[0]), "--rig", str(rig), "--out", str(out), "--crossing"])
    assert r.exit_code == 2 and "--crossing: a scene option" in r.output


def _scene(tmp_path):
    """2 frames, 2 people (h36m17 standing poses 2 m apart).  Frame 0: A + 30 mm along y as
    track 1, B exact as track 2; frame 1: A + 30 mm as track 2 (a switch), B not predicted."""
    sk = load_skeleton("h36m17")
    A = standing_pose(sk)[0]
    B = A + [2000.0, 0, 0]
    gt = np.stack([np.stack([A, B])] * 2)
    nan = np.full((2, 4, 1, 17, 2), np.nan)
    scene = PeoplePredictions(
        nan,
        np.zeros((2, 4, 1, 17)),
        ring_rig(),
        sk,
        joints3d_gt=gt,
        gt_ids=np.array(["A", "B"]),
        frame_index=np.array([10, 11]),
    )
    write_people(tmp_path / "scene.npz", scene)
    dA = A + [0, 30.0, 0]
    tracks = Poses(
        np.stack([dA, B, dA]),
        sk,
        30.0,
        np.array(["person_1", "person_2", "person_2"]),
        None,
        np.array([10, 10, 11]),
        extra={"person": np.array([1, 2, 2], np.int32)},
    )
    write_poses(tmp_path / "tracks.npz", tracks)
    return tmp_path / "tracks.npz", tmp_path / "scene.npz"


def test_score_tracks_against_a_people_file(tmp_path):
    tracks, scene = _scene(tmp_path)
    js, csv = tmp_path / "rep.json", tmp_path / "rows.csv"
    r = runner.invoke(app, ["score", str(tracks), "--gt", str(scene), "--json", str(js), "--csv", str(csv)])
    assert r.exit_code == 0, r.output
    assert "COMBINED" in r.output and "idsw" in r.output
    d = json.loads(js.read_text())
    assert d["format"] == "ppp-report" and d["kind"] == "multi-person"
    o = d["overall"]
    J = 17
    assert o["mpjpe"] == pytest.approx((2 * J * 30 + J * 0) / (3 * J))
    assert o["pcp"] == pytest.approx((1 + 1 / 2) / 2) and o["pcp_strict"] == pytest.approx((1 + 1 / 2) / 2)
    assert o["id_switches"] == 1 and o["n_fp"] == 0 and o["recall"] == pytest.approx(3 / 4)
    # no n_views / score in the tracks: every row scores 1, ranked in row order: A (30 mm), B (0), A (30)
    assert o["ap@25"] == pytest.approx(1 / 4 * 1 / 2) and o["recall@25"] == pytest.approx(1 / 4)
    assert o["ap@50"] == pytest.approx(3 / 4) and o["recall@50"] == pytest.approx(3 / 4)
    assert d["score_source"] == "constant 1"
    rows = {x["person"]: x for x in d["people"]["rows"]}
    assert rows["A"]["mpjpe"] == pytest.approx(30) and rows["A"]["id_switches"] == 1 and rows["B"]["pcp"] == 0.5
    assert d["people"]["tracks"] == {"A": [1, 2], "B": [2]}
    lines = csv.read_text().splitlines()
    assert lines[0] == "frame,person,track,mpjpe,pcp,pcp_strict,id_switch" and len(lines) == 1 + 4
    # the report is one `ppp check` reads
    r = runner.invoke(app, ["check", str(js), "--max-mpjpe", "25", "--min-pcp", "0.7"])
    assert r.exit_code == 0, r.output
    # a tighter gate turns A into a miss + false positive
    r = runner.invoke(app, ["score", str(tracks), "--gt", str(scene), "--match-distance", "20", "--json", str(js)])
    assert r.exit_code == 0, r.output
    assert json.loads(js.read_text())["overall"]["n_fp"] == 2


def test_score_people_file_needs_tracks(tmp_path):
    tracks, scene = _scene(tmp_path)
    sk = load_skeleton("h36m17")
    plain = tmp_path / "plain.npz"
    write_poses(plain, Poses(np.stack([standing_pose(sk)[0]] * 2), sk, frame_index=np.array([10, 11])))
    r = runner.invoke(app, ["score", str(plain), "--gt", str(scene)])
    assert r.exit_code == 1 and "no key 'person'" in r.output and "Traceback" not in r.output


def test_score_people_refuses_single_person_options(tmp_path):
    tracks, scene = _scene(tmp_path)
    r = runner.invoke(app, ["score", str(tracks), "--gt", str(scene), "--preds2d", str(scene)])
    assert r.exit_code != 0 and "--preds2d: not used when scoring several people" in r.output
