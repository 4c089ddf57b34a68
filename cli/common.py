"""Shared CLI plumbing: consoles, error mapping, small parsers.

Every command body runs inside :func:`guard`, which turns a library
:class:`~ppp_toolkit.errors.PPPError` into one red line on stderr and its exit code
(1 bad input / data, 3 failed check), with no traceback unless ``--debug`` was given.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from ppp_toolkit.errors import PPPError

console = Console()
err_console = Console(stderr=True)
STATE = {"debug": False}


def die(message: str, code: int = 1):
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, markup=True, soft_wrap=True)
    raise typer.Exit(code=code)


def _command_params() -> dict:
    """``{name or flag: (flag, is_path)}`` of the running command's options (from the click
    context); ``is_path``: the option's value is a path (its errors are about a file)."""
    from pathlib import Path

    from typer._click.globals import get_current_context

    ctx = get_current_context(silent=True)
    out: dict = {}
    if ctx is None:
        return out
    for p in ctx.command.params:
        if not p.name or getattr(p, "param_type_name", "") != "option":
            continue  # an argument's name is not a flag: its messages name the file
        longs = [o for o in p.opts if o.startswith("--")]
        flag = longs[0] if longs else p.opts[0]
        v = ctx.params.get(p.name)
        is_path = isinstance(v, Path) or (isinstance(v, (list, tuple)) and any(isinstance(x, Path) for x in v))
        out[p.name] = (flag, is_path)
        for o in p.opts:
            out.setdefault(o, (flag, is_path))
    return out


def _render(msg: str, flags: dict | None, code: int) -> tuple[str, int]:
    """Show library parameter names as the command's flags; an error about an option's value
    (``--flag: ...``, a non-path option) is a usage error: exit 2."""
    import re

    if code != 1:
        return msg, code
    # a head of several words listed in ``flags`` ("PCK threshold must be ...") or one word
    multi = [k for k in (flags or {}) if " " in k and msg.startswith(k + " ")]
    m = re.match(r"([A-Za-z_][\w-]*|--[\w-]+)(:| )", msg)
    if multi:
        head = max(multi, key=len)
    elif m is not None:
        head = m.group(1)
    else:
        return msg, code
    params = _command_params()
    flag = (flags or {}).get(head)
    is_path = False
    if head in params:
        f, is_path = params[head]
        flag = flag or f
    elif flag is not None and flag in params:
        is_path = params[flag][1]
    if flag is None:
        return msg, code
    msg = flag + msg[len(head) :]
    if not is_path:  # about an option's value (--fps: ..., --fps must be > 0): a usage error
        code = 2
    return msg, code


def _os_message(e: BaseException) -> str:
    """One line naming the user's path (a temporary file is shown as its target)."""
    from ppp_toolkit.io.atomic import user_path

    if isinstance(e, MemoryError):
        detail = str(e).strip().splitlines()[0] if str(e).strip() else "the input is too large"
        return f"out of memory: {detail}"
    fn = getattr(e, "filename", None)
    strerror = getattr(e, "strerror", None)
    if isinstance(e, IsADirectoryError):
        strerror = "is a directory"
    if fn is not None and strerror:
        return user_path(f"{fn}: {strerror}")
    text = user_path(str(e)).strip().splitlines()
    return text[0] if text else type(e).__name__


def print_input_error(r, flags: dict | None) -> None:
    """One red line for a failed input of a batch (``--out-dir``; ``r`` a :class:`ppp_toolkit.batch.FileResult`),
    naming the input, the library's parameters mapped to the command's ``flags``."""
    from rich.markup import escape

    msg = _render(r.error or "", flags, 1)[0]
    msg = msg if msg.startswith(r.input) else f"{r.input}: {msg}"
    err_console.print(f"[bold red]error:[/] {escape(msg)}", highlight=False, soft_wrap=True)


def exit_if_failed(res, what: str) -> None:
    """After a batch: exit 1 naming the failed inputs (``what`` says what they did not get)."""
    from rich.markup import escape

    if res.failed:
        names = ", ".join(r.input for r in res.failed)
        die(escape(f"{len(res.failed)} of {len(res.results)} input(s) failed, {what}: {names}"), 1)


def announce_compile(backend: str = "numba") -> None:
    """Before a run whose compiled kernels are not in numba's disk cache yet, say so (one line,
    printed, not a spinner: it must show in a log too)."""
    if backend == "numba":
        from ppp_toolkit.triangulation.kernels import cache_ready

        if cache_ready() is False:
            console.print("compiling the triangulation kernels (first run only, ~15 s) ...")


@contextlib.contextmanager
def guard(flags: dict | None = None):
    """Map library errors to a one-line message and an exit code.  ``flags`` maps library
    parameter names to the command's flags: a message that starts with ``name:`` is shown
    with the flag (``min_views: ...`` -> ``--min-views: ...``); names of the command's own
    parameters are mapped without being listed.  An error about an option's value is a usage
    error (exit 2), one about a file exit 1; every ``OSError`` / ``MemoryError`` is one line
    naming the user's path, exit 1; Ctrl-C exits 130.  A command with ``--compress`` (see
    :data:`CompressOption`) writes its npz / h5 outputs compressed inside the block."""
    with _compress_from_options():
        try:
            yield
        except typer.Exit:
            raise
        except PPPError as e:
            if STATE["debug"]:
                raise
            msg, code = _render(str(e), flags, e.exit_code)
            die(_escape("; ".join(x.strip() for x in msg.strip().splitlines()) or type(e).__name__), code)
        except (OSError, MemoryError) as e:
            if STATE["debug"]:
                raise
            die(_escape(_os_message(e)), 1)
        except KeyboardInterrupt:
            die("interrupted", 130)
        except Exception as e:  # noqa: BLE001 (last resort: a bug, shown as one line; --debug shows the traceback)
            if STATE["debug"]:
                raise
            text = "; ".join(x.strip() for x in user_path_text(e).splitlines() if x.strip())
            die(_escape(f"unexpected error ({type(e).__name__}: {text}); rerun with --debug for the traceback"), 1)


