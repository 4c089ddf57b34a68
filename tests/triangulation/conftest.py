"""Fixtures of the triangulation tests (helpers in ``tri_synth.py``)."""

from __future__ import annotations

import pytest

from ppp_toolkit.skeleton import load_skeleton

from .tri_synth import distorted_ring, make_prior, place, predictions, subspace_poses


@pytest.fixture(scope="session")
def skel():
    return load_skeleton("h36m17")


@pytest.fixture(scope="session")
def scene(skel):
    """(predictions, prior, gt) with GT in the prior's subspace, a distorted 4-view rig."""
    train, _ = subspace_poses(skel, 400, rank=6, seed=1)
    prior = make_prior(skel, train, {0: 8, 1: 8, 2: 8}, {0: 0.05, 1: 0.02, 2: 0.02})
    gt_c, _ = subspace_poses(skel, 60, rank=6, seed=1, coef_seed=7)  # same subspace, new poses
    X = place(gt_c, seed=2)
    return predictions(X, distorted_ring(), skel, seed=3), prior, X


@pytest.fixture(params=["numba", "numpy"])
def backend(request, monkeypatch):
    """Run a test with each backend of ``triangulate`` as the default (the test modules
    that use it say ``pytestmark = pytest.mark.usefixtures("backend")``)."""
    monkeypatch.setenv("PPP_BACKEND", request.param)  # TriangulationConfig's default backend
    return request.param
