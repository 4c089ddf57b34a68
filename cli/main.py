"""The ``ppp`` Typer application: one module per command, registered here."""

from __future__ import annotations

import importlib
from typing import Annotated, Optional

import typer

from ppp_toolkit import __version__

from .common import STATE

app = typer.Typer(
    name="ppp",
    help="ppp_toolkit: multi-view 3D human pose triangulation (LT / AT / Holistic) and plausibility metrics (PPP@R).",
    context_settings={"help_option_names": ["-h", "--help"]},
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

# Each module defines ``register(app)``; the order here is the order in ``ppp --help``.
COMMAND_MODULES = [
    "cli.import_mocap",
    "cli.fit_prior",
    "cli.simulate",
    "cli.triangulate",
    "cli.convert",
    "cli.export",
    "cli.plot",
    "cli.score",
    "cli.validate",
    "cli.check",
    "cli.leaderboard",
    "cli.refine",
    "cli.bench",
    "cli.demo",
]


def _version(value: bool):
    if value:
        typer.echo(f"ppp_toolkit {__version__}")
        raise typer.Exit()


@app.callback()
def root(
    version: Annotated[Optional[bool], typer.Option("--version", callback=_version, is_eager=True, help="Show the version and exit.")] = None,
    debug: Annotated[bool, typer.Option("--debug", help="Show full tracebacks on errors.")] = False,
):
    """ppp_toolkit: triangulate multi-view 2D keypoints and score 3D poses (MPJPE, PPP@R, JDR, PCP)."""
    STATE["debug"] = debug


for _m in COMMAND_MODULES:
    importlib.import_module(_m).register(app)


def main():  # console-script entry point
    app()


if __name__ == "__main__":
    main()
