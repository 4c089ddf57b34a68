"""Shared fixtures of the refine tests: small real-motion heatmap benchmarks (seconds).

Real poses: CMU subject 01 (train) and 03 (validation) from ``$PPP_DATA`` (skipped when
absent), projected through the Human3.6M S9 rig with the ``hard`` detector-error model,
rendered as 32 x 32 heatmaps with idealised 16-channel features.  numpy only (the
renderer needs no torch); the torch tests skip themselves with ``pytest.importorskip``.
"""

from __future__ import annotations

import numpy as np
import pytest


def _bench(data, subject: str, n_frames: int, seed: int, size: int = 32, noise: str = "hard"):
    from ppp_toolkit.io.calibration import read_h36m_json
    from ppp_toolkit.io.mocap import import_mocap
    from ppp_toolkit.refine.data import RenderParams, render_benchmark
    from ppp_toolkit.simulate import simulate_predictions

    poses = import_mocap([data / "cmu-asfamc" / subject], fps=4)
    idx = np.unique(np.linspace(0, poses.n_frames - 1, n_frames).astype(int))
    poses = poses.select(idx)
    rig = read_h36m_json(data / "cameras" / "h36m-camera-parameters.json", "S9")
    pred = simulate_predictions(poses, rig, noise, seed=seed)
    return pred, render_benchmark(pred, RenderParams(size=size, channels=16), seed=seed)


@pytest.fixture(scope="session")
def bench01(data):
    return _bench(data, "01", 48, seed=0)


@pytest.fixture(scope="session")
def bench03(data):
    return _bench(data, "03", 32, seed=1)


@pytest.fixture(scope="session")
def rig_s9(data):
    from ppp_toolkit.io.calibration import read_h36m_json

    return read_h36m_json(data / "cameras" / "h36m-camera-parameters.json", "S9")
