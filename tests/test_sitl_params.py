"""Parameters as the firmwares encode them (PX4 bytewise, ArduPilot float cast), values
outside the meaningful range stored as the firmwares store them (and clamped by the
model), refusals with the old value echoed, unknown names, and the guard that survives a
failing handler."""
from __future__ import annotations

import asyncio
import socket
import struct
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
from mavsdk.asyncio.plugins.param import ParamAsync
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2

from sitl import flavours as fl
from sitl.config import ServerConfig
from sitl.server import SitlServer
from test_sitl_util import connect, free_base, sitl

M = mavutil.mavlink


def _i2f(v: int) -> float:
    return struct.unpack("<f", struct.pack("<i", v))[0]


def _value(m, name: str, timeout: float = 3.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        pv = m.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.2)
        if pv is not None and pv.param_id == name:
            return pv
    return None


def _text(m, needle: str, timeout: float = 3.0) -> str | None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        st = m.recv_match(type="STATUSTEXT", blocking=True, timeout=0.2)
        if st is not None and needle in st.text:
            return st.text
    return None


def _raw_int(pv) -> int:
    return struct.unpack("<i", struct.pack("<f", pv.param_value))[0]


def test_px4_bytewise_int32_negative_out_of_range_unknown() -> None:
    with sitl(1, "--speed", "4") as s:
        m = connect(s.remote(0))
        # the frame of the issue: REAL32-typed 3e9 to an INT32 parameter -> refused, alive
        m.mav.param_set_send(1, 1, b"MAV_SYS_ID", 3e9, M.MAV_PARAM_TYPE_REAL32)
        pv = _value(m, "MAV_SYS_ID")
        assert pv is not None and pv.param_type == M.MAV_PARAM_TYPE_INT32 and _raw_int(pv) == 1
        assert _text(m, "MAV_SYS_ID") is not None
        # -1 is the bit pattern of a NaN: still set and echoed bytewise
        m.mav.param_set_send(1, 1, b"COM_FLTMODE1", _i2f(-1), M.MAV_PARAM_TYPE_INT32)
        m.mav.param_set_send(1, 1, b"COM_FLTMODE1", _i2f(7), M.MAV_PARAM_TYPE_INT32)
        pv = _value(m, "COM_FLTMODE1")
        assert pv is not None and _raw_int(pv) == -1
        assert _raw_int(_value(m, "COM_FLTMODE1")) == 7
        # out of range: stored and echoed as PX4 does, a STATUSTEXT says how it flies
        m.mav.param_set_send(1, 1, b"COM_OBL_RC_ACT", _i2f(-1), M.MAV_PARAM_TYPE_INT32)
        assert _raw_int(_value(m, "COM_OBL_RC_ACT")) == -1
        assert "flies 0" in _text(m, "COM_OBL_RC_ACT")
        m.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", -94.07, M.MAV_PARAM_TYPE_REAL32)
        assert abs(_value(m, "COM_OF_LOSS_T").param_value + 94.07) < 1e-4
        m.mav.param_set_send(1, 1, b"COM_OF_LOSS_T", float("nan"), M.MAV_PARAM_TYPE_REAL32)
        assert abs(_value(m, "COM_OF_LOSS_T").param_value + 94.07) < 1e-4   # NaN refused
        # unknown names: PX4's STATUSTEXT, no PARAM_VALUE
        m.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
        assert _text(m, "[pm] unknown param: NO_SUCH_PARAM") is not None
        m.mav.param_request_read_send(1, 1, b"ALSO_MISSING", -1)
        assert _text(m, "[pm] unknown param: ALSO_MISSING") is not None
        assert s.proc.poll() is None
        summary = s.stop()
    assert summary["handler_errors"] == 0


def test_ardupilot_float_cast_range_and_silence_on_unknown() -> None:
    with sitl(1, "--speed", "4", "--flavour", "ardupilot") as s:
        m = connect(s.remote(0))
        m.mav.param_set_send(1, 1, b"DISARM_DELAY", 7.6, M.MAV_PARAM_TYPE_INT8)
        pv = _value(m, "DISARM_DELAY")
        assert pv.param_type == M.MAV_PARAM_TYPE_INT8 and pv.param_value == 7.0
        m.mav.param_set_send(1, 1, b"DISARM_DELAY", 300.0, M.MAV_PARAM_TYPE_INT8)
        assert _value(m, "DISARM_DELAY").param_value == 127.0   # AP_Int8 constrains
        m.mav.param_set_send(1, 1, b"WPNAV_SPEED", 5000.0, M.MAV_PARAM_TYPE_REAL32)
        assert _value(m, "WPNAV_SPEED").param_value == 5000.0   # stored, as ArduPilot
        assert "flies 2000" in _text(m, "WPNAV_SPEED")
        m.mav.param_set_send(1, 1, b"SYSID_THISMAV", 3e9, M.MAV_PARAM_TYPE_REAL32)
        pv = _value(m, "SYSID_THISMAV")
        assert pv.param_type == M.MAV_PARAM_TYPE_INT16 and pv.param_value == 32767.0
        m.mav.param_set_send(1, 1, b"NO_SUCH_PARAM", 1.0, M.MAV_PARAM_TYPE_REAL32)
        assert _value(m, "NO_SUCH_PARAM", timeout=1.0) is None      # ArduPilot 4.5: silent
        summary = s.stop()
    assert summary["handler_errors"] == 0


