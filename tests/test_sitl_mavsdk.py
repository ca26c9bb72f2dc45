"""Unmodified MAVSDK-Python (PyPI, v4) flies several simulated PX4 vehicles."""
from __future__ import annotations

import asyncio
import math
import time

from mavsdk.asyncio import ComponentType, Configuration, Mavsdk   # a test dependency: no skip
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.offboard import OffboardAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync
from mavsdk.plugins.offboard import VelocityNedYaw
from mavsdk.plugins.telemetry import FlightMode

from test_sitl_util import sitl

SPEED = 2.0   # MAVSDK streams setpoints at 20 Hz wall = 10 Hz vehicle time


async def _until(pred, timeout: float, what: str):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        v = await pred()
        if v:
            return v
        await asyncio.sleep(0.05)
    raise AssertionError(f"timeout waiting for {what}")


async def _fly(port: int, vel: tuple[float, float], results: dict, key: int) -> None:
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as m:
        await m.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await m.first_autopilot(timeout_s=10.0)
        assert system is not None
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)

        async def healthy():
            h = await tel.health()
            return h.is_global_position_ok and h.is_home_position_ok and h.is_armable
        await _until(healthy, 10, "health")
        await act.arm()
        await _until(tel.armed, 5, "armed")
        await act.takeoff()

        async def airborne():
            return (await tel.position()).relative_altitude_m > 2.0
        await _until(airborne, 15, "takeoff")
        await _until(lambda: _mode_is(tel, FlightMode.HOLD), 10, "hold after takeoff")
        start = (await tel.position_velocity_ned()).position
        await off.set_velocity_ned(VelocityNedYaw(vel[0], vel[1], 0.0, 0.0))
        await asyncio.sleep(0.2)
        await off.start()
        await _until(lambda: _mode_is(tel, FlightMode.OFFBOARD), 3, "offboard mode")
        await asyncio.sleep(6.0 / SPEED)    # 6 s of vehicle time
        pv = await tel.position_velocity_ned()
        results[key] = {"start": start, "end": pv.position, "vel": pv.velocity}
        await off.stop()
        await _until(lambda: _mode_is(tel, FlightMode.HOLD), 5, "hold after offboard stop")
        await act.land()

        async def landed():
            return not await tel.in_air()
        await _until(landed, 30, "landing")
        async def disarmed():
            return not await tel.armed()
        await _until(disarmed, 10, "auto-disarm after landing")
        results[key]["landed"] = True


async def _mode_is(tel, mode) -> bool:
    return await tel.flight_mode() == mode


def test_mavsdk_flies_three_px4_vehicles() -> None:
    cmds = {0: (2.0, 0.0), 1: (0.0, 2.0), 2: (-1.5, 1.5)}
    with sitl(3, "--speed", str(SPEED)) as s:
        results: dict = {}

        async def main():
            await asyncio.gather(*(_fly(s.remote(i), cmds[i], results, i) for i in cmds))
        asyncio.run(asyncio.wait_for(main(), 90))
    for i, (vn, ve) in cmds.items():
        r = results[i]
        assert r["landed"]
        dn = r["end"].north_m - r["start"].north_m
        de = r["end"].east_m - r["start"].east_m
        # ~6-7 s of vehicle time at v with tau = 1 s: about 5-6.5 v along the command
        speed = math.hypot(vn, ve)
        moved = math.hypot(dn, de)
        assert (dn * vn + de * ve) / (moved * speed) > 0.97, (i, dn, de)
        assert 4.0 * speed < moved < 8.5 * speed, (i, moved)
        # outer noise (sigma_outer = 0.2 m²/s³, tau = 1 s) gives ~0.45 m/s velocity std
        assert math.isclose(r["vel"].north_m_s, vn, abs_tol=1.4)
        assert math.isclose(r["vel"].east_m_s, ve, abs_tol=1.4)
        assert abs(r["end"].down_m - r["start"].down_m) < 0.6
