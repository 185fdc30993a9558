"""A CAN bus on a simulated clock (rtctl.clock.ManualClock), for the loop and receiver tests.

Frames are scheduled with ``send_at(t_ns, msg)`` and arrive at that time of the clock;
``recv(timeout)`` returns the first frame that has arrived, or waits for the next one, which
advances the clock to its arrival (or by the whole timeout when none comes in time). Nothing
waits on the wall clock, so a loop or receiver run on it is deterministic and fast.
"""
from __future__ import annotations

import heapq
import itertools

from rtctl.clock import NS, ManualClock

MS = 1_000_000


class SimBus:
    def __init__(self, clock: ManualClock):
        self.clock = clock
        self._q: list = []                  # (arrival ns, order, message)
        self._order = itertools.count()
        self.sent: list = []                # (clock ns, message) of every send

    def send_at(self, t_ns: int, msg) -> None:
        heapq.heappush(self._q, (int(t_ns), next(self._order), msg))

    def send(self, msg, timeout=None) -> None:
        self.sent.append((self.clock.now_ns(), msg))

    def recv(self, timeout=None):
        now = self.clock.now_ns()
        q = self._q
        if q and q[0][0] <= now:
            return heapq.heappop(q)[2]
        if timeout is None:
            if not q:
                raise AssertionError("recv(None) on an empty simulated bus would wait forever")
            limit = q[0][0]
        else:
            limit = now + round(timeout * NS)
        if q and q[0][0] <= limit:
            self.clock.set(q[0][0])
            return heapq.heappop(q)[2]
        self.clock.set(limit)
        return None

    def pending(self) -> int:
        return len(self._q)

    def shutdown(self) -> None:
        pass
