"""What the robot's sensors report about the true state: delayed, noisy, sometimes lost.

Pure and seeded: the same seed and the same truth give the same measurements, in the
in-process simulator and in `firmware-sim` alike. Time is plant time in seconds, given by
the caller at every plant tick; nothing here reads a clock.

- :class:`EstimateStream`: the robot's state estimator. It samples the truth at its rate,
  adds noise and bias per signal, and releases each sample ``delay + U(0, jitter)`` later
  (a dropped sample is never released). A "freeze" event makes it hang: it keeps publishing
  its last sample, measurement time included, so the controller can see it is not newer.
- :class:`RawSensors`: GPS position fixes (rate, latency, noise), a gyro yaw rate and the
  drives' wheel speeds at the caller's tick (noise, bias).
"""
from __future__ import annotations

import collections
import random

from rtctl.model import wrap_angle

from .config import EstimateSensor, Event, Sensors, SignalNoise


def _noise(rng: random.Random, n: SignalNoise, extra_sigma: float = 0.0, extra_peak: float = 0.0) -> float:
    v = n.bias
    sigma, peak = n.sigma + extra_sigma, n.peak + extra_peak
    if sigma:
        v += rng.gauss(0.0, sigma)
    if peak:
        v += rng.uniform(-peak, peak)
    return v


class EstimateStream:
    def __init__(self, cfg: EstimateSensor, events: tuple[Event, ...] = (), seed: int = 0, tick_period: float = 0.002):
        self.cfg = cfg
        self.rng = random.Random(seed)
        self.period = 1.0 / cfg.rate_hz if cfg.rate_hz > 0 else tick_period
        self.events = [e for e in events if e.kind in ("delay", "noise", "freeze")]
        self.next_sample = 0.0
        self.pending: collections.deque = collections.deque()   # (release_time, meas_time, values)
        self.last = None                                          # the newest released sample
        self.frozen = None
        self.dropped = 0

    def _delay(self, t: float) -> float:
        d = self.cfg.delay_s
        for e in self.events:
            if e.kind == "delay" and e.active(t):
                d = e.delay_s
        return d

    def _extra_noise(self, t: float) -> tuple[float, float]:
        sigma = peak = 0.0
        for e in self.events:
            if e.kind == "noise" and e.active(t):
                sigma, peak = sigma + e.sigma, peak + e.peak
        return sigma, peak

    def measure(self, t: float, state) -> tuple:
        c, rng = self.cfg, self.rng
        es, ep = self._extra_noise(t)
        X, Y, th, vx, vy, w = state
        return (X + _noise(rng, c.X, es, ep), Y + _noise(rng, c.Y, es, ep), wrap_angle(th + _noise(rng, c.theta)),
                vx + _noise(rng, c.vx), vy + _noise(rng, c.vy), w + _noise(rng, c.w))

    def update(self, t: float, state) -> tuple | None:
        """Feed the truth at plant time t; return (meas_time, values) to publish now, or None.

        At most one set per call: the newest released one (older ones still pending are
        superseded, as a real estimator publishes only its latest)."""
        eps = 1e-9
        while t + eps >= self.next_sample:
            ts = self.next_sample
            self.next_sample += self.period
            if self.cfg.dropout and self.rng.random() < self.cfg.dropout:
                self.dropped += 1
                continue
            jitter = self.rng.uniform(0.0, self.cfg.jitter_s) if self.cfg.jitter_s else 0.0
            self.pending.append((ts + self._delay(ts) + jitter, ts, self.measure(ts, state)))
        out = None
        while self.pending and self.pending[0][0] <= t + eps:
            _, ts, values = self.pending.popleft()
            if self.last is None or ts > self.last[0]:
                out = (ts, values)
        frozen = any(e.kind == "freeze" and e.active(t) for e in self.events)
        if frozen:
            if self.frozen is None:
                self.frozen = self.last
            return self.frozen
        self.frozen = None
        if out is not None:
            self.last = out
            return out
        return None


class RawSensors:
    """GPS fixes at their rate with latency; gyro and wheel speeds every call."""

    def __init__(self, cfg: Sensors, robot_r: float, robot_t: float, seed: int = 0):
        self.cfg = cfg
        self.rng = random.Random(seed + 7919)
        self.r, self.t = robot_r, robot_t
        self.gps_period = 1.0 / cfg.gps.rate_hz
        self.next_fix = 0.0
        self.fix_seq = 0
        self.pending: collections.deque = collections.deque()

    def update(self, t: float, state):
        """-> (gps or None, yaw_rate, (wheel_left, wheel_right)); gps = (fix_time, X, Y, seq)."""
        X, Y, th, vx, vy, w = state
        g = self.cfg.gps
        while t + 1e-9 >= self.next_fix:
            tf = self.next_fix
            self.next_fix += self.gps_period
            self.fix_seq += 1           # the fix's number; the publisher wraps it to the DBC's FixSeq
            if g.dropout and self.rng.random() < g.dropout:
                continue
            self.pending.append((tf + g.delay_s, (tf, X + _noise(self.rng, g.noise), Y + _noise(self.rng, g.noise), self.fix_seq)))
        fix = None
        while self.pending and self.pending[0][0] <= t + 1e-9:
            fix = self.pending.popleft()[1]
        gyro = w + _noise(self.rng, self.cfg.gyro.noise)
        wn = self.cfg.wheels.noise
        left = (vx - self.t * w) / self.r + _noise(self.rng, wn)
        right = (vx + self.t * w) / self.r + _noise(self.rng, wn)
        return fix, gyro, (left, right)
