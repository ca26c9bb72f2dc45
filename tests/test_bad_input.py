"""Bad input on every command: one error line on stderr, exit status 2, never a traceback.

Each command is driven with an unwritable output path (a path under a regular file, a
directory where a file is wanted, a file where a directory is wanted, a path under /proc)
and with a malformed value, as a user would type them.
"""
from __future__ import annotations

import socket
import subprocess
from pathlib import Path

import pytest

from conftest import UAV as PY, one_error_line, uav
from test_sitl_util import free_base


def assert_one_line_exit_2(r: subprocess.CompletedProcess, needle: str) -> None:
    assert r.returncode == 2, (r.returncode, r.stderr)
    line = one_error_line(r)
    assert needle in line, line


@pytest.fixture(scope="module")
def places(tmp_path_factory) -> dict[str, str]:
    d = tmp_path_factory.mktemp("bad")
    f = d / "a-file"
    f.write_text("not a directory")
    log = d / "sim.mcap"
    r = uav("sim", "--n", "4", "--duration", "40", "--log", str(log))
    assert r.returncode == 0, r.stderr
    return {"dir": str(d), "file": str(f), "under_file": str(f / "x.out"),
            "proc": "/proc/uavtraffic-test/x.out", "log": str(log),
            "cv_params": str(Path(__file__).resolve().parent.parent / "traffic_algos"
                             / "paramsets" / "cv_default.json")}


UNWRITABLE = [
    ("sim", ["sim", "--n", "4", "--duration", "40", "--log", "{dir}"], "is a directory"),
    ("sim", ["sim", "--n", "4", "--duration", "40", "--log", "{under_file}"], "is a file"),
    ("sitl", ["sitl", "--n", "1", "--duration", "1", "--log", "{proc}"], "--log"),
    ("sitl", ["sitl", "--n", "1", "--duration", "1", "--summary", "{dir}"], "--summary"),
    ("run", ["run", "--n", "3", "--duration", "40", "--log", "{under_file}"], "--log"),
    ("plot", ["plot", "{log}", "--out", "{file}"], "is a file"),
    ("plot", ["plot", "{log}", "--out", "{proc}"], "cannot create"),
    ("export-tlog", ["log", "export-tlog", "{log}", "--vehicle", "1", "--out", "{proc}"], "--out"),
    ("export-tlog", ["log", "export-tlog", "{log}", "--vehicle", "1", "--out", "{dir}"],
     "is a directory"),
    ("metrics", ["metrics", "{dir}"], "{dir}"),
    ("log info", ["log", "info", "{under_file}"], "x.out"),
    ("replay", ["replay", "{dir}"], "{dir}"),
    ("evolve", ["evolve", "--algo", "cv", "--scenario", "random", "--mfp", "25",
                "--out", "{proc}"], "cannot create"),
    ("scan", ["scan", "--params", "{cv_params}", "--scenario", "random", "--mfp", "20:30:10",
              "--out", "{file}"], "is a file"),
    ("delay-study", ["delay-study", "--out", "{under_file}"], "--out"),
    ("validate", ["validate", "{cv_params}", "--report", "{proc}"], "--report"),
    ("validate", ["validate", "{cv_params}", "--junit", "{dir}"], "--junit"),
]

