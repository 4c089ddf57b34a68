"""Shared CLI plumbing: consoles, error mapping, small parsers.

Every command body runs inside :func:`guard`, which turns a library
:class:`~ppp_toolkit.errors.PPPError` into one red line on stderr and its exit code
(1 bad input / data, 3 failed check), with no traceback unless ``--debug`` was given.
"""

from __future__ import annotations

import contextlib
import functools

import typer
from rich.console import Console

from ppp_toolkit.errors import PPPError

console = Console()
err_console = Console(stderr=True)
STATE = {"debug": False}


def die(message: str, code: int = 1):
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, markup=True, soft_wrap=True)
    raise typer.Exit(code=code)


@contextlib.contextmanager
def guard(flags: dict | None = None):
    """Map library errors to a one-line message and an exit code.  ``flags`` maps library
    parameter names to the command's flags: a message that starts with ``name:`` is shown
    with the flag (``min_views: ...`` -> ``--min-views: ...``)."""
    try:
        yield
    except typer.Exit:
        raise
    except PPPError as e:
        if STATE["debug"]:
            raise
        msg = str(e)
        head, sep, rest = msg.partition(":")
        if flags and sep and head in flags:
            msg = flags[head] + sep + rest
        die(_escape(msg), e.exit_code)
    except (FileNotFoundError, IsADirectoryError, PermissionError) as e:
        if STATE["debug"]:
            raise
        die(_escape(f"{e.filename}: {e.strerror}"), 1)
    except KeyboardInterrupt:
        die("interrupted", 130)


def guarded(fn):
    """Decorator form of :func:`guard` for command functions."""

    @functools.wraps(fn)
    def wrapper(*a, **k):
        with guard():
            return fn(*a, **k)

    return wrapper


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
