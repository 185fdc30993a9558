"""Tests of the bus configuration, make_bus, the echo filter and round trips on virtual and
udp_multicast (interface-local ff11: group, hop_limit 0: nothing leaves the host)."""
from __future__ import annotations

import errno
import os
import socket
import uuid

import can
import pytest

from rtctl.can.bus import (HOST_LOCAL_GROUP, BusConfig, BusConfigError, BusOpenError, EchoFilter, drop_stray_datagrams,
                           make_bus, scenario_bus_config, stray_datagrams)
from rtctl.transport import Transport, open_transport
from peers import recv_valid
from rtctl.can.codec import Codec, ControllerState, Estimate, EstimateAssembler, TorqueAssembler

from conftest import free_udp_port, unique_group

TIMEOUT = 5.0  # generous: only bounds a failing test, never a measured quantity


@pytest.fixture(scope="module")
def codec():
    return Codec.from_dbc()


# ----------------------------------------------------------------------------- config

def test_defaults_are_the_robot():
    cfg = BusConfig()
    assert (cfg.interface, cfg.channel, cfg.bitrate, cfg.receive_own_messages, cfg.hop_limit) == \
        ("socketcan", "can0", 1_000_000, False, 0)
    assert dict(cfg.extra) == {} and hash(cfg) == hash(BusConfig())


def test_host_local_group_constant():
    assert HOST_LOCAL_GROUP.startswith("ff11:")
    BusConfig(interface="udp_multicast", channel=HOST_LOCAL_GROUP)


@pytest.mark.parametrize("channel", ["ff15:7079:7468:6f6e:6465:6d6f:6d63:6173", "239.74.163.2",
                                     "ff02::1", "ff11", "ff11::zz", "can0", "::1"])
def test_udp_multicast_refuses_groups_that_can_leave_the_host(channel):
    with pytest.raises(ValueError, match=r"bus\.channel: .*ff11"):
        BusConfig(interface="udp_multicast", channel=channel)


@pytest.mark.parametrize("hop", [1, 255, -1])
def test_udp_multicast_refuses_hop_limit_other_than_zero(hop):
    with pytest.raises(ValueError, match=r"bus\.hop_limit: got .*expected 0"):
        BusConfig(interface="udp_multicast", channel=HOST_LOCAL_GROUP, hop_limit=hop)


def test_udp_multicast_refuses_receive_own_messages():
    with pytest.raises(ValueError, match="receive_own_messages"):
        BusConfig(interface="udp_multicast", channel=HOST_LOCAL_GROUP, receive_own_messages=True)


@pytest.mark.parametrize("kw, match", [
    ({"bitrate": "fast"}, r"^bus\.bitrate: got 'fast' \(str\), expected a positive int"),
    ({"bitrate": 0}, r"^bus\.bitrate: got 0 \(int\), expected a positive int"),
    ({"bitrate": True}, r"^bus\.bitrate: got True \(bool\)"),
    ({"receive_own_messages": 1}, r"^bus\.receive_own_messages: got 1 \(int\), expected true or false"),
    ({"channel": 5}, r"^bus\.channel: got 5 \(int\)"),
    ({"interface": ""}, r"^bus\.interface: got ''"),
    ({"extra": [1, 2]}, r"^bus\.extra: got \[1, 2\] \(list\), expected a mapping"),
    ({"extra": {"channel": "x"}}, r"^bus\.extra: keys \['channel'\] are set by BusConfig"),
    ({"interface": "udp_multicast", "channel": "239.1.2.3"}, r"^bus\.channel: '239\.1\.2\.3' is not allowed"),
    ({"interface": "udp_multicast", "channel": HOST_LOCAL_GROUP, "hop_limit": 1}, r"^bus\.hop_limit: got 1"),
])
def test_errors_name_key_value_and_expectation(kw, match):
    with pytest.raises(BusConfigError, match=match):
        BusConfig(**kw)


def test_extra_is_read_only():
    cfg = BusConfig(interface="virtual", extra={"rx_queue_size": 8})
    with pytest.raises(TypeError):
        cfg.extra["rx_queue_size"] = 9  # type: ignore[index]


# ----------------------------------------------------------------------------- echo filter

