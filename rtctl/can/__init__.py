"""CAN protocol of rtctl: the DBC-compiled codec (codec), E2E helpers (e2e), bus set-up (bus).

The frame definitions live in ``config/atrv2.dbc`` and nowhere else.
"""
from .codec import (  # noqa: F401
    DEFAULT_DBC, REJECT_REASONS, Codec, ControllerState, CtrlStatus, DriveFault, DriveStatus,
    EStopSource, Estimate, EstimateAssembler, FaultCode, FrameValidator, GpsFixType,
    MessageSpec, SignalSpec, TorqueAssembler, TorqueSet, Transmitter,
)
from .e2e import crc8_j1850, e2e_crc  # noqa: F401

__all__ = [
    "DEFAULT_DBC", "REJECT_REASONS", "Codec", "ControllerState", "CtrlStatus", "DriveFault",
    "DriveStatus", "EStopSource", "Estimate", "EstimateAssembler", "FaultCode", "FrameValidator",
    "GpsFixType", "MessageSpec", "SignalSpec", "TorqueAssembler", "TorqueSet", "Transmitter",
    "crc8_j1850", "e2e_crc",
]
