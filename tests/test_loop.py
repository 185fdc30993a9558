"""The fixed-rate loop's helpers: receiving frames between ticks (SlackReceiver) and the loop itself."""
import itertools
import threading
import time

import can
import pytest

from rtctl.loop import NS, SlackReceiver, run_fixed_rate

_chan = itertools.count()


def pair():
    ch = f"test-loop-{next(_chan)}"
    return (can.Bus(interface="virtual", channel=ch, ignore_config=True),
            can.Bus(interface="virtual", channel=ch, ignore_config=True))


def frame(i):
    return can.Message(arbitration_id=0x100 + i % 3, data=bytes([i % 256]), is_extended_id=False)


def test_slack_receiver_handles_frames_only_inside_its_window_in_order_with_arrival_times():
    peer, bus = pair()
    got = []
    rx = SlackReceiver(bus, lambda msg, now: got.append((msg.data[0], now)))
    try:
        for i in range(10):
            peer.send(frame(i))
        time.sleep(0.2)
        assert got == []                              # no window yet: the frames wait on the bus
        t_open = time.monotonic_ns() / NS
        rx.open_window(time.monotonic_ns() + int(0.3 * NS))
        deadline = time.monotonic() + 10
        while len(got) < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [i for i, _ in got] == list(range(10))
        assert all(t >= t_open for _, t in got)       # taken off the bus in the window, CLOCK_MONOTONIC
        time.sleep(0.5)                               # the window has closed
        for i in range(10, 15):
            peer.send(frame(i))
        time.sleep(0.2)
        assert len(got) == 10 and rx.frames == 10     # they wait for the next window
        with rx.lock:                                 # a tick holds the lock: nothing is handled
            rx.open_window(time.monotonic_ns() + int(0.3 * NS))
            time.sleep(0.1)
            assert len(got) == 10
        deadline = time.monotonic() + 10
        while len(got) < 15 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert [i for i, _ in got] == list(range(15))
    finally:
        rx.close()
        peer.shutdown()
        bus.shutdown()


def test_slack_receiver_reports_a_failing_bus_to_the_node():
    class Broken:
        def recv(self, timeout=None):
            raise can.CanOperationError("bus down")
    errors = []
    rx = SlackReceiver(Broken(), lambda msg, now: None, on_error=lambda exc, now: errors.append(str(exc)))
    try:
        rx.open_window(time.monotonic_ns() + int(0.2 * NS))
        deadline = time.monotonic() + 10
        while not errors and time.monotonic() < deadline:
            time.sleep(0.01)
        assert errors[:1] == ["bus down"] and rx.errors >= 1 and "bus down" in rx.last_error
    finally:
        rx.close()


class CountingNode:
    """The loop's view of a node: receive, tick, record, stop flags."""

    def __init__(self):
        self.ticks = 0
        self.frames = []
        self.overruns = 0
        self.stopped = False
        self.in_tick = False
        self.received_in_tick = 0

    def receive(self, msg, now):
        self.frames.append(msg.data[0])
        self.received_in_tick += self.in_tick

    def request_stop(self):
        self.stopped = True

    def tick(self, now):
        self.in_tick = True
        time.sleep(0.002)         # a tick that gives up the GIL: the receiver still must wait
        self.ticks += 1
        self.in_tick = False

    def record(self, now, lateness, compute):
        assert lateness >= 0 and compute >= 0


def test_fixed_rate_loop_receives_between_ticks_and_keeps_every_frame():
    """10 frames wait before the start, 40 more arrive while the loop runs (10 ms period): every
    one is handed to the node between ticks, in order, none inside a tick."""
    peer, bus = pair()
    node = CountingNode()
    for i in range(10):
        peer.send(frame(i))

    def later():
        for i in range(10, 50):
            time.sleep(0.004)
            peer.send(frame(i))
    sender = threading.Thread(target=later)
    sender.start()
    try:
        stats = run_fixed_rate(node, bus, 0.01, 0.5, rx_in_slack=True)
    finally:
        sender.join()
        peer.shutdown()
        bus.shutdown()
    assert 15 <= node.ticks + stats["overruns"] <= 70          # 50 periods, generous bounds
    assert node.frames == list(range(50))                      # every frame, in order
    assert stats["rx_frames_in_slack"] == 50 and node.received_in_tick == 0


def test_slack_receiver_never_holds_the_lock_while_it_waits_for_a_frame():
    """A receiver descheduled inside recv must not hold up the tick: the tick gets the lock at
    once even while the receiver waits on an empty bus, and a frame that came meanwhile is
    handled after the tick, stamped with its arrival time."""
    peer, bus = pair()
    got = []
    rx = SlackReceiver(bus, lambda msg, now: got.append((msg.data[0], now)))
    try:
        rx.open_window(time.monotonic_ns() + int(2.0 * NS))
        time.sleep(0.2)                               # the receiver now waits in recv
        assert rx.lock.acquire(timeout=0.05)          # a tick begins
        try:
            peer.send(frame(7))
            t_sent = time.monotonic_ns() / NS
            time.sleep(0.2)
            assert got == []                          # not inside the tick
        finally:
            rx.lock.release()
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        assert got and got[0][0] == 7 and got[0][1] < t_sent + 0.1   # arrival, not handling time
    finally:
        rx.close()
        peer.shutdown()
        bus.shutdown()