def test_echo_filter_drops_each_sent_frame_once():
    f = EchoFilter(depth=4)
    f.sent(0x100, b"\x01" * 8)
    f.sent(0x100, bytearray(b"\x02" * 8))
    assert not f.is_echo(0x101, b"\x01" * 8)
    assert f.is_echo(0x100, bytearray(b"\x02" * 8)) and f.is_echo(0x100, b"\x01" * 8)
    assert not f.is_echo(0x100, b"\x01" * 8)  # only once
    assert f.own_id(0x100) and not f.own_id(0x200) and f.echoes == 2
    for k in range(10):
        f.sent(0x100, bytes([k]) * 8)
    assert not f.is_echo(0x100, bytes([0]) * 8) and f.is_echo(0x100, bytes([9]) * 8)  # depth bound


# ----------------------------------------------------------------------------- round trips

def test_make_bus_ignores_user_can_config(monkeypatch):
    monkeypatch.setenv("CAN_INTERFACE", "socketcan")
    monkeypatch.setenv("CAN_CHANNEL", "can_that_does_not_exist")
    bus = make_bus(BusConfig(interface="virtual", channel=f"t-{uuid.uuid4()}"))
    try:
        assert bus.__class__.__name__ == "VirtualBus"
    finally:
        bus.shutdown()


def test_virtual_round_trip_tick_and_estimate(codec):
    cfg = BusConfig(interface="virtual", channel=f"rtctl-test-{uuid.uuid4()}")
    ctrl, fw = open_transport(cfg, codec), open_transport(cfg, codec)
    try:
        assert ctrl.echo is None  # virtual does not echo
        ctrl.send_frames(ctrl.tx.tick_frames(42, (10.0, -20.0, 30.0, -40.0), ControllerState.RUNNING))
        fw.send_frames(fw.tx.estimate_frames(Estimate(9, 1.5, 3.0, 4.0, 0.1, 0.5, 0.0, 0.2)))
        ta, ea = TorqueAssembler(codec), EstimateAssembler(codec)
        torque_set = status = None
        for _ in range(5):
            name, values = recv_valid(fw, TIMEOUT)
            torque_set = ta.feed(name, values) or torque_set
            status = values if name == "CtrlStatus" else status
        assert torque_set.tick == 42 and torque_set.torque == pytest.approx((10, -20, 30, -40))
        assert status == (ControllerState.RUNNING, 0, 42, 0)
        est = None
        for _ in range(4):
            est = ea.feed(*recv_valid(ctrl, TIMEOUT)) or est
        assert est.seq == 9 and (est.x, est.y) == pytest.approx((3.0, 4.0))
        assert recv_valid(fw, 0.05) is None and recv_valid(ctrl, 0.05) is None
        assert sum(fw.validator.rejects.values()) == 0 and sum(ctrl.validator.rejects.values()) == 0
    finally:
        ctrl.shutdown()
        fw.shutdown()


def test_udp_multicast_round_trip_with_own_echo_filtered(codec):
    pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")
    cfg = BusConfig(interface="udp_multicast", channel=unique_group(), extra={"port": free_udp_port()})
    try:
        a, b = open_transport(cfg, codec), open_transport(cfg, codec)
    except (can.CanInitializationError, OSError) as e:  # no IPv6 multicast on this host
        pytest.skip(f"udp_multicast unavailable: {e}")
    try:
        assert a.echo is not None and b.echo is not None
        frames = a.tx.tick_frames(7, (1.0, 2.0, 3.0, 4.0), ControllerState.RUNNING)
        a.send_frames(frames)
        got = [recv_valid(b, TIMEOUT) for _ in range(5)]
        assert [n for n, _ in got] == ["TorqueCmd1", "TorqueCmd2", "TorqueCmd3", "TorqueCmd4", "CtrlStatus"]
        assert [v[2] for _, v in got[:4]] == pytest.approx([1.0, 2.0, 3.0, 4.0])

        b.send_frames((b.tx.frame("DriveStatus", (0, 0, 0, 0, 2.0, 4.0, 0, 1, 0, 0, 7)),))
        name, values = recv_valid(a, TIMEOUT)  # a's own five frames never reach it: the kernel dropped them
        assert name == "DriveStatus" and values[-1] == 7
        assert a.echo.mark != b.echo.mark and a.echo.mark and b.echo.mark
        assert recv_valid(b, 0.2) is None and recv_valid(a, 0.2) is None
        assert a.echo.echoes == 0 and b.echo.echoes == 0   # nothing was left for the (id, data) filter
        # a frame without the mark (as if python-can's datagram changed): that filter drops its echo
        cid, data = a.tx.frame("CtrlStatus", (ControllerState.RUNNING, 0, 8, 0))
        a.echo.sent(cid, data)
        a.bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        assert recv_valid(a, 0.2) is None and a.echo.echoes == 1
        assert recv_valid(b, TIMEOUT)[0] == "CtrlStatus"       # and the others get it
        for node in (a, b):
            assert sum(node.validator.rejects.values()) == 0  # echoes are not rejects
            assert node.foreign_own_id == 0
    finally:
        a.shutdown()
        b.shutdown()


