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
import os

from rtctl.config import Robot
from rtctl.model import ForceCoefficients, resistive_forces

from .config import Plant as PlantConfig
from .terrain import ConstantSoil, GridSoil

try:   # the simulator's one compiled part; without numba the same code runs interpreted
    if os.environ.get("NUMBA_DISABLE_JIT") == "1":   # numba's own switch; then not even imported
        raise ImportError("NUMBA_DISABLE_JIT=1")
    from numba import njit
    import numpy as np
    _table = lambda rows: np.array(rows, dtype=np.float64)
except ImportError:  # pragma: no cover - exercised where numba is absent
    def njit(*args, **kwargs):
        return args[0] if args and callable(args[0]) else (lambda f: f)
    _table = lambda rows: [list(r) for r in rows]


def _grid_args(terrain):
    """The soil as the RK4 kernel reads it (x0, y0, dx, dy, nx, ny, mu, f_r); None for a soil
    of another kind (the events' soil patches), which takes the generic path."""
    if type(terrain) is GridSoil:
        t = terrain
        return (t.x0, t.y0, t.dx, t.dy, t.nx, t.ny, _table(t.mu), _table(t.f_r))
    if type(terrain) is ConstantSoil:   # a 1 x 1 "grid": nx = ny = 0 marks it
        return (0.0, 0.0, 1.0, 1.0, 0, 0, _table([[terrain.mu]]), _table([[terrain.f_r]]))
    return None


@njit(cache=True)
def _soil(X, Y, x0, y0, dx, dy, nx, ny, mu, fr):
    """terrain.GridSoil.soil (bilinear, held at the edge) on the kernel's arguments."""
    if nx == 0:
        return mu[0][0], fr[0][0], True
    fx = (X - x0) / dx
    fy = (Y - y0) / dy
    inside = 0.0 <= fx <= nx - 1 and 0.0 <= fy <= ny - 1
    if not inside:
        fx = min(max(fx, 0.0), nx - 1.0)
        fy = min(max(fy, 0.0), ny - 1.0)
    ix = min(int(fx), nx - 2)
    iy = min(int(fy), ny - 2)
    sx, sy = fx - ix, fy - iy
    w00, w01, w10, w11 = (1 - sx) * (1 - sy), sx * (1 - sy), (1 - sx) * sy, sx * sy
    m0, m1 = mu[iy], mu[iy + 1]
    f0, f1 = fr[iy], fr[iy + 1]
    mu_ = w00 * m0[ix] + w01 * m0[ix + 1] + w10 * m1[ix] + w11 * m1[ix + 1]
    fr_ = w00 * f0[ix] + w01 * f0[ix + 1] + w10 * f1[ix] + w11 * f1[ix + 1]
    return mu_, fr_, inside


@njit(cache=True)
def _deriv(th, vx, vy, w, fx_drive, mz_drive, mu, f_r, params):
    """(X', Y', th', vx', vy', w') of FullPlant._deriv and resistive_forces on scalars, in the
    same order of operations (so the same results to the bit)."""
    ka, kb, kt, krx, kff, kfr, kml, kmg, eps, m, I = params
    sl = math.tanh((vx - kt * w) / eps)
    sr = math.tanh((vx + kt * w) / eps)
    sf = math.tanh((vy + ka * w) / eps)
    sb = math.tanh((vy - kb * w) / eps)
    c, s = math.cos(th), math.sin(th)
    return (vx * c - vy * s, vx * s + vy * c, w,
            vy * w + (fx_drive - f_r * krx * (sl + sr)) / m,
            -vx * w - mu * (kff * sf + kfr * sb) / m,
            (mz_drive - (mu * kml * (sf - sb) + f_r * kmg * (sr - sl))) / I)


@njit(cache=True)
def _rk4_substeps(X, Y, th, vx, vy, w, fx_drive, mz_drive, n, h, params, x0, y0, dx, dy, nx, ny, mu_grid, fr_grid):
    """n RK4 sub-steps of h with the drive force and moment held, the soil looked up once a
    sub-step (X and Y do not enter the derivative)."""
    h2, h6 = 0.5 * h, h / 6.0
    mu = f_r = 0.0
    inside = True
    for _ in range(n):
        mu, f_r, inside = _soil(X, Y, x0, y0, dx, dy, nx, ny, mu_grid, fr_grid)
        d = _deriv(th, vx, vy, w, fx_drive, mz_drive, mu, f_r, params)
        e = _deriv(th + h2 * d[2], vx + h2 * d[3], vy + h2 * d[4], w + h2 * d[5], fx_drive, mz_drive, mu, f_r, params)
        f = _deriv(th + h2 * e[2], vx + h2 * e[3], vy + h2 * e[4], w + h2 * e[5], fx_drive, mz_drive, mu, f_r, params)
        g = _deriv(th + h * f[2], vx + h * f[3], vy + h * f[4], w + h * f[5], fx_drive, mz_drive, mu, f_r, params)
        X = X + h6 * (d[0] + 2.0 * e[0] + 2.0 * f[0] + g[0])
        Y = Y + h6 * (d[1] + 2.0 * e[1] + 2.0 * f[1] + g[1])
        th = th + h6 * (d[2] + 2.0 * e[2] + 2.0 * f[2] + g[2])
        vx = vx + h6 * (d[3] + 2.0 * e[3] + 2.0 * f[3] + g[3])
        vy = vy + h6 * (d[4] + 2.0 * e[4] + 2.0 * f[4] + g[4])
        w = w + h6 * (d[5] + 2.0 * e[5] + 2.0 * f[5] + g[5])
    return X, Y, th, vx, vy, w, mu, f_r, inside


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
        k = self.k
        self._params = (k.a, k.b, k.t, k.rx, k.fy_front, k.fy_rear, k.mr_lat, k.mr_long, self.eps, self.m, self.I)
        # the soil for the compiled RK4 kernel; None takes the generic path
        self._grid = _grid_args(terrain) if cfg.integrator == "rk4" else None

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
        if self._grid is not None:
            X, Y, th, vx, vy, w, self.mu, self.f_r, self.on_terrain = _rk4_substeps(
                *self.state, (tau_l + tau_r) / self.r, self.tw * (tau_r - tau_l) / self.r, n, h, self._params, *self._grid)
            self.state = [X, Y, th, vx, vy, w]
            return
        # the generic path: Euler, the reduced model, or a soil of the caller's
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
        self._grid = None     # its own _deriv: the generic path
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
    """The scenario's plant: the robot of ``plant.robot`` (the controller's ``robot`` where it
    says nothing), so a payload or a wrong geometry is a plant the model does not match."""
    init = scenario.initial
    state = (init.X, init.Y, init.theta, init.vx, init.vy, init.w)
    robot = scenario.plant_robot
    if scenario.plant.model == "reduced":
        return ReducedPlant(robot, terrain, scenario.plant, scenario.controller.d0, state,
                            scenario.controller.eta2_source)
    return FullPlant(robot, terrain, scenario.plant, state)
