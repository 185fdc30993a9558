"""Operating the trajectory: where it is anchored, and how its time runs (pure core: no I/O,
no clock; every call carries its time).

The law samples the reference at *run time* t (seconds since START). :class:`OperatedTrajectory`
maps it to the configured trajectory's own time tau through a :class:`Timeline` whose rate
s = dtau/dt moves between 0 (held) and 1 (running) along a quintic smoothstep, so that the
reference's velocity, acceleration and jerk -- the law's feed-forward up to the third derivative
-- stay continuous through START from rest, HOLD and RESUME:

    z(t) = z_d(tau),  z' = z_d' s,  z'' = z_d'' s^2 + z_d' s',  z''' = z_d''' s^3 + 3 z_d'' s s' + z_d' s''.

With ``anchor: start_pose`` the trajectory is moved and turned so that it begins at point D of
the pose where START was given, heading along the robot's heading.
"""
from __future__ import annotations

import math


def _h(x: float) -> tuple[float, float, float, float]:
    """The quintic smoothstep h on [0, 1] (h, h', h'' zero-slope ends) and its integral H."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0, 0.5 + (x - 1.0)
    x2 = x * x
    h = x2 * x * (10.0 - 15.0 * x + 6.0 * x2)
    dh = 30.0 * x2 * (1.0 - x) ** 2
    ddh = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x)
    H = x2 * x2 * (2.5 - 3.0 * x + x2)
    return h, dh, ddh, H


class Timeline:
    """tau(t) with rate s(t) in [0, 1]: segments of constant rate joined by smoothstep ramps."""

    __slots__ = ("t0", "tau0", "s0", "s1", "T")

    def __init__(self, rate: float = 1.0):
        self.t0, self.tau0, self.s0, self.s1, self.T = 0.0, 0.0, rate, rate, 0.0

    def at(self, t: float) -> tuple[float, float, float, float]:
        """(tau, s, ds/dt, d2s/dt2) at run time t."""
        u = t - self.t0
        ds = self.s1 - self.s0
        if self.T <= 0.0 or ds == 0.0:
            return self.tau0 + self.s1 * u, self.s1, 0.0, 0.0
        T = self.T
        h, dh, ddh, H = _h(u / T)
        if u >= T:   # past the ramp: the new rate, tau continuing from the ramp's end
            return self.tau0 + self.s0 * T + ds * T * 0.5 + self.s1 * (u - T), self.s1, 0.0, 0.0
        return self.tau0 + self.s0 * u + ds * T * H, self.s0 + ds * h, ds * dh / T, ds * ddh / (T * T)

    def ramp(self, t: float, rate: float, duration: float) -> None:
        """From run time t, move the rate to ``rate`` over ``duration`` seconds."""
        tau, s, _, _ = self.at(t)
        self.t0, self.tau0, self.s0, self.s1, self.T = t, tau, s, rate, max(duration, 0.0)

    def settled(self, t: float) -> bool:
        """The last ramp is over."""
        return t - self.t0 >= self.T

    @property
    def rate(self) -> float:
        """The rate being ramped to (0: held or holding)."""
        return self.s1


def ramp_time(speed: float, accel: float, minimum: float) -> float:
    """A smoothstep ramp long enough that a reference moving at ``speed`` changes speed by at
    most ``accel`` (m/s^2): the peak of h' is 15/8."""
    return max(minimum, 1.875 * abs(speed) / accel)


