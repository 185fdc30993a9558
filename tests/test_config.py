"""Each bad config gives an error naming file, key path, value and expectation."""
import textwrap

import pytest

from firmware_sim.config import load_scenario
from rtctl.configio import ConfigError

from conftest import SCENARIOS


def err(path, *overrides):
    with pytest.raises(ConfigError) as exc:
        load_scenario(path, list(overrides))
    return str(exc.value)


def test_paper_scenario_is_section_5():
    sc = load_scenario(SCENARIOS / "paper.yaml")
    r, c, i = sc.robot, sc.controller, sc.initial
    assert (r.a, r.b, 2 * r.t, r.r, r.m, r.I, r.motor_torque_limit) == (0.37, 0.55, 0.63, 0.2, 116.0, 20.0, 125.0)
    assert c.d0 == 0.18 and (c.mu_hat, c.f_r_hat) == (0.895, 0.1)
    g = c.robust
    assert (g.p1, g.p2, g.alpha, g.wn1, g.zeta1, g.wn2, g.zeta2, g.kv, g.kp) == (9, 5, 1.5, 1.5, 0.8, 1, 1, 65, 97.5)
    assert c.stabilizer == "robust"
    assert (i.X, i.Y, i.theta_deg, i.vx, i.vy, i.w, i.xi) == (0, 0, 10, 0.5, 0.5, -2.2, 0)
    assert sc.trajectory.x == (0.0, 1.0) and sc.trajectory.y == (0.0, 0.1, 0.1, -0.002)
    assert sc.duration_s == 50.0 and sc.plant.model == "full" and sc.terrain.kind == "grid"
    # the paper's trajectory is faster than the robot's top speed late in the run: accepted with a warning
    assert any("5.001 m/s" in w for w in sc.warnings)


def test_overrides_change_the_scenario(paper_path):
    sc = load_scenario(paper_path, ["controller.rate_hz=500", "initial.vx=0"])
    assert sc.controller.rate_hz == 500.0 and sc.initial.vx == 0.0


@pytest.mark.parametrize("override, fragments", [
    ("controller.rate_hz=5", ["--set controller.rate_hz=5", "controller.rate_hz", "5", "within [10, 5000] Hz"]),
    ("controller.rate_hz=6000", ["controller.rate_hz", "6000", "within [10, 5000] Hz"]),
    ("controller.d0=0.4", ["controller.d0", "0.4", "0 < d0 < a = 0.37"]),
    ("controller.d0=0", ["controller.d0", "0", "positive"]),
    ("robot.m=-1", ["robot.m", "-1", "positive"]),
    ("robot.a=0", ["robot.a", "0", "positive"]),
    ("robot.motor_torque_limit=0", ["robot.motor_torque_limit", "positive"]),
    ("controller.robust.kv=-65", ["controller.robust", "left half plane", "pole", "--set controller.robust.kv=-65"]),
    ("controller.robust.p1=-9", ["controller.robust.p1", "-9", "positive"]),
    ("initial.speed=1", ["initial.speed", "no such key", "known keys"]),
    ("controller.stabilizer=pid", ["controller.stabilizer", "'pid'", "one of 'robust', 'linear'"]),
    ("controller.rate_hz=fast", ["controller.rate_hz", "'fast'", "a number"]),
    ("duration_s=60", ["duration_s", "60", "trajectory's end time 50"]),
])
def test_bad_values_name_key_value_and_expectation(paper_path, override, fragments):
    msg = err(paper_path, override)
    for f in fragments:
        assert f in msg, (f, msg)


def test_linear_gains_error_only_when_linear_is_chosen(paper_path):
    msg = err(paper_path, "controller.stabilizer=linear", "controller.linear.kp=1000")
    assert "controller.linear" in msg and "real part >= 0" in msg


def test_error_names_the_section_file(tmp_path):
    (tmp_path / "robot.yaml").write_text("a: 0.37\nb: 0.55\nmass: 116\n")
    (tmp_path / "s.yaml").write_text("robot: robot.yaml\nduration_s: 5\nsettle_s: 1\n"
                                     "trajectory: {kind: polynomial, x: [0, 1], y: [0, 0]}\n")
    msg = err(tmp_path / "s.yaml")
    assert str(tmp_path / "robot.yaml") in msg and "robot.mass" in msg and "no such key" in msg


def test_unknown_top_level_key_and_bad_yaml(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("durashun: 5\n")
    msg = err(p)
    assert str(p) in msg and "durashun" in msg and "no such key" in msg
    p.write_text("a: [1, 2\n")
    assert "not valid YAML" in err(p)
    assert "cannot read" in err(tmp_path / "missing.yaml")


def test_infeasible_trajectory_is_refused(tmp_path):
    p = tmp_path / "fast.yaml"
    p.write_text(textwrap.dedent("""
        duration_s: 20
        settle_s: 5
        trajectory: {kind: circle, center: [0, 0], radius: 5, speed: 3.0}
    """))
    msg = err(p)
    assert "trajectory" in msg and "peak speed 3.000 m/s" in msg and "top_speed = 2.0" in msg


def test_spline_times_must_increase(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text("duration_s: 2\nsettle_s: 1\ntrajectory: {kind: spline, waypoints: [[0, 0, 0], [2, 1, 0], [1, 2, 0]]}\n")
    msg = err(p)
    assert "trajectory.waypoints[2][0]" in msg and "strictly increasing" in msg


def test_bad_terrain_file(tmp_path):
    (tmp_path / "g.csv").write_text("x,y,mu\n0,0,1\n")
    p = tmp_path / "s.yaml"
    p.write_text("duration_s: 2\nsettle_s: 1\ntrajectory: {kind: polynomial, x: [0, 1], y: [0]}\n"
                 "terrain: {kind: grid, file: g.csv}\n")
    # inline section: the file path is relative to the working directory, so give it absolute
    p.write_text(p.read_text().replace("g.csv", str(tmp_path / "g.csv")))
    msg = err(p)
    assert "terrain.file" in msg and "header must be x,y,mu,f_r" in msg


def test_set_syntax_errors(paper_path):
    assert "expected KEY=VALUE" in err(paper_path, "controller.rate_hz")
