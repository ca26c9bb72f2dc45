"""Signing timestamps: a frame signed with the right key but stamped far in the future
(2^48 - 2) is refused and counted, never adopted, and the SITL keeps serving."""
from __future__ import annotations

import socket
import time

from pymavlink import mavutil

from logs.mavframe import TS_MAX, FrameTx, Signer, signing_now
from test_sitl_util import command, latest, sitl

M = mavutil.mavlink
KEY = bytes(range(32))


def test_signer_refuses_future_timestamp_and_never_overflows() -> None:
    rx = Signer(KEY)
    tx = FrameTx(255, 190, Signer(KEY, ts=(1 << 48) - 3))
    raw = tx.frame(0, bytes(9))
    assert rx.check(raw, 255, 190) == "future_timestamp"
    assert rx.ts < signing_now() + 10_000_000          # not adopted
    ok = FrameTx(255, 190, Signer(KEY)).frame(0, bytes(9))
    assert rx.check(ok, 255, 190) is None
    s = Signer(KEY, ts=TS_MAX)
    s.sign(b"\xfd" + bytes(11), 0)                      # saturates instead of struct.error
    assert s.ts == TS_MAX


def test_future_signed_frame_does_not_end_the_sitl() -> None:
    with sitl(1, "--signing-key", KEY.hex(), "--speed", "4") as s:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{s.remote(0)}", source_system=255,
                                       source_component=190, dialect="common")
        m.wait_heartbeat(timeout=10)   # pymavlink switches to MAVLink 2 here (a new parser)
        m.setup_signing(KEY, sign_outgoing=True)
        evil = FrameTx(250, 1, Signer(KEY, ts=(1 << 48) - 3))
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.sendto(evil.frame(M.MAVLINK_MSG_ID_HEARTBEAT, bytes(9)), ("127.0.0.1", s.base))
        sock.close()
        time.sleep(0.5)
        assert s.proc.poll() is None
        assert latest(m, "HEARTBEAT") is not None
        assert command(m, M.MAV_CMD_REQUEST_MESSAGE, 148) == M.MAV_RESULT_ACCEPTED
        summary = s.stop()
    assert summary["rejected_per_vehicle"][0]["future_timestamp"] == 1
    assert summary["handler_errors"] == 0
