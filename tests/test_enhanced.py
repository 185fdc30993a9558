"""The enhanced variant: predictor, disturbance observer, fusion, and the issue's numbers."""
import math
import statistics

import pytest

from firmware_sim.sensors import EstimateStream
from rtctl.config import Controller
from firmware_sim.config import load_scenario
from rtctl.enhanced import Predictor
from firmware_sim.sim import build, simulate

from conftest import SCENARIOS


def closed_loop_with_truth(scenario, t_from=1.0):
    """Run the loop as firmware_sim.sim does, returning the predictor's error against the truth."""
    ctrl, plant, _, _ = build(scenario)
    T = scenario.controller.period
    sens = EstimateStream(scenario.sensors.estimates, scenario.events, scenario.sensors.seed, T)
    ctrl.observe(0.0, plant.full_state())
    errs = []
    for k in range(int(scenario.duration_s / T)):
        t = k * T
        x = plant.full_state()
        m = sens.update(t, x)
        if m is not None:
            ctrl.observe(*m)
        if t >= t_from:
            errs.append([a - b for a, b in zip(ctrl.state(), x)])
        plant.step(ctrl.command(t, t).motor_torque, T)
    return errs


def test_predictor_has_zero_error_on_the_nominal_plant():
    """Reduced plant, soil equal to the estimates, 100 ms delay: the state predicted for now
    is the true state now (to integration error), although every measurement is 100 ms old.
    (No adaptation: its regressor is the full model's; on the reduced plant the lateral force
    is a constraint force, not friction, and the estimates it finds are not the plant's.)"""
    sc = load_scenario(SCENARIOS / "paper-constant.yaml",
                       ["controller.variant=enhanced", "controller.enhanced.observer=false", "plant.model=reduced",
                        "sensors.estimates.delay_s=0.1", "duration_s=20", "controller.enhanced.adaptation.enabled=false"])
    errs = closed_loop_with_truth(sc)
    worst = [max(abs(e[i]) for e in errs) for i in range(6)]
    assert max(worst[:2]) < 1e-3       # m
    assert worst[2] < 1e-3             # rad
    assert max(worst[3:]) < 1e-2       # m/s, rad/s (Coulomb sign changes are steep)
    # and without prediction the same loop sees the 100 ms old state
    sc2 = load_scenario(SCENARIOS / "paper-constant.yaml",
                        ["controller.variant=enhanced", "controller.enhanced.observer=false", "plant.model=reduced",
                         "sensors.estimates.delay_s=0.1", "duration_s=20", "controller.enhanced.predictor=false",
                         "controller.enhanced.adaptation.enabled=false"])
    stale = closed_loop_with_truth(sc2)
    assert max(abs(e[0]) for e in stale) > 50 * worst[0]


def test_observer_converges_to_a_known_constant_disturbance():
    """A model plant eta' = u + eps with constant eps, measured 40 ms late: eps_hat -> eps."""
    cfg = Controller(variant="enhanced")
    T, d0 = cfg.period, cfg.d0
    eps = (0.35, -0.2)
    p = Predictor(cfg, T)
    x = [0.0, 0.0, 0.0, 1.0, 0.0, 0.0]     # X, Y, th, vx, vy, w with vy = -d0 w (no skid)
    hist = []
    delay = 0.04
    for k in range(int(6.0 / T)):
        t = k * T
        hist.append((t, tuple(x)))
        lag = [h for h in hist if h[0] <= t - delay + 1e-9]
        if k == 0:
            p.measure(0.0, x)
        elif lag:
            p.measure(*lag[-1])
        u1, u2 = 0.2 * math.sin(t), 0.3 * math.cos(0.7 * t)
        p.propagate(t + T, u1 - p.eps[0], u2 - p.eps[1])   # the law asks for u - eps_hat
        # the true plant gets u - eps_hat + eps
        a1 = u1 - p.eps[0] + eps[0]
        wd = -(u2 - p.eps[1] + eps[1]) / d0
        c, s = math.cos(x[2]), math.sin(x[2])
        x = [x[0] + T * (x[3] * c - x[4] * s), x[1] + T * (x[3] * s + x[4] * c), x[2] + T * x[5],
             x[3] + T * a1, -d0 * (x[5] + T * wd), x[5] + T * wd]
    assert p.eps[0] == pytest.approx(eps[0], abs=0.01)
    assert p.eps[1] == pytest.approx(eps[1], abs=0.01)


def test_raw_sensor_fusion_is_consistent_on_a_simulated_run():
    """GPS 10 Hz, 100 ms late, 5 cm noise; gyro and wheels every tick. The fused state's
    errors are small against the sensors' own noise and centred on zero."""
    sc = load_scenario(SCENARIOS / "enhanced-raw.yaml", ["duration_s=30"])
    ctrl, plant, _, _ = build(sc)
    from firmware_sim.sensors import RawSensors
    T, r, tw = sc.controller.period, sc.robot.r, sc.robot.t
    raw = RawSensors(sc.sensors, r, tw, sc.sensors.seed)
    errs = []
    for k in range(int(sc.duration_s / T)):
        t = k * T
        x = plant.full_state()
        fix, gyro, (wl, wr) = raw.update(t, x)
        if fix is not None:
            ctrl.pred.gps(*fix[:3])
        ctrl.pred.raw(t, gyro, r * (wl + wr) / 2, r * (wr - wl) / (2 * tw))
        if t > 10:
            errs.append([a - b for a, b in zip(ctrl.state(), x)])
        plant.step(ctrl.command(t, t).motor_torque, T)
    pos = [math.hypot(e[0], e[1]) for e in errs]
    assert math.sqrt(statistics.mean(p * p for p in pos)) < 0.03      # below the 5 cm GPS noise
    assert math.sqrt(statistics.mean(e[2] ** 2 for e in errs)) < 0.01  # heading from the GPS track
    for i in (0, 1, 3, 5):
        m = statistics.mean(e[i] for e in errs)
        sd = statistics.pstdev(e[i] for e in errs)
        assert abs(m) < sd + 5e-3, i   # no bias beyond the scatter


def run(name, *ov):
    return simulate(load_scenario(SCENARIOS / f"{name}.yaml", list(ov)))


def test_enhanced_60ms_10cm_tracks_within_centimetres_without_chatter():
    r = run("enhanced-delay-noise")
    assert not r.diverged
    assert r.rms_error_m <= 0.03 and r.max_error_m <= 0.10
    assert r.peak_motor_torque_nm <= 125.0
    # chatter measure: RMS tick-to-tick torque change after 10 s, under 5 N m (4 % of the limit)
    assert r.torque_step_rms_nm < 5.0


def test_paper_variant_runs_away_under_the_same_delay_and_noise():
    r = run("enhanced-delay-noise", "controller.variant=paper")
    assert r.diverged or r.rms_error_m > 0.3


def test_enhanced_tracks_with_150ms_delay():
    # exact estimates 150 ms old, the law on the configured model (the adaptation not fed)
    r = run("enhanced-delay-150", "controller.enhanced.adaptation.max_age_s=0.12")
    assert not r.diverged and r.rms_error_m <= 0.05
    # fed, the adapted model costs this case its S-bend (the trade-off in docs/enhanced.md)
    # but stays bounded
    r = run("enhanced-delay-150")
    assert not r.diverged and r.rms_error_m <= 0.5


def test_enhanced_from_raw_sensors():
    r = run("enhanced-raw")
    assert not r.diverged and r.rms_error_m <= 0.05