def test_udp_multicast_marks_differ_though_both_processes_seeded_random_alike(codec):
    import random
    pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")
    cfg = BusConfig(interface="udp_multicast", channel=unique_group(), extra={"port": free_udp_port()})
    nodes = []
    try:
        for _ in range(2):
            random.seed(1234)                       # a scenario seed, the same in both
            nodes.append(open_transport(cfg, codec))
    except (can.CanInitializationError, OSError) as e:
        pytest.skip(f"udp_multicast unavailable: {e}")
    try:
        a, b = nodes
        assert a.echo.mark and b.echo.mark and a.echo.mark != b.echo.mark
        a.send_frames((a.tx.frame("CtrlStatus", (ControllerState.RUNNING, 0, 1, 0)),))
        assert recv_valid(b, TIMEOUT)[0] == "CtrlStatus"   # b drops only its own
    finally:
        for n in nodes:
            n.shutdown()


def test_udp_multicast_second_sender_of_our_id_is_flagged(codec):
    pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")
    cfg = BusConfig(interface="udp_multicast", channel=unique_group(), extra={"port": free_udp_port()})
    try:
        a, b = open_transport(cfg, codec), open_transport(cfg, codec)
    except (can.CanInitializationError, OSError) as e:
        pytest.skip(f"udp_multicast unavailable: {e}")
    try:
        a.send_frames((a.tx.frame("CtrlStatus", (ControllerState.RUNNING, 0, 1, 0)),))
        b.send_frames((b.tx.frame("CtrlStatus", (ControllerState.FAULT, 3, 9, 0)),))  # misconfigured: same ID as a
        assert recv_valid(a, 0.5) is None
        assert a.echo.echoes == 0 and a.foreign_own_id == 1    # its own echo: dropped by the kernel
    finally:
        a.shutdown()
        b.shutdown()


def test_can_node_skips_and_counts_rejects(codec):
    channel = f"rtctl-test-{uuid.uuid4()}"
    raw = can.Bus(interface="virtual", channel=channel, ignore_config=True)
    node = Transport(can.Bus(interface="virtual", channel=channel, ignore_config=True), codec)
    try:
        fid, data = node.tx.frame("Sync", (5, 0.002))
        for msg in [can.Message(arbitration_id=0x7FF, data=data, is_extended_id=False),
                    can.Message(arbitration_id=fid, data=data[:7], is_extended_id=False),
                    can.Message(arbitration_id=fid, data=bytes([data[0] ^ 1]) + data[1:], is_extended_id=False),
                    can.Message(arbitration_id=fid, data=data, is_extended_id=True),
                    can.Message(arbitration_id=fid, data=data, is_extended_id=False),
                    can.Message(arbitration_id=fid, data=data, is_extended_id=False)]:
            raw.send(msg)
        assert recv_valid(node, TIMEOUT) == ("Sync", (5, 0.002))
        assert recv_valid(node, 0.05) is None
        assert node.validator.rejects == {"unknown_id": 1, "wrong_length": 1, "bad_crc": 1,
                                          "out_of_range": 0, "repeated_counter": 1,
                                          "counter_jump": 0, "bad_frame_type": 1}
    finally:
        node.shutdown()
        raw.shutdown()


def test_cli_interface_switch_to_udp_multicast_takes_the_host_local_group():
    """`rtctl run --interface udp_multicast` on a robot scenario (socketcan can0) must not try
    'can0' as a multicast group; both CLIs build their bus through scenario_bus_config."""
    from rtctl.can.bus import HOST_LOCAL_GROUP, scenario_bus_config
    from rtctl.config import Bus
    robot = Bus()
    assert scenario_bus_config(robot).channel == "can0"
    cfg = scenario_bus_config(robot, "udp_multicast")
    assert (cfg.interface, cfg.channel, cfg.hop_limit) == ("udp_multicast", HOST_LOCAL_GROUP, 0)
    assert scenario_bus_config(robot, "udp_multicast", "ff11::1234").channel == "ff11::1234"
    with pytest.raises(ValueError, match="ff11"):
        scenario_bus_config(robot, "udp_multicast", "ff15::1")


