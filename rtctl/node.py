"""The controller as a CAN node: frames in, the state machine, the control law, frames out.

No clock reads here: the loop (:mod:`rtctl.loop`) owns the clock and passes ``now`` (seconds,
in the estimates' time base) to :meth:`ControllerNode.receive` and :meth:`ControllerNode.tick`.

State machine (the state and fault code go out in every CtrlStatus frame and into the log):

- INIT: built, nothing sent yet; the first tick moves to WAIT_ESTIMATE.
- WAIT_ESTIMATE: zero torque is commanded (the drives' watchdog sees a live controller)
  until a fresh estimate arrives; then RUNNING, and the trajectory's clock starts.
- RUNNING: the control law. Faults: stale estimate (no newer estimate for
  ``runtime.stale_periods`` ticks, or one older than ``max_age_s``), invalid estimate frames
  beyond ``invalid_limit`` per second, bus error (a send or a receive fails, error frames), tracking error
  beyond ``max_tracking_error_m``, the eta1 singularity while the reference moves faster than
  ``singular_speed`` for longer than ``singular_s``, an emergency stop frame, the drives
  reporting their watchdog tripped, a fault or a latched e-stop (DriveStatus).
- FAULT: a safe stop, zero torque at once or a linear ramp to zero over ``ramp_s``; then
- STOPPED: zero torque until :meth:`rearm` (the CLI maps SIGUSR1 to it).

A stop request (SIGINT/SIGTERM) takes the same safe stop, with fault code NONE.
"""
from __future__ import annotations

import math

import can

from .can.bus import tick_messages
from .can.codec import (ESTIMATE_MESSAGES, RAW_SENSOR_MESSAGES, ControllerState, DriveStatus, EstimateAssembler,
                        FaultCode, FrameValidator, wrapped_age)
from .variants import make_controller
from .flightlog import NS, encode_tick_parts
from .recorder import encode_can, encode_reject, log_message, pose_message, transform_message

INIT, WAIT_ESTIMATE, RUNNING, FAULT, STOPPED = (ControllerState.INIT, ControllerState.WAIT_ESTIMATE,
                                                ControllerState.RUNNING, ControllerState.FAULT, ControllerState.STOPPED)
STATE_NAMES = {s: s.name for s in ControllerState}
ZERO4 = (0.0, 0.0, 0.0, 0.0)