def test_a_failing_bus_stops_the_controller_with_a_bus_error(tmp_path):
    """Through the real loop and ControllerNode: a bus that raises on receive while RUNNING is a
    BUS_ERROR fault and a safe stop, and the flight record says so."""
    from rtctl.can.codec import Codec, Estimate, FaultCode, Transmitter
    from rtctl.config import load_scenario
    from rtctl.node import ControllerNode
    from rtctl.recorder import Recorder

    from conftest import SCENARIOS

    codec = Codec.from_dbc()
    sc = load_scenario(SCENARIOS / "circle.yaml", ["controller.rate_hz=100"])
    peer, bus = pair()
    tx = Transmitter(codec)

    class FailingBus:       # the real bus until told to fail
        fail = False

        def recv(self, timeout=None):
            if self.fail:
                time.sleep(min(timeout or 0.0, 0.001))
                raise can.CanOperationError("bus off")
            return bus.recv(timeout)

        def send(self, msg, timeout=None):
            bus.send(msg, timeout)
    fb = FailingBus()
    rec = Recorder(tmp_path / "run.mcap", metadata={"rtctl": {"source": "test"}})
    node = ControllerNode(sc, codec, fb, recorder=rec)

    def estimator():
        for k in range(30):
            for cid, data in tx.estimate_frames(Estimate(k + 1, time.monotonic(), sc.initial.X, sc.initial.Y,
                                                         sc.initial.theta, 0.0, 0.0, 0.0)):
                peer.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
            time.sleep(0.01)
        fb.fail = True
    th = threading.Thread(target=estimator)
    th.start()
    try:
        stats = run_fixed_rate(node, fb, 0.01, 1.0, rx_in_slack=True, exit_on_stop=True, writer=rec)
    finally:
        th.join()
        rec.close()
        peer.shutdown()
        bus.shutdown()
    assert node.stopped and node.fault == FaultCode.BUS_ERROR and node.recv_failures >= 1
    assert "bus off" in stats["rx_errors"]["last"]
    from tools.rtctl_log.reader import open_log
    import json
    texts = [json.loads(bytes(d))["message"] for _, _, d in open_log(str(tmp_path / "run.mcap")).messages(["/events"])]
    assert any("BUS_ERROR" in t and "receive failed: bus off" in t for t in texts)


def test_recv_writing_writes_while_the_bus_is_empty_and_keeps_pace_with_a_flood(tmp_path):
    from rtctl.loop import WRITE_BACKLOG_MAX, recv_writing
    from rtctl.recorder import Recorder, encode_can

    rec = Recorder(tmp_path / "w.mcap", inline=True)
    ch = rec.register("/can/rx", encode=encode_can)
    frame = can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False)
    for i in range(WRITE_BACKLOG_MAX + 100):
        rec.put(ch, i, (i / 1000, 0x7FF, False, b"\x01"))
    # a flood: a frame is always waiting; above the limit each frame taken writes one entry
    for _ in range(50):
        assert recv_writing(lambda timeout: frame, 1.0, 0.0, rec) is frame
    assert rec.backlog == WRITE_BACKLOG_MAX + 50
    while rec.backlog > WRITE_BACKLOG_MAX:      # at the limit a flood takes no writing time
        recv_writing(lambda timeout: frame, 1.0, 0.0, rec)
    recv_writing(lambda timeout: frame, 1.0, 0.0, rec)
    assert rec.backlog == WRITE_BACKLOG_MAX
    # an empty bus: the whole queue is written before the loop sleeps in recv
    calls = []

    def empty(timeout):
        calls.append(timeout)
        return None
    assert recv_writing(empty, 0.5, 0.0, rec) is None
    assert rec.backlog == 0 and calls[-1] == 0.5      # the last call is the sleeping recv
    rec.close()
    assert rec.dropped == 0 and rec.write_errors == 0


def test_lockstep_polling_at_sched_fifo_is_told_about_the_kernels_rt_throttling():
    from rtctl.loop import lockstep_throttle_warning
    msg = lockstep_throttle_warning(80, 300e-6, (950000, 1000000))
    assert "SCHED_FIFO 80" in msg and "950000" in msg and "50 ms" in msg and "lockstep_spin_us=0" in msg
    assert lockstep_throttle_warning(0, 300e-6, (950000, 1000000)) is None      # normal scheduling
    assert lockstep_throttle_warning(80, 0.0, (950000, 1000000)) is None        # sleeps, does not poll
    assert lockstep_throttle_warning(80, 300e-6, (-1, 1000000)) is None         # throttling off
    assert lockstep_throttle_warning(80, 300e-6, None) is None                  # no /proc to say


@pytest.mark.parametrize("priority", [80, 0])
def test_rtctl_run_sync_warns_when_it_polls_at_sched_fifo_under_rt_throttling(monkeypatch, capsys, priority):
    """The wiring in `rtctl run --sync`: the warning goes out before the loop starts, only at SCHED_FIFO."""
    import rtctl.loop as loop
    from rtctl.cli.common import scenario_path
    from rtctl.cli.run import run_node
    from rtctl.config import load_scenario
    ran = []
    monkeypatch.setattr(loop, "fifo_priority", lambda: priority)
    monkeypatch.setattr(loop, "rt_throttle", lambda: (950000, 1000000))
    monkeypatch.setattr(loop, "poll_budget_s", lambda spin_us: spin_us * 1e-6)
    monkeypatch.setattr(loop, "run_lockstep", lambda *a, **k: ran.append(k["poll_s"]) or {})
    sc = load_scenario(scenario_path("paper"), ["bus.interface=virtual", "bus.channel=throttle-warning"])
    run_node(sc, sync=True)
    err = capsys.readouterr().err
    assert ran == [sc.runtime.lockstep_spin_us * 1e-6]
    assert ("kernel throttles RT tasks" in err) == (priority > 0)
