"""Streamed reads (issue 16 item 0): what a frame source reads and skips."""

from __future__ import annotations

import numpy as np

from ppp_toolkit.io.store import write_arrays
from ppp_toolkit.stream import FrameSource


def test_skipped_per_frame_keys_are_not_read(tmp_path):
    F = 300
    rng = np.random.default_rng(0)
    path = tmp_path / "p.h5"
    write_arrays(
        path,
        {
            "keypoints2d": rng.normal(size=(F, 2, 3, 2)),
            "keypoints2d_gt": np.full((F, 2, 3, 2), np.inf),  # not even valid: never read
            "confidence": np.ones((F, 2, 3)),
            "subject": np.array(["S1"] * F),
            "K": np.eye(3)[None].repeat(2, 0),
        },
    )
    full = FrameSource(path, "predictions")
    src = FrameSource(path, "predictions", skip=("keypoints2d_gt", "keypoints2d", "nope"))
    assert "keypoints2d_gt" in full.frame_keys and "keypoints2d_gt" not in src.frame_keys
    assert "keypoints2d" in src.frame_keys  # the main key is always read
    a = src.arrays(slice(10, 20))
    assert "keypoints2d_gt" not in a and set(a) == set(full.arrays(slice(10, 20))) - {"keypoints2d_gt"}
    assert np.array_equal(a["keypoints2d"], full.arrays(slice(10, 20))["keypoints2d"])


def test_rows_of_compressed_and_plain_datasets_read_without_the_file_chunk_cache(tmp_path):
    import h5py

    from ppp_toolkit.stream import read_frames

    rng = np.random.default_rng(1)
    F = 2000
    x = rng.normal(size=(F, 4, 3, 2))
    x[rng.random(x.shape) < 0.1] = np.nan
    with h5py.File(tmp_path / "z.h5", "w") as f:
        f.create_dataset("plain", data=x, chunks=(97, 4, 3, 2))
        f.create_dataset("gz", data=x, chunks=(97, 4, 3, 2), compression="gzip", shuffle=True)
        f.create_dataset("whole", data=x)
    idx = np.unique(rng.integers(0, F, 300))
    for sel in (slice(0, F), slice(150, 1733), idx, idx[idx < 400]):
        got = read_frames(tmp_path / "z.h5", ["plain", "gz", "whole"], sel, F)
        for k in ("plain", "gz", "whole"):
            assert np.array_equal(got[k], x[sel], equal_nan=True), k
