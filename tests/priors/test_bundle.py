"""The prior bundle: save/load round trip, nested sections, refusing non-priors and newer versions."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from ppp_toolkit.errors import InputError, NotFittedError
from ppp_toolkit.io.store import file_sha256, provenance, write_arrays
from ppp_toolkit.priors import bundle as bundle_mod
from ppp_toolkit.priors.bundle import FORMAT, FORMAT_VERSION, HopPCA, PriorBundle, load_prior
from ppp_toolkit.skeleton import load_skeleton


def hop_pca(sk, hop, D=6, seed=0) -> HopPCA:
    rng = np.random.default_rng(seed + hop)
    n = 3 * sk.C(hop).shape[0]
    Q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    ev = np.sort(rng.uniform(1, 100, D))[::-1]
    return HopPCA(hop, rng.normal(size=n), Q[:D], ev, ev / ev.sum() * 0.9, float(ev.sum() / 0.9), 1234)


def make_bundle() -> PriorBundle:
    sk = load_skeleton("h36m17")
    return PriorBundle(
        skeleton=sk,
        pca={s: hop_pca(sk, s) for s in (0, 1, 2)},
        dims={0: 4, 1: 5, 2: 6},
        lambdas={1: 0.25, 2: 1e-3},
        params={"hops": [0, 1, 2], "normalise": "canonical", "mirror": True, "nested": {"a": [1, 2]}},
        sections={
            "angles": {
                "joints": np.array(["r_elbow", "l_elbow"]),
                "occupancy": {"r_elbow": np.arange(12.0).reshape(3, 4), "l_elbow": np.ones((3, 4))},
                "bins": np.int64(36),
                "method": "spherical",
                "flags": np.array([True, False]),
            },
            "bones": {"mean_mm": np.linspace(100, 400, 16), "deep": {"er": {"still": {"x": np.zeros(2)}}}},
            "empty": {},
        },
        n_train_frames=67_890,
        provenance=provenance(command="ppp fit-prior", params={"seed": 0}, seed=0),
    )


def test_round_trip(tmp_path):
    b = make_bundle()
    p = tmp_path / "prior.h5"
    b.save(p)
    assert b.path == str(p)
    q = load_prior(p)
    assert q.skeleton.same_as(b.skeleton) and q.skeleton.name == "h36m17"
    assert q.hops == [0, 1, 2]
    for s in q.hops:
        a, c = q.pca[s], b.pca[s]
        for k in ("mean", "components", "explained_variance", "explained_variance_ratio"):
            assert np.array_equal(getattr(a, k), getattr(c, k)), (s, k)
        assert a.total_variance == c.total_variance and a.n_samples == c.n_samples and a.hop == s
    assert q.dims == b.dims and q.lambdas == b.lambdas and q.params == b.params
    assert q.n_train_frames == 67_890 and q.provenance == b.provenance and q.path == str(p)
    ang = q.section("angles")
    assert ang["joints"].tolist() == ["r_elbow", "l_elbow"]
    assert np.array_equal(ang["occupancy"]["r_elbow"], np.arange(12.0).reshape(3, 4))
    assert int(ang["bins"]) == 36 and ang["method"] == "spherical" and ang["flags"].tolist() == [True, False]
    assert np.array_equal(q.section("bones")["deep"]["er"]["still"]["x"], np.zeros(2))
    assert q.section("empty") == {}
    assert set(q.sections) == {"angles", "bones", "empty"}


def test_hop_truncation_and_errors(tmp_path):
    b = make_bundle()
    b.save(tmp_path / "p.h5")
    q = load_prior(tmp_path / "p.h5")
    assert q.hop(1).dim == 5  # dims default
    assert q.hop(1, D=3).components.shape == (3, 48)
    with pytest.raises(InputError, match="stores 6 components, asked for D = 9"):
        q.hop(2, D=9)
    with pytest.raises(InputError, match=r"no PCA for hop 3; available hops: \[0, 1, 2\]"):
        q.hop(3)
    with pytest.raises(NotFittedError, match="has no 'gmm' section"):
        q.section("gmm")


def test_identity(tmp_path):
    b = make_bundle()
    p = tmp_path / "p.h5"
    b.save(p)
    ident = load_prior(p).identity()
    assert ident["sha256"] == file_sha256(p) and ident["hops"] == [0, 1, 2] and ident["n_train_frames"] == 67_890
    assert PriorBundle(load_skeleton()).identity()["sha256"] is None


# ---------------------------------------------------------------------- refusing files
def test_refuses_files_that_are_not_priors(tmp_path):
    npz = tmp_path / "poses.npz"
    write_arrays(npz, {"joints3d": np.zeros((2, 17, 3)), "units": "mm"})
    with pytest.raises(InputError, match=r"poses\.npz: not a ppp prior bundle"):
        load_prior(npz)
    h5 = tmp_path / "poses.h5"
    write_arrays(h5, {"joints3d": np.zeros((2, 17, 3)), "units": "mm"})
    with pytest.raises(
        InputError, match=r"poses\.h5: not a ppp prior bundle \(attribute 'format' is None, expected 'ppp-prior'\)"
    ):
        load_prior(h5)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(InputError, match="'format' is 'something-else'"):
        load_prior(other)
    with pytest.raises(InputError, match="no such prior file"):
        load_prior(tmp_path / "missing.h5")
    txt = tmp_path / "x.h5"
    txt.write_text("hello")
    with pytest.raises(InputError, match="not a ppp prior bundle"):
        load_prior(txt)


def _patched(tmp_path, **attrs):
    p = tmp_path / "p.h5"
    make_bundle().save(p)
    with h5py.File(p, "a") as f:
        for k, v in attrs.items():
            if v is None:
                del f.attrs[k]
            else:
                f.attrs[k] = v
    return p


def test_refuses_newer_format_version(tmp_path):
    p = _patched(tmp_path, format_version=FORMAT_VERSION + 1)
    with pytest.raises(
        InputError, match=rf"format version {FORMAT_VERSION + 1} is newer than this toolkit understands.*upgrade"
    ):
        load_prior(p)


@pytest.mark.parametrize(
    "attrs,msg",
    [
        ({"format_version": None}, "no 'format_version'"),
        ({"format_version": 0}, "version 0 is not valid"),
        ({"format_version": "abc"}, "expected an integer"),
        ({"skeleton": "{broken"}, "attribute 'skeleton'.*not valid JSON"),
        ({"skeleton": None}, "no 'skeleton' attribute"),
        ({"params": "{broken"}, "attribute 'params' is not valid JSON"),
    ],
)
def test_refuses_damaged_bundles(tmp_path, attrs, msg):
    with pytest.raises(InputError, match=msg):
        load_prior(_patched(tmp_path, **attrs))


def test_refuses_damaged_pca_group(tmp_path):
    p = tmp_path / "p.h5"
    make_bundle().save(p)
    with h5py.File(p, "a") as f:
        del f["pca/hop1/components"]
    with pytest.raises(InputError, match="group 'pca/hop1'"):
        load_prior(p)
    make_bundle().save(p)
    with h5py.File(p, "a") as f:
        del f["pca/hop2/explained_variance"]
        f["pca/hop2/explained_variance"] = np.ones(3)
    with pytest.raises(InputError, match=r"pca/hop2.*explained_variance of shape \(6,\)"):
        load_prior(p)


# ---------------------------------------------------------------------- save validation
@pytest.mark.parametrize(
    "sections,msg",
    [
        ({"pca": {}}, "reserved"),
        ({"a/b": {}}, "names must be non-empty strings without '/'"),
        ({"angles": {"x": None}}, "'angles/x': None cannot be stored"),
        ({"angles": {"x": np.array([{"a": 1}], dtype=object)}}, "'angles/x': cannot store an object array"),
        ({"angles": [1, 2]}, "section 'angles': expected a dict"),
    ],
)
def test_save_rejects_bad_sections_and_writes_nothing(tmp_path, sections, msg):
    b = make_bundle()
    b.sections = sections
    with pytest.raises(InputError, match=msg):
        b.save(tmp_path / "p.h5")
    assert list(tmp_path.iterdir()) == []


def test_save_is_atomic(tmp_path, monkeypatch):
    p = tmp_path / "p.h5"
    make_bundle().save(p)
    before = p.read_bytes()

    def boom(g, d):
        raise RuntimeError("disk full")

    monkeypatch.setattr(bundle_mod, "_write_group", boom)
    with pytest.raises(RuntimeError):
        make_bundle().save(p)
    assert p.read_bytes() == before and [x.name for x in tmp_path.iterdir()] == ["p.h5"]


def test_format_attributes(tmp_path):
    p = tmp_path / "p.h5"
    make_bundle().save(p)
    with h5py.File(p, "r") as f:
        assert f.attrs["format"] == FORMAT and int(f.attrs["format_version"]) == FORMAT_VERSION
        assert set(f) == {"pca", "angles", "bones", "empty"} and set(f["pca"]) == {"hop0", "hop1", "hop2"}
        assert f["pca/hop1/components"].shape == (6, 48)


def test_default_prior():
    """The shipped default prior loads, or its absence is a clear InputError (built by a later step)."""
    try:
        b = load_prior(None)
    except InputError as e:
        assert "default prior" in str(e)
    else:
        assert b.skeleton.n_joints == 17 and b.hops
