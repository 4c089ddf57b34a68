"""ppp_toolkit.engine: the local engine (in-process, in order, lazy) and the dask engine
(LocalCluster of worker processes, sliding window, results in task order, errors raised again)."""

from __future__ import annotations

import builtins
import sys

import numpy as np
import pytest

from ppp_toolkit import engine as eng
from ppp_toolkit.errors import InputError, MissingDependencyError


def _square(x):
    return x * x


def _chunk_sum(task):
    """A task as the commands use them: (seed, frame range) -> a small result."""
    seed, (a, b) = task
    rng = np.random.default_rng(seed)
    return float(rng.standard_normal(b)[a:b].sum())


def _fail_on_three(x):
    if x == 3:
        raise InputError(f"file.h5: frames {x * 10}-{x * 10 + 10}: corrupt chunk")
    return x


def test_local_in_order_and_lazy():
    seen = []

    def tasks():
        for i in range(5):
            seen.append(i)
            yield i

    with eng.get_engine() as e:
        assert isinstance(e, eng.LocalEngine)
        it = e.map(_square, tasks())
        assert seen == []  # nothing runs before the first result is asked for
        assert next(it) == 0 and seen == [0]
        assert list(it) == [1, 4, 9, 16]
        assert e.describe() == {"engine": "local", "workers": 1, "threads": 1, "scheduler": None}


def test_local_error_propagates_unchanged():
    e = eng.get_engine("local")
    out = []
    with pytest.raises(InputError, match=r"^file.h5: frames 30-40: corrupt chunk$"):
        for r in e.map(_fail_on_three, range(6)):
            out.append(r)
    assert out == [0, 1, 2]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"name": "x"}, "engine: expected one of local, dask, got 'x'"),
        ({"name": "local", "scheduler": "tcp://h:8786"}, "scheduler: needs engine 'dask'"),
        ({"name": "local", "workers": 4}, "workers: the local engine runs in this process on 1 worker, got 4"),
        ({"name": "dask", "workers": 0}, "workers: expected a whole number >= 1, got 0"),
        ({"name": "local", "workers": True}, "workers: expected a whole number >= 1, got True"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(InputError) as exc:
        eng.get_engine(**kwargs)
    assert str(exc.value).startswith(message)
    assert "\n" not in str(exc.value)


def test_bad_window():
    with pytest.raises(InputError, match=r"^window: expected a whole number >= 1, got 0$"):
        eng.get_engine().map(_square, [1], window=0)


def test_local_workers_one_is_fine():
    assert list(eng.get_engine("local", workers=1).map(_square, [2, 3])) == [4, 9]


def test_enum_name_accepted():
    import enum

    class E(str, enum.Enum):
        local = "local"

    assert isinstance(eng.get_engine(E.local), eng.LocalEngine)


def test_dask_missing_is_one_clear_line(monkeypatch):
    real_import = builtins.__import__

    def fake_import(name, *a, **k):
        if name == "distributed" or name.startswith("distributed.") or name == "dask":
            raise ImportError(f"No module named {name!r}")
        return real_import(name, *a, **k)

    monkeypatch.delitem(sys.modules, "distributed", raising=False)
    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(MissingDependencyError) as exc:
        eng.get_engine("dask")
    assert str(exc.value) == (
        "dask is not installed: --engine dask needs the [dask] extra: pip install 'ppp_toolkit[dask]'"
    )


def test_cli_without_dask_one_line_exit_1(monkeypatch, tmp_path):
    """ppp ... --engine dask where dask is not installed: one line naming the extra, exit 1, nothing written."""
    from typer.testing import CliRunner

    from ppp_toolkit.cli.main import app
    from ppp_toolkit.io.formats import write_poses
    from ppp_toolkit.simulate import synthetic_walk

    write_poses(tmp_path / "p.h5", synthetic_walk(50, seed=0))
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    r = CliRunner().invoke(
        app, ["fit-prior", str(tmp_path / "p.h5"), "--out", str(tmp_path / "b.h5"), "--engine", "dask"]
    )
    assert r.exit_code == 1, r.output
    assert r.output.strip() == (
        "error: dask is not installed: --engine dask needs the [dask] extra: pip install 'ppp_toolkit[dask]'"
    )
    assert not (tmp_path / "b.h5").exists()


# ---- the dask engine on a LocalCluster of 2 worker processes (one cluster for the module) ----

distributed = pytest.importorskip("distributed", reason="the [dask] extra is not installed")


@pytest.fixture(scope="module")
def dask_engine():
    with eng.get_engine("dask", workers=2) as e:
        yield e


def test_dask_same_results_in_order(dask_engine):
    tasks = [(s, (s % 7, 50 + s)) for s in range(23)]
    local = list(eng.get_engine().map(_chunk_sum, tasks))
    assert list(dask_engine.map(_chunk_sum, tasks, window=3)) == local  # bit-identical floats, same order
    assert list(dask_engine.map(_chunk_sum, iter(tasks))) == local  # a generator of tasks, default window


def test_dask_describe(dask_engine):
    d = dask_engine.describe()
    assert d["engine"] == "dask" and d["workers"] == 2 and d["threads"] == 2 and d["cluster"] == "local"
    assert d["scheduler"].startswith(("tcp://", "inproc://"))


def _trim_env(_):
    import os

    return os.environ.get("MALLOC_TRIM_THRESHOLD_")


def test_dask_local_cluster_workers_keep_glibc_malloc_trimming(dask_engine):
    """The LocalCluster's workers do not get dask's MALLOC_TRIM_THRESHOLD_=65536 (engine.NO_WORKER_ENV)."""
    import os

    if "MALLOC_TRIM_THRESHOLD_" in os.environ:  # inherited from this process (set by the user or an earlier nanny)
        pytest.skip("MALLOC_TRIM_THRESHOLD_ is set in this process: the workers inherit it")
    assert list(dask_engine.map(_trim_env, range(2))) == [None, None]


def test_dask_window_bounds_tasks_in_flight(dask_engine):
    """With window=2, the third task is only submitted after the first result was taken."""
    submitted = []

    def tasks():
        for i in range(6):
            submitted.append(i)
            yield i

    it = dask_engine.map(_square, tasks(), window=2)
    assert next(it) == 0
    assert submitted == [0, 1, 2]  # two in flight, then one more once the first was yielded
    assert list(it) == [1, 4, 9, 16, 25]


def test_dask_error_raised_again_and_rest_cancelled(dask_engine):
    out = []
    with pytest.raises(InputError, match=r"^file.h5: frames 30-40: corrupt chunk$"):
        for r in dask_engine.map(_fail_on_three, range(8), window=2):
            out.append(r)
    assert out == [0, 1, 2]
    # the engine still works after a failed map
    assert list(dask_engine.map(_square, range(3))) == [0, 1, 4]


def test_dask_scheduler_address(dask_engine):
    """A second client on the running cluster's address (how --scheduler is used)."""
    address = dask_engine.describe()["scheduler"]
    with eng.get_engine("dask", scheduler=address, workers=2) as e:
        assert e.describe()["cluster"] == "external" and e.describe()["workers"] == 2
        assert list(e.map(_square, range(4))) == [0, 1, 4, 9]


def test_dask_unreachable_scheduler():
    with pytest.raises(InputError, match=r"^scheduler: cannot connect to 'tcp://127.0.0.1:1'"):
        eng.DaskEngine(scheduler="tcp://127.0.0.1:1", wait_s=1.0)
