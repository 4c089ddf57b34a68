"""Shared fixtures: the real data folder (``$PPP_DATA`` or ``../shared/data``)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def pytest_configure(config):
    # big inputs' digests are kept between runs (io/store: ~/.cache/ppp_toolkit by default): the
    # tests' (and their subprocesses') go to a folder of this run, not the user's cache
    if not os.environ.get("PPP_DIGEST_CACHE"):
        import tempfile

        os.environ["PPP_DIGEST_CACHE"] = tempfile.mkdtemp(prefix="ppp-test-digests-")


def data_dir() -> Path:
    return Path(os.environ.get("PPP_DATA", ROOT.parent / "shared" / "data")).resolve()


@pytest.fixture(scope="session")
def data() -> Path:
    d = data_dir()
    if not (d / "README.md").exists():
        pytest.skip(f"real data not found at {d} (set PPP_DATA)")
    return d
