"""The controller's state machine as a pure core: state, fault, torque and events out.

No I/O, no clock, no logging: every input carries its time ``now`` (seconds, the loop's), and
what happened goes out as ``events`` (``(now, level, text)``, drained by the node into its
flight record). The node (:class:`rtctl.node.ControllerNode`) turns frames into the inputs
below and the outputs into frames.

- INIT: built, nothing sent yet; the first step moves to WAIT_ESTIMATE.
- WAIT_ESTIMATE: zero torque (the drives' watchdog sees a live controller) until a fresh
  estimate; then RUNNING, and the trajectory's clock starts (``t_run0``).
- RUNNING: the control law. Faults: a stale estimate (no newer one for ``runtime.stale_periods``
  steps, or one older than ``max_age_s``), invalid estimate frames beyond ``invalid_limit`` per
  second, a bus error (a send or a receive fails, error frames), a tracking error beyond
  ``max_tracking_error_m``, the eta1 singularity while the reference moves faster than
  ``singular_speed`` for longer than ``singular_s``, an emergency stop frame, the drives
  reporting their watchdog tripped, a fault or a latched e-stop (DriveStatus).
- FAULT: a safe stop, zero torque at once or a linear ramp to zero over ``ramp_s``; then
- STOPPED: zero torque until :meth:`rearm` (the CLI maps SIGUSR1 to it; RESET does the same).

Under an operator (``runtime.start: operator``, the robot's way) the controller comes up
DISARMED (zero torque, drives not enabled) and moves nothing until ARM (ARMED: drives enabled,
zero torque) and START (RUNNING, from the pose it is in); HOLD: HOLDING, the law on a reference
brought to rest on the path; RESUME: RUNNING again; ABORT: the safe stop; RESET: STOPPED ->
DISARMED. With ``start: auto`` the operator's commands work the same, but the run starts by
itself at the first fresh estimate (WAIT_ESTIMATE), as in simulation and HIL.

A stop request (SIGINT/SIGTERM) takes the same safe stop, with fault code NONE. So does the end
of the scenario (estimates ending once its duration is over: the simulator has finished).
"""
from __future__ import annotations

import math
from typing import Callable

from .can.codec import ControllerState, DriveStatus, FaultCode, OperatorCommand

INIT, WAIT_ESTIMATE, RUNNING, FAULT, STOPPED = (ControllerState.INIT, ControllerState.WAIT_ESTIMATE,
                                                ControllerState.RUNNING, ControllerState.FAULT, ControllerState.STOPPED)
DISARMED, ARMED, HOLDING = ControllerState.DISARMED, ControllerState.ARMED, ControllerState.HOLDING
MOVING = (RUNNING, HOLDING)          # the law runs
STATE_NAMES = {s: s.name for s in ControllerState}
ZERO4 = (0.0, 0.0, 0.0, 0.0)


