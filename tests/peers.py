"""A test's side of the bus: the next valid frame through a node's receive policy."""
from __future__ import annotations

import time


def recv_valid(io, timeout: float = 0.0):
    """``(name, values)`` of the next frame ``io`` (an rtctl.transport.Transport) admits and
    validates, or None once ``timeout`` s have passed with none."""
    deadline = time.monotonic() + timeout
    while True:
        msg = io.bus.recv(max(0.0, deadline - time.monotonic()))
        if msg is None:
            return None
        if io.admit(msg):
            r = io.check(msg)
            if r is not None:
                return r
