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
from rtctl.terrain import ConstantSoil, GridSoil

try:   # the simulator's one compiled part; without numba the same code runs interpreted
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
    """rtctl.terrain's GridSoil.soil (bilinear, held at the edge) on the kernel's arguments."""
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
def _rk4_substeps(X, Y, th, vx, vy, w, fx_drive, mz_drive, n, h, params, x0, y0, dx, dy, nx, ny, mu_grid, fr_grid):
    """n RK4 sub-steps of h with the drive force and moment held: FullPlant._deriv and
    resistive_forces written out on scalars, in the same order of operations."""
    ka, kb, kt, krx, kff, kfr, kml, kmg, eps, m, I = params
    tanh, cos, sin = math.tanh, math.cos, math.sin
    h2, h6 = 0.5 * h, h / 6.0
    mu = f_r = 0.0
    inside = True
    for _ in range(n):
        mu, f_r, inside = _soil(X, Y, x0, y0, dx, dy, nx, ny, mu_grid, fr_grid)
        # stage 1
        sl = tanh((vx - kt * w) / eps); sr = tanh((vx + kt * w) / eps)
        sf = tanh((vy + ka * w) / eps); sb = tanh((vy - kb * w) / eps)
        c, s = cos(th), sin(th)
        d0 = vx * c - vy * s; d1 = vx * s + vy * c; d2 = w
        d3 = vy * w + (fx_drive - f_r * krx * (sl + sr)) / m
        d4 = -vx * w - mu * (kff * sf + kfr * sb) / m
        d5 = (mz_drive - (mu * kml * (sf - sb) + f_r * kmg * (sr - sl))) / I
        # stage 2
        th2 = th + h2 * d2; vx2 = vx + h2 * d3; vy2 = vy + h2 * d4; w2 = w + h2 * d5
        sl = tanh((vx2 - kt * w2) / eps); sr = tanh((vx2 + kt * w2) / eps)
        sf = tanh((vy2 + ka * w2) / eps); sb = tanh((vy2 - kb * w2) / eps)
        c, s = cos(th2), sin(th2)
        e0 = vx2 * c - vy2 * s; e1 = vx2 * s + vy2 * c; e2 = w2
        e3 = vy2 * w2 + (fx_drive - f_r * krx * (sl + sr)) / m
        e4 = -vx2 * w2 - mu * (kff * sf + kfr * sb) / m
        e5 = (mz_drive - (mu * kml * (sf - sb) + f_r * kmg * (sr - sl))) / I
        # stage 3
        th3 = th + h2 * e2; vx3 = vx + h2 * e3; vy3 = vy + h2 * e4; w3 = w + h2 * e5
        sl = tanh((vx3 - kt * w3) / eps); sr = tanh((vx3 + kt * w3) / eps)
        sf = tanh((vy3 + ka * w3) / eps); sb = tanh((vy3 - kb * w3) / eps)
        c, s = cos(th3), sin(th3)
        f0 = vx3 * c - vy3 * s; f1 = vx3 * s + vy3 * c; f2 = w3
        f3 = vy3 * w3 + (fx_drive - f_r * krx * (sl + sr)) / m
        f4 = -vx3 * w3 - mu * (kff * sf + kfr * sb) / m
        f5 = (mz_drive - (mu * kml * (sf - sb) + f_r * kmg * (sr - sl))) / I
        # stage 4
        th4 = th + h * f2; vx4 = vx + h * f3; vy4 = vy + h * f4; w4 = w + h * f5
        sl = tanh((vx4 - kt * w4) / eps); sr = tanh((vx4 + kt * w4) / eps)
        sf = tanh((vy4 + ka * w4) / eps); sb = tanh((vy4 - kb * w4) / eps)
        c, s = cos(th4), sin(th4)
        g0 = vx4 * c - vy4 * s; g1 = vx4 * s + vy4 * c; g2 = w4
        g3 = vy4 * w4 + (fx_drive - f_r * krx * (sl + sr)) / m
        g4 = -vx4 * w4 - mu * (kff * sf + kfr * sb) / m
        g5 = (mz_drive - (mu * kml * (sf - sb) + f_r * kmg * (sr - sl))) / I
        X = X + h6 * (d0 + 2.0 * e0 + 2.0 * f0 + g0)
        Y = Y + h6 * (d1 + 2.0 * e1 + 2.0 * f1 + g1)
        th = th + h6 * (d2 + 2.0 * e2 + 2.0 * f2 + g2)
        vx = vx + h6 * (d3 + 2.0 * e3 + 2.0 * f3 + g3)
        vy = vy + h6 * (d4 + 2.0 * e4 + 2.0 * f4 + g4)
        w = w + h6 * (d5 + 2.0 * e5 + 2.0 * f5 + g5)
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