class Supervisor:
    """``step`` once per control period; the ``on_*`` inputs as frames and failures come in."""

    def __init__(self, runtime, eta1_min: float, scenario_end_s: float = math.inf):
        self.rt, self.eta1_min = runtime, eta1_min
        self.operator = runtime.start == "operator"
        self.scenario_end_s = scenario_end_s    # run time after which estimates may end the run
        self.ended = False              # stopped by the end of the scenario, not a fault
        self.state = INIT
        self.fault = FaultCode.NONE
        self.torque = ZERO4
        self.estop = False              # latched by an EStop frame or the drives' report
        self.stop_requested = False
        self.t_run0: float | None = None   # when RUNNING began: the trajectory's time 0 (None: not yet)
        self.singular_since: float | None = None
        self.ramp_from, self.ramp_t0 = ZERO4, 0.0
        self.invalid_window: list[float] = []   # times of rejected estimate frames (last second)
        self.finished_hold = False      # HOLDING at the end of the trajectory: START runs anew
        self.events: list[tuple[float, str, str]] = []

    # -- transitions
    def _set_state(self, now: float, state, fault=None, why: str = "") -> None:
        if fault is not None:
            self.fault = fault
        if state != self.state:
            self.events.append((now, "ERROR" if state == FAULT else "INFO",
                                f"state {STATE_NAMES[self.state]} -> {STATE_NAMES[state]}"
                                + (f" fault {FaultCode(self.fault).name}" if state == FAULT else "")
                                + (f": {why}" if why else "")))
            self.state = state

    def trip(self, now: float, fault, why: str) -> None:
        """A safe stop with ``fault`` (a no-op once stopping or stopped)."""
        if self.state in (FAULT, STOPPED):
            return
        self.ramp_from = self.torque
        self.ramp_t0 = now
        self._set_state(now, FAULT, fault, why)

    # -- inputs
    def on_bus_error(self, now: float, why: str, running_only: bool = True) -> None:
        """An error frame or a failed receive (only while the law runs), or a failed send (any time)."""
        if not running_only or self.state in MOVING:
            self.trip(now, FaultCode.BUS_ERROR, why)

    def on_invalid_estimate(self, now: float) -> None:
        """A rejected estimate frame: beyond ``invalid_limit`` within a second, a fault."""
        w = self.invalid_window
        w.append(now)
        while w and w[0] < now - 1.0:
            w.pop(0)
        if len(w) > self.rt.invalid_limit and self.state in MOVING:
            self.trip(now, FaultCode.ESTIMATE_INVALID, f"{len(w)} invalid estimate frames within 1 s")

    def on_estop(self, now: float) -> None:
        self.estop = True
        self.trip(now, FaultCode.ESTOP, "emergency stop frame received")

    def on_drive_status(self, now: float, d: DriveStatus) -> None:
        if self.state not in MOVING:
            return
        if d.estop_latched:
            self.estop = True
            self.trip(now, FaultCode.ESTOP, "drives report a latched emergency stop")
        elif d.watchdog:
            self.trip(now, FaultCode.DRIVE_WATCHDOG, "drives report their command watchdog tripped")
        elif d.fault:
            self.trip(now, FaultCode.DRIVE_FAULT, f"drives report fault {d.fault}")

    def request_stop(self) -> None:
        self.stop_requested = True

    def rearm(self, now: float) -> bool:
        """STOPPED (and no e-stop latched) -> WAIT_ESTIMATE (DISARMED under an operator); True
        if it did (the node resets the law and its estimate then)."""
        if self.state == STOPPED and not self.estop:
            self.fault = FaultCode.NONE
            self.ended = False
            self._set_state(now, DISARMED if self.operator else WAIT_ESTIMATE, why="re-armed")
            return True
        return False

    def on_command(self, now: float, cmd: int, fresh: bool, age: float) -> str | None:
        """An operator command; returns what the node is to do ("start", "hold", "resume",
        "rearm") or None. Each command is idempotent: a repeat in its target state does nothing."""
        if self.state == INIT:          # a command before the first period: from where that leads
            self._set_state(now, DISARMED if self.operator else WAIT_ESTIMATE)
        st = self.state
        if cmd == OperatorCommand.ARM and st == DISARMED:
            self._set_state(now, ARMED, why="ARM")
        elif cmd == OperatorCommand.START and (st == ARMED or st == HOLDING and self.finished_hold):
            if self.estop or not fresh or not age <= self.rt.max_age_s:
                why = "e-stop latched" if self.estop else "no fresh estimate" if not fresh else f"estimate {age * 1e3:.0f} ms old"
                self.events.append((now, "WARNING", f"START refused: {why}"))
                return None
            self.t_run0 = now
            self.finished_hold = False
            self._set_state(now, RUNNING, why="START")
            return "start"
        elif cmd == OperatorCommand.HOLD and st == RUNNING:
            self._set_state(now, HOLDING, why="HOLD")
            return "hold"
        elif cmd == OperatorCommand.RESUME and st == HOLDING and not self.finished_hold:
            self._set_state(now, RUNNING, why="RESUME")
            return "resume"
        elif cmd == OperatorCommand.ABORT and st in (ARMED, WAIT_ESTIMATE, RUNNING, HOLDING):
            self.trip(now, FaultCode.NONE, "ABORT from the operator")
        elif cmd == OperatorCommand.RESET and self.rearm(now):
            return "rearm"
        return None

    def hold_at_end(self, now: float, why: str) -> None:
        """The trajectory (or the run's duration) is over: hold at its last point."""
        if self.state == RUNNING:
            self._set_state(now, HOLDING, why=why)
        self.finished_hold = True

    @property
    def enable(self) -> bool:
        """Whether the drives are to apply torque (not before ARM under an operator)."""
        return self.state not in (INIT, DISARMED)

    # -- the period
    def step(self, now: float, fresh: bool, age: float, stale_for: int, law: Callable):
        """One control period at ``now``: ``fresh`` (a newer estimate within ``stale_periods``),
        its ``age`` (s) and ``stale_for`` (periods since it came, for the fault's text).
        ``law(now, t)`` is called once in a RUNNING period with the trajectory's time t and
        returns the controller's output (``motor_torque``, ``e1``, ``e2``, ``singular``,
        ``ref``, ``eta1``). Returns that output or None; ``torque`` is what to command."""
        rt, st = self.rt, self.state
        if st == INIT:
            st = DISARMED if self.operator else WAIT_ESTIMATE
            self._set_state(now, st, why="waiting for ARM and START" if self.operator else "")
        if self.stop_requested and st in (ARMED, WAIT_ESTIMATE, RUNNING, HOLDING):
            self.trip(now, FaultCode.NONE, "stop requested (signal)")
            st = self.state
        out = None
        if st in (DISARMED, ARMED):
            self.torque = ZERO4
        if st == WAIT_ESTIMATE:
            self.torque = ZERO4
            if fresh and age <= rt.max_age_s and not self.estop:
                self.t_run0 = now
                self._set_state(now, RUNNING, why=f"estimate age {age * 1e3:.1f} ms")
                st = RUNNING
        if st in MOVING:
            if not fresh and now - self.t_run0 >= self.scenario_end_s:
                self.ended = True
                self.trip(now, FaultCode.NONE, f"end of the scenario: no estimates after its {self.scenario_end_s:g} s")
            elif not fresh:
                self.trip(now, FaultCode.ESTIMATE_TIMEOUT, f"no newer estimate for {stale_for} periods")
            elif age > rt.max_age_s:
                self.trip(now, FaultCode.ESTIMATE_TIMEOUT, f"estimate {age * 1e3:.0f} ms old")
            else:
                out = law(now, now - self.t_run0)
                self.torque = out.motor_torque
                err = math.hypot(out.e1, out.e2)
                if not err <= rt.max_tracking_error_m:
                    self.trip(now, FaultCode.TRACKING_ERROR, f"tracking error {err:.2f} m")
                ref = out.ref
                if out.singular and math.hypot(ref[2], ref[3]) > rt.singular_speed:
                    if self.singular_since is None:
                        self.singular_since = now
                    elif now - self.singular_since > rt.singular_s:
                        self.trip(now, FaultCode.SINGULARITY,
                                  f"|eta1| = {abs(out.eta1):.2f} m/s below {self.eta1_min} while the reference moves")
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
        return out
