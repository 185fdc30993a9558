"""Issue 12: robust tracking on the robot you actually have.

The estimator alone on a known plant (convergence on a persistently exciting drive, no drift
when nothing excites it), the closed loop with a payload and a wrong soil estimate, the
``plant.robot`` mismatch configuration, and the anti-windup on a start that holds the drives at
their limit for over a second. Every run is on the simulated clock (ticks of the controller's
period); nothing waits on the wall clock.
"""
import json
import math
import random
import subprocess
import sys

import pytest

from firmware_sim.plant import FullPlant
from rtctl.adaptation import ParameterEstimator
from rtctl.config import Adaptation, Robot
from firmware_sim.config import Plant, load_scenario
from rtctl.configio import ConfigError
from firmware_sim.sim import build, simulate
from firmware_sim.terrain import ConstantSoil

from conftest import ROOT, SCENARIOS

T = 0.002                                          # s, the shipped 500 Hz
NOMINAL = Robot()                                  # the controller's model: m 116, I 20
MU0, F_R0 = 0.895, 0.1                             # the paper's soil estimates
TRUTH = {"m": 150.0, "I": 30.0, "mu": 0.6, "f_r": 0.15}   # a payload on softer soil
PAYLOAD = Robot(m=TRUTH["m"], I=TRUTH["I"])


def estimator(cfg=None):
    return ParameterEstimator(NOMINAL, cfg or Adaptation(), Plant().sign_eps, MU0, F_R0, period=T)


def payload_plant(vx0=0.0):
    return FullPlant(PAYLOAD, ConstantSoil(TRUTH["mu"], TRUTH["f_r"]), Plant(), state=(0.0, 0.0, 0.0, vx0, 0.0, 0.0))


def exciting(t, x):
    """Side torques: sums of sines on the speed (0.55-1.45 m/s, above min_speed) and on the
    yaw rate (turns both ways at up to ~1 rad/s), tracked by a proportional drive, plus sines
    added on both sides directly."""
    vx, w = x[3], x[5]
    v_ref = 1.0 + 0.3 * math.sin(0.9 * t) + 0.15 * math.sin(2.3 * t)
    w_ref = 0.6 * math.sin(0.6 * t) + 0.3 * math.sin(1.7 * t)
    s = 44.0 + 300.0 * (v_ref - vx) + 20.0 * math.sin(3.1 * t)
    d = 250.0 * math.copysign(min(1.0, abs(w_ref) / 0.05), w_ref) + 200.0 * (w_ref - w) + 30.0 * math.sin(2.7 * t)
    return 0.5 * (s - d), 0.5 * (s + d)


def drive(est, plant, torques, t0, duration, noise=None, rng=None):
    """Tick by tick as the enhanced variant feeds the estimator: the state measured at t (the
    truth, plus Gaussian noise of sigma ``noise`` on vx, vy, w), then the side torques
    commanded at t (after the drives' saturation), held over the period. Returns the end time
    and the lowest speed seen after the first second."""
    lowest = math.inf
    k0 = round(t0 / T)
    for k in range(k0, k0 + round(duration / T)):
        t = k * T
        x = plant.full_state()
        if t - t0 > 1.0:
            lowest = min(lowest, x[3])
        vx, vy, w = x[3], x[4], x[5]
        if noise:
            vx, vy, w = vx + rng.gauss(0.0, noise), vy + rng.gauss(0.0, noise), w + rng.gauss(0.0, noise)
        est.measure(t, vx, vy, w)
        tl, tr = torques(t, x)
        motors = (tl / 2, tr / 2, tr / 2, tl / 2)
        tl, tr = plant.saturate(motors)
        est.commanded(t, tl, tr)
        plant.step(motors, T)
    return (k0 + round(duration / T)) * T, lowest


def rel_errors(est):
    return {k: v / TRUTH[k] - 1.0 for k, v in zip(("m", "I", "mu", "f_r"), est.estimates())}


# ----------------------------------------------------------------------------- the estimator alone

def test_estimator_converges_to_the_true_coefficients_on_an_exciting_drive():
    """From the nominal model (m 23 %, I 33 %, mu 49 %, f_r 33 % off) to within 10 % of the
    payload plant's m, I, mu, f_r in 20 s of a persistently exciting drive (measured: under
    1.5 % after 5 s)."""
    est = estimator()
    assert all(abs(e) > 0.2 for e in rel_errors(est).values())
    _, lowest = drive(est, payload_plant(vx0=1.0), exciting, 0.0, 20.0)
    assert lowest > Adaptation().min_speed               # the drive kept it moving
    errs = rel_errors(est)
    assert all(abs(e) < 0.10 for e in errs.values()), errs
    assert est.updates > 500


def test_estimator_holds_still_at_rest():
    """Converged on an exciting drive, then 30 s at rest with zero torque, the velocities
    measured with 1 cm/s, 0.01 rad/s of noise (the regularized signs of a noisy zero are not
    zero): no update, the estimates and their covariance exactly as they were (no forgetting)."""
    est = estimator()
    t, _ = drive(est, payload_plant(vx0=1.0), exciting, 0.0, 10.0)
    p, P, n = list(est.p), [list(row) for row in est.P], est.updates
    assert max(P[i][i] / est.P0[i] for i in range(4)) < 0.1     # it had learned: forgetting would show
    drive(est, payload_plant(), lambda t, x: (0.0, 0.0), t, 30.0, noise=0.01, rng=random.Random(12))
    assert est.updates == n
    assert est.p == p
    assert est.P == P


