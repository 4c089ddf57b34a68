"""The ``ppp`` Typer application: one module per command, each imported and added here.

Installed as ``ppp_toolkit.cli`` (pyproject.toml maps the top-level ``cli/`` folder onto that
subpackage), so the modules of this package import each other relatively only.
"""

from __future__ import annotations

from typing import Annotated, NoReturn, Optional

import typer

from ppp_toolkit import __version__

from . import (
    bench,
    check,
    convert,
    convert_formats,
    demo,
    detect,
    export,
    fit_prior,
    import_mocap,
    layouts,
    leaderboard,
    plot,
    refine,
    rig,
    score,
    simulate,
    triangulate,
    validate,
)
from .common import STATE

app = typer.Typer(
    name="ppp",
    help="ppp_toolkit: multi-view 3D human pose triangulation (LT / AT / Holistic) and plausibility metrics (PPP@R).",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version(value: bool):
    if value:
        typer.echo(f"ppp_toolkit {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: Annotated[
        Optional[bool], typer.Option("--version", callback=_version, is_eager=True, help="Show the version and exit.")
    ] = None,
    debug: Annotated[bool, typer.Option("--debug", help="Show full tracebacks on errors.")] = False,
):
    """ppp_toolkit: triangulate multi-view 2D keypoints and score 3D poses (MPJPE, PPP@R, JDR, PCP)."""
    STATE["debug"] = debug


# The order here is the order in ``ppp --help`` (Typer lists the sub-apps after the commands).
app.command("import-mocap")(import_mocap.import_mocap)
app.command("fit-prior")(fit_prior.fit_prior)
app.command("simulate")(simulate.simulate)
app.command("detect")(detect.detect)
app.command("triangulate")(triangulate.triangulate)
convert.convert_app.command("mmpose")(convert_formats.mmpose)
convert.convert_app.command("dlc")(convert_formats.dlc)
convert.convert_app.command("sleap")(convert_formats.sleap)
app.add_typer(convert.convert_app, name="convert")
app.command("export")(export.export)
app.command("plot")(plot.plot)
app.command("score")(score.score)
app.command("validate")(validate.validate)
app.command("check")(check.check)
app.command("leaderboard")(leaderboard.leaderboard)
app.add_typer(refine.refine_app, name="refine")
app.command("bench")(bench.bench)
app.command("demo")(demo.demo)
app.command("layouts")(layouts.layouts)
app.add_typer(rig.rig_app, name="rig")


def main():  # console-script entry point
    """Run the command (:func:`invoked_app`), then end the process without the interpreter's
    teardown (see :func:`_exit`)."""
    import sys

    try:
        invoked_app(sys.argv[1:])()
    except SystemExit as e:
        _exit(e.code)
    _exit(0)


#: the root's options (flags: none takes a value), skipped to find the command a command line names
_ROOT_FLAGS = ("--version", "--debug")


def invoked_app(argv: list[str]) -> typer.Typer:
    """``app`` with only the command (or command group) that ``argv`` names, the root's
    callback and options kept: Typer turns every registered command's signature into Click
    parameters before parsing (~0.1 s for all of them; ~0.01 s for one), so the console entry
    point builds the one it runs.  The whole ``app`` when ``argv`` names no registered command
    (``ppp``, ``ppp --help``, a misspelt name: the full help and Click's usage errors).  The
    commands are the ones registered above, nothing else: same parsing, help and errors."""
    import copy

    name = next((a for a in argv if a not in _ROOT_FLAGS), None)
    commands = [c for c in app.registered_commands if c.name == name]
    groups = [g for g in app.registered_groups if g.name == name]
    if not commands and not groups:
        return app
    one = copy.copy(app)
    one.registered_commands, one.registered_groups = commands, groups
    return one


def _exit(code) -> NoReturn:
    """End the process with ``code`` (as ``sys.exit`` would: None = 0, a message = 1) once the
    command is done: the ``atexit`` handlers run and the output streams are flushed, then
    ``os._exit`` skips the interpreter's teardown (freeing every module and object one by one:
    0.2-0.3 s after a command that loaded numba).  Every file the command wrote is closed and
    renamed by then.  While a thread other than the main one is still running (not a daemon),
    the usual ``sys.exit`` (which waits for it)."""
    import atexit
    import os
    import sys
    import threading

    if code is None:
        rc = 0
    elif isinstance(code, int):
        rc = code
    else:
        print(code, file=sys.stderr)
        rc = 1
    main_thread = threading.main_thread()
    if any(t.is_alive() and not t.daemon for t in threading.enumerate() if t is not main_thread):
        sys.exit(rc)
    try:
        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError, AttributeError):  # a closed pipe (| head), a closed stream
                pass
        os._exit(rc)


if __name__ == "__main__":
    main()
