"""The SITL server's socket loop: N simulated autopilots on their own UDP endpoints in one
process, the clock and the world tick.  The server composes one part per concern, each
with its state declared where it lives: :class:`~sitl.physics.Airframes` (the world),
:class:`~sitl.transport.Transport` (sockets), :class:`~sitl.inbox.Inbox` (input, guard,
dispatch), :class:`~sitl.replies.Replies`, :class:`~sitl.streams.TelemetryStreams`,
:class:`~sitl.commands.Commands`, :class:`~sitl.offboard.Offboard`,
:class:`~sitl.param_service.ParamService`, :class:`~sitl.mission_service.MissionService`,
:class:`~sitl.relay.RadioRelay`, :class:`~sitl.signing.Signing` and
:class:`~sitl.isolation.Budgets`.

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

import time

import numpy as np
from pymavlink.dialects.v20 import common as M

from sitl import flavours as fl
from sitl.autopilot import Vehicle
from sitl.commands import Commands
from sitl.config import ServerConfig, write_ready_file  # noqa: F401 (re-exported)
from sitl.context import Context
from sitl.inbox import Inbox
from sitl.isolation import Budgets, Rejections
from sitl.mission_service import MissionService
from sitl.offboard import Offboard
from sitl.param_service import ParamService
from sitl.physics import Airframes, spawn_points
from sitl.relay import RadioRelay
from sitl.replies import Replies
from sitl.shard_sync import ShardSync
from sitl.shard_wire import parse_address
from sitl.shards import ShardMesh
from sitl.signing import Signing
from sitl.streams import TelemetryStreams
from sitl.transport import Transport, endpoint_table

HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
HOLD_RESEND_S = 0.5             # telemetry re-sent this often while tick 0 is held
SERVE_AFTER_S = 0.5             # a shard waiting this long for the others serves its links


class SitlServer:
    """Hosts the fleet; :meth:`run` is the single-threaded selector loop."""

    # message id -> (part, method): the handlers of the decoded (low-rate) messages
    HANDLERS: dict[int, tuple[str, str]] = {
        M.MAVLINK_MSG_ID_COMMAND_LONG: ("commands", "on_command"),
        M.MAVLINK_MSG_ID_COMMAND_INT: ("commands", "on_command"),
        M.MAVLINK_MSG_ID_SET_MODE: ("commands", "on_set_mode"),
        M.MAVLINK_MSG_ID_SET_POSITION_TARGET_GLOBAL_INT: ("offboard", "on_global_setpoint"),
        M.MAVLINK_MSG_ID_PARAM_REQUEST_LIST: ("params", "on_list"),
        M.MAVLINK_MSG_ID_PARAM_REQUEST_READ: ("params", "on_read"),
        M.MAVLINK_MSG_ID_PARAM_SET: ("params", "on_set"),
        M.MAVLINK_MSG_ID_MISSION_COUNT: ("missions", "on_count"),
        M.MAVLINK_MSG_ID_MISSION_ITEM_INT: ("missions", "on_item"),
        M.MAVLINK_MSG_ID_MISSION_ITEM: ("missions", "on_item"),
        M.MAVLINK_MSG_ID_MISSION_REQUEST_LIST: ("missions", "on_request_list"),
        M.MAVLINK_MSG_ID_MISSION_REQUEST_INT: ("missions", "on_request"),
        M.MAVLINK_MSG_ID_MISSION_REQUEST: ("missions", "on_request"),
        M.MAVLINK_MSG_ID_MISSION_CLEAR_ALL: ("missions", "on_clear"),
        M.MAVLINK_MSG_ID_MISSION_SET_CURRENT: ("missions", "on_set_current"),
        M.MAVLINK_MSG_ID_TIMESYNC: ("commands", "on_timesync"),
        M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL: ("commands", "on_ftp"),
    }
    __slots__ = ("cfg", "flavour", "ctx", "stop", "lockstep_timeouts", "overruns", "crashes",
                 "signing", "budgets", "rejections", "transport", "telemetry", "replies",
                 "offboard", "relay", "commands", "params", "missions", "inbox", "own", "sync", "_heartbeat_wall")

    def __init__(self, cfg: ServerConfig, log_writer=None) -> None:
        self.cfg = cfg
        self.flavour = fl.FLAVOURS[cfg.flavour]
        n = cfg.n
        vp = cfg.vehicle
        self.stop = False
        self.lockstep_timeouts = 0
        self.overruns = 0
        self.crashes = 0
        spawn = spawn_points(cfg)
        s_world, s_radio = np.random.SeedSequence(cfg.seed).spawn(2)
        limits = {"SIM_V_MAX": vp.v_max_m_s, "SIM_A_MAX": vp.a_max_m_s2, "SIM_TAU": vp.tau_s,
                  "home_amsl_m": cfg.home[2]}
        ctx = self.ctx = Context(
            cfg, [Vehicle(i, self.flavour, spawn[i].copy(), limits) for i in range(n)],
            Airframes(cfg, spawn, np.random.default_rng(s_world)), log_writer)
        self.signing = Signing.for_fleet(n, cfg.signing_key)
        self.budgets = Budgets(n)
        self.rejections = Rejections(ctx)
        self.transport = Transport(ctx, self.signing)
        self.telemetry = TelemetryStreams(ctx, self.transport)
        self.replies = Replies(ctx, self.transport, self.budgets, self.telemetry)
        self.offboard = Offboard(ctx, self.rejections, self.replies)
        self.relay = RadioRelay(ctx, self.budgets, self.signing, self.telemetry, self.transport,
                                s_radio)
        self.own = [ctx.vehicles[i] for i in cfg.own]   # the vehicles this process flies
        self.sync: ShardSync | None = None
        self._heartbeat_wall = 0.0
        self.commands = Commands(ctx, self.replies, self.telemetry)
        self.params = ParamService(ctx, self.replies)
        self.missions = MissionService(ctx, self.replies)
        self.inbox = Inbox(ctx, self.budgets, self.signing, self.rejections, self.replies,
                           self.offboard, self.relay)
        self.inbox.handlers.update({mid: getattr(getattr(self, part), meth)
                                    for mid, (part, meth) in self.HANDLERS.items()})

    # ------------------------------------------------------------------ sockets
    def open(self) -> None:
        """Bind every endpoint (a taken port raises :class:`~sitl.config.PortInUseError`)
        and, in a split world, load the kernels and join the other shards (a ValueError
        if one does not answer, holds another key or flies another world)."""
        self.transport.open()
        cfg = self.cfg
        if cfg.shards == 1:
            return
        self.airframes.warm_up()             # before joining: the others wait from then on
        mesh = ShardMesh(cfg.shard, [parse_address(a) for a in cfg.shard_addresses],
                         cfg.world_config(), cfg.shard_timeout_s, lambda: self.stop,
                         cfg.signing_key)
        try:
            mesh.listen()
            mesh.connect()
        except BaseException:
            mesh.abort()
            self.transport.close()
            raise
        self.sync = ShardSync(self.ctx, mesh, self._serve_while_waiting)

    def close_sockets(self, failure: str | None = None) -> None:
        """Close the links; in a split world first the last word to the other shards
        (FAIL with ``failure`` if this shard is ending on an error)."""
        try:
            if self.sync is not None:
                self.sync.close(failure)
        finally:
            self.sync = None
            self.transport.close()

    def endpoint_table(self) -> str:
        return endpoint_table(self.cfg)

    # ------------------------------------------------------------------ shared state
    @property
    def vehicles(self) -> list[Vehicle]:
        return self.ctx.vehicles

    @property
    def airframes(self) -> Airframes:
        return self.ctx.airframes

    @property
    def handlers(self) -> dict:
        """Message id → bound handler (a test may replace one)."""
        return self.inbox.handlers

    @property
    def log(self):
        """The run log writer (None: no log); the CLI sets it after opening the sockets."""
        return self.ctx.log

    @log.setter
    def log(self, writer) -> None:
        self.ctx.log = writer

    @property
    def k(self) -> int:
        return self.ctx.k

    @property
    def T(self) -> float:
        return self.ctx.T

    @property
    def t(self) -> float:
        return self.ctx.t

    def tg(self) -> float:
        return self.ctx.tg()

    def poll(self, timeout: float) -> None:
        """Wait up to ``timeout`` s for input and handle everything that is ready (in a
        split world, also tell the other shards this one is alive, and stop if one of
        them stopped)."""
        self.transport.poll(timeout, self.inbox.datagram)
        if self.sync is not None:
            self.sync.mesh.keepalive()
            if self.sync.mesh.peer_stopped():
                self.stop = True

    def _serve_while_waiting(self, waited_s: float) -> None:
        """Waiting for the other shards to reach this tick: after SERVE_AFTER_S (a peer
        holding for its companions, or slow) answer this shard's links, and once a
        second send its vehicles' HEARTBEAT so their clients do not count them lost.
        Short waits serve nothing, so a split world reads its input when one process
        would."""
        if waited_s < SERVE_AFTER_S:
            return
        self.poll(0.0)
        now = time.monotonic()
        if waited_s >= 1.0 and now - self._heartbeat_wall >= 1.0:
            self._heartbeat_wall = now
            self.telemetry.send_only(HEARTBEAT)

    def waiting_for(self) -> list[int]:
        """Vehicles under control that have not answered the current tick."""
        return self.offboard.waiting_for()

    # ------------------------------------------------------------------ tick
    def advance(self) -> None:
        """Send pending radio frames at t_k, step the world T, then radio and telemetry.
        In a split world a shard first waits for the others to reach t_k and trades its
        radio frames with them; a shard that stopped on purpose stops this one too."""
        af = self.airframes
        sync = self.sync
        if sync is not None and not sync.gather():
            self.stop = True
            return
        self.relay.broadcast_autonomous()
        sent = self.relay.send_pending()
        if sync is not None:
            sent = sync.trade_radio(sent)
            if sent is None:
                self.stop = True
                return
        self.relay.launch(sent)
        p_est, v_est = af.p_est, af.v_est
        tg = self.tg()
        for v in self.own:
            i = v.index
            v.pre_tick(self.t, tg, p_est[i], v_est[i])
            af.vel_sp[i] = v.velocity_setpoint(p_est[i])
            af.falling[i] = v.behaviour == fl.B_FALL
            af.active[i] = v.behaviour not in (fl.B_GROUND, fl.B_FALL)
        log_state = self._log_state if self.log is not None or sync is not None else None
        af.step(self.k, log_state)
        self.ctx.k += 1
        if sync is not None:
            sync.publish()
        p_est, v_est = af.p_est, af.v_est
        for v in self.own:
            i = v.index
            was_falling = v.behaviour == fl.B_FALL
            v.post_tick(self.t, af.pos[i], p_est[i], v_est[i])
            if was_falling and v.behaviour == fl.B_GROUND:
                af.vel[i] = 0.0                  # the wreck lies still
                self.crashes += 1
            self.replies.drain_vehicle(i)
        self.budgets.new_tick()              # refill the radio budgets (sitl.isolation)
        self.params.service()                # pace the parameter streams
        self.missions.service()              # mission protocol time-outs
        self.relay.deliver()
        self.telemetry.send_tick()

    def _log_state(self, t_s: float) -> None:
        modes = np.array([v.behaviour for v in self.vehicles], dtype=np.uint8)
        tl = np.nan_to_num(self.relay.targets_last)
        tn = np.nan_to_num(self.relay.targets_next)
        if self.sync is not None:         # shard 0 writes the whole fleet, a tick later
            self.sync.sample(t_s, self.airframes.pos, self.airframes.vel, modes, tl, tn)
            return
        self.log.state(t_s, self.airframes.pos, self.airframes.vel, modes)
        self.log.targets(t_s, tl, tn)

    # ------------------------------------------------------------------ loop
    def run(self, ready=None) -> dict:
        """Serve until :attr:`stop` is set or ``duration_s`` of vehicle time has passed."""
        cfg = self.cfg
        if not self.transport.links:
            self.open()
        self.airframes.warm_up()
        if ready is not None:
            ready()
        self.telemetry.send_tick()
        if cfg.lockstep and cfg.lockstep_wait_all:
            self._hold_until_all_controlled()
        if self.sync is not None:
            self.sync.publish()              # t_0: the other shards wait for it
        wall0 = time.monotonic()
        k0 = 0
        end_k = None if cfg.duration_s is None else int(round(cfg.duration_s / self.T))
        while not self.stop and (end_k is None or self.k < end_k):
            if cfg.lockstep:
                self._wait_lockstep()
            else:
                wall0, k0 = self._wait_wall(wall0, k0)
            if self.stop:
                break
            self.advance()
        return self.summary()

    def _wait_lockstep(self) -> None:
        """Hold tick k until every vehicle under control answered it, or the timeout."""
        deadline = time.monotonic() + self.cfg.lockstep_timeout_s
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

    def _wait_wall(self, wall0: float, k0: int) -> tuple[float, int]:
        """Serve input until wall time reaches tick k+1 (at ``speed``); a run that fell
        behind by more than 0.5 s is rebased and counted."""
        due = wall0 + (self.k + 1 - k0) * self.T / self.cfg.speed
        while not self.stop:
            left = due - time.monotonic()
            if left <= 0:
                break
            self.poll(left)
        if time.monotonic() - due > 0.5:        # fell behind: rebase, count it
            self.overruns += 1
            wall0, k0 = time.monotonic(), self.k + 1
        self.poll(0.0)
        return wall0, k0

    def _hold_until_all_controlled(self) -> None:
        """Hold tick 0 until every vehicle is under control (telemetry re-sent every 0.5 s
        wall), so a lockstep run starts identically whatever the clients' start-up timing;
        then tick 0 is asked for afresh (LOCAL_POSITION_NED t=0 again)."""
        last = time.monotonic()
        while not self.stop and not all(v.under_control(self.t) for v in self.own):
            self.poll(0.05)
            if time.monotonic() - last >= HOLD_RESEND_S:
                last = time.monotonic()
                self.telemetry.send_tick(force=(HEARTBEAT,))
        for v in self.own:              # setpoints streamed before entering control do not
            v.sp_stamp_ms = -1          # answer tick 0: ask again
        self.telemetry.send_tick()

    def summary(self) -> dict:
        ib, tr, rl = self.inbox, self.transport, self.relay
        return {"t_end_s": self.t, "ticks": self.k, "frames_in": ib.frames_in,
                "frames_out": tr.frames_out, "radio_relayed": rl.relayed,
                "radio_datagrams": tr.radio_datagrams, "datagrams_out": tr.datagrams_out,
                "radio_batch": self.cfg.radio_batch,
                "lockstep_timeouts": self.lockstep_timeouts, "overruns": self.overruns,
                **self.rejections.summary(),
                "handler_errors": ib.handler_errors,
                "handler_error_kinds": dict(ib.handler_error_kinds),
                "utm_broadcast": rl.broadcast, "crashes": self.crashes,
                **self.budgets.summary()}

    def close(self, failure: str | None = None) -> dict:
        """Close the links and the log; the summary.  ``failure``: this shard is ending
        on an error, which the other shards of a split world are told."""
        s = self.summary()
        try:
            self.close_sockets(failure)
        finally:
            if self.log is not None:
                self.log.close(s)
                self.log = None
        return s