def test_straight_line_does_not_update_the_lateral_and_yaw_equations():
    """30 s at a constant 1 m/s on a straight line (the torques balance the rolling resistance):
    the lateral and yaw regressors are zero, so m, I and m mu stay at the prior (within 1e-9);
    the longitudinal equation alone is excited by the rolling resistance and learns m f_r."""
    est = estimator()
    m0, I0, mu0, _ = est.estimates()
    side = TRUTH["f_r"] * TRUTH["m"] * PAYLOAD.g * PAYLOAD.r / 2      # each side's share of f_r m g r
    plant = payload_plant(vx0=1.0)
    drive(est, plant, lambda t, x: (side, side), 0.0, 30.0)
    X, Y, th, vx, vy, w = plant.full_state()
    assert vx == pytest.approx(1.0, abs=1e-9) and vy == w == th == 0.0   # the drive was straight and steady
    m, I, mu, _ = est.estimates()
    assert (m, I, mu) == pytest.approx((m0, I0, mu0), abs=1e-9)
    assert est.updates > 1000
    assert est.p[2] == pytest.approx(TRUTH["m"] * TRUTH["f_r"], rel=1e-3)   # m f_r: the longitudinal equation did update


def test_straight_line_with_measurement_noise_does_not_move_the_estimates():
    est = estimator()
    start = est.estimates()[:3]
    side = TRUTH["f_r"] * TRUTH["m"] * PAYLOAD.g * PAYLOAD.r / 2
    drive(est, payload_plant(vx0=1.0), lambda t, x: (side, side), 0.0, 30.0, noise=0.002, rng=random.Random(12))
    assert est.estimates()[:3] == pytest.approx(start, rel=0.10)


# ----------------------------------------------------------------------------- the closed loop

class Estimates:
    """A recorder (firmware_sim.sim's tick interface) keeping the adapted (m, I, mu, f_r) of each tick."""

    def __init__(self):
        self.rows = []

    def tick(self, t, k, out, est, x, stab_state, plant, observer=None):
        self.rows.append((t, *observer[2:]))


CLOSED_LOOP = ["controller.variant=enhanced", "plant.robot.m=150.8", "plant.robot.I=30",
               "controller.mu_hat=0.4475", "duration_s=30", "settle_s=10"]     # mu_hat half the paper's


@pytest.fixture(scope="module")
def payload_runs():
    on = Estimates()
    adapted = simulate(load_scenario(SCENARIOS / "circle.yaml", CLOSED_LOOP), recorder=on)
    fixed = simulate(load_scenario(SCENARIOS / "circle.yaml", CLOSED_LOOP + ["controller.enhanced.adaptation.enabled=false"]))
    return adapted, fixed, on.rows


def test_adaptation_tracks_a_payload_on_wrong_soil_estimates(payload_runs):
    """The circle on the reference terrain, a payload plant (m 150.8, I 30) and mu_hat at half
    the paper's: with adaptation within a few cm (measured 2.2 cm RMS, 5.6 cm max after 10 s),
    without it not (31 cm RMS, 1.5 m max)."""
    adapted, fixed, _ = payload_runs
    assert not adapted.diverged
    assert adapted.rms_error_m < 0.04 and adapted.max_error_m < 0.10
    assert fixed.diverged or fixed.rms_error_m > 0.15
    assert fixed.diverged or fixed.rms_error_m > 4 * adapted.rms_error_m


def test_closed_loop_learns_the_payload(payload_runs):
    """On the circle the estimator finds the payload's m and I (within 10 % over the last 10 s),
    starting from the controller's 116 kg and 20 kg m^2."""
    _, _, rows = payload_runs
    assert rows[0][1:3] == (116.0, 20.0)
    late = [r for r in rows if r[0] >= 20.0]
    assert all(abs(m / 150.8 - 1) < 0.10 and abs(I / 30.0 - 1) < 0.10 for _, m, I, _, _ in late)


# ----------------------------------------------------------------------------- the mismatch configuration

PAYLOAD_SETS = ["plant.robot.m=150.8", "plant.robot.I=30"]


def test_plant_robot_changes_the_plant_not_the_controller():
    sc = load_scenario(SCENARIOS / "circle.yaml", PAYLOAD_SETS + ["controller.variant=enhanced"])
    assert (sc.robot.m, sc.robot.I) == (116.0, 20.0)
    assert (sc.plant_robot.m, sc.plant_robot.I) == (150.8, 30.0)
    assert sc.plant_robot.a == sc.robot.a and sc.plant_robot.motor_torque_limit == sc.robot.motor_torque_limit
    ctrl, plant, _, _ = build(sc)
    assert (plant.m, plant.I) == (150.8, 30.0)
    assert plant.k.rx == pytest.approx(150.8 * sc.robot.g / 2)        # the plant's friction loads too
    assert (ctrl.law.m, ctrl.law.I) == (116.0, 20.0)
    assert ctrl.law.k.rx == pytest.approx(116.0 * sc.robot.g / 2)
    assert ctrl.adapt.m_model == 116.0 and ctrl.adapt.estimates()[:2] == (116.0, 20.0)
    # no plant.robot: the plant is the controller's robot
    plain = load_scenario(SCENARIOS / "circle.yaml")
    assert plain.plant_robot == plain.robot
    assert plain.models()["plant_robot"] == plain.models()["robot"]


