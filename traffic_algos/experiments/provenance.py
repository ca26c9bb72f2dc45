"""Provenance of experiment outputs: code version, machine, time; atomic JSON writes."""
from __future__ import annotations

import json
import os
import platform
import subprocess
import tempfile
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from traffic_algos import PACKAGE_DIR


def git_commit() -> str | None:
    """The commit of the source tree this package runs from (None outside a checkout);
    ``-dirty`` is appended when the tree has uncommitted changes."""
    root = PACKAGE_DIR.parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True,
                              text=True, timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("-dirty" if dirty else "")


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def provenance_base() -> dict[str, Any]:
    """Who made an output, with what, where and when."""
    return {"created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "commit": git_commit(),
            "versions": {d: _version(d) for d in ("uavtraffic", "numpy", "numba", "cma")},
            "machine": {"platform": platform.platform(), "python": platform.python_version(),
                        "cpus": os.cpu_count()}}


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file and a rename: never half-written."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh, indent=2, default=float)
        fh.write("\n")
    os.replace(tmp, path)
