"""The README's Quick start, run as written: every command line of its two bash blocks, in a
temporary folder, with ``D`` pointing at the real data (``$PPP_DATA``).  Each line must exit 0,
print no traceback and write the files it names (``--out``, ``--json``, ``--csv``)."""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def quickstart_lines() -> list[str]:
    """The shell lines of the Quick start's bash blocks (from ``D=...`` to the plot line)."""
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```bash\n(.*?)```", section, re.S)
    lines = [ln.strip() for b in blocks for ln in b.splitlines()]
    return [ln for ln in lines if ln and not ln.startswith("#")]


def named_outputs(line: str) -> list[str]:
    words = shlex.split(line, comments=True)
    return [words[i + 1] for i, w in enumerate(words[:-1]) if w in ("--out", "--json", "--csv")]


def test_quickstart_has_the_whole_pipeline():
    lines = quickstart_lines()
    assert lines[0] == "D=../shared/data"  # the path the tests use, relative to the checkout
    commands = [shlex.split(ln, comments=True)[1] for ln in lines if ln.startswith("ppp ")]
    for c in ("import-mocap", "fit-prior", "simulate", "triangulate", "validate", "score", "check", "leaderboard"):
        assert c in commands
    for c in ("convert", "export", "plot"):
        assert c in commands


def test_quickstart_runs_as_written(data, tmp_path):
    pytest.importorskip("matplotlib")  # the last line draws (the `plot` extra)
    bindir = Path(sys.executable).parent
    assert (bindir / "ppp").exists(), "the ppp script of this environment"
    env = {**os.environ, "PATH": f"{bindir}{os.pathsep}{os.environ['PATH']}", "COLUMNS": "120"}
    state = ""  # variable assignments, carried to the next lines as in one shell session
    for line in quickstart_lines():
        if re.fullmatch(r"[A-Z]+=\S+", line):
            name, value = line.split("=", 1)
            if name == "D":
                value = str(data)  # the one substitution: where the data is on this machine
            state += f"{name}={shlex.quote(value) if name == 'D' else value}\n"
            continue
        r = subprocess.run(
            ["bash", "-c", state + line], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
        )
        out = r.stdout + r.stderr
        assert r.returncode == 0, f"{line}\n-> exit {r.returncode}\n{out[-2000:]}"
        assert "Traceback" not in out, line
        for f in named_outputs(line):
            p = tmp_path / f
            assert p.exists() and (p.is_dir() or p.stat().st_size > 0), f"{line}: {f} not written"
    # a few promises of the comments
    board = (tmp_path / "board.md").read_text()
    assert "s03_at" in board and "s03_ht" in board
    assert (tmp_path / "demo_at.trc").read_text().startswith("PathFileType")
    assert (tmp_path / "figs" / "skeletons3d.png").exists()
