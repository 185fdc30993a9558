"""`rtctl live`: a passive listener on the bus that serves what it hears to Foxglove, live.

A separate process: it opens the bus the way every node does (:func:`rtctl.can.bus.make_bus`),
never sends on it, checks each frame with our codec (:class:`rtctl.can.codec.FrameValidator`:
E2E CRC, alive counters), joins the estimate and torque sets, and publishes JSON messages on a
Foxglove WebSocket server (the ``foxglove-sdk`` package, ``pip install 'rtctl[live]'``):

=====================  =======================  ===========================================
topic                  schema                   from
=====================  =======================  ===========================================
/robot/pose            foxglove.PoseInFrame     complete estimates, at most ``pose_hz`` (G in ``world``)
/tf                    foxglove.FrameTransform  the same (world -> base_link)
/reference             foxglove.SceneUpdate     the configured trajectory and the robot box,
                                                sent to each new subscriber
/rtctl/estimate        rtctl.live.Estimate      the same
/rtctl/status          rtctl.live.CtrlStatus    each CtrlStatus: state, fault, tick, overruns
/rtctl/torque_cmd      rtctl.live.TorqueCmd     each complete TorqueCmd1..4 set (commanded)
/drive/status          rtctl.live.DriveStatus   each DriveStatus (applied, watchdog, faults)
/rtctl/tracking_error  rtctl.live.TrackingError each CtrlStatus while RUNNING (see below)
/events                foxglove.Log             state changes, faults, e-stops, silence
/live/status           rtctl.live.Status        once a second and when the bus falls silent
=====================  =======================  ===========================================

Tracking error: the reference at the trajectory's time minus point D of the newest estimate
(the measured error; the controller's own e1, e2 use its prediction, which no frame carries).
The trajectory's time comes from CtrlStatus: in lock-step (Sync frames on the bus) Tick x T,
as the controller computes it; at a fixed rate (Tick - Tick at RUNNING + deadlines skipped) x T,
so a view that joins a run already RUNNING at a fixed rate publishes no error (it cannot know
when the trajectory began; /live/status says so).

Nothing here touches the controller: the view is one more receiver on the bus, niced, off the
controller's CPU where it can be, and it drops its backlog rather than fall behind
(``max_behind_s``). On one host the kernel still hands it every frame, partly in the sender's
send call (docs/performance/2026-12-16-live.md).
This module imports without foxglove-sdk (the robot's install stays lean); :func:`require_sdk`
says what to install.
"""
from __future__ import annotations

import math
import time
from collections import Counter
from typing import Callable

import orjson

from .can.codec import (ESTIMATE_MESSAGES, TORQUE_MESSAGES, ControllerState, DriveFault, EstimateAssembler,
                        FaultCode, FrameValidator, TorqueAssembler)
from .clock import MONOTONIC, NS

INSTALL_HINT = "pip install 'rtctl[live]' (or: pip install foxglove-sdk)"
DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8765


class SdkMissing(RuntimeError):
    """foxglove-sdk is not installed; the message says what to install."""


def require_sdk():
    """The ``foxglove`` module, or SdkMissing naming the package to install."""
    try:
        import foxglove
        from foxglove import websocket  # noqa: F401  (absent on builds without the server)
    except ImportError as exc:
        raise SdkMissing(f"rtctl live needs the foxglove-sdk package ({exc}); {INSTALL_HINT}") from None
    return foxglove


# ----------------------------------------------------------------------------- schemas
# One type per field: Foxglove's JSON-schema parser takes exactly one (rtctl/schemas/__init__.py).

def _obj(title: str, description: str, props: dict) -> dict:
    return {"title": title, "description": description, "type": "object", "properties": props,
            "required": list(props)}


_NUM, _INT, _STR, _BOOL = ({"type": "number"}, {"type": "integer"}, {"type": "string"}, {"type": "boolean"})
_TIME = {"type": "object", "properties": {"sec": _INT, "nsec": _INT}, "required": ["sec", "nsec"]}


def _arr(item, n):
    return {"type": "array", "items": item, "minItems": n, "maxItems": n}


