"""The control law's algebra against its matrix form, and the stabilizers' poles."""
import math
import random

import numpy as np
import pytest

from rtctl.config import Controller, LinearGains, Robot, RobustGains
from rtctl.controller import TrackingController
from rtctl.model import ForceCoefficients, resistive_forces
from rtctl.stabilizer import RobustStabilizer, partial_fractions
from rtctl.trajectory import Polynomial

ROBOT = Robot()


def matrix_form_torques(robot: Robot, d0: float, th: float, eta1: float, eta2: float, u1: float, u2: float,
                        R_x: float, F_y: float, M_r: float):
    """tau = (S^T E)^-1 (S^T M S u + S^T M S' eta + S^T c), with E's corrected third row
    (-t/r, t/r). A slow, literal reference for tests of the explicit law (12)."""
    c, s = math.cos(th), math.sin(th)
    r, t = robot.r, robot.t
    M = np.diag([robot.m, robot.m, robot.I])
    S = np.array([[c, -s], [s, c], [0.0, -1.0 / d0]])
    thd = -eta2 / d0
    Sd = thd * np.array([[-s, -c], [c, -s], [0.0, 0.0]])
    E = np.array([[c / r, c / r], [s / r, s / r], [-t / r, t / r]])
    cvec = np.array([R_x * c - F_y * s, R_x * s + F_y * c, M_r])
    eta = np.array([eta1, eta2])
    rhs = S.T @ M @ S @ np.array([u1, u2]) + S.T @ M @ Sd @ eta + S.T @ cvec
    return np.linalg.solve(S.T @ E, rhs)



def explicit_law(d0, eta1, eta2, u1, u2, R_x, F_y, M_r, robot=ROBOT):
    """(12) as corrected in docs/physics.md, written out independently of the controller."""
    m, I, r, t = robot.m, robot.I, robot.r, robot.t
    A = m * u1 + (m / d0) * eta2 ** 2 + R_x
    B = (m + I / d0 ** 2) * u2 - (m / d0) * eta1 * eta2 + F_y - M_r / d0
    return (r / 2) * A + (r * d0 / (2 * t)) * B, (r / 2) * A - (r * d0 / (2 * t)) * B


def test_explicit_law_equals_matrix_form_at_random_states():
    rng = random.Random(1)
    for _ in range(200):
        d0 = rng.uniform(0.05, 0.36)
        th, eta1, eta2 = rng.uniform(-math.pi, math.pi), rng.uniform(-3, 3), rng.uniform(-1, 1)
        u1, u2 = rng.uniform(-5, 5), rng.uniform(-5, 5)
        R_x, F_y, M_r = rng.uniform(-200, 200), rng.uniform(-800, 800), rng.uniform(-300, 300)
        ref = matrix_form_torques(ROBOT, d0, th, eta1, eta2, u1, u2, R_x, F_y, M_r)
        np.testing.assert_allclose(explicit_law(d0, eta1, eta2, u1, u2, R_x, F_y, M_r), ref, rtol=1e-10, atol=1e-9)


def test_paper_sign_of_b_term_is_wrong():
    # The paper's printed (12) has the B term with the opposite sign: it disagrees with the
    # matrix form with the physical E (erratum 1), so the test above really tests the sign.
    d0, th, eta1, eta2, u1, u2 = 0.18, 0.3, 1.0, 0.2, 0.5, 1.0
    ref = matrix_form_torques(ROBOT, d0, th, eta1, eta2, u1, u2, 10.0, 50.0, 20.0)
    tl, tr = explicit_law(d0, eta1, eta2, u1, u2, 10.0, 50.0, 20.0)
    assert not np.allclose((tr, tl), ref)


