"""In-process closed loop: the controller and the plant on a simulated clock.

The controller runs at its fixed rate; between ticks the plant integrates with the torques
held, as the drives would. No bus, no sleeping, no wall clock: a 50 s scenario is a loop of
50,000 ticks. The summary measures the true point D against z_d.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_sim.plant import make_plant
from firmware_sim.sensors import EstimateStream, RawSensors

from .config import Scenario
from .variants import make_controller
from .terrain import make_terrain
from .trajectory import make_trajectory

# the fields of SimResult.summary(), in order (also the sweep's result columns)
SUMMARY_KEYS = ("scenario", "duration_s", "rate_hz", "settle_s", "rms_error_m", "max_error_m", "final_error_m",
                "peak_motor_torque_nm", "saturation_fraction", "diverged", "ticks", "off_terrain_s",
                "peak_per_motor_nm", "torque_step_rms_nm", "torque_hp_rms_nm")
DIVERGED_M = 5.0  # a D error beyond this ends the run as diverged
TORQUE_HP_HZ = 0.5  # torque_hp_rms_nm: the corner of its high-pass (slow reversals count, a steady torque not)


class SideTorqueHighPass:
    """torque_hp_rms_nm: each side torque through a first-order high-pass at ``fc`` Hz
    (y = a (y + x - x_prev), a = tau / (tau + T)), the RMS of its output over the ticks from
    ``settle_s``, the mean over the two sides. Started on the first tick's torque, so a constant
    torque reads 0 and the zero-torque wait before the first estimate has decayed (tau = 0.32 s)
    by settle_s. Sees what the tick-to-tick step misses: a +-70 N m swing at 1.5 Hz reads
    70 / sqrt(2) * 1.5 / hypot(1.5, 0.5) = 47 N m, its steps at 500 Hz ~ 1 N m."""

    __slots__ = ("a", "settle", "x0", "x1", "y0", "y1", "sq0", "sq1", "n")

    def __init__(self, period: float, settle_s: float, fc: float = TORQUE_HP_HZ):
        tau = 1.0 / (2.0 * math.pi * fc)
        self.a, self.settle = tau / (tau + period), settle_s - 1e-12
        self.x0 = self.x1 = None
        self.y0 = self.y1 = self.sq0 = self.sq1 = 0.0
        self.n = 0

    def update(self, t: float, left: float, right: float) -> None:
        if self.x0 is not None:
            a = self.a
            self.y0 = a * (self.y0 + left - self.x0)
            self.y1 = a * (self.y1 + right - self.x1)
        self.x0, self.x1 = left, right
        if t >= self.settle:
            self.sq0 += self.y0 * self.y0
            self.sq1 += self.y1 * self.y1
            self.n += 1

    def value(self) -> float:
        if not self.n:
            return math.nan
        return 0.5 * (math.sqrt(self.sq0 / self.n) + math.sqrt(self.sq1 / self.n))


@dataclass
class SimResult:
    scenario: str
    duration_s: float
    rate_hz: float
    settle_s: float
    rms_error_m: float
    max_error_m: float
    final_error_m: float
    peak_motor_torque_nm: float
    saturation_fraction: float
    diverged: bool
    ticks: int
    off_terrain_s: float
    # per tick, for tests and plots: time, D error norm, true D path
    t: list = field(default_factory=list, repr=False)
    error: list = field(default_factory=list, repr=False)
    path: list = field(default_factory=list, repr=False)
    peak_per_motor_nm: list = field(default_factory=list)
    # chatter measure: RMS of the tick-to-tick change of a motor torque after settle_s (N m)
    torque_step_rms_nm: float = math.nan
    # slow reversals: RMS of each side torque above TORQUE_HP_HZ after settle_s, mean of the two (N m)
    torque_hp_rms_nm: float = math.nan

    def summary(self) -> dict:
        return {k: getattr(self, k) for k in SUMMARY_KEYS}


def build(scenario: Scenario):
    """The three parts of a closed loop, from a checked scenario."""
    traj = make_trajectory(scenario.trajectory)
    terrain = make_terrain(scenario.terrain)
    plant = make_plant(scenario, terrain)
    ctrl = make_controller(scenario, plant.full_state())
    return ctrl, plant, traj, terrain


def simulate(scenario: Scenario, recorder=None, keep_path: bool = False, wire: bool = False) -> SimResult:
    """Run the closed loop. ``wire``: pass estimates and torques through the CAN codec, as a
    lock-step run over the bus does (quantization, heading wrap)."""
    ctrl, plant, traj, terrain = build(scenario)
    if wire:
        from .can.wire import WireModel
    wire_model = WireModel() if wire else None
    T = scenario.controller.period
    n = int(round(scenario.duration_s / T))
    d0 = scenario.controller.d0
    settle = scenario.settle_s
    sq_sum, n_settled, e_max, sat = 0.0, 0, 0.0, 0
    peak = [0.0, 0.0, 0.0, 0.0]
    off_terrain = 0
    diverged = False
    ts, errs, path = [], [], []
    e = 0.0
    k = 0
    raw = scenario.sensors.mode == "raw"
    if raw:
        # the wheels turn at the plant's radius and track; the controller reads them with its model's
        sensors = RawSensors(scenario.sensors, plant.robot.r, plant.robot.t, scenario.sensors.seed)
        r_w, t_w = scenario.robot.r, scenario.robot.t
    else:
        sensors = EstimateStream(scenario.sensors.estimates, scenario.events, scenario.sensors.seed, T)
    prev_torque = None
    zero = [0.0, 0.0, 0.0, 0.0]
    chatter_sq, chatter_n = 0.0, 0
    hp = SideTorqueHighPass(T, settle)
    for k in range(n):
        t = k * T
        x = plant.full_state()
        if raw:
            fix, gyro, (wl, wr) = sensors.update(t, x)
            if fix is not None:
                ctrl.pred.gps(fix[0], fix[1], fix[2])
            ctrl.pred.raw(t, gyro, r_w * (wl + wr) / 2, r_w * (wr - wl) / (2 * t_w))
        else:
            m = sensors.update(t, x)
            if m is not None:
                ctrl.observe(*(wire_model.estimate(*m) if wire_model else m))
        # Until the first estimate arrives the controller commands zero torque (WAIT_ESTIMATE,
        # as rtctl run does): with a delayed estimator the robot coasts for the delay.
        est = ctrl.state()
        out = ctrl.command(t, t) if est is not None else None
        zx, zy = plant.point_d(d0)
        ref = out.ref if out is not None else traj.sample(t)
        e = math.hypot(ref[0] - zx, ref[1] - zy)
        if not e < DIVERGED_M:  # also catches NaN
            diverged = True
            break
        if t >= settle - 1e-12:
            sq_sum += e * e
            n_settled += 1
            if e > e_max:
                e_max = e
        mt = out.motor_torque if out is not None else zero
        if not (math.isfinite(mt[0]) and math.isfinite(mt[1])):
            diverged = True
            break
        for i in range(4):
            a = abs(mt[i])
            if a > peak[i]:
                peak[i] = a
        sat += out is not None and out.saturated
        if t >= settle - 1e-12 and prev_torque is not None:
            for i in (0, 1):  # motors 1 and 2 carry the two side torques
                d = mt[i] - prev_torque[i]
                chatter_sq += d * d
            chatter_n += 2
        prev_torque = (mt[0], mt[1])
        hp.update(t, mt[0], mt[1])
        if recorder is not None and out is not None:
            recorder.tick(t, k, out, est, x, ctrl.stabilizer_state(), plant, ctrl.observer_state())
        if keep_path:
            ts.append(t)
            errs.append(e)
            path.append((zx, zy))
        plant.step(wire_model.torques(k, mt) if wire_model else mt, T)
        off_terrain += not plant.on_terrain
    ticks = k + 1 if n else 0
    rms = math.sqrt(sq_sum / n_settled) if n_settled else math.nan
    return SimResult(
        scenario=scenario.name, duration_s=scenario.duration_s, rate_hz=scenario.controller.rate_hz,
        settle_s=settle, rms_error_m=rms if not diverged else math.inf,
        max_error_m=e_max if not diverged else math.inf, final_error_m=e if not diverged else math.inf,
        peak_motor_torque_nm=max(peak), saturation_fraction=sat / max(ticks, 1), diverged=diverged,
        ticks=ticks, off_terrain_s=off_terrain * T, t=ts, error=errs, path=path, peak_per_motor_nm=peak,
        torque_step_rms_nm=math.sqrt(chatter_sq / chatter_n) if chatter_n else math.nan,
        torque_hp_rms_nm=hp.value())
