"""The clock that paces rtctl: one protocol, passed in.

Everything that waits for a moment or compares the time with a deadline -- the fixed-rate
loop, the lock-step loop's timeouts, the slack-time receiver, the recorder's windows and
flushes, firmware-sim's real-time loop -- takes a clock object with two methods:

* ``now_ns() -> int``: the time in nanoseconds;
* ``sleep_until_ns(t_ns)``: return once ``now_ns() >= t_ns`` (at once if it already is).

:class:`MonotonicClock` (``MONOTONIC``) is the real one: CLOCK_MONOTONIC, slept to absolute
deadlines with ``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)`` (ctypes): relative sleeps
drift and pick up timer slack. :class:`ManualClock` is a simulated clock for tests and
simulations: it moves only when slept on or advanced, so code run on it is deterministic and
takes no wall time.

What stays on other clocks, on purpose: the kernel's receive timestamps of CAN frames are wall
time (``time.time``), and a thread's short yields (``time.sleep(0)`` to hand over the GIL) are
scheduling, not time.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import time

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
NS = 1_000_000_000

__all__ = ["MonotonicClock", "ManualClock", "MONOTONIC", "sleep_until", "NS"]


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


try:
    _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    _clock_nanosleep = _libc.clock_nanosleep
    _clock_nanosleep.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(_Timespec), ctypes.c_void_p]
except (OSError, AttributeError):  # pragma: no cover - non-Linux
    _clock_nanosleep = None


def sleep_until(deadline_ns: int, _ts=_Timespec()) -> None:
    """Sleep until CLOCK_MONOTONIC reaches deadline_ns (absolute), EINTR-safe."""
    if _clock_nanosleep is None:  # pragma: no cover - non-Linux
        dt = (deadline_ns - time.monotonic_ns()) / NS
        if dt > 0:
            time.sleep(dt)
        return
    _ts.tv_sec, _ts.tv_nsec = divmod(deadline_ns, NS)
    ref = ctypes.byref(_ts)
    while _clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ref, None) == 4:  # EINTR: sleep on
        pass


class MonotonicClock:
    """CLOCK_MONOTONIC: ``time.monotonic_ns`` (the clock ``time.monotonic`` and, on Linux,
    ``time.perf_counter`` read), slept on with :func:`sleep_until`."""

    now_ns = staticmethod(time.monotonic_ns)
    sleep_until_ns = staticmethod(sleep_until)

    def __repr__(self) -> str:
        return "MONOTONIC"


MONOTONIC = MonotonicClock()


class ManualClock:
    """A simulated clock: ``now_ns`` stays where it is until ``sleep_until_ns`` moves it to the
    deadline (never back) or ``advance`` / ``set`` moves it. Other threads may read it while
    one thread moves it (an int attribute: each read is whole)."""

    def __init__(self, start_ns: int = 0):
        self._t = int(start_ns)

    def now_ns(self) -> int:
        return self._t

    def sleep_until_ns(self, t_ns: int) -> None:
        self.set(t_ns)

    def advance(self, dt_ns: int) -> None:
        self.set(self._t + int(dt_ns))

    def set(self, t_ns: int) -> None:
        if t_ns > self._t:
            self._t = int(t_ns)

    def __repr__(self) -> str:
        return f"ManualClock({self._t})"
