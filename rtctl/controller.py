"""The paper's tracking law as a pure core: given time and state, return motor torques.

Per tick (period T, the configured rate):

1. pseudo-velocities: eta1 = vx; eta2 = -d0 w (default) or vy;
2. output z (14) of point D and its derivatives from (q, eta, xi);
3. stabilizer (19) or (22) -> jerk command r, with the reference jerk z_d''' as feed-forward;
4. dynamic extension (18), corrected per docs/physics.md erratum 2 (eta1 eta2^2 / d0^2):
   xi' = v1 = cos(th) r1 + sin(th) r2 + eta1 eta2^2 / d0^2, u1 = xi,
   u2 = (d0/eta1)(sin(th) r1 - cos(th) r2) - (2/eta1) xi eta2;
   1/eta1 is regularized below eta1_min (eta1 / eta1_min^2) so that a start from rest works;
5. static feedback (12), corrected per erratum 1 (the sign of the B term), with the terrain
   compensation R_x, F_y, M_r evaluated from mu_hat, f_r_hat on the measured body velocities
   (vx, vy, w): the wheels feel their real velocities, not the constrained ones. Evaluating
   them on the constrained velocities (eta1, eta2, -eta2/d0) instead makes the paper
   scenario diverge at t = 12 s even on soil equal to the estimates (README, "terrain
   compensation"); on the reduced plant the two are the same;
6. each side torque is split equally over its two motors and saturated per motor;
7. anti-windup: on a saturated tick the stabilizer's integrators are held; when saturation is
   sustained (more than half of the last ``anti_windup_tau``), xi is pulled towards the
   acceleration u1 that the saturated torques actually command.

xi is integrated by forward Euler (u1 = xi_k is held over the tick by the drives' zero-order
hold, so xi_{k+1} = xi_k + T v1_k). No clock, no I/O, no logging: the loop owns those.
The returned :class:`ControlOutput` is a new object every tick and never changed afterwards
(one allocation; the flight recorder keeps it as it is and turns it into a record in its
writer thread, after the tick).
"""
from __future__ import annotations

import math

from .config import Controller as ControllerConfig, Robot
from .model import ForceCoefficients, resistive_forces
from .stabilizer import LinearStabilizer, RobustStabilizer


class ControlOutput:
    """Commands and diagnostics of one tick (SI units; motors FL, FR, RR, RL); not changed
    once returned. ``ControlOutput()`` is the idle output: zeros, no torque."""

    __slots__ = ("t", "ref", "z1", "z2", "e1", "e2", "ev1", "ev2", "ea1", "ea2", "eta1", "eta2",
                 "xi", "u1", "u2", "v1", "v2", "r1", "r2", "tau_left_raw", "tau_right_raw",
                 "tau_left", "tau_right", "motor_torque", "saturated", "anti_windup", "singular")

    def __init__(self):
        for name in self.__slots__:
            setattr(self, name, 0.0)
        self.ref = (0.0,) * 8
        self.motor_torque = (0.0, 0.0, 0.0, 0.0)
        self.saturated = self.anti_windup = self.singular = False

    @classmethod
    def idle(cls, t: float, motor_torque: tuple) -> "ControlOutput":
        """The output of a tick without the law (waiting, stopping): zeros at time t, and the
        torque actually commanded."""
        out = cls()
        out.t, out.motor_torque = t, tuple(motor_torque)
        return out


