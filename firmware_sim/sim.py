"""In-process closed loop: the controller and the plant on a simulated clock.

The controller runs at its fixed rate; between ticks the plant integrates with the torques
held, as the drives would. No bus, no sleeping, no wall clock: a 50 s scenario is a loop of
50,000 ticks. The summary measures the true point D against z_d.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from rtctl.model import wheel_odometry
from rtctl.trajectory import make_trajectory
from rtctl.variants import make_controller

from .plant import make_plant
from .sensors import EstimateStream, RawSensors
from .config import SimScenario as Scenario
from .metrics import DIVERGED_M, SideTorqueHighPass, TrackingMetrics  # noqa: F401 (DIVERGED_M, SideTorqueHighPass: re-exported)
from .terrain import make_terrain

# the fields of SimResult.summary(), in order (also the sweep's result columns)
SUMMARY_KEYS = ("scenario", "duration_s", "rate_hz", "settle_s", "rms_error_m", "max_error_m", "final_error_m",
                "peak_motor_torque_nm", "saturation_fraction", "diverged", "ticks", "off_terrain_s",
                "peak_per_motor_nm", "torque_step_rms_nm", "torque_hp_rms_nm")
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
        from .wire import WireModel
    wire_model = WireModel() if wire else None
    T = scenario.controller.period
    n = int(round(scenario.duration_s / T))
    d0 = scenario.controller.d0
    settle = scenario.settle_s
    metrics = TrackingMetrics(T, settle, plant.limit)
    off_terrain = 0
    ts, errs, path = [], [], []
    k = 0
    raw = scenario.controller.input == "raw"
    if raw:
        # the wheels turn at the plant's radius and track; the controller reads them with its model's
        sensors = RawSensors(scenario.sensors, plant.robot.r, plant.robot.t, scenario.sensors.seed)
        r_w, t_w = scenario.robot.r, scenario.robot.t
    else:
        sensors = EstimateStream(scenario.sensors.estimates, scenario.events, scenario.sensors.seed, T)
    zero = [0.0, 0.0, 0.0, 0.0]
    for k in range(n):
        t = k * T
        x = plant.full_state()
        if raw:
            fix, gyro, (wl, wr) = sensors.update(t, x)
            if fix is not None:
                ctrl.pred.gps(fix[0], fix[1], fix[2])
            ctrl.pred.raw(t, gyro, *wheel_odometry(wl, wr, r_w, t_w))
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
        mt = out.motor_torque if out is not None else zero
        applied = wire_model.torques(k, mt) if wire_model else mt    # what the drives apply
        if not metrics.add(t, math.hypot(ref[0] - zx, ref[1] - zy), applied):
            break
        if recorder is not None and out is not None:
            recorder.tick(t, k, out, est, x, ctrl.stabilizer_state(), plant, ctrl.observer_state())
        if keep_path:
            ts.append(t)
            errs.append(metrics.e_last)
            path.append((zx, zy))
        plant.step(applied, T)
        off_terrain += not plant.on_terrain
    ticks = k + 1 if n else 0
    return SimResult(
        scenario=scenario.name, duration_s=scenario.duration_s, rate_hz=scenario.controller.rate_hz,
        settle_s=settle, ticks=ticks, off_terrain_s=off_terrain * T, t=ts, error=errs, path=path,
        **metrics.summary())
