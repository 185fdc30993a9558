"""Sign tests and step-size checks of the skid plant (docs/physics.md)."""
import math
import random

import pytest

from firmware_sim.plant import FullPlant, ReducedPlant
from rtctl.config import Robot
from firmware_sim.config import Plant, load_scenario
from rtctl.model import ForceCoefficients, resistive_forces
from firmware_sim.sim import simulate
from firmware_sim.terrain import ConstantSoil

from conftest import SCENARIOS

ROBOT = Robot()


def drive(plant, torques, seconds, dt=0.002):
    for _ in range(int(seconds / dt)):
        plant.step(torques, dt)
    return plant.state


def test_equal_torques_on_uniform_soil_drive_a_straight_line():
    p = FullPlant(ROBOT, ConstantSoil(0.8, 0.1), Plant(), state=(0, 0, 0.3, 0, 0, 0))
    X, Y, th, vx, vy, w = drive(p, [40.0] * 4, 5.0)
    assert vx > 1.0
    assert th == pytest.approx(0.3, abs=1e-9)
    assert abs(vy) < 1e-9 and abs(w) < 1e-9
    assert math.atan2(Y, X) == pytest.approx(0.3, abs=1e-9)


def test_more_right_torque_turns_left():
    # Skid steering: the torque difference must beat the lateral friction moment (~250 N m at mu = 0.5).
    p = FullPlant(ROBOT, ConstantSoil(0.5, 0.1), Plant(), state=(0, 0, 0, 1.0, 0, 0))
    drive(p, [0.0, 125.0, 125.0, 0.0], 0.5)
    assert p.state[5] > 0.1           # w > 0: counter-clockwise
    assert p.state[2] > 0.0
    q = FullPlant(ROBOT, ConstantSoil(0.5, 0.1), Plant(), state=(0, 0, 0, 1.0, 0, 0))
    drive(q, [125.0, 0.0, 0.0, 125.0], 0.5)
    assert q.state[5] < -0.1


def test_friction_power_is_never_negative():
    k = ForceCoefficients.of(ROBOT)
    rng = random.Random(4)
    for _ in range(20000):
        vx, vy, w = rng.uniform(-3, 3), rng.uniform(-1, 1), rng.uniform(-4, 4)
        if rng.random() < 0.3:  # near the regularized region too
            vx, vy, w = vx * 1e-2, vy * 1e-2, w * 1e-2
        mu, fr = rng.uniform(0, 1.2), rng.uniform(0, 0.3)
        R, F, M = resistive_forces(k, vx, vy, w, mu, fr, 0.01)
        assert R * vx + F * vy + M * w >= -1e-12


def test_coasting_loses_energy():
    p = FullPlant(ROBOT, ConstantSoil(0.8, 0.1), Plant(), state=(0, 0, 0, 1.5, 0.3, 1.0))
    def energy(s):
        return 0.5 * ROBOT.m * (s[3] ** 2 + s[4] ** 2) + 0.5 * ROBOT.I * s[5] ** 2
    e = [energy(p.state)]
    for _ in range(1500):
        p.step([0.0] * 4, 0.002)
        e.append(energy(p.state))
    assert all(b <= a + 1e-9 for a, b in zip(e, e[1:]))
    assert e[-1] < 0.1 * e[0]


def test_drives_saturate_whatever_they_are_sent():
    p = FullPlant(ROBOT, ConstantSoil(0.8, 0.1), Plant())
    p.step([500.0, -500.0, 80.0, -1e6], 0.002)
    assert p.applied == [125.0, -125.0, 80.0, -125.0]


def test_in_a_tracked_turn_the_icr_leaves_d0_for_the_front_axle():
    """Nothing enforces vy + d0 w = 0 on the full plant: with b > a and Coulomb friction the
    ICR x_c = -vy/w drifts from d0 towards the front axle a in a turn (a 5 m circle at 1 m/s)."""
    from firmware_sim.sim import build
    sc = load_scenario(SCENARIOS / "circle.yaml", ["terrain.kind=constant"])
    ctrl, plant, _, _ = build(sc)
    T = sc.controller.period
    xcs = []
    for k in range(int(40 / T)):
        x = plant.full_state()
        ctrl.observe(k * T, x)
        plant.step(ctrl.command(k * T, k * T).motor_torque, T)
        if k * T > 20:
            xcs.append(-x[4] / x[5])
    mean_xc = sum(xcs) / len(xcs)
    assert sc.controller.d0 + 0.05 < mean_xc < ROBOT.a


def test_reduced_plant_keeps_the_constraint():
    d0 = 0.18
    p = ReducedPlant(ROBOT, ConstantSoil(0.8, 0.1), Plant(), d0, state=(0, 0, 0, 1.0, 0, 0.5))
    drive(p, [30.0, 110.0, 110.0, 30.0], 2.0)
    X, Y, th, vx, vy, w = p.full_state()
    assert vy + d0 * w == pytest.approx(0.0, abs=1e-12)


def test_halving_the_plant_step_changes_the_paper_path_by_under_1cm():
    base = SCENARIOS / "paper-constant.yaml"
    paths = []
    for step in ("0.0005", "0.00025"):
        sc = load_scenario(base, [f"plant.max_step_s={step}", "controller.rate_hz=1000"])
        paths.append(simulate(sc, keep_path=True).path)
    assert len(paths[0]) == len(paths[1]) == 50000
    diff = max(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(*paths))
    assert diff < 0.01


class _PythonSoil:
    """Any soil object that is not one of firmware_sim.terrain's: the plant takes its generic RK4 path."""

    def __init__(self, soil):
        self.inner = soil

    def soil(self, X, Y):
        return self.inner.soil(X, Y)


@pytest.mark.parametrize("terrain", ["constant", "grid"])
def test_the_compiled_rk4_kernel_is_the_generic_rk4_to_the_bit(terrain):
    from firmware_sim.terrain import make_terrain
    scen = load_scenario(SCENARIOS / ("paper.yaml" if terrain == "grid" else "paper-constant.yaml"))
    soil = make_terrain(scen.terrain)
    start = (1.0, 2.0, 0.3, 0.5, 0.2, -1.0)
    fast, ref = FullPlant(ROBOT, soil, Plant(), state=start), FullPlant(ROBOT, _PythonSoil(soil), Plant(), state=start)
    assert fast._grid is not None and ref._grid is None
    rng = random.Random(3)
    for _ in range(2000):   # random torques, the robot wandering off the grid and back
        tq = [rng.uniform(-140, 140) for _ in range(4)]
        fast.step(tq, 0.002)
        ref.step(tq, 0.002)
        assert fast.state == ref.state
        assert (fast.mu, fast.f_r, fast.on_terrain) == (ref.mu, ref.f_r, ref.on_terrain)
