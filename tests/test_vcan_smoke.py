"""Smoke tests on a real SocketCAN ``vcan0`` (python-can ``socketcan`` + can-utils).

These need a kernel with SocketCAN and an up ``vcan0``; everywhere else they
skip.  This machine's kernel has no CAN, so run them inside the VM::

    tools/vcan_qemu.sh .venv/bin/python -m pytest -q -p no:cacheprovider -m vcan tests/

Every wait is a condition polled against a deadline (generous: the VM is
software-emulated); no sleep-and-hope.
"""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import threading
import time
from pathlib import Path

import pytest

can = pytest.importorskip("can")

CHANNEL = "vcan0"
HAVE_VCAN = Path("/sys/class/net", CHANNEL).exists()

pytestmark = [
    pytest.mark.vcan,
    pytest.mark.skipif(
        not HAVE_VCAN,
        reason=f"no {CHANNEL} (needs a SocketCAN kernel; here run via tools/vcan_qemu.sh)",
    ),
]

TIMEOUT = 20.0  # seconds for any single condition; the VM is slow, be generous


def need_tool(name: str) -> str:
    path = shutil.which(name)
    if path is None:
        pytest.skip(f"{name} not found (Debian package can-utils)")
    return path


def open_bus(**kwargs) -> "can.BusABC":
    return can.Bus(interface="socketcan", channel=CHANNEL, ignore_config=True, **kwargs)


@pytest.fixture
def bus_pair():
    tx = open_bus()
    rx = open_bus()
    try:
        yield tx, rx
    finally:
        tx.shutdown()
        rx.shutdown()


def recv_until(bus, count: int, timeout: float = TIMEOUT, accept=lambda m: True):
    """Receive until ``count`` accepted frames arrived or the deadline passed."""
    got = []
    deadline = time.monotonic() + timeout
    while len(got) < count:
        left = deadline - time.monotonic()
        if left <= 0:
            break
        msg = bus.recv(timeout=min(left, 1.0))
        if msg is not None and accept(msg):
            got.append(msg)
    return got


def same_frame(a: "can.Message", b: "can.Message") -> bool:
    return (
        a.arbitration_id == b.arbitration_id
        and a.is_extended_id == b.is_extended_id
        and a.is_remote_frame == b.is_remote_frame
        and a.is_fd == b.is_fd
        and a.dlc == b.dlc
        and bytes(a.data) == bytes(b.data)
    )


def sample_frames() -> list["can.Message"]:
    return [
        can.Message(arbitration_id=0x123, data=b"\xde\xad\xbe\xef", is_extended_id=False),
        can.Message(arbitration_id=0x000, data=b"", is_extended_id=False),
        can.Message(arbitration_id=0x7FF, data=bytes(range(8)), is_extended_id=False),
        can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02\x03", is_extended_id=True),
        can.Message(arbitration_id=0x18FF50E5, data=bytes(8), is_extended_id=True),
        can.Message(arbitration_id=0x321, is_remote_frame=True, dlc=4, is_extended_id=False),
    ]


