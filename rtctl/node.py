"""The controller as a CAN node, read -> update -> write (ros2_control's loop):

- read: :meth:`ControllerNode.receive` takes one frame through the shared receive policy
  (:class:`rtctl.transport.Transport`: echo filter, validation, estimate-set assembly) and turns
  it into the estimate in use, a raw-sensor sample or an input of the state machine;
- update: :meth:`ControllerNode.update` steps the state machine (:class:`rtctl.supervisor.
  Supervisor`, pure: state, fault, torque, events) and the law and returns the period's frames;
- write: :meth:`ControllerNode.write` sends them (a failed send is a bus error), and
  :meth:`ControllerNode.record` hands the period's flight record over once the loop has timed it.

:meth:`ControllerNode.tick` is update + write for the loops (:mod:`rtctl.loop`). No clock reads
here: the loop owns the clock and passes ``now`` (seconds, in the estimates' time base). The
state machine is described in :mod:`rtctl.supervisor`.
"""
from __future__ import annotations

import math

import can

from .can.codec import (ESTIMATE_MESSAGES, RAW_SENSOR_MESSAGES, DriveStatus, EstimateAssembler, FaultCode,
                        OperatorCommand, wrapped_age)
from .flightlog import NS, encode_tick_parts
from .model import wheel_odometry
from .recorder import encode_can, encode_reject, log_message, path_scene_update, pose_message, transform_message
from .controller import ControlOutput
from .operation import HOLD_BLEND_S, HOLD_SPEED, OperatedTrajectory, hold_torques, ramp_time
from .supervisor import (FAULT, HOLDING, INIT, MOVING, RUNNING, STATE_NAMES, STOPPED, WAIT_ESTIMATE, ZERO4,  # noqa: F401
                         Supervisor)
from .trajectory import make_trajectory
from .transport import Transport
from .variants import make_controller


class RawSensorJoiner:
    """Joins the frames of one GPS fix (FixSeq) and of one gyro + wheels sample (SensorSeq);
    at most ``window`` incomplete ones of each are kept (a lost frame never completes one)."""

    def __init__(self, window: int = 4):
        self.window = window
        self.gps_parts: dict = {}
        self.wheel_parts: dict = {}

    def feed(self, name: str, values: tuple):
        """``("gps", fix_time, X, Y)``, ``("sample", gyro, w1, w2, w3, w4)`` when one completes, else None."""
        out = None
        if name in ("GpsPosition", "GpsFixInfo"):
            pending = self.gps_parts
            parts = pending.setdefault(values[0], {})
            parts[name] = values
            if len(parts) == 2:
                del pending[values[0]]
                _, X, Y = parts["GpsPosition"]
                out = ("gps", parts["GpsFixInfo"][1], X, Y)
        else:
            pending = self.wheel_parts
            parts = pending.setdefault(values[0], {})
            parts[name] = values
            if len(parts) == 3:
                del pending[values[0]]
                _, w1, w2 = parts["WheelSpeedsFront"]
                _, w3, w4 = parts["WheelSpeedsRear"]
                out = ("sample", parts["GyroYawRate"][1], w1, w2, w3, w4)
        if len(pending) > self.window:
            pending.pop(next(iter(pending)))
        return out


