"""CAN codec for the rtctl protocol, compiled once from ``config/atrv2.dbc``.

The DBC is the only definition of the frames. :meth:`Codec.from_dbc` parses it with cantools
at start-up and generates, per message, a straight-line encoder and decoder (Python source,
compiled once, the way ``dataclasses`` builds ``__init__``): shifts, masks, raw-range checks
and scaling on one little-endian int per frame, and the E2E CRC as four XORed look-ups into
position tables (:func:`rtctl.can.e2e.position_tables`). The hot path makes no cantools call,
parses nothing and allocates only the result.

Layers, from stateless to stateful:

* :class:`Codec` -- ``encode(name, values, counter) -> bytes`` and
  ``decode(can_id, data) -> (name, counter, values) | reason``. ``values`` is a tuple in the
  DBC signal order of the message *without* CRC and Counter (``codec.fields(name)``); physical
  SI values (scale/offset applied), ints for unscaled signals.
* :class:`FrameValidator` -- receiver side: decode plus per-ID alive-counter check; rejects
  are counted by reason and never raise.
* :class:`Transmitter` -- sender side: per-ID counters plus helpers for the frames of one
  controller tick (4 torques + status) and of one estimate.
* :class:`EstimateAssembler`, :class:`TorqueAssembler` -- join the frames of one set (same
  sequence number / tick) and hand out only complete, consistent sets.

The numbers the code needs from the DBC (the period of each wrapping signal, the saturation
limits) are derived from the compiled specs once, :attr:`Codec.limits`; the enums mirror the
DBC's value tables by name and :meth:`Codec.from_dbc` refuses a DBC whose tables differ.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from enum import IntEnum
from pathlib import Path
from typing import Callable, Iterable, Mapping, NamedTuple, Sequence

from ..model import wrap_angle
from ..resources import dbc_path
from .e2e import COUNTER_MODULO, TxCounters, crc_constant, position_tables

DEFAULT_DBC = dbc_path()   # the shipped DBC; a scenario's bus.dbc (rtctl run/firmware-sim --dbc) replaces it

# Reject reasons (the keys of FrameValidator.rejects).
UNKNOWN_ID = "unknown_id"
WRONG_LENGTH = "wrong_length"
BAD_CRC = "bad_crc"
OUT_OF_RANGE = "out_of_range"
REPEATED_COUNTER = "repeated_counter"
COUNTER_JUMP = "counter_jump"
BAD_FRAME_TYPE = "bad_frame_type"  # extended ID, remote, error or FD frame, or not bytes
REJECT_REASONS = (UNKNOWN_ID, WRONG_LENGTH, BAD_CRC, OUT_OF_RANGE, REPEATED_COUNTER,
                  COUNTER_JUMP, BAD_FRAME_TYPE)

E2E_FIELDS = ("CRC", "Counter")


# ----------------------------------------------------------------------------- enums
# Mirrors of the DBC VAL_ tables, by name for the code; Codec.from_dbc refuses a DBC whose
# tables differ (check_enums).

class ControllerState(IntEnum):
    INIT = 0
    WAIT_ESTIMATE = 1
    RUNNING = 2
    FAULT = 3
    STOPPED = 4
    DISARMED = 5
    ARMED = 6
    HOLDING = 7


class OperatorCommand(IntEnum):
    """OperatorCmd.Command."""
    NONE = 0
    ARM = 1
    START = 2
    HOLD = 3
    RESUME = 4
    ABORT = 5
    RESET = 6


class FaultCode(IntEnum):
    """CtrlStatus.Fault and EStop.Reason."""
    NONE = 0
    ESTIMATE_TIMEOUT = 1
    ESTIMATE_INVALID = 2
    OVERRUN = 3
    DRIVE_FAULT = 4
    DRIVE_WATCHDOG = 5
    ESTOP = 6
    BUS_ERROR = 7
    E2E_ERRORS = 8
    TRACKING_ERROR = 9
    CONFIG = 10
    OPERATOR = 11
    SINGULARITY = 12
    INTERNAL = 255


class DriveFault(IntEnum):
    NONE = 0
    OVERCURRENT = 1
    OVERTEMP = 2
    UNDERVOLTAGE = 3
    ENCODER = 4
    COMMAND_TIMEOUT = 5
    E2E_ERRORS = 6
    ESTOP = 7
    INTERNAL = 15


class EStopSource(IntEnum):
    UNKNOWN = 0
    RTCTL = 1
    OPERATOR = 2
    SIM = 3


class GpsFixType(IntEnum):
    NO_FIX = 0
    SINGLE = 1
    DGPS = 2
    RTK_FLOAT = 3
    RTK_FIXED = 4
    SIMULATED = 5


# ----------------------------------------------------------------------------- specs

@dataclass(frozen=True)
class SignalSpec:
    """One DBC signal (Intel byte order). ``raw_min``/``raw_max`` come from the DBC min/max."""
    name: str
    start: int
    length: int
    signed: bool
    scale: float | int
    offset: float | int
    raw_min: int
    raw_max: int
    unit: str
    choices: Mapping[int, str] | None

    def to_raw(self, value: float) -> int:
        return round((value - self.offset) / self.scale)

    def to_phys(self, raw: int) -> float | int:
        return raw * self.scale + self.offset

    @property
    def phys_max(self) -> float | int:
        """The largest physical value the DBC allows."""
        return max(self.to_phys(self.raw_min), self.to_phys(self.raw_max))

    def wrap(self) -> int | float:
        """A wrapping signal (a sequence number, a tick, a clock): the physical period after
        which it repeats, ``2^length`` raw steps (an int for an unscaled signal). Refused for a
        signal whose DBC range does not span its bits (it could not wrap there)."""
        if self.signed or self.offset != 0 or (self.raw_min, self.raw_max) != (0, (1 << self.length) - 1):
            raise ValueError(f"{self.name}: not a wrapping signal (unsigned, offset 0, the DBC range spanning "
                             f"its {self.length} bits), cannot take its period")
        return (1 << self.length) * self.scale if self.scale != 1 else 1 << self.length


@dataclass(frozen=True)
class MessageSpec:
    """One DBC message, compiled. ``fields`` are the signal names without CRC and Counter.

    ``encoder(values, counter) -> bytes`` and ``decoder(data) -> (name, counter, values) |
    reason`` are generated from the DBC at start-up (``source`` holds their text): straight-
    line shifts, masks and range checks on one int, no loop and no per-frame look-up.
    """
    name: str
    frame_id: int
    length: int
    data_id: int
    senders: tuple[str, ...]
    rate_group: str | None
    signals: tuple[SignalSpec, ...]  # payload signals, in ``fields`` order
    fields: tuple[str, ...]
    encoder: Callable = field(repr=False, compare=False)
    decoder: Callable = field(repr=False, compare=False)
    source: str = field(repr=False, compare=False)


def _raw_bounds(minimum, maximum, scale, offset, length, signed) -> tuple[int, int]:
    """Raw integer range allowed by the DBC [min|max], clipped to what the bits can hold."""
    lo_bits, hi_bits = (-(1 << (length - 1)), (1 << (length - 1)) - 1) if signed else (0, (1 << length) - 1)

    def raw(phys, up):
        x = (phys - offset) / scale
        n = round(x)
        if abs(x - n) < 1e-6:  # min/max that are exact multiples of the scale
            return n
        return math.ceil(x) if up else math.floor(x)

    lo = lo_bits if minimum is None else max(lo_bits, raw(minimum, True))
    hi = hi_bits if maximum is None else min(hi_bits, raw(maximum, False))
    if scale < 0:
        lo, hi = hi, lo
    return lo, hi


def _compile_signal(msg_name: str, sig) -> SignalSpec:
    if sig.byte_order != "little_endian" or sig.is_multiplexer or sig.multiplexer_ids:
        raise ValueError(f"{msg_name}.{sig.name}: only plain little-endian (Intel) signals are supported")
    if sig.is_float:
        raise ValueError(f"{msg_name}.{sig.name}: IEEE float signals are not supported")
    lo, hi = _raw_bounds(sig.minimum, sig.maximum, sig.scale, sig.offset, sig.length, sig.is_signed)
    return SignalSpec(sig.name, sig.start, sig.length, sig.is_signed, sig.scale, sig.offset,
                      lo, hi, sig.unit or "", dict(sig.choices) if sig.choices else None)


def _generate(name: str, length: int, data_id: int, payload: Sequence[SignalSpec]) -> str:
    """Source of ``encoder``/``decoder`` for one message (see MessageSpec)."""
    tables = position_tables(length)
    crc = " ^ ".join([str(crc_constant(data_id, length))] + [
        f"P{j}[(raw >> {8 * (1 + 2 * j)}) & {len(t) - 1}]" for j, t in enumerate(tables)])
    lines = ["def decoder(data):",
             f"    if len(data) != {length}:",
             "        return WRONG_LENGTH",
             "    raw = from_bytes(data, 'little')",
             f"    if ({crc}) != raw & 255:",
             "        return BAD_CRC",
             "    c = (raw >> 8) & 15",
             "    if c == 15:",
             "        return OUT_OF_RANGE"]
    outs = []
    for i, s in enumerate(payload):
        mask = (1 << s.length) - 1
        lines.append(f"    v{i} = (raw >> {s.start}) & {mask}")
        if s.signed:
            lines.append(f"    if v{i} & {1 << (s.length - 1)}:")
            lines.append(f"        v{i} -= {1 << s.length}")
        full = (-(1 << (s.length - 1)), mask >> 1) if s.signed else (0, mask)
        if (s.raw_min, s.raw_max) != full:
            lines.append(f"    if v{i} < {s.raw_min} or v{i} > {s.raw_max}:")
            lines.append("        return OUT_OF_RANGE")
        # int results for int scale 1 / offset 0, floats otherwise: the same types as cantools
        expr = f"v{i}" if (s.scale.__class__ is int and s.scale == 1) else f"v{i} * {s.scale!r}"
        outs.append(expr if (s.offset.__class__ is int and s.offset == 0) else f"{expr} + {s.offset!r}")
    lines.append(f"    return {name!r}, c, ({', '.join(outs)}{',' if len(outs) == 1 else ''})")
    lines += ["", "def encoder(values, counter):"]
    if payload:
        lines.append(f"    {', '.join(f'v{i}' for i in range(len(payload)))}{',' if len(payload) == 1 else ''} = values")
    else:
        lines.append("    if len(values):")
        lines.append("        raise ValueError")
    lines.append("    if counter.__class__ is not int or not 0 <= counter <= 14:")
    lines.append("        raise ValueError")
    parts = ["(counter << 8)"]
    for i, s in enumerate(payload):
        x = f"v{i}" if s.offset == 0 else f"(v{i} - {s.offset!r})"
        lines.append(f"    r{i} = round({x})" if s.scale == 1 else f"    r{i} = round({x} / {s.scale!r})")
        lines.append(f"    if r{i} < {s.raw_min} or r{i} > {s.raw_max}:")
        lines.append("        raise OverflowError")
        parts.append(f"((r{i} & {(1 << s.length) - 1}) << {s.start})" if s.signed else f"(r{i} << {s.start})")
    lines.append(f"    raw = {' | '.join(parts)}")
    lines.append(f"    return (raw | ({crc})).to_bytes({length}, 'little')")
    return "\n".join(lines) + "\n"


def _compile_message(msg, rate_groups: Sequence[str] | None) -> MessageSpec:
    name = msg.name
    if msg.is_extended_frame or msg.is_fd or not 2 <= msg.length <= 8:
        raise ValueError(f"{name}: only classic CAN frames with standard IDs and DLC 2..8 are supported")
    attrs = msg.dbc.attributes if msg.dbc else {}
    if "E2EDataID" not in attrs:
        raise ValueError(f"{name}: missing E2EDataID attribute (every frame is E2E protected)")
    data_id = int(attrs["E2EDataID"].value)
    sigs = {s.name: s for s in msg.signals}
    crc, ctr = sigs.get("CRC"), sigs.get("Counter")
    if not (crc and crc.start == 0 and crc.length == 8 and ctr and ctr.start == 8 and ctr.length == 4
            and not crc.is_signed and not ctr.is_signed):
        raise ValueError(f"{name}: needs CRC at bits 0..7 and Counter at bits 8..11 (E2E profile 1 layout)")
    if (ctr.minimum, ctr.maximum) != (0, COUNTER_MODULO - 1):
        raise ValueError(f"{name}: Counter must range [0|{COUNTER_MODULO - 1}] (E2E profile 1), the DBC says "
                         f"[{ctr.minimum}|{ctr.maximum}]")
    payload = tuple(_compile_signal(name, s) for s in msg.signals if s.name not in E2E_FIELDS)
    used = 0xFFF
    for s in payload:
        bits = ((1 << s.length) - 1) << s.start
        if bits & used or s.start + s.length > 8 * msg.length:
            raise ValueError(f"{name}.{s.name}: overlaps another signal or the frame end")
        used |= bits
    group = None
    if "RateGroup" in attrs and rate_groups:
        group = rate_groups[int(attrs["RateGroup"].value)]
    source = _generate(name, msg.length, data_id, payload)
    env = {"from_bytes": int.from_bytes, "WRONG_LENGTH": WRONG_LENGTH, "BAD_CRC": BAD_CRC,
           "OUT_OF_RANGE": OUT_OF_RANGE, "round": round}
    env.update({f"P{j}": t for j, t in enumerate(position_tables(msg.length))})
    exec(compile(source, f"<rtctl.can.codec {name}>", "exec"), env)
    return MessageSpec(name, msg.frame_id, msg.length, data_id, tuple(msg.senders), group, payload,
                       tuple(s.name for s in payload), env["encoder"], env["decoder"], source)


# ----------------------------------------------------------------------------- codec

class Codec:
    """Stateless encoder/decoder for all messages of the DBC. Build once with :meth:`from_dbc`."""

    def __init__(self, messages: Iterable[MessageSpec]):
        self.messages: dict[str, MessageSpec] = {m.name: m for m in messages}
        self.by_id: dict[int, MessageSpec] = {m.frame_id: m for m in self.messages.values()}
        if len(self.by_id) != len(self.messages):
            raise ValueError("duplicate frame IDs in DBC")
        if len({m.data_id for m in self.messages.values()}) != len(self.messages):
            raise ValueError("E2E data IDs must be unique per message")
        self._decoders = {m.frame_id: m.decoder for m in self.messages.values()}
        self._encoders = {m.name: (m.encoder, m.fields) for m in self.messages.values()}

    @classmethod
    def from_dbc(cls, path: str | Path = DEFAULT_DBC) -> "Codec":
        """Parse the DBC with cantools (start-up only) and compile every message."""
        import cantools  # start-up only; the hot path never touches cantools

        db = cantools.database.load_file(str(path), database_format="dbc")
        defs = db.dbc.attribute_definitions if db.dbc else {}
        groups = defs["RateGroup"].choices if "RateGroup" in defs else None
        codec = cls(_compile_message(m, groups) for m in db.messages)
        check_enums(codec)
        codec.limits            # derived now: a DBC the code cannot use fails at start-up
        return codec

    def spec(self, name: str) -> MessageSpec:
        return self.messages[name]

    def signal(self, name: str, signal: str) -> SignalSpec:
        """The compiled spec of payload signal ``signal`` of message ``name``."""
        spec = self.messages[name]
        return spec.signals[spec.fields.index(signal)]

    @cached_property
    def limits(self) -> "Limits":
        """The protocol's wraps, moduli and limits, read from the message specs (once)."""
        return Limits.of(self)

    def frame_id(self, name: str) -> int:
        return self.messages[name].frame_id

    def fields(self, name: str) -> tuple[str, ...]:
        return self.messages[name].fields

    def as_dict(self, name: str, values: Sequence) -> dict:
        return dict(zip(self.messages[name].fields, values))

    def encode(self, name: str, values, counter: int) -> bytes:
        """Frame bytes for message ``name`` with alive ``counter`` (0..14) and its E2E CRC.

        ``values``: a sequence (tuple, list, NamedTuple, numpy array) in ``fields(name)``
        order, or a mapping field -> value, in SI units. Values are rounded to the nearest
        raw step. Raises ValueError (a caller bug, not a bus event) for a value outside the
        DBC min/max, NaN/inf, a wrong number of values or a bad counter; KeyError for an
        unknown name.
        """
        encoder, names = self._encoders[name]
        if values.__class__ is not tuple and isinstance(values, Mapping):
            values = [values[f] for f in names]
        try:
            return encoder(values, counter)
        except (OverflowError, ValueError, TypeError):
            self._raise_bad_value(self.messages[name], values, counter)

    @staticmethod
    def _raise_bad_value(spec: MessageSpec, values, counter):
        if len(values) != len(spec.signals):
            raise ValueError(f"{spec.name}: expected {len(spec.fields)} values {spec.fields}, "
                             f"got {len(values)}") from None
        if counter.__class__ is not int or not 0 <= counter < COUNTER_MODULO:
            raise ValueError(f"{spec.name}: alive counter must be an int 0..14, got {counter!r}") from None
        for s, v in zip(spec.signals, values):
            try:
                if s.raw_min <= s.to_raw(v) <= s.raw_max:
                    continue
            except (OverflowError, ValueError, TypeError):
                pass
            lo, hi = sorted((s.to_phys(s.raw_min), s.to_phys(s.raw_max)))
            raise ValueError(f"{spec.name}.{s.name} = {v!r} is outside [{lo}, {hi}] {s.unit}".rstrip()) from None
        raise ValueError(f"{spec.name}: cannot encode {values!r}") from None

    def decode(self, can_id: int, data) -> tuple[str, int, tuple] | str:
        """``(name, counter, values)`` for a well-formed frame, else a reject-reason string.

        Checks, in order: known ID, length, CRC, raw value of every signal within the DBC
        min/max (the counter's max is 14). The alive-counter sequence is stateful and lives
        in :class:`FrameValidator`. Never raises for any bytes-like ``data``.
        """
        decoder = self._decoders.get(can_id)
        if decoder is None:
            return UNKNOWN_ID
        return decoder(data)


