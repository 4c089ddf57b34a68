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
