"""`firmware-sim`: the robot's drives and state estimator as a CAN node around the skid plant.

The node stands in for the robot in hardware-in-the-loop runs: it receives TorqueCmd1..4 like
the drive firmware (E2E validation, set assembly, 125 N m per-motor limit, command watchdog,
e-stop latch), integrates the full skid plant, and publishes EstimateX/Y/Yaw/Time like the
robot's estimator (delay, noise, dropouts, freeze from :mod:`firmware_sim.sensors`). Scripted
events (:mod:`firmware_sim.events`) inject faults on plant time.

Time bases (explicit, because the controller compares them):

* **plant time** ``t``: the simulation's own time, the argument of the trajectory (for the
  tracking numbers), of the events and of ``/sim/truth``; meant to equal the controller's
  trajectory time.
* **bus time** ``now``: what goes into EstimateTime.Time, what the watchdog measures, and the
  log time of every record. ``bus = t + bus_offset``.

  - lock-step: ``bus_offset = 0``; tick k is at t = k*T, announced by Sync(Tick=k) (the
    controller's trajectory time is Tick * Period too).
  - real time: bus time is CLOCK_MONOTONIC seconds (``time.monotonic()``, the controller's
    clock on the same host, so that it can compute an estimate's age). Ticks run on the
    absolute deadlines ``t0 + k*T``; the node is given the deadline, so bus time has a
    resolution of one period. Plant time starts at 0 when the first set with Enable=1
    arrives, i.e. when the controller starts driving (and its trajectory clock), however
    long after the simulator it was started.

Nothing in :class:`FirmwareNode` reads a clock: every method takes the time as an argument.
:func:`run_realtime` (on a clock passed in, rtctl.clock) and :func:`wait_answer` (the lock-step
wait's deadline) are the only clock readers, so tests drive the node with an explicit clock.

The drives (:mod:`firmware_sim.drives`): a complete, newer TorqueCmd1..4 set is applied from the
next plant step on and feeds the watchdog; repeated or replayed frames are rejected by the alive
counter, stale sets by their Tick, so neither can feed it. Until the first set with Enable=1
the plant is held at its initial state (drives not yet enabled).
"""
from __future__ import annotations

import math
import time
from typing import Callable

import can

from rtctl.can.codec import (TORQUE_MESSAGES, ControllerState, DriveStatus, EStopSource, FaultCode,
                             TorqueAssembler)
from rtctl.flightlog import NS
from rtctl.clock import MONOTONIC
from rtctl.loop import LoopGC, recv_writing
from rtctl.recorder import encode_can, encode_reject, encode_truth, log_message
from rtctl.trajectory import make_trajectory

from .config import SimScenario as Scenario
from .drives import Drives
from .events import EventSchedule, PatchedTerrain, describe
from .faults import FaultyBus
from .plant import make_plant
from .publish import Publisher
from .sensors import EstimateStream, RawSensors
from .metrics import TrackingMetrics
from .terrain import make_terrain


def _ns(t: float) -> int:
    return int(round(t * NS)) if t > 0 else 0


