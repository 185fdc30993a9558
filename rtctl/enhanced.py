"""Beyond the paper: delay compensation, a disturbance observer on eq. (21), sensor fusion.

The paper's law linearizes the reduced model exactly only if the soil estimates are right and
the state is measured now. On a robot neither holds: the soil is unknown and the state
estimate is 50-150 ms old and noisy. The enhanced variant keeps the paper's law (12), (18),
(22) and changes only what it is fed:

- :class:`Predictor` (a Smith-type predictor and complementary observer in one): a model of
  the closed loop runs one tick ahead every tick, driven by the accelerations u the law
  actually commanded (after saturation) plus the disturbance estimate. Each measurement,
  stamped with its measurement time t_m, is compared with the model's own estimate of the
  state at t_m (kept in a short history, shifted by every correction applied since), and the
  innovation corrects the current state with per-signal gains: velocities and heading, which
  the estimator measures well, fully; positions, which carry decimetre noise, through a
  first-order filter of time constant ``tau_pos``. A correction of a velocity made at t_m is
  carried forward over the age (its integral moves the pose too).
- Disturbance observer: what the model gets wrong about the accelerations is, by (21),
  eps = eta' - u. The velocity innovations measure it; eps_hat integrates them with time
  constant ``tau_eps`` and the law commands u - eps_hat. This is the "estimate what mu_hat
  and f_r_hat get wrong" of the soil, and it absorbs the skid too.
- Adaptation (rtctl.adaptation): online estimates of m, I, mu and f_r from the measured
  velocities and the commanded torques; the law runs on them while the estimates are fresh
  enough, and the disturbance observer takes what is left.
- Raw sensors: gyro yaw rate and wheel speeds correct w and vx every tick; GPS fixes (10-20
  Hz, old by their latency) correct the position, and the cross-track part of a GPS innovation
  corrects the heading (a heading error makes the path drift sideways at v dtheta), which is
  what makes the heading observable from the GPS track.

The model is the reduced model (21) with the measured skid held: vx' = u1 + eps1,
w' = -(u2 + eps2)/d0, vy = s - d0 w with s = vy + d0 w the last measured lateral skid of D.
It is not stiff (no friction term), so one explicit step per tick is enough.
Pure: no clock, no I/O; time is given.
"""
from __future__ import annotations

import collections
import math

from .adaptation import ParameterEstimator
from .config import Controller as ControllerConfig, Robot
from .controller import TrackingController
from .model import resistive_forces, wrap_angle