SCHEMAS = {
    "rtctl.live.Estimate": _obj("rtctl.live.Estimate", "A complete estimate (EstimateX/Y/Yaw/Time of one Seq)", {
        "timestamp": _TIME, "seq": _INT, "time": _NUM, "X": _NUM, "Y": _NUM, "theta": _NUM,
        "vx": _NUM, "vy": _NUM, "w": _NUM}),
    "rtctl.live.CtrlStatus": _obj("rtctl.live.CtrlStatus", "CtrlStatus as sent by the controller", {
        "timestamp": _TIME, "tick": _INT, "state": _STR, "fault": _STR, "overruns": _INT}),
    "rtctl.live.TorqueCmd": _obj("rtctl.live.TorqueCmd", "TorqueCmd1..4 of one tick (motors FL, FR, RR, RL), N m", {
        "timestamp": _TIME, "tick": _INT, "torque": _arr(_NUM, 4), "enable": _arr(_INT, 4),
        "left": _NUM, "right": _NUM}),
    "rtctl.live.DriveStatus": _obj("rtctl.live.DriveStatus", "DriveStatus: torques applied per side (N m), flags", {
        "timestamp": _TIME, "torque_left": _NUM, "torque_right": _NUM, "saturated": _arr(_INT, 4),
        "watchdog": _BOOL, "enabled": _BOOL, "estop_latched": _BOOL, "fault": _STR, "tick_echo": _INT}),
    "rtctl.live.TrackingError": _obj("rtctl.live.TrackingError",
                                     "Reference at the trajectory's time minus point D of the newest estimate, m", {
        "timestamp": _TIME, "tick": _INT, "t": _NUM, "ex": _NUM, "ey": _NUM, "norm": _NUM,
        "ref": {"type": "object", "properties": {"x": _NUM, "y": _NUM}, "required": ["x", "y"]},
        "d": {"type": "object", "properties": {"x": _NUM, "y": _NUM}, "required": ["x", "y"]},
        "estimate_seq": _INT}),
    "rtctl.live.Status": _obj("rtctl.live.Status", "The live view's own state: the bus heard or silent, counts", {
        "timestamp": _TIME, "bus": _STR, "silent_for_s": _NUM, "frames": _INT, "accepted": _INT, "ignored": _INT,
        "rejected": {"type": "object", "additionalProperties": _INT},
        "published": {"type": "object", "additionalProperties": _INT}, "behind_max_s": _NUM, "dropped_behind": _INT, "lost": _INT, "mode": _STR,
        "tracking_error": _STR}),
}

TOPICS = {   # topic -> schema name (foxglove.* from rtctl/schemas, as stored)
    "/robot/pose": "foxglove.PoseInFrame",
    "/tf": "foxglove.FrameTransform",
    "/reference": "foxglove.SceneUpdate",
    "/rtctl/estimate": "rtctl.live.Estimate",
    "/rtctl/status": "rtctl.live.CtrlStatus",
    "/rtctl/torque_cmd": "rtctl.live.TorqueCmd",
    "/drive/status": "rtctl.live.DriveStatus",
    "/rtctl/tracking_error": "rtctl.live.TrackingError",
    "/events": "foxglove.Log",
    "/live/status": "rtctl.live.Status",
}
#: the topics published once per controller tick (at the bus's tick rate)
TICK_TOPICS = ("/rtctl/status", "/rtctl/torque_cmd", "/drive/status", "/rtctl/tracking_error")


def schema(name: str) -> dict:
    if name.startswith("foxglove."):
        from .schemas import load
        return load(name)
    return SCHEMAS[name]


def _stamp(t_ns: int) -> dict:
    s, n = divmod(t_ns, NS)
    return {"sec": s, "nsec": n}


def _quat_z(theta: float) -> dict:
    return {"x": 0.0, "y": 0.0, "z": math.sin(theta / 2.0), "w": math.cos(theta / 2.0)}


# ----------------------------------------------------------------------------- the view

