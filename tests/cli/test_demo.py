"""``ppp demo``: runs with no files, HT beats AT on its synthetic data, deterministic."""

from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.demo import ring_rig, run_demo, sample_poses
from ppp_toolkit.priors.bundle import load_prior

runner = CliRunner()


def test_demo_cli_prints_comparison():
    r = runner.invoke(app, ["demo", "--frames", "300", "--seed", "1"])
    assert r.exit_code == 0, r.output
    for word in ("LT", "AT", "HT (default)", "MPJPE", "PPP@0.2", "frames/s"):
        assert word in r.output


def test_demo_ht_beats_at_and_is_deterministic():
    a = run_demo(400, seed=3)
    b = run_demo(400, seed=3)
    rows = {r["method"]: r for r in a["rows"]}
    assert rows["HT (default)"]["mpjpe_mm"] < rows["AT"]["mpjpe_mm"]
    assert rows["HT (default)"]["ppp"] > rows["AT"]["ppp"]
    assert [r["mpjpe_mm"] for r in a["rows"]] == [r["mpjpe_mm"] for r in b["rows"]]


def test_demo_bad_arguments_exit_2():
    r = runner.invoke(app, ["demo", "--frames", "0"])
    assert r.exit_code == 2 and "--frames" in r.output
    r = runner.invoke(app, ["demo", "--views", "1"])
    assert r.exit_code == 2 and "--views" in r.output


def test_ring_rig_sees_the_synthetic_poses():
    prior = load_prior(None)
    poses = sample_poses(prior, 200, seed=0)
    rig = ring_rig(4)
    uv = rig.project(poses.joints3d)
    assert uv.shape == (200, 4, prior.skeleton.n_joints, 2)
    assert ((uv >= 0) & (uv <= 1000)).all()
    # feet on the floor, standing height plausible
    z = poses.joints3d[..., 2]
    assert abs(z.min()) < 1e-6 and 1200 < z.max() < 2100