# ----------------------------------------------------------------------------- receiver

class FrameValidator:
    """Receiver-side E2E check: decode, then the per-ID alive counter.

    ``check(can_id, data)`` returns ``(name, values)`` or None. A rejected frame increments
    ``rejects[reason]`` and sets ``last_reason``; nothing here raises.

    Counter rule (E2E profile 1 style): increment ``d = (new - last) mod 15``; ``d == 0`` is
    a repeated frame (rejected, reference kept: a stuck or replayed frame must never feed the
    drive watchdog); ``1 <= d <= max_delta`` is accepted (``d - 1`` frames were lost, added to
    ``lost``); ``d > max_delta`` is rejected as a jump and the reference moves to the new
    value, so the stream resynchronises on the next consecutive frame (e.g. after a sender
    restart). The first frame of an ID, or the first after :meth:`reset`, is accepted.
    """

    def __init__(self, codec: Codec, max_delta: int = 2):
        if not 1 <= max_delta <= COUNTER_MODULO - 2:
            raise ValueError(f"max_delta must be 1..{COUNTER_MODULO - 2}, got {max_delta!r}")
        self.codec = codec
        self.max_delta = max_delta
        self.rejects: dict[str, int] = dict.fromkeys(REJECT_REASONS, 0)
        self.accepted = 0
        self.lost = 0
        self.last_reason: str | None = None
        self._last: dict[int, int] = {}

    def reset(self, can_id: int | None = None) -> None:
        """Forget the counter history (of one ID, or of all)."""
        if can_id is None:
            self._last.clear()
        else:
            self._last.pop(can_id, None)

    def _reject(self, reason: str) -> None:
        self.rejects[reason] += 1
        self.last_reason = reason
        return None

    def check(self, can_id: int, data) -> tuple[str, tuple] | None:
        try:
            r = self.codec.decode(can_id, data)
        except Exception:  # data that is not bytes-like: never let the receiver raise
            r = BAD_FRAME_TYPE
        if r.__class__ is str:
            return self._reject(r)
        name, counter, values = r
        last = self._last.get(can_id)
        if last is not None:
            d = (counter - last) % COUNTER_MODULO
            if d == 0:
                return self._reject(REPEATED_COUNTER)
            if d > self.max_delta:
                self._last[can_id] = counter
                return self._reject(COUNTER_JUMP)
            self.lost += d - 1
        self._last[can_id] = counter
        self.accepted += 1
        return name, values

    def check_message(self, msg) -> tuple[str, tuple] | None:
        """:meth:`check` for a ``can.Message``; extended/remote/error/FD frames are rejected."""
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd:
            return self._reject(BAD_FRAME_TYPE)
        return self.check(msg.arbitration_id, msg.data)


