"""JSON data files: the ones shipped in ``ppp_toolkit/data/`` and the ones users bring.

Skeletons, joint maps, keypoint layouts and noise presets are all "a built-in name or a
path to a JSON file of the same schema"; this module reads both with the same one-line
errors (it imports nothing of the toolkit but :mod:`.errors`, so the core may use it).
"""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

from .errors import InputError


def builtin_json(folder: str, name: str):
    """The parsed ``ppp_toolkit/data/<folder>/<name>.json`` shipped with the package."""
    return json.loads(resources.files("ppp_toolkit").joinpath(f"data/{folder}/{name}.json").read_text(encoding="utf-8"))


def builtin_names(folder: str) -> tuple[str, ...]:
    """Sorted names of the ``.json`` files in ``ppp_toolkit/data/<folder>``."""
    d = resources.files("ppp_toolkit").joinpath(f"data/{folder}")
    return tuple(sorted(p.name[:-5] for p in d.iterdir() if p.name.endswith(".json")))


def read_user_json(path, what: str = "", missing: str = "no such file"):
    """Parse a user's JSON file; every failure is one :class:`InputError` line naming it.

    ``what`` (e.g. ``"joint map"``) is put in the invalid-JSON message; ``missing`` is the
    message for a path that is not a file.
    """
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: {missing}")
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError, RecursionError) as e:
        raise InputError(f"{p}: {what + ' is ' if what else ''}not valid JSON ({e})") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e.strerror or e})") from None
