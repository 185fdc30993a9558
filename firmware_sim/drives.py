"""The drive firmware as a pure part: what the four motors apply, the command watchdog and the
e-stop latch. No bus, no clock, no logging: the node feeds it complete torque sets and the bus
time, and logs what the returned flags say.

As the DBC says: a complete TorqueCmd1..4 set with a Tick newer than the last accepted one (the
set assembler drops the others) is applied and feeds the watchdog; Enable=0 motors get zero
torque (the watchdog is still fed). No fresh set for ``watchdog_s``: all four torques zero,
DriveStatus.Watchdog=1, until a fresh set clears it. An EStop latches zero torque until the
simulator restarts. Until the first set with Enable=1 the drives are not enabled.
"""
from __future__ import annotations

from rtctl.can.codec import DriveFault, DriveStatus, TorqueSet

ZERO4 = (0.0, 0.0, 0.0, 0.0)


class Drives:
    def __init__(self, limit: float, watchdog_s: float, tick_echo_modulo: int):
        self.limit, self.watchdog_s, self.tick_echo_modulo = limit, watchdog_s, tick_echo_modulo
        self.cmd = ZERO4
        self.enable = (0, 0, 0, 0)
        self.enabled = False         # a set with Enable=1 has arrived: the plant runs
        self.t_last_cmd: float | None = None   # bus time of the last fresh set
        self.watchdog = False
        self.estop = False
        self.sets_applied = 0

    def command(self, s: TorqueSet, now: float) -> tuple[bool, bool]:
        """A fresh set at bus time ``now``; returns (the watchdog was cleared, the drives were
        enabled by it)."""
        self.t_last_cmd = now
        self.cmd, self.enable = s.torque, s.enable
        self.sets_applied += 1
        cleared = self.watchdog
        self.watchdog = False
        enabled = not self.enabled and any(s.enable) and not self.estop
        if enabled:
            self.enabled = True
        return cleared, enabled

    def latch_estop(self) -> bool:
        """True if this latched it (it was not yet)."""
        if self.estop:
            return False
        self.estop = True
        return True

    def expire(self, now: float) -> bool:
        """The watchdog at bus time ``now``: True if it trips now."""
        if (self.enabled and not self.watchdog and not self.estop
                and now - self.t_last_cmd >= self.watchdog_s - 1e-9):
            self.watchdog = True
            return True
        return False

    def applying(self) -> bool:
        return self.enabled and not self.watchdog and not self.estop

    def torques(self) -> list[float]:
        """The four torques the drives put out now (before the motors' own limit)."""
        if self.applying():
            return [c if en else 0.0 for c, en in zip(self.cmd, self.enable)]
        return [0.0, 0.0, 0.0, 0.0]

    def status(self, applied, newest_tick: int | None) -> DriveStatus:
        """DriveStatus with the motors' ``applied`` torques and the newest set's Tick."""
        lim, run = self.limit, self.applying()
        sat = [int(run and bool(e) and abs(c) > lim) for c, e in zip(self.cmd, self.enable)]
        fault = DriveFault.ESTOP if self.estop else DriveFault.COMMAND_TIMEOUT if self.watchdog else DriveFault.NONE
        return DriveStatus(*sat, applied[0] + applied[3], applied[1] + applied[2], int(self.watchdog),
                           int(run and any(self.enable)), int(self.estop), int(fault),
                           (newest_tick or 0) % self.tick_echo_modulo)