# ----------------------------------------------------------------------------- typed sets

TORQUE_MESSAGES = ("TorqueCmd1", "TorqueCmd2", "TorqueCmd3", "TorqueCmd4")
ESTIMATE_MESSAGES = ("EstimateX", "EstimateY", "EstimateYaw", "EstimateTime")
RAW_SENSOR_MESSAGES = ("GpsPosition", "GpsFixInfo", "GyroYawRate", "WheelSpeedsFront", "WheelSpeedsRear")

# The enums above against the DBC's value tables: checked when a codec is built from a DBC.
ENUM_SIGNALS = ((ControllerState, "CtrlStatus", "State"), (FaultCode, "CtrlStatus", "Fault"),
                (OperatorCommand, "OperatorCmd", "Command"),
                (FaultCode, "EStop", "Reason"), (DriveFault, "DriveStatus", "Fault"),
                (EStopSource, "EStop", "Source"), (GpsFixType, "GpsFixInfo", "FixType"))


@dataclass(frozen=True)
class Limits:
    """What the code needs to know of the DBC's numbers, derived from the compiled message
    specs (:meth:`Codec.limits`), so that the DBC stays their only definition: the period of
    each wrapping signal and the saturation limits of the others."""
    time_wrap: float            # EstimateTime.Time (and GpsFixInfo.FixTime, the same clock), s
    estimate_seq_modulo: int    # EstimateX/Y/Yaw/Time.Seq
    tick_modulo: int            # TorqueCmd1..4.Tick (and CtrlStatus.Tick, Sync.Tick)
    tick_echo_modulo: int       # DriveStatus.TickEcho: the low bits of the applied set's Tick
    fix_seq_modulo: int         # GpsPosition/GpsFixInfo.FixSeq
    sensor_seq_modulo: int      # GyroYawRate/WheelSpeeds*.SensorSeq
    overruns_max: int           # CtrlStatus.Overruns saturates here
    sync_period_max: float      # Sync.Period, s
    hacc_max: float             # GpsFixInfo.HAcc, m

    @classmethod
    def of(cls, codec: "Codec") -> "Limits":
        sig = codec.signal

        def same(what, pairs):
            """One value shared by several signals (e.g. every Tick); refused if they differ."""
            vals = {sig(m, s).wrap() for m, s in pairs}
            if len(vals) != 1:
                raise ValueError(f"DBC: {what} differs between {', '.join(f'{m}.{s}' for m, s in pairs)}")
            return vals.pop()

        return cls(
            time_wrap=same("the time wrap", (("EstimateTime", "Time"), ("GpsFixInfo", "FixTime"))),
            estimate_seq_modulo=same("the estimate Seq", [(n, "Seq") for n in ESTIMATE_MESSAGES]),
            tick_modulo=same("the Tick", [*((n, "Tick") for n in TORQUE_MESSAGES), ("CtrlStatus", "Tick"),
                                          ("Sync", "Tick")]),
            tick_echo_modulo=sig("DriveStatus", "TickEcho").wrap(),
            fix_seq_modulo=same("the FixSeq", (("GpsPosition", "FixSeq"), ("GpsFixInfo", "FixSeq"))),
            sensor_seq_modulo=same("the SensorSeq", [(n, "SensorSeq") for n in RAW_SENSOR_MESSAGES[2:]]),
            overruns_max=sig("CtrlStatus", "Overruns").phys_max,
            sync_period_max=sig("Sync", "Period").phys_max,
            hacc_max=sig("GpsFixInfo", "HAcc").phys_max,
        )


