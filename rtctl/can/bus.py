"""Bus set-up: a validated :class:`BusConfig`, ``make_bus(cfg)``, and the echo filter.

Transports are opened only through ``can.Bus(..., ignore_config=True)`` so that a
developer's ``~/.canrc`` or ``CAN_INTERFACE`` cannot redirect the robot or a test.

* robot: ``socketcan`` on ``can0`` (the default). The bitrate of a SocketCAN link is set by
  ``ip link set can0 type can bitrate 1000000``; python-can ignores it for socketcan.
* one process: ``virtual`` (python-can's in-process bus).
* several processes on one host: ``udp_multicast`` on an interface-local ``ff11:`` IPv6 group
  with ``hop_limit=0``, so that no packet can leave the host. Anything else is refused.

:func:`make_bus` is the one place a bus is opened, so the one receive policy every node (the
controller, the simulator, ``rtctl live``, the peers) shares: on udp_multicast a datagram that
python-can cannot unpack as a CAN frame (anything else sent to the group and port) is counted in
the bus's ``stray_datagrams`` and dropped -- it is not a CAN frame, so neither a bus error nor a
reason to crash; an interface python-can does not know, or a bus that cannot be opened (no
SocketCAN in this kernel, no such link), is a :class:`BusOpenError` whose one line names the
bus and says what to do.

udp_multicast hands a node its own frames back. :class:`EchoFilter` (used by every node through
:class:`rtctl.transport.Transport`) drops them by
remembering the (id, data) of recently sent frames: since every frame carries an alive
counter and a CRC, its bytes are unique per ID within the 15-frame counter period, so an
echo cannot be mistaken for another node's frame (and on CAN each ID has one sender).

Given the bus, it also has the kernel drop them before Python sees them (each echo costs a
python-can receive, ~6 us, and comes in the time the other side's answer is awaited): the
node's frames carry a random per-node mark in the sender's timestamp field of python-can's
udp_multicast datagram (a msgpack map whose first entry is ``timestamp``, a float64; every
receiver replaces the field with its own arrival time, so the mark reaches no one), and a
classic BPF socket filter on the bus's own socket (``fileno()``) drops datagrams that carry
it. Only exact own datagrams match; if python-can's layout ever changes, nothing matches and
the (id, data) filter above still drops the echoes.
"""
from __future__ import annotations

import ctypes
import errno
import ipaddress
import os
import socket
import struct
from collections import deque
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Iterable, Mapping

import can

from .codec import Codec

#: Host-local (interface-local scope) default group for udp_multicast between processes.
HOST_LOCAL_GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
UDP_MULTICAST = "udp_multicast"
_RESERVED_EXTRA = {"interface", "channel", "bitrate", "receive_own_messages", "hop_limit",
                   "ignore_config", "fd"}


class BusConfigError(ValueError):
    """A bus configuration value is wrong; the message names key path, value and expectation."""


class BusOpenError(BusConfigError):
    """The bus could not be opened; the message (one line) names the bus and what to do."""


def _known_interfaces() -> str:
    return ", ".join(sorted(can.interfaces.VALID_INTERFACES))


def _check_multicast_group(channel: str, where: str) -> None:
    try:
        addr = ipaddress.IPv6Address(channel)
    except ValueError:
        addr = None
    if addr is None or not channel.lower().startswith("ff11:"):
        raise BusConfigError(
            f"{where}: {channel!r} is not allowed for udp_multicast; expected an interface-local "
            f"IPv6 group ff11:..., e.g. {HOST_LOCAL_GROUP!r} (IPv4 and ff15: groups can leave the host)")


@dataclass(frozen=True)
class BusConfig:
    """Where the CAN frames go. Validated on construction (BusConfigError, a ValueError).

    ``extra`` holds further keyword arguments for ``can.Bus`` (e.g. ``port`` for
    udp_multicast, ``rx_queue_size`` for virtual); it is stored read-only.
    """
    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 1_000_000
    receive_own_messages: bool = False
    hop_limit: int = 0
    extra: Mapping[str, Any] = field(default_factory=dict, hash=False)

    def __post_init__(self) -> None:
        self._validate("bus")
        object.__setattr__(self, "extra", MappingProxyType(dict(self.extra)))

    def _validate(self, path: str) -> None:
        def need(key, ok, expected):
            if not ok:
                v = getattr(self, key)
                raise BusConfigError(f"{path}.{key}: got {v!r} ({type(v).__name__}), expected {expected}")

        need("interface", isinstance(self.interface, str) and self.interface in can.interfaces.VALID_INTERFACES,
             f"a python-can interface: one of {_known_interfaces()}")
        need("channel", isinstance(self.channel, str) and self.channel != "", "a channel name (str)")
        need("bitrate", type(self.bitrate) is int and self.bitrate > 0, "a positive int (bit/s)")
        need("receive_own_messages", isinstance(self.receive_own_messages, bool), "true or false")
        need("hop_limit", type(self.hop_limit) is int, "an int")
        need("extra", isinstance(self.extra, Mapping) and all(isinstance(k, str) for k in self.extra),
             "a mapping of str keys")
        clash = _RESERVED_EXTRA & set(self.extra)
        if clash:
            raise BusConfigError(f"{path}.extra: keys {sorted(clash)} are set by BusConfig itself")
        if self.interface == UDP_MULTICAST:
            _check_multicast_group(self.channel, f"{path}.channel")
            if self.hop_limit != 0:
                raise BusConfigError(f"{path}.hop_limit: got {self.hop_limit!r}, expected 0 for "
                                     "udp_multicast (packets must not leave the host)")
            if self.receive_own_messages:
                raise BusConfigError(f"{path}.receive_own_messages: udp_multicast cannot do this "
                                     "(it always echoes; see EchoFilter); expected false")


