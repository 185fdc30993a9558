"""In-process closed loop: the controller and the plant on a simulated clock.

The controller runs at its fixed rate; between ticks the plant integrates with the torques
held, as the drives would. No bus, no sleeping, no wall clock: a 50 s scenario is a loop of
50,000 ticks. The summary measures the true point D against z_d.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from firmware_sim.plant import make_plant
from firmware_sim.sensors import EstimateStream

from .config import Scenario
from .controller import TrackingController
from .terrain import make_terrain
from .trajectory import make_trajectory

DIVERGED_M = 5.0  # a D error beyond this ends the run as diverged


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

    def summary(self) -> dict:
        keys = ("scenario", "duration_s", "rate_hz", "settle_s", "rms_error_m", "max_error_m", "final_error_m",
                "peak_motor_torque_nm", "saturation_fraction", "diverged", "ticks", "off_terrain_s", "peak_per_motor_nm")
        return {k: getattr(self, k) for k in keys}


def build(scenario: Scenario):
    """The three parts of a closed loop, from a checked scenario."""
    traj = make_trajectory(scenario.trajectory)
    terrain = make_terrain(scenario.terrain)
    plant = make_plant(scenario, terrain)
    ctrl = TrackingController(scenario.robot, scenario.controller, traj, scenario.initial.xi)
    return ctrl, plant, traj, terrain


def simulate(scenario: Scenario, recorder=None, keep_path: bool = False) -> SimResult:
    ctrl, plant, traj, terrain = build(scenario)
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
    sensors = EstimateStream(scenario.sensors.estimates, scenario.events, scenario.sensors.seed, T)
    est = None
    for k in range(n):
        t = k * T
        x = plant.full_state()
        m = sensors.update(t, x)
        if m is not None or est is None:
            est = m[1] if m is not None else x  # before the first estimate arrives: the initial state
        out = ctrl.step(t, *est)
        zx, zy = plant.point_d(d0)
        ref = out.ref
        e = math.hypot(ref[0] - zx, ref[1] - zy)
        if not e < DIVERGED_M:  # also catches NaN
            diverged = True
            break
        if t >= settle - 1e-12:
            sq_sum += e * e
            n_settled += 1
            if e > e_max:
                e_max = e
        mt = out.motor_torque
        for i in range(4):
            a = abs(mt[i])
            if a > peak[i]:
                peak[i] = a
        sat += out.saturated
        if recorder is not None:
            recorder.tick(t, k, out, est, x, ctrl.stabilizer_state(), plant)
        if keep_path:
            ts.append(t)
            errs.append(e)
            path.append((zx, zy))
        plant.step(mt, T)
        off_terrain += not plant.on_terrain
    ticks = k + 1 if n else 0
    rms = math.sqrt(sq_sum / n_settled) if n_settled else math.nan
    return SimResult(
        scenario=scenario.name, duration_s=scenario.duration_s, rate_hz=scenario.controller.rate_hz,
        settle_s=settle, rms_error_m=rms if not diverged else math.inf,
        max_error_m=e_max if not diverged else math.inf, final_error_m=e if not diverged else math.inf,
        peak_motor_torque_nm=max(peak), saturation_fraction=sat / max(ticks, 1), diverged=diverged,
        ticks=ticks, off_terrain_s=off_terrain * T, t=ts, error=errs, path=path, peak_per_motor_nm=peak)