@pytest.mark.parametrize("assignment, key, expected", [
    ("plant.robot.mass=150", "plant.robot.mass", "no such key"),
    ("plant.robot.m=-1", "plant.robot.m", "a positive number"),
    ("plant.robot.I=0", "plant.robot.I", "a positive number"),
    ("plant.robot.r=-0.2", "plant.robot.r", "a positive number"),
])
def test_plant_robot_errors_name_the_key(assignment, key, expected):
    with pytest.raises(ConfigError) as exc:
        load_scenario(SCENARIOS / "circle.yaml", [assignment])
    assert f"{key}: " in str(exc.value) and expected in str(exc.value)


def test_geometry_mismatch_runs():
    """The plant's a, b, t, r off the model's by a few cm: the plant is that robot, the
    controller keeps its model, and the enhanced variant runs the circle without diverging.
    (Measured over 20 s: 16.8 cm RMS after 10 s, 11.4 cm with adaptation off, 2.9-3.5 cm on the
    matching robot; the shift of G, a 0.37 -> 0.40, is most of it.)"""
    geo = ["plant.robot.a=0.40", "plant.robot.b=0.52", "plant.robot.t=0.33", "plant.robot.r=0.21"]
    sc = load_scenario(SCENARIOS / "circle.yaml", geo + ["controller.variant=enhanced", "duration_s=20"])
    ctrl, plant, _, _ = build(sc)
    assert (plant.k.a, plant.k.b, plant.k.t, plant.r) == (0.40, 0.52, 0.33, 0.21)
    assert (ctrl.law.k.a, ctrl.law.k.b, ctrl.law.r, ctrl.law.tw) == (0.37, 0.55, 0.2, 0.315)
    r = simulate(sc)
    assert not r.diverged and r.rms_error_m < 0.3


@pytest.mark.process
def test_sim_json_prints_both_models():
    p = subprocess.run([sys.executable, "-m", "rtctl.cli.main", "sim", "circle", "--set", "duration_s=12",
                        *(a for kv in PAYLOAD_SETS for a in ("--set", kv)), "--json"],
                       capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert (out["robot"]["m"], out["robot"]["I"]) == (116.0, 20.0)
    assert (out["plant_robot"]["m"], out["plant_robot"]["I"]) == (150.8, 30.0)
    assert out["plant_robot"]["a"] == out["robot"]["a"] == 0.37


# ----------------------------------------------------------------------------- anti-windup

class AtLimit:
    """A recorder: the longest stretch of consecutive ticks with the drives at their limit
    (the law's saturated flag, or a motor within 1 % of its limit: once the anti-windup pulls xi
    to the achievable acceleration the raw torque sits at the limit and the flag flickers from
    tick to tick) and the D error of every tick."""

    def __init__(self, limit, period):
        self.limit, self.T = limit, period
        self.run = self.longest = 0
        self.end = None
        self.errors = []

    def tick(self, t, k, out, est, x, stab_state, plant, observer=None):
        if out.saturated or max(abs(v) for v in out.motor_torque) >= 0.99 * self.limit:
            self.run += 1
            if self.run > self.longest:
                self.longest, self.end = self.run, t
        else:
            self.run = 0
        self.errors.append((t, math.hypot(out.e1, out.e2)))

    @property
    def longest_s(self):
        return self.longest * self.T


# The circle from rest 4.3 m behind its start, with drives of 80 N m per motor (64 % of the
# ATRV-2's): the catch-up holds them at their limit for 1.09 s (measured) from the start.
SATURATING = ["initial.X=20.5", "robot.motor_torque_limit=80", "duration_s=20", "settle_s=10"]


def saturating_run(*extra):
    sc = load_scenario(SCENARIOS / "circle.yaml", SATURATING + list(extra))
    rec = AtLimit(sc.robot.motor_torque_limit, sc.controller.period)
    return simulate(sc, recorder=rec), rec


def test_anti_windup_recovers_from_over_a_second_at_the_limit():
    aw, rec = saturating_run()
    assert rec.longest_s > 1.0
    assert not aw.diverged
    after = [e for t, e in rec.errors if t >= rec.end + 5.0]
    assert after and max(after) < 0.06                   # measured 4.5 cm 5 s after, 1.4 cm at the end
    assert aw.final_error_m < 0.03
    no, rec_no = saturating_run("controller.anti_windup=false")
    assert rec_no.longest_s > 1.0
    # without it the integrators wind up (measured: at the limit 1.9 s, then the error reaches 5 m)
    assert no.diverged or no.rms_error_m >= aw.rms_error_m
