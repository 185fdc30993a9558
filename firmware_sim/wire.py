"""What the wire does to numbers: the estimate and torque frames encoded and decoded.

The in-process simulator can run its values through the real codec (``rtctl sim --wire``)
so that it reproduces a lock-step hardware-in-the-loop run exactly: same quantization, same
heading wrap, same measurement-time resolution.
"""
from __future__ import annotations

from rtctl.can.codec import Codec, ControllerState, Estimate, EstimateAssembler, Transmitter


class WireModel:
    def __init__(self, codec: Codec | None = None):
        self.codec = codec or Codec.from_dbc()
        self.tx = Transmitter(self.codec)
        self.assembler = EstimateAssembler(self.codec)
        self.seq = 0

    def estimate(self, t_m: float, values):
        """(t_m, values) as the controller decodes them from the four estimate frames."""
        self.seq += 1
        e = None
        for cid, data in self.tx.estimate_frames(Estimate(self.seq, t_m, *values)):
            name, _, vals = self.codec.decode(cid, data)
            e = self.assembler.feed(name, vals) or e
        return e.time, (e.x, e.y, e.theta, e.vx, e.vy, e.w)

    def torques(self, tick: int, motor_torque) -> list:
        """The four motor torques as the drives decode them."""
        frames = self.tx.tick_frames(tick, motor_torque, ControllerState.RUNNING)[:4]   # then CtrlStatus
        return [self.codec.decode(cid, data)[2][2] for cid, data in frames]
