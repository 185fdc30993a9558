"""E2E protection in the layout of AUTOSAR E2E profile 1 (CRC in byte 0, counter in byte 1).

CRC: CRC-8/SAE-J1850 (poly 0x1D, init 0xFF, xorout 0xFF, no reflection; check("123456789")
= 0x4B) over the 16-bit data ID, low byte then high byte (profile 1 "both bytes"), then the
payload bytes 1..7. The data ID is not sent; it makes a frame that lands on the wrong CAN ID
fail its CRC. Because the data ID is fixed per message, the CRC register after the two ID
bytes is precomputed once (:func:`crc_start`), so a frame costs seven table look-ups.

Counter: 4 bits, 0..14, +1 per frame of one ID, wrapping 14 -> 0 (15 is never sent).
A receiver accepts an increment of 1..max_delta (a gap means lost frames) and rejects 0
(a repeated frame: stuck sender or replay), see :class:`rtctl.can.codec.FrameValidator`.

Note: real AUTOSAR stacks chain ``Crc_CalculateCRC8`` calls and xor with 0xFF once more in
E2E_P01Protect, which as we read the spec ends up equal to init 0x00/xorout 0x00. We use the
plain CRC-8/SAE-J1850 parameters named in issue 3; to talk to such a stack change
``CRC_INIT``/``CRC_XOROUT`` here (nothing else depends on them).
"""
from __future__ import annotations

from functools import lru_cache

CRC_POLY = 0x1D
CRC_INIT = 0xFF
CRC_XOROUT = 0xFF
COUNTER_MODULO = 15  # counter values 0..14


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


#: CRC8_TABLE[r ^ b] is the register after feeding byte b into register r.
CRC8_TABLE: tuple[int, ...] = _make_table(CRC_POLY)


def crc8_update(register: int, data) -> int:
    """Feed bytes into a CRC-8/SAE-J1850 register (no init, no xorout)."""
    table = CRC8_TABLE
    for b in data:
        register = table[register ^ b]
    return register


def crc8_j1850(data) -> int:
    """CRC-8/SAE-J1850 of ``data`` (init 0xFF, xorout 0xFF)."""
    return crc8_update(CRC_INIT, data) ^ CRC_XOROUT


def crc_start(data_id: int) -> int:
    """Register after the data ID (low byte, then high byte): the per-message CRC seed."""
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"E2E data ID must be 16 bit, got {data_id!r}")
    return crc8_update(CRC_INIT, (data_id & 0xFF, data_id >> 8))


def e2e_crc(data_id: int, frame) -> int:
    """E2E CRC of a whole frame: data ID, then frame bytes 1.. (byte 0 is the CRC itself)."""
    return crc8_update(crc_start(data_id), memoryview(bytes(frame))[1:]) ^ CRC_XOROUT


def _power(k: int) -> tuple[int, ...]:
    """Q[b] = the register contribution of byte b fed k bytes before the end (T applied k times)."""
    q = list(range(256))
    for _ in range(k):
        q = [CRC8_TABLE[x] for x in q]
    return tuple(q)


@lru_cache(maxsize=None)
def position_tables(length: int) -> tuple[tuple[int, ...], ...]:
    """Look-up tables for the CRC of bytes 1..length-1 of a ``length``-byte frame, 2 bytes each.

    The CRC register update r <- T[r ^ b] is linear over GF(2), so the final register is
    T^n(seed) xor the sum of T^(n-i+1)(b_i) over the n = length-1 payload bytes. Table j
    covers bytes 1+2j and 2+2j, indexed by ``(frame_int >> 8*(1+2j)) & 0xFFFF`` of the
    little-endian frame integer (the last table is 256 long when n is odd). Four XORed
    look-ups instead of a chain of seven; about 1.5 MB for DLC 8, built once (~20 ms).
    """
    n = length - 1
    tables = []
    for i in range(1, length, 2):
        lo = _power(n - i + 1)
        if i + 1 < length:
            hi = _power(n - i)
            tables.append(tuple([lo[x & 0xFF] ^ hi[x >> 8] for x in range(0x10000)]))
        else:
            tables.append(lo)
    return tuple(tables)


def crc_constant(data_id: int, length: int) -> int:
    """The data-ID and xorout part of the CRC for :func:`position_tables` (T^n(seed) ^ xorout)."""
    r = crc_start(data_id)
    for _ in range(length - 1):
        r = CRC8_TABLE[r]
    return r ^ CRC_XOROUT


class TxCounters:
    """Per-CAN-ID alive counters of a sender: ``next(can_id)`` gives 0, 1, .., 14, 0, ..."""

    __slots__ = ("_next",)

    def __init__(self) -> None:
        self._next: dict[int, int] = {}

    def next(self, can_id: int) -> int:
        c = self._next.get(can_id, 0)
        self._next[can_id] = c + 1 if c < COUNTER_MODULO - 1 else 0
        return c

    def reset(self) -> None:
        self._next.clear()
