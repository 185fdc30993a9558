"""Desired trajectories of point D, each with its first three derivatives in closed form.

``sample(t)`` returns the 8-tuple (x, y, vx, vy, ax, ay, jx, jy): z_d, z_d', z_d'', z_d'''.
The jerk z_d''' is the feed-forward of the stabilizers.
"""
from __future__ import annotations

import bisect
import math

import numpy as np

from .config import Robot, Trajectory as TrajectoryConfig
from .configio import FieldError


class Polynomial:
    """z_d(t) = sum c_k t^k per axis (the paper's timing law is of this kind)."""

    def __init__(self, cx, cy, t_end=None):
        self.t_end = t_end
        self._c = [self._derivs(list(cx)), self._derivs(list(cy))]

    @staticmethod
    def _derivs(c):
        out = [c]
        for _ in range(3):
            c = [k * c[k] for k in range(1, len(c))] or [0.0]
            out.append(c)
        return [tuple(reversed(d)) for d in out]  # highest power first, for Horner

    def sample(self, t):
        res = []
        for axis in self._c:
            vals = []
            for coeffs in axis:
                acc = 0.0
                for c in coeffs:
                    acc = acc * t + c
                vals.append(acc)
            res.append(vals)
        (x, vx, ax, jx), (y, vy, ay, jy) = res
        return (x, y, vx, vy, ax, ay, jx, jy)


class CubicSpline:
    """C2 cubic spline through timed waypoints with clamped end velocities.

    The third derivative is piecewise constant (a jump at each knot): what a cubic spline is.
    Before the first knot and after the last the spline is held at its end state.
    """

    def __init__(self, waypoints, v0=(0.0, 0.0), v1=(0.0, 0.0)):
        wp = np.asarray(waypoints, dtype=float)
        self.knots = wp[:, 0].tolist()
        self.t_end = self.knots[-1]
        self._seg = []  # per segment: (t0, h, x-coeffs, y-coeffs) with p(s) = a + b s + c s^2 + d s^3
        coeffs = [self._fit(wp[:, 0], wp[:, k], v0[k - 1], v1[k - 1]) for k in (1, 2)]
        for i in range(len(wp) - 1):
            self._seg.append((self.knots[i], coeffs[0][i], coeffs[1][i]))

    @staticmethod
    def _fit(t, y, d0, dn):
        n = len(t)
        h = np.diff(t)
        A = np.zeros((n, n))
        rhs = np.zeros(n)
        # Clamped end conditions on the first derivative; C2 continuity at inner knots.
        A[0, 0], A[0, 1] = 2 * h[0], h[0]
        rhs[0] = 6 * ((y[1] - y[0]) / h[0] - d0)
        A[-1, -2], A[-1, -1] = h[-1], 2 * h[-1]
        rhs[-1] = 6 * (dn - (y[-1] - y[-2]) / h[-1])
        for i in range(1, n - 1):
            A[i, i - 1], A[i, i], A[i, i + 1] = h[i - 1], 2 * (h[i - 1] + h[i]), h[i]
            rhs[i] = 6 * ((y[i + 1] - y[i]) / h[i] - (y[i] - y[i - 1]) / h[i - 1])
        M = np.linalg.solve(A, rhs)  # second derivatives at the knots
        out = []
        for i in range(n - 1):
            a = y[i]
            b = (y[i + 1] - y[i]) / h[i] - h[i] * (2 * M[i] + M[i + 1]) / 6
            c = M[i] / 2
            d = (M[i + 1] - M[i]) / (6 * h[i])
            out.append((float(a), float(b), float(c), float(d)))
        return out

    def sample(self, t):
        if t <= self.knots[0]:
            i, s = 0, 0.0
        elif t >= self.t_end:
            i = len(self._seg) - 1
            s = self.t_end - self._seg[i][0]
        else:
            i = bisect.bisect_right(self.knots, t) - 1
            s = t - self._seg[i][0]
        _, (a, b, c, d), (e, f, g, h) = self._seg[i]
        return (a + s * (b + s * (c + s * d)), e + s * (f + s * (g + s * h)),
                b + s * (2 * c + 3 * d * s), f + s * (2 * g + 3 * h * s),
                2 * c + 6 * d * s, 2 * g + 6 * h * s, 6 * d, 6 * h)


class Circle:
    """Uniform motion on a circle; speed < 0 runs clockwise."""

    def __init__(self, center, radius, speed, phase=0.0):
        self.t_end = None
        self.cx, self.cy = center
        self.R, self.om, self.phase = radius, speed / radius, phase

    def sample(self, t):
        R, om = self.R, self.om
        a = om * t + self.phase
        c, s = math.cos(a), math.sin(a)
        return (self.cx + R * c, self.cy + R * s, -R * om * s, R * om * c,
                -R * om * om * c, -R * om * om * s, R * om ** 3 * s, -R * om ** 3 * c)


class FigureEight:
    """Lemniscate of Gerono: x = A sin(om t), y = B sin(om t) cos(om t)."""

    def __init__(self, center, size, period):
        self.t_end = None
        self.cx, self.cy = center
        self.A, self.B = size
        self.om = 2 * math.pi / period

    def sample(self, t):
        A, B, om = self.A, self.B / 2, self.om  # y = (B/2) sin(2 om t)
        s1, c1 = math.sin(om * t), math.cos(om * t)
        s2, c2 = math.sin(2 * om * t), math.cos(2 * om * t)
        w2 = 2 * om
        return (self.cx + A * s1, self.cy + B * s2,
                A * om * c1, B * w2 * c2,
                -A * om ** 2 * s1, -B * w2 ** 2 * s2,
                -A * om ** 3 * c1, -B * w2 ** 3 * c2)


def make_trajectory(cfg: TrajectoryConfig):
    if cfg.kind == "polynomial":
        return Polynomial(cfg.x, cfg.y, cfg.t_end)
    if cfg.kind == "spline":
        return CubicSpline(cfg.waypoints, cfg.start_velocity, cfg.end_velocity)
    if cfg.kind == "circle":
        return Circle(cfg.center, cfg.radius, cfg.speed, cfg.phase)
    return FigureEight(cfg.center, cfg.size, cfg.period)


def peak_speed(traj, duration: float, step: float = 0.005) -> tuple[float, float]:
    """(peak speed of D, time of the peak), sampled every ``step`` seconds."""
    best, t_best = 0.0, 0.0
    n = int(duration / step) + 1
    for k in range(n):
        t = k * step
        s = traj.sample(t)
        v = math.hypot(s[2], s[3])
        if v > best:
            best, t_best = v, t
    return best, t_best


def check_feasible(traj, robot: Robot, duration: float) -> None:
    """Refuse a trajectory faster than the robot can drive (FieldError naming peak and time)."""
    v, t = peak_speed(traj, duration)
    if v > robot.top_speed:
        raise FieldError("kind", f"peak speed {v:.3f} m/s at t = {t:.2f} s",
                         f"a trajectory the robot can follow: at most robot.top_speed = {robot.top_speed} m/s")
