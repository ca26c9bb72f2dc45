"""Message and command handlers of the SITL server (a mixin of :class:`sitl.server.SitlServer`).

Every incoming frame goes through :meth:`MessageHandlers._datagram`, which runs each
handler behind one guard: an exception there is counted (``handler_errors`` in the run
summary, per kind ``MSGNAME: ExceptionType``), reported once per kind (STATUSTEXT on the
link, an ``error`` log event, the traceback on stderr) and the frame is dropped — no input
can end the process; what one vehicle's input may cost per tick is bounded by
:mod:`sitl.isolation`, so it cannot stall the other vehicles.

Replies go to the address a valid frame last came from.  Only the offboard link feeds the
radio: UTM_GLOBAL_POSITION arriving on the GCS link is not relayed.
"""
from __future__ import annotations

import math
import sys
import time
import traceback

import numpy as np
from pymavlink.dialects.v20 import common as mav

from logs.geo import geodetic_to_ned
from sitl import mavwire as mw
from sitl import mission_protocol as mp
from sitl.params import PARAM_SET_RAW, SEVERITY_PARAM_REFUSED, SEVERITY_PARAM_UNKNOWN, param_name
from sitl.telemetry import DEFAULT_RATES_HZ, STREAMABLE, autopilot_version, period_ticks, statustext

MAX_ERROR_KINDS = 64
NOTICE_MIN_INTERVAL_S = 1.0
NOTICE_TABLE_MAX = 512
GLOBAL_SPT = mav.MAVLink_set_position_target_global_int_message.unpacker
_GLOBAL_ABS = (mav.MAV_FRAME_GLOBAL, mav.MAV_FRAME_GLOBAL_INT)
_GLOBAL_REL = (mav.MAV_FRAME_GLOBAL_RELATIVE_ALT, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
               mav.MAV_FRAME_GLOBAL_TERRAIN_ALT, mav.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)
FTP_NAK, FTP_ERR_UNKNOWN_COMMAND = 129, 9
M = mav


