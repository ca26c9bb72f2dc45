"""Raw MAVLink out of a log: .tlog export read by mavutil, replay to a pymavlink listener."""
from __future__ import annotations

import socket
import threading
import time

import pytest
from pymavlink import mavutil

from conftest import free_udp_port as _free_port
from logs.replay import parse_udp, parse_vehicles, replay
from logs.synth import synth_config, synth_fleet, write_synth_log
from logs.tlog import iter_frames, select_channels
from test_sitl_util import free_base
from uavtraffic.cli import main

RATES = {("gcs", "out"): {"HEARTBEAT": 1, "GLOBAL_POSITION_INT": 5},
         ("gcs", "in"): {"HEARTBEAT": 1},
         ("offboard", "out"): {"LOCAL_POSITION_NED": 10}}


@pytest.fixture(scope="module")
def mav_log(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("mav") / "mav.mcap")
    write_synth_log(path, synth_fleet(synth_config(3, 6.0, seed=7)), mavlink_rates=RATES)
    return path


def test_export_tlog_read_by_mavutil(mav_log, tmp_path, capsys):
    out = str(tmp_path / "v2.tlog")
    assert main(["log", "export-tlog", mav_log, "--vehicle", "2", "--out", out]) == 0
    assert "gcs link" in capsys.readouterr().out
    chans = select_channels(mav_log, [2], ("gcs",), ("in", "out"))
    recorded = list(iter_frames(mav_log, set(chans)))
    conn = mavutil.mavlink_connection(out)
    msgs = []
    while (m := conn.recv_match()) is not None:
        msgs.append(m)
    assert len(msgs) == len(recorded) == 31 + 2 * 7      # t = 0 … 6 s inclusive
    assert {m.get_type() for m in msgs} == {"HEARTBEAT", "GLOBAL_POSITION_INT"}
    assert all(m.get_srcSystem() == 2 for m in msgs)
    stamps = [m._timestamp for m in msgs]
    assert stamps == sorted(stamps)
    assert stamps[0] == pytest.approx(recorded[0][0] / 1e9, abs=1e-5)
    assert stamps[-1] - stamps[0] == pytest.approx(6.0 - 0.0, abs=0.25)
    assert main(["log", "export-tlog", mav_log, "--vehicle", "9", "--out", out]) == 2


def test_replay_reaches_pymavlink_listener_with_timing(mav_log):
    port = _free_port()
    base = free_base(3)
    listener = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
    got: list[tuple[float, int, str]] = []
    t0 = [0.0]

    def go() -> None:
        t0[0] = time.monotonic()
        replay(mav_log, gcs=f"udp:127.0.0.1:{port}", speed=3.0, vehicles=[1, 3],
               base_port=base)

    th = threading.Thread(target=go)
    th.start()
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        m = listener.recv_match(blocking=True, timeout=0.3)
        if m is not None:
            got.append((time.monotonic() - t0[0], m.get_srcSystem(), m.get_type()))
        elif not th.is_alive():
            break
    th.join()
    senders = set(listener.clients)            # source addresses the listener saw
    listener.close()
    assert {g[1] for g in got} == {1, 3}
    assert len(got) == 2 * (31 + 7)                 # gcs/out of vehicles 1 and 3
    assert senders == {("127.0.0.1", base), ("127.0.0.1", base + 2)}   # base + sysid - 1
    span = got[-1][0] - got[0][0]
    assert span == pytest.approx((6.0 - 0.0) / 3.0, abs=0.3)
    hb = [g[0] for g in got if g[2] == "HEARTBEAT" and g[1] == 1]
    assert hb[1] - hb[0] == pytest.approx(1.0 / 3.0, abs=0.1)


def test_replay_argument_parsing():
    assert parse_udp("udp:127.0.0.1:14550") == ("127.0.0.1", 14550)
    assert parse_vehicles("1,3-5") == [1, 3, 4, 5]
    assert parse_vehicles(None) is None
    for bad in ("udp:host", "14550", "udp::1"):
        with pytest.raises(ValueError):
            parse_udp(bad)
    with pytest.raises(ValueError):
        parse_vehicles("a,b")
    with pytest.raises(ValueError):
        parse_vehicles("0")


def test_replay_refuses_a_vehicle_the_log_does_not_have(mav_log, capsys):
    """`--vehicles 1,9` of a 3-vehicle log: one error line naming 9, exit 2, nothing sent
    (it used to replay vehicle 1 and say nothing about 9)."""
    port = _free_port()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:
        rx.bind(("127.0.0.1", port))
        rx.settimeout(0.5)
        assert main(["replay", mav_log, "--vehicles", "1,9", "--speed", "50",
                     "--gcs", f"udp:127.0.0.1:{port}", "--base-port", str(free_base(3))]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "vehicle 9" in err[0] and "Traceback" not in err[0], err
        with pytest.raises(socket.timeout):
            rx.recv(2048)


def test_replay_to_an_unknown_host_is_one_line_exit_2(mav_log, capsys):
    """`--gcs udp:no-such-host.invalid:14550` used to raise socket.gaierror at the first send
    (traceback, exit 1); the address is now checked before the log is read."""
    assert main(["replay", mav_log, "--gcs", "udp:no-such-host.invalid:14550"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot resolve 'no-such-host.invalid'" in err[0], err
