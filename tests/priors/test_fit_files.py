"""fit-prior over poses files (ppp_toolkit.prior_files): chunk tasks read h5 frame ranges, the
moment sums combine in task order, and the bundle is bit for bit the in-memory fit's, local or
on a Dask LocalCluster; a corrupt chunk names the file and the frame range."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.io.formats import write_poses
from ppp_toolkit.prior_files import fit_prior_files, prior_tasks
from ppp_toolkit.priors.fit import default_accumulators, fit_prior
from ppp_toolkit.simulate import synthetic_walk

#: a small GMM search keeps the fits short; the same params go to both paths
ACC = {"mirror": True, "gmm_max_components": 2, "bone_reservoir": 500, "gmm_max_samples": 2000}


def _arrays(b) -> dict:
    out = {f"pca{h}/{k}": np.asarray(getattr(b.pca[h], k)) for h in b.pca for k in ("mean", "components")}
    out.update({f"pca{h}/var": np.asarray(b.pca[h].explained_variance) for h in b.pca})

    def flat(d, pre):
        for k, v in d.items():
            if isinstance(v, dict):
                flat(v, pre + k + "/")
            else:
                out[pre + k] = v

    flat(b.sections, "")
    return out


def assert_same_bundle(a, b):
    x, y = _arrays(a), _arrays(b)
    assert x.keys() == y.keys()
    for k in x:
        if isinstance(x[k], str):
            assert x[k] == y[k], k
        else:
            assert np.array_equal(np.asarray(x[k]), np.asarray(y[k])), k  # bit for bit
    assert a.dims == b.dims and a.n_train_frames == b.n_train_frames
    assert {k: v for k, v in a.params.items()} == {k: v for k, v in b.params.items()}


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fitfiles")
    w1, w2 = synthetic_walk(700, seed=1), synthetic_walk(450, seed=2)
    j = w1.joints3d.copy()
    j[3, 5] = np.nan  # a dropped frame inside the first chunk
    w1 = type(w1)(**{**vars(w1), "joints3d": j})
    write_poses(d / "a.h5", w1)
    write_poses(d / "b.npz", w2)
    write_poses(d / "c.h5", w2)
    return d, w1, w2


def _reference(sources, sk, chunk):
    return fit_prior(sources, sk, chunk_size=chunk, extra_accumulators=default_accumulators(sk, ACC))


def test_tasks_are_frame_ranges(files):
    d, w1, w2 = files
    assert prior_tasks([d / "a.h5", d / "b.npz"], 300) == [
        (str(d / "a.h5"), 0, 300),
        (str(d / "a.h5"), 300, 600),
        (str(d / "a.h5"), 600, 700),
        (str(d / "b.npz"), None, None),
    ]


def test_files_equal_in_memory_fit_bit_for_bit(files):
    d, w1, w2 = files
    ref = _reference([w1, w2, w2], w1.skeleton, 128)
    seen = []
    got = fit_prior_files(
        [d / "a.h5", d / "b.npz", d / "c.h5"],
        w1.skeleton,
        chunk_size=128,
        accumulator_params=ACC,
        progress=lambda done, total: seen.append((done, total)),
    )
    assert_same_bundle(ref, got)
    assert got.params["n_dropped_frames"] == 1
    assert got.provenance["engine"] == {"engine": "local", "workers": 1, "threads": 1, "scheduler": None}
    assert seen[-1][0] == 700 + 450 + 450 and seen[0] == (128, 700 + 450)  # npz frames count once read


def test_corrupt_h5_chunk_names_file_and_frames(files, tmp_path):
    d, w1, _ = files
    bad = tmp_path / "bad.h5"
    write_poses(bad, w1)
    with h5py.File(bad, "r+") as f:  # rewrite joints3d as gzip chunks of 100 frames, then break one
        data = f["joints3d"][()]
        del f["joints3d"]
        f.create_dataset("joints3d", data=data, chunks=(100, 17, 3), compression="gzip")
    with h5py.File(bad, "r") as f:
        info = f["joints3d"].id.get_chunk_info_by_coord((300, 0, 0))
    with open(bad, "r+b") as fh:
        fh.seek(info.byte_offset + 4)
        fh.write(b"\xff" * 16)
    out = tmp_path / "prior.h5"
    with pytest.raises(InputError) as exc:
        fit_prior_files([d / "a.h5", bad], w1.skeleton, chunk_size=128, accumulator_params=ACC)
    msg = str(exc.value)
    assert msg.startswith(f"{bad}: key 'joints3d': cannot read frames 256-383 ("), msg
    assert msg.endswith("the file is truncated or corrupt"), msg
    assert "\n" not in msg and not out.exists()


distributed = pytest.importorskip("distributed", reason="the [dask] extra is not installed")


def test_dask_engine_same_bundle(files):
    from ppp_toolkit.engine import get_engine

    d, w1, w2 = files
    ref = _reference([w1, w2], w1.skeleton, 100)
    with get_engine("dask", workers=2) as eng:
        got = fit_prior_files([d / "a.h5", d / "c.h5"], w1.skeleton, chunk_size=100, engine=eng, accumulator_params=ACC)
    assert_same_bundle(ref, got)
    assert got.provenance["engine"]["engine"] == "dask" and got.provenance["engine"]["workers"] == 2
