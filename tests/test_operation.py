"""Operating the robot (issue 14): the timeline and anchor of rtctl.operation, the operator's
commands through the state machine, and a whole session -- arm, start, hold, resume, a fault,
reset, start again from where the robot stands -- of the real node against the plant, frames on a
virtual bus, on the simulated clock of the ticks."""
import itertools
import math

import can
import pytest

from rtctl.can.codec import Codec, ControllerState, CtrlStatus, Estimate, FaultCode, OperatorCommand, Transmitter
from rtctl.config import Trajectory
from rtctl.node import ControllerNode
from rtctl.operation import OperatedTrajectory, Timeline, ramp_time
from rtctl.trajectory import make_trajectory
from firmware_sim.config import load_scenario
from firmware_sim.plant import make_plant
from firmware_sim.terrain import make_terrain

from conftest import SCENARIOS

CODEC = Codec.from_dbc()
_chan = itertools.count()


# ------------------------------------------------------------------------------ the timeline

def test_a_ramp_moves_the_rate_smoothly_and_covers_half_its_time():
    tl = Timeline(1.0)
    tl.ramp(2.0, 0.0, 1.6)
    dt = 1e-4
    prev = None
    for k in range(int(5.0 / dt)):
        t = k * dt
        tau, s, sd, sdd = tl.at(t)
        assert 0.0 <= s <= 1.0
        if prev is not None:      # tau' = s, s' = sd (finite differences), no jumps
            assert (tau - prev[0]) / dt == pytest.approx(0.5 * (s + prev[1]), abs=1e-6)
            assert (s - prev[1]) / dt == pytest.approx(0.5 * (sd + prev[2]), abs=2e-3)
        prev = (tau, s, sd)
    assert tl.at(2.0)[0] == pytest.approx(2.0) and tl.at(10.0)[0] == pytest.approx(2.0 + 0.8)   # T / 2
    assert tl.at(2.0)[2] == 0.0 and tl.at(3.6)[2] == pytest.approx(0.0, abs=1e-12)            # smooth ends
    assert tl.settled(3.6) and not tl.settled(3.5)


def test_the_chain_rule_through_a_hold_matches_finite_differences():
    """Velocity, acceleration and jerk of the operated reference (a figure eight turned and moved,
    held in mid-course) are the derivatives of its position: the law's feed-forward is right."""
    base = make_trajectory(Trajectory(kind="figure8", center=(1.0, 2.0), size=(3.0, 2.0), period=20.0))
    ot = OperatedTrajectory(base)
    ot.anchor(5.0, -3.0, 0.7, 0.18)
    ot.ramp(0.0, 1.0, 0.0)
    ot.ramp(4.0, 0.0, 2.0)
    h = 1e-4
    for t in (3.0, 4.3, 5.0, 5.7, 7.0):
        r = ot.sample(t)
        p = [ot.sample(t + k * h) for k in (-2, -1, 0, 1, 2)]
        for i in (0, 1):
            x = [q[i] for q in p]
            assert r[2 + i] == pytest.approx((x[3] - x[1]) / (2 * h), abs=1e-6)
            assert r[4 + i] == pytest.approx((x[3] - 2 * x[2] + x[1]) / h ** 2, abs=1e-3)
            v = [q[2 + i] for q in p]
            assert r[6 + i] == pytest.approx((v[3] - 2 * v[2] + v[1]) / h ** 2, abs=2e-3)
    assert ot.speed(7.0) == pytest.approx(0.0, abs=1e-12)      # held: at rest on the path


def test_anchoring_puts_the_start_at_point_d_heading_along_the_robot():
    base = make_trajectory(Trajectory(kind="circle", center=(0.0, 0.0), radius=4.0, speed=1.0, phase=0.0))
    ot = OperatedTrajectory(base)
    X, Y, th, d0 = 10.0, -5.0, 2.0, 0.18
    ot.anchor(X, Y, th, d0)
    r = ot.sample(0.0)
    assert r[0] == pytest.approx(X + d0 * math.cos(th)) and r[1] == pytest.approx(Y + d0 * math.sin(th))
    assert math.atan2(r[3], r[2]) == pytest.approx(th)
    # the shape is the same: a circle of radius 4 through the start
    pts = [ot.sample(t)[:2] for t in (0.0, 3.0, 7.0, 11.0)]
    cx = X + d0 * math.cos(th) - 4.0 * math.sin(th) * 1.0    # centre to the left of the start heading
    cy = Y + d0 * math.sin(th) + 4.0 * math.cos(th) * 1.0
    for x, y in pts:
        assert math.hypot(x - cx, y - cy) == pytest.approx(4.0, abs=1e-9)


def test_ramp_time_bounds_the_reference_acceleration():
    assert ramp_time(0.0, 0.5, 0.5) == 0.5
    assert ramp_time(2.0, 0.5, 0.5) == pytest.approx(7.5)