class FirmwareNode:
    """Drives + estimator + plant of one scenario on one bus (an ``rtctl.transport.Transport``:
    the receive policy, validation and torque-set assembly every node shares). The drive
    firmware is :class:`firmware_sim.drives.Drives` (pure), the scripted bus faults wrap the
    transport (:class:`firmware_sim.faults.FaultyBus`).

    Per tick, lock-step: :meth:`lockstep_begin` (events, estimates, DriveStatus, Sync), the
    caller waits for the answer (:func:`wait_answer` feeds :meth:`receive`), then
    :meth:`end_tick` (watchdog, plant step, truth). Real time: :meth:`realtime_tick` does a
    whole tick at a deadline. :meth:`summary` gives the numbers of the run.
    """

    def __init__(self, scenario: Scenario, transport, mode: str = "lockstep"):
        if mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode must be 'lockstep' or 'realtime', got {mode!r}")
        self.sc, self.mode, self.io = scenario, mode, transport
        self.codec, self.tx, self.validator = transport.codec, transport.tx, transport.validator
        if transport.assembler is None:
            # only an advancing Tick: a sender stuck on an old set must not feed the watchdog
            transport.assembler = TorqueAssembler(self.codec, resync=None)
        self.assembler = transport.assembler
        self.T = scenario.controller.period
        lim = self.codec.limits
        if self.T > lim.sync_period_max:
            raise ValueError(f"controller.rate_hz = {scenario.controller.rate_hz}: the Sync frame's Period "
                             f"holds at most {lim.sync_period_max} s (a rate of at least "
                             f"{1 / lim.sync_period_max:.2f} Hz)")
        self.n_ticks = int(round(scenario.duration_s / self.T))
        self.terrain = PatchedTerrain(make_terrain(scenario.terrain))
        self.plant = make_plant(scenario, self.terrain)
        self.initial_state = self.plant.full_state()
        self.traj = make_trajectory(scenario.trajectory)
        self.sensors = EstimateStream(scenario.sensors.estimates, scenario.events, scenario.sensors.seed, self.T)
        # controller.input: raw -- the sensors publish GPS fixes, gyro and wheel speeds instead
        # of state estimates (what that controller reads)
        self.raw = RawSensors(scenario.sensors, self.plant.robot.r, self.plant.robot.t, scenario.sensors.seed) \
            if scenario.controller.input == "raw" else None
        self.pub = Publisher(self.tx, scenario.sensors.gps.noise.sigma)
        self.schedule = EventSchedule(scenario.events)
        self.limit = self.plant.limit   # the drives' own limit (plant.robot's, where it differs)
        self.d0 = scenario.controller.d0
        self.watchdog_s = scenario.firmware.watchdog_s
        self.status_every = max(1, round(scenario.controller.rate_hz / scenario.firmware.drive_status_hz))
        ids = self.codec.frame_id
        self.torque_ids = frozenset(ids(n) for n in TORQUE_MESSAGES)
        self.bus = FaultyBus(transport, scenario.sensors.seed, self.torque_ids)
        self.drives = Drives(self.limit, self.watchdog_s, lim.tick_echo_modulo)
        self.trips: list[dict] = []
        self.last_torque_frames: dict[int, bytes] = {}   # replay source: last accepted bytes per ID
        self.torque_frames = 0          # valid torque frames accepted
        self.answered = -1           # newest tick the controller answered (lock-step handshake)
        self.ctrl_state: int | None = None
        self.ctrl_fault: int | None = None
        # time
        self.t: float | None = 0.0 if mode == "lockstep" else None   # plant time of this tick
        self.now = 0.0
        self.bus_offset = 0.0
        self.ticks = 0
        self.k = 0
        self.events_log: list[dict] = []
        # counters
        self.estimate_sets = 0
        self.frames_rx = self.frames_tx = 0
        self.replayed = self.tx_errors = self.encode_errors = 0
        self.overruns = self.lockstep_timeouts = 0
        self.max_lateness_s = 0.0
        # tracking numbers, the in-process simulator's definitions
        self.metrics = TrackingMetrics(self.T, scenario.settle_s, self.limit)
        self.off_terrain = 0
        self.rec = None

    # ------------------------------------------------------------------ recorder
    def set_recorder(self, rec, now: float = 0.0) -> None:
        """Log to an rtctl.recorder.Recorder (threaded: ``put`` never blocks the tick); ``now``
        is the bus time of the start (the scenario's warnings are logged then)."""
        self.rec = rec
        self.ch_truth = rec.register("/sim/truth", encode=encode_truth)
        self.ch_rx = rec.register("/can/rx", encode=encode_can)
        self.ch_tx = rec.register("/can/tx", encode=encode_can)
        self.ch_rej = rec.register("/can/rejected", encode=encode_reject)
        self.ch_ev = rec.register("/events")
        for w in self.sc.warnings:
            self.log(now, "WARNING", w)

    def log(self, now: float, level: str, text: str) -> None:
        if self.rec is not None:
            n = _ns(now)
            self.rec.put(self.ch_ev, n, log_message(n, level, text, name="firmware-sim"))

    # ------------------------------------------------------------------ receive path
    def receive(self, msg: can.Message, now: float) -> None:
        """One frame from the bus, received at bus time ``now``. Never raises."""
        if not self.io.admit(msg):      # our own echo, or a second sender of our IDs
            return
        fid, data = msg.arbitration_id, msg.data
        self.frames_rx += 1
        if self.rec is not None:
            self.rec.put(self.ch_rx, _ns(now), (now, fid, msg.is_extended_id, bytes(data)))
        if self.bus.swallows(fid):
            # bus_drop: nothing reaches the drives; replay: the stuck gateway swallows the
            # controller's torque frames. The lock-step handshake still sees the answer.
            if not msg.is_extended_id:
                r = self.codec.decode(fid, data)
                if r.__class__ is tuple and r[0] in ("TorqueCmd4", "CtrlStatus"):
                    self._answer(r[2][1] if r[0] == "TorqueCmd4" else r[2][2])
            return
        r = self.io.check(msg)
        if r is None:
            self._rejected(now, fid, msg.is_extended_id, data, self.validator.last_reason)
            return
        self._accept(r[0], r[1], fid, data, now)

    def _rejected(self, now, fid, extended, data, reason) -> None:
        if self.rec is not None:
            self.rec.put(self.ch_rej, _ns(now), (now, fid, extended, bytes(data), reason))

    def _accept(self, name: str, values: tuple, fid: int, data, now: float) -> None:
        if fid in self.torque_ids:
            self.torque_frames += 1
            self.last_torque_frames[fid] = bytes(data)
            s = self.io.feed(name, values)
            if s is not None:
                self._command(s, now)
        elif name == "CtrlStatus":
            self.ctrl_state, self.ctrl_fault = values[0], values[1]
            self._answer(values[2])
        elif name == "EStop":
            self._latch_estop(now, f"EStop frame received (source {_enum(EStopSource, values[0])}, "
                                   f"reason {_enum(FaultCode, values[1])}, tick {values[2]})")

    def _answer(self, tick: int) -> None:
        if tick > self.answered:
            self.answered = tick

    def _command(self, s, now: float) -> None:
        """A complete, validated set with a newer Tick (the assembler dropped the stale ones)."""
        cleared, enabled = self.drives.command(s, now)
        self._answer(s.tick)
        if cleared:
            self.log(now, "INFO", f"drive watchdog cleared by the fresh set of tick {s.tick}")
        if enabled:
            if self.t is None:   # real time: plant time starts here, with the controller's driving
                self.t = 0.0
                self.bus_offset = now
            self.log(now, "INFO", f"drives enabled by the set of tick {s.tick}; plant starts at t = {self.t:.3f} s")

    def _latch_estop(self, now: float, why: str) -> None:
        if self.drives.latch_estop():
            self.log(now, "ERROR", f"e-stop latched: {why}; zero torque until restart")

    # ------------------------------------------------------------------ send path
    def _send(self, frames, essential: bool = False) -> bool:
        """Send (id, bytes) frames through the scripted faults (bus_drop, corrupt) unless
        ``essential`` (lock-step Sync: the simulation's clock, not robot traffic). Send errors
        are counted, not raised."""
        bus = self.bus
        frames = bus.send_frames(frames, essential)
        if frames is None:
            return False
        if bus.error is not None:
            self.tx_errors += 1
            return False
        self.frames_tx += len(frames)
        if self.rec is not None:        # one hand-off for the burst; the writer expands it
            now = self.now
            self.rec.put_group(_ns(now), ((-1 - self.ch_tx, [(now, fid, False, data) for fid, data in frames]),))
        return True

    def _publish(self, meas_bus_time: float, values) -> None:
        """One estimate set (Time = measurement time on the bus clock)."""
        try:
            frames = self.pub.estimate(meas_bus_time, values)
        except ValueError as exc:   # NaN or out of the DBC range (a diverged plant)
            self.encode_errors += 1
            if self.encode_errors == 1:
                self.log(self.now, "ERROR", f"estimate not encodable, not sent: {exc}")
            return
        if self._send(frames):
            self.estimate_sets += 1

    def drive_status(self) -> DriveStatus:
        return self.drives.status(self.plant.applied, self.assembler.newest)

    # the drives' state, as the summary and the tests read it
    enabled = property(lambda self: self.drives.enabled)
    estop = property(lambda self: self.drives.estop)
    watchdog = property(lambda self: self.drives.watchdog)
    sets_applied = property(lambda self: self.drives.sets_applied)
    discarded = property(lambda self: self.bus.discarded)
    corrupted = property(lambda self: self.bus.corrupted)

    def _send_status(self) -> None:
        if self.k % self.status_every == 0:
            self._send(self.pub.drive_status(self.drive_status()))

    def resend_start(self) -> None:
        """Lock-step start-up: repeat the last estimate set (same Seq) and Sync(0) while no
        controller has answered yet (it may not have been listening)."""
        if self.pub.last_estimate is not None:
            self._send(self.pub.repeat_estimate())
        self._send(self.pub.sync(0, self.T), essential=True)

    # ------------------------------------------------------------------ the tick
    def _begin(self, t: float) -> None:
        """Events at plant time t, replayed frames, estimates and DriveStatus."""
        self.t = t
        for what, e in self.schedule.update(t):
            self._event(what, e)
        if self.bus.stuck:   # the stuck gateway hands the drives the same frames again
            for fid, data in self.last_torque_frames.items():
                self.replayed += 1
                r = self.validator.check(fid, data)
                if r is None:
                    self._rejected(self.now, fid, False, data, self.validator.last_reason)
                else:   # cannot happen with an alive counter; kept so a bug shows in the log
                    self._accept(r[0], r[1], fid, data, self.now)
        if self.raw is not None:
            self._publish_raw(t)
        else:
            m = self.sensors.update(t, self.plant.full_state())
            if m is not None:
                self._publish(m[0] + self.bus_offset, m[1])
        self._send_status()

    def _publish_raw(self, t: float) -> None:
        """Raw sensors: a GPS fix when one is due, and every tick a gyro + wheels sample."""
        fix, gyro, (wl, wr) = self.raw.update(t, self.plant.full_state())
        try:
            frames = self.pub.raw(fix, gyro, wl, wr, self.bus_offset)
        except ValueError as exc:   # a diverged plant: not encodable
            self.encode_errors += 1
            if self.encode_errors == 1:
                self.log(self.now, "ERROR", f"raw sensors not encodable, not sent: {exc}")
            return
        if self._send(frames):
            self.estimate_sets += 1

    def _event(self, what: str, e) -> None:
        start = what == "start"
        self.log(self.now, "WARNING" if start else "INFO", f"event {what}: {describe(e)}")
        if start:
            self.events_log.append({"kind": e.kind, "t_start": self.t, "t_end": None})
        else:
            for rec in reversed(self.events_log):
                if rec["kind"] == e.kind and rec["t_end"] is None:
                    rec["t_end"] = self.t
                    break
        act = self.schedule
        self.bus.set_active(act)
        self.terrain.patches = act.of("soil_patch")
        gains = [1.0, 1.0, 1.0, 1.0]
        for x in act.of("motor_fail"):
            gains[x.motor - 1] = x.gain
        self.plant.motor_gain[:] = gains
        if start and e.kind == "estop":
            self._send((self.tx.frame("EStop", (int(EStopSource.SIM), int(FaultCode.OPERATOR),
                                                self.assembler.newest or 0)),))
            self._latch_estop(self.now, "scripted e-stop sent by the simulator")

    def lockstep_begin(self, k: int) -> None:
        """Tick k at plant time k*T: events, estimates, DriveStatus, then Sync(Tick=k)."""
        self.k = k
        self.now = t = k * self.T
        self._begin(t)
        self._send(self.pub.sync(k, self.T), essential=True)

    def end_tick(self) -> None:
        """Watchdog at bus time ``self.now``, then one plant step of T with the held torques."""
        now, t = self.now, self.t
        drives = self.drives
        if drives.expire(now):
            trip = {"t_last_command": drives.t_last_cmd - self.bus_offset, "t_zero_torque": now - self.bus_offset}
            self.trips.append(trip)
            self.log(now, "WARNING", f"drive watchdog: no fresh torque set since t = {trip['t_last_command']:.4f} s; "
                                     f"all torques zero at t = {trip['t_zero_torque']:.4f} s")
        tq = drives.torques()
        plant = self.plant
        plant.saturate(tq)   # sets plant.applied for the truth record; step() repeats it
        self._metrics(t, tq)
        if self.rec is not None:
            x = plant.full_state()
            zx, zy = plant.point_d(self.d0)
            self.rec.put(self.ch_truth, _ns(now), (t, x[0], x[1], x[2], x[3], x[4], x[5], zx, zy,
                                                   plant.mu, plant.f_r, tuple(plant.applied), plant.on_terrain))
        if self.enabled:
            plant.step(tq, self.T)
            self.off_terrain += not plant.on_terrain
        self.ticks += 1

    def _metrics(self, t: float, tq) -> None:
        zx, zy = self.plant.point_d(self.d0)
        ref = self.traj.sample(t)
        self.metrics.add(t, math.hypot(ref[0] - zx, ref[1] - zy), tq)

    @property
    def diverged(self) -> bool:
        return self.metrics.diverged

    def realtime_tick(self, now: float) -> None:
        """One real-time tick at deadline ``now`` (CLOCK_MONOTONIC s): drain the bus, catch the
        plant up over skipped deadlines, events and estimates, watchdog, plant step."""
        self.now = now
        self.poll(now)
        if self.t is None:   # drives not enabled yet: publish the held state, no plant time
            if self._send(self.pub.estimate(now, self.initial_state)):
                self.estimate_sets += 1
            self._send_status()
            self.k += 1
            return
        target = now - self.bus_offset
        if self.ticks and target - (self.t + self.T) > 0.5 * self.T:   # deadlines were skipped
            gap = target - (self.t + self.T)
            if self.enabled:
                held = self.drives.torques()
                self.plant.step(held, gap)
        self._begin(target)
        self.end_tick()
        self.k += 1

    def poll(self, now: float, timeout: float = 0.0) -> int:
        """Receive everything queued (the first recv may wait ``timeout``); returns the count."""
        n, bus = 0, self.io.bus
        msg = bus.recv(timeout)
        while msg is not None:
            self.receive(msg, now)
            n += 1
            msg = bus.recv(0.0)
        return n

    def done(self) -> bool:
        """Real time: plant time has reached duration_s."""
        return self.t is not None and self.t + self.T >= self.sc.duration_s - 1e-9

    # ------------------------------------------------------------------ results
    def rejects(self) -> dict:
        out = {k: v for k, v in self.validator.rejects.items() if v}
        if self.assembler.stale:    # complete, valid sets whose Tick was not newer
            out["stale_set"] = self.assembler.stale
        return out

    def summary(self, ended: str = "complete") -> dict:
        """Tracking numbers of the TRUE point D against z_d (keys as firmware_sim.sim's summary) and
        the node's counters."""
        sc = self.sc
        return {
            "scenario": sc.name, "mode": self.mode, "ended": ended,
            "duration_s": (self.t + self.T) if self.t is not None and self.ticks else 0.0,
            "rate_hz": sc.controller.rate_hz, "settle_s": sc.settle_s,
            **self.metrics.summary(),
            "ticks": self.ticks, "off_terrain_s": self.off_terrain * self.T,
            "overruns": self.overruns, "max_lateness_s": self.max_lateness_s,
            "lockstep_timeouts": self.lockstep_timeouts, "watchdog_trips": list(self.trips),
            "estop_latched": self.estop, "drives_enabled": self.enabled, "sets_applied": self.sets_applied,
            "frames_rx": self.frames_rx, "frames_tx": self.frames_tx, "rejects": self.rejects(),
            "discarded_rx": self.discarded, "replayed": self.replayed, "corrupted_tx": self.corrupted,
            "foreign_own_id": self.io.foreign_own_id, "tx_errors": self.tx_errors, "estimate_sets": self.estimate_sets,
            "estimates_dropped": self.sensors.dropped, "events": list(self.events_log),
            "controller_state": _enum(ControllerState, self.ctrl_state),
            "controller_fault": _enum(FaultCode, self.ctrl_fault),
        }


