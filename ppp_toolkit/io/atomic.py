"""Atomic writes: a temporary file in the same folder, then ``os.replace``.

A write that fails (an exception, a ``KeyboardInterrupt``, a ``SIGTERM``) leaves neither
the target file nor the temporary file behind, nor a folder it had to create; an existing
target is left untouched.  The finished file gets the usual permissions
(``0o666 & ~umask``), not ``mkstemp``'s 0600.

- :func:`atomic_path`: one file.
- :func:`atomic_group`: several files of one command, all or none: inside the block every
  :func:`atomic_path` writes its temporary file and the renames happen together when the
  block ends; an error anywhere removes every temporary file (and the folders created).
- Live temporary files are registered: a ``SIGTERM`` removes them (as ``Ctrl-C`` does)
  before the process ends; :func:`user_path` maps a temporary path in an error message
  back to the file the user asked for.
"""

from __future__ import annotations

import contextlib
import os
import signal
import tempfile
import threading
from pathlib import Path

#: temporary path -> target, every temporary file created by this process (for messages)
_TARGETS: dict[str, str] = {}
#: temporary files that exist now (removed on SIGTERM)
_LIVE: set[str] = set()
_LOCK = threading.Lock()
_PREVIOUS_HANDLER: list = []
#: the open groups (innermost last): each a list of pending (tmp, target, created dirs)
_GROUPS: list[list] = []


def _default_mode() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


def _on_sigterm(signum, frame):  # pragma: no cover (exercised in a subprocess test)
    _remove_live()
    prev = _PREVIOUS_HANDLER[0] if _PREVIOUS_HANDLER else signal.SIG_DFL
    if callable(prev):
        prev(signum, frame)
        return
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    os.kill(os.getpid(), signal.SIGTERM)


def _remove_live() -> None:
    for t in list(_LIVE):
        with contextlib.suppress(OSError):
            os.unlink(t)
        _LIVE.discard(t)


def _register(tmp: str, target: str) -> None:
    with _LOCK:
        _TARGETS[tmp] = target
        if not _LIVE and threading.current_thread() is threading.main_thread():
            with contextlib.suppress(ValueError, OSError):
                prev = signal.signal(signal.SIGTERM, _on_sigterm)
                _PREVIOUS_HANDLER[:] = [prev]
        _LIVE.add(tmp)


def _unregister(tmp: str) -> None:
    with _LOCK:
        _LIVE.discard(tmp)
        if not _LIVE and _PREVIOUS_HANDLER and threading.current_thread() is threading.main_thread():
            with contextlib.suppress(ValueError, OSError):
                signal.signal(signal.SIGTERM, _PREVIOUS_HANDLER[0])
            _PREVIOUS_HANDLER.clear()


def user_path(text: str) -> str:
    """``text`` with every temporary path of this process replaced by its target."""
    text = str(text)
    for tmp, target in sorted(_TARGETS.items(), key=lambda kv: -len(kv[0])):
        if tmp in text:
            text = text.replace(tmp, target)
    return text


def _make_parents(parent: Path) -> list[Path]:
    """Create ``parent`` and the folders above it that are missing; return those created (deepest first)."""
    missing = []
    p = parent
    while not p.exists() and p != p.parent:
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        try:
            d.mkdir()
        except FileExistsError:
            pass
        except OSError:
            _remove_dirs([x for x in missing if x.exists()])
            raise
    return missing


def _remove_dirs(dirs) -> None:
    for d in dirs:  # deepest first; only if still empty
        with contextlib.suppress(OSError):
            d.rmdir()


def _mkstemp(path: Path, suffix: str) -> str:
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    except OSError as e:  # name the user's file, not the temporary one
        raise type(e)(e.errno, e.strerror, str(path)) from None
    os.close(fd)
    return tmp


def _commit(tmp: str, path: Path) -> None:
    try:
        mode = path.stat().st_mode & 0o7777 if path.exists() else _default_mode()
        os.chmod(tmp, mode)
    except OSError:
        pass
    try:
        os.replace(tmp, path)
    except OSError as e:
        raise type(e)(e.errno, e.strerror, str(path)) from None


def _discard(tmp: str) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    _unregister(tmp)


@contextlib.contextmanager
def atomic_path(path, suffix: str | None = None):
    """Yield a temporary path next to ``path``; rename onto ``path`` only on success.

    The temporary file (``.<name>.XXXX<suffix>``, same extension so that libraries that
    infer a format from it still work) exists, empty, when the block starts.  Inside an
    :func:`atomic_group` the rename waits for the end of the group.
    """
    path = Path(path)
    created = _make_parents(path.parent)
    try:
        tmp = _mkstemp(path, suffix or path.suffix)
    except BaseException:
        _remove_dirs(created)
        raise
    _register(tmp, str(path))
    try:
        yield Path(tmp)
    except BaseException:
        _discard(tmp)
        _remove_dirs(created)
        raise
    if _GROUPS:
        _GROUPS[-1].append((tmp, path, created))
        return
    try:
        _commit(tmp, path)
    except BaseException:
        _discard(tmp)
        _remove_dirs(created)
        raise
    _unregister(tmp)


@contextlib.contextmanager
def atomic_group():
    """All the atomic writes inside the block are committed together at its end, or none.

    On an error (or ``KeyboardInterrupt``) in the block, every temporary file written so far
    is removed and no target is touched.  Nested groups join the outermost one.
    """
    if _GROUPS:  # nested: the outer group commits
        yield
        return
    pending: list = []
    _GROUPS.append(pending)
    try:
        yield
    except BaseException:
        _GROUPS.pop()
        for tmp, _, created in reversed(pending):
            _discard(tmp)
            _remove_dirs(created)
        raise
    _GROUPS.pop()
    try:
        for tmp, path, _ in pending:
            _commit(tmp, path)
            _unregister(tmp)
    except BaseException:
        for tmp, _, created in reversed(pending):
            if os.path.exists(tmp):
                _discard(tmp)
            _remove_dirs(created)
        raise


def open_new(tmp, mode: str = "wb", **kwargs):
    """``open(tmp, mode)`` (``"wb"`` or ``"w"``) of the empty temporary file of
    :func:`atomic_path`, without truncating it: on ext4 (``auto_da_alloc``, its default) a
    file truncated by ``open`` and then written is flushed to disk when it is closed (0.2 s
    for 750 MB, and a slower unlink after), where a file only created is written back later,
    as any other.  The file is empty, so ``"r+"`` writes the same bytes."""
    if mode not in ("wb", "w"):
        raise ValueError(f"open_new: mode 'wb' or 'w', got {mode!r}")
    return open(tmp, "r+b" if mode == "wb" else "r+", **kwargs)


def create_h5(tmp):
    """An ``h5py.File`` created at the temporary path of :func:`atomic_path`, without truncating
    a file (see :func:`open_new`): the empty file is removed and the h5 file created in its
    place (``"x"``: it fails, and nothing is overwritten, if another file took the name between)."""
    import h5py

    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)
    return h5py.File(tmp, "x")


def atomic_write_bytes(path, data: bytes) -> None:
    with atomic_path(path) as tmp, open_new(tmp) as f:
        f.write(data)


def atomic_write_text(path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))
