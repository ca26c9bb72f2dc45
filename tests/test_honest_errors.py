"""A user's mistake is one line and exit 2; a bug (any other exception, a ValueError from
deep inside a run included) shows its traceback and exits 1 — it never reads as bad input."""
from __future__ import annotations

import subprocess
import sys

import pytest

from uavtraffic.commands.argtypes import UsageError, usage_errors

# `uavtraffic sim` whose run raises a ValueError as a bug in the fast path would: the settings
# are fine, so this is not the user's mistake.
BUGGY_SIM = """
import sys
import traffic_algos.sim.fastpath as fp
def broken(*a, **k):
    raise ValueError("an internal invariant broke")
fp.run_sim = broken
from uavtraffic.cli import main
sys.exit(main(["sim", "--n", "4", "--duration", "40"]))
"""


def _py(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)


def test_internal_value_error_shows_its_traceback_and_exits_1():
    r = _py(BUGGY_SIM)
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "Traceback" in r.stderr and "an internal invariant broke" in r.stderr, r.stderr


def test_the_same_command_with_a_bad_flag_is_one_line_exit_2():
    r = _py(BUGGY_SIM.replace('"--duration", "40"', '"--duration", "5"'))   # ≤ the transient
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    assert "--duration 5" in lines[0]


def test_usage_errors_converts_only_value_errors():
    with pytest.raises(UsageError, match="bad value") as info:
        with usage_errors():
            raise ValueError("bad value")
    assert isinstance(info.value.__cause__, ValueError)
    with pytest.raises(KeyError):              # not input checking: passes through unchanged
        with usage_errors():
            raise KeyError("x")

    @usage_errors()
    def build() -> None:
        raise ValueError("from a decorated builder")

    with pytest.raises(UsageError, match="decorated builder"):
        build()