def make_bus(cfg: BusConfig) -> can.BusABC:
    """Open the bus described by ``cfg`` (always via ``can.Bus`` with ``ignore_config=True``).
    A bus that cannot be opened is a :class:`BusOpenError` (one line: the bus, why, what instead).
    On udp_multicast the bus drops stray datagrams (:func:`drop_stray_datagrams`)."""
    kw: dict[str, Any] = dict(cfg.extra)
    if cfg.interface == UDP_MULTICAST:
        kw.update(hop_limit=cfg.hop_limit, fd=False)  # classic CAN only: FD frames are dropped
    else:
        kw.update(bitrate=cfg.bitrate, receive_own_messages=cfg.receive_own_messages)
    try:
        bus = can.Bus(interface=cfg.interface, channel=cfg.channel, ignore_config=True, **kw)
    except Exception as exc:    # python-can raises several types (CanError, OSError, ValueError, ImportError, ...)
        raise BusOpenError(open_error(cfg, exc)) from exc
    if cfg.interface == UDP_MULTICAST:
        drop_stray_datagrams(bus)
    return bus


def _errno(exc: BaseException) -> int | None:
    """The errno of ``exc`` or of what caused it (python-can wraps OSErrors in CanErrors)."""
    while exc is not None:
        code = getattr(exc, "errno", None) or getattr(exc, "error_code", None)
        if isinstance(code, int):
            return code
        exc = exc.__cause__ or exc.__context__
    return None


def open_error(cfg: BusConfig, exc: BaseException) -> str:
    """One line for a bus that would not open: the bus, the cause, and what to use instead."""
    where = f"cannot open bus {cfg.interface} {cfg.channel}"
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    code = _errno(exc)
    if cfg.interface == "socketcan" and code == errno.EAFNOSUPPORT:
        return (f"{where}: this kernel has no SocketCAN ({os.strerror(code)}); on a machine without CAN run HIL "
                f"on --interface {UDP_MULTICAST} --channel {HOST_LOCAL_GROUP} (any ff11: group, "
                f"hop_limit 0), or a vcan in a VM (tools/vcan_qemu.sh)")
    if cfg.interface == "socketcan" and code == errno.ENODEV:
        return (f"{where}: no such network interface ({os.strerror(code)}); `ip -details link show` lists the "
                f"links; bring a CAN link up first (deploy/rtctl-can0.service: ip link set {cfg.channel} up type can "
                f"bitrate {cfg.bitrate}), or use a vcan (tools/vcan_qemu.sh)")
    return f"{where}: {type(exc).__name__}: {text}"


def _unpack_failure(exc: can.CanOperationError) -> bool:
    """python-can's udp_multicast raises CanOperationError for a datagram it cannot unpack
    (``raise ... from`` the msgpack or Message error) and for a failing socket (from an OSError,
    or with no cause): only the first is a stray datagram."""
    cause = exc.__cause__
    return cause is not None and not isinstance(cause, OSError)


def drop_stray_datagrams(bus: can.BusABC) -> can.BusABC:
    """Make ``bus.recv`` count (``bus.stray_datagrams``) and drop datagrams that are no CAN frame
    (the receive then goes on for the rest of its timeout, as for a frame its filters drop); a
    failing socket still raises. For a python-can udp_multicast bus (its ``_recv_internal``)."""
    inner = bus._recv_internal
    bus.stray_datagrams = 0

    def _recv_internal(timeout):
        try:
            return inner(timeout)
        except can.CanOperationError as exc:
            if not _unpack_failure(exc):
                raise
            bus.stray_datagrams += 1
            return None, False

    bus._recv_internal = _recv_internal
    return bus


def stray_datagrams(bus) -> int:
    """Datagrams ``bus`` dropped as no CAN frame (0 for a bus that has none: not udp_multicast)."""
    return int(getattr(bus, "stray_datagrams", 0))