def check_enums(codec: "Codec") -> None:
    """Refuse a DBC whose value tables differ from the enums the code uses by name."""
    for enum, msg, name in ENUM_SIGNALS:
        got = dict(codec.signal(msg, name).choices or {})
        want = {e.value: e.name for e in enum}
        if {int(k): str(v) for k, v in got.items()} != want:
            raise ValueError(f"DBC: the value table of {msg}.{name} is {got}, the code's {enum.__name__} is {want}")


def wrapped_age(now: float, then: float, wrap: float) -> float:
    """``now - then`` for two readings of a clock signal that wraps every ``wrap`` (the
    nearest difference, in [-wrap/2, wrap/2])."""
    a = (now - then) % wrap
    return a - wrap if a > wrap / 2 else a


class CtrlStatus(NamedTuple):
    """CtrlStatus payload, in DBC order (so ``CtrlStatus(*values)`` converts a decode)."""
    state: int
    fault: int
    tick: int
    overruns: int


class DriveStatus(NamedTuple):
    """DriveStatus payload, in DBC order. Torques in N m (per side: left = motors 1+4)."""
    sat1: int
    sat2: int
    sat3: int
    sat4: int
    torque_left: float
    torque_right: float
    watchdog: int
    enabled: int
    estop_latched: int
    fault: int
    tick_echo: int