class Predictor:
    """State at 'now' from delayed, noisy measurements; see the module docstring.

    History bookkeeping: a correction made from a measurement at t_m is a step ``delta``
    plus a ramp ``rate`` (t - t_m) (a corrected velocity moves the pose; a corrected eps_hat
    moves the velocities) valid for all t >= t_m. Rather than rewriting the stored history,
    cumulative sums D = sum delta, P = sum rate, Q = sum rate t_m are kept, and each stored
    entry remembers them; the best estimate of the state at a stored time t_j is then
    x_j + (D - D_j) + t_j (P - P_j) - (Q - Q_j): O(1) per measurement whatever the delay.
    (Measurement times only increase, so a correction never concerns an older entry.)
    """

    def __init__(self, cfg: ControllerConfig, period: float, history_s: float = 1.0):
        e = cfg.enhanced
        self.T, self.d0 = period, cfg.d0
        self.k_pos = min(1.0, period / e.tau_pos)
        self.k_vel, self.k_theta = e.k_vel, e.k_theta
        self.k_vel_fresh, self.fresh_age_s = e.k_vel_fresh, e.fresh_age_s
        self.tau_eps = e.tau_eps
        self.eps_delay_factor = e.eps_delay_factor
        self.use_observer = e.observer
        self.use_prediction = e.predictor
        self.gps_k_pos, self.gps_k_theta = e.gps_k_pos, e.gps_k_theta
        self.gyro_k, self.wheel_k = e.gyro_k, e.wheel_k
        self.raw_mode = False
        self.raw_icr_x = e.raw_icr_x
        self.hist = collections.deque(maxlen=max(4, int(history_s / period) + 2))  # (t, x, D, P, Q)
        self.reset()

    def reset(self) -> None:
        self.x = None                 # X, Y, theta, vx, vy, w at self.t
        self.t = 0.0
        self.skid = 0.0               # s = vy + d0 w, held by the model
        self.eps = [0.0, 0.0]
        self.D, self.P, self.Q = [0.0] * 6, [0.0] * 6, [0.0] * 6
        self.hist.clear()

    def _past(self, t_m: float):
        """The best estimate of the state at t_m (nearest stored time not after it)."""
        if t_m >= self.t - 1e-9 or not self.use_prediction:
            return list(self.x)        # a measurement of now: the current state
        entry = None
        for e in reversed(self.hist):
            entry = e
            if e[0] <= t_m + 1e-9:
                break
        if entry is None or not self.use_prediction:
            return list(self.x)
        tj, xj, Dj, Pj, Qj = entry
        D, P, Q = self.D, self.P, self.Q
        return [xj[i] + D[i] - Dj[i] + tj * (P[i] - Pj[i]) - (Q[i] - Qj[i]) for i in range(6)]

    def _apply(self, delta, rate, t_m: float) -> None:
        age = max(0.0, self.t - t_m) if self.use_prediction else 0.0
        x, D, P, Q = self.x, self.D, self.P, self.Q
        for i in range(6):
            x[i] += delta[i] + age * rate[i]
            D[i] += delta[i]
            P[i] += rate[i]
            Q[i] += rate[i] * t_m
        self.skid = x[4] + self.d0 * x[5]

    def _observer(self, nu_vx: float, nu_w: float, age: float = 0.0) -> None:
        """Integrate the velocity innovations into eps_hat.

        The change is not carried back over the delay: the stored history keeps the old
        eps_hat, so the innovations keep reporting the error until the history catches up,
        which makes the observer an integrator with the measurement delay in its loop.
        Carrying it back (a ramp from t_m) is exact in theory but measured worse here, near
        the sign changes of the Coulomb terms (README, "disturbance observer")."""
        if not self.use_observer:
            return
        # An integrator with the delay in its loop stays well damped only if it is slower than
        # the delay: the time constant grows with the measurement's age.
        tau = max(self.tau_eps, self.eps_delay_factor * age)
        self.eps[0] += nu_vx / tau
        self.eps[1] += -self.d0 * nu_w / tau

    def measure(self, t_m: float, y) -> None:
        """A full state estimate (X, Y, theta, vx, vy, w) measured at t_m."""
        if self.x is None:
            self.x = list(y)
            self.t = t_m
            self.skid = y[4] + self.d0 * y[5]
            return
        past = self._past(t_m)
        nu = [y[i] - past[i] for i in range(6)]
        nu[2] = wrap_angle(nu[2])
        # A fresh measurement's velocities are blended with the model's (they carry the skid's
        # fast dynamics, which the model smooths); an old one's are taken whole, since the model
        # has run open loop for the whole age (a blend there made 80-100 ms diverge).
        kv = self.k_vel_fresh if self.t - t_m <= self.fresh_age_s else self.k_vel
        kp, kt = self.k_pos, self.k_theta
        dvx, dvy, dw = kv * nu[3], kv * nu[4], kv * nu[5]
        c, s = math.cos(past[2]), math.sin(past[2])
        # A velocity corrected at t_m moves the pose from t_m on.
        self._apply([kp * nu[0], kp * nu[1], kt * nu[2], dvx, dvy, dw],
                    [dvx * c - dvy * s, dvx * s + dvy * c, dw, 0.0, 0.0, 0.0], t_m)
        # With the velocities reset at every measurement, an innovation is the model's
        # acceleration error times the time since the last one: integrating nu / tau_eps
        # makes eps_hat follow eps with time constant tau_eps whatever the rate.
        self._observer(nu[3], nu[5], max(0.0, self.t - t_m))

    def raw(self, t: float, gyro_w: float, wheel_vx: float, wheel_w: float) -> None:
        """Gyro and wheel speeds, measured now."""
        if self.x is None:
            return
        self.raw_mode = True
        x = self.x
        nu_w = 0.5 * (gyro_w + wheel_w) - x[5]
        nu_vx = wheel_vx - x[3]
        dvx, dw = self.wheel_k * nu_vx, self.gyro_k * nu_w
        self._apply([0.0, 0.0, 0.0, dvx, -self.d0 * dw, dw], [0.0] * 6, self.t)
        self._observer(nu_vx, nu_w)

    def gps(self, t_fix: float, X: float, Y: float) -> None:
        """A GPS position fix taken at t_fix; its cross-track part corrects the heading."""
        if self.x is None:
            return
        past = self._past(t_fix)
        nx, ny = X - past[0], Y - past[1]
        th, v = past[2], past[3]
        cross = -math.sin(th) * nx + math.cos(th) * ny     # left of the heading
        dtheta = self.gps_k_theta * cross / max(abs(v), 0.3) * (1.0 if v >= 0 else -1.0)
        self._apply([self.gps_k_pos * nx, self.gps_k_pos * ny, dtheta, 0.0, 0.0, 0.0], [0.0] * 6, t_fix)

    def propagate(self, t: float, u1: float, u2: float) -> None:
        """Advance the model from its time to t with the accelerations the law commanded."""
        x = self.x
        if x is None:
            return
        self.hist.append((self.t, tuple(x), tuple(self.D), tuple(self.P), tuple(self.Q)))
        h = t - self.t
        if h <= 0:
            return
        d0 = self.d0
        a1 = u1 + self.eps[0]
        wdot = -(u2 + self.eps[1]) / d0
        th_mid = x[2] + 0.5 * h * x[5]
        vx_mid = x[3] + 0.5 * h * a1
        w_mid = x[5] + 0.5 * h * wdot
        if self.raw_mode:  # no lateral measurement: the skid of an ICR at raw_icr_x
            self.skid = (d0 - self.raw_icr_x) * x[5]
        vy_mid = self.skid - d0 * w_mid
        c, s = math.cos(th_mid), math.sin(th_mid)
        x[0] += h * (vx_mid * c - vy_mid * s)
        x[1] += h * (vx_mid * s + vy_mid * c)
        x[2] += h * w_mid
        x[3] += h * a1
        x[5] += h * wdot
        x[4] = self.skid - d0 * x[5]
        self.t = t


