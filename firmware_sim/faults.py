"""Scripted bus faults as a wrapper around the simulator's transport: what the robot's side of
the bus does wrong, between the drives and estimator and the wire.

- ``bus_drop``: nothing goes out and nothing reaches the drives;
- ``replay``: a stuck gateway swallows the controller's torque frames (the node hands the drives
  the last ones again, which the alive counter rejects);
- ``corrupt``: one bit flipped in a fraction of the frames sent (the receiver's CRC catches it).

Essential frames (the lock-step Sync: the simulation's clock, not robot traffic) pass untouched.
The events set what is active (:meth:`FaultyBus.set_active`); which frames get a flipped bit is
drawn from a generator seeded by the scenario, so a run repeats.
"""
from __future__ import annotations

import random


class FaultyBus:
    def __init__(self, transport, seed, swallowed_ids):
        self.io = transport
        self.rng = random.Random(f"corrupt-{seed}")
        self.swallowed_ids = frozenset(swallowed_ids)    # what a stuck gateway swallows
        self.dropping = self.stuck = False
        self.corrupt_fraction = 0.0
        self.discarded = 0              # frames received but not handed on (bus_drop, replay)
        self.corrupted = 0              # frames sent with a flipped bit

    def set_active(self, schedule) -> None:
        """The bus faults active in an :class:`firmware_sim.events.EventSchedule` now."""
        self.dropping, self.stuck = schedule.any("bus_drop"), schedule.any("replay")
        self.corrupt_fraction = max((x.fraction for x in schedule.of("corrupt")), default=0.0)

    def swallows(self, fid: int) -> bool:
        """A received frame that does not reach the node's drives (counted)."""
        if self.dropping or (self.stuck and fid in self.swallowed_ids):
            self.discarded += 1
            return True
        return False

    def send_frames(self, frames, essential: bool = False):
        """As :meth:`rtctl.transport.Transport.send_frames`, through the active faults: the frames
        that went out (a list), or None when nothing was sent (bus_drop); the transport's error,
        if any, in ``error``."""
        self.error = None
        if self.dropping and not essential:
            return None
        if self.corrupt_fraction and not essential:
            rng, out = self.rng, []
            for fid, data in frames:
                if rng.random() < self.corrupt_fraction:
                    b = bytearray(data)
                    bit = rng.randrange(8 * len(b))
                    b[bit >> 3] ^= 1 << (bit & 7)
                    data = bytes(b)
                    self.corrupted += 1
                out.append((fid, data))
            frames = out
        self.error = self.io.send_frames(frames)
        return frames
