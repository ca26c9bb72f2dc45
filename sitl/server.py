"""The SITL server: N simulated autopilots on their own UDP endpoints in one process.

Ports (PX4 multi-vehicle layout, base P = 14580 by default, vehicle i 0-based, sysid i+1):
offboard link binds P+i and sends to P-40+i; GCS link binds P+3990+i and sends to P-30
(i.e. 18570+i -> 14550).  Each link replies to the address a valid frame last came from.

Clock and tick protocol (same ordering in every clock mode; T = control period, 0.2 s):
vehicle time holds at t_k = k·T.  Real time / --speed K: it advances when wall time reaches
t_{k+1}/K.  Lockstep: it advances once every vehicle under offboard (PX4) / GUIDED-setpoint
(ArduPilot) control has received a SET_POSITION_TARGET_LOCAL_NED with time_boot_ms >= t_k
in ms, or after a wall timeout (default 2 s, counted); vehicles not under control never
block, and with none under control time free-runs.  To advance: UTM_GLOBAL_POSITION frames
received while holding at t_k are sent at t_k (range/loss drawn on true positions in sender
order), failsafes are evaluated, the world steps T (T/dt Euler steps, GPS oscillator at
f_s, state logged at 10 Hz), then the server FIRST delivers the radio frames due at t_{k+1}
(send time + t_del) and THEN sends the telemetry due at t_{k+1}, which always includes a
LOCAL_POSITION_NED stamped t_{k+1} to every vehicle under control; a companion answers it
with a setpoint stamped with that time_boot_ms.  Companions should send their
UTM_GLOBAL_POSITION before that setpoint so a lockstep run stays deterministic.
Frames due on one link at one tick are concatenated into datagrams of <= 1400 bytes.
"""
from __future__ import annotations

import errno
import itertools
import json
import math
import os
import selectors
import socket
import time
from collections import deque

import numba
import numpy as np
from pymavlink.dialects.v20 import common as mav

from logs.geo import geodetic_to_ned
from sitl import flavours as fl
from sitl import mavwire as mw
from sitl.autopilot import Vehicle
from sitl.config import LINKS, MAX_DATAGRAM, MAX_READS_PER_SOCKET, PortInUseError, ServerConfig
from sitl.radio import receivers_of
from sitl.telemetry import (DEFAULT_RATES_HZ, STREAMABLE, FleetTelemetry, autopilot_version,
                            period_ticks, statustext)
from sitl.world import gps_step_inplace, vehicle_step_inplace


@numba.njit(cache=True)
def advance_world(pos, vel, gerr_p, gerr_v, vel_sp, active, v_max, a_max, tau, dt,
                  outer_std, nsteps, rng) -> None:
    """``nsteps`` Euler steps of the fleet with ground clamping at z = 0 (NED)."""
    for _ in range(nsteps):
        vehicle_step_inplace(pos, vel, gerr_v, vel_sp, active, v_max, a_max, tau, dt,
                             outer_std, rng)
        for i in range(pos.shape[0]):
            if pos[i, 2] > 0.0:
                pos[i, 2] = 0.0
                if vel[i, 2] > 0.0:
                    vel[i, 2] = 0.0


class _Link:
    __slots__ = ("sock", "remote", "tx", "rates", "out", "relay", "name")

    def __init__(self, sock, remote, tx, rates, name) -> None:
        self.sock, self.remote, self.tx, self.rates, self.name = sock, remote, tx, rates, name
        self.out: list[bytes] = []
        self.relay: list[bytes] = []   # radio frames to deliver: logged once, as radio/in


