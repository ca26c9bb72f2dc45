"""Stale numba caches after an edit: numba checks a cached function only against its own
source file, so editing a callee (``terms.py``) leaves its callers (``cv_control`` in
``controllers.py``) running the old code from ``__pycache__``.  Each package that compiles
with ``cache=True`` calls :func:`refresh_stale_caches` from its ``__init__``: when the
sources of the package and of the packages below it have changed since the caches were
written, its cached machine code is deleted and numba compiles again.

A process pays one look at its sources' sizes and times (about 10 ms).  A process that
imported the old code before an edit and compiles after it can still write a stale cache
once another process has stamped the new sources: restart long-running processes after edits.
"""
from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

STAMP = "numba-sources.sha256"


@functools.lru_cache(maxsize=None)
def _digest(package_dir: Path) -> str:
    """Names, sizes and modification times of the package's sources (what numba itself
    checks of a function's own file; a checkout or an edit changes them)."""
    h = hashlib.sha256()
    for f in sorted(package_dir.rglob("*.py")):
        try:
            st = f.stat()
        except OSError:           # an editor's lock link (.#name.py), a file just deleted
            continue
        h.update(f"{f.relative_to(package_dir)} {st.st_size} {st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def refresh_stale_caches(init_file: str, *below: str) -> bool:
    """Delete the numba caches (``*.nbi``, ``*.nbc``) under the package of ``init_file``
    (its ``__init__.py``) if its sources or those of the packages ``below`` (their
    ``__init__.py`` files) changed since the last check; returns whether it deleted.
    Unwritable directories (an installed package) are left as they are."""
    pkg = Path(init_file).resolve().parent
    dirs = [pkg] + [Path(b).resolve().parent for b in below]
    digest = hashlib.sha256(" ".join(_digest(d) for d in dirs).encode()).hexdigest()
    stamp = pkg / "__pycache__" / STAMP
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    try:
        for f in [*pkg.rglob("__pycache__/*.nbi"), *pkg.rglob("__pycache__/*.nbc")]:
            f.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        tmp = stamp.with_name(f"{STAMP}.{os.getpid()}")
        tmp.write_text(digest)
        os.replace(tmp, stamp)    # whole: a process starting beside this one reads old or new
    except OSError:
        return False
    return True