def _enum(cls, v):
    if v is None:
        return None
    try:
        return cls(v).name
    except ValueError:
        return int(v)


# ---------------------------------------------------------------------- loops

def wait_answer(node: FirmwareNode, k: int, timeout: float, stop: Callable[[], bool] = lambda: False,
                clock: Callable[[], float] = time.monotonic, poll_s: float = 0.0) -> bool:
    """Lock-step: receive until the controller has answered tick k (its torque set or its
    CtrlStatus with Tick >= k), or ``timeout`` s of wall time passed. Frames are stamped with
    the tick's bus time. Waits in slices of <= 50 ms so that a signal is seen; ``poll_s``: poll
    that long before each sleeping recv (rtctl.loop.recv_polling). A recorder made with
    ``inline=True`` is written while we wait (rtctl.loop.recv_writing)."""
    writer = node.rec if node.rec is not None and node.rec.inline else None
    deadline = clock() + timeout
    recv, now = node.io.bus.recv, node.now
    # write only until the controller's answer to tick k begins (recv_writing): its first torque
    # frame (the CtrlStatus that ends an answer is often still queued when the next wait begins)
    answer_from = node.torque_frames
    while node.answered < k:
        left = deadline - clock()
        if stop():
            return False
        msg = recv_writing(recv, min(max(left, 0.0), 0.05), poll_s, writer)   # timeout 0 still takes what is queued
        if msg is not None:
            node.receive(msg, now)
            if writer is not None and node.torque_frames != answer_from:
                writer = None           # the controller's answer has begun: take it all, then write
        elif left <= 0:
            return False
    return True