class Estimate(NamedTuple):
    """One consistent state estimate, SI: world pose of G, body velocities, measurement time."""
    seq: int
    time: float  # s, unwrapped by EstimateAssembler (continuous clock assumed)
    x: float
    y: float
    theta: float
    vx: float
    vy: float
    w: float


class TorqueSet(NamedTuple):
    """The four motor torques (N m, motors 1..4) of one controller tick."""
    tick: int
    torque: tuple[float, float, float, float]
    enable: tuple[int, int, int, int]


def _snake(name: str) -> str:
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).lower()


def _require_fields(codec: Codec, name: str, expected: Sequence[str]) -> None:
    """The typed helpers hard-code field order for speed; fail at start-up if the DBC moved."""
    got = tuple(_snake(f) for f in codec.fields(name))
    if got != tuple(expected):
        raise ValueError(f"DBC layout of {name} is {got}, helpers expect {tuple(expected)}")


class Transmitter:
    """Sender side: keeps one alive counter per frame ID and builds frames as (id, bytes)."""

    def __init__(self, codec: Codec):
        self.codec = codec
        self.counters = TxCounters()
        for n in TORQUE_MESSAGES:
            _require_fields(codec, n, ("enable", "tick", "torque"))
        _require_fields(codec, "CtrlStatus", CtrlStatus._fields)
        _require_fields(codec, "DriveStatus", DriveStatus._fields)
        for n, f in zip(ESTIMATE_MESSAGES, (("seq", "x", "vx"), ("seq", "y", "vy"),
                                            ("seq", "theta", "w"), ("seq", "time"))):
            _require_fields(codec, n, f)
        self._torque_ids = tuple(codec.frame_id(n) for n in TORQUE_MESSAGES)
        self._status_id = codec.frame_id("CtrlStatus")
        self.tick_ids = (*self._torque_ids, self._status_id)    # what tick_frames sends, in order
        # the compiled encoders themselves: a tick's frames skip Codec.encode's dispatch
        self._torque_enc = tuple(codec.spec(n).encoder for n in TORQUE_MESSAGES)
        self._status_enc = codec.spec("CtrlStatus").encoder
        self._est_ids = tuple(codec.frame_id(n) for n in ESTIMATE_MESSAGES)
        lim = codec.limits
        self._overruns_max, self._seq_modulo, self._time_wrap = lim.overruns_max, lim.estimate_seq_modulo, lim.time_wrap

    def frame(self, name: str, values) -> tuple[int, bytes]:
        """Any message: values as for :meth:`Codec.encode`; the counter advances per ID."""
        fid = self.codec.messages[name].frame_id
        return fid, self.codec.encode(name, values, self.counters.next(fid))

    def tick_frames(self, tick: int, torques: Sequence[float], state: int, fault: int = 0,
                    overruns: int = 0, enable: bool = True) -> list[tuple[int, bytes]]:
        """TorqueCmd1..4 (N m, motors 1..4) and CtrlStatus of one tick, in send order."""
        if len(torques) != 4:
            raise ValueError(f"need 4 torques, got {len(torques)}")
        nxt, en = self.counters.next, 1 if enable else 0
        status = (state, fault, tick, min(overruns, self._overruns_max))
        try:
            out = [(fid, enc((en, tick, t), nxt(fid))) for enc, fid, t in zip(self._torque_enc, self._torque_ids, torques)]
            out.append((self._status_id, self._status_enc(status, nxt(self._status_id))))
            return out
        except (OverflowError, ValueError, TypeError):   # a caller bug: Codec.encode names the value
            enc = self.codec.encode
            for n, t in zip(TORQUE_MESSAGES, torques):
                enc(n, (en, tick, t), 0)
            enc("CtrlStatus", status, 0)
            raise

    def estimate_frames(self, est: Estimate) -> list[tuple[int, bytes]]:
        """The four frames of one estimate. Theta is wrapped to [-pi, pi); seq and time are
        taken modulo their signals' wraps (``codec.limits``)."""
        enc, nxt, ids = self.codec.encode, self.counters.next, self._est_ids
        seq = est.seq % self._seq_modulo
        theta = wrap_angle(est.theta)
        return [
            (ids[0], enc("EstimateX", (seq, est.x, est.vx), nxt(ids[0]))),
            (ids[1], enc("EstimateY", (seq, est.y, est.vy), nxt(ids[1]))),
            (ids[2], enc("EstimateYaw", (seq, theta, est.w), nxt(ids[2]))),
            (ids[3], enc("EstimateTime", (seq, est.time % self._time_wrap), nxt(ids[3]))),
        ]


