"""The one frame scanner (logs.framescan) on frames packed by pymavlink: several frames in
one datagram, resync after garbage, truncated frames, bad CRC, MAVLink 1, signed MAVLink 2."""
from __future__ import annotations

from pymavlink.dialects.v10 import common as mav1
from pymavlink.dialects.v20 import common as mav

from logs.framescan import REJECT_KINDS, scan_frames
from logs.mavframe import FULL_LEN, Signer, signing_now

KEY = bytes(range(32))


def _enc(src: int = 1, key: bytes | None = None) -> mav.MAVLink:
    m = mav.MAVLink(None, srcSystem=src, srcComponent=1)
    if key is not None:
        m.signing.secret_key = key
        m.signing.sign_outgoing = True
        m.signing.timestamp = signing_now()
    return m


def _hb(m) -> bytes:
    return m.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(m)


def _pos(m, t_ms: int = 400) -> bytes:
    return m.local_position_ned_encode(t_ms, 1.0, 2.0, -20.0, 0.5, 0.0, 0.0).pack(m)


def _scan(data: bytes, **kw):
    kinds: list[str] = []
    return scan_frames(data, kw.pop("signer", None), kinds.append, **kw), kinds


def test_several_frames_in_one_datagram_padded_to_full_length() -> None:
    m = _enc(7)
    frames = [_hb(m), _pos(m), _hb(m)]
    scan, kinds = _scan(b"".join(frames))
    assert kinds == [] and scan.tail == scan.stop == len(b"".join(frames))
    assert [f.msgid for f in scan.frames] == [mav.MAVLINK_MSG_ID_HEARTBEAT,
                                              mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
                                              mav.MAVLINK_MSG_ID_HEARTBEAT]
    assert [f.raw for f in scan.frames] == frames
    assert all((f.sysid, f.compid) == (7, 1) for f in scan.frames)
    assert all(len(f.payload) == FULL_LEN[f.msgid] for f in scan.frames)   # v2 truncates zeros
    assert mav.MAVLink(None).decode(bytearray(scan.frames[1].raw)).z == -20.0


def test_garbage_is_rejected_once_per_run_and_the_scan_resyncs() -> None:
    m = _enc()
    a, b = _hb(m), _pos(m)
    scan, kinds = _scan(b"hello" + a + b"\x00\x01junk" + b + b"tail")
    assert [f.raw for f in scan.frames] == [a, b]
    assert kinds == ["garbage", "garbage", "garbage"]


def test_a_truncated_frame_stops_the_scan_and_marks_the_tail() -> None:
    m = _enc()
    a, b = _hb(m), _pos(m)
    for cut in (3, 11, len(b) - 1):                    # in the header, header done, body
        scan, kinds = _scan(a + b[:cut])
        assert [f.raw for f in scan.frames] == [a] and kinds == ["truncated"]
        assert scan.tail == len(a) and scan.stop == len(a) + cut


def test_bad_crc_is_rejected_and_the_next_frame_still_found() -> None:
    m = _enc()
    a, b = bytearray(_pos(m)), _hb(m)
    a[-1] ^= 0xFF
    scan, kinds = _scan(bytes(a) + b)
    assert [f.raw for f in scan.frames] == [b] and kinds[0] == "crc"


def test_mavlink1_rejected_by_the_sitl_accepted_by_companions() -> None:
    v1 = mav1.MAVLink(None, srcSystem=3, srcComponent=1)
    hb1 = v1.heartbeat_encode(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4).pack(v1)
    b = _pos(_enc())
    scan, kinds = _scan(hb1 + b)
    assert kinds == ["mavlink1"] and [f.raw for f in scan.frames] == [b]
    scan, kinds = _scan(hb1 + b, mavlink1=True)
    assert kinds == [] and [(f.msgid, f.sysid) for f in scan.frames] == [
        (mav.MAVLINK_MSG_ID_HEARTBEAT, 3), (mav.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 1)]
    scan, kinds = _scan(hb1, mavlink1=True, signer=Signer(KEY))   # signing on: v1 is unsigned
    assert kinds == ["unsigned"] and scan.frames == []


def test_signed_mavlink2_checked_against_the_key() -> None:
    signed = _hb(_enc(key=KEY))
    assert signed[2] & 0x01 and len(signed) == 12 + signed[1] + 13
    scan, kinds = _scan(signed, signer=Signer(KEY))
    assert kinds == [] and [f.raw for f in scan.frames] == [signed]
    scan, kinds = _scan(signed, signer=Signer(bytes(32)))
    assert kinds == ["bad_signature"] and scan.frames == []
    scan, kinds = _scan(_hb(_enc()), signer=Signer(KEY))
    assert kinds == ["unsigned"]
    scan, kinds = _scan(signed)                          # no key: the signature is not ours to check
    assert kinds == [] and len(scan.frames) == 1


def test_wanted_ids_skip_the_rest_unchecked_and_limit_counts_pieces() -> None:
    m = _enc()
    a, b = _hb(m), bytearray(_pos(m))
    b[-1] ^= 0xFF                                        # not wanted: not even its CRC is checked
    scan, kinds = _scan(bytes(b) + a, wanted={mav.MAVLINK_MSG_ID_HEARTBEAT})
    assert kinds == [] and [f.raw for f in scan.frames] == [a]
    data = b"x" + a + a + a
    scan, kinds = _scan(data, limit=2)
    assert len(scan.frames) == 1 and kinds == ["garbage"] and scan.stop == 1 + len(a)


def test_unknown_ids_and_incompatibility_flags() -> None:
    hb = bytearray(_hb(_enc()))
    unknown = bytes(hb[:7]) + bytes((0xFF, 0xFF, 0x00)) + bytes(hb[10:])
    scan, kinds = _scan(unknown)
    assert kinds == ["unknown_msg"] and scan.frames == []
    flagged = bytearray(hb)
    flagged[2] = 0x02                                    # an incompatibility flag we do not know
    scan, kinds = _scan(bytes(flagged))
    assert kinds[0] == "garbage" and scan.frames == []
    assert set(kinds) <= set(REJECT_KINDS)