def run_lockstep(node: FirmwareNode, *, stop: Callable[[], bool] = lambda: False, max_timeouts: int = 5,
                 start_timeout: float = 30.0, clock: Callable[[], float] = time.monotonic, poll_s: float = 0.0) -> str:
    """Ticks 0..N-1: Sync(k), wait for the answer (polling ``poll_s`` first), step. Returns why the run ended:
    "complete", "signal", "start_timeout" (no controller ever answered Sync 0),
    "lockstep_timeout" (``max_timeouts`` ticks in a row unanswered) or "controller_stopped"
    (unanswered after the controller reported STOPPED: it went quiet on purpose)."""
    with LoopGC() as collector:
        return _lockstep(node, stop, max_timeouts, start_timeout, clock, poll_s, collector)


def _lockstep(node: FirmwareNode, stop, max_timeouts, start_timeout, clock, poll_s, collector) -> str:
    timeout = node.sc.firmware.lockstep_timeout_s
    consecutive = 0
    for k in range(node.n_ticks):
        if stop():
            return "signal"
        node.lockstep_begin(k)
        collector.idle(k)               # the controller computes tick k now
        if k == 0:
            give_up = clock() + start_timeout
            while not wait_answer(node, 0, min(0.2, timeout), stop, clock):
                if stop():
                    return "signal"
                if clock() > give_up:
                    node.log(0.0, "ERROR", f"no controller answered Sync 0 within {start_timeout} s")
                    return "start_timeout"
                node.resend_start()
        elif not wait_answer(node, k, timeout, stop, clock, poll_s):
            if stop():
                return "signal"
            node.lockstep_timeouts += 1
            consecutive += 1
            node.log(node.now, "WARNING", f"lock-step: no answer to Sync {k} within {timeout} s")
            if node.ctrl_state == ControllerState.STOPPED:
                node.end_tick()
                return "controller_stopped"
            if consecutive >= max_timeouts:
                node.log(node.now, "ERROR", f"lock-step: {consecutive} ticks in a row unanswered, ending the run")
                node.end_tick()
                return "lockstep_timeout"
        else:
            consecutive = 0
        node.end_tick()
    return "complete"


