"""fit_prior: canonical invariance, mirror augmentation, accumulator protocol, validation."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import DataError, InputError
from ppp_toolkit.priors.bundle import load_prior
from ppp_toolkit.priors.canonical import to_canonical
from ppp_toolkit.priors.fit import default_accumulators, fit_prior, mirror_canonical
from ppp_toolkit.simulate import synthetic_walk
from ppp_toolkit.skeleton import Skeleton
from ppp_toolkit.types import Poses


@pytest.fixture(scope="module")
def walk():
    return synthetic_walk(1500, seed=0)


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    R = np.zeros(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1
    return R


def _same_prior(a, b, D=10, atol=1e-6):
    for h in a.hops:
        pa, pb = a.pca[h], b.pca[h]
        np.testing.assert_allclose(pa.mean, pb.mean, atol=atol)
        np.testing.assert_allclose(pa.explained_variance, pb.explained_variance, rtol=1e-8, atol=1e-6)
        np.testing.assert_allclose(pa.components[:D], pb.components[:D], atol=atol)


def test_streaming_chunks_equal_one_shot(walk):
    a = fit_prior([walk], chunk_size=97)
    b = fit_prior([walk.joints3d[:700], walk.joints3d[700:]], chunk_size=100000)
    _same_prior(a, b, D=20, atol=1e-9)
    assert a.n_train_frames == b.n_train_frames == 1500


def test_rotating_training_poses_about_up_changes_nothing(walk):
    rng = np.random.default_rng(5)
    yaw = rng.uniform(0, 2 * np.pi, walk.n_frames)
    X = np.einsum("fij,fkj->fki", _rot_z(yaw), walk.joints3d) + rng.normal(0, 2000, (walk.n_frames, 1, 3))
    a = fit_prior([walk])
    b = fit_prior([X])
    _same_prior(a, b)


def test_hop1_mean_is_the_mean_bone_vector(walk):
    b = fit_prior([walk], mirror=False)
    Y, _ = to_canonical(walk.joints3d, walk.skeleton)
    sk = walk.skeleton
    bones = Y[:, sk.bones[:, 1]] - Y[:, sk.bones[:, 0]]
    np.testing.assert_allclose(b.pca[1].mean, bones.mean(0).reshape(-1), atol=1e-9)
    np.testing.assert_allclose(b.pca[0].mean[:3], 0, atol=1e-12)  # root-relative


def test_mirror_doubles_frames_and_symmetrises(walk):
    sk = walk.skeleton
    on = fit_prior([walk], mirror=True)
    off = fit_prior([walk], mirror=False)
    assert on.n_train_frames == off.n_train_frames == walk.n_frames
    assert on.pca[0].n_samples == 2 * walk.n_frames and off.pca[0].n_samples == walk.n_frames
    m = on.pca[0].mean.reshape(sk.n_joints, 3)
    perm = sk.mirror_permutation
    np.testing.assert_allclose(m[perm] * [-1, 1, 1], m, atol=1e-9)  # the mean pose is its own mirror
    assert on.params["mirror"] is True and off.params["mirror"] is False
    Y, _ = to_canonical(walk.joints3d[:10], sk)
    np.testing.assert_allclose(mirror_canonical(mirror_canonical(Y, sk), sk), Y, atol=0)
    # a mirrored pose still faces +y: its canonical frame is the identity
    Ym = mirror_canonical(Y, sk)
    Y2, R2 = to_canonical(Ym, sk)
    np.testing.assert_allclose(Y2, Ym, atol=1e-9)


def test_nan_frames_are_dropped_and_counted(walk):
    X = walk.joints3d.copy()
    X[[3, 10, 11], 5] = np.nan
    b = fit_prior([X])
    assert b.n_train_frames == walk.n_frames - 3
    assert b.params["n_dropped_frames"] == 3 and b.params["n_input_frames"] == walk.n_frames
    assert np.all(np.isfinite(b.pca[0].components))


class Recorder:
    def __init__(self, wants_mirrored=False):
        self.wants_mirrored = wants_mirrored
        self.n = 0
        self.calls = []

    def update(self, world, canonical):
        assert world.shape == canonical.shape
        self.calls.append((world.copy(), canonical.copy()))
        self.n += len(world)

    def finalize(self):
        return {"recorder": {"n": np.int64(self.n), "note": "test"}}


def test_extra_accumulators_get_frames_and_sections(walk, tmp_path):
    plain, mirrored = Recorder(), Recorder(wants_mirrored=True)
    b = fit_prior([walk], extra_accumulators=[plain], chunk_size=400)
    assert plain.n == walk.n_frames and len(plain.calls) == 4
    assert b.sections["recorder"]["n"] == walk.n_frames
    w, c = plain.calls[0]
    np.testing.assert_allclose(to_canonical(w, walk.skeleton)[0], c, atol=1e-9)
    fit_prior([walk], extra_accumulators=[mirrored], chunk_size=400)
    assert mirrored.n == 2 * walk.n_frames
    w, c = mirrored.calls[0]
    np.testing.assert_allclose(to_canonical(w, walk.skeleton)[0], c, atol=1e-6)  # mirrored world rows match
    b.save(tmp_path / "p.h5")
    back = load_prior(tmp_path / "p.h5")
    assert int(back.sections["recorder"]["n"]) == walk.n_frames
    assert default_accumulators(walk.skeleton, {}) == [] or all(
        hasattr(a, "finalize") for a in default_accumulators(walk.skeleton, {})
    )


def test_bundle_round_trip(walk, tmp_path):
    b = fit_prior([walk], hops=(1, 2), dims=[12, 9], lambdas=[2.0, 3.0], extra_accumulators=[])
    b.save(tmp_path / "p.h5")
    back = load_prior(tmp_path / "p.h5")
    assert back.hops == [1, 2] and back.dims == {1: 12, 2: 9} and back.lambdas == {1: 2.0, 2: 3.0}
    assert back.n_train_frames == walk.n_frames
    assert back.pca[1].components.shape == (48, 48)  # every component stored
    assert back.hop(1).dim == 12 and back.hop(1, D=30).dim == 30
    assert back.params["up"] == [0.0, 0.0, 1.0] and "canonical_frame" in back.params
    np.testing.assert_array_equal(back.pca[2].components, b.pca[2].components)


def test_other_up_axis(walk):
    """Poses in a y-up world with up='y' give the same prior as the z-up originals."""
    Q = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # z -> y
    a = fit_prior([walk])
    b = fit_prior([walk.joints3d @ Q.T], up="y")
    _same_prior(a, b)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"dims": [25, 20]}, "2 value\\(s\\) given for 3 hop"),
        ({"dims": [52, 20, 15]}, "D = 52 exceeds the feature size 3K = 51"),
        ({"lambdas": [1, 2]}, "lambdas"),
        ({"lambdas": [1, -2, 1]}, "lambdas: hop 1"),
        ({"hops": []}, "at least one hop"),
        ({"hops": [0, 0]}, "each hop at most once"),
        ({"hops": [9]}, "no joint pairs at hop 9"),
        ({"up": "auto"}, "auto"),
        ({"up": "w"}, "up"),
    ],
)
def test_bad_parameters(walk, kw, match):
    with pytest.raises(InputError, match=match):
        fit_prior([walk], **kw)


def test_other_skeleton_and_no_frames(walk):
    other = Skeleton("tiny", ("a", "b", "c"), (-1, 0, 1), frame={})
    bad = Poses(np.zeros((5, 3, 3)), other)
    with pytest.raises(InputError, match="skeleton 'tiny'"):
        fit_prior([bad])
    with pytest.raises(InputError, match=r"expected joints3d \(F, 17, 3\)"):
        fit_prior([np.zeros((5, 3, 3))])
    with pytest.raises(DataError, match="no usable training frames"):
        fit_prior([np.zeros((0, 17, 3))])
    with pytest.raises(DataError, match="no usable training frames"):
        fit_prior([np.full((4, 17, 3), np.nan)])
    with pytest.raises(DataError):
        fit_prior([])


def test_default_prior_is_shipped():
    b = load_prior(None)
    assert b.skeleton.name == "h36m17"
    assert b.hops == [0, 1, 2]
    assert all(b.pca[h].components.shape[0] == b.pca[h].components.shape[1] for h in b.hops)
    assert b.n_train_frames > 10000 and b.params["mirror"] is True
    # the paper's dimensions D = 25/20/15 keep > 95% of the training variance of every hop
    # (the tuned defaults in b.dims may be smaller: they are chosen for accuracy, not variance)
    for h, D in zip(b.hops, (25, 20, 15)):
        assert b.pca[h].explained_variance_ratio[:D].sum() > 0.95
        assert 1 <= b.dims[h] <= b.pca[h].components.shape[0]
    # defaults tuned on subject 03 are stored with the prior
    assert set(b.lambdas) == set(b.hops) and all(v >= 0 for v in b.lambdas.values())
