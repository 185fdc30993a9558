"""The skid-steer model shared by the plant and the controller's terrain compensation.

Equations (1), (3)-(5) of the paper with a regularized sign, in the frame of docs/physics.md
(body x forward, y left, theta counter-clockwise). Pure functions of their arguments.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .config import Robot



def wheel_odometry(left: float, right: float, r: float, t: float) -> tuple[float, float]:
    """(vx, w) from the left and right wheel speeds (rad/s) of wheels of radius ``r`` on a half
    track ``t``: the no-slip kinematics, which is what odometry can know."""
    return r * (left + right) / 2, r * (right - left) / (2 * t)


def wrap_angle(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi

@dataclass(frozen=True)
class ForceCoefficients:
    """Load-sharing constants of (3)-(5), computed once from the robot data."""

    a: float
    b: float
    t: float
    rx: float      # f_r multiplier of R_x: m g / 2
    fy_front: float  # mu multiplier of sgn(y1'): m g b / (a + b)
    fy_rear: float   # mu multiplier of sgn(y3'): m g a / (a + b)
    mr_lat: float  # mu multiplier of (sgn y1' - sgn y3'): a b m g / (a + b)
    mr_long: float  # f_r multiplier of (sgn x2' - sgn x1'): t m g / 2

    @classmethod
    def of(cls, robot: Robot) -> "ForceCoefficients":
        mg = robot.m * robot.g
        ab = robot.a + robot.b
        return cls(robot.a, robot.b, robot.t, mg / 2, mg * robot.b / ab, mg * robot.a / ab,
                   robot.a * robot.b * mg / ab, robot.t * mg / 2)


def resistive_forces(k: ForceCoefficients, vx: float, vy: float, w: float, mu: float, f_r: float, eps: float):
    """(R_x, F_y, M_r) of equations (3)-(5), sgn(v) regularized as tanh(v / eps).

    Wheel velocities (1): left x1' = vx - t w, right x2' = vx + t w, front y1' = vy + a w,
    rear y3' = vy - b w. Every term opposes its wheel's velocity, so the friction power
    R_x vx + F_y vy + M_r w = sum F_z (f_r |x_i'| + mu |y_i'|) (regularized) is never negative.
    """
    tanh = math.tanh
    sl = tanh((vx - k.t * w) / eps)
    sr = tanh((vx + k.t * w) / eps)
    sf = tanh((vy + k.a * w) / eps)
    sb = tanh((vy - k.b * w) / eps)
    R_x = f_r * k.rx * (sl + sr)
    F_y = mu * (k.fy_front * sf + k.fy_rear * sb)
    M_r = mu * k.mr_lat * (sf - sb) + f_r * k.mr_long * (sr - sl)
    return R_x, F_y, M_r