class OperatedTrajectory:
    """A trajectory as the operator runs it: ``sample(t)`` at run time t, through the timeline,
    in the anchor's frame. ``base``: anything with ``sample(tau)`` (the 8-tuple of
    rtctl.trajectory) and ``t_end`` (None: endless)."""

    def __init__(self, base):
        self.base = base
        self.timeline = Timeline()
        self.c, self.s, self.ox, self.oy, self.px, self.py = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0   # identity
        self.plain = True       # world-anchored, time as is: sample is the base's own

    def restart(self, base, rate: float) -> None:
        """A new run of ``base`` from its start, at ``rate`` (0: from rest, then ``ramp``)."""
        self.base, self.timeline = base, Timeline(rate)
        self.c, self.s, self.ox, self.oy, self.px, self.py = 1.0, 0.0, 0.0, 0.0, 0.0, 0.0
        self.plain = False

    def ramp(self, t: float, rate: float, duration: float) -> None:
        """The timeline's rate to ``rate`` (1 run, 0 hold) over ``duration`` from run time t."""
        self.timeline.ramp(t, rate, duration)
        self.plain = False

    @property
    def t_end(self):
        return self.base.t_end

    def anchor(self, X: float, Y: float, theta: float, d0: float) -> None:
        """Move and turn the trajectory so that it starts at point D of the pose (X, Y, theta),
        its initial direction along theta."""
        r = self.base.sample(0.0)
        heading = self.start_heading()
        rot = theta - heading
        self.c, self.s = math.cos(rot), math.sin(rot)
        self.ox, self.oy = r[0], r[1]                          # turned about the start point ...
        self.px, self.py = X + d0 * math.cos(theta), Y + d0 * math.sin(theta)   # ... put at D
        self.plain = False

    def shift_to(self, t: float, x: float, y: float) -> None:
        """Move the trajectory (not turn it) so that at run time t it passes through (x, y): a
        RESUME continues from where the hold left point D."""
        r = self.sample(t)
        self.px += x - r[0]
        self.py += y - r[1]
        self.plain = False

    def start_heading(self) -> float:
        """The direction the trajectory leaves its start in: of its first non-zero derivative."""
        r = self.base.sample(0.0)
        for i in (2, 4, 6):
            if math.hypot(r[i], r[i + 1]) > 1e-9:
                return math.atan2(r[i + 1], r[i])
        q = self.base.sample(1e-3)      # at rest with all derivatives zero: where it goes first
        return math.atan2(q[1] - r[1], q[0] - r[0])

    def sample(self, t: float):
        if self.plain:
            return self.base.sample(t)
        tau, s, sd, sdd = self.timeline.at(t)
        x, y, vx, vy, ax, ay, jx, jy = self.base.sample(tau)
        # chain rule through tau(t)
        vx, vy, ax, ay, jx, jy = (vx * s, vy * s, ax * s * s + vx * sd, ay * s * s + vy * sd,
                                  jx * s ** 3 + 3.0 * ax * s * sd + vx * sdd, jy * s ** 3 + 3.0 * ay * s * sd + vy * sdd)
        c, sn = self.c, self.s
        dx, dy = x - self.ox, y - self.oy
        return (self.px + c * dx - sn * dy, self.py + sn * dx + c * dy,
                c * vx - sn * vy, sn * vx + c * vy, c * ax - sn * ay, sn * ax + c * ay,
                c * jx - sn * jy, sn * jx + c * jy)

    def path(self, duration: float, step: float = 0.25) -> list[tuple[float, float]]:
        """The path as the robot is to drive it (in the anchor's frame), every ``step`` of the
        trajectory's own time up to its end (or ``duration``): what the 3D view draws."""
        end = self.base.t_end if self.base.t_end is not None else duration
        c, sn = self.c, self.s
        out = []
        for k in range(int(end / step) + 1):
            x, y = self.base.sample(k * step)[:2]
            dx, dy = x - self.ox, y - self.oy
            out.append((self.px + c * dx - sn * dy, self.py + sn * dx + c * dy))
        return out

    def tau(self, t: float) -> float:
        return self.timeline.at(t)[0]

    def speed(self, t: float) -> float:
        r = self.sample(t)
        return math.hypot(r[2], r[3])


# Gains of the stand-still law (1/s, 1/s^2): critically damped at 2 rad/s along the heading,
# the yaw rate damped at 4 /s. Slow on purpose: it only has to stop the robot and keep it there.
HOLD_KP, HOLD_KV, HOLD_KW = 4.0, 4.0, 4.0
# Below this reference speed (m/s) the hold takes over from the tracking law: the law's dynamic
# extension xi = eta1 is singular at rest (it would orbit point D), the hold is not.
HOLD_SPEED = 0.25
HOLD_BLEND_S = 0.3    # s, the law's torque blended into the hold's (no step at the switch)


def hold_torques(robot, state, target, d0: float) -> tuple[tuple[float, float, float, float], float, float]:
    """The stand-still law: motor torques (FL, FR, RR, RL) that bring the robot to rest with
    point D on ``target`` along its heading and no yaw rate, from the estimate ``state`` (X, Y,
    theta, vx, vy, w); returns them with D's error (e1, e2) to the target in the world frame."""
    X, Y, th, vx, _, w = state
    c, s = math.cos(th), math.sin(th)
    e1, e2 = target[0] - (X + d0 * c), target[1] - (Y + d0 * s)
    along = e1 * c + e2 * s
    force = robot.m * (HOLD_KP * along - HOLD_KV * vx)         # N, along the heading
    moment = -robot.I * HOLD_KW * w                             # N m, about G
    total, diff = robot.r * force, robot.r * moment / robot.t   # tau_R + tau_L, tau_R - tau_L
    lim = robot.motor_torque_limit
    left = max(-lim, min(lim, 0.25 * (total - diff)))
    right = max(-lim, min(lim, 0.25 * (total + diff)))
    return (left, right, right, left), e1, e2
