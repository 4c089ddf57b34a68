"""Every help text renders as written: no Rich markup or emoji codes eat part of it (``0:100:10``
once showed as an emoji, ``people[i]`` lost its ``[i]``), and nothing is cut with "…" at 80 columns."""

from __future__ import annotations

import inspect

import pytest
import typer
from rich.text import Text
from typer.testing import CliRunner

from ppp_toolkit.cli.main import app


def _commands():
    def walk(c, path):
        yield path, c
        for name, sub in getattr(c, "commands", {}).items():
            yield from walk(sub, [*path, name])

    return list(walk(typer.main.get_command(app), []))


COMMANDS = _commands()


@pytest.mark.parametrize("path,cmd", COMMANDS, ids=[" ".join(p) or "ppp" for p, _ in COMMANDS])
def test_help_text_renders_verbatim(path, cmd):
    texts = [("help", cmd.help or "")] + [(p.name, getattr(p, "help", None) or "") for p in cmd.params]
    for name, s in texts:
        s = inspect.cleandoc(s)
        rendered = Text.from_markup(s).plain  # what Typer's Rich help shows
        assert rendered == s.replace("\\[", "["), f"{' '.join(path)} {name}: {s!r} renders as {rendered!r}"


@pytest.mark.parametrize("path,cmd", COMMANDS, ids=[" ".join(p) or "ppp" for p, _ in COMMANDS])
def test_help_not_cut_at_80_columns(path, cmd, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    r = CliRunner().invoke(app, [*path, "--help"], terminal_width=80)
    assert r.exit_code == 0, r.output
    assert "…" not in r.output, r.output