class ControllerNode:
    def __init__(self, scenario, codec, bus: can.BusABC, *, echo_filter=None, recorder=None, sync: bool = False,
                 send_timeout_s: float = 0.0005):
        from .can.codec import Transmitter
        self.sc, self.codec, self.bus = scenario, codec, bus
        self.rt = scenario.runtime
        self.T = scenario.controller.period
        init = scenario.initial
        # from raw sensors the fusion starts from the known initial pose (GPS has no heading at rest)
        self.ctrl = make_controller(scenario, (init.X, init.Y, init.theta, init.vx, init.vy, init.w))
        self.tx = Transmitter(codec)
        self._tx_msgs = tick_messages(codec, self.tx.tick_ids, echo_filter.mark if echo_filter is not None else 0.0)
        self.send_timeout = send_timeout_s
        self.validator = FrameValidator(codec)
        self.echo = echo_filter
        self.assembler = EstimateAssembler(codec)
        self.sync = sync
        self.est_ids = frozenset(codec.frame_id(n) for n in ESTIMATE_MESSAGES)
        self.estop_id = codec.frame_id("EStop")
        self.sync_id = codec.frame_id("Sync")
        self.drive_id = codec.frame_id("DriveStatus")
        # sensors.mode: raw -- the controller fuses GPS, gyro and wheel speeds itself
        self.raw = scenario.sensors.mode == "raw"
        self.raw_ids = {codec.frame_id(n): n for n in RAW_SENSOR_MESSAGES}
        wrap = codec.limits.time_wrap      # the Time signals' wrap: an age across it
        self._since = lambda now, meas: wrapped_age(now, meas, wrap)
        self.gps_parts: dict = {}
        self.wheel_parts: dict = {}
        self.wheel_r, self.track_t = scenario.robot.r, scenario.robot.t
        self.state = INIT
        self.fault = FaultCode.NONE
        self.tick_count = 0
        self.overruns = 0
        self.error_frames = 0
        self.send_failures = 0
        self.recv_failures = 0
        self.estop = False
        self.stop_requested = False
        self.est = None               # the estimate in use (codec Estimate)
        self.raw_time = None          # raw mode: time of the newest gyro/wheel sample
        self.est_new_tick = 0         # tick at which a newer estimate last arrived
        self.invalid_window: list[float] = []   # times of rejected estimate frames (last second)
        self.t_run0 = 0.0
        self.singular_since = None
        self.torque = ZERO4
        self.ramp_from = ZERO4
        self.ramp_t0 = 0.0
        self.age = math.nan
        self.last_out = None
        self.last_sync_tick = None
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

    # -- events and state
    def event(self, now: float, level: str, text: str) -> None:
        if self.rec is not None:
            t_ns = int(now * NS)
            self.rec.put(self.ch_ev, t_ns, log_message(t_ns, level, text, name="rtctl.run"))

    def _set_state(self, now: float, state, fault=None, why: str = "") -> None:
        if fault is not None:
            self.fault = fault
        if state != self.state:
            self.event(now, "ERROR" if state == FAULT else "INFO",
                       f"state {STATE_NAMES[self.state]} -> {STATE_NAMES[state]}"
                       + (f" fault {FaultCode(self.fault).name}" if state == FAULT else "") + (f": {why}" if why else ""))
            self.state = state

    def _trip(self, now: float, fault, why: str) -> None:
        if self.state in (FAULT, STOPPED):
            return
        self.ramp_from = self.torque
        self.ramp_t0 = now
        self._set_state(now, FAULT, fault, why)

    def request_stop(self) -> None:
        """SIGINT/SIGTERM: the same safe stop as a fault, with fault code NONE."""
        self.stop_requested = True

    def rearm(self, now: float) -> None:
        """Operator re-arm after STOPPED: back to WAIT_ESTIMATE, the law reset."""
        if self.state == STOPPED and not self.estop:
            self.fault = FaultCode.NONE
            self.ctrl.reset()
            self.est = None
            self.assembler.reset()
            self._set_state(now, WAIT_ESTIMATE, why="re-armed")

    @property
    def stopped(self) -> bool:
        return self.state == STOPPED

    # -- receive
    def receive(self, msg: can.Message, now: float):
        """Validate and route one frame; returns the Sync tick for a Sync frame, else None."""
        cid = msg.arbitration_id
        if self.echo is not None and self.echo.is_echo(cid, msg.data):
            return None
        rec = self.rec
        t_ns = int(now * NS)
        if msg.is_error_frame:
            self.error_frames += 1
            if self.state == RUNNING:
                self._trip(now, FaultCode.BUS_ERROR, f"error frame on the bus (id 0x{cid:X})")
            return None
        if rec is not None:
            rec.put(self.ch_rx, t_ns, (now, cid, msg.is_extended_id, bytes(msg.data)))
        r = self.validator.check_message(msg)
        if r is None:
            if rec is not None:
                rec.put(self.ch_rej, t_ns, (now, cid, msg.is_extended_id, bytes(msg.data), self.validator.last_reason))
            if cid in self.est_ids:
                w = self.invalid_window
                w.append(now)
                while w and w[0] < now - 1.0:
                    w.pop(0)
                if len(w) > self.rt.invalid_limit and self.state == RUNNING:
                    self._trip(now, FaultCode.ESTIMATE_INVALID, f"{len(w)} invalid estimate frames within 1 s")
            return None
        name, values = r
        if cid in self.est_ids:
            e = self.assembler.feed(name, values)
            if e is not None and (self.est is None or self._since(e.time, self.est.time) > 0):
                self.est = e
                self.est_new_tick = self.tick_count
                # the measurement time in the loop's time base (the Time signal wraps)
                self.ctrl.observe(now - self._since(now, e.time), (e.x, e.y, e.theta, e.vx, e.vy, e.w))
        elif cid in self.raw_ids:
            if self.raw:
                self._raw_frame(self.raw_ids[cid], values, now)
        elif cid == self.sync_id:
            self.last_sync_tick = values[0]
            return values[0]
        elif cid == self.estop_id:
            self.estop = True
            self._trip(now, FaultCode.ESTOP, "emergency stop frame received")
        elif cid == self.drive_id and self.state == RUNNING:
            d = DriveStatus(*values)
            if d.estop_latched:
                self.estop = True
                self._trip(now, FaultCode.ESTOP, "drives report a latched emergency stop")
            elif d.watchdog:
                self._trip(now, FaultCode.DRIVE_WATCHDOG, "drives report their command watchdog tripped")
            elif d.fault:
                self._trip(now, FaultCode.DRIVE_FAULT, f"drives report fault {d.fault}")
        return None

    def receive_failed(self, exc: Exception, now: float) -> None:
        """The bus raised on receive (the slack-time receiver calls this): a bus error."""
        self.recv_failures += 1
        if self.state == RUNNING:
            self._trip(now, FaultCode.BUS_ERROR, f"receive failed: {exc}")

    def _raw_frame(self, name: str, values: tuple, now: float) -> None:
        """Join the frames of one GPS fix (FixSeq) and of one gyro + wheels sample (SensorSeq)."""
        pred = self.ctrl.pred
        if name in ("GpsPosition", "GpsFixInfo"):
            parts = self.gps_parts.setdefault(values[0], {})
            parts[name] = values
            if len(parts) == 2:
                del self.gps_parts[values[0]]
                _, X, Y = parts["GpsPosition"]
                t_fix = parts["GpsFixInfo"][1]
                pred.gps(now - self._since(now, t_fix), X, Y)
            if len(self.gps_parts) > 4:
                self.gps_parts.pop(next(iter(self.gps_parts)))
            return
        parts = self.wheel_parts.setdefault(values[0], {})
        parts[name] = values
        if len(parts) == 3:
            del self.wheel_parts[values[0]]
            gyro = parts["GyroYawRate"][1]
            _, w1, w2 = parts["WheelSpeedsFront"]
            _, w3, w4 = parts["WheelSpeedsRear"]
            left, right = 0.5 * (w1 + w4), 0.5 * (w2 + w3)
            r = self.wheel_r
            pred.raw(now, gyro, r * (left + right) / 2, r * (right - left) / (2 * self.track_t))
            self.est_new_tick = self.tick_count    # a fresh sample: the raw-mode "estimate"
            self.raw_time = now
        if len(self.wheel_parts) > 4:
            self.wheel_parts.pop(next(iter(self.wheel_parts)))

    # -- tick
    def tick(self, now: float, sync_tick: int | None = None) -> None:
        """One control period at time ``now``. Sends the four torque frames and CtrlStatus."""
        rt, st = self.rt, self.state
        if st == INIT:
            self._set_state(now, WAIT_ESTIMATE)
            st = WAIT_ESTIMATE
        est = self.est
        if self.raw:   # freshness of the gyro/wheel samples; the fusion holds the state
            fresh = self.raw_time is not None and self.tick_count - self.est_new_tick <= rt.stale_periods
            self.age = now - self.raw_time if self.raw_time is not None else math.nan
        else:
            fresh = est is not None and self.tick_count - self.est_new_tick <= rt.stale_periods
            self.age = self._since(now, est.time) if est is not None else math.nan
        if self.stop_requested and st in (WAIT_ESTIMATE, RUNNING):
            self._trip(now, FaultCode.NONE, "stop requested (signal)")
            st = self.state
        out = None
        if st == WAIT_ESTIMATE:
            self.torque = ZERO4
            if fresh and self.age <= rt.max_age_s and not self.estop:
                self.t_run0 = now
                self._set_state(now, RUNNING, why=f"estimate age {self.age * 1e3:.1f} ms")
                st = RUNNING
        if st == RUNNING:
            if not fresh:
                self._trip(now, FaultCode.ESTIMATE_TIMEOUT, f"no newer estimate for {self.tick_count - self.est_new_tick} periods")
            elif self.age > rt.max_age_s:
                self._trip(now, FaultCode.ESTIMATE_TIMEOUT, f"estimate {self.age * 1e3:.0f} ms old")
            else:
                t = sync_tick * self.T if sync_tick is not None and self.sync else now - self.t_run0
                out = self.ctrl.command(t, now)
                self._est_tuple = self.ctrl.state()
                self.last_out = out
                self.torque = out.motor_torque
                err = math.hypot(out.e1, out.e2)
                if not err <= rt.max_tracking_error_m:
                    self._trip(now, FaultCode.TRACKING_ERROR, f"tracking error {err:.2f} m")
                ref = out.ref
                if out.singular and math.hypot(ref[2], ref[3]) > rt.singular_speed:
                    if self.singular_since is None:
                        self.singular_since = now
                    elif now - self.singular_since > rt.singular_s:
                        self._trip(now, FaultCode.SINGULARITY,
                                   f"|eta1| = {abs(out.eta1):.2f} m/s below {self.sc.controller.eta1_min} while the reference moves")
                else:
                    self.singular_since = None
        st = self.state
        if st == FAULT:
            if rt.safe_stop == "ramp" and not self.estop and now - self.ramp_t0 < rt.ramp_s:
                k = 1.0 - (now - self.ramp_t0) / rt.ramp_s
                self.torque = tuple(k * v for v in self.ramp_from)
            else:
                self.torque = ZERO4
                self._set_state(now, STOPPED, why="safe stop complete")
        elif st == STOPPED:
            self.torque = ZERO4
        self._send(now, st)
        self.tick_count += 1

    def _send(self, now: float, st) -> None:
        frames = self.tx.tick_frames(self.tick_count if self.last_sync_tick is None else self.last_sync_tick,
                                     self.torque, int(self.state), int(self.fault), self.overruns)
        msgs, echo, send, timeout = self._tx_msgs, self.echo, self.bus.send, self.send_timeout
        n = 0
        try:
            for cid, data in frames:
                if echo is not None:
                    echo.sent(cid, data)
                m = msgs[cid]
                m.data = data
                send(m, timeout=timeout)
                n += 1
        except (can.CanError, OSError) as exc:
            self.send_failures += 1
            if self.state not in (FAULT, STOPPED):
                self._trip(now, FaultCode.BUS_ERROR, f"send failed: {exc}")
        self._sent = frames if n == len(frames) else frames[:n]   # logged by record(), after the tick

    def record(self, now: float, lateness, compute) -> None:
        """Hand this tick's record to the recorder (after the loop measured the compute time)."""
        if self.rec is None:
            return
        t_ns = int(now * NS)
        out = self.last_out if self.state == RUNNING else None
        if out is None:  # the law is not running: zeros and the torque commanded, built by the writer
            out = (now - self.t_run0 if self.t_run0 else 0.0, self.torque)
        # One hand-off for the tick: its parts as they are (the output and the estimate are not
        # changed after the tick; the writer builds the record) and the frames it sent.
        parts = (out, self.tick_count - 1, STATE_NAMES[self.state], lateness, compute, self._est_tuple,
                 self.age, self.ctrl.stabilizer_state(), self.ctrl.observer_state())
        sent = ((now, cid, False, data) for cid, data in self._sent)   # expanded by the writer
        est = self._est_tuple
        if self.tick_count % 20 or est is None or self.state != RUNNING:
            self.rec.put_group(t_ns, ((self.ch_tick, parts), (-1 - self.ch_tx, sent)))
        else:                           # the 3D panel's pose at 1/20 of the rate, in the same hand-off
            pose = (t_ns, est[0], est[1], est[2])
            self.rec.put_group(t_ns, ((self.ch_tick, parts), (-1 - self.ch_tx, sent), (self.ch_pose, pose),
                                      (self.ch_tf, pose)))

    def stats(self) -> dict:
        return {"ticks": self.tick_count, "state": STATE_NAMES[self.state], "fault": FaultCode(self.fault).name,
                "overruns": self.overruns, "rejected": {k: v for k, v in self.validator.rejects.items() if v},
                "accepted": self.validator.accepted, "send_failures": self.send_failures,
                "recv_failures": self.recv_failures,
                "error_frames": self.error_frames, "echoes": self.echo.echoes if self.echo is not None else 0,
                "echoes_dropped_by": None if self.echo is None else "kernel" if self.echo.mark else "python"}