def user_path_text(e: BaseException) -> str:
    from ppp_toolkit.io.atomic import user_path

    return user_path(str(e))


def guarded(fn):
    """Decorator form of :func:`guard` for command functions."""

    @functools.wraps(fn)
    def wrapper(*a, **k):
        with guard(getattr(fn, "FLAGS", None)):
            return fn(*a, **k)

    return wrapper


@contextlib.contextmanager
def _compress_from_options():
    """The running command's ``--compress`` (when it has the option and it was given) as the
    default of every npz / h5 writer, for the command's body only."""
    from typer._click.globals import get_current_context

    from ppp_toolkit.io import store

    ctx = get_current_context(silent=True)
    if ctx is None or ctx.params.get("compress") is not True:
        yield
        return
    store.set_default_compress(True)
    try:
        yield
    finally:
        store.set_default_compress(None)


#: ``--compress`` of the commands that write npz / h5 files (triangulate, simulate,
#: import-mocap): :func:`guard` applies it to every writer of the command
CompressOption = Annotated[
    bool,
    typer.Option(
        "--compress", help="Compress the npz/h5 output (smaller, slower to write; default: $PPP_COMPRESS or off)."
    ),
]


# options shared by the commands that read predictions (triangulate, validate): one definition each
PriorOption = Annotated[
    Optional[Path],
    typer.Option("--prior", help="Prior bundle (.h5) for HT (default: the prior shipped with the package)."),
]
RigOption = Annotated[
    Optional[Path],
    typer.Option(
        "--rig", help="Detector input only: the calibration (TOML, EasyMocap, OpenCV, H36M), cameras in input order."
    ),
]
KeypointsOption = Annotated[
    Optional[str],
    typer.Option(
        "--keypoints",
        help="Detector input only: its layout (`ppp layouts`) or a layout JSON; default body25b for OpenPose, auto for MMPose.",
    ),
]
SourceOption = Annotated[
    str,
    typer.Option(
        "--from",
        help="Detector input: openpose, mmpose, dlc (DeepLabCut), sleap, or auto (from the files; default).",
    ),
]
JointMapOption = Annotated[
    Optional[str],
    typer.Option(
        "--joint-map", help="DeepLabCut/SLEAP input: body-part names -> joints (a joint map JSON or a layout)."
    ),
]
SkeletonOption = Annotated[
    str,
    typer.Option("--skeleton", help="Detector input only: h36m17 (needed by HT) or native (the detector's joints)."),
]
FpsOption = Annotated[float, typer.Option("--fps", help="Detector input only: frame rate of the recording.")]
ThreadsOption = Annotated[
    int,
    typer.Option(
        "--threads", help="CPU threads of the compiled kernels (0 = every core); the result does not depend on it."
    ),
]


def choices(name: str, values) -> type:
    """A str Enum of ``values`` for a Typer option: a value outside it is a usage error
    (exit 2) that lists the choices."""
    import enum

    return enum.Enum(name, {str(v): str(v) for v in values}, type=str)


def _escape(s: str) -> str:
    from rich.markup import escape

    return escape(s)


def parse_int_list(s: str | None, what: str) -> list[int] | None:
    if s is None or s == "":
        return None
    try:
        return [int(x) for x in s.split(",") if x.strip() != ""]
    except ValueError:
        die(f"{what}: expected comma-separated integers like 0,1,2, got '{s}'", 2)


def parse_float_list(s: str | None, what: str) -> list[float] | None:
    if s is None or s == "":
        return None
    try:
        return [float(x) for x in s.split(",") if x.strip() != ""]
    except ValueError:
        die(f"{what}: expected comma-separated numbers like 1,2.5, got '{s}'", 2)


# --engine / --scheduler / --workers: where the tasks of a long command run (ppp_toolkit/engine.py); one
# definition each, so every command that has them says the same.  A command passes the three values to
# :func:`engine_from_options` (or the library's engine= / scheduler= / workers= arguments).
EngineOption = Annotated[
    choices("Engine", ("local", "dask")),
    typer.Option(
        "--engine",
        help="Where the chunk / file tasks run: local (this process, default) or dask (a Dask cluster: --scheduler, "
        "else a LocalCluster of --workers processes; needs the dask extra of ppp_toolkit). The output is the same.",
    ),
]
SchedulerOption = Annotated[
    Optional[str],
    typer.Option(
        "--scheduler",
        help="--engine dask: address of a running Dask scheduler (e.g. tcp://host:8786; workers must see the same "
        "files). Default: a LocalCluster on this machine.",
    ),
]
WorkersOption = Annotated[
    Optional[int],
    typer.Option(  # no min=: its range text widens every command's option column (checked by the library)
        "--workers",
        help="--engine dask: worker processes of the LocalCluster (default: one per core); with --scheduler, "
        "wait until this many workers are connected.",
    ),
]
#: the library's parameter names -> the flags (for guard(flags=...)); engine messages start with these names
ENGINE_FLAGS = {"engine": "--engine", "scheduler": "--scheduler", "workers": "--workers"}


def engine_from_options(engine, scheduler: str | None = None, workers: int | None = None):
    """The :class:`ppp_toolkit.engine.Engine` of a command's ``--engine/--scheduler/--workers``
    (use it as a context manager so that a LocalCluster started for the run is closed)."""
    from ppp_toolkit.engine import get_engine

    return get_engine(getattr(engine, "value", engine) or "local", scheduler=scheduler, workers=workers)
