"""CLI-level fuzzing (issue 13): a command given a mutated input exits 0, 1 or 2 (3 for a
failed ``ppp check``) with no traceback and no "unexpected error" line, and leaves no new
file in its folder unless it succeeded (then only its ``--out``)."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.demo import ring_rig
from ppp_toolkit.io import calibration, formats
from ppp_toolkit.metrics.workflow import score_files
from ppp_toolkit.simulate import simulate_predictions, synthetic_walk

from .mutate import FUZZ, byte_mutations, json_mutations, text_mutations, time_limit
from .test_fuzz_readers import TINY_BVH

runner = CliRunner()


@pytest.fixture(scope="module")
def cli_base(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fuzz_cli_base")
    poses = synthetic_walk(6, seed=3)
    rig = ring_rig(2)
    formats.write_poses(d / "poses.npz", poses)
    formats.write_predictions(d / "pred.npz", simulate_predictions(poses, rig, "clean", seed=4))
    score_files(d / "poses.npz", gt=d / "pred.npz", json_out=d / "rep.json")
    calibration.write_toml(rig.in_units("m"), d / "rig.toml")
    (d / "t.bvh").write_text(TINY_BVH)
    for v in range(2):
        cam = d / f"cam{v + 1:02d}_json"
        cam.mkdir()
        for f in range(2):
            kp = [x for j in range(25) for x in (400.0 + 7 * j + f, 300.0 + 11 * j - v, 0.9)]
            doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": kp}]}
            (cam / f"cam{v + 1:02d}.{f:04d}_keypoints.json").write_text(json.dumps(doc))
    return d


def _listing(d: Path) -> set[str]:
    return {str(p.relative_to(d)) for p in d.rglob("*")}


def _run(folder: Path, args: list[str], out: str | None, codes=(0, 1, 2)):
    before = _listing(folder)
    old = os.getcwd()
    os.chdir(folder)
    try:
        with time_limit():
            r = runner.invoke(app, args)
    finally:
        os.chdir(old)
    text = r.output
    assert r.exception is None or isinstance(r.exception, SystemExit), (args, text, repr(r.exception))
    assert r.exit_code in codes, (args, r.exit_code, text)
    assert "Traceback" not in text, (args, text)
    assert "unexpected error" not in text, (args, text)
    new = _listing(folder) - before
    allowed = {out} if (out and r.exit_code in (0, 3)) else set()
    assert new <= allowed, (args, r.exit_code, sorted(new), text)
    if out and out in new:
        (folder / out).unlink()


@pytest.fixture(scope="module")
def cli_work(cli_base, tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("fuzz_cli_work")
    for p in cli_base.iterdir():
        (shutil.copytree if p.is_dir() else shutil.copy)(p, d / p.name)
    return d


def _mutate_into(cli_base: Path, cli_work: Path, name: str, data, strategies) -> None:
    how = data.draw(st.sampled_from(strategies))
    (cli_work / name).write_bytes(data.draw(how((cli_base / name).read_bytes())))


@FUZZ
@given(data=st.data())
def test_cli_check(cli_base, cli_work, data):
    _mutate_into(cli_base, cli_work, "rep.json", data, (text_mutations, json_mutations, byte_mutations))
    _run(cli_work, ["check", "rep.json", "--max-mpjpe", "1000"], None, codes=(0, 1, 2, 3))


@FUZZ
@given(data=st.data())
def test_cli_leaderboard(cli_base, cli_work, data):
    _mutate_into(cli_base, cli_work, "rep.json", data, (text_mutations, json_mutations, byte_mutations))
    _run(cli_work, ["leaderboard", "rep.json"], None)


@FUZZ
@given(data=st.data())
def test_cli_export(cli_base, cli_work, data):
    _mutate_into(cli_base, cli_work, "poses.npz", data, (byte_mutations,))
    _run(cli_work, ["export", "poses.npz", "--out", "out.trc"], "out.trc")


@FUZZ
@given(data=st.data())
def test_cli_convert_openpose(cli_base, cli_work, data):
    name = data.draw(st.sampled_from(("rig.toml", "cam01_json/cam01.0001_keypoints.json")))
    strategies = (text_mutations, byte_mutations) + ((json_mutations,) if name.endswith(".json") else ())
    _mutate_into(cli_base, cli_work, name, data, strategies)
    try:
        _run(
            cli_work,
            ["convert", "openpose", "cam01_json", "cam02_json", "--rig", "rig.toml", "--out", "p.npz"],
            "p.npz",
        )
    finally:
        shutil.copy(cli_base / name, cli_work / name)


@FUZZ
@given(data=st.data())
def test_cli_import_mocap_bvh(cli_base, cli_work, data):
    _mutate_into(cli_base, cli_work, "t.bvh", data, (text_mutations, text_mutations, byte_mutations))
    _run(cli_work, ["import-mocap", "t.bvh", "--out", "m.h5"], "m.h5")
