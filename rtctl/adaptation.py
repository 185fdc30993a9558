"""Online estimates of what the model gets wrong: the soil's mu and f_r, the robot's m and I.

The Coulomb structure of the resistive forces (3)-(5) is known; only their coefficients are
not, and a payload changes m and I. The body dynamics (docs/physics.md) are linear in

    p = (m, I, m f_r, m mu)

with the regressor built from the measured body velocities and the regularized signs:

    m (vx' - vy w) + (m f_r) g/2 (sl + sr)                          = (tau_L + tau_R) / r
    m (vy' + vx w) + (m mu) g (b sf + a sb) / (a + b)                = 0
    I w' + (m f_r) t g/2 (sr - sl) + (m mu) g a b / (a + b) (sf - sb) = t (tau_R - tau_L) / r

(sl, sr, sf, sb: tanh of the left, right, front and rear wheel velocities over sign_eps). No
acceleration is differentiated: both sides pass through the same filter F(s) = 1 / (tau s + 1)^2,
two first-order stages, and s F(s) v = (F1 v - F v) / tau with F1 the first stage (the
filtered-regressor method). The second order matters: with one stage the derivative is
(v - F1 v) / tau and a velocity's noise reaches the regressor unfiltered, which biases least
squares towards zero (errors in variables: m ran to its lower bound under 2 mm/s of noise). The
three equations update p by recursive least squares with exponential forgetting (memory_s),
the covariance bounded and p projected onto physical bounds after each update.

Guards, so that nothing drifts when nothing is measured: no update below ``min_speed`` (at
rest the signs are undefined and nothing is excited); the lateral and yaw equations only while
the front or rear wheels slide sideways faster than ``slip_min`` (straight driving says nothing
about mu or I, and velocity noise must not look like sliding); and each equation updates only
while its regressor carries more than a small share of its prior information (persistence of
excitation); forgetting acts only when an update happens, so a robot standing still keeps its
estimates and their covariance.

Torques and measurements must be aligned: a measurement taken at t_m is explained by the
torques applied then, not by those of now (the estimates can be 150 ms old). The caller gives
the torques it commanded (after saturation) with their time; the estimator keeps a short
history and takes the one in effect at t_m.

Pure: no clock, no I/O; time is given. The law reads ``m``, ``I`` and the effective soil
coefficients ``mu_eff`` = p4 / m_model, ``f_r_eff`` = p3 / m_model, which make the model's
load-sharing constants (computed with m_model) give the estimated forces.
"""
from __future__ import annotations

import collections
import math