def run_realtime(node: FirmwareNode, clock=MONOTONIC, *, stop: Callable[[], bool] = lambda: False,
                 start_timeout: float = 30.0) -> str:
    """Fixed-rate loop on absolute deadlines t0 + k*T of ``clock`` (rtctl.clock: CLOCK_MONOTONIC,
    slept to with ``clock_nanosleep(TIMER_ABSTIME)``, so lateness never accumulates); bus time is
    the clock in seconds. A tick that starts after the next deadline has passed skips the missed
    deadlines (counted in ``overruns``; the plant is integrated over them, so plant time stays
    locked to the clock). Returns "complete", "signal" or "start_timeout" (no set with Enable=1
    within ``start_timeout`` s)."""
    T = node.T
    t0 = clock.now_ns() / NS
    k = 0
    while not stop():
        deadline = t0 + k * T
        clock.sleep_until_ns(round(deadline * NS))
        late = clock.now_ns() / NS - deadline
        if late > node.max_lateness_s:
            node.max_lateness_s = late
        node.realtime_tick(deadline)
        if node.done():
            return "complete"
        if not node.enabled and deadline - t0 > start_timeout:
            node.log(deadline, "ERROR", f"no torque set with Enable=1 within {start_timeout} s")
            return "start_timeout"
        k += 1
        behind = clock.now_ns() / NS - (t0 + k * T)
        if behind > 0:   # deadline k already passed: go to the newest one, count the skipped
            skip = int(behind // T)
            node.overruns += skip
            k += skip
    return "signal"
