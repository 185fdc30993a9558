"""The two stabilizers of the paper's triple-integrator chains z''' = r, discretized.

- (19), :class:`LinearStabilizer`: a static state feedback plus feed-forward. It has no
  dynamics, so "discretizing" it is sampling: r_k uses the state and reference at t_k.
- (22), :class:`RobustStabilizer`: C'(s) = (kv s + kp) C2(s). The improper factor (kv s + kp)
  is realized by state feedback, w = kv e' + kp e; C2 is biproper (5 over 5) and is
  discretized by the bilinear (Tustin) transform, which maps the left half plane into the unit
  disc and so keeps a stable design stable at any rate. It is realized in partial fractions,
  C2(s) = 1 + g0/s^3 + g1/s^2 + g2/s + c4/(s + p1) + c5/(s + p2), because under Tustin each
  term discretizes on its own: 1/s is the trapezoidal integrator, 1/s^2 and 1/s^3 are
  cascades of it, and 1/(s + p) is a first-order recursion. Per tick and channel that is
  about twenty multiply-adds and no allocation.

Anti-windup: while the motors saturate, the caller calls :meth:`RobustStabilizer.hold`, which
undoes this tick's update of the three integrators (conditional integration). The two lags
are stable and keep running.
"""
from __future__ import annotations

from .config import LinearGains, RobustGains


class LinearStabilizer:
    __slots__ = ("ka", "kv", "kp")

    def __init__(self, gains: LinearGains):
        self.ka, self.kv, self.kp = gains.ka, gains.kv, gains.kp

    def reset(self) -> None:
        pass

    def hold(self) -> None:
        pass

    def state(self) -> tuple:
        return ()


def partial_fractions(g: RobustGains) -> tuple[float, float, float, float, float]:
    """(g0, g1, g2, c4, c5) with C2(s) - 1 = g0/s^3 + g1/s^2 + g2/s + c4/(s+p1) + c5/(s+p2)."""
    import numpy as np

    p1, p2 = g.p1, g.p2
    R = np.polysub(g.numerator(), g.denominator())  # degree <= 4, highest power first
    r = list(reversed(R.tolist())) + [0.0] * 5      # ascending powers
    # Taylor series of h(s) = 1 / ((s + p1)(s + p2)) at 0, then g(s) = R(s) h(s) to order 2.
    h = [sum(((-1) ** i / p1 ** (i + 1)) * ((-1) ** (k - i) / p2 ** (k - i + 1)) for i in range(k + 1)) for k in range(3)]
    g0 = r[0] * h[0]
    g1 = r[0] * h[1] + r[1] * h[0]
    g2 = r[0] * h[2] + r[1] * h[1] + r[2] * h[0]
    c4 = float(np.polyval(R, -p1) / ((-p1) ** 3 * (p2 - p1)))
    c5 = float(np.polyval(R, -p2) / ((-p2) ** 3 * (p1 - p2)))
    return float(g0), float(g1), float(g2), c4, c5


class RobustStabilizer:
    """Two channels of C2(s), Tustin-discretized at period T; input w, output r - z_d'''."""

    __slots__ = ("kv", "kp", "T2", "g0", "g1", "g2", "c4", "c5", "a1", "b1", "a2", "b2",
                 "x", "saved", "started")

    def __init__(self, gains: RobustGains, period: float):
        if gains.p1 == gains.p2:
            raise ValueError("robust stabilizer needs p1 != p2 (distinct real poles)")
        self.kv, self.kp = gains.kv, gains.kp
        self.T2 = period / 2.0
        self.g0, self.g1, self.g2, self.c4, self.c5 = partial_fractions(gains)
        # Tustin of 1/(s + p): y_k = a y_{k-1} + b (w_k + w_{k-1})
        self.a1 = (1 - gains.p1 * self.T2) / (1 + gains.p1 * self.T2)
        self.b1 = self.T2 / (1 + gains.p1 * self.T2)
        self.a2 = (1 - gains.p2 * self.T2) / (1 + gains.p2 * self.T2)
        self.b2 = self.T2 / (1 + gains.p2 * self.T2)
        self.reset()

    def reset(self) -> None:
        # per channel: [w_prev, I1, I2, I3, L1, L2]
        self.x = [[0.0] * 6, [0.0] * 6]
        self.saved = [[0.0] * 3, [0.0] * 3]
        self.started = False

    def step(self, w1: float, w2: float) -> tuple[float, float]:
        if not self.started:  # bumpless start: no half-sample jump of the trapezoids
            self.x[0][0], self.x[1][0] = w1, w2
            self.started = True
        return self._channel(0, w1), self._channel(1, w2)

    def _channel(self, i: int, w: float) -> float:
        x = self.x[i]
        sv = self.saved[i]
        T2 = self.T2
        w_prev, I1, I2, I3 = x[0], x[1], x[2], x[3]
        sv[0], sv[1], sv[2] = I1, I2, I3
        I1n = I1 + T2 * (w + w_prev)
        I2n = I2 + T2 * (I1n + I1)
        I3n = I3 + T2 * (I2n + I2)
        L1 = self.a1 * x[4] + self.b1 * (w + w_prev)
        L2 = self.a2 * x[5] + self.b2 * (w + w_prev)
        x[0], x[1], x[2], x[3], x[4], x[5] = w, I1n, I2n, I3n, L1, L2
        return w + self.g2 * I1n + self.g1 * I2n + self.g0 * I3n + self.c4 * L1 + self.c5 * L2

    def hold(self) -> None:
        """Undo this tick's integrator update (anti-windup while saturated)."""
        for x, sv in zip(self.x, self.saved):
            x[1], x[2], x[3] = sv[0], sv[1], sv[2]

    def state(self) -> tuple:
        a, b = self.x       # (I1, I2, I3, L1, L2) of both channels, one tuple built
        return (a[1], a[2], a[3], a[4], a[5], b[1], b[2], b[3], b[4], b[5])