class ParameterEstimator:
    """RLS on the filtered skid-steer regressor; see the module docstring."""

    def __init__(self, robot, cfg, sign_eps: float, mu0: float, f_r0: float, history_s: float = 1.0,
                 period: float = 0.002):
        self.cfg = cfg
        self.eps = sign_eps
        self.a, self.b, self.t, self.r, self.g = robot.a, robot.b, robot.t, robot.r, robot.g
        self.m_model, self.I_model = robot.m, robot.I
        self.tau = cfg.filter_tau
        m_lo, m_hi = cfg.m_range[0] * robot.m, cfg.m_range[1] * robot.m
        self.bounds = ((m_lo, m_hi), (cfg.I_range[0] * robot.I, cfg.I_range[1] * robot.I),
                       (cfg.f_r_range[0] * m_lo, cfg.f_r_range[1] * m_hi), (cfg.mu_range[0] * m_lo, cfg.mu_range[1] * m_hi))
        # the prior: the configured model, with a spread of a quarter of each range
        self.p0 = (robot.m, robot.I, robot.m * f_r0, robot.m * mu0)
        self.P0 = [((hi - lo) / 4.0) ** 2 for lo, hi in self.bounds]
        self.torques = collections.deque(maxlen=max(8, int(history_s / period) + 2))   # (t, tau_L, tau_R)
        self.reset()

    def reset(self) -> None:
        self.p = list(self.p0)
        self.P = [[self.P0[i] if i == j else 0.0 for j in range(4)] for i in range(4)]
        self.f1 = self.f = None       # the two filter stages' states, set by the first measurement
        self.t_last = None
        self.t_start = 0.0
        self.t_update = -math.inf
        self.updates = 0
        self.torques.clear()

    # what the law reads
    @property
    def m(self) -> float:
        return self.p[0]

    @property
    def I(self) -> float:
        return self.p[1]

    @property
    def mu_eff(self) -> float:
        return self.p[3] / self.m_model

    @property
    def f_r_eff(self) -> float:
        return self.p[2] / self.m_model

    def estimates(self) -> tuple[float, float, float, float]:
        """(m, I, mu, f_r) as the robot's physical values."""
        p = self.p
        return p[0], p[1], p[3] / p[0], p[2] / p[0]

    def commanded(self, t: float, tau_left: float, tau_right: float) -> None:
        """The side torques commanded (after saturation), applied from t on."""
        self.torques.append((t, tau_left, tau_right))

    def _torque_at(self, t_m: float):
        for entry in reversed(self.torques):
            if entry[0] <= t_m + 1e-9:
                return entry
        return None

    def measure(self, t_m: float, vx: float, vy: float, w: float) -> None:
        """Body velocities measured at t_m: filter the regressor, update p when due."""
        tq = self._torque_at(t_m)
        if tq is None:
            return
        _, tl, tr = tq
        tanh, eps, a, b, tw, g = math.tanh, self.eps, self.a, self.b, self.t, self.g
        sl, sr = tanh((vx - tw * w) / eps), tanh((vx + tw * w) / eps)
        sf, sb = tanh((vy + a * w) / eps), tanh((vy - b * w) / eps)
        ab = a + b
        raw = (vx, vy, w, vy * w, vx * w, (tl + tr) / self.r, tw * (tr - tl) / self.r,
               0.5 * g * (sl + sr), g * (b * sf + a * sb) / ab, 0.5 * tw * g * (sr - sl), g * a * b / ab * (sf - sb))
        if self.f is None or self.t_last is None or t_m <= self.t_last:
            if self.f is None:
                self.f1, self.f = list(raw), list(raw)
                self.t_start = t_m
            self.t_last = t_m
            return
        dt = t_m - self.t_last
        self.t_last = t_m
        k = dt / (self.tau + dt)
        f1, f = self.f1, self.f
        for i in range(11):
            f1[i] += k * (raw[i] - f1[i])
            f[i] += k * (f1[i] - f[i])
        # The filters start at the first sample as if the robot had been in steady state; until
        # that start has faded (five filter time constants) the filtered accelerations and
        # forces do not match, and an update would learn the mismatch.
        if t_m - self.t_update < self.cfg.period_s or abs(vx) < self.cfg.min_speed or \
                t_m - self.t_start < 5.0 * self.tau:
            return
        self.t_update = t_m
        tau = self.tau
        dvx, dvy, dw = (f1[0] - f[0]) / tau, (f1[1] - f[1]) / tau, (f1[2] - f[2]) / tau
        lam = math.exp(-self.cfg.period_s / self.cfg.memory_s)
        self._forget(lam)
        self._update((dvx - f[3], 0.0, f[7], 0.0), f[5])          # longitudinal: m, m f_r
        # The lateral and yaw equations only while a wheel pair slides sideways clearly above
        # the velocities' noise: on a straight line, noise of a few mm/s alone makes the
        # tanh(v / sign_eps) signs look excited, and the fit drove m and m mu to their bounds.
        if max(abs(vy + a * w), abs(vy - b * w)) > self.cfg.slip_min:
            self._update((dvy + f[4], 0.0, 0.0, f[8]), 0.0)       # lateral: m, m mu
            self._update((0.0, dw, f[9], f[10]), f[6])            # yaw: I, m f_r, m mu
        self._project()
        self.updates += 1

    def _forget(self, lam: float) -> None:
        # P / lam, bounded by the prior: forgetting never makes the estimator less sure... than
        # it was before any data (no covariance wind-up during long unexciting stretches)
        P, P0 = self.P, self.P0
        for i in range(4):
            row = P[i]
            for j in range(4):
                row[j] /= lam
        for i in range(4):
            if P[i][i] > P0[i]:
                s = math.sqrt(P0[i] / P[i][i])
                for j in range(4):
                    P[i][j] *= s
                    P[j][i] *= s

    def _update(self, phi, y: float) -> None:
        P, p = self.P, self.p
        Pphi = [P[i][0] * phi[0] + P[i][1] * phi[1] + P[i][2] * phi[2] + P[i][3] * phi[3] for i in range(4)]
        s = phi[0] * Pphi[0] + phi[1] * Pphi[1] + phi[2] * Pphi[2] + phi[3] * Pphi[3]
        # persistence of excitation: an equation whose regressor carries less information than
        # a small share of the prior's teaches nothing but its noise
        info = sum(phi[i] * phi[i] * self.P0[i] for i in range(4))
        if info < self.cfg.min_excitation * self.cfg.noise_var:
            return
        den = self.cfg.noise_var + s
        err = y - (phi[0] * p[0] + phi[1] * p[1] + phi[2] * p[2] + phi[3] * p[3])
        for i in range(4):
            p[i] += Pphi[i] * err / den
        for i in range(4):
            gi = Pphi[i] / den
            row = P[i]
            for j in range(4):
                row[j] -= gi * Pphi[j]

    def _project(self) -> None:
        p = self.p
        for i, (lo, hi) in enumerate(self.bounds):
            p[i] = lo if p[i] < lo else (hi if p[i] > hi else p[i])