class EnhancedController:
    """The paper's law fed by the predictor, with the disturbance observer's eps_hat."""

    def __init__(self, robot: Robot, cfg: ControllerConfig, trajectory, xi0: float = 0.0):
        self.law = TrackingController(robot, cfg, trajectory, xi0)
        self.stabilizer_state = self.law.stabilizer_state     # the stabilizer's bound method
        self.pred = Predictor(cfg, cfg.period)
        self.robot, self.cfg = robot, cfg
        self.r, self.tw, self.d0 = robot.r, robot.t, cfg.d0
        ad = cfg.enhanced.adaptation
        self.adapt = ParameterEstimator(robot, ad, cfg.sign_eps, cfg.mu_hat, cfg.f_r_hat, period=cfg.period) \
            if ad.enabled else None
        self.t_meas = -math.inf

    def reset(self, xi0=None) -> None:
        self.law.reset(xi0)
        self.pred.reset()
        if self.adapt is not None:
            self.adapt.reset()

    def restart(self, xi0: float) -> None:
        """A new run of the law (START, RESUME): its states reset and the observer's disturbance
        forgotten (at a stand-still it explains the soil's sticking, not a disturbance of the
        motion); the predicted state and what the adaptation has learnt are kept."""
        self.law.reset(xi0)
        self.pred.eps = [0.0, 0.0]

    def observe(self, t_m: float, values) -> None:
        self.t_meas = t_m
        self.pred.measure(t_m, values)
        if self.adapt is not None:
            self.adapt.measure(t_m, values[3], values[4], values[5])

    def observer_state(self):
        """eps_hat of (21), then the adapted (m, I, mu, f_r) when adapting; logged with every tick."""
        p = self.pred
        if self.adapt is not None:
            return (p.eps[0], p.eps[1], *self.adapt.estimates()) if p.use_observer else \
                (None, None, *self.adapt.estimates())
        return (p.eps[0], p.eps[1]) if p.use_observer else None

    def state(self):
        return tuple(self.pred.x) if self.pred.x is not None else None

    def command(self, t: float, now: float):
        """The law at trajectory time t on the state predicted for ``now``; advances the model."""
        p = self.pred
        x = p.x
        law = self.law
        law.disturbance[0], law.disturbance[1] = p.eps
        ad = self.adapt
        # the law on the estimated robot and soil while the estimates are fresher than
        # max_age_s, else on the configured model (at 120-150 ms the adapted model is a
        # trade-off: better on a mismatched robot, worse on the paper trajectory's S-bend with
        # exact estimates; docs/enhanced.md)
        if ad is not None and now - self.t_meas <= self.cfg.enhanced.adaptation.max_age_s:
            law.m, law.I, law.mu_hat, law.fr_hat = ad.p[0], ad.p[1], ad.mu_eff, ad.f_r_eff
        elif ad is not None:
            law.m, law.I, law.mu_hat, law.fr_hat = self.robot.m, self.robot.I, self.cfg.mu_hat, self.cfg.f_r_hat
        out = law.step(t, *x)
        if ad is not None:
            ad.commanded(now, out.tau_left, out.tau_right)
        u1, u2 = out.u1 - p.eps[0], out.u2 - p.eps[1]   # what (12) was asked to realize
        if out.saturated:   # what the saturated torques realize on the model
            u1, u2 = self._realized(out.tau_left, out.tau_right)
        p.propagate(now + law.T, u1, u2)
        return out

    def _realized(self, tau_left: float, tau_right: float) -> tuple[float, float]:
        """The flat-output accelerations (u1, u2) that side torques realize on the model."""
        law = self.law
        X, Y, th, vx, vy, w = self.pred.x
        eta1, eta2 = vx, -self.d0 * w
        m, I, d0, r = law.m, law.I, self.d0, self.r
        R_x, F_y, M_r = resistive_forces(law.k, vx, vy, w, law.mu_hat, law.fr_hat, law.eps)
        A = (tau_left + tau_right) / r
        B = (tau_left - tau_right) * self.tw / (r * d0)
        return (A - (m / d0) * eta2 * eta2 - R_x) / m, (B + (m / d0) * eta1 * eta2 - F_y + M_r / d0) / (m + I / (d0 * d0))

    def coast(self, now: float, motor_torque) -> None:
        """A tick whose torques came from elsewhere (the stand-still law of a hold): the model
        and the adaptation advance on what was applied, not on the law."""
        tl, tr = motor_torque[0] + motor_torque[3], motor_torque[1] + motor_torque[2]
        if self.adapt is not None:
            self.adapt.commanded(now, tl, tr)
        self.pred.propagate(now + self.law.T, *self._realized(tl, tr))
