"""The one rule for output paths, shared by every command.

Missing parent directories are created.  A file output that names a directory, or any
output that cannot be created or written, is refused with one line (UsageError → exit 2)
*before* the command starts working, so nothing recorded is lost and no run is wasted.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from logs.errors import UsageError


def _make_parents(p: Path, flag: str) -> None:
    try:
        p.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise UsageError(f"{flag} {p}: a path component is a file, not a directory") from None
    except OSError as exc:
        raise UsageError(f"{flag}: cannot create directory {p}: {exc.strerror}") from None


def output_file(path: str | os.PathLike, flag: str) -> str:
    """Check that ``path`` can be written as a file (creating its parents); return it."""
    p = Path(path)
    if str(path) == "" or p.is_dir():
        raise UsageError(f"{flag} {path}: is a directory; give a file name")
    _make_parents(p.parent if str(p.parent) else Path("."), flag)
    existed = p.exists()
    try:
        with open(p, "ab"):
            pass
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot write: {exc.strerror}") from None
    if not existed:
        p.unlink()
    return str(path)


def output_dir(path: str | os.PathLike, flag: str) -> str:
    """Check that ``path`` is (or can be created as) a writable directory; return it."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UsageError(f"{flag} {path}: is a file; give a directory")
    _make_parents(p, flag)
    try:
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as exc:
        raise UsageError(f"{flag} {path}: cannot write: {exc.strerror}") from None
    return str(path)
