"""Closed-loop numbers of the paper's controller on the reduced and the full plant."""
import functools
import math

from firmware_sim.config import load_scenario
from firmware_sim.sim import simulate

from conftest import SCENARIOS


@functools.lru_cache(maxsize=None)
def _run(name, overrides, kw):
    return simulate(load_scenario(SCENARIOS / f"{name}.yaml", list(overrides)), **dict(kw))


def run(name, *overrides, **kw):
    """The run of a scenario with overrides, simulated once for the module (the simulation is
    deterministic; several tests read the paper scenario's): treat the result as read-only."""
    return _run(name, overrides, tuple(sorted(kw.items())))


def test_reduced_plant_with_exact_soil_tracks_to_under_1mm():
    r = run("paper-constant", "plant.model=reduced", "controller.rate_hz=1000")
    assert not r.diverged
    assert r.max_error_m < 1e-3


def test_full_plant_1khz_constant_soil_tracks_within_centimetres():
    r = run("paper-constant", "controller.rate_hz=1000")
    assert not r.diverged
    assert r.rms_error_m < 0.02
    assert r.max_error_m < 0.05


def test_full_plant_reference_terrain_paper_scenario():
    r = run("paper")
    assert not r.diverged
    assert r.rms_error_m <= 0.2
    assert r.peak_motor_torque_nm <= 125.0
    assert math.isfinite(r.final_error_m)


def test_start_from_rest_on_a_spline():
    r = run("spline-from-rest", keep_path=True)
    assert not r.diverged
    assert all(math.isfinite(e) for e in r.error)
    after = [e for t, e in zip(r.t, r.error) if t >= 10.0]
    assert max(after) < 0.05


def test_eta2_from_lateral_velocity_is_worse_on_varying_soil():
    """The evidence behind eta2_source: yaw_rate (README)."""
    yaw = run("paper")
    lat = run("paper", "controller.eta2_source=lateral_velocity")
    assert lat.rms_error_m > 2 * yaw.rms_error_m


def test_robust_stabilizer_rejects_a_constant_soil_error_on_a_straight_line():
    """Section 4.2: on a straight line with polynomial timing, a wrong f_r_hat is a constant
    disturbance; the three integrators of (22) reject it, (19) keeps a steady offset."""
    args = ("paper-constant", "plant.model=reduced", "terrain.f_r=0.2", "trajectory.y=[0, 0.5]",
            "initial.theta_deg=26.565", "initial.vx=1.118", "initial.vy=0", "initial.w=0", "settle_s=20")
    rob = run(*args)
    lin = run(*args, "controller.stabilizer=linear")
    assert rob.max_error_m < 0.01
    assert lin.final_error_m > 0.2
    assert lin.max_error_m - lin.final_error_m < 1e-3  # a steady offset, not a transient


def test_anti_windup_limits_a_saturated_start():
    """A large initial error saturates the motors; with anti-windup the recovery is better."""
    args = ("paper-constant", "initial.Y=-2.0", "initial.theta_deg=60")
    aw = run(*args)
    no = run(*args, "controller.anti_windup=false")
    assert aw.saturation_fraction > 0
    assert not aw.diverged
    assert no.diverged or no.rms_error_m > aw.rms_error_m


def test_wire_quantization_does_not_limit_tracking():
    """Estimates at 0.1 mm, 0.1 mm/s, 1e-5 rad, 1e-5 rad/s and torques at 0.005 N m: the codec
    changes the RMS error by under 0.1 mm. (At 1 mm/s on the velocities it was 6.7 mm on soil
    equal to the estimates: the compensation's tanh(v / 0.01 m/s) amplifies a coarse vy.)"""
    for name, tol in (("paper-constant", 0.0001), ("paper", 0.0001)):
        plain, wire = run(name), run(name, wire=True)
        assert abs(plain.rms_error_m - wire.rms_error_m) < tol, name
