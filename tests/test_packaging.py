"""Packaging: the top-level cli/ folder installs as ppp_toolkit.cli (no top-level `cli` package)."""

from __future__ import annotations

import ast
import importlib
import tomllib
from pathlib import Path

from setuptools import find_packages

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def test_package_list_matches_the_tree():
    """pyproject lists the packages (find cannot map cli/): every ppp_toolkit subpackage, plus ppp_toolkit.cli."""
    st = PYPROJECT["tool"]["setuptools"]
    assert st["package-dir"] == {"ppp_toolkit.cli": "cli"}
    on_disk = set(find_packages(str(ROOT), include=["ppp_toolkit", "ppp_toolkit.*"]))
    assert set(st["packages"]) == on_disk | {"ppp_toolkit.cli"}
    assert not any(p == "cli" or p.startswith("cli.") for p in st["packages"])
    assert PYPROJECT["project"]["scripts"] == {"ppp": "ppp_toolkit.cli.main:main"}


def test_cli_imports_itself_relatively():
    """No module of cli/ imports `cli.*` by absolute name (it is installed as ppp_toolkit.cli)."""
    for f in sorted((ROOT / "cli").glob("*.py")):
        for n in ast.walk(ast.parse(f.read_text())):
            names = (
                [n.module or ""]
                if isinstance(n, ast.ImportFrom) and n.level == 0
                else ([a.name for a in n.names] if isinstance(n, ast.Import) else [])
            )
            assert not any(m == "cli" or m.startswith("cli.") for m in names), (f.name, names)


def test_entry_point_resolves():
    module, _, attr = PYPROJECT["project"]["scripts"]["ppp"].partition(":")
    main = importlib.import_module(module)
    assert callable(getattr(main, attr))
    assert Path(main.__file__).parent.name == "cli"  # the cli/ folder, mapped onto ppp_toolkit.cli