# ------------------------------------------------------------------------- a whole session

def rms(errors):
    """RMS of D's tracking error over the ticks that ran the law."""
    e = [x for x in errors if x == x]
    return math.sqrt(sum(x * x for x in e) / len(e))


class Session:
    """The real ControllerNode and the full plant, joined by the DBC's frames on a virtual bus,
    ticked at k * T; ``command`` sends an OperatorCmd as `rtctl op` does."""

    def __init__(self, scenario="circle.yaml", *overrides):
        self.sc = load_scenario(SCENARIOS / scenario, ["runtime.start=operator", "trajectory.anchor=start_pose",
                                                       "runtime.safe_stop=ramp",
                                                       "controller.variant=enhanced", *overrides])
        ch = f"test-op-{next(_chan)}"
        self.peer = can.Bus(interface="virtual", channel=ch, ignore_config=True)
        self.bus = can.Bus(interface="virtual", channel=ch, ignore_config=True)
        self.node = ControllerNode(self.sc, CODEC, self.bus, tick_base=123_456)
        self.plant = make_plant(self.sc, make_terrain(self.sc.terrain))
        self.tx = Transmitter(CODEC)
        self.T = self.sc.controller.period
        self.k = self.seq = 0
        self.states, self.torques, self.ticks, self.errors = [], [], [], []
        self.estimates = True

    def send(self, frames):
        for cid, data in frames:
            self.peer.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))

    def command(self, cmd, trajectory=0):
        self.send([self.tx.frame("OperatorCmd", (int(cmd), trajectory))])

    def tick(self):
        now = self.k * self.T
        if self.estimates:
            self.seq += 1
            self.send(self.tx.estimate_frames(Estimate(self.seq, now, *self.plant.full_state()[:6])))
        msg = self.bus.recv(0.0)
        while msg is not None:
            self.node.receive(msg, now)
            msg = self.bus.recv(0.0)
        self.node.tick(now)
        torque, enable, status = [0.0] * 4, None, None
        msg = self.peer.recv(0.0)
        while msg is not None:
            name, _, values = CODEC.decode(msg.arbitration_id, msg.data)
            if name.startswith("TorqueCmd"):
                i = int(name[-1]) - 1
                enable, torque[i] = values[0], values[2] if values[0] else 0.0
                self.ticks.append(values[1])
            elif name == "CtrlStatus":
                status = CtrlStatus(*values)
            msg = self.peer.recv(0.0)
        self.plant.step(torque, self.T)
        self.states.append(ControllerState(status.state))
        self.torques.append(tuple(torque))
        out = self.node.last_out
        self.errors.append(math.hypot(out.e1, out.e2) if out is not None and self.states[-1] in
                           (ControllerState.RUNNING, ControllerState.HOLDING) else math.nan)
        self.k += 1
        return self.states[-1], enable

    def run(self, seconds):
        for _ in range(int(round(seconds / self.T))):
            self.tick()

    def max_step(self, since, until=None):
        """The largest tick-to-tick change of a motor torque in ticks [since, until) (N m)."""
        tq = self.torques[since:until]
        return max(max(abs(a - b) for a, b in zip(p, q)) for p, q in zip(tq, tq[1:]))