class TrackingController:
    def __init__(self, robot: Robot, cfg: ControllerConfig, trajectory, xi0: float = 0.0):
        self.cfg, self.traj = cfg, trajectory
        self.T = cfg.period
        self.d0 = cfg.d0
        self.m, self.I, self.r, self.tw = robot.m, robot.I, robot.r, robot.t
        self.limit = robot.motor_torque_limit
        self.k = ForceCoefficients.of(robot)
        self.mu_hat, self.fr_hat, self.eps = cfg.mu_hat, cfg.f_r_hat, cfg.sign_eps
        self.use_yaw = cfg.eta2_source == "yaw_rate"
        self.comp_measured = cfg.compensation == "measured"
        self.eta1_min = cfg.eta1_min
        self.aw_k = min(1.0, self.T / cfg.anti_windup_tau)
        self.linear = cfg.stabilizer == "linear"
        self.stab = LinearStabilizer(cfg.linear) if self.linear else RobustStabilizer(cfg.robust, self.T)
        # stabilizer_state(): its state after the last step; the stabilizer's own bound method,
        # so that the flight record's hand-off makes one call, not a chain of them
        self.stabilizer_state = self.stab.state
        self.out = ControlOutput()
        self.disturbance = [0.0, 0.0]   # eps_hat of (21), set by the enhanced variant's observer
        self.xi0 = xi0
        self.reset(xi0)

    def reset(self, xi0: float | None = None) -> None:
        self.xi = self.xi0 if xi0 is None else xi0
        self.sat_level = 0.0
        self.stab.reset()

    def step(self, t: float, X: float, Y: float, th: float, vx: float, vy: float, w: float) -> ControlOutput:
        d0, m = self.d0, self.m
        ref = self.traj.sample(t)
        xd, yd, vxd, vyd, axd, ayd, jxd, jyd = ref
        c, s = math.cos(th), math.sin(th)
        eta1 = vx
        eta2 = -d0 * w if self.use_yaw else vy
        xi = self.xi
        # output (14) and its derivatives in terms of (q, eta, xi)
        z1, z2 = X + d0 * c, Y + d0 * s
        zd1, zd2 = c * eta1, s * eta1
        k12 = eta1 * eta2 / d0
        zdd1, zdd2 = xi * c + k12 * s, xi * s - k12 * c
        e1, e2 = xd - z1, yd - z2
        ev1, ev2 = vxd - zd1, vyd - zd2
        ea1, ea2 = axd - zdd1, ayd - zdd2
        if self.linear:
            g = self.stab
            r1 = jxd + g.ka * ea1 + g.kv * ev1 + g.kp * e1
            r2 = jyd + g.ka * ea2 + g.kv * ev2 + g.kp * e2
        else:
            g = self.stab
            y1, y2 = g.step(g.kv * ev1 + g.kp * e1, g.kv * ev2 + g.kp * e2)
            r1, r2 = jxd + y1, jyd + y2
        # dynamic extension (18), erratum 2
        v1 = c * r1 + s * r2 + eta1 * eta2 * eta2 / (d0 * d0)
        singular = abs(eta1) < self.eta1_min
        inv1 = eta1 / (self.eta1_min * self.eta1_min) if singular else 1.0 / eta1
        u1 = xi
        u2 = d0 * inv1 * (s * r1 - c * r2) - 2.0 * inv1 * xi * eta2
        # static feedback (12), erratum 1, with the terrain compensation
        if self.comp_measured:
            R_x, F_y, M_r = resistive_forces(self.k, vx, vy, w, self.mu_hat, self.fr_hat, self.eps)
        else:
            R_x, F_y, M_r = resistive_forces(self.k, eta1, eta2, -eta2 / d0, self.mu_hat, self.fr_hat, self.eps)
        # the disturbance estimate of (21), zero in the paper variant: u - eps_hat is commanded
        dist = self.disturbance
        A = m * (u1 - dist[0]) + (m / d0) * eta2 * eta2 + R_x
        B = (m + self.I / (d0 * d0)) * (u2 - dist[1]) - (m / d0) * eta1 * eta2 + F_y - M_r / d0
        ra = 0.5 * self.r * A
        rb = self.r * d0 / (2.0 * self.tw) * B
        tau_l, tau_r = ra + rb, ra - rb
        lim = self.limit
        ml, mr = 0.5 * tau_l, 0.5 * tau_r
        ml_s = lim if ml > lim else (-lim if ml < -lim else ml)
        mr_s = lim if mr > lim else (-lim if mr < -lim else mr)
        saturated = ml_s != ml or mr_s != mr
        anti_windup = saturated and self.cfg.anti_windup
        xi_next = xi + self.T * v1
        if self.cfg.anti_windup:
            # Conditional integration: a saturated tick does not move the stabilizer's integrators.
            # xi is pulled to the acceleration the saturated torques command only as far as the
            # saturation is sustained: sigma is the saturated share of the last anti_windup_tau
            # seconds, and the pull max(0, 2 sigma - 1) is zero until half of that window
            # saturated. Resetting xi on every saturated tick made noise, which saturates the
            # steering side on scattered ticks, drift xi (each clipped tick lowers the
            # longitudinal acceleration) until the paper's law diverged (docs/control-law.md).
            sigma = self.sat_level = self.sat_level + self.aw_k * (float(saturated) - self.sat_level)
            if saturated:
                self.stab.hold()
                pull = 2.0 * sigma - 1.0
                if pull > 0.0:
                    A_sat = 2.0 * (ml_s + mr_s) / self.r
                    xi_sat = (A_sat - (m / d0) * eta2 * eta2 - R_x) / m + dist[0]
                    xi_next += pull * (xi_sat - xi_next)
        self.xi = xi_next
        # a new output each tick, every slot set below (no __init__: the tick's one allocation)
        self.out = out = ControlOutput.__new__(ControlOutput)
        out.motor_torque = (ml_s, mr_s, mr_s, ml_s)
        out.t, out.ref = t, ref
        out.z1, out.z2, out.e1, out.e2, out.ev1, out.ev2, out.ea1, out.ea2 = z1, z2, e1, e2, ev1, ev2, ea1, ea2
        out.eta1, out.eta2, out.xi, out.u1, out.u2, out.v1, out.v2, out.r1, out.r2 = eta1, eta2, xi, u1, u2, v1, u2, r1, r2
        out.tau_left_raw, out.tau_right_raw = tau_l, tau_r
        out.tau_left, out.tau_right = 2.0 * ml_s, 2.0 * mr_s
        out.saturated, out.anti_windup, out.singular = saturated, anti_windup, singular
        return out
