"""One node's side of the bus: the receive policy, validation, set assembly and sending.

Shared by the controller (:class:`rtctl.node.ControllerNode`), the simulator
(:class:`firmware_sim.node.FirmwareNode`) and any peer, so that every node receives the same way
(python-can's ``BusABC.recv`` applies its filters once, whatever the backend):

1. :meth:`Transport.admit` -- our own frames coming back are dropped (udp_multicast echoes every
   frame: in the kernel by the datagram's mark where the bus allows it, else by the (ID, data)
   filter, :class:`rtctl.can.bus.EchoFilter`), and a frame on one of our own IDs that is no echo
   (a second sender: a wiring or configuration fault) is counted in ``foreign_own_id`` and dropped;
2. :meth:`Transport.check` -- E2E validation, alive counters (:class:`FrameValidator`): the
   valid frame's ``(name, values)``, or None (counted by reason in ``validator.rejects``);
3. :meth:`Transport.feed` -- the set assembler the node gave (estimates for the controller, torque
   sets for the drives): a complete, consistent set or None.

A node calls the three itself, on the frames its loop takes off the bus (it records between
them: a received frame before it is checked, a reject after).
:meth:`send_frames` sends (ID, bytes) frames through one reusable ``can.Message`` per ID carrying
the echo filter's mark; a failed send is returned, not raised (each node decides what it means). Nothing here reads a clock or logs.
"""
from __future__ import annotations

from typing import Iterable

import can

from .can.bus import UDP_MULTICAST, BusConfig, EchoFilter, make_bus
from .can.codec import Codec, FrameValidator, Transmitter


class Transport:
    def __init__(self, bus: can.BusABC, codec: Codec, *, echo_filter: EchoFilter | bool | None = None,
                 assembler=None, max_delta: int = 2, send_timeout: float | None = None):
        """``echo_filter``: an EchoFilter, True for one on ``bus`` (the kernel's where it can),
        None/False for none (a bus that does not hand a node its own frames). ``assembler``:
        an EstimateAssembler or TorqueAssembler, or None. ``send_timeout``: python-can's send
        timeout (0: non-blocking)."""
        self.bus, self.codec = bus, codec
        self.tx = Transmitter(codec)
        self.validator = FrameValidator(codec, max_delta)
        self.echo = EchoFilter(bus=bus) if echo_filter is True else (echo_filter or None)
        self.assembler = assembler
        self.send_timeout = send_timeout
        self.foreign_own_id = 0
        self.sent = 0                   # frames the last send_frames sent
        self._msgs: dict[int, can.Message] = {}
        self._mark = self.echo.mark if self.echo is not None else 0.0

    # -- receive
    def admit(self, msg: can.Message) -> bool:
        """False for our own echo and for a foreign frame on one of our IDs (both dropped)."""
        echo = self.echo
        if echo is None:
            return True
        fid = msg.arbitration_id
        if echo.is_echo(fid, msg.data):
            return False
        if echo.own_id(fid):
            self.foreign_own_id += 1
            return False
        return True

    def check(self, msg: can.Message) -> tuple[str, tuple] | None:
        """``(name, values)`` of a valid frame, else None (``validator.last_reason`` says why)."""
        return self.validator.check_message(msg)

    def feed(self, name: str, values: tuple):
        """A valid frame into the node's set assembler: the completed set or None."""
        return self.assembler.feed(name, values)

    # -- send
    def write(self, frames: Iterable[tuple[int, bytes]]) -> tuple[int, Exception | None]:
        """The loops' write step: ``send_frames``, returning how many frames went out and the
        exception that stopped the rest (None when all did)."""
        exc = self.send_frames(frames)
        return self.sent, exc

    def send_frames(self, frames: Iterable[tuple[int, bytes]]) -> Exception | None:
        """Send (ID, bytes) frames in order, each through the reusable Message of its ID (every
        python-can transport packs or copies a Message in send). None when all went out, else
        the exception that stopped the burst (``sent`` says how many went out before it)."""
        echo, send, timeout, msgs = self.echo, self.bus.send, self.send_timeout, self._msgs
        n = 0
        try:
            for fid, data in frames:
                if echo is not None:
                    echo.sent(fid, data)
                m = msgs.get(fid)
                if m is None:
                    m = msgs[fid] = can.Message(timestamp=self._mark, arbitration_id=fid, data=data,
                                                is_extended_id=False)
                elif m.dlc != len(data):
                    m.dlc = len(data)
                m.data = data
                send(m, timeout=timeout)
                n += 1
        except (can.CanError, OSError, ValueError) as exc:
            self.sent = n
            return exc
        self.sent = n
        return None

    def shutdown(self) -> None:
        self.bus.shutdown()


def open_transport(cfg: BusConfig, codec: Codec, *, assembler=None, max_delta: int = 2,
                   send_timeout: float | None = None) -> Transport:
    """``make_bus`` plus a :class:`Transport`; the echo filter is on for udp_multicast."""
    bus = make_bus(cfg)
    return Transport(bus, codec, echo_filter=cfg.interface == UDP_MULTICAST, assembler=assembler,
                     max_delta=max_delta, send_timeout=send_timeout)