def test_a_session_under_the_operator_arm_start_hold_resume_fault_reset_start():
    s = Session()
    pose0 = s.plant.full_state()[:3]
    # comes up DISARMED, the drives not enabled, nothing moves
    for _ in range(50):
        state, enable = s.tick()
    assert state == ControllerState.DISARMED and enable == 0
    s.command(OperatorCommand.START)          # START before ARM: nothing
    s.run(0.1)
    assert s.states[-1] == ControllerState.DISARMED
    s.command(OperatorCommand.ARM)
    s.run(0.1)
    assert s.states[-1] == ControllerState.ARMED and s.plant.full_state()[:3] == pose0
    s.command(OperatorCommand.START)
    k_start = s.k
    s.run(8.0)
    assert s.states[-1] == ControllerState.RUNNING
    assert rms(s.errors[k_start + int(3.0 / s.T):]) < 0.04     # from rest at its own pose
    # HOLD: a controlled stop on the path, then holding position for 2 s
    s.command(OperatorCommand.HOLD)
    k_hold = s.k
    s.run(0.1)
    assert s.states[-1] == ControllerState.HOLDING
    s.run(6.0)
    x_held = s.plant.full_state()[:2]
    s.run(2.0)
    assert math.dist(s.plant.full_state()[:2], x_held) < 0.02 and abs(s.plant.full_state()[3]) < 0.02
    s.command(OperatorCommand.RESUME)
    s.run(6.0)
    assert s.states[-1] == ControllerState.RUNNING
    assert rms(s.errors[-int(3.0 / s.T):]) < 0.05      # measured 4.4 cm (2.1 after START)
    # a fault: the estimates stop
    s.estimates = False
    s.run(1.0)
    assert s.states[-1] == ControllerState.STOPPED and s.node.fault == FaultCode.ESTIMATE_TIMEOUT
    s.estimates = True
    s.run(0.5)
    s.command(OperatorCommand.RESET)
    s.run(0.1)
    assert s.states[-1] == ControllerState.DISARMED and s.node.fault == FaultCode.NONE
    s.command(OperatorCommand.ARM)
    s.run(0.5)
    pose = s.plant.full_state()[:3]
    s.command(OperatorCommand.START)
    k2 = s.k
    s.run(0.02)
    r = s.node.traj.sample(0.0)             # the new run begins where the robot stands
    assert r[0] == pytest.approx(pose[0] + s.sc.controller.d0 * math.cos(pose[2]), abs=0.01)
    assert r[1] == pytest.approx(pose[1] + s.sc.controller.d0 * math.sin(pose[2]), abs=0.01)
    s.run(8.0)
    assert rms(s.errors[k2 + int(3.0 / s.T):]) < 0.04
    # no torque step at a transition (each state change, and the hold's switch to its stand-still
    # law 2-3 s into HOLD): at most 3 N m a tick around each (measured: 2.1 at most, the last
    # ticks of the law on a stale estimate before its fault; the safe stop ramps 0.5 N m a tick)
    changes = [i for i in range(k_start, len(s.states)) if s.states[i] != s.states[i - 1]] + [k_hold + int(2.5 / s.T)]
    for i in changes:
        assert s.max_step(i - 50, i + 300) <= 3.0, (i * s.T, s.max_step(i - 50, i + 300))
    # the Ticks went on from the node's base, newer every tick
    assert s.ticks[0] >= 123_456 and all(b > a for a, b in zip(s.ticks[::4], s.ticks[4::4]))


def test_the_end_of_the_trajectory_is_a_hold_at_its_last_point():
    """A spline from rest (it has an end): the robot stops at its last point and holds it."""
    s = Session("spline-from-rest.yaml")
    s.command(OperatorCommand.ARM)
    s.run(0.1)
    s.command(OperatorCommand.START)
    t_end = s.node.traj.t_end
    s.run(t_end + 3.0)
    assert s.states[-1] == ControllerState.HOLDING and s.node.finished
    last = s.node.traj.sample(1e9)[:2]
    zx, zy = s.plant.point_d(s.sc.controller.d0)
    assert math.hypot(zx - last[0], zy - last[1]) < 0.05
    assert s.node.traj.speed(1e9) == 0.0


def test_a_run_with_a_duration_ends_held_and_auto_start_is_unchanged():
    """--duration (the node's duration_s): held at its end, finished. Without it, start: auto
    runs as before (WAIT_ESTIMATE, then RUNNING, the trajectory as written)."""
    sc = load_scenario(SCENARIOS / "circle.yaml")
    ch = f"test-op-{next(_chan)}"
    bus = can.Bus(interface="virtual", channel=ch, ignore_config=True)
    node = ControllerNode(sc, CODEC, bus)
    assert node.traj.plain and not node.operated
    bus.shutdown()
    s = Session("circle.yaml", "runtime.start=auto")
    s.node = ControllerNode(s.sc, CODEC, s.bus, duration_s=4.0)
    s.run(6.0)
    assert s.node.finished and s.states[-1] == ControllerState.HOLDING
    assert abs(s.plant.full_state()[3]) < 0.05


def test_start_refused_without_a_fresh_estimate_and_commands_are_idempotent():
    s = Session()
    s.estimates = False
    s.command(OperatorCommand.ARM)
    s.run(0.1)
    s.command(OperatorCommand.ARM)          # a repeat (rtctl op repeats until it sees the state)
    s.run(0.1)
    assert s.states[-1] == ControllerState.ARMED
    s.command(OperatorCommand.START)
    s.run(0.1)
    assert s.states[-1] == ControllerState.ARMED     # refused: no estimate
    s.estimates = True
    s.run(0.1)
    s.command(OperatorCommand.START, trajectory=7)   # no such trajectory
    s.run(0.1)
    assert s.states[-1] == ControllerState.ARMED
    s.command(OperatorCommand.START)
    s.run(0.1)
    s.command(OperatorCommand.START)                 # a repeat while running: nothing restarts
    s.run(0.1)
    assert s.states[-1] == ControllerState.RUNNING and s.node.sup.t_run0 == pytest.approx(0.5, abs=0.01)
    s.command(OperatorCommand.ABORT)
    s.run(1.0)
    assert s.states[-1] == ControllerState.STOPPED and s.node.fault == FaultCode.NONE