def zddd(th, eta1, eta2, xi, v1, v2, d0):
    """z''' by differentiating z'' along (13) + (15), by central differences in time."""
    def zdd(th, eta1, eta2, xi):
        c, s = math.cos(th), math.sin(th)
        return np.array([xi * c + eta1 * eta2 * s / d0, xi * s - eta1 * eta2 * c / d0])
    h = 1e-6
    f = lambda sgn: zdd(th + sgn * h * (-eta2 / d0), eta1 + sgn * h * xi, eta2 + sgn * h * v2, xi + sgn * h * v1)
    return (f(1) - f(-1)) / (2 * h)


def test_dynamic_extension_equals_alpha_inverse_r_minus_beta():
    rng = random.Random(2)
    d0 = 0.18
    for _ in range(200):
        th, eta1, eta2, xi = rng.uniform(-3, 3), rng.choice([-1, 1]) * rng.uniform(0.3, 3), rng.uniform(-1, 1), rng.uniform(-2, 2)
        r1, r2 = rng.uniform(-5, 5), rng.uniform(-5, 5)
        c, s = math.cos(th), math.sin(th)
        alpha = np.array([[c, eta1 * s / d0], [s, -eta1 * c / d0]])
        beta = np.array([2 / d0 * xi * eta2 * s - eta1 * eta2 ** 2 * c / d0 ** 2,
                         -2 / d0 * xi * eta2 * c - eta1 * eta2 ** 2 * s / d0 ** 2])
        v_ref = np.linalg.solve(alpha, np.array([r1, r2]) - beta)
        # (18) as corrected (eta1 eta2^2 / d0^2)
        v1 = c * r1 + s * r2 + eta1 * eta2 ** 2 / d0 ** 2
        v2 = d0 / eta1 * (s * r1 - c * r2) - 2 / eta1 * xi * eta2
        np.testing.assert_allclose([v1, v2], v_ref, rtol=1e-9, atol=1e-9)
        # and z''' really equals r under that v: beta is derived correctly too
        np.testing.assert_allclose(zddd(th, eta1, eta2, xi, v1, v2, d0), [r1, r2], rtol=1e-5, atol=1e-5)


def test_controller_step_uses_the_corrected_laws():
    """One tick of the controller: torques equal the matrix form at the tick's u, and xi advances by T v1."""
    cfg = Controller(stabilizer="linear", rate_hz=1000.0)
    traj = Polynomial([0.0, 1.0], [0.0, 0.1, 0.1, -0.002])
    ctrl = TrackingController(ROBOT, cfg, traj, xi0=0.3)
    rng = random.Random(3)
    k = ForceCoefficients.of(ROBOT)
    for _ in range(50):
        state = (rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.5, 2), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1))
        xi = ctrl.xi
        out = ctrl.step(rng.uniform(0, 10), *state)
        if out.saturated:
            continue
        X, Y, th, vx, vy, w = state
        eta2 = -cfg.d0 * w
        R, F, M = resistive_forces(k, vx, vy, w, cfg.mu_hat, cfg.f_r_hat, cfg.sign_eps)
        ref = matrix_form_torques(ROBOT, cfg.d0, th, vx, eta2, out.u1, out.u2, R, F, M)
        np.testing.assert_allclose([out.tau_left_raw, out.tau_right_raw], ref, rtol=1e-9, atol=1e-8)
        assert out.u1 == xi
        assert ctrl.xi == pytest.approx(xi + cfg.period * out.v1)
        assert out.motor_torque == (out.tau_left_raw / 2, out.tau_right_raw / 2, out.tau_right_raw / 2, out.tau_left_raw / 2)


def test_robust_closed_loop_poles_with_paper_gains():
    poles = RobustGains().closed_loop_poles()
    assert len(poles) == 8
    assert max(p.real for p in poles) == pytest.approx(-0.706, abs=0.005)
    assert all(p.real < 0 for p in poles)