class LiveView:
    """Frames in (:meth:`handle`), JSON messages out through ``publish(topic, log_time_ns,
    payload_bytes)``; ``wants(topic)`` tells whether anyone listens (nothing is built for a
    topic without a subscriber). Silence is judged on ``clock`` (:mod:`rtctl.clock`): no valid
    frame for ``silence_s`` -> status ``silent``, an /events warning, ``on_silence(True)``."""

    def __init__(self, scenario, codec, publish: Callable[[str, int, bytes], None],
                 wants: Callable[[str], bool] = lambda topic: True, *, clock=MONOTONIC,
                 silence_s: float = 1.0, status_every_s: float = 1.0, pose_hz: float = 50.0,
                 max_behind_s: float = 0.5, wall_ns: Callable[[], int] = time.time_ns, on_silence=None):
        from .flightlog import reference_points
        from .recorder import path_scene_update
        from .trajectory import make_trajectory
        self.codec, self.publish, self.wants, self.clock = codec, publish, wants, clock
        self.T = scenario.controller.period
        self.d0 = scenario.controller.d0
        self.traj = make_trajectory(scenario.trajectory)
        rb = scenario.robot
        # the whole scene once (a few hundred points): each new subscriber gets these bytes
        self.scene = orjson.dumps(path_scene_update(0, reference_points(self.traj, scenario.duration_s),
                                                    robot=(rb.a, rb.b, rb.t)))
        self.validator = FrameValidator(codec)
        self.estimates = EstimateAssembler(codec)
        self.torques = TorqueAssembler(codec)
        self.silence_ns = int(silence_s * NS)
        self.status_every_ns = int(status_every_s * NS)
        self.on_silence = on_silence
        # the 3D panel needs no more (the flight record has it at 1/20 of the rate); every message
        # costs the view's CPU ~25 us in the server (docs/live.md); 0: every estimate
        self.pose_every_ns = int(NS / pose_hz) if pose_hz > 0 else 0
        self._next_pose_ns = 0
        ids = codec.frame_id
        self._route = {ids(n): self._estimate for n in ESTIMATE_MESSAGES}
        self._route.update({ids(n): self._torque for n in TORQUE_MESSAGES})
        self._route.update({ids("CtrlStatus"): self._ctrl_status, ids("DriveStatus"): self._drive_status,
                            ids("Sync"): self._sync, ids("EStop"): self._estop})
        self.frames = 0             # every frame taken off the bus
        self.behind_ns = 0          # the most a frame waited for the view, since the last status
        # a view further behind the bus than this drops the backlog and goes on from now: live
        # rather than complete (and losing frames anyway once its socket overflows); 0: never
        self.max_behind_ns = int(max_behind_s * NS)
        self.wall_ns = wall_ns      # the clock of the frames' receive times (the kernel's: wall time)
        self.catch_up = False       # set by handle(): the backlog is to be dropped (drain)
        self.dropped_behind = 0
        self.ignored = 0            # valid frames the view has no use for (raw sensors)
        self.published: Counter = Counter()
        self.est = None
        self.state: int | None = None
        self.drive_flags: tuple | None = None
        self.last_tick: int | None = None
        self.run_start: tuple[int, int] | None = None     # (tick, overruns) when RUNNING began
        self.joined_running = False
        self.last_sync_ns: int | None = None
        now = clock.now_ns()
        self.last_frame_ns: int | None = None
        self.silent = False
        self._started_ns = now
        self._next_status = now + self.status_every_ns

    # -- publishing
    def _put(self, topic: str, t_ns: int, msg) -> None:
        self.publish(topic, t_ns, msg if msg.__class__ is bytes else orjson.dumps(msg))
        self.published[topic] += 1

    def event(self, t_ns: int, level: int, text: str) -> None:
        """A foxglove.Log on /events (2 INFO, 3 WARNING, 4 ERROR)."""
        if self.wants("/events"):
            self._put("/events", t_ns, {"timestamp": _stamp(t_ns), "level": level, "message": text,
                                        "name": "rtctl.live", "file": "", "line": 0})

    def send_scene(self, t_ns: int | None = None) -> None:
        self._put("/reference", time.time_ns() if t_ns is None else t_ns, self.scene)

    # -- frames
    def handle(self, msg) -> None:
        """One frame off the bus (a ``can.Message``)."""
        now = self.clock.now_ns()
        self.frames += 1
        f = self._route.get(msg.arbitration_id)
        if f is None:               # raw sensors, foreign IDs: not even validated (CPU)
            self.ignored += 1
            return
        r = self.validator.check_message(msg)
        if r is None:
            return                  # counted by reason in validator.rejects
        self.last_frame_ns = now
        if self.silent:
            self.silent = False
            self._announce(now, "the bus is heard again")
        ts = msg.timestamp
        if ts > 0:
            t_ns = int(ts * NS)     # the receive time: the frame's (the kernel's stamp), not ours
            behind = self.wall_ns() - t_ns
            if behind > self.behind_ns:
                self.behind_ns = behind
            if self.max_behind_ns and behind > self.max_behind_ns:
                self.catch_up, self._behind_at = True, behind
                return
        else:
            t_ns = self.wall_ns()
        f(r[0], r[1], t_ns, now)

    def drain(self, bus) -> int:
        """After a frame too far behind: drop every frame queued on ``bus``'s socket (one plain
        read each, not python-can's whole receive), forget the counters and partial sets, and say
        so on /events; the number dropped (the late frame included)."""
        import os
        import socket
        n = 0
        try:
            fd = bus.fileno()
        except (NotImplementedError, AttributeError, OSError):
            fd = -1
        if isinstance(fd, int) and fd >= 0:
            with socket.socket(fileno=os.dup(fd)) as sock:     # the same socket
                while True:
                    try:
                        sock.recv(65536, socket.MSG_DONTWAIT)  # per call: the socket stays blocking
                    except (BlockingIOError, InterruptedError):
                        break
                    n += 1
        else:                       # a bus without a socket (virtual): through python-can
            while bus.recv(0.0) is not None:
                n += 1
        self.frames += n
        n += 1
        self.dropped_behind += n
        self.catch_up = False
        self.validator.reset()      # the counters jumped: no reject for that
        self.estimates.reset()
        self.torques.reset()
        self.event(self.wall_ns(), 3, f"the view was {self._behind_at / NS:.2f} s behind the bus: dropped {n} "
                                      "frames to catch up")
        return n

    def _estimate(self, name, values, t_ns, now) -> None:
        e = self.estimates.feed(name, values)
        if e is None:
            return
        self.est = e
        if 0 < self._next_pose_ns - t_ns <= self.pose_every_ns:    # (a wall clock stepped back: publish)
            return
        self._next_pose_ns = t_ns + self.pose_every_ns
        st = _stamp(t_ns)
        rot = None
        if self.wants("/robot/pose"):
            rot = _quat_z(e.theta)
            self._put("/robot/pose", t_ns, {"timestamp": st, "frame_id": "world", "pose": {
                "position": {"x": e.x, "y": e.y, "z": 0.0}, "orientation": rot}})
        if self.wants("/tf"):
            self._put("/tf", t_ns, {"timestamp": st, "parent_frame_id": "world", "child_frame_id": "base_link",
                                    "translation": {"x": e.x, "y": e.y, "z": 0.0},
                                    "rotation": rot or _quat_z(e.theta)})
        if self.wants("/rtctl/estimate"):
            self._put("/rtctl/estimate", t_ns, {"timestamp": st, "seq": e.seq, "time": e.time, "X": e.x, "Y": e.y,
                                                "theta": e.theta, "vx": e.vx, "vy": e.vy, "w": e.w})

    def _torque(self, name, values, t_ns, now) -> None:
        s = self.torques.feed(name, values)
        if s is None or not self.wants("/rtctl/torque_cmd"):
            return
        q = s.torque
        self._put("/rtctl/torque_cmd", t_ns, {"timestamp": _stamp(t_ns), "tick": s.tick, "torque": list(q),
                                              "enable": list(s.enable), "left": q[0] + q[3], "right": q[1] + q[2]})

    def _sync(self, name, values, t_ns, now) -> None:
        self.last_sync_ns = now

    def _estop(self, name, values, t_ns, now) -> None:
        source, reason, tick = values
        self.event(t_ns, 4, f"EStop frame: source {_name(_ESTOP_SOURCES, source)}, "
                            f"reason {_name(FaultCode, reason)}, tick {tick}")

    def lockstep(self, now: int) -> bool:
        """Sync frames within the last second: the controller computes lock-step ticks."""
        return self.last_sync_ns is not None and now - self.last_sync_ns < NS

    def _ctrl_status(self, name, values, t_ns, now) -> None:
        state, fault, tick, overruns = values
        prev, last = self.state, self.last_tick
        if last is not None and not 0 <= (tick - last) % self.codec.limits.tick_modulo < (1 << 31):
            self.run_start = None   # the tick went back: a restarted controller
            self.event(t_ns, 3, f"the controller's tick went back from {last} to {tick} (restarted)")
        self.last_tick = tick
        if state != prev:
            if prev is not None:
                text = f"state {_name(ControllerState, prev)} -> {_name(ControllerState, state)}"
                if state == ControllerState.FAULT:
                    text += f" fault {_name(FaultCode, fault)}"
                self.event(t_ns, 4 if state == ControllerState.FAULT else 2, text)
            if state == ControllerState.RUNNING:
                if prev is None:
                    self.joined_running = True      # its start is not known (fixed rate)
                else:
                    self.run_start, self.joined_running = (tick, overruns), False
            self.state = state
        if self.wants("/rtctl/status"):
            self._put("/rtctl/status", t_ns, {"timestamp": _stamp(t_ns), "tick": tick,
                                              "state": _name(ControllerState, state), "fault": _name(FaultCode, fault),
                                              "overruns": overruns})
        if state == ControllerState.RUNNING and self.est is not None and self.wants("/rtctl/tracking_error"):
            t = self.trajectory_time(tick, overruns, now)
            if t is not None:
                e = self.est
                ref = self.traj.sample(t)
                dx, dy = e.x + self.d0 * math.cos(e.theta), e.y + self.d0 * math.sin(e.theta)
                ex, ey = ref[0] - dx, ref[1] - dy
                self._put("/rtctl/tracking_error", t_ns, {
                    "timestamp": _stamp(t_ns), "tick": tick, "t": t, "ex": ex, "ey": ey, "norm": math.hypot(ex, ey),
                    "ref": {"x": ref[0], "y": ref[1]}, "d": {"x": dx, "y": dy}, "estimate_seq": e.seq})

    def trajectory_time(self, tick: int, overruns: int, now: int) -> float | None:
        """The time the controller's law samples the trajectory at in tick ``tick`` (None: unknown)."""
        if self.lockstep(now):
            return tick * self.T
        if self.run_start is None:
            return None
        t0, o0 = self.run_start
        # overruns saturate at the DBC's maximum: beyond it the time runs short by the skipped deadlines
        return ((tick - t0) % self.codec.limits.tick_modulo + max(0, overruns - o0)) * self.T

    def _drive_status(self, name, values, t_ns, now) -> None:
        s1, s2, s3, s4, tl, tr, wd, en, es, fault, echo = values
        flags = (wd, es, fault)
        if flags != self.drive_flags:
            if self.drive_flags is not None or any(flags):
                self.event(t_ns, 3 if any(flags) else 2, f"drives: watchdog {'tripped' if wd else 'ok'}, e-stop "
                                                         f"{'latched' if es else 'clear'}, fault {_name(DriveFault, fault)}")
            self.drive_flags = flags
        if self.wants("/drive/status"):
            self._put("/drive/status", t_ns, {"timestamp": _stamp(t_ns), "torque_left": tl, "torque_right": tr,
                                              "saturated": [s1, s2, s3, s4], "watchdog": bool(wd), "enabled": bool(en),
                                              "estop_latched": bool(es), "fault": _name(DriveFault, fault),
                                              "tick_echo": echo})

    # -- time passing
    def poll(self) -> None:
        """Between frames (and after each): silence and the periodic status, on ``clock``."""
        now = self.clock.now_ns()
        since = self.last_frame_ns if self.last_frame_ns is not None else self._started_ns
        if not self.silent and now - since >= self.silence_ns:
            self.silent = True
            self._announce(now, f"no valid frame on the bus for {(now - since) / NS:.1f} s")
        if now >= self._next_status:
            self._next_status = now + self.status_every_ns
            self.publish_status(now)

    def _announce(self, now: int, text: str) -> None:
        t_ns = time.time_ns()
        self.event(t_ns, 3 if self.silent else 2, text)
        self.publish_status(now)
        if self.on_silence is not None:
            self.on_silence(self.silent, text)

    def status(self, now: int) -> dict:
        since = self.last_frame_ns if self.last_frame_ns is not None else self._started_ns
        v = self.validator
        if self.state != ControllerState.RUNNING:
            err = "not running"
        elif self.lockstep(now) or self.run_start is not None:
            err = "published"
        else:
            err = "unknown: joined a fixed-rate run already RUNNING (its start was not seen)"
        return {"timestamp": _stamp(time.time_ns()), "bus": "silent" if self.silent else "receiving",
                "silent_for_s": (now - since) / NS, "frames": self.frames, "accepted": v.accepted, "ignored": self.ignored,
                "rejected": {k: n for k, n in v.rejects.items() if n}, "lost": v.lost,
                "published": dict(self.published), "behind_max_s": self.behind_ns / NS,
                "dropped_behind": self.dropped_behind,
                "mode": "lockstep" if self.lockstep(now) else "fixed-rate" if self.state is not None else "unknown",
                "tracking_error": err}

    def publish_status(self, now: int) -> None:
        if self.wants("/live/status"):
            self._put("/live/status", time.time_ns(), self.status(now))
            self.behind_ns = 0      # behind_max_s: since the last status


