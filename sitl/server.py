"""The SITL server's socket loop: N simulated autopilots on their own UDP endpoints in one
process, the clock and the world tick.  What each message does is in :mod:`sitl.handlers`,
missions in :mod:`sitl.mission` and :mod:`sitl.mission_protocol`.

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
Frames due on one link at one tick are concatenated into datagrams of <= 1400 bytes, the
radio deliveries first (MAVLink over UDP allows several frames per datagram; pymavlink and
MAVSDK parse them all); ``radio_batch=False`` (`--no-radio-batch`) sends each radio frame in
a datagram of its own instead.
Vehicles flying a mission (PX4 AUTO.MISSION, ArduPilot AUTO) are ordinary radio
participants: unless a companion on their offboard link broadcast for them within the
last second, the server sends their UTM_GLOBAL_POSITION (next = the current item) each tick.
"""
from __future__ import annotations

import errno
import itertools
import math
import selectors
import socket
import time
from collections import deque

import numba
import numpy as np

from sitl import flavours as fl
from sitl import mavwire as mw
from sitl import mission as ms
from sitl import mission_protocol as mp
from sitl.autopilot import G_M_S2, Vehicle
from sitl.config import (LINKS, MAX_DATAGRAM, MAX_READS_PER_SOCKET, PortInUseError,  # noqa: F401
                         ServerConfig, write_ready_file)
from sitl.handlers import MessageHandlers
from sitl.isolation import Isolation
from sitl.radio import receivers_of
from sitl.telemetry import DEFAULT_RATES_HZ, FleetTelemetry, period_ticks, utm_payload
from sitl.world import gps_step_inplace, vehicle_step_inplace

UTM_COMPANION_HOLD_S = 1.0      # a companion's broadcast silences the server's for this long
RADIO_LINK_ID = 2               # signing link id of the server's own radio broadcasts


@numba.njit(cache=True)
def advance_world(pos, vel, gerr_p, gerr_v, vel_sp, active, falling, v_max, a_max, tau, dt,
                  outer_std, nsteps, rng) -> None:
    """``nsteps`` Euler steps of the fleet with ground clamping at z = 0 (NED); vehicles
    ``falling`` (motors off) fly ballistically under gravity instead."""
    for _ in range(nsteps):
        vehicle_step_inplace(pos, vel, gerr_v, vel_sp, active, v_max, a_max, tau, dt,
                             outer_std, rng)
        for i in range(pos.shape[0]):
            if falling[i]:
                pos[i, 0] += vel[i, 0] * dt
                pos[i, 1] += vel[i, 1] * dt
                pos[i, 2] += vel[i, 2] * dt
                vel[i, 2] += G_M_S2 * dt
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


