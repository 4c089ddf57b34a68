"""Heatmap files: round trip, validation of the crop bookkeeping, the benchmark renderer."""

from __future__ import annotations

import numpy as np
import pytest

from ppp_toolkit.errors import InputError
from ppp_toolkit.refine.data import (
    image_to_cells,
    joint_codes,
    read_heatmaps,
    validate_crops,
    write_heatmaps,
)


def _small(bench03, F=4):
    _, d = bench03
    return d.select(np.arange(F))


def test_round_trip(tmp_path, bench03):
    d = _small(bench03)
    for suf in (".npz", ".h5"):
        p = tmp_path / f"hm{suf}"
        write_heatmaps(p, d)
        e = read_heatmaps(p)
        np.testing.assert_allclose(e.heatmaps, d.heatmaps, atol=1e-3)  # float16 on disk
        np.testing.assert_array_equal(e.crop, d.crop)
        np.testing.assert_allclose(e.joints3d_gt, d.joints3d_gt, atol=1e-9)
        np.testing.assert_array_equal(e.keypoints2d_gt, d.keypoints2d_gt)
        assert e.features.shape == d.features.shape and e.skeleton.same_as(d.skeleton)
        assert e.rig.names == d.rig.names and "sim_errors" in e.extra


def test_size_disagreeing_with_crop_info(tmp_path, bench03):
    from ppp_toolkit.io.store import read_arrays, write_arrays

    d = _small(bench03)
    p = tmp_path / "hm.npz"
    write_heatmaps(p, d)
    a = read_arrays(p)
    a["heatmaps"] = a["heatmaps"][..., :24]  # 24 x 32 (W x H) heatmaps for the 32 x 32 crops
    write_arrays(tmp_path / "bad.npz", a)
    with pytest.raises(InputError, match="heatmap_size"):
        read_heatmaps(tmp_path / "bad.npz")
    del a["heatmap_size"]
    write_arrays(tmp_path / "bad2.npz", a)
    with pytest.raises(InputError, match="disagrees with the crop info"):
        read_heatmaps(tmp_path / "bad2.npz")
    a = read_arrays(p)
    a["crop"] = a["crop"][:, :3]
    write_arrays(tmp_path / "bad3.npz", a)
    with pytest.raises(InputError, match="key 'crop': expected shape"):
        read_heatmaps(tmp_path / "bad3.npz")


def test_validate_crops_messages():
    crop = np.array([[[0.0, 0.0, 64.0, 64.0], [10.0, 10.0, 10.0, 50.0]]])
    with pytest.raises(InputError, match="frame 0, view 1.*no area"):
        validate_crops(crop, (64, 64))
    with pytest.raises(InputError, match="aspect"):
        validate_crops(np.array([[[0.0, 0.0, 64.0, 48.0]]]), (64, 64))
    validate_crops(np.array([[[0.0, 0.0, 64.0, 48.0]]]), (48, 64))


def test_benchmark_peaks_and_features(bench03):
    pred, d = bench03
    H, W = d.hw
    # heatmap peak at the (clipped) detection, with the detection's confidence
    det = image_to_cells(d.keypoints2d, d.crop, H, W)
    f, v, j = np.argwhere(np.isfinite(det).all(-1) & (pred.confidence > 0.5))[0]
    i_peak = np.unravel_index(np.argmax(d.heatmaps[f, v, j]), (H, W))
    assert abs(i_peak[1] - det[f, v, j, 0]) <= 1 and abs(i_peak[0] - det[f, v, j, 1]) <= 1
    assert d.heatmaps[f, v, j].max() == pytest.approx(pred.confidence[f, v, j], abs=0.15)
    # the features carry joint j's code at its true location
    codes = joint_codes(17, d.features.shape[2])
    gt = np.rint(image_to_cells(d.keypoints2d_gt, d.crop, H, W)).astype(int)
    x, y = gt[f, v, j]
    sim = codes @ d.features[f, v, :, y, x]
    assert int(np.argmax(sim)) == j or sim[j] > 0.5


def test_joints3d_gt_beyond_the_world_bound_refused(tmp_path, bench03):
    """Issue 13: the same physical bound as every other reader of world coordinates."""
    from ppp_toolkit.io.store import read_arrays, write_arrays

    d = _small(bench03)
    p = tmp_path / "hm.npz"
    write_heatmaps(p, d)
    a = read_arrays(p)
    g = np.array(a["joints3d_gt"], float)
    g[2, 5] = 1e30
    a["joints3d_gt"] = g
    write_arrays(tmp_path / "far.npz", a)
    with pytest.raises(InputError, match=r"far\.npz: key 'joints3d_gt': frame 2, joint 5 .*exceeds the physical bound"):
        read_heatmaps(tmp_path / "far.npz")