_ESTOP_SOURCES = {0: "UNKNOWN", 1: "RTCTL", 2: "OPERATOR", 3: "SIM"}


def _name(enum, value) -> str:
    try:
        return enum[value] if isinstance(enum, dict) else enum(value).name
    except (KeyError, ValueError):
        return str(value)


# ----------------------------------------------------------------------------- the server

def enlarge_receive_buffer(bus, nbytes: int = 4 << 20) -> int | None:
    """A larger socket receive buffer for ``bus`` (udp_multicast: its socket, via ``fileno()``), so
    that a view descheduled for a while (it runs niced) loses fewer frames; the size the kernel
    granted (it caps at net.core.rmem_max), or None where the bus has no socket."""
    import os
    import socket
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return None
    if not isinstance(fd, int) or fd < 0:
        return None
    try:
        with socket.socket(fileno=os.dup(fd)) as sock:     # the same socket
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, nbytes)
            return sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    except OSError:
        return None


class LiveServer:
    """A Foxglove WebSocket server (foxglove-sdk) with one channel per topic, fed by a
    :class:`LiveView`. ``port=0`` takes a free port (``.port`` says which)."""

    def __init__(self, scenario, codec, *, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, clock=MONOTONIC,
                 silence_s: float = 1.0, status_every_s: float = 1.0, pose_hz: float = 50.0,
                 max_behind_s: float = 0.5, wall_ns: Callable[[], int] = time.time_ns, name: str = "rtctl live"):
        fg = require_sdk()
        from foxglove import Channel, Context
        self._ctx = Context()       # its own: several views in one process do not mix
        self.channels = {t: Channel(t, schema=schema(s), context=self._ctx) for t, s in TOPICS.items()}
        self._by_id = {ch.id(): t for t, ch in self.channels.items()}
        self._scene_due = self._status_due = False
        self.subscriptions: Counter = Counter()
        server = self

        class Listener:             # called from the SDK's threads: only flags are set here
            def on_subscribe(self, client, channel):
                topic = server._by_id.get(channel.id)
                server.subscriptions[topic] += 1
                if topic == "/reference":
                    server._scene_due = True
                elif topic == "/live/status":   # the view's state now, not in up to a second
                    server._status_due = True

            def on_unsubscribe(self, client, channel):
                server.subscriptions[server._by_id.get(channel.id)] -= 1

        chans = self.channels
        self.view = LiveView(scenario, codec, lambda topic, t_ns, data: chans[topic].log(data, log_time=t_ns),
                             wants=lambda topic: chans[topic].has_sinks(), clock=clock, silence_s=silence_s,
                             status_every_s=status_every_s, pose_hz=pose_hz, max_behind_s=max_behind_s,
                             wall_ns=wall_ns, on_silence=self._on_silence)
        import os
        # one worker thread for the server's runtime (read when the SDK builds it, at the first
        # start): a view serves a client or two, and each extra worker only adds wake-ups
        os.environ.setdefault("TOKIO_WORKER_THREADS", "1")
        try:
            self.server = fg.start_server(name=name, host=host, port=port, context=self._ctx,
                                          server_listener=Listener())
        except Exception as exc:    # the SDK raises its own error types for a taken port
            raise OSError(f"cannot serve on {host}:{port}: {exc}") from None
        self.host = host

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def _on_silence(self, silent: bool, text: str) -> None:
        # the Foxglove app shows server status messages in its problems list
        from foxglove.websocket import StatusLevel
        if silent:
            self.server.publish_status(f"rtctl live: {text}", StatusLevel.Warning, id="bus")
        else:
            self.server.remove_status(["bus"])

    def poll(self) -> None:
        if self._scene_due:
            self._scene_due = False
            self.view.send_scene()
        if self._status_due:
            self._status_due = False
            self.view.publish_status(self.view.clock.now_ns())
        self.view.poll()

    def serve(self, bus, should_stop: Callable[[], bool] = lambda: False, poll_s: float = 0.1) -> None:
        """Take frames off ``bus`` until ``should_stop()``; the bus is only ever read from."""
        view = self.view
        recv, handle, poll = bus.recv, view.handle, self.poll
        while not should_stop():
            msg = recv(poll_s)
            while msg is not None:   # a burst: every waiting frame, then the clock's checks once
                handle(msg)
                if view.catch_up:
                    view.drain(bus)
                msg = recv(0.0)
            poll()

    def stop(self) -> None:
        self.server.stop()
        for ch in self.channels.values():
            ch.close()
