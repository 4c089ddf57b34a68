"""The public API: ``from ppp_toolkit import ...`` and the README's Python example, executed."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import ppp_toolkit

ROOT = Path(__file__).resolve().parents[1]


def test_every_public_name_resolves():
    for name in ppp_toolkit.__all__:
        assert getattr(ppp_toolkit, name) is not None, name
    with pytest.raises(AttributeError):
        ppp_toolkit.no_such_thing  # noqa: B018


def test_readme_python_example_runs(data, capsys):
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    code = code.replace('Path("../shared/data/pose2sim-demo")', repr(str(data / "pose2sim-demo")).join(["Path(", ")"]))
    ns: dict = {}
    exec(compile(code, "README.md (Python API)", "exec"), ns)
    res, at, paper, res2, preds = ns["res"], ns["at"], ns["paper"], ns["res2"], ns["preds"]
    assert res.poses.shape == (100, 17, 3) and np.isfinite(res.poses).all()
    assert res.params["method"] == "ht" and at.params["robust"] is True
    assert paper.params["ppca_beta"] == 0.0 and paper.params["adapt"]["enabled"] is False
    # numpy-in equals the Predictions path for the same points
    ref = ppp_toolkit.triangulate(preds, method="at")
    np.testing.assert_allclose(res2.poses, ref.poses, atol=1e-9)
    out = capsys.readouterr().out.split("\n")
    assert out[0].startswith("(100, 17, 3)")
    assert 0.0 <= float(out[1]) <= 1.0


def test_triangulate_points_single_frame_and_bad_shapes():
    """One frame seen by a distorted 4-camera ring: LT from plain arrays recovers it exactly."""
    from ppp_toolkit.errors import InputError
    from tests.triangulation.tri_synth import distorted_ring

    rig = distorted_ring()
    X = np.random.default_rng(0).normal(0, 200, (17, 3)) + np.array([0, 0, 1000.0])
    uv = rig.project(X)  # (V, J, 2)
    r = ppp_toolkit.triangulate_points(uv, rig, method="lt")
    assert r.poses.shape == (1, 17, 3)
    np.testing.assert_allclose(r.poses[0], X, atol=1e-6)
    r = ppp_toolkit.triangulate_points(uv[None], list(rig.cameras), np.ones((1, 4, 17)), method="at")
    np.testing.assert_allclose(r.poses[0], X, atol=1e-6)
    with pytest.raises(InputError, match="points"):
        ppp_toolkit.triangulate_points(uv[..., 0], rig)
    with pytest.raises(InputError, match="confidence"):
        ppp_toolkit.triangulate_points(uv, rig, np.ones((3, 5)))
