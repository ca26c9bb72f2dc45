"""An edited callee reaches its cached caller: numba alone checks a cached function against
its own file only (the caller kept the old callee's machine code); logs.jitcache drops the
package's caches when its sources, or those of the packages below it, change."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import logs
import sitl
import traffic_algos
from logs.jitcache import STAMP, refresh_stale_caches

CALLER = """
import numba
from pkg.callee import g

@numba.njit(cache=True)
def f():
    return g() + 1
"""
CALLEE = """
import numba

@numba.njit(cache=True)
def g():
    return {value}
"""


def _package(root: Path, guarded: bool) -> None:
    pkg = root / "pkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text(
        "from logs.jitcache import refresh_stale_caches\nrefresh_stale_caches(__file__)\n"
        if guarded else "")
    (pkg / "caller.py").write_text(CALLER)
    (pkg / "callee.py").write_text(CALLEE.format(value=1))


def _f(root: Path) -> int:
    code = "from pkg.caller import f; print(f())"
    env_path = f"{root}:{Path(logs.__file__).resolve().parents[1]}"
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                       env={"PYTHONPATH": env_path, "PATH": "/usr/bin:/bin"}, cwd=root)
    assert p.returncode == 0, p.stderr
    return int(p.stdout)


def test_an_edited_callee_reaches_its_cached_caller(tmp_path):
    for guarded, expect in ((False, 2), (True, 11)):   # numba alone: the stale 1 + 1
        root = tmp_path / ("guarded" if guarded else "plain")
        _package(root, guarded)
        assert _f(root) == 2
        assert list((root / "pkg" / "__pycache__").glob("caller.f-*.nbi"))   # cached
        (root / "pkg" / "callee.py").write_text(CALLEE.format(value=10))
        assert _f(root) == expect


def test_unchanged_sources_keep_the_caches_and_the_products_packages_are_guarded(tmp_path):
    _package(tmp_path, guarded=True)
    init = str(tmp_path / "pkg" / "__init__.py")
    assert _f(tmp_path) == 2
    assert refresh_stale_caches(init) is False           # same sources: nothing deleted
    assert list((tmp_path / "pkg" / "__pycache__").glob("*.nbc"))
    for pkg in (logs, sitl, traffic_algos):
        assert (Path(pkg.__file__).parent / "__pycache__" / STAMP).is_file()


def test_a_dangling_link_among_the_sources_is_no_crash(tmp_path):
    """Emacs keeps a lock link ``.#name.py`` to nowhere while a buffer has unsaved edits."""
    _package(tmp_path, guarded=True)
    (tmp_path / "pkg" / ".#callee.py").symlink_to("user@host.1234:1700000000")
    assert _f(tmp_path) == 2
