"""CLI shell: --version, --help / -h, no-args help, unknown command, error mapping."""

from __future__ import annotations

from pathlib import Path

import typer
from typer.testing import CliRunner

import ppp_toolkit
from ppp_toolkit.cli.common import guard
from ppp_toolkit.cli.main import app
from ppp_toolkit.errors import CheckFailed, InputError

runner = CliRunner()

# the commands in `ppp --help` order (Typer lists the sub-apps convert, refine and rig last)
COMMANDS = [
    "import-mocap",
    "fit-prior",
    "simulate",
    "detect",
    "triangulate",
    "export",
    "plot",
    "score",
    "validate",
    "check",
    "leaderboard",
    "bench",
    "demo",
    "layouts",
    "convert",
    "refine",
    "rig",
]


def test_version():
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0, r.output
    assert r.output.strip() == f"ppp_toolkit {ppp_toolkit.__version__}"


def test_help_long_and_short():
    long = runner.invoke(app, ["--help"])
    short = runner.invoke(app, ["-h"])
    assert long.exit_code == 0 and short.exit_code == 0
    assert long.output == short.output
    assert "Usage" in long.output and "--version" in long.output and "--debug" in long.output
    # every command appears in the help, in this order
    lines = [ln.strip("│ ").split(" ")[0] for ln in long.output.splitlines()]
    assert [ln for ln in lines if ln in COMMANDS] == COMMANDS


def test_commands_are_added_explicitly():
    """cli/main.py adds each command by app.command / app.add_typer (no importlib, no strings)."""
    names = [c.name for c in app.registered_commands] + [g.name for g in app.registered_groups]
    assert sorted(names) == sorted(COMMANDS)
    import ppp_toolkit.cli.main as m

    assert "importlib" not in Path(m.__file__).read_text()


def test_no_args_shows_help():
    r = runner.invoke(app, [])
    assert "Usage" in r.output
    assert r.exit_code in (0, 2)  # click >= 8.2 exits 2 for no_args_is_help


def test_unknown_command_is_usage_error():
    r = runner.invoke(app, ["no-such-command"])
    assert r.exit_code == 2


def test_every_command_has_help():
    for name in COMMANDS:
        r = runner.invoke(app, [name, "-h"])
        assert r.exit_code == 0, (name, r.output)
        assert "Usage" in r.output


def _app_raising(exc):
    a = typer.Typer()

    @a.command()
    def boom():
        with guard():
            raise exc

    @a.command()
    def ok():
        pass

    return a


def test_guard_maps_errors_to_exit_codes():
    r = runner.invoke(_app_raising(InputError("file.npz: key 'units': expected 'mm' or 'm', got 'inch'")), ["boom"])
    assert r.exit_code == 1
    assert "error:" in r.output and "key 'units'" in r.output and "Traceback" not in r.output
    r = runner.invoke(_app_raising(CheckFailed("PPP@R below threshold")), ["boom"])
    assert r.exit_code == 3
    r = runner.invoke(_app_raising(FileNotFoundError(2, "No such file or directory", "x.npz")), ["boom"])
    assert r.exit_code == 1 and "x.npz" in r.output


def _run_main(code: str, tmp_path, *args):
    import subprocess
    import sys

    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=tmp_path, timeout=120
    )


def test_entry_point_exit_codes_atexit_and_threads(tmp_path):
    """main() ends the process with os._exit after the command: the exit code of sys.exit's rules,
    output flushed, atexit handlers run; a non-daemon thread still running is waited for."""
    main = "import sys; sys.argv = ['ppp', *sys.argv[1:]]; from ppp_toolkit.cli.main import main; main()"
    r = _run_main(main, tmp_path, "--version")
    assert r.returncode == 0 and r.stdout.strip() == f"ppp_toolkit {ppp_toolkit.__version__}"
    r = _run_main(main, tmp_path, "score", "missing.npz", "--gt", "missing_gt.npz")
    assert r.returncode == 1 and "missing.npz" in r.stderr and "Traceback" not in r.stderr
    r = _run_main(main, tmp_path, "no-such-command")
    assert r.returncode == 2
    r = _run_main("from ppp_toolkit.cli.main import _exit; print('out', end=''); _exit('bye')", tmp_path)
    assert (r.returncode, r.stdout, r.stderr.strip()) == (1, "out", "bye")
    code = (
        "import atexit, threading, time; from pathlib import Path; from ppp_toolkit.cli.main import _exit\n"
        "atexit.register(lambda: Path('atexit.txt').write_text('ran'))\n"
        "threading.Thread(target=lambda: (time.sleep(0.3), Path('thread.txt').write_text('done'))).start()\n"
        "_exit(3)"
    )
    r = _run_main(code, tmp_path)
    assert r.returncode == 3, r.stderr
    assert (tmp_path / "atexit.txt").read_text() == "ran" and (tmp_path / "thread.txt").read_text() == "done"


def test_entry_point_builds_only_the_invoked_command():
    """main() parses with an app holding only the command the command line names (Typer builds
    every registered command's parameters before parsing): the same help, parsing and errors as
    the whole app; the whole app where no registered command is named."""
    import typer.main

    from ppp_toolkit.cli.main import _ROOT_FLAGS, invoked_app

    root = typer.main.get_command(app)  # the root's options, all flags: what invoked_app skips
    assert {o for p in root.params for o in p.opts} - {"-h", "--help"} == set(_ROOT_FLAGS)
    assert all(getattr(p, "is_flag", False) for p in root.params)
    n_registered = (len(app.registered_commands), len(app.registered_groups))
    one = invoked_app(["triangulate", "preds.h5", "--method", "at"])
    assert [c.name for c in one.registered_commands] == ["triangulate"] and one.registered_groups == []
    one = invoked_app(["--debug", "convert", "openpose", "x"])
    assert one.registered_commands == [] and [g.name for g in one.registered_groups] == ["convert"]
    for argv in ([], ["--help"], ["-h", "score"], ["--version"], ["no-such-command"], ["--debug"]):
        assert invoked_app(argv) is app, argv
    assert (len(app.registered_commands), len(app.registered_groups)) == n_registered  # app itself untouched
    for argv in (
        *([name, "-h"] for name in COMMANDS),
        ["convert", "openpose", "-h"],
        ["triangulate", "--no-such-flag"],
        ["score", "pred.npz", "--R", "abc"],
        ["--debug", "simulate"],
    ):
        a, b = runner.invoke(invoked_app(argv), argv), runner.invoke(app, argv)
        assert (a.exit_code, a.output) == (b.exit_code, b.output), argv
