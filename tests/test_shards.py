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
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import UAV, children_of
from logs.reader import logged_until_s, read_run
from sitl.shard_wire import (Sample, ShardError, config_difference, pack_radio, pack_tick,
                             shard_ranges, unpack_radio, unpack_tick)
from sitl.shards import RADIO, TICK, ShardMesh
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
    body = pack_radio(entries)
    back = unpack_radio(body, range(7, 10))
    assert [(s, raw, rx.tolist()) for s, raw, rx in back] == \
        [(s, raw, rx.tolist()) for s, raw, rx in entries]
    with pytest.raises(ShardError, match="outside 8..9"):      # not this shard's vehicles
        unpack_radio(body, range(8, 10))
    with pytest.raises(ShardError, match="does not parse"):
        unpack_radio(body[:-10], range(7, 10))
    with pytest.raises(ShardError, match="does not parse"):
        unpack_tick(pack_tick(pos, [s])[:-3], m)


def test_config_difference_names_the_first_setting_apart():
    assert config_difference({"a": 1, "seed": 0}, {"a": 1, "seed": 0}) is None
    assert config_difference({"seed": 0}, {"seed": 3}) == "seed is 3 there and 0 here"


def _mesh_pair(key: bytes | None = None, timeout_s: float = 5.0) -> list[ShardMesh]:
    """Two joined meshes on 127.0.0.1 (real TCP), shard 1 joining from a thread."""
    base = free_base(2)
    addrs = [("127.0.0.1", base), ("127.0.0.1", base + 1)]
    meshes = [ShardMesh(k, addrs, {"n": 4}, timeout_s, lambda: False, key) for k in (0, 1)]
    for m in meshes:
        m.listen()
    t = threading.Thread(target=meshes[1].connect)
    t.start()
    meshes[0].connect()
    t.join(10)
    assert set(meshes[0].peers) == {1} and set(meshes[1].peers) == {0}
    return meshes


