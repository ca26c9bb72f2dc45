"""A world split over SITL processes (`sitl --shards K`, `run --shards K`): the same
flight as one process, bit for bit, over real TCP and UDP on several loopback addresses;
bad input refused with one line; a shard that dies ends the run with its stderr."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import UAV
from logs.reader import logged_until_s, read_run
from sitl.shards import (Sample, config_difference, pack_radio, pack_tick, shard_ranges,
                         unpack_radio, unpack_tick)
from test_sitl_util import free_base, popen_on_free_ports, run_on_free_ports


def test_shard_ranges_split_the_fleet_into_consecutive_near_equal_parts():
    parts = shard_ranges(1000, 3)
    assert [len(r) for r in parts] == [333, 333, 334]
    assert [i for r in parts for i in r] == list(range(1000))
    with pytest.raises(ValueError, match="more than --n 2"):
        shard_ranges(2, 3)


def test_tick_and_radio_messages_round_trip():
    rng = np.random.default_rng(1)
    m = 5
    s = Sample(1.5, rng.normal(size=(m, 3)), rng.normal(size=(m, 3)),
               np.arange(m, dtype=np.uint8), rng.normal(size=(m, 3)), rng.normal(size=(m, 3)))
    pos = rng.normal(size=(m, 3))
    got_pos, (got,) = unpack_tick(pack_tick(pos, [s]), m)
    assert np.array_equal(got_pos, pos) and got.t_s == 1.5
    for a, b in ((got.pos, s.pos), (got.vel, s.vel), (got.modes, s.modes),
                 (got.targets_last, s.targets_last), (got.targets_next, s.targets_next)):
        assert np.array_equal(a, b)
    entries = [(3, b"\xfd\x01frame", np.array([7, 9])), (4, b"x" * 300, np.array([8]))]
    back = unpack_radio(pack_radio(entries))
    assert [(s, raw, rx.tolist()) for s, raw, rx in back] == \
        [(s, raw, rx.tolist()) for s, raw, rx in entries]


def test_config_difference_names_the_first_setting_apart():
    assert config_difference({"a": 1, "seed": 0}, {"a": 1, "seed": 0}) is None
    assert config_difference({"seed": 0}, {"seed": 3}) == "seed is 3 there and 0 here"


def _run(tmp_path: Path, shards: int, hosts: str, tag: str) -> tuple[dict, Path]:
    log = tmp_path / f"{tag}.mcap"
    p = run_on_free_ports(lambda port: UAV + [
        "run", "--n", "6", "--mfp", "30", "--duration", "31", "--json", "--loss-ratio", "0.3",
        "--base-port", str(port), "--shard-port", str(port), "--log", str(log),
        "--shards", str(shards), "--shard-hosts", hosts], 6, timeout=240)
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1]), log


def test_sharded_lockstep_run_is_the_one_process_run_bit_for_bit(tmp_path):
    """Vehicles in different shards hear each other as in one process (same delay, range
    and loss draws): every logged state, mode and target, and every radio counter, is
    equal; three shards on 127.0.0.1, .2 and .3."""
    one, log1 = _run(tmp_path, 1, "127.0.0.1", "one")
    three, log3 = _run(tmp_path, 3, "127.0.0.1,127.0.0.2,127.0.0.3", "three")
    a, b = read_run(log1), read_run(log3)
    assert a.complete and b.complete and a.pos_ned_m.shape == b.pos_ned_m.shape == (530, 6, 3)
    for x, y in ((a.pos_ned_m, b.pos_ned_m), (a.vel_ned_m_s, b.vel_ned_m_s), (a.mode, b.mode),
                 (a.tgt_next_ned_m, b.tgt_next_ned_m), (a.times_s, b.times_s)):
        assert np.array_equal(x, y)
    assert one["sitl"]["radio_relayed"] == three["sitl"]["radio_relayed"] > 1000
    assert (one["v_eff"], one["collisions"]) == (three["v_eff"], three["collisions"])
    assert len(three["cpu_s"]["companions"]) == 3          # one companions process per shard
    shard_cpu = three["cpu_s"]["sitl_shards"]
    assert len(shard_cpu) == 3 and three["cpu_s"]["sitl"] == pytest.approx(sum(shard_cpu))
    for k in (1, 2):                  # the other shards log their own vehicles' MAVLink
        assert (tmp_path / f"three.shard{k}.mcap").stat().st_size > 10_000


def _sitl(*args: str) -> list[str]:
    return UAV + ["sitl", "--quiet", *args]


def test_more_shards_than_vehicles_is_refused():
    for cmd in (_sitl("--n", "2", "--shards", "3"), UAV + ["run", "--n", "2", "--shards", "3"]):
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2
        assert p.stderr.strip().endswith("--shards 3 is more than --n 2: each shard needs a "
                                         "vehicle") and len(p.stderr.strip().splitlines()) == 1


def test_a_shard_that_does_not_answer_is_refused():
    port = free_base(4)
    p = subprocess.run(_sitl("--n", "4", "--shards", "2", "--shard", "1", "--shard-timeout", "1",
                             "--base-port", str(port)), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip() == (f"uavtraffic sitl: error: shard 0 at 127.0.0.1:{port} does not "
                                "answer (waited 1 s, --shard-timeout)")


def test_shards_of_different_worlds_refuse_each_other():
    port = free_base(4)
    procs = [subprocess.Popen(_sitl("--n", "4", "--shards", "2", "--shard", str(k), "--seed",
                                    str(k + 1), "--base-port", str(port), "--duration", "5"),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for k in (0, 1)]
    errs = [p.communicate(timeout=60)[1] for p in procs]
    assert [p.returncode for p in procs] == [2, 2], errs
    assert errs[0].strip() == ("uavtraffic sitl: error: shard 1 flies another world than "
                               "shard 0: seed is 2 there and 1 here")
    assert len(errs[1].strip().splitlines()) == 1 and "seed is 1 there and 2 here" in errs[1]


def test_a_shard_without_the_signing_key_cannot_join():
    """With --signing-key the mesh is authenticated too: a shard holding another key is
    refused by both sides (HMAC of each other's nonce)."""
    port = free_base(4)
    procs = [subprocess.Popen(_sitl("--n", "4", "--shards", "2", "--shard", str(k),
                                    "--signing-key", ("ab" if k == 0 else "cd") * 32,
                                    "--base-port", str(port), "--duration", "5"),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for k in (0, 1)]
    errs = [p.communicate(timeout=60)[1] for p in procs]
    assert [p.returncode for p in procs] == [2, 2], errs
    assert errs[0].strip() == (f"uavtraffic sitl: error: shard 1 at 127.0.0.1:{port + 1} did "
                               "not prove it holds the signing key")
    assert "shard 0 at" in errs[1] and "did not prove it holds the signing key" in errs[1]


def test_a_shard_whose_companion_starts_late_holds_the_world_without_failing(tmp_path):
    """Lockstep holds t = 0 until every vehicle is under control: shard 1's companion
    starts 6 s after shard 0's, three times --shard-timeout, and the world waits for it
    (the waiting shards say they are alive; shard 0's companion keeps hearing HEARTBEATs)."""
    log, ready = tmp_path / "late.mcap", tmp_path / "ready"
    sitl, port = popen_on_free_ports(lambda p: _sitl(
        "--n", "2", "--shards", "2", "--lockstep", "--lockstep-wait-all", "--shard-timeout",
        "2", "--base-port", str(p), "--no-gcs", "--duration", "40", "--log", str(log),
        "--ready-file", str(ready)), 2, ready)

    def companion(agent: int) -> subprocess.Popen:
        return subprocess.Popen(UAV + ["companions", "--n", "2", "--agents", str(agent),
                                       "--lockstep", "--connect-base",
                                       f"udpin:127.0.0.1:{port - 40}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    comps = [companion(0)]
    try:
        time.sleep(6.0)
        assert sitl.poll() is None, sitl.stderr.read()
        comps.append(companion(1))
        err = sitl.communicate(timeout=120)[1]
    finally:
        for p in [sitl, *comps]:
            if p.poll() is None:
                p.kill()
    assert sitl.returncode == 0, err
    run = read_run(log)
    assert run.complete and run.times_s[-1] == pytest.approx(40.0)
    climbed = -run.pos_ned_m[:, :, 2].min(axis=0)
    assert (climbed > 5.0).all(), climbed          # both vehicles took off and flew


def _children(pid: int) -> dict[int, str]:
    out = {}
    for d in Path("/proc").iterdir():
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out[int(d.name)] = cmd
    return out


def test_a_shard_that_dies_ends_the_world_with_its_stderr_and_the_log_is_kept(tmp_path):
    log = tmp_path / "k.mcap"
    job, _ = popen_on_free_ports(lambda port: _sitl(
        "--n", "4", "--shards", "2", "--speed", "5", "--duration", "600", "--base-port",
        str(port), "--log", str(log), "--ready-file", str(tmp_path / "ready")), 4,
        tmp_path / "ready")
    try:
        end = time.monotonic() + 60
        while (logged_until_s(log) or 0.0) < 10.0:
            assert job.poll() is None and time.monotonic() < end, job.stderr.read()
            time.sleep(0.1)
        kids = _children(job.pid)
        victim = next(pid for pid, cmd in kids.items() if "--shard 1 " in cmd)
        os.kill(victim, signal.SIGKILL)
        err = job.communicate(timeout=60)[1]
    finally:
        if job.poll() is None:
            job.kill()
    assert job.returncode == 1
    assert err.startswith("uavtraffic sitl: error: shard 1 exited unexpectedly (signal "
                          "SIGKILL); its stderr ends:"), err
    run = read_run(log)              # shard 0 closed the log: the whole fleet until then
    assert not run.truncated and not run.complete and run.times_s[-1] >= 10.0
    assert run.interrupted_at_s == pytest.approx(run.times_s[-1], abs=0.2)
    assert len(kids) == 2 and all(not Path(f"/proc/{k}").exists()
                                  or "zombie" in Path(f"/proc/{k}/status").read_text()
                                  for k in kids)     # shard 0 stopped too


def test_a_ground_station_hears_each_shard_from_its_own_address(tmp_path):
    """A GCS on the usual port hears every vehicle of the split world, shard 1's from
    127.0.0.2, and pymavlink parses the frames (real UDP, real frames)."""
    from pymavlink.dialects.v20 import common as mav

    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.5)
    ready = tmp_path / "ready"
    job, _ = popen_on_free_ports(lambda port: _sitl(
        "--n", "4", "--shards", "2", "--duration", "60", "--base-port", str(port),
        "--shard-hosts", "127.0.0.1,127.0.0.2", "--gcs-remote", str(gcs.getsockname()[1]),
        "--ready-file", str(ready)), 4, ready)
    heard: dict[int, str] = {}
    parser = mav.MAVLink(None)
    try:
        end = time.monotonic() + 60
        while len(heard) < 4 and time.monotonic() < end and job.poll() is None:
            try:
                data, (host, _) = gcs.recvfrom(65535)
            except socket.timeout:
                continue
            for msg in parser.parse_buffer(data) or []:
                if msg.get_type() == "HEARTBEAT":
                    heard[msg.get_srcSystem()] = host
    finally:
        job.send_signal(signal.SIGINT)
        err = job.communicate(timeout=60)[1]
        gcs.close()
    assert heard == {1: "127.0.0.1", 2: "127.0.0.1", 3: "127.0.0.2", 4: "127.0.0.2"}, err
    assert job.returncode == 0, err


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-v"]))