class LineReader:
    """Collect a subprocess's stdout lines in a thread (no blocking reads in tests)."""

    def __init__(self, proc: subprocess.Popen):
        self.lines: "queue.Queue[str]" = queue.Queue()
        self.all: list[str] = []
        self._t = threading.Thread(target=self._run, args=(proc.stdout,), daemon=True)
        self._t.start()

    def _run(self, stream):
        for line in stream:
            self.lines.put(line)

    def wait_for(self, pred, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            try:
                line = self.lines.get(timeout=min(left, 0.2))
            except queue.Empty:
                continue
            self.all.append(line)
            if pred(line):
                return True

    def drain(self, timeout: float = 5.0):
        self._t.join(timeout)
        while True:
            try:
                self.all.append(self.lines.get_nowait())
            except queue.Empty:
                return self.all


def test_vcan0_is_up():
    flags = int(Path("/sys/class/net", CHANNEL, "flags").read_text(), 16)
    assert flags & 0x1, f"{CHANNEL} is not IFF_UP"
    # ARPHRD_CAN == 280
    assert Path("/sys/class/net", CHANNEL, "type").read_text().strip() == "280"


def test_python_can_round_trip(bus_pair):
    tx, rx = bus_pair
    frames = sample_frames()
    for msg in frames:
        tx.send(msg, timeout=TIMEOUT)
    got = recv_until(rx, len(frames))
    assert len(got) == len(frames), f"received {len(got)} of {len(frames)}"
    for sent, recvd in zip(frames, got):
        assert same_frame(sent, recvd), (sent, recvd)
        assert recvd.channel == CHANNEL
        assert recvd.timestamp > 0
    # A bus does not see its own frames unless asked to.
    assert tx.recv(timeout=0.2) is None


def test_python_can_fd_round_trip():
    tx = open_bus(fd=True)
    rx = open_bus(fd=True)
    try:
        sent = can.Message(
            arbitration_id=0x456, data=bytes(range(64)), is_fd=True, bitrate_switch=True,
            is_extended_id=False,
        )
        tx.send(sent, timeout=TIMEOUT)
        (got,) = recv_until(rx, 1) or [None]
        assert got is not None, "no CAN FD frame received"
        assert same_frame(sent, got), (sent, got)
        assert got.bitrate_switch
    finally:
        tx.shutdown()
        rx.shutdown()


def test_candump_log_parses_back(bus_pair, tmp_path):
    candump = need_tool("candump")
    tx, _rx = bus_pair
    probe_id = 0x7E5
    proc = subprocess.Popen(
        [candump, "-L", CHANNEL],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, bufsize=1,
    )
    try:
        reader = LineReader(proc)
        # candump is ready once a probe frame shows up in its output.
        deadline = time.monotonic() + TIMEOUT
        started = False
        while not started and time.monotonic() < deadline and proc.poll() is None:
            tx.send(can.Message(arbitration_id=probe_id, data=b"probe", is_extended_id=False))
            started = reader.wait_for(lambda line: f" {probe_id:03X}#" in line, 0.5)
        assert started, f"candump never showed a probe frame (rc={proc.poll()})"

        frames = sample_frames()
        for msg in frames:
            tx.send(msg, timeout=TIMEOUT)
        last = frames[-1]
        last_text = f" {last.arbitration_id:03X}#R"
        assert reader.wait_for(lambda line: last_text in line, TIMEOUT), "candump missed frames"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    lines = reader.drain()

    log = tmp_path / "candump.log"
    log.write_text("".join(lines))
    parsed = [
        m for m in can.io.CanutilsLogReader(log)
        if not (m.arbitration_id == probe_id and not m.is_extended_id)
    ]
    assert len(parsed) == len(frames), "".join(lines)
    for sent, back in zip(frames, parsed):
        assert back.arbitration_id == sent.arbitration_id
        assert back.is_extended_id == sent.is_extended_id
        assert back.is_remote_frame == sent.is_remote_frame
        assert bytes(back.data) == bytes(sent.data)
        if sent.is_remote_frame:
            assert back.dlc == sent.dlc
        assert back.channel == CHANNEL
    # candump's timestamps are increasing wall-clock seconds
    stamps = [m.timestamp for m in parsed]
    assert stamps == sorted(stamps)


def test_cansend_frames_reach_python_can():
    cansend = need_tool("cansend")
    rx = open_bus()
    try:
        cases = [
            ("123#DEADBEEF", can.Message(arbitration_id=0x123, data=b"\xde\xad\xbe\xef",
                                         is_extended_id=False)),
            ("1ABCDEF0#0102", can.Message(arbitration_id=0x1ABCDEF0, data=b"\x01\x02",
                                          is_extended_id=True)),
            ("5A1#R", can.Message(arbitration_id=0x5A1, is_remote_frame=True, dlc=0,
                                  is_extended_id=False)),
            ("7FF#", can.Message(arbitration_id=0x7FF, data=b"", is_extended_id=False)),
        ]
        for text, expected in cases:
            subprocess.run([cansend, CHANNEL, text], check=True, timeout=TIMEOUT)
            got = recv_until(rx, 1)
            assert got, f"cansend {text}: nothing received"
            assert same_frame(expected, got[0]), (text, got[0])
    finally:
        rx.shutdown()


def test_cangen_200_frames_all_seen():
    cangen = need_tool("cangen")
    n = 200
    rx = open_bus()
    try:
        proc = subprocess.Popen(
            [cangen, CHANNEL, "-g", "1", "-n", str(n)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )
        # Read while cangen sends, so the socket buffer never overflows.
        got = recv_until(rx, n, timeout=TIMEOUT + n * 0.05)
        out, err = proc.communicate(timeout=TIMEOUT)
        assert proc.returncode == 0, err
        assert len(got) == n, f"saw {len(got)} of {n} cangen frames"
        assert all(not m.is_error_frame for m in got)
        assert all(0 <= m.dlc <= 8 for m in got)
        # nothing beyond the n frames
        assert rx.recv(timeout=0.5) is None
    finally:
        rx.shutdown()


def test_running_in_vm_has_readonly_tree_but_writable_tmp(tmp_path):
    """Sanity of the VM tier itself (only meaningful inside tools/vcan_qemu.sh)."""
    if os.environ.get("RTCTL_VCAN") != "1":
        pytest.skip("not inside tools/vcan_qemu.sh")
    probe = Path.cwd() / ".rtctl-vcan-write-probe"
    with pytest.raises(OSError):
        probe.write_text("x")
    (tmp_path / "ok").write_text("ok")
    assert os.environ.get("PYTHONDONTWRITEBYTECODE") == "1"