class _SetAssembler:
    """Joins the frames of one set (same key field) and emits each set once, when complete.

    Sets complete in arrival order; a set older than the newest emitted one (modular key
    comparison) is dropped as stale, unless ``resync`` stale sets come in a row (the sender
    restarted), which then are taken as the new sequence; ``resync=None`` never does (the
    drives: a sender stuck on one key must not feed their watchdog). At most ``window``
    incomplete sets are kept; the oldest is dropped first (a set that lost a frame never
    completes). ``stale`` counts the dropped stale sets, ``newest`` is the newest key emitted.
    """

    def __init__(self, codec: Codec, members: Sequence[str], key_field: str, modulo: int,
                 window: int = 4, resync: int | None = 3):
        self._slot = {n: i for i, n in enumerate(members)}
        self._key_pos = {n: codec.fields(n).index(key_field) for n in members}
        self._n = len(members)
        self._modulo, self._window, self._resync = modulo, window, resync
        self._pending: dict[int, list] = {}
        self._newest: int | None = None
        self._stale_run = 0
        self.stale = 0

    def reset(self) -> None:
        self._pending.clear()
        self._newest = None
        self._stale_run = 0

    @property
    def newest(self) -> int | None:
        return self._newest

    def _feed(self, name: str, values: tuple) -> list | None:
        slot = self._slot.get(name)
        if slot is None:
            return None
        key = values[self._key_pos[name]]
        parts = self._pending.get(key)
        if parts is None:
            if len(self._pending) >= self._window:
                del self._pending[next(iter(self._pending))]
            parts = self._pending[key] = [None] * self._n
        parts[slot] = values
        if None in parts:
            return None
        del self._pending[key]
        newest = self._newest
        if newest is not None and not 0 < (key - newest) % self._modulo < self._modulo // 2:
            self.stale += 1
            self._stale_run += 1
            if self._resync is None or self._stale_run < self._resync:
                return None
        self._stale_run = 0
        self._newest = key
        return parts