def test_mavsdk_set_param_int_negative_on_px4() -> None:
    async def main(port: int) -> tuple:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mv:
            await mv.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mv.first_autopilot(timeout_s=10.0)
            par = ParamAsync(system)
            await par.set_param_int("COM_FLTMODE1", -1)
            got = await par.get_param_int("COM_FLTMODE1")
            await par.set_param_float("MPC_XY_CRUISE", 7.5)
            return got, await par.get_param_float("MPC_XY_CRUISE")
    with sitl(1, "--speed", "2") as s:
        got, cruise = asyncio.run(asyncio.wait_for(main(s.remote(0)), 60))
    assert got == -1 and abs(cruise - 7.5) < 1e-6


def test_mavsdk_out_of_range_set_succeeds_at_once_and_model_clamps() -> None:
    """As against PX4: MAVSDK's set_param_* of a value outside the range is answered by
    its PARAM_VALUE at once (it used to retry five times and report TIMEOUT)."""
    async def main(port: int) -> tuple:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mv:
            await mv.add_any_connection(f"udpin://127.0.0.1:{port}")
            system = await mv.first_autopilot(timeout_s=10.0)
            par = ParamAsync(system)
            t0 = time.monotonic()
            await par.set_param_float("MPC_XY_CRUISE", 50.0)          # max 20
            await par.set_param_int("COM_OBL_RC_ACT", 9)              # max 7
            took = time.monotonic() - t0
            return (took, await par.get_param_float("MPC_XY_CRUISE"),
                    await par.get_param_int("COM_OBL_RC_ACT"))
    with sitl(1, "--speed", "2") as s:
        took, cruise, act = asyncio.run(asyncio.wait_for(main(s.remote(0)), 60))
    assert took < 3.0 and cruise == 50.0 and act == 9, (took, cruise, act)
    store = SitlServer(ServerConfig(n=1)).vehicles[0].params
    store.set("MPC_XY_CRUISE", struct.pack("<f", 50.0), M.MAV_PARAM_TYPE_REAL32)
    assert store["MPC_XY_CRUISE"] == 50.0 and store.effective("MPC_XY_CRUISE") == 20.0


def test_guard_counts_reports_once_and_goes_on(monkeypatch) -> None:
    """A handler that raises: counted every time, one STATUSTEXT per kind, server serves on."""
    base = free_base(1)
    srv = SitlServer(ServerConfig(n=1, base_port=base, gcs=False))

    def boom(i, link, fr, msg):
        raise RuntimeError("injected")
    monkeypatch.setitem(srv.handlers, M.MAVLINK_MSG_ID_PARAM_SET, boom)
    srv.open()
    cli = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cli.bind(("127.0.0.1", base - 40))
    cli.settimeout(0.2)
    enc = mav2.MAVLink(None, srcSystem=255, srcComponent=190)
    try:
        for _ in range(3):
            cli.sendto(mav2.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 3.0, 9).pack(enc),
                       ("127.0.0.1", base))
        cli.sendto(mav2.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0)
                   .pack(enc), ("127.0.0.1", base))
        got: list = []
        parser = mav2.MAVLink(None)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 2.0 and not any(g.get_type() == "AUTOPILOT_VERSION" for g in got):
            srv.poll(0.05)
            try:
                got += parser.parse_buffer(cli.recv(65536)) or []
            except socket.timeout:
                pass
        texts = [g.text for g in got if g.get_type() == "STATUSTEXT"]
        assert texts == ["SITL error: PARAM_SET: RuntimeError"], texts
        assert any(g.get_type() == "AUTOPILOT_VERSION" for g in got)
        summ = srv.summary()
        assert summ["handler_errors"] == 3
        assert summ["handler_error_kinds"] == {"PARAM_SET: RuntimeError": 3}
    finally:
        srv.close()
        cli.close()


def test_fleet_beyond_sysid_space_refused_in_one_line(tmp_path) -> None:
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "uavtraffic", "sitl", "--n", "1001", "--quiet"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "at most 1000 vehicles" in lines[0], r.stderr
    assert max(fl.PX4_PARAMS["MAV_SYS_ID"][3], 250) == 250
