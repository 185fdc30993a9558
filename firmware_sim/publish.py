"""What the robot's estimator, sensors and drives put on the bus, as frames: the node decides
when, and sends them (through the scripted faults). No bus, no clock, no logging here.

Each estimate set advances Seq; its Time is the measurement time on the bus clock. Raw mode: a
GPS fix when one is due (FixTime on the bus clock) and every tick a gyro + wheels sample with a
SensorSeq of its own (left wheels 1, 4; right wheels 2, 3). Seq, SensorSeq and the times wrap
as the DBC's signals do (``codec.limits``).
"""
from __future__ import annotations

from rtctl.can.codec import DriveStatus, Estimate, GpsFixType, Transmitter


class Publisher:
    def __init__(self, tx: Transmitter, gps_sigma: float):
        self.tx = tx
        self.limits = lim = tx.codec.limits
        self.gps_hacc = min(lim.hacc_max, gps_sigma)
        self.seq = 0                    # the last estimate set's Seq (before the wire's wrap)
        self.sensor_seq = 0
        self.last_estimate: Estimate | None = None

    def estimate(self, bus_time: float, values) -> list[tuple[int, bytes]]:
        """The four frames of the next estimate set; ValueError if it is not encodable (NaN or
        out of the DBC's range: a diverged plant), and then it is not the last estimate."""
        self.seq += 1
        est = Estimate(self.seq, bus_time, *values)
        frames = self.tx.estimate_frames(est)
        self.last_estimate = est
        return frames

    def repeat_estimate(self) -> list[tuple[int, bytes]]:
        """The last estimate set again, the same Seq (lock-step start-up); none before the first."""
        return self.tx.estimate_frames(self.last_estimate) if self.last_estimate is not None else []

    def raw(self, fix, gyro: float, wheels_left: float, wheels_right: float, bus_offset: float) -> list:
        """A GPS fix ``(t_fix, X, Y, fix_seq)`` or None, and one gyro + wheels sample; ValueError
        if not encodable."""
        f, lim = self.tx.frame, self.limits
        frames = []
        if fix is not None:
            t_fix, X, Y, seq = fix
            seq %= lim.fix_seq_modulo          # the sensor counts fixes; the wire wraps them
            frames += [f("GpsPosition", (seq, X, Y)),
                       f("GpsFixInfo", (seq, (t_fix + bus_offset) % lim.time_wrap, GpsFixType.SIMULATED, self.gps_hacc))]
        self.sensor_seq = q = (self.sensor_seq + 1) % lim.sensor_seq_modulo
        wl, wr = wheels_left, wheels_right
        frames += [f("GyroYawRate", (q, gyro)), f("WheelSpeedsFront", (q, wl, wr)), f("WheelSpeedsRear", (q, wr, wl))]
        return frames

    def drive_status(self, status: DriveStatus) -> list[tuple[int, bytes]]:
        return [self.tx.frame("DriveStatus", status)]

    def sync(self, k: int, period: float) -> list[tuple[int, bytes]]:
        return [self.tx.frame("Sync", (k, period))]
