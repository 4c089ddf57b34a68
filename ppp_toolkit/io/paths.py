"""Checks of the paths a command reads and writes, before any work (one rule for every command).

- :func:`check_outputs`: refuse an output that is, resolves to or links to one of the inputs
  (it would destroy it), an output used twice, an output that is a folder, and an output
  whose parent is a file.
- :func:`check_input_files`: a folder where a file is expected says "is a directory".

Messages start with the parameter's name (``out x.npz is also an input; choose another
path``); the CLI shows its flag instead (``--out x.npz ...``).
"""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import InputError

__all__ = ["check_outputs", "check_input_files", "same_file"]


def _resolved(p: Path) -> Path:
    try:
        return p.resolve()
    except (OSError, RuntimeError):
        return p.absolute()


def same_file(a, b) -> bool:
    """``a`` and ``b`` are (or will be) the same file: ``os.path.samefile`` when both exist
    (hard links included), the resolved paths (symlinks followed) otherwise."""
    a, b = Path(a), Path(b)
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return _resolved(a) == _resolved(b)


def check_outputs(outputs: dict, inputs=(), *, folders=()) -> None:
    """Refuse outputs that would destroy an input or cannot be written.

    Args:
        outputs: ``{name: path or None}`` the files the command will write (None = not asked).
        inputs: paths the command reads (files or folders; None entries are skipped).
        folders: names in ``outputs`` that are output folders (``ppp plot --out``).

    Raises:
        InputError: ``<name> <path> is also an input; choose another path`` and the like.
    """
    ins = [Path(x) for x in inputs if x is not None]
    seen: dict = {}
    for name, path in outputs.items():
        if path is None:
            continue
        path = Path(path)
        for x in ins:
            if same_file(path, x):
                raise InputError(f"{name} {path} is also an input; choose another path")
        r = _resolved(path)
        if r in seen:
            raise InputError(f"{name} {path} is also the {seen[r]} output; choose another path")
        seen[r] = name
        if name in folders:
            if path.exists() and not path.is_dir():
                raise InputError(f"{name} {path}: is a file; give a folder for the pictures")
        elif path.is_dir():
            raise InputError(f"{name} {path}: is a directory; give a file path")
        parent = path.parent
        while parent != parent.parent and not parent.exists():
            parent = parent.parent
        if parent.exists() and not parent.is_dir():
            raise InputError(f"{name} {path}: {parent} is a file, not a folder; choose another path")


def check_input_files(inputs: dict) -> None:
    """``{name: path or None}`` of inputs that must be files: a folder is refused with
    ``<path>: is a directory, expected a file``."""
    for _name, path in inputs.items():
        if path is None:
            continue
        for p in path if isinstance(path, (list, tuple)) else [path]:
            if Path(p).is_dir():
                raise InputError(f"{p}: is a directory, expected a file")