def test_partial_fractions_reproduce_c2():
    g = RobustGains()
    g0, g1, g2, c4, c5 = partial_fractions(g)
    for s in (0.3 + 1.1j, 2.0, -0.5 + 3j, 7j):
        direct = np.polyval(g.numerator(), s) / np.polyval(g.denominator(), s)
        pf = 1 + g0 / s ** 3 + g1 / s ** 2 + g2 / s + c4 / (s + g.p1) + c5 / (s + g.p2)
        assert abs(direct - pf) < 1e-9 * max(1, abs(direct))


def test_tustin_stabilizer_matches_bilinear_transform():
    """The partial-fraction realization has the frequency response of C2 under s = 2/T (z-1)/(z+1)."""
    g, T = RobustGains(), 0.002
    stab = RobustStabilizer(g, T)
    n = 4096
    x = np.zeros(n)
    x[0] = 1.0
    stab.started = True  # impulse response from zero state
    h = np.array([stab.step(v, 0.0)[0] for v in x])
    # the three integrators never decay: compare the response of (1 - z^-1)^3 H(z), which does
    hd = np.convolve(h, [1, -3, 3, -1])[:n]
    for f in (0.05, 0.5, 5.0, 50.0):
        z = np.exp(1j * 2 * np.pi * f * T)
        s = 2 / T * (z - 1) / (z + 1)
        want = np.polyval(g.numerator(), s) / np.polyval(g.denominator(), s) * (1 - 1 / z) ** 3
        got = np.sum(hd * z ** (-np.arange(n)))
        assert abs(got - want) < 1e-6 * max(1, abs(want)), f


def test_discrete_loop_is_stable_and_settles_at_the_continuous_rate():
    """Regulating the ZOH-sampled triple integrator from an initial error at 1 kHz: the error
    envelope decays like exp(-0.706 t), the slowest continuous pole."""
    g, T = RobustGains(), 0.001
    stab = RobustStabilizer(g, T)
    z, zd, zdd = 0.1, 0.0, 0.0
    peak_late = 0.0
    peak_mid = 0.0
    for k in range(int(40 / T)):
        y, _ = stab.step(g.kv * (-zd) + g.kp * (-z), 0.0)
        r = y
        z, zd, zdd = z + T * zd + T * T / 2 * zdd + T ** 3 / 6 * r, zd + T * zdd + T * T / 2 * r, zdd + T * r
        if k * T > 30:
            peak_late = max(peak_late, abs(z))
        elif k * T > 10:
            peak_mid = max(peak_mid, abs(z))
    # the envelope decays over 20 s by exp(-0.706 * 20), within the slowest pole's +-0.1
    decay = peak_late / peak_mid
    assert math.exp(-0.806 * 20) < decay < math.exp(-0.606 * 20)
    assert peak_late < 0.1 * math.exp(-0.6 * 30) * 50  # decayed by orders of magnitude
    assert peak_late > 0.1 * math.exp(-0.8 * 40) / 50  # and not faster than the slowest pole allows


def test_linear_gains_poles():
    assert all(p.real < 0 for p in LinearGains().closed_loop_poles())


def test_start_from_rest_gives_finite_commands():
    cfg = Controller()
    traj = Polynomial([0.0, 1.0], [0.0, 0.5])
    ctrl = TrackingController(ROBOT, cfg, traj)
    out = ctrl.step(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert out.singular
    assert all(math.isfinite(v) for v in out.motor_torque)
    assert all(abs(v) <= ROBOT.motor_torque_limit for v in out.motor_torque)


def test_each_step_returns_a_new_output_that_later_steps_leave_alone():
    """The flight recorder keeps the tick's output and encodes it after the tick."""
    ctrl = TrackingController(ROBOT, Controller(stabilizer="robust", rate_hz=1000.0), Polynomial([0.0, 1.0], [0.0, 0.1]))
    first = ctrl.step(0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
    kept = {name: getattr(first, name) for name in first.__slots__}
    second = ctrl.step(0.001, 0.5, 0.2, 0.1, 1.2, 0.0, 0.3)
    assert second is not first and second.motor_torque != first.motor_torque
    assert {name: getattr(first, name) for name in first.__slots__} == kept
