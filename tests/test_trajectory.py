"""Closed-form derivatives of every trajectory against finite differences; spline continuity."""
import math

import pytest

from rtctl.config import Trajectory

from firmware_sim.config import load_scenario
from rtctl.trajectory import CubicSpline, make_trajectory

from conftest import CONFIG

KINDS = ["paper", "spline", "circle", "figure8"]


def load(kind):
    from rtctl.configio import Sources, build_dataclass, load_yaml
    path = CONFIG / "trajectories" / f"{kind}.yaml"
    return make_trajectory(build_dataclass(Trajectory, load_yaml(path), "trajectory", Sources(str(path))))


@pytest.mark.parametrize("kind", KINDS)
def test_derivatives_match_finite_differences(kind):
    traj = load(kind)
    h = 1e-5
    for t in (0.7, 3.3, 7.9, 12.1, 21.7):
        s0, sp, sm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
        for k in range(6):  # position -> velocity -> acceleration -> jerk
            num = (sp[k] - sm[k]) / (2 * h)
            assert num == pytest.approx(s0[k + 2], rel=1e-5, abs=1e-6), (kind, t, k)


def test_paper_polynomial_values():
    s = load("paper").sample(10.0)
    assert s[:2] == pytest.approx((10.0, -2.0 + 10.0 + 1.0))
    assert s[6:] == pytest.approx((0.0, -0.012))


def test_spline_passes_waypoints_and_is_c2():
    wp = [(0, 0, 0), (2, 1, 1), (5, 3, 0), (6, 4, 2)]
    sp = CubicSpline(wp, (0.0, 0.0), (0.5, 0.0))
    for t, x, y in wp:
        assert sp.sample(t)[:2] == pytest.approx((x, y))
    assert sp.sample(0)[2:4] == pytest.approx((0, 0))
    assert sp.sample(6)[2:4] == pytest.approx((0.5, 0))
    e = 1e-9
    for t in (2, 5):
        a, b = sp.sample(t - e), sp.sample(t + e)
        assert a[:6] == pytest.approx(b[:6], abs=1e-6)   # z, z', z'' continuous at the knots


def test_circle_speed_and_radius():
    c = load("circle")
    for t in (0, 5, 13):
        x, y, vx, vy = c.sample(t)[:4]
        assert math.hypot(x - 25, y - 25) == pytest.approx(5.0)
        assert math.hypot(vx, vy) == pytest.approx(1.0)
