"""Angle GMMs: BIC choice, seeding, density border, numpy scoring == sklearn, I/O; plausibility accumulator."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError, NotFittedError
from ppp_toolkit.priors.angles import angle_features
from ppp_toolkit.priors.gmm import AngleGMM


def clusters(n=3000, seed=0, k=3):
    rng = np.random.default_rng(seed)
    centers = [(0.6, -1.0), (1.2, 0.8), (2.2, 2.5)][:k]
    parts = [np.stack([rng.normal(t, 0.05, n // k), rng.normal(p, 0.05, n // k)], 1) for t, p in centers]
    return np.concatenate(parts)


def test_bic_finds_the_clusters():
    g = AngleGMM((1, 6), random_state=0).fit(clusters())
    assert g.n_components_ == 3
    assert g.weights_.sum() == pytest.approx(1.0)
    assert len(g.bic_) == 6 and int(np.argmin(g.bic_)) == 2


def test_seeded_and_reproducible():
    a = AngleGMM((1, 4), random_state=3).fit(clusters(seed=1))
    b = AngleGMM((1, 4), random_state=3).fit(clusters(seed=1))
    assert np.array_equal(a.means_, b.means_) and a.border_a_ == b.border_a_


def test_border_is_the_training_quantile():
    X = clusters(seed=2)
    g = AngleGMM((1, 4), random_state=0, border_quantile=0.01).fit(X)
    below = np.mean(g.score_samples(X) < g.border_a_)
    assert below == pytest.approx(0.01, abs=0.002)
    assert g.inside(X).mean() == pytest.approx(0.99, abs=0.002)
    far = np.array([[2.9, -2.0]])
    assert not g.inside(far)[0]


def test_numpy_scoring_matches_sklearn():
    from sklearn.mixture import GaussianMixture

    X = clusters(seed=4)
    g = AngleGMM((3, 3), random_state=0, bic_samples=10_000).fit(X)
    sk = GaussianMixture(3, covariance_type="full", reg_covar=1e-4, random_state=0).fit(angle_features(X))
    assert np.allclose(g.score_samples(X), sk.score_samples(angle_features(X)), atol=1e-8)


def test_nan_and_unfitted():
    with pytest.raises(NotFittedError):
        AngleGMM().score_samples(np.zeros((1, 2)))
    g = AngleGMM((1, 2)).fit(clusters())
    s = g.score_samples(np.array([[np.nan, 0.0], [0.6, -1.0]]))
    assert np.isnan(s[0]) and np.isfinite(s[1])
    assert g.inside(np.array([[np.nan, 0.0]])).tolist() == [False]


def test_bad_params():
    with pytest.raises(InputError, match="n_components_range"):
        AngleGMM((3, 1)).fit(clusters())
    with pytest.raises(InputError, match="at least"):
        AngleGMM((1, 2)).fit(np.zeros((3, 2)))


def test_bounded_sample_and_round_trip():
    X = clusters(n=6000)
    g = AngleGMM((1, 3), max_samples=1000).fit(X)
    assert g.n_samples_ == 1000
    h = AngleGMM.from_arrays(g.to_arrays())
    assert np.allclose(h.score_samples(X[:50]), g.score_samples(X[:50]))
    assert h.border_a_ == g.border_a_
    with pytest.raises(InputError, match="means"):
        d = g.to_arrays()
        d["means"] = d["means"][:, :2]
        AngleGMM.from_arrays(d)


# --------------------------------------------------------------------------- the accumulator
def test_reservoir_is_uniform_and_bounded():
    from ppp_toolkit.priors.plausibility import Reservoir

    r = Reservoir(1000, (1,), np.random.default_rng(0))
    for i in range(0, 100_000, 7_000):
        r.add(np.arange(i, min(i + 7_000, 100_000), dtype=float)[:, None])
    s = r.sample()[:, 0]
    assert len(s) == 1000 and r.seen == 100_000
    assert len(np.unique(s)) == 1000
    assert 40_000 < s.mean() < 60_000  # uniform over 0..99999
    assert np.histogram(s, bins=4, range=(0, 100_000))[0].min() > 180


def test_accumulator_sections_and_scoring_view():
    from ppp_toolkit.priors.plausibility import PlausibilityPrior, fit_plausibility
    from ppp_toolkit.simulate import synthetic_walk

    walk = synthetic_walk(1500, seed=0)
    sk = walk.skeleton
    sec = fit_plausibility(walk.joints3d, sk, {"gmm_max_components": 3, "seed": 5}, batch=400)
    assert set(sec) == {"angles", "occupancy", "gmm", "bones"}
    assert sorted(sec["occupancy"]) == sorted(a.name for a in sk.angle_joints)
    assert int(sec["angles"]["n_frames"]) == 1500
    assert int(sec["occupancy"]["r_knee"]["n_samples"]) == 3000  # mirror augmentation doubles the angles
    pp = PlausibilityPrior.from_sections(sec, sk)
    A = pp.angles(walk.joints3d[:100])
    assert pp.inside(A).all()  # training poses lie inside their own occupancy
    assert pp.log_density(A).shape == (100, 9)
    assert pp.bones.median_ == pytest.approx(
        np.median(np.linalg.norm(walk.joints3d[:, sk.bones[:, 1]] - walk.joints3d[:, sk.bones[:, 0]], axis=-1), axis=0)
    )
    # the same seed gives the same sections
    sec2 = fit_plausibility(walk.joints3d, sk, {"gmm_max_components": 3, "seed": 5}, batch=700)
    assert np.array_equal(sec2["occupancy"]["r_elbow"]["occupied"], sec["occupancy"]["r_elbow"]["occupied"])


def test_prior_without_occupancy_is_refused():
    from ppp_toolkit.priors.plausibility import PlausibilityPrior
    from ppp_toolkit.skeleton import load_skeleton

    with pytest.raises(NotFittedError, match="occupancy"):
        PlausibilityPrior.from_sections({}, load_skeleton("h36m17"), source="old.h5")


def test_fit_prior_writes_the_plausibility_sections(tmp_path):
    """`fit_prior` runs the plausibility accumulator by default; the bundle round-trips through h5."""
    from ppp_toolkit.priors.bundle import load_prior
    from ppp_toolkit.priors.fit import fit_prior
    from ppp_toolkit.priors.plausibility import PlausibilityPrior
    from ppp_toolkit.simulate import synthetic_walk

    walk = synthetic_walk(600, seed=2)
    b = fit_prior([walk], walk.skeleton, hops=(1,), dims=[10], chunk_size=250)
    assert {"angles", "occupancy", "gmm", "bones"} <= set(b.sections)
    b.save(tmp_path / "p.h5")
    pp = PlausibilityPrior.from_bundle(load_prior(tmp_path / "p.h5"))
    assert pp.inside(pp.angles(walk.joints3d)).mean() > 0.99
    assert pp.params["min_count"] == 2 and pp.params["bin_deg"] == 10.0
    # --no-mirror reaches the accumulator through fit_prior's params
    nm = fit_prior([walk], walk.skeleton, hops=(1,), dims=[10], mirror=False)
    assert int(nm.sections["occupancy"]["r_knee"]["n_samples"]) == 600