class ControllerNode:
    def __init__(self, scenario, codec, bus: can.BusABC, *, echo_filter=None, recorder=None, sync: bool = False,
                 send_timeout_s: float = 0.0005, tick_base: int = 0, duration_s: float | None = None):
        self.rt = scenario.runtime
        self.T = scenario.controller.period
        init = scenario.initial
        # the trajectories the operator can START (0: the scenario's), each run through the
        # timeline and anchor of rtctl.operation
        self.trajectories = [make_trajectory(t) for t in (scenario.trajectory, *scenario.trajectories)]
        self.traj = OperatedTrajectory(self.trajectories[0])
        self.anchor = scenario.trajectory.anchor
        self.d0 = scenario.controller.d0
        self.robot = scenario.robot
        # from raw sensors the fusion starts from the known initial pose (GPS has no heading at rest)
        self.ctrl = make_controller(scenario, (init.X, init.Y, init.theta, init.vx, init.vy, init.w), self.traj)
        # Ticks continue from ``tick_base`` (rtctl run: from the wall clock), so that the drives
        # take a restarted controller's sets as newer than its predecessor's
        self.tick_base = tick_base
        # where the run ends under control (a hold at the last point): the trajectory's end, or
        # ``duration_s``; without either it runs until stopped
        self.duration_s = duration_s
        self.finished = False
        self._hold_from = None      # (run time, torque) where the stand-still law took over
        self.io = Transport(bus, codec, echo_filter=echo_filter, assembler=EstimateAssembler(codec),
                            send_timeout=send_timeout_s)
        self.validator = self.io.validator      # the loops read its counts
        # estimates ending after the scenario's duration (less the start's lag) end the run
        self.sup = Supervisor(scenario.runtime, scenario.controller.eta1_min, scenario.duration_s - 0.5)
        self.sync = sync
        self.est_ids = frozenset(codec.frame_id(n) for n in ESTIMATE_MESSAGES)
        self.estop_id = codec.frame_id("EStop")
        self.sync_id = codec.frame_id("Sync")
        self.op_id = codec.frame_id("OperatorCmd")
        self.drive_id = codec.frame_id("DriveStatus")
        # controller.input: raw -- the controller fuses GPS, gyro and wheel speeds itself
        self.raw = scenario.controller.input == "raw"
        self.raw_ids = frozenset(codec.frame_id(n) for n in RAW_SENSOR_MESSAGES)
        self.joiner = RawSensorJoiner()
        self.wheel_r, self.track_t = scenario.robot.r, scenario.robot.t
        self._tick_modulo = codec.limits.tick_modulo
        # the end of the trajectory held under control: under an operator, or when the run has
        # a duration of its own (rtctl run --duration); a scenario run otherwise runs as written
        self.operated = self.rt.start == "operator" or duration_s is not None
        wrap = codec.limits.time_wrap      # the Time signals' wrap: an age across it
        self._since = lambda now, then: wrapped_age(now, then, wrap)
        self.tick_count = 0
        self.overruns = 0
        self.error_frames = 0
        self.send_failures = 0
        self.recv_failures = 0
        self.est = None               # the estimate in use (codec Estimate)
        self.raw_time = None          # raw mode: time of the newest gyro/wheel sample
        self.est_new_tick = 0         # tick at which a newer estimate last arrived
        self.age = math.nan
        self.last_out = None
        self.last_sync_tick = None
        self._sync_tick = None        # the Sync tick of the period being computed (lock-step)
        self._est_tuple = (math.nan,) * 6
        self._sent: list = []        # (id, bytes) the last tick sent
        self.rec = recorder
        if recorder is not None:
            self.ch_tick = recorder.register("/rtctl/tick", encode=encode_tick_parts)
            self.ch_rx = recorder.register("/can/rx", encode=encode_can)
            self.ch_tx = recorder.register("/can/tx", encode=encode_can)
            self.ch_rej = recorder.register("/can/rejected", encode=encode_reject)
            self.ch_ev = recorder.register("/events")
            # the pose at G as (t_ns, X, Y, theta); the writer builds the Foxglove messages
            self.ch_pose = recorder.register("/robot/pose", encode=lambda p: pose_message(*p))
            self.ch_tf = recorder.register("/tf", encode=lambda p: transform_message(*p))
            # the path as the robot is to drive it, again at each START (it moves with the anchor)
            self.ch_ref = recorder.register("/reference")
            self._ref_duration = scenario.duration_s
            self._put_reference(0.0)

    # -- the state machine's state, as the loops and the CLI read it
    @property
    def state(self):
        return self.sup.state

    @property
    def fault(self):
        return self.sup.fault

    @property
    def torque(self):
        return self.sup.torque

    @property
    def stopped(self) -> bool:
        return self.sup.state == STOPPED

    def _put_reference(self, now: float) -> None:
        if self.rec is not None:
            rb, t_ns = self.robot, int(now * NS)
            self.rec.put(self.ch_ref, t_ns, path_scene_update(t_ns, self.traj.path(self._ref_duration),
                                                              robot=(rb.a, rb.b, rb.t)))

    # -- events
    def event(self, now: float, level: str, text: str) -> None:
        if self.rec is not None:
            t_ns = int(now * NS)
            self.rec.put(self.ch_ev, t_ns, log_message(t_ns, level, text, name="rtctl.run"))

    def _flush_events(self) -> None:
        """The supervisor's events into the flight record, in order."""
        ev = self.sup.events
        if self.rec is not None:
            for now, level, text in ev:
                self.event(now, level, text)
        ev.clear()

    def request_stop(self) -> None:
        """SIGINT/SIGTERM: the same safe stop as a fault, with fault code NONE."""
        self.sup.request_stop()

    def rearm(self, now: float) -> None:
        """Operator re-arm after STOPPED: back to WAIT_ESTIMATE (DISARMED under an operator),
        the law reset."""
        if self.sup.rearm(now):
            self._rearmed()
        self._flush_events()

    def _rearmed(self) -> None:
        self.ctrl.reset()
        self.est = None
        self.io.assembler.reset()
        self.finished = False

    def _fresh(self, now: float) -> tuple[bool, float]:
        """(a newer estimate within stale_periods, its age in s)."""
        stale_periods = self.rt.stale_periods
        if self.raw:   # freshness of the gyro/wheel samples; the fusion holds the state
            fresh = self.raw_time is not None and self.tick_count - self.est_new_tick <= stale_periods
            return fresh, now - self.raw_time if self.raw_time is not None else math.nan
        est = self.est
        fresh = est is not None and self.tick_count - self.est_new_tick <= stale_periods
        return fresh, self._since(now, est.time) if est is not None else math.nan

    def operator_command(self, now: float, cmd: int, trajectory: int = 0) -> None:
        """An OperatorCmd: the state machine decides; a START anchors and restarts the chosen
        trajectory from rest, HOLD and RESUME ramp its time (rtctl.operation)."""
        sup = self.sup
        fresh, age = self._fresh(now)
        if cmd == OperatorCommand.START and not 0 <= trajectory < len(self.trajectories):
            sup.events.append((now, "WARNING", f"START refused: no trajectory {trajectory} "
                                               f"(0..{len(self.trajectories) - 1} configured)"))
            self._flush_events()
            return
        what = sup.on_command(now, cmd, fresh, age)
        rt, traj = self.rt, self.traj
        if what == "start":
            traj.restart(self.trajectories[trajectory], 0.0)
            state = self.ctrl.state()
            if self.anchor == "start_pose" and state is not None:
                traj.anchor(state[0], state[1], state[2], self.d0)
            base_speed = math.hypot(*traj.base.sample(0.0)[2:4])
            traj.ramp(0.0, 1.0, ramp_time(base_speed, rt.hold_accel, rt.hold_min_s))
            self.ctrl.restart(state[3] if state is not None else 0.0)
            self.finished = False
            self._put_reference(now)
            sup.events.append((now, "INFO", f"trajectory {trajectory} from "
                               + (f"the start pose X = {state[0]:.2f}, Y = {state[1]:.2f}" if self.anchor == "start_pose"
                                  and state is not None else "its world coordinates")))
        elif what == "hold":
            self._ramp(now, 0.0)
        elif what == "resume":
            # from rest where the hold left it: the law anew, the rest of the path from point D
            state = self.ctrl.state()
            if state is not None:
                t = now - sup.t_run0
                self.traj.shift_to(t, state[0] + self.d0 * math.cos(state[2]), state[1] + self.d0 * math.sin(state[2]))
                self.ctrl.restart(state[3])
            self._ramp(now, 1.0)
        elif what == "rearm":
            self._rearmed()
        self._flush_events()

    def _ramp(self, now: float, rate: float) -> None:
        """The trajectory's time to ``rate`` (0: a stop on the path) within the hold's limits."""
        t = now - self.sup.t_run0
        base_speed = math.hypot(*self.traj.base.sample(self.traj.tau(t))[2:4])
        self.traj.ramp(t, rate, ramp_time(base_speed, self.rt.hold_accel, self.rt.hold_min_s))

    def _end_check(self, now: float) -> None:
        """Near the trajectory's end (or the run's duration): ramp to a hold that ends exactly at
        the last point; once held, the run is finished."""
        sup, traj = self.sup, self.traj
        t = now - sup.t_run0
        if sup.state == RUNNING and not sup.finished_hold:
            tau_end = traj.t_end
            base_speed = math.hypot(*traj.base.sample(traj.tau(t))[2:4])
            T_r = ramp_time(base_speed, self.rt.hold_accel, self.rt.hold_min_s)
            # a ramp from rate 1 to 0 over T_r covers T_r / 2 of trajectory time
            late_tau = tau_end is not None and traj.timeline.rate == 1.0 and traj.tau(t) >= tau_end - T_r / 2
            late_run = self.duration_s is not None and t >= self.duration_s - T_r
            if late_tau or late_run:
                traj.ramp(t, 0.0, T_r)
                sup.hold_at_end(now, "end of the trajectory" if late_tau else f"end of the run ({self.duration_s:g} s)")
        elif sup.state == HOLDING and sup.finished_hold and not self.finished and traj.timeline.settled(t):
            self.finished = True
            sup.events.append((now, "INFO", "holding at the last point"))
    # -- read
    def receive(self, msg: can.Message, now: float):
        """Validate and route one frame; returns the Sync tick for a Sync frame, else None."""
        if not self.io.admit(msg):
            return None
        cid = msg.arbitration_id
        sup, rec = self.sup, self.rec
        if msg.is_error_frame:
            self.error_frames += 1
            sup.on_bus_error(now, f"error frame on the bus (id 0x{cid:X})")
            self._flush_events()
            return None
        if rec is not None:
            t_ns = int(now * NS)
            rec.put(self.ch_rx, t_ns, (now, cid, msg.is_extended_id, bytes(msg.data)))
        r = self.io.check(msg)
        if r is None:
            if rec is not None:
                rec.put(self.ch_rej, t_ns, (now, cid, msg.is_extended_id, bytes(msg.data), self.validator.last_reason))
            if cid in self.est_ids:
                sup.on_invalid_estimate(now)
                self._flush_events()
            return None
        name, values = r
        if cid in self.est_ids:
            e = self.io.feed(name, values)
            if e is not None and (self.est is None or self._since(e.time, self.est.time) > 0):
                self.est = e
                self.est_new_tick = self.tick_count
                # the measurement time in the loop's time base (the Time signal wraps)
                self.ctrl.observe(now - self._since(now, e.time), (e.x, e.y, e.theta, e.vx, e.vy, e.w))
        elif cid in self.raw_ids:
            if self.raw:
                self._raw_sample(self.joiner.feed(name, values), now)
        elif cid == self.sync_id:
            self.last_sync_tick = values[0]
            return values[0]
        elif cid == self.estop_id:
            sup.on_estop(now)
            self._flush_events()
        elif cid == self.op_id:
            self.operator_command(now, values[0], values[1])
        elif cid == self.drive_id and sup.state in MOVING:
            sup.on_drive_status(now, DriveStatus(*values))
            self._flush_events()
        return None

    def receive_failed(self, exc: Exception, now: float) -> None:
        """The bus raised on receive (the slack-time receiver calls this): a bus error."""
        self.recv_failures += 1
        self.sup.on_bus_error(now, f"receive failed: {exc}")
        self._flush_events()

    def _raw_sample(self, joined, now: float) -> None:
        """A completed GPS fix or gyro + wheels sample into the fusion."""
        if joined is None:
            return
        pred = self.ctrl.pred
        if joined[0] == "gps":
            _, t_fix, X, Y = joined
            pred.gps(now - self._since(now, t_fix), X, Y)
            return
        _, gyro, w1, w2, w3, w4 = joined
        left, right = 0.5 * (w1 + w4), 0.5 * (w2 + w3)
        pred.raw(now, gyro, *wheel_odometry(left, right, self.wheel_r, self.track_t))
        self.est_new_tick = self.tick_count    # a fresh sample: the raw-mode "estimate"
        self.raw_time = now

    # -- update
    def _law(self, now: float, t_run: float):
        """The control law for the supervisor's RUNNING period (lock-step: the Sync's time)."""
        t = self._sync_tick * self.T if self._sync_tick is not None and self.sync else t_run
        if self.sup.state == HOLDING and self.traj.timeline.rate == 0.0 and self.traj.speed(t) < HOLD_SPEED:
            # the reference has (all but) stopped: the stand-still law holds the robot there
            # (the tracking law's dynamic extension is singular at rest); the model coasts on it
            self._est_tuple = state = self.ctrl.state()
            ref = self.traj.sample(t)
            torque, e1, e2 = hold_torques(self.robot, state, ref, self.d0)
            if self._hold_from is None:     # bumpless: from the law's last torque over HOLD_BLEND_S
                self._hold_from = (t, self.sup.torque)
            x = (t - self._hold_from[0]) / HOLD_BLEND_S
            if x < 1.0:
                k = x * x * (3.0 - 2.0 * x)
                torque = tuple(k * h + (1.0 - k) * f for h, f in zip(torque, self._hold_from[1]))
            self.ctrl.coast(now, torque)
            out = ControlOutput.idle(t, torque)
            out.ref, out.e1, out.e2 = ref, e1, e2
        else:
            self._hold_from = None
            out = self.ctrl.command(t, now)
            self._est_tuple = self.ctrl.state()
        self.last_out = out
        return out

    def update(self, now: float, sync_tick: int | None = None) -> list[tuple[int, bytes]]:
        """One control period at time ``now``: the state machine and the law; returns the
        four torque frames and CtrlStatus to send."""
        fresh, self.age = self._fresh(now)
        self._sync_tick = sync_tick
        sup = self.sup
        sup.step(now, fresh, self.age, self.tick_count - self.est_new_tick, self._law)
        if self.operated and sup.state in MOVING:
            self._end_check(now)
        tick = (self.tick_base + self.tick_count) % self._tick_modulo if self.last_sync_tick is None else self.last_sync_tick
        frames = self.io.tx.tick_frames(tick, sup.torque, int(sup.state), int(sup.fault), self.overruns, sup.enable)
        self._flush_events()
        return frames

    def closing_frames(self, now: float) -> list[tuple[int, bytes]]:
        """The run's last frames: zero torque, Enable=0, the state as it is."""
        sup = self.sup
        tick = (self.tick_base + self.tick_count) % self._tick_modulo if self.last_sync_tick is None else self.last_sync_tick
        return self.io.tx.tick_frames(tick, ZERO4, int(sup.state), int(sup.fault), self.overruns, False)

    # -- write (the loop sends the frames update returned, then reports here)
    def sent(self, now: float, frames: list, n: int, exc: Exception | None) -> None:
        """The period's frames went out, ``n`` of them (``exc``: why the rest did not); a failed
        send is a bus error (at once, in any state). Ends the period."""
        if exc is not None:
            self.send_failures += 1
            self.sup.on_bus_error(now, f"send failed: {exc}", running_only=False)
            self._flush_events()
        self._sent = frames if n == len(frames) else frames[:n]   # logged by record(), after the tick
        self.tick_count += 1

    def tick(self, now: float, sync_tick: int | None = None) -> None:
        """One whole period as the loops run it: update, send on the node's transport, sent."""
        frames = self.update(now, sync_tick)
        self.sent(now, frames, *self.io.write(frames))

    def record(self, now: float, lateness, compute) -> None:
        """Hand this tick's record to the recorder (after the loop measured the compute time)."""
        if self.rec is None:
            return
        t_ns = int(now * NS)
        sup = self.sup
        running = sup.state == RUNNING
        out = self.last_out if running else None
        if out is None:  # the law is not running: zeros and the torque commanded, built by the writer
            # the run's time since its START (a lock-step run that began at tick 0 too), 0 before
            out = (now - sup.t_run0 if sup.t_run0 is not None else 0.0, sup.torque)
        # One hand-off for the tick: its parts as they are (the output and the estimate are not
        # changed after the tick; the writer builds the record) and the frames it sent.
        parts = (out, self.tick_count - 1, STATE_NAMES[sup.state], lateness, compute, self._est_tuple,
                 self.age, self.ctrl.stabilizer_state(), self.ctrl.observer_state())
        sent = ((now, cid, False, data) for cid, data in self._sent)   # expanded by the writer
        est = self._est_tuple
        if self.tick_count % 20 or est is None or not running:
            self.rec.put_group(t_ns, ((self.ch_tick, parts), (-1 - self.ch_tx, sent)))
        else:                           # the 3D panel's pose at 1/20 of the rate, in the same hand-off
            pose = (t_ns, est[0], est[1], est[2])
            self.rec.put_group(t_ns, ((self.ch_tick, parts), (-1 - self.ch_tx, sent), (self.ch_pose, pose),
                                      (self.ch_tf, pose)))

    def stats(self) -> dict:
        echo = self.io.echo
        return {"ticks": self.tick_count, "state": STATE_NAMES[self.sup.state], "fault": FaultCode(self.sup.fault).name,
                "overruns": self.overruns, "rejected": {k: v for k, v in self.validator.rejects.items() if v},
                "accepted": self.validator.accepted, "send_failures": self.send_failures,
                "recv_failures": self.recv_failures,
                "error_frames": self.error_frames, "echoes": echo.echoes if echo is not None else 0,
                "echoes_dropped_by": None if echo is None else "kernel" if echo.mark else "python"}