class SitlServer:
    """Hosts the fleet; :meth:`run` is the single-threaded selector loop."""

    def __init__(self, cfg: ServerConfig, log_writer=None) -> None:
        self.cfg = cfg
        self.flavour = fl.FLAVOURS[cfg.flavour]
        n = cfg.n
        vp = cfg.vehicle
        self.T = cfg.period_s
        self.T_ms = int(round(self.T * 1000))
        self.steps_per_tick = int(round(self.T / vp.dt_s))
        self.log_every = max(1, int(round(0.1 / vp.dt_s)))
        self.gps_every = vp.gps_period_steps()
        if cfg.spawn_ned_m is not None:
            spawn = np.asarray(cfg.spawn_ned_m, dtype=float).reshape(-1, 3)
            if spawn.shape[0] != n or not np.isfinite(spawn).all():
                raise ValueError(f"--spawn must hold {n} finite [n, e, d] positions")
        else:
            side = int(math.ceil(math.sqrt(n)))
            d = cfg.spawn_spacing_m
            spawn = np.array([[d * (i // side), d * (i % side), 0.0] for i in range(n)])
        spawn[:, 2] = np.minimum(spawn[:, 2], 0.0)
        self.homes = spawn.copy()
        self.pos = spawn.copy()
        self.vel = np.zeros((n, 3))
        self.gerr_p = np.zeros((n, 3))
        self.gerr_v = np.zeros((n, 3))
        self._pe = self.pos + self.gerr_p    # estimated state; changes only in advance()
        self._ve = self.vel + self.gerr_v
        self.vel_sp = np.zeros((n, 3))
        self.active = np.zeros(n, dtype=np.bool_)
        self.outer_std = np.sqrt(2.0 * vp.sigma_outer() * vp.dt_s)
        ss = np.random.SeedSequence(cfg.seed)
        s_world, s_radio = ss.spawn(2)
        self.rng = np.random.default_rng(s_world)
        self.radio_rng = np.random.default_rng(s_radio)
        limits = {"SIM_V_MAX": vp.v_max_m_s, "SIM_A_MAX": vp.a_max_m_s2, "SIM_TAU": vp.tau_s,
                  "home_amsl_m": cfg.home[2]}
        self.vehicles = [Vehicle(i, self.flavour, spawn[i].copy(), limits) for i in range(n)]
        self.signers = [mw.Signer(cfg.signing_key) if cfg.signing_key else None for _ in range(n)]
        self.rejected = [dict.fromkeys(mw.REJECT_KINDS, 0) for _ in range(n)]
        self.targets_last = np.full((n, 3), np.nan)
        self.targets_next = np.full((n, 3), np.nan)
        self._utm_next_raw: list = [None] * n   # last raw (lat, lon, alt) of next per vehicle
        self.k = 0
        self.lockstep_timeouts = 0
        self.overruns = 0
        self.frames_in = 0
        self.frames_out = 0
        self.radio_relayed = 0
        self.stop = False
        self.links: list[list[_Link]] = []
        self._sel = selectors.DefaultSelector()
        self._radio_pending: list[tuple[int, bytes]] = []
        self._radio_queue: deque = deque()
        self._notice_wall: dict = {}
        self._pending_links: list[tuple[int, _Link]] = []   # links with replies in .out
        self.telem = FleetTelemetry(cfg.home, time.time(), self.homes)
        self.log = log_writer
        self._started_wall = time.monotonic()

    # ------------------------------------------------------------------ sockets
    def open(self) -> None:
        """Bind every endpoint; a taken port raises :class:`PortInUseError`."""
        cfg = self.cfg
        try:
            for i in range(cfg.n):
                ports = cfg.ports(i)
                pair = []
                for li, name in enumerate(LINKS):
                    if name == "gcs" and not cfg.gcs:
                        continue
                    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    try:
                        s.bind((cfg.bind, ports[f"{name}_bind"]))
                    except OSError as exc:
                        s.close()
                        if exc.errno in (errno.EADDRINUSE, errno.EACCES):
                            raise PortInUseError(
                                f"UDP port {cfg.bind}:{ports[f'{name}_bind']} (vehicle {i + 1} "
                                f"{name} link) is already in use") from None
                        raise ValueError(f"cannot bind {cfg.bind}:{ports[f'{name}_bind']}: "
                                         f"{exc.strerror}") from None
                    s.setblocking(False)
                    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
                    rates = {m: period_ticks(r, self.T) for m, r in DEFAULT_RATES_HZ.items()}
                    link = _Link(s, (cfg.remote_host, ports[f"{name}_remote"]),
                                 mw.FrameTx(i + 1, 1, self.signers[i], li), rates, name)
                    self._sel.register(s, selectors.EVENT_READ, (i, link))
                    pair.append(link)
                self.links.append(pair)
        except Exception:
            self.close_sockets()
            raise

    def close_sockets(self) -> None:
        for pair in self.links:
            for link in pair:
                try:
                    self._sel.unregister(link.sock)
                except (KeyError, ValueError):
                    pass
                link.sock.close()
        self.links = []
        self._pending_links = []

    def endpoint_table(self) -> str:
        c = self.cfg
        rows = [f"uavtraffic sitl: {c.n} x {c.flavour} vehicles, clock "
                f"{'lockstep' if c.lockstep else 'speed %g' % c.speed}, home {c.home}, "
                f"signing {'on' if c.signing_key else 'off'}",
                f"{'vehicle':>7} {'sysid':>5}  {'offboard bind -> remote':<34} {'gcs bind -> remote'}"]
        for i in range(c.n):
            p = c.ports(i)
            off = f"{c.bind}:{p['offboard_bind']} -> {c.remote_host}:{p['offboard_remote']}"
            gcs = (f"{c.bind}:{p['gcs_bind']} -> {c.remote_host}:{p['gcs_remote']}"
                   if c.gcs else "-")
            rows.append(f"{i:>7} {i + 1:>5}  {off:<34} {gcs}")
        return "\n".join(rows)

    # ------------------------------------------------------------------ time
    @property
    def t_ms(self) -> int:
        return self.k * self.T_ms

    @property
    def t(self) -> float:
        return self.k * self.T

    def tg(self) -> float:
        """Grace clock: wall time in lockstep, vehicle time otherwise."""
        return time.monotonic() if self.cfg.lockstep else self.t

    # ------------------------------------------------------------------ receive
    def poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for input and handle everything that is ready."""
        for key, _ in self._sel.select(max(0.0, timeout)):
            i, link = key.data
            sock = link.sock
            for _ in range(MAX_READS_PER_SOCKET):
                try:
                    data, addr = sock.recvfrom(65535)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:
                    continue      # e.g. ICMP port unreachable from an earlier send
                self._datagram(i, link, data, addr)
        self._flush_replies()

    def _reject(self, i: int, kind: str) -> None:
        self.rejected[i][kind] += 1
        c = self.rejected[i][kind]
        if self.log is not None and (c & (c - 1)) == 0:   # 1, 2, 4, 8, ... per kind
            self.log.event(self.t, i, "rejected", f"{kind} input (total {c})")

    def _datagram(self, i: int, link: _Link, data: bytes, addr) -> None:
        frames = mw.split_frames(data, self.signers[i], lambda kind: self._reject(i, kind))
        v = self.vehicles[i]
        for fr in frames:
            self.frames_in += 1
            if self.log is not None:
                self.log.mavlink(self.t, i, link.name, "in", fr.raw)
            if fr.msgid == mw.MSG_SPT:
                f = mw.SPT.unpack(fr.payload)
                if f[13] not in (0, v.sysid):
                    self._reject(i, "wrong_target")
                    continue
                link.remote = addr
                if v.setpoint(f, self.t, self.tg(), self._pe[i], self._ve[i]) is not None:
                    self._reject(i, "bad_setpoint")
                self._drain_vehicle(i)
                continue
            if fr.msgid == mw.MSG_UTM:
                link.remote = addr
                self._radio_pending.append((i, fr.raw))
                self._note_target(i, mw.UTM.unpack(fr.payload))
                continue
            try:
                msg = mw.decode(fr)
            except Exception:
                self._reject(i, "garbage")
                continue
            tgt = getattr(msg, "target_system", 0)
            if tgt not in (0, v.sysid):
                self._reject(i, "wrong_target")
                continue
            if getattr(msg, "target_component", 0) not in (0, 1):
                continue      # for another component of this system: not ours to answer
            link.remote = addr
            self._message(i, link, fr, msg)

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

    def _reply(self, i: int, link: _Link, msgid: int, payload: bytes) -> None:
        if not link.out:
            self._pending_links.append((i, link))
        link.out.append(link.tx.frame(msgid, payload))

    def _ack(self, i, link, fr, cmd: int, result: int) -> None:
        self._reply(i, link, 77, mw.PACKERS[77].pack(cmd, result, 0, 0, fr.sysid, fr.compid))

    def _message(self, i: int, link: _Link, fr: mw.Frame, msg) -> None:
        v = self.vehicles[i]
        mid = fr.msgid
        p_est = self._pe[i]
        if mid in (mav.MAVLINK_MSG_ID_COMMAND_LONG, mav.MAVLINK_MSG_ID_COMMAND_INT):
            if mid == mav.MAVLINK_MSG_ID_COMMAND_LONG:
                prm = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                       msg.param7)
            else:
                prm = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x),
                       float(msg.y), msg.z)
            mark = len(link.out)
            res = self._command(i, link, msg.command, prm, p_est)
            self._ack(i, link, fr, msg.command, res)
            link.out.insert(mark, link.out.pop())      # ACK first, then what was requested
        elif mid == mav.MAVLINK_MSG_ID_SET_MODE:
            if v.px4:
                prm = (float(msg.base_mode), float((msg.custom_mode >> 16) & 0xFF),
                       float((msg.custom_mode >> 24) & 0xFF), 0.0, 0.0, 0.0, 0.0)
            else:
                prm = (float(msg.base_mode), float(msg.custom_mode), 0.0, 0.0, 0.0, 0.0, 0.0)
            res = v.command(mav.MAV_CMD_DO_SET_MODE, prm, self.t, self.tg(), p_est)
            self._ack(i, link, fr, mav.MAVLINK_MSG_ID_SET_MODE, res)
        elif mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_LIST:
            for name in v.param_names():
                self._send_param(i, link, v.param_value(name))
        elif mid == mav.MAVLINK_MSG_ID_PARAM_REQUEST_READ:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            if msg.param_index >= 0:
                names = v.param_names()
                name = names[msg.param_index] if msg.param_index < len(names) else ""
            self._send_param(i, link, v.param_value(name))
        elif mid == mav.MAVLINK_MSG_ID_PARAM_SET:
            name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
            self._send_param(i, link, v.param_set(name, msg.param_value, msg.param_type))
        elif mid == mav.MAVLINK_MSG_ID_TIMESYNC:
            if msg.tc1 == 0:
                self._reply(i, link, 111, mw.PACKERS[111].pack(self.t_ms * 1_000_000, msg.ts1))
        self._drain_vehicle(i)

    def _send_param(self, i, link, m) -> None:
        if m is not None:
            self._reply(i, link, m[0], mw.PACKERS[m[0]].pack(*m[1:]))

    def _command(self, i: int, link: _Link, cmd: int, prm: tuple, p_est) -> int:
        v = self.vehicles[i]
        if cmd == mav.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid, us = prm[0], prm[1]
            if not (math.isfinite(mid) and math.isfinite(us)) or int(mid) not in STREAMABLE:
                return mav.MAV_RESULT_UNSUPPORTED if math.isfinite(mid) else mav.MAV_RESULT_DENIED
            mid = int(mid)
            if us == 0:
                link.rates[mid] = period_ticks(DEFAULT_RATES_HZ[mid], self.T)
            elif us < 0:
                link.rates[mid] = 0
            else:
                link.rates[mid] = period_ticks(1e6 / us, self.T)
            return mav.MAV_RESULT_ACCEPTED
        if cmd in (mav.MAV_CMD_REQUEST_MESSAGE, mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES,
                   mav.MAV_CMD_GET_HOME_POSITION):
            mid = (int(prm[0]) if cmd == mav.MAV_CMD_REQUEST_MESSAGE and math.isfinite(prm[0])
                   else 148 if cmd == mav.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES else 242)
            if mid == 148:
                self._reply(i, link, 148, autopilot_version(v))
            elif mid in STREAMABLE:
                self._refresh_telem()
                self._reply(i, link, mid, self.telem.payload(i, mid, v))
            else:
                return mav.MAV_RESULT_UNSUPPORTED
            return mav.MAV_RESULT_ACCEPTED
        return v.command(cmd, prm, self.t, self.tg(), p_est)

    def _drain_vehicle(self, i: int) -> None:
        """Vehicle events → log; STATUSTEXT notices → both links (rate-limited per text)."""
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
            now = time.monotonic()
            for sev, text in v.notices:
                key = (i, text)
                if now - self._notice_wall.get(key, -10.0) < 1.0:
                    continue
                self._notice_wall[key] = now
                for link in self.links[i]:
                    self._reply(i, link, 253, statustext(sev, text))
            v.notices.clear()

    def _flush_replies(self) -> None:
        pending, self._pending_links = self._pending_links, []
        if len(pending) > 1:
            pending.sort(key=lambda p: (p[0], p[1].name == "gcs"))   # vehicle, link order
        for i, link in pending:
            if link.out:
                self._send(i, link, link.out)
                link.out = []

    def _send(self, i: int, link: _Link, frames: list[bytes]) -> None:
        """Send pending radio deliveries, then ``frames`` (logged as {link}/out), packed
        into datagrams of at most MAX_DATAGRAM bytes."""
        relay, link.relay = link.relay, []
        if self.log is not None:
            for f in frames:
                self.log.mavlink(self.t, i, link.name, "out", f)
        buf = b""
        for f in itertools.chain(relay, frames):
            if len(buf) + len(f) > MAX_DATAGRAM and buf:
                self._sendto(link, buf)
                buf = b""
            buf += f
        if buf:
            self._sendto(link, buf)
        self.frames_out += len(frames) + len(relay)

    @staticmethod
    def _sendto(link: _Link, buf: bytes) -> None:
        try:
            link.sock.sendto(buf, link.remote)
        except OSError:
            pass          # nobody listening yet (ECONNREFUSED), buffer full: UDP semantics

    # ------------------------------------------------------------------ tick
    _telem_k = -1

    def _refresh_telem(self) -> None:
        if self._telem_k != self.k:
            self.telem.update(self.t_ms, self._pe, self._ve)
            self._telem_k = self.k

    def waiting_for(self) -> list[int]:
        """Vehicles under control that have not answered the current tick."""
        t_ms = self.t_ms
        t = self.t
        return [v.index for v in self.vehicles if v.under_control(t) and v.sp_stamp_ms < t_ms]

    def advance(self) -> None:
        """Send pending radio frames at t_k, step the world T, then radio and telemetry."""
        vp = self.cfg.vehicle
        if self._radio_pending:
            due = self.t + self.cfg.radio.t_del_s
            pend = sorted(self._radio_pending, key=lambda p: p[0])   # stable: arrival order kept
            for sender, raw in pend:
                rx = receivers_of(sender, self.pos, self.cfg.radio, self.radio_rng)
                if rx.size:
                    self._radio_queue.append((due, sender, raw, rx))
            self._radio_pending = []
        p_est, v_est = self._pe, self._ve
        tg = self.tg()
        for v in self.vehicles:
            i = v.index
            v.pre_tick(self.t, tg, p_est[i], v_est[i])
            self.vel_sp[i] = v.velocity_setpoint(p_est[i])
            self.active[i] = v.behaviour != fl.B_GROUND
        done = 0
        step0 = self.k * self.steps_per_tick
        while done < self.steps_per_tick:
            chunk = min(self.log_every - (step0 + done) % self.log_every,
                        self.gps_every - (step0 + done) % self.gps_every,
                        self.steps_per_tick - done)
            advance_world(self.pos, self.vel, self.gerr_p, self.gerr_v, self.vel_sp, self.active,
                          vp.v_max_m_s, vp.a_max_m_s2, vp.tau_s, vp.dt_s, self.outer_std, chunk,
                          self.rng)
            done += chunk
            s = step0 + done
            if s % self.gps_every == 0:
                gps_step_inplace(self.gerr_p, self.gerr_v, vp.sigma_gps(), 1.0 / vp.f_s_hz, self.rng)
            if self.log is not None and s % self.log_every == 0:
                self._log_state(s * vp.dt_s)
        self.k += 1
        p_est = self._pe = self.pos + self.gerr_p
        v_est = self._ve = self.vel + self.gerr_v
        for v in self.vehicles:
            v.post_tick(self.t, self.pos[v.index], p_est[v.index], v_est[v.index])
            self._drain_vehicle(v.index)
        self._deliver_radio()
        self._send_telemetry()

    def _log_state(self, t_s: float) -> None:
        modes = np.array([v.behaviour for v in self.vehicles], dtype=np.uint8)
        self.log.state(t_s, self.pos, self.vel, modes)
        self.log.targets(t_s, np.nan_to_num(self.targets_last), np.nan_to_num(self.targets_next))

    def _deliver_radio(self) -> None:
        q = self._radio_queue
        t = self.t + 1e-9
        while q and q[0][0] <= t:
            _, sender, raw, rx = q.popleft()
            for r in rx.tolist():
                pair = self.links[r]
                if pair:
                    pair[0].relay.append(raw)
                    self.radio_relayed += 1
                    if self.log is not None:
                        self.log.mavlink(self.t, r, "radio", "in", raw)

    def _send_telemetry(self, force: tuple = ()) -> None:
        self._refresh_telem()
        self._pending_links = []       # every link's .out is sent below
        k = self.k
        tel = self.telem
        for i, pair in enumerate(self.links):
            v = self.vehicles[i]
            ctl = v.under_control(self.t)
            cache: dict[int, bytes] = {}
            for li, link in enumerate(pair):
                out = link.out
                for mid, per in link.rates.items():
                    if (per and (k + i) % per == 0) or (li == 0 and ctl and mid == 32) \
                            or mid in force:
                        pl = cache.get(mid)
                        if pl is None:
                            pl = cache[mid] = tel.payload(i, mid, v)
                        out.append(link.tx.frame(mid, pl))
                if out or link.relay:
                    self._send(i, link, out)
                    link.out = []

    # ------------------------------------------------------------------ loop
    def run(self, ready=None) -> dict:
        """Serve until :attr:`stop` is set or ``duration_s`` of vehicle time has passed."""
        cfg = self.cfg
        if not self.links:
            self.open()
        self._warm_up()
        if ready is not None:
            ready()
        self._send_telemetry()
        if cfg.lockstep and cfg.lockstep_wait_all:
            self._hold_until_all_controlled()
        wall0 = time.monotonic()
        k0 = 0
        end_k = None if cfg.duration_s is None else int(round(cfg.duration_s / self.T))
        while not self.stop and (end_k is None or self.k < end_k):
            if cfg.lockstep:
                deadline = time.monotonic() + cfg.lockstep_timeout_s
                self.poll(0.0)
                while self.waiting_for() and not self.stop:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        self.lockstep_timeouts += 1
                        if self.log is not None:
                            self.log.event(self.t, -1, "lockstep_timeout",
                                           f"tick {self.k}: waited for {self.waiting_for()}")
                        break
                    self.poll(min(left, 0.05))
            else:
                due = wall0 + (self.k + 1 - k0) * self.T / cfg.speed
                while not self.stop:
                    left = due - time.monotonic()
                    if left <= 0:
                        break
                    self.poll(left)
                if time.monotonic() - due > 0.5:        # fell behind: rebase, count it
                    self.overruns += 1
                    wall0, k0 = time.monotonic(), self.k + 1
                self.poll(0.0)
            if self.stop:
                break
            self.advance()
        return self.summary()

    def _warm_up(self) -> None:
        """Load/compile the numba kernels before the clock starts (no state changes)."""
        vp = self.cfg.vehicle
        z = np.zeros((1, 3))
        advance_world(z.copy(), z.copy(), z.copy(), z.copy(), z.copy(), np.zeros(1, np.bool_),
                      vp.v_max_m_s, vp.a_max_m_s2, vp.tau_s, vp.dt_s, self.outer_std, 1,
                      np.random.default_rng(0))
        gps_step_inplace(z.copy(), z.copy(), vp.sigma_gps(), 1.0 / vp.f_s_hz,
                         np.random.default_rng(0))

    def _hold_until_all_controlled(self) -> None:
        """Hold tick 0 until every vehicle is under control (telemetry re-sent every 0.5 s
        wall), so a lockstep run starts identically whatever the clients' start-up timing;
        then tick 0 is asked for afresh (LOCAL_POSITION_NED t=0 again)."""
        last = time.monotonic()
        while not self.stop and not all(v.under_control(self.t) for v in self.vehicles):
            self.poll(0.05)
            if time.monotonic() - last >= 0.5:
                last = time.monotonic()
                self._send_telemetry(force=(0,))
        for v in self.vehicles:         # setpoints streamed before entering control do not
            v.sp_stamp_ms = -1          # answer tick 0: ask again
        self._send_telemetry()

    def summary(self) -> dict:
        tot = {k: sum(r[k] for r in self.rejected) for k in mw.REJECT_KINDS}
        return {"t_end_s": self.t, "ticks": self.k, "frames_in": self.frames_in,
                "frames_out": self.frames_out, "radio_relayed": self.radio_relayed,
                "lockstep_timeouts": self.lockstep_timeouts, "overruns": self.overruns,
                "rejected_total": tot, "rejected_per_vehicle": self.rejected}

    def close(self) -> dict:
        s = self.summary()
        self.close_sockets()
        if self.log is not None:
            self.log.close(s)
            self.log = None
        return s


def write_ready_file(path: str, cfg: ServerConfig) -> None:
    tmp = f"{path}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        json.dump({"pid": os.getpid(), "n": cfg.n, "flavour": cfg.flavour,
                   "ports": [cfg.ports(i) for i in range(cfg.n)]}, fh)
    os.replace(tmp, path)