class MessageHandlers:
    """Handlers for every message the simulated autopilots answer (see module docstring)."""

    # ------------------------------------------------------------------ guard
    def _datagram(self, i: int, link, data: bytes, addr) -> None:
        try:
            frames = self._split_budgeted(i, data)       # sitl.isolation: bounded per tick
        except Exception as exc:                     # the splitter itself: count, go on
            self._fault(i, link, "datagram", exc)
            return
        for fr in frames:
            try:
                self._frame(i, link, fr, addr)
            except Exception as exc:
                name = getattr(mav.mavlink_map.get(fr.msgid), "msgname", str(fr.msgid))
                self._fault(i, link, name, exc)

    def _fault(self, i: int, link, what: str, exc: Exception) -> None:
        """One guarded handler failed: count it, report its kind once, carry on."""
        kind = f"{what}: {type(exc).__name__}"
        kinds = self.handler_error_kinds
        if kind not in kinds and len(kinds) >= MAX_ERROR_KINDS:
            kind = "other"
        self.handler_errors += 1
        kinds[kind] = kinds.get(kind, 0) + 1
        if kinds[kind] > 1:
            return
        try:                             # the report itself must not raise out of run()
            self._reply(i, link, 253, statustext(mav.MAV_SEVERITY_ERROR, f"SITL error: {kind}"))
        except Exception:
            pass
        if self.log is not None:
            self.log.event(self.t, i, "error", f"handler error {kind}: {exc}")
        sys.stderr.write(f"uavtraffic sitl: vehicle {i + 1}: handler error {kind} (reported "
                         f"once, input dropped):\n{traceback.format_exc()}")
        sys.stderr.flush()

    def _reject(self, i: int, kind: str) -> None:
        self.rejected[i][kind] += 1
        c = self.rejected[i][kind]
        if self.log is not None and (c & (c - 1)) == 0:   # 1, 2, 4, 8, ... per kind
            self.log.event(self.t, i, "rejected", f"{kind} input (total {c})")

    # ------------------------------------------------------------------ dispatch
    def _frame(self, i: int, link, fr: mw.Frame, addr) -> None:
        v = self.vehicles[i]
        self.frames_in += 1
        if self.log is not None:
            self.log.mavlink(self.t, i, link.name, "in", fr.raw)
        if fr.msgid == mw.MSG_SPT:
            f = mw.SPT.unpack(fr.payload)
            if f[13] not in (0, v.sysid):
                self._reject(i, "wrong_target")
                return
            link.remote = addr
            if v.setpoint(f, self.t, self.tg(), self._pe[i], self._ve[i]) is not None:
                self._reject(i, "bad_setpoint")
            self._drain_vehicle(i)
            return
        if fr.msgid == mw.MSG_UTM:
            link.remote = addr
            if link.name == "offboard" and self._radio_room(i):   # only offboard feeds the radio
                self._radio_pending.append((i, fr.raw))
                self._utm_heard_t[i] = self.t
                self._note_target(i, mw.UTM.unpack(fr.payload))
            return
        try:
            msg = mw.decode(fr)
        except Exception:
            self._reject(i, "garbage")
            return
        tgt = getattr(msg, "target_system", 0)
        if tgt not in (0, v.sysid):
            self._reject(i, "wrong_target")
            return
        if getattr(msg, "target_component", 0) not in (0, 1):
            return      # for another component of this system: not ours to answer
        link.remote = addr
        handler = self._HANDLERS.get(fr.msgid)
        if handler is not None:
            handler(self, i, link, fr, msg)
        self._drain_vehicle(i)

    def _note_target(self, i: int, f: tuple) -> None:
        raw = f[5:8]
        if raw == self._utm_next_raw[i]:
            return
        self._utm_next_raw[i] = raw
        nxt_lla = np.array([f[5] * 1e-7, f[6] * 1e-7, f[7] * 1e-3])
        nxt = geodetic_to_ned(nxt_lla, self.cfg.home)
        if not np.isfinite(nxt).all():
            return
        if np.isnan(self.targets_next[i]).all() or np.abs(nxt - self.targets_next[i]).max() > 1e-3:
            self.targets_last[i] = self.targets_next[i]
            self.targets_next[i] = nxt
            if np.isnan(self.targets_last[i]).all():   # before the first target: where the
                self.targets_last[i] = geodetic_to_ned(  # sender was (the fast path's rule)
                    np.array([f[1] * 1e-7, f[2] * 1e-7, f[3] * 1e-3]), self.cfg.home)

    # ------------------------------------------------------------------ replies
    _deferred: tuple | None = None

    def _reply(self, i: int, link, msgid: int, payload: bytes) -> None:
        d = self._deferred
        if d is not None and d[0] is link:
            d[1].append((msgid, payload))
            return
        if not self._reply_room(i, link):
            return
        if not link.out:
            self._pending_links.append((i, link))
        link.out.append(link.tx.frame(msgid, payload))

    def _ack(self, i, link, fr, cmd: int, result: int) -> None:
        self._reply(i, link, 77, mw.PACKERS[77].pack(cmd, result, 0, 0, fr.sysid, fr.compid))

    def _drain_vehicle(self, i: int) -> None:
        """Vehicle events → log; STATUSTEXT notices → both links (rate-limited per text);
        mission progress → MISSION_ITEM_REACHED / MISSION_CURRENT on both links."""
        v = self.vehicles[i]
        if v.events:
            if any(kind in ("mode", "arming") for kind, _ in v.events):
                self._refresh_telem()       # announce mode/arming changes at once
                hb = self.telem.payload(i, 0, v)
                for link in self.links[i]:
                    self._reply(i, link, 0, hb)
            if self.log is not None:
                for kind, text in v.events:
                    self.log.event(self.t, i, kind, text)
            v.events.clear()
        if v.notices:
            for sev, text in v.notices:
                self._notice(i, sev, text)
            v.notices.clear()
        plan = v.mission
        if plan.reached or plan.current_dirty:
            for seq in plan.reached:
                for link in self.links[i]:
                    self._reply(i, link, 46, mp.reached_payload(seq))
            plan.reached.clear()
            plan.current_dirty = False
            cur = mp.current_payload(plan, v.in_mission_mode())
            for link in self.links[i]:
                self._reply(i, link, 42, cur)

    def _notice(self, i: int, severity: int, text: str) -> None:
        """STATUSTEXT to both links of vehicle i, each text at most once a second.  The
        table of recent texts is pruned, so distinct texts cannot grow memory."""
        now = time.monotonic()
        key = (i, text)
        table = self._notice_wall
        if now - table.get(key, -10.0) < NOTICE_MIN_INTERVAL_S:
            return
        if len(table) >= NOTICE_TABLE_MAX:
            for k in [k for k, t in table.items() if now - t >= NOTICE_MIN_INTERVAL_S]:
                del table[k]
            if len(table) >= NOTICE_TABLE_MAX:
                return                  # a flood of distinct texts within one second
        table[key] = now
        for link in self.links[i]:
            self._reply(i, link, 253, statustext(severity, text))

    # ------------------------------------------------------------------ commands
    def _on_command(self, i: int, link, fr: mw.Frame, msg) -> None:
        if fr.msgid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
            prm = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                   msg.param7)
            frame = None
        else:
            prm = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x * 1e-7, msg.y * 1e-7,
                   msg.z)
            frame = msg.frame
        self._deferred = (link, [])                 # ACK first, then what was requested:
        try:                                        # framed in that order (signing stamps)
            res = self._command(i, link, msg.command, prm, frame)
        finally:
            _, later = self._deferred
            self._deferred = None
        self._ack(i, link, fr, msg.command, res)
        for mid, payload in later:
            self._reply(i, link, mid, payload)

    def _command(self, i: int, link, cmd: int, prm: tuple, frame: int | None) -> int:
        """One COMMAND_LONG / COMMAND_INT (``frame`` None for LONG; then x/y are degrees)."""
        v = self.vehicles[i]
        p_est = self._pe[i]
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_interval(link, prm[0], prm[1])
        if cmd in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                   mav.MAV_CMD_GET_HOME_POSITION):
            mid = (int(prm[0]) if cmd == mav.MAV_CMD_REQUEST_MESSAGE and math.isfinite(prm[0])
                   and 0 <= prm[0] < 1 << 24
                   else -1 if cmd == mav.MAV_CMD_REQUEST_MESSAGE
                   else 148 if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else 242)
            return self._send_requested(i, link, mid)
        if cmd == mav.MAV_CMD_DO_REPOSITION:
            target = self._global_to_ned(i, frame if frame is not None else
                                         mav.MAV_FRAME_GLOBAL, prm[4], prm[5], prm[6])
            if target is None:
                return mav.MAV_RESULT_DENIED
            return v.reposition(target, prm[0], prm[1], p_est)
        return v.command(cmd, prm, self.t, self.tg(), p_est)

    def _set_interval(self, link, mid: float, us: float) -> int:
        if not (math.isfinite(mid) and math.isfinite(us)):
            return mav.MAV_RESULT_DENIED
        if int(mid) not in STREAMABLE:
            return mav.MAV_RESULT_UNSUPPORTED
        mid = int(mid)
        if us == 0:
            link.rates[mid] = period_ticks(DEFAULT_RATES_HZ[mid], self.T)
        elif us < 0:
            link.rates[mid] = 0
        else:
            link.rates[mid] = period_ticks(1e6 / us, self.T)
        return mav.MAV_RESULT_ACCEPTED

    def _send_requested(self, i: int, link, mid: int) -> int:
        v = self.vehicles[i]
        if mid == 148:
            self._reply(i, link, 148, autopilot_version(v))
        elif mid in STREAMABLE:
            self._refresh_telem()
            self._reply(i, link, mid, self.telem.payload(i, mid, v))
        elif mid == 42:
            self._reply(i, link, 42, mp.current_payload(v.mission, v.in_mission_mode()))
        else:
            return mav.MAV_RESULT_UNSUPPORTED
        return mav.MAV_RESULT_ACCEPTED

    def _global_to_ned(self, i: int, frame: int, lat: float, lon: float,
                       alt: float) -> np.ndarray | None:
        """A global position (deg, deg, m) in ``frame`` → shared NED; NaN keeps a component
        (lat/lon both 0 too, for missions); None if out of range or of an unsupported frame."""
        rel = frame in _GLOBAL_REL
        if not rel and frame not in _GLOBAL_ABS:
            return None
        out = np.full(3, np.nan)
        if math.isfinite(lat) and math.isfinite(lon):
            if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
                return None
            out[:2] = geodetic_to_ned(np.array([lat, lon, self.cfg.home[2]]), self.cfg.home)[:2]
            if (np.abs(out[:2]) > mp.MAX_ABS_ALT_M).any():
                return None         # farther than any vehicle can fly in a run
        elif math.isfinite(lat) or math.isfinite(lon):
            return None
        if math.isfinite(alt):
            if abs(alt) >= mp.MAX_ABS_ALT_M:
                return None
            amsl = self.cfg.home[2] - float(self.homes[i][2]) + alt if rel else alt
            out[2] = min(self.cfg.home[2] - amsl, 0.0)
        return out

    # ------------------------------------------------------------------ modes, setpoints
    def _on_set_mode(self, i: int, link, fr: mw.Frame, msg) -> None:
        v = self.vehicles[i]
        if v.px4:
            prm = (float(msg.base_mode), float((msg.custom_mode >> 16) & 0xFF),
                   float((msg.custom_mode >> 24) & 0xFF), 0.0, 0.0, 0.0, 0.0)
        else:
            prm = (float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0)
        res = v.command(mav.MAV_CMD_DO_SET_MODE, prm, self.t, self.tg(), self._pe[i])
        self._ack(i, link, fr, mav.MAVLINK_MSG_ID_SET_MODE, res)

    def _on_global_setpoint(self, i: int, link, fr: mw.Frame, msg) -> None:
        """SET_POSITION_TARGET_GLOBAL_INT → the local setpoint path (same rules)."""
        v = self.vehicles[i]
        f = GLOBAL_SPT.unpack(fr.payload)
        (stamp, lat, lon, alt, vx, vy, vz, ax, ay, az, yaw, yr, mask, _ts, _tc, frame) = f
        why = None
        ned = np.zeros(3)
        if frame not in _GLOBAL_ABS + _GLOBAL_REL:
            why = f"unsupported frame {frame}"
        elif mask & 0b111 != 0b111:               # some position component used
            got = self._global_to_ned(i, frame, lat * 1e-7, lon * 1e-7, alt)
            if got is None or np.isnan(got).any():
                why = "global position out of range"
            else:
                ned = got
        if why is not None:
            v.reject_setpoint(why, self._pe[i], self._ve[i])
            self._reject(i, "bad_setpoint")
            return
        local = (stamp, *ned.tolist(), vx, vy, vz, ax, ay, az, yaw, yr, mask, 0, 0,
                 mav.MAV_FRAME_LOCAL_NED)
        if v.setpoint(local, self.t, self.tg(), self._pe[i], self._ve[i]) is not None:
            self._reject(i, "bad_setpoint")

    # ------------------------------------------------------------------ params
    def _on_param_list(self, i: int, link, fr, msg) -> None:
        self._start_param_stream(i, link)        # paced, one per link (sitl.isolation)

    def _on_param_read(self, i: int, link, fr, msg) -> None:
        store = self.vehicles[i].params
        name = param_name(fr.payload[4:20])      # PARAM_REQUEST_READ: index, sys, comp, id
        if msg.param_index >= 0:
            name = store.names[msg.param_index] if msg.param_index < len(store.names) else ""
        payload = store.value_payload(name)
        if payload is not None:
            self._reply(i, link, 22, payload)
        elif self.vehicles[i].px4:
            self._notice(i, SEVERITY_PARAM_UNKNOWN, f"[pm] unknown param: {name}")

    def _on_param_set(self, i: int, link, fr, msg) -> None:
        v = self.vehicles[i]
        raw4, _ts, _tc, pid, ptype = PARAM_SET_RAW.unpack(fr.payload)
        name = param_name(pid)
        payload, text, changed = v.params.set(name, raw4, ptype)
        if payload is not None:
            for lk in self.links[i]:          # the firmwares broadcast the new value
                self._reply(i, lk, 22, payload)
        if text is not None:
            self._notice(i, SEVERITY_PARAM_UNKNOWN if payload is None else SEVERITY_PARAM_REFUSED,
                         text)
        if changed and self.log is not None:
            self.log.event(self.t, i, "param", f"{name} = {v.params[name]:g}")

    # ------------------------------------------------------------------ missions
    def _partner(self, fr: mw.Frame) -> tuple:
        return (fr.sysid, fr.compid)

    def _send_all(self, i: int, link, replies: list) -> None:
        for mid, payload in replies:
            self._reply(i, link, mid, payload)

    def _on_mission_count(self, i: int, link, fr, msg) -> None:
        replies, cleared = mp.on_count(self.transfers[i], self._partner(fr), msg.count,
                                       msg.mission_type)
        if cleared:
            self._store_mission(i, [])
        if self.transfers[i].partner == self._partner(fr):    # not when refused as busy
            self.transfer_links[i] = link
        self._send_all(i, link, replies)

    def _on_mission_item(self, i: int, link, fr, msg) -> None:
        is_int = fr.msgid == mav.MAVLINK_MSG_ID_MISSION_ITEM_INT
        f = (mp.ITEM_INT if is_int else mp.ITEM_F).unpack(fr.payload)
        why = None
        replies, items = mp.on_item(self.transfers[i], self._partner(fr), f, is_int,
                                    lambda frame, la, lo, al: self._item_target(i, frame, la, lo, al))
        if items is not None:
            v = self.vehicles[i]
            why = (mp.first_wp_too_far(items, self.homes[i], v.p("MIS_DIST_1WP"))
                   if v.px4 else None)
            self._store_mission(i, items, why)
        self._send_all(i, link, replies)
        if items is not None and why is not None:       # after the ACK, as PX4's navigator
            self._notice(i, mav.MAV_SEVERITY_CRITICAL, why)

    def _item_target(self, i: int, frame: int, lat: float, lon: float, alt: float) -> np.ndarray:
        got = self._global_to_ned(i, frame, lat, lon, alt)
        return np.full(3, np.nan) if got is None else got

    def _store_mission(self, i: int, items: list, invalid: str | None = None) -> None:
        v = self.vehicles[i]
        v.mission.replace(items, v.px4, invalid)
        v.mission_replaced(self._pe[i])
        if self.log is not None:
            self.log.event(self.t, i, "mission", f"mission of {len(items)} items stored")

    def _on_mission_request_list(self, i: int, link, fr, msg) -> None:
        self._reply(i, link, *mp.count_reply(self.vehicles[i].mission, self._partner(fr),
                                             msg.mission_type))

    def _on_mission_request(self, i: int, link, fr, msg) -> None:
        as_int = fr.msgid == mav.MAVLINK_MSG_ID_MISSION_REQUEST_INT
        self._reply(i, link, *mp.item_reply(self.vehicles[i].mission, self._partner(fr),
                                            msg.seq, as_int, msg.mission_type))

    def _on_mission_clear(self, i: int, link, fr, msg) -> None:
        if mp.busy(self.transfers[i]):          # PX4: STATUSTEXT only, nothing cleared
            self._notice(i, mav.MAV_SEVERITY_CRITICAL, "WPM: IGN CLEAR CMD: Busy")
            return
        if msg.mission_type == mav.MAV_MISSION_TYPE_MISSION:
            self._store_mission(i, [])
        self._reply(i, link, *mp.ack(self._partner(fr), mav.MAV_MISSION_ACCEPTED,
                                     msg.mission_type))

    def _on_mission_set_current(self, i: int, link, fr, msg) -> None:
        res = self.vehicles[i].command(mav.MAV_CMD_DO_SET_MISSION_CURRENT,
                                       (float(msg.seq), 0, 0, 0, 0, 0, 0), self.t, self.tg(),
                                       self._pe[i])
        if res != mav.MAV_RESULT_ACCEPTED:
            self._notice(i, mav.MAV_SEVERITY_WARNING, "mission: no such item")
        self.vehicles[i].mission.current_dirty = True

    # ------------------------------------------------------------------ misc
    def _on_timesync(self, i: int, link, fr, msg) -> None:
        if msg.tc1 == 0:
            self._reply(i, link, 111, mw.PACKERS[111].pack(self.t_ms * 1_000_000, msg.ts1))

    def _on_ftp(self, i: int, link, fr, msg) -> None:
        """MAVLink FTP is not implemented: NAK every request at once (clients fall back)."""
        req = bytes(msg.payload)
        seq = (req[0] | (req[1] << 8)) + 1
        body = bytes((seq & 0xFF, (seq >> 8) & 0xFF, req[2], FTP_NAK, 1, req[3], 0, 0)) + \
            req[8:12] + bytes((FTP_ERR_UNKNOWN_COMMAND,))
        self._reply(i, link, 110, mw.PACKERS[110].pack(0, fr.sysid, fr.compid,
                                                       *body.ljust(251, b"\0")))

    _HANDLERS = {
        M.MAVLINK_MSG_ID_COMMAND_LONG: _on_command,
        M.MAVLINK_MSG_ID_COMMAND_INT: _on_command,
        M.MAVLINK_MSG_ID_SET_MODE: _on_set_mode,
        M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: _on_global_setpoint,
        M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: _on_param_list,
        M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: _on_param_read,
        M.MAVLINK_MSG_ID_PARAM_SET: _on_param_set,
        M.MAVLINK_MSG_ID_MISSION_COUNT: _on_mission_count,
        M.MAVLINK_MSG_ID_MISSION_ITEM_INT: _on_mission_item,
        M.MAVLINK_MSG_ID_MISSION_ITEM: _on_mission_item,
        M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: _on_mission_request_list,
        M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: _on_mission_request,
        M.MAVLINK_MSG_ID_MISSION_REQUEST: _on_mission_request,
        M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: _on_mission_clear,
        M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: _on_mission_set_current,
        M.MAVLINK_MSG_ID_TIMESYNC: _on_timesync,
        M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: _on_ftp,
    }