MALFORMED = [
    ("sim", ["sim", "--n", "lots"], "--n"),
    ("sim", ["sim", "--n", "100001"], "at most 100000"),
    ("sim", ["sim", "--duration", "10"], "first 30 s"),
    ("sitl", ["sitl", "--speed", "fast"], "--speed"),
    ("sitl", ["sitl", "--base-port", "70000"], "--base-port"),
    ("sitl", ["sitl", "--loss-ratio", "-1"], "--loss-ratio"),
    ("companions", ["companions", "--n", "0"], "--n"),
    ("run", ["run", "--n", "30000"], "at most 1000 vehicles"),
    ("run", ["run", "--mfp", "nan"], "--mfp"),
    ("metrics", ["metrics", "{log}", "--v0", "abc"], "--v0"),
    ("export-tlog", ["log", "export-tlog", "{log}", "--vehicle", "0"], "--vehicle"),
    ("replay", ["replay", "{log}", "--gcs", "udp:127.0.0.1:99999"], "1 … 65535"),
    ("replay", ["replay", "{log}", "--base-port", "-5"], "--base-port"),
    ("plot", ["plot", "{file}"], "{file}"),
    ("evolve", ["evolve", "--popsize", "many"], "--popsize"),
    ("scan", ["scan", "--params", "{cv_params}", "--scenario", "random", "--mfp", "20:x"], "--mfp"),
    ("delay-study", ["delay-study", "--seeds", "0"], "--seeds"),
    ("validate", ["validate", "{cv_params}", "--seeds", "none"], "--seeds"),
]


@pytest.mark.parametrize("what,argv,needle", UNWRITABLE,
                         ids=[f"{w}-{i}" for i, (w, *_) in enumerate(UNWRITABLE)])
def test_unwritable_or_wrong_kind_of_path(places, what, argv, needle):
    r = uav(*(a.format(**places) for a in argv))
    assert_one_line_exit_2(r, needle.format(**places))


@pytest.mark.parametrize("what,argv,needle", MALFORMED,
                         ids=[f"{w}-{i}" for i, (w, *_) in enumerate(MALFORMED)])
def test_malformed_value(places, what, argv, needle):
    r = uav(*(a.format(**places) for a in argv))
    assert_one_line_exit_2(r, needle.format(**places))


def test_refused_output_leaves_no_file_and_creates_parents_when_allowed(places, tmp_path):
    """The one rule: missing parents are created; a refused path leaves nothing behind."""
    out = tmp_path / "new" / "deeper" / "run.mcap"
    r = uav("sim", "--n", "4", "--duration", "40", "--log", str(out))
    assert r.returncode == 0, r.stderr
    assert out.stat().st_size > 0
    tl = tmp_path / "t" / "v1.tlog"
    r = uav("log", "export-tlog", places["log"], "--vehicle", "1", "--out", str(tl))
    assert r.returncode == 2 and "no MAVLink" in r.stderr      # sim logs carry no MAVLink
    assert not tl.exists()                                     # the probe left nothing
    plots = tmp_path / "p" / "q"
    r = uav("plot", places["log"], "--out", str(plots))
    assert r.returncode == 0, r.stderr
    assert (plots / "timeseries.png").exists()


def test_run_with_a_port_in_use_exits_2():
    base = free_base(3)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", base))           # the SITL's offboard port of vehicle 1
    try:
        r = uav("run", "--n", "3", "--duration", "40", "--base-port", str(base),
                "--log", f"/tmp/uavtraffic-port-{base}.mcap",
                timeout=120)
    finally:
        s.close()
    assert r.returncode == 2, r.stderr
    assert "already in use" in r.stderr and "Traceback" not in r.stderr
    Path(f"/tmp/uavtraffic-port-{base}.mcap").unlink(missing_ok=True)


def test_output_into_a_closed_pipe_is_no_traceback():
    """`uavtraffic algorithms --json | head -c 100`: the reader leaving early is not an error.
    The pipe's read end is closed before the command starts, so its first write fails."""
    import os

    r_fd, w_fd = os.pipe()
    os.close(r_fd)
    try:
        proc = subprocess.run(PY + ["algorithms", "--json"], stdout=w_fd, stderr=subprocess.PIPE,
                              text=True, timeout=120)
    finally:
        os.close(w_fd)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "", proc.stderr


def test_sitl_remote_host_that_does_not_resolve_is_refused():
    """`sitl --remote no-such-host.invalid` used to start and drop every frame it sent."""
    r = uav("sitl", "--n", "1", "--remote", "no-such-host.invalid", "--duration", "2",
            "--base-port", str(free_base(1)), timeout=60)
    assert_one_line_exit_2(r, "cannot resolve 'no-such-host.invalid'")