class SitlServer(MessageHandlers, Isolation):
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
        self.falling = np.zeros(n, dtype=np.bool_)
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
        self._iso_init(n)
        self.handler_errors = 0
        self.handler_error_kinds: dict[str, int] = {}
        self.transfers = [mp.Transfer() for _ in range(n)]
        self.transfer_links: list = [None] * n
        self._utm_heard_t = np.full(n, -math.inf)      # vehicle time of a companion's UTM
        self._utm_tx = [mw.FrameTx(i + 1, 1, self.signers[i], RADIO_LINK_ID) for i in range(n)]
        self.utm_broadcast = 0
        self.targets_last = np.full((n, 3), np.nan)
        self.targets_next = np.full((n, 3), np.nan)
        self._utm_next_raw: list = [None] * n   # last raw (lat, lon, alt) of next per vehicle
        self.k = 0
        self.lockstep_timeouts = 0
        self.overruns = 0
        self.frames_in = 0
        self.frames_out = 0
        self.radio_relayed = 0
        self.radio_datagrams = 0        # datagrams that carried at least one radio frame
        self.datagrams_out = 0
        self.crashes = 0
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
                                f"{name} link) is already in use (another SITL?): give another "
                                f"--base-port, e.g. --base-port {cfg.base_port + 100}") from None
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
        into datagrams of at most MAX_DATAGRAM bytes; with ``radio_batch`` off every radio
        frame goes alone in its own datagram first (for peers that parse one frame per
        datagram)."""
        relay, link.relay = link.relay, []
        if self.log is not None:
            for f in frames:
                self.log.mavlink(self.t, i, link.name, "out", f)
        self.frames_out += len(frames) + len(relay)
        if relay and not self.cfg.radio_batch:
            for f in relay:
                self._sendto(link, f)
            self.radio_datagrams += len(relay)
            relay = []
        buf, in_buf, radio_left = b"", 0, len(relay)   # relay frames lead the chain
        for f in itertools.chain(relay, frames):
            if len(buf) + len(f) > MAX_DATAGRAM and buf:
                self._sendto(link, buf)
                self.radio_datagrams += radio_left > 0
                radio_left = max(0, radio_left - in_buf)
                buf, in_buf = b"", 0
            buf += f
            in_buf += 1
        if buf:
            self._sendto(link, buf)
            self.radio_datagrams += radio_left > 0

    def _sendto(self, link: _Link, buf: bytes) -> None:
        self.datagrams_out += 1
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

    def _broadcast_autonomous(self) -> None:
        """UTM_GLOBAL_POSITION on behalf of mission vehicles without a broadcasting companion."""
        t = self.t
        refreshed = False
        for v in self.vehicles:
            i = v.index
            if v.behaviour != fl.B_MISSION or t - self._utm_heard_t[i] < UTM_COMPANION_HOLD_S:
                continue
            if not refreshed:
                self._refresh_telem()
                refreshed = True
            nxt = ms.next_target(v, self._pe[i])
            raw = self._utm_tx[i].frame(340, utm_payload(self.telem, i, v, nxt))
            self._radio_pending.append((i, raw))
            self.utm_broadcast += 1

    def advance(self) -> None:
        """Send pending radio frames at t_k, step the world T, then radio and telemetry."""
        vp = self.cfg.vehicle
        self._broadcast_autonomous()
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
            self.falling[i] = v.behaviour == fl.B_FALL
            self.active[i] = v.behaviour not in (fl.B_GROUND, fl.B_FALL)
        done = 0
        step0 = self.k * self.steps_per_tick
        while done < self.steps_per_tick:
            chunk = min(self.log_every - (step0 + done) % self.log_every,
                        self.gps_every - (step0 + done) % self.gps_every,
                        self.steps_per_tick - done)
            advance_world(self.pos, self.vel, self.gerr_p, self.gerr_v, self.vel_sp, self.active,
                          self.falling, vp.v_max_m_s, vp.a_max_m_s2, vp.tau_s, vp.dt_s, self.outer_std, chunk,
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
            i = v.index
            was_falling = v.behaviour == fl.B_FALL
            v.post_tick(self.t, self.pos[i], p_est[i], v_est[i])
            if was_falling and v.behaviour == fl.B_GROUND:
                self.vel[i] = 0.0                  # the wreck lies still
                self.crashes += 1
            self._drain_vehicle(i)
        self._service_transfers()
        self._deliver_radio()
        self._send_telemetry()

    def _service_transfers(self) -> None:
        """Repeat unanswered mission item requests (mission protocol time-outs); refill
        the input budgets and pace the parameter streams (sitl.isolation)."""
        self._new_tick()
        now = time.monotonic()
        for i, tr in enumerate(self.transfers):
            if tr.next_seq >= 0 and self.transfer_links[i] is not None:
                for mid, payload in mp.service(tr, now):
                    self._reply(i, self.transfer_links[i], mid, payload)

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
                      np.zeros(1, np.bool_), vp.v_max_m_s, vp.a_max_m_s2, vp.tau_s, vp.dt_s, self.outer_std, 1,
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
                "radio_datagrams": self.radio_datagrams, "datagrams_out": self.datagrams_out,
                "radio_batch": self.cfg.radio_batch,
                "lockstep_timeouts": self.lockstep_timeouts, "overruns": self.overruns,
                "rejected_total": tot, "rejected_per_vehicle": self.rejected,
                "handler_errors": self.handler_errors,
                "handler_error_kinds": dict(self.handler_error_kinds),
                "utm_broadcast": self.utm_broadcast, "crashes": self.crashes,
                **self.isolation_summary()}

    def close(self) -> dict:
        s = self.summary()
        self.close_sockets()
        if self.log is not None:
            self.log.close(s)
            self.log = None
        return s

