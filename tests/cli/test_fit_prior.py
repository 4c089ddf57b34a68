"""`ppp fit-prior` end to end on real data: import -> fit-prior -> bundle loads; bad input -> exit 1."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app
from ppp_toolkit.io.formats import Poses, read_poses, write_poses
from ppp_toolkit.priors.bundle import load_prior
from ppp_toolkit.skeleton import Skeleton

runner = CliRunner()


@pytest.fixture(scope="module")
def imported(data, tmp_path_factory):
    """Subjects 35 and 49 (90 + 741 frames at 30 fps) imported by `ppp import-mocap`."""
    d = tmp_path_factory.mktemp("prior")
    files = []
    for s in ("35", "49"):
        out = d / f"s{s}.h5"
        r = runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / s), "--out", str(out)])
        assert r.exit_code == 0, r.output
        files.append(out)
    return files


def test_fit_prior_end_to_end(imported, tmp_path):
    out = tmp_path / "prior.h5"
    r = runner.invoke(
        app,
        [
            "fit-prior",
            *map(str, imported),
            "--out",
            str(out),
            "--hops",
            "1,2",
            "--dims",
            "12,10",
            "--lambdas",
            "2,3",
            "--chunk-size",
            "200",
        ],
    )
    assert r.exit_code == 0, r.output
    assert "explained @ D" in r.output
    b = load_prior(out)
    n = sum(read_poses(f).n_frames for f in imported)
    assert b.hops == [1, 2] and b.dims == {1: 12, 2: 10} and b.lambdas == {1: 2.0, 2: 3.0}
    assert b.n_train_frames == n and b.pca[1].n_samples == 2 * n  # mirror on by default
    assert b.pca[1].components.shape == (48, 48) and b.pca[2].components.shape == (57, 57)
    assert b.skeleton.name == "h36m17" and b.params["up"] == [0.0, 0.0, 1.0]
    assert b.pca[1].explained_variance_ratio[:12].sum() > 0.9
    shas = [i["sha256"] for i in b.provenance["inputs"]]
    assert len(shas) == 2 and all(len(s) == 64 for s in shas)


def test_no_mirror(imported, tmp_path):
    out = tmp_path / "prior.h5"
    r = runner.invoke(app, ["fit-prior", str(imported[0]), "--out", str(out), "--no-mirror"])
    assert r.exit_code == 0, r.output
    b = load_prior(out)
    assert b.params["mirror"] is False and b.pca[0].n_samples == b.n_train_frames
    assert b.hops == [0, 1, 2] and b.lambdas == {0: 0.3, 1: 0.0, 2: 0.03}
    # default D: the fewest components explaining the tuned share of each hop's variance
    from ppp_toolkit.priors.fit import DEFAULT_EXPLAINED

    for h, D in b.dims.items():
        cum = np.cumsum(b.pca[h].explained_variance_ratio)
        assert cum[D - 1] >= DEFAULT_EXPLAINED[h] > (cum[D - 2] if D > 1 else 0.0)
    assert "dims_rule" in b.params


def test_refit_of_the_shipped_training_data_matches_the_shipped_prior(data, tmp_path):
    """fit-prior's defaults are the tuned ones: refitting CMU 01/35/49 with no options gives the
    shipped prior's D and λ, the same means, and the same HT accuracy on subject 03 (< 3 %)."""
    from ppp_toolkit.io.formats import read_predictions
    from ppp_toolkit.triangulation import triangulate

    tr = tmp_path / "train.h5"
    r = runner.invoke(
        app, ["import-mocap", *(str(data / "cmu-asfamc" / s) for s in ("01", "35", "49")), "--out", str(tr)]
    )
    assert r.exit_code == 0, r.output
    out = tmp_path / "prior.h5"
    r = runner.invoke(app, ["fit-prior", str(tr), "--out", str(out)])
    assert r.exit_code == 0, r.output
    mine, shipped = load_prior(out), load_prior(None)
    assert mine.dims == shipped.dims == {0: 25, 1: 20, 2: 8}
    assert mine.lambdas == shipped.lambdas
    for h in (0, 1, 2):
        np.testing.assert_allclose(mine.pca[h].mean, shipped.pca[h].mean, atol=1e-6)
    s03 = tmp_path / "s03.h5"
    pred = tmp_path / "pred.npz"
    assert runner.invoke(app, ["import-mocap", str(data / "cmu-asfamc" / "03"), "--out", str(s03)]).exit_code == 0
    r = runner.invoke(
        app,
        [
            "simulate",
            str(s03),
            "--rig",
            str(data / "cameras" / "h36m-camera-parameters.json"),
            "--subject",
            "S9",
            "--noise",
            "typical",
            "--seed",
            "0",
            "--out",
            str(pred),
        ],
    )
    assert r.exit_code == 0, r.output
    p = read_predictions(pred)
    err = [np.nanmean(np.linalg.norm(triangulate(p, prior=b).poses - p.joints3d_gt, axis=-1)) for b in (mine, shipped)]
    assert abs(err[0] - err[1]) <= 0.03 * err[1], err


def _tiny(tmp_path):
    f = tmp_path / "tiny.npz"
    sk = Skeleton("tiny", ("a", "b", "c"), (-1, 0, 1))
    write_poses(f, Poses(np.random.default_rng(0).normal(size=(5, 3, 3)), sk))
    return f


def _empty(tmp_path, like):
    p = read_poses(like)
    f = tmp_path / "empty.npz"
    write_poses(f, p.select(np.zeros(p.n_frames, bool)))
    return f


@pytest.mark.parametrize(
    "args, match",
    [
        (["--dims", "25,20"], "2 value(s) given for 3 hop(s)"),
        (["--dims", "60,20,15"], "D = 60 exceeds the feature size 3K = 51"),
        (["--lambdas", "1"], "lambdas"),
        (["--hops", "0,20"], "no joint pairs at hop 20"),
        (["--up", "auto"], "auto"),
        (["TINY"], "differs from the expected 'h36m17'"),
        (["EMPTY"], "no usable training frames"),
        (["MISSING"], "no such poses file"),
    ],
)
def test_bad_input_exit_1_no_output(imported, tmp_path, args, match):
    subst = {
        "TINY": lambda: str(_tiny(tmp_path)),
        "EMPTY": lambda: str(_empty(tmp_path, imported[0])),
        "MISSING": lambda: str(tmp_path / "nope.h5"),
    }
    args = [subst[a]() if a in subst else a for a in args]
    poses = [a for a in args if a.endswith((".npz", ".h5"))]
    opts = [a for a in args if a not in poses]
    out = tmp_path / "prior.h5"
    r = runner.invoke(app, ["fit-prior", *(poses or [str(imported[0])]), "--out", str(out), *opts])
    assert r.exit_code == (2 if opts else 1), r.output  # an option's value: usage error; a file: exit 1
    assert match in r.output.replace("\n", " ")
    assert "Traceback" not in r.output
    assert not out.exists() and not list(tmp_path.glob(".prior*"))


def test_out_must_be_h5(imported, tmp_path):
    r = runner.invoke(app, ["fit-prior", str(imported[0]), "--out", str(tmp_path / "p.npz")])
    assert r.exit_code == 1 and ".h5" in r.output
