"""The vehicle the controller drives: the full 3-DOF skid model, or the reduced model (10).

Full model (docs/physics.md, torque sign corrected), body frame at G:

    m (vx' - vy w) = (tau_L + tau_R)/r - R_x
    m (vy' + vx w) = -F_y
    I w'           = t (tau_R - tau_L)/r - M_r
    X' = vx cos th - vy sin th,  Y' = vx sin th + vy cos th,  th' = w

with R_x, F_y, M_r from (3)-(5) at the soil under G. Nothing enforces vy + d0 w = 0 here.
Each motor's torque is saturated by its drive whatever it is sent, and held constant over a
control period (zero-order hold). The state is integrated with fixed sub-steps of at most
``max_step_s`` (RK4 by default); the soil is looked up once per sub-step (it changes over
metres, a sub-step moves the robot a millimetre).

The sub-step must be small against the friction time constant of the regularized sign,
about eps / (mu g) = 1 ms for eps = 0.01 m/s; tests show halving it changes nothing.

Reduced model (10): state (X, Y, th, eta1, eta2) with the constraint built in,
eta' = (S^T M S)^-1 S^T (E tau - M S' eta - c); its full state is vx = eta1, vy = eta2,
w = -eta2/d0. It checks the controller's algebra independently of skid.
"""
from __future__ import annotations

import math

from rtctl.config import Plant as PlantConfig, Robot
from rtctl.model import ForceCoefficients, resistive_forces


class FullPlant:
    def __init__(self, robot: Robot, terrain, cfg: PlantConfig, state=(0.0,) * 6):
        self.robot, self.terrain, self.cfg = robot, terrain, cfg
        self.k = ForceCoefficients.of(robot)
        self.m, self.I, self.r, self.tw = robot.m, robot.I, robot.r, robot.t
        self.limit = robot.motor_torque_limit
        self.eps = cfg.sign_eps
        self.state = list(state)          # X, Y, th, vx, vy, w
        self.applied = [0.0, 0.0, 0.0, 0.0]
        self.mu = self.f_r = 0.0
        self.on_terrain = True
        self.motor_gain = [1.0, 1.0, 1.0, 1.0]  # 0 = a motor that stops producing torque

    def saturate(self, motor_torque) -> tuple[float, float]:
        """Drive-side saturation; returns the side torques (tau_L, tau_R)."""
        lim, ap, g = self.limit, self.applied, self.motor_gain
        for i in range(4):
            v = motor_torque[i]
            ap[i] = g[i] * (lim if v > lim else (-lim if v < -lim else v))
        return ap[0] + ap[3], ap[1] + ap[2]

    def _deriv(self, x, tau_l, tau_r, mu, f_r):
        X, Y, th, vx, vy, w = x
        R_x, F_y, M_r = resistive_forces(self.k, vx, vy, w, mu, f_r, self.eps)
        c, s = math.cos(th), math.sin(th)
        return (vx * c - vy * s, vx * s + vy * c, w,
                vy * w + ((tau_l + tau_r) / self.r - R_x) / self.m,
                -vx * w - F_y / self.m,
                (self.tw * (tau_r - tau_l) / self.r - M_r) / self.I)

    def step(self, motor_torque, dt: float) -> None:
        """Advance by dt with the given motor torques held (after saturation)."""
        tau_l, tau_r = self.saturate(motor_torque)
        n = max(1, math.ceil(dt / self.cfg.max_step_s - 1e-9))
        h = dt / n
        x = self.state
        f = self._deriv
        rk4 = self.cfg.integrator == "rk4"
        for _ in range(n):
            mu, f_r, self.on_terrain = self.terrain.soil(x[0], x[1])
            k1 = f(x, tau_l, tau_r, mu, f_r)
            if rk4:
                h2 = 0.5 * h
                k2 = f([a + h2 * b for a, b in zip(x, k1)], tau_l, tau_r, mu, f_r)
                k3 = f([a + h2 * b for a, b in zip(x, k2)], tau_l, tau_r, mu, f_r)
                k4 = f([a + h * b for a, b in zip(x, k3)], tau_l, tau_r, mu, f_r)
                h6 = h / 6.0
                x = [a + h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4)]
            else:
                x = [a + h * b for a, b in zip(x, k1)]
        self.mu, self.f_r = mu, f_r
        self.state = x

    def full_state(self):
        return tuple(self.state)

    def point_d(self, d0: float) -> tuple[float, float]:
        X, Y, th = self.state[0], self.state[1], self.state[2]
        return X + d0 * math.cos(th), Y + d0 * math.sin(th)


class ReducedPlant(FullPlant):
    """Model (10): the operative constraint vy + d0 w = 0 holds exactly."""

    def __init__(self, robot: Robot, terrain, cfg: PlantConfig, d0: float, state=(0.0,) * 6, eta2_from="yaw_rate"):
        super().__init__(robot, terrain, cfg, state)
        X, Y, th, vx, vy, w = state
        self.d0 = d0
        self.state = [X, Y, th, vx, -d0 * w if eta2_from == "yaw_rate" else vy]

    def _deriv(self, x, tau_l, tau_r, mu, f_r):
        X, Y, th, e1, e2 = x
        d0, m = self.d0, self.m
        R_x, F_y, M_r = resistive_forces(self.k, e1, e2, -e2 / d0, mu, f_r, self.eps)
        c, s = math.cos(th), math.sin(th)
        return (c * e1 - s * e2, s * e1 + c * e2, -e2 / d0,
                ((tau_l + tau_r) / self.r - (m / d0) * e2 * e2 - R_x) / m,
                (self.tw * (tau_l - tau_r) / (d0 * self.r) + (m / d0) * e1 * e2 - F_y + M_r / d0) / (m + self.I / (d0 * d0)))

    def full_state(self):
        X, Y, th, e1, e2 = self.state
        return (X, Y, th, e1, e2, -e2 / self.d0)


def make_plant(scenario, terrain):
    init = scenario.initial
    state = (init.X, init.Y, init.theta, init.vx, init.vy, init.w)
    if scenario.plant.model == "reduced":
        return ReducedPlant(scenario.robot, terrain, scenario.plant, scenario.controller.d0, state,
                            scenario.controller.eta2_source)
    return FullPlant(scenario.robot, terrain, scenario.plant, state)
