"""The tracking numbers of a run, one definition for the in-process simulator and the HIL
simulator: the error of the TRUE point D against the reference z_d from ``settle_s`` on, the
motor torques applied (their peaks, the share of ticks with a motor at its limit, the chatter
and slow-reversal measures). A run whose error passes DIVERGED_M, or whose torques are not
finite, has diverged and reads infinite errors."""
from __future__ import annotations

import math

DIVERGED_M = 5.0  # a D error beyond this: the run has diverged
TORQUE_HP_HZ = 0.5  # torque_hp_rms_nm: the corner of its high-pass (slow reversals count, a steady torque not)


class SideTorqueHighPass:
    """torque_hp_rms_nm: each side torque through a first-order high-pass at ``fc`` Hz
    (y = a (y + x - x_prev), a = tau / (tau + T)), the RMS of its output over the ticks from
    ``settle_s``, the mean over the two sides. Started on the first tick's torque, so a constant
    torque reads 0 and the zero-torque wait before the first estimate has decayed (tau = 0.32 s)
    by settle_s. Sees what the tick-to-tick step misses: a +-70 N m swing at 1.5 Hz reads
    70 / sqrt(2) * 1.5 / hypot(1.5, 0.5) = 47 N m, its steps at 500 Hz ~ 1 N m."""

    __slots__ = ("a", "settle", "x0", "x1", "y0", "y1", "sq0", "sq1", "n")

    def __init__(self, period: float, settle_s: float, fc: float = TORQUE_HP_HZ):
        tau = 1.0 / (2.0 * math.pi * fc)
        self.a, self.settle = tau / (tau + period), settle_s - 1e-12
        self.x0 = self.x1 = None
        self.y0 = self.y1 = self.sq0 = self.sq1 = 0.0
        self.n = 0

    def update(self, t: float, left: float, right: float) -> None:
        if self.x0 is not None:
            a = self.a
            self.y0 = a * (self.y0 + left - self.x0)
            self.y1 = a * (self.y1 + right - self.x1)
        self.x0, self.x1 = left, right
        if t >= self.settle:
            self.sq0 += self.y0 * self.y0
            self.sq1 += self.y1 * self.y1
            self.n += 1

    def value(self) -> float:
        if not self.n:
            return math.nan
        return 0.5 * (math.sqrt(self.sq0 / self.n) + math.sqrt(self.sq1 / self.n))


class TrackingMetrics:
    """Accumulates one tick at a time (``add``); ``summary()`` gives the summary's metric keys."""

    def __init__(self, period: float, settle_s: float, torque_limit: float):
        self.settle = settle_s - 1e-12
        self.limit = torque_limit
        self.sq_sum, self.n_settled, self.e_max, self.e_last = 0.0, 0, 0.0, math.nan
        self.peak = [0.0, 0.0, 0.0, 0.0]
        self.sat_ticks = self.ticks = 0
        self.chatter_sq, self.chatter_n, self.prev = 0.0, 0, None
        self.hp = SideTorqueHighPass(period, settle_s)
        self.diverged = False

    def add(self, t: float, e: float, torque) -> bool:
        """One tick: D's error ``e`` at time ``t`` and the four motor torques applied. Returns
        False once the run has diverged (nothing more is counted)."""
        if self.diverged:
            return False
        self.e_last = e
        if not e < DIVERGED_M or not (math.isfinite(torque[0]) and math.isfinite(torque[1])):   # NaN too
            self.diverged = True
            return False
        settled = t >= self.settle
        if settled:
            self.sq_sum += e * e
            self.n_settled += 1
            if e > self.e_max:
                self.e_max = e
        lim, peak, sat = self.limit, self.peak, False
        for i in range(4):
            a = abs(torque[i])
            if a >= lim - 1e-6:      # at the limit: saturated (what the drives applied says so)
                sat, a = True, lim
            if a > peak[i]:
                peak[i] = a
        self.sat_ticks += sat
        self.ticks += 1
        left, right = torque[0], torque[1]      # motors 1 and 2 carry the two side torques
        if settled and self.prev is not None:
            d0, d1 = left - self.prev[0], right - self.prev[1]
            self.chatter_sq += d0 * d0 + d1 * d1
            self.chatter_n += 2
        self.prev = (left, right)
        self.hp.update(t, left, right)
        return True

    def summary(self) -> dict:
        inf = math.inf
        rms = math.sqrt(self.sq_sum / self.n_settled) if self.n_settled else math.nan
        return {
            "rms_error_m": inf if self.diverged else rms,
            "max_error_m": inf if self.diverged else (self.e_max if self.n_settled else math.nan),
            "final_error_m": inf if self.diverged else self.e_last,
            "peak_motor_torque_nm": max(self.peak), "saturation_fraction": self.sat_ticks / max(self.ticks, 1),
            "diverged": self.diverged, "peak_per_motor_nm": list(self.peak),
            "torque_step_rms_nm": math.sqrt(self.chatter_sq / self.chatter_n) if self.chatter_n else math.nan,
            "torque_hp_rms_nm": self.hp.value(),
        }