def send_stray(group: str, port: int, payload: bytes) -> None:
    """A datagram that is no python-can frame, to the group and port (hop limit 0: stays here)."""
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
        s.sendto(payload, (group, port))


@pytest.mark.parametrize("payload", [b"hello, I am no CAN frame, just a datagram " * 2, b"\x00" * 40,
                                     b"\x81\xa3foo\xda\x00\x28" + b"x" * 40,     # msgpack, not a Message's fields
                                     b"\x8b\xa9timestamp\xcb" + b"\xc1" * 40])     # python-can's start, then junk
def test_udp_multicast_stray_datagram_is_counted_and_dropped(codec, payload):
    """Any UDP payload python-can cannot unpack, on the bus's group and port: the receive drops
    and counts it (bus.stray_datagrams) and goes on to the next frame; nothing raises. (One
    shorter than the kernel filter's mark offset, 28 bytes, is dropped by the kernel uncounted.)"""
    pytest.importorskip("msgpack", reason="python-can's udp_multicast needs msgpack")
    group, port = unique_group(), free_udp_port()
    cfg = BusConfig(interface="udp_multicast", channel=group, extra={"port": port})
    try:
        a, b = open_transport(cfg, codec), open_transport(cfg, codec)
    except (can.CanInitializationError, OSError) as e:
        pytest.skip(f"udp_multicast unavailable: {e}")
    try:
        send_stray(group, port, payload)
        a.send_frames((a.tx.frame("DriveStatus", (0, 0, 0, 0, 2.0, 4.0, 0, 1, 0, 0, 7)),))
        got = recv_valid(b, TIMEOUT)       # the stray came first: dropped inside this one recv
        assert got is not None and got[0] == "DriveStatus"
        assert stray_datagrams(b.bus) == 1
        assert a.bus.recv(0.5) is None and stray_datagrams(a.bus) == 1   # every node: the same policy
        send_stray(group, port, payload)
        assert b.bus.recv(0.5) is None and stray_datagrams(b.bus) == 2   # alone: a timeout, not an error
    finally:
        a.shutdown()
        b.shutdown()


def test_stray_policy_is_only_for_unpack_failures():
    """A CanOperationError from a failing socket (an OSError cause, or none) still raises."""
    class FakeBus:
        def __init__(self, exc):
            self.exc = exc

        def _recv_internal(self, timeout):
            raise self.exc

    def op_error(cause):
        try:
            try:
                raise cause
            except Exception as c:
                raise can.CanOperationError("x") from c
        except can.CanOperationError as e:
            return e

    bus = drop_stray_datagrams(FakeBus(op_error(ValueError("bad msgpack"))))
    assert bus._recv_internal(0.0) == (None, False) and bus.stray_datagrams == 1
    for exc in (op_error(OSError(100, "Network is down")), can.CanOperationError("no cause")):
        bus = drop_stray_datagrams(FakeBus(exc))
        with pytest.raises(can.CanOperationError):
            bus._recv_internal(0.0)
        assert bus.stray_datagrams == 0


def test_unknown_interface_is_a_config_error_listing_the_known_ones():
    with pytest.raises(BusConfigError, match="nosuchbus.*socketcan.*udp_multicast.*virtual"):
        BusConfig(interface="nosuchbus")
    with pytest.raises(BusConfigError, match=r"^--interface 'nosuchbus': no such python-can interface.*virtual"):
        scenario_bus_config(BusConfig(), "nosuchbus")


def test_socketcan_that_will_not_open_names_the_bus_and_what_instead(monkeypatch):
    def refuse(**kw):
        raise OSError(errno.EAFNOSUPPORT, os.strerror(errno.EAFNOSUPPORT))
    monkeypatch.setattr(can, "Bus", refuse)
    with pytest.raises(BusOpenError) as e:
        make_bus(BusConfig())
    msg = str(e.value)
    assert msg.startswith("cannot open bus socketcan can0: this kernel has no SocketCAN") and "\n" not in msg
    assert "udp_multicast" in msg and "ff11:" in msg and "tools/vcan_qemu.sh" in msg
    monkeypatch.setattr(can, "Bus", lambda **kw: (_ for _ in ()).throw(OSError(errno.ENODEV, "No such device")))
    with pytest.raises(BusOpenError, match="cannot open bus socketcan can0: no such network interface"):
        make_bus(BusConfig())