def test_mesh_large_messages_both_ways_at_once_do_not_block():
    """Each side sends 8 MB before reading (more than any socket buffer): the sends read
    the other side meanwhile, so neither blocks the other."""
    a, b = _mesh_pair()
    big = [bytes([k]) * (8 << 20) for k in (1, 2)]
    got: dict[int, bytes | None] = {}

    def side(m: ShardMesh, k: int) -> None:
        m.send(1 - k, RADIO, 7, big[k])
        got[k] = m.receive(1 - k, RADIO, 7, 1.4)

    threads = [threading.Thread(target=side, args=(m, k)) for k, m in enumerate((a, b))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(30)
    assert got == {0: big[1], 1: big[0]}
    a.abort()
    b.abort()


def test_mesh_last_words_bye_fail_silence_and_a_stray_connection():
    a, b = _mesh_pair(key=b"k" * 32, timeout_s=1.0)
    a.close()                                          # stopped on purpose: BYE
    assert b.receive(0, TICK, 3, 0.6) is None and 0 in b.ended
    b.abort()
    a, b = _mesh_pair(timeout_s=1.0)
    a.close("RuntimeError: disk full")                 # failed: FAIL with the reason
    with pytest.raises(ShardError, match="shard 0 failed at t = 0.6 s: RuntimeError: disk full"):
        b.receive(0, TICK, 3, 0.6)
    b.abort()
    a, b = _mesh_pair(timeout_s=1.0)
    with pytest.raises(ShardError, match="sent nothing for 1 s"):
        b.receive(0, TICK, 3, 0.6)                     # alive but silent: a failure
    a.abort()
    with pytest.raises(ShardError, match="dropped its link"):
        b.receive(0, TICK, 3, 0.6)                     # gone without a word
    b.abort()
    # a stray connection that says nothing, then one that is no shard: dropped, the join
    # goes on and the real shard gets in
    base = free_base(2)
    addrs = [("127.0.0.1", base), ("127.0.0.1", base + 1)]
    m0 = ShardMesh(0, addrs, {"n": 4}, 10.0, lambda: False)
    m0.listen()
    silent = socket.create_connection(addrs[0])
    junk = socket.create_connection(addrs[0])
    junk.sendall(b"GET / HTTP/1.1\r\n\r\n")
    m1 = ShardMesh(1, addrs, {"n": 4}, 10.0, lambda: False)
    m1.listen()
    t = threading.Thread(target=m1.connect)
    t.start()
    m0.connect()
    t.join(10)
    assert set(m0.peers) == {1}
    for c in (silent, junk):
        c.close()
    m0.abort()
    m1.abort()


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
    for cmd in (_sitl("--n", "2", "--shards", "3"), UAV + ["run", "--n", "2", "--shards", "3"],
                UAV + ["companions", "--n", "2", "--shards", "3", "--shard", "0"]):
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
        assert p.returncode == 2
        assert p.stderr.strip().endswith("--shards 3 is more than --n 2: each shard needs a "
                                         "vehicle") and len(p.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("cmd, says", [
    (["sitl", "--n", "4", "--shard", "1"], "--shard 1 needs --shards K (the SITL's shard count)"),
    (["companions", "--n", "4", "--shard", "1"], "--shard 1 needs --shards K"),
    (["sitl", "--n", "4", "--shards", "2", "--shard", "3"], "--shard 3: give 0 to 1 (--shards 2)"),
    (["run", "--n", "4", "--shards", "2", "--shard-hosts", "127.0.0.1,10.9.8.7"],
     "--shard-hosts 10.9.8.7: `run` starts every shard on this machine"),
])
def test_shard_flags_that_cannot_work_are_refused(cmd, says):
    p = subprocess.run(UAV + cmd, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1, p.stderr
    assert says in p.stderr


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
    """With --signing-key the mesh is authenticated too (HMAC of both nonces): a shard
    holding another key is refused, and the shard it dialled waits on for a real one."""
    port = free_base(4)
    procs = [subprocess.Popen(_sitl("--n", "4", "--shards", "2", "--shard", str(k),
                                    "--signing-key", ("ab" if k == 0 else "cd") * 32,
                                    "--base-port", str(port), "--duration", "5",
                                    "--shard-timeout", "3"),
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for k in (0, 1)]
    errs = [p.communicate(timeout=60)[1] for p in procs]
    assert [p.returncode for p in procs] == [2, 2], errs
    assert errs[1].strip() == (f"uavtraffic sitl: error: shard 0 at 127.0.0.1:{port}: it did "
                               "not prove it holds the signing key")
    assert errs[0].strip() == (f"uavtraffic sitl: error: shard 1 (127.0.0.1:{port + 1}) did "
                               "not join within 3 s (--shard-timeout); a connection from "
                               "127.0.0.1 was refused: it did not prove it holds the signing key")


def test_a_shard_address_off_loopback_needs_the_key():
    p = subprocess.run(_sitl("--n", "2", "--shards", "2", "--shard-hosts", "127.0.0.1,10.9.8.7"),
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2
    assert p.stderr.strip() == (
        "uavtraffic sitl: error: shard address 10.9.8.7:14581 is reachable from other machines "
        "and the shards' links are unsigned (anyone could join the world): give "
        "--signing-key, or --insecure to accept that")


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
        return subprocess.Popen(UAV + ["companions", "--n", "2", "--shards", "2", "--shard",
                                       str(agent),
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


def test_a_shard_that_dies_ends_the_world_with_its_stderr_and_the_log_is_kept(tmp_path):
    """Three shards; the middle one is killed: the other two fail with it (each tells the
    other), the launcher names the dead one, and shard 0's log is closed, whole."""
    log = tmp_path / "k.mcap"
    job, _ = popen_on_free_ports(lambda port: _sitl(
        "--n", "6", "--shards", "3", "--speed", "5", "--duration", "600", "--base-port",
        str(port), "--log", str(log), "--ready-file", str(tmp_path / "ready")), 6,
        tmp_path / "ready")
    try:
        end = time.monotonic() + 60
        while (logged_until_s(log) or 0.0) < 10.0:
            assert job.poll() is None and time.monotonic() < end, job.stderr.read()
            time.sleep(0.1)
        kids = children_of(job.pid)
        victim, = children_of(job.pid, "--shard 1 ")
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
    assert len(kids) == 3 and all(not Path(f"/proc/{k}").exists()
                                  or "zombie" in Path(f"/proc/{k}/status").read_text()
                                  for k in kids)     # shards 0 and 2 stopped too


def test_ctrl_c_stops_every_shard_while_they_hold_t0(tmp_path):
    """Lockstep holds t = 0 until every vehicle is under control; nobody flies, so the
    world holds; Ctrl-C to `sitl --shards 2` stops both shards there, cleanly."""
    ready = tmp_path / "ready"
    job, _ = popen_on_free_ports(lambda port: _sitl(
        "--n", "4", "--shards", "2", "--lockstep", "--lockstep-wait-all", "--base-port",
        str(port), "--log", str(tmp_path / "h.mcap"), "--ready-file", str(ready)), 4, ready)
    time.sleep(1.0)
    kids = children_of(job.pid)
    job.send_signal(signal.SIGINT)
    err = job.communicate(timeout=60)[1]
    assert job.returncode == 0, err
    assert err.count("uavtraffic sitl: stopped at t=0.0 s") == 2, err
    assert len(kids) == 2 and not any(Path(f"/proc/{k}").exists() and "zombie" not in
                                      Path(f"/proc/{k}/status").read_text() for k in kids)
    assert (tmp_path / "h.mcap").read_bytes().endswith(b"\x89MCAP0\r\n")   # closed, whole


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