class EchoFilter:
    """Recognises our own frames coming back (udp_multicast echoes every frame it sends).

    ``sent(id, data)`` before/after sending; ``is_echo(id, data)`` is True once per sent frame.
    ``depth`` frames per ID are remembered (more than the 15-frame counter period), so a
    reader may lag that many own frames behind before echoes leak through.
    """

    def __init__(self, depth: int = 64, bus: can.BusABC | None = None):
        self.depth = depth
        self._sent: dict[int, deque] = {}
        self.echoes = 0
        self.mark = 0.0             # the timestamp our frames carry: 0.0, or the kernel filter's mark
        if bus is not None:
            self.mark = drop_own_datagrams(bus)

    def sent(self, can_id: int, data) -> None:
        q = self._sent.get(can_id)
        if q is None:
            q = self._sent[can_id] = deque(maxlen=self.depth)
        q.append(bytes(data))

    def is_echo(self, can_id: int, data) -> bool:
        q = self._sent.get(can_id)
        if q:
            b = bytes(data)
            try:
                q.remove(b)
            except ValueError:
                return False
            self.echoes += 1
            return True
        return False

    def own_id(self, can_id: int) -> bool:
        """True if we send this ID (then a non-echo frame on it comes from a second sender)."""
        return can_id in self._sent


SO_ATTACH_FILTER = getattr(socket, "SO_ATTACH_FILTER", 26)
# where the sender's timestamp (float64, big-endian) lies in what a UDP socket's filter sees:
# the UDP header (8 bytes), then python-can's msgpack map: 0x8b (11 entries), the fixstr
# key "timestamp" (10 bytes), 0xcb (float64)
_MARK_OFFSET = 8 + 1 + 10 + 1


def drop_own_datagrams(bus: can.BusABC) -> float:
    """udp_multicast: attach a socket filter to ``bus``'s socket that drops datagrams whose
    sender's timestamp is a fresh random mark, and return the mark (send frames with
    ``timestamp=mark``); 0.0 where the bus has no socket or the system refuses (then nothing
    is dropped)."""
    try:
        fd = bus.fileno()
    except (NotImplementedError, AttributeError, OSError):
        return 0.0
    if not isinstance(fd, int) or fd < 0:
        return 0.0
    # in [1, 2): finite, never 0.0; from the OS, not ``random``, which a caller may have seeded
    # the same way in two processes (then each would drop the other's frames)
    mark = 1.0 + (int.from_bytes(os.urandom(8), "little") >> 12) / float(1 << 52)
    hi, lo = struct.unpack(">II", struct.pack(">d", mark))
    ld, jeq, ret = 0x20, 0x15, 0x06         # BPF_LD|BPF_W|BPF_ABS, BPF_JMP|BPF_JEQ|BPF_K, BPF_RET|BPF_K
    prog = [(ld, 0, 0, _MARK_OFFSET), (jeq, 0, 3, hi), (ld, 0, 0, _MARK_OFFSET + 4), (jeq, 0, 1, lo),
            (ret, 0, 0, 0), (ret, 0, 0, 0xFFFFFFFF)]
    code = ctypes.create_string_buffer(b"".join(struct.pack("HBBI", *ins) for ins in prog))
    try:
        with socket.socket(fileno=os.dup(fd)) as sock:    # the same socket: the filter is its
            sock.setsockopt(socket.SOL_SOCKET, SO_ATTACH_FILTER,
                            struct.pack("HL", len(prog), ctypes.addressof(code)))
    except OSError:
        return 0.0
    return mark


def tick_messages(codec: Codec, ids: Iterable[int], mark: float = 0.0) -> dict[int, can.Message]:
    """One ``can.Message`` per ID, to be refilled (``.data``) and sent each tick: every transport
    packs or copies a Message in send(), so none needs building per frame. ``mark``: the
    timestamp our frames carry (:class:`EchoFilter`)."""
    return {fid: can.Message(timestamp=mark, arbitration_id=fid, data=bytes(codec.by_id[fid].length),
                             is_extended_id=False) for fid in ids}


def scenario_bus_config(bus, interface: str | None = None, channel: str | None = None) -> BusConfig:
    """BusConfig from a scenario's ``bus`` section with the CLI's ``--interface``/``--channel``.

    Switching to udp_multicast on the command line without a channel takes the host-local
    group (the robot's ``can0`` is no multicast group). Used by `rtctl run` and `firmware-sim`.
    """
    if interface and interface not in can.interfaces.VALID_INTERFACES:
        raise BusConfigError(f"--interface {interface!r}: no such python-can interface; expected one of "
                             f"{_known_interfaces()}")
    iface = interface or bus.interface
    chan = channel or (HOST_LOCAL_GROUP if iface == UDP_MULTICAST and iface != bus.interface else bus.channel)
    return BusConfig(interface=iface, channel=chan, bitrate=bus.bitrate, hop_limit=bus.hop_limit,
                     receive_own_messages=bus.receive_own_messages, extra=bus.extra)