class EstimateAssembler(_SetAssembler):
    """Feed validated estimate frames; ``feed`` returns an :class:`Estimate` when one completes.

    ``latest`` is the newest consistent estimate (all four frames with one Seq) or None.
    Measurement time is unwrapped across the Time signal's wrap, assuming a continuous clock;
    call :meth:`reset` when the estimator restarts.
    """

    def __init__(self, codec: Codec, window: int = 4):
        super().__init__(codec, ESTIMATE_MESSAGES, "Seq", codec.limits.estimate_seq_modulo, window)
        self._wrap = codec.limits.time_wrap
        self.latest: Estimate | None = None
        self._t_last: float | None = None
        self._t_offset = 0.0

    def reset(self) -> None:
        super().reset()
        self.latest, self._t_last, self._t_offset = None, None, 0.0

    def feed(self, name: str, values: tuple) -> Estimate | None:
        p = self._feed(name, values)
        if p is None:
            return None
        (seq, x, vx), (_, y, vy), (_, theta, w), (_, t) = p
        if self._t_last is not None and t < self._t_last - self._wrap / 2:
            self._t_offset += self._wrap
        self._t_last = t
        self.latest = Estimate(seq, t + self._t_offset, x, y, theta, vx, vy, w)
        return self.latest


class TorqueAssembler(_SetAssembler):
    """Firmware side: ``feed`` returns a :class:`TorqueSet` once TorqueCmd1..4 of one tick are in."""

    def __init__(self, codec: Codec, window: int = 4, resync: int | None = 3):
        super().__init__(codec, TORQUE_MESSAGES, "Tick", codec.limits.tick_modulo, window, resync)
        self.latest: TorqueSet | None = None

    def feed(self, name: str, values: tuple) -> TorqueSet | None:
        p = self._feed(name, values)
        if p is None:
            return None
        self.latest = TorqueSet(p[0][1], tuple(v[2] for v in p), tuple(v[0] for v in p))
        return self.latest
