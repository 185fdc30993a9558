"""The fixed-rate loop's helpers: receiving frames between ticks (SlackReceiver) and the loop itself.

Most of it on a simulated clock (rtctl.clock.ManualClock) and bus (clocked.SimBus): exact
times, no sleeping. The receiver's thread is tested on its own, and one run of the loop on the
real clock and a real (virtual) bus is the real-time tier (``-m realtime``)."""
import itertools
import queue
import threading
import time
import types

import can
import pytest

from clocked import MS, SimBus
from rtctl.clock import MONOTONIC, ManualClock
from rtctl.loop import NS, SlackReceiver, run_fixed_rate

_chan = itertools.count()
GUARD = 100_000                 # SlackReceiver's default guard_us, in ns


def pair():
    ch = f"test-loop-{next(_chan)}"
    return (can.Bus(interface="virtual", channel=ch, ignore_config=True),
            can.Bus(interface="virtual", channel=ch, ignore_config=True))


def frame(i):
    return can.Message(arbitration_id=0x100 + i % 3, data=bytes([i % 256]), is_extended_id=False)


def test_slack_receiver_handles_frames_only_inside_its_window_in_order_with_arrival_times():
    clk = ManualClock(10 * NS)
    bus = SimBus(clk)
    got = []
    rx = SlackReceiver(bus, lambda msg, now: got.append((msg.data[0], now)), clock=clk, thread=False)
    t0 = clk.now_ns()
    for i in range(10):
        bus.send_at(t0 - 1000 + i, frame(i))                 # already waiting on the bus
    for i in range(10, 15):
        bus.send_at(t0 + (i - 9) * MS, frame(i))             # arriving in the window, 1..5 ms
    bus.send_at(t0 + 10 * MS - GUARD // 2, frame(15))        # in the guard before the wake-up
    bus.send_at(t0 + 12 * MS, frame(16))                     # during the next tick
    rx.open_window(t0 + 10 * MS)                             # the loop wakes up at 10 ms
    assert [i for i, _ in got] == list(range(15)) and rx.frames == 15
    assert all(t == t0 / NS for _, t in got[:10])            # taken off the bus as the window opened
    assert [t for _, t in got[10:]] == [(t0 + j * MS) / NS for j in range(1, 6)]   # at their arrival
    assert clk.now_ns() == t0 + 10 * MS - GUARD              # the window ended its guard before the wake-up
    clk.set(t0 + 20 * MS)                                    # a tick (10 ms long), then the next window
    rx.open_window(t0 + 30 * MS)
    assert [i for i, _ in got] == list(range(17))            # in bus order, none lost
    assert got[15][1] == got[16][1] == (t0 + 20 * MS) / NS   # they waited through the tick
    assert clk.now_ns() == t0 + 30 * MS - GUARD
    rx.close()


def test_a_window_that_closes_while_frames_wait_leaves_them_for_the_next_in_order():
    """Handling takes time too: a window that closes in the middle of a burst leaves the rest on
    the bus until the next window, in order (a frame being handled is not cut short)."""
    clk = ManualClock()
    bus = SimBus(clk)
    got = []

    def slow_handle(msg, now):      # each frame takes the node 3 ms
        got.append((msg.data[0], now))
        clk.advance(3 * MS)
    rx = SlackReceiver(bus, slow_handle, clock=clk, thread=False)
    for i in range(6):
        bus.send_at(0, frame(i))
    rx.open_window(10 * MS)
    assert [i for i, _ in got] == [0, 1, 2, 3]               # at 0, 3, 6, 9 ms; the window ends at 9.9
    clk.set(20 * MS)
    rx.open_window(30 * MS)
    assert [i for i, _ in got] == list(range(6)) and rx.frames == 6
    # each stamped when taken off the bus: one at a time, after the one before was handled
    assert [t for _, t in got] == [t * MS / NS for t in (0, 3, 6, 9, 20, 23)]
    rx.close()


def test_slack_receiver_reports_a_failing_bus_to_the_node():
    clk = ManualClock(5 * NS)

    class Broken:
        def recv(self, timeout=None):
            raise can.CanOperationError("bus down")
    errors = []
    rx = SlackReceiver(Broken(), lambda msg, now: None, on_error=lambda exc, now: errors.append((str(exc), now)),
                       clock=clk, thread=False)
    rx.open_window(clk.now_ns() + 200 * MS)
    assert errors == [("bus down", 5.0)]                     # reported once: the window ends, no busy retry
    assert rx.errors == 1 and "bus down" in rx.last_error and rx.frames == 0
    rx.open_window(clk.now_ns() + 200 * MS)
    assert len(errors) == 2                                  # and again in the next window
    rx.close()


class BlockingBus:
    """recv waits on a queue the test fills (for the receiver's own thread)."""

    def __init__(self):
        self.q = queue.Queue()
        self.in_recv = threading.Event()

    def recv(self, timeout=None):
        self.in_recv.set()
        try:
            return self.q.get(timeout=min(timeout, 0.05))    # short waits: close() is prompt
        except queue.Empty:
            return None


def test_slack_receiver_never_holds_the_lock_while_it_waits_for_a_frame():
    """A receiver descheduled inside recv must not hold up the tick: the tick gets the lock at
    once even while the receiver waits on an empty bus, and a frame that came meanwhile is
    handled after the tick, stamped with its arrival time. The receiver's own thread, on a
    simulated clock (the waits are on conditions; their bounds only end a failing test)."""
    clk = ManualClock(NS)
    bus = BlockingBus()
    got = []
    rx = SlackReceiver(bus, lambda msg, now: got.append((msg.data[0], now)), clock=clk)
    try:
        rx.open_window(clk.now_ns() + 2 * NS)
        assert bus.in_recv.wait(10)                          # the receiver now waits in recv
        assert rx.lock.acquire(timeout=1.0)                  # a tick begins
        try:
            clk.advance(5 * MS)
            t_sent = clk.now_ns() / NS
            bus.q.put(frame(7))
            deadline = time.monotonic() + 10
            while bus.q.qsize() or not rx._pending:          # taken off the bus, waiting for the lock
                assert time.monotonic() < deadline
                time.sleep(0.001)
            clk.advance(100 * MS)                            # the tick takes 100 ms
            assert got == []                                 # not inside the tick
        finally:
            rx.lock.release()
        deadline = time.monotonic() + 10
        while not got:
            assert time.monotonic() < deadline
            time.sleep(0.001)
        assert got == [(7, t_sent)]                          # its arrival, not the tick's end
    finally:
        rx.close()


class CountingNode:
    """The loop's view of a node: receive, update, sent, record, stop flags. On a simulated clock each
    tick takes ``tick_ns`` of it (``slow``: {tick number: ns} for particular ones)."""

    def __init__(self, clock=None, tick_ns=0, slow=None):
        self.clock, self.tick_ns, self.slow = clock, tick_ns, slow or {}
        self.ticks = 0
        self.tick_times = []
        self.records = []
        self.frames = []
        self.frame_times = []
        self.overruns = 0
        self.stopped = False
        self.in_tick = False
        self.received_in_tick = 0
        self.finished = False             # a run that ends by itself (held at its end): never here
        self.sup = types.SimpleNamespace(operator=False, ended=False)
        self.closing = []

    def closing_frames(self, now):
        self.closing.append(now)
        return [(0x100, b"\x00")]

    def receive(self, msg, now):
        self.frames.append(msg.data[0])
        self.frame_times.append(now)
        self.received_in_tick += self.in_tick

    def request_stop(self):
        self.stopped = True

    def update(self, now, sync_tick=None):
        self.in_tick = True
        if self.clock is None:
            time.sleep(0.002)     # a tick that gives up the GIL: the receiver still must wait
        else:
            self.clock.advance(self.slow.get(self.ticks, self.tick_ns))
        self.tick_times.append(now)
        return [(0x100, bytes([self.ticks % 256]))]

    def sent(self, now, frames, n, exc):
        assert n == len(frames) and exc is None
        self.ticks += 1
        self.in_tick = False

    @property
    def io(self):                 # the write step: a transport that takes every frame
        return types.SimpleNamespace(write=lambda frames: (len(frames), None))

    def record(self, now, lateness, compute):
        assert lateness >= 0 and compute >= 0
        self.records.append((now, lateness, compute))


def test_fixed_rate_loop_receives_between_ticks_and_keeps_every_frame():
    """10 frames wait before the start, 40 more arrive every 4 ms while the loop runs (10 ms
    period, 2 ms ticks): every one is handed to the node between ticks, in order, none inside
    a tick, each stamped with its arrival or, if it came during a tick, the tick's end."""
    clk = ManualClock(100 * NS)
    bus = SimBus(clk)
    t0 = clk.now_ns()
    node = CountingNode(clk, tick_ns=2 * MS)
    for i in range(10):
        bus.send_at(t0 - MS, frame(i))
    arrivals = [t0 + 4 * MS * (i - 9) for i in range(10, 50)]
    for i, t in zip(range(10, 50), arrivals):
        bus.send_at(t, frame(i))
    stats = run_fixed_rate(node, bus, 0.01, 0.5, rx_in_slack=True, clock=clk, rx_thread=False)
    assert node.ticks == 50 and stats["overruns"] == 0 and stats["lateness_max_s"] == 0.0
    assert node.tick_times == [(t0 + 10 * MS * k) / NS for k in range(1, 51)]
    assert all(r[2] == pytest.approx(0.002) for r in node.records)   # compute time: the tick's 2 ms
    assert node.frames == list(range(50))                    # every frame, in order
    assert stats["rx_frames_in_slack"] == 50 and node.received_in_tick == 0

    def handled(t):     # the first window opens after the first tick; a frame that came during
        since = (t - t0) % (10 * MS)   # a tick is taken as the tick's window opens
        return max(t0 + 12 * MS, t if since >= 2 * MS else t - since + 2 * MS)
    assert node.frame_times == [(t0 + 12 * MS) / NS] * 10 + [handled(t) / NS for t in arrivals]


def test_fixed_rate_loop_skips_the_deadlines_an_overrun_missed_and_records_lateness():
    """A 25 ms tick at a 10 ms period misses two deadlines: they are counted and skipped, no
    catch-up burst; a late wake-up is recorded as lateness."""
    class LateClock(ManualClock):           # every wake-up 0.3 ms late
        def sleep_until_ns(self, t):
            super().sleep_until_ns(t + 300_000)
    clk = LateClock()
    node = CountingNode(clk, tick_ns=MS, slow={2: 25 * MS})
    stats = run_fixed_rate(node, SimBus(clk), 0.01, 0.1, clock=clk)
    assert stats["overruns"] == node.overruns == 2
    late = 0.0003
    assert node.tick_times == pytest.approx([t + late for t in (0.01, 0.02, 0.03, 0.06, 0.07, 0.08, 0.09, 0.10)])
    assert stats["lateness_max_s"] == pytest.approx(late)
    assert all(r[1] == pytest.approx(late) for r in node.records)
    assert [round(r[2], 6) for r in node.records[:4]] == [0.001, 0.001, 0.025, 0.001]


def test_fixed_rate_loop_stops_after_a_stop_request_and_tells_the_writer_its_windows():
    clk = ManualClock()
    node = CountingNode(clk, tick_ns=MS)
    windows = []

    class Writer:
        def open_window(self, wake_ns):
            windows.append(wake_ns)
    stop_after = 3
    run_fixed_rate(node, SimBus(clk), 0.01, None, should_stop=lambda: node.ticks >= stop_after, writer=Writer(),
                   clock=clk)
    assert node.ticks == stop_after + 1 and node.stopped     # the stop is seen at the next tick, which runs
    assert windows == [10 * MS * k for k in range(2, stop_after + 2)]   # after each tick but the last: the next wake-up


@pytest.mark.realtime
def test_fixed_rate_loop_on_the_real_clock_receives_between_ticks_in_its_thread():
    """The real-time tier: the real clock, the receiver's thread and a virtual bus; 10 frames
    wait before the start, 40 more arrive while the loop runs (10 ms period): every one is
    handed to the node between ticks, in order, none inside a tick."""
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
    t_start = MONOTONIC.now_ns() / NS
    try:
        stats = run_fixed_rate(node, bus, 0.01, 0.5, rx_in_slack=True)
    finally:
        sender.join()
        peer.shutdown()
        bus.shutdown()
    assert 15 <= node.ticks + stats["overruns"] <= 70          # 50 periods, generous bounds
    assert node.frames == list(range(50))                      # every frame, in order
    assert stats["rx_frames_in_slack"] == 50 and node.received_in_tick == 0
    assert all(t >= t_start for t in node.frame_times)         # CLOCK_MONOTONIC seconds


def test_a_failing_bus_stops_the_controller_with_a_bus_error(tmp_path):
    """Through the real loop and ControllerNode, on a simulated clock: a bus that raises on
    receive while RUNNING is a BUS_ERROR fault and a safe stop, and the flight record says so."""
    from rtctl.can.codec import Codec, Estimate, FaultCode, Transmitter
    from firmware_sim.config import load_scenario
    from rtctl.node import ControllerNode
    from rtctl.recorder import Recorder

    from conftest import SCENARIOS

    codec = Codec.from_dbc()
    sc = load_scenario(SCENARIOS / "circle.yaml", ["controller.rate_hz=100"])
    clk = ManualClock(1000 * NS)
    bus = SimBus(clk)
    tx = Transmitter(codec)
    t0 = clk.now_ns()
    for k in range(30):                     # an estimate set every 10 ms, between the ticks
        t = t0 + k * 10 * MS + 3 * MS
        for cid, data in tx.estimate_frames(Estimate(k + 1, t / NS, sc.initial.X, sc.initial.Y,
                                                     sc.initial.theta, 0.0, 0.0, 0.0)):
            bus.send_at(t, can.Message(arbitration_id=cid, data=data, is_extended_id=False))
    fail_at = t0 + 300 * MS

    class FailingBus:       # the simulated bus until 300 ms, then bus-off
        def recv(self, timeout=None):
            if clk.now_ns() >= fail_at:
                raise can.CanOperationError("bus off")
            return bus.recv(timeout)

        def send(self, msg, timeout=None):
            bus.send(msg, timeout)
    fb = FailingBus()
    rec = Recorder(tmp_path / "run.mcap", metadata={"rtctl": {"source": "test"}}, clock=clk)
    node = ControllerNode(sc, codec, fb, recorder=rec)
    try:
        stats = run_fixed_rate(node, fb, 0.01, 1.0, rx_in_slack=True, exit_on_stop=True, writer=rec,
                               clock=clk, rx_thread=False)
    finally:
        rec.close()
    assert node.stopped and node.fault == FaultCode.BUS_ERROR and node.recv_failures >= 1
    assert "bus off" in stats["rx_errors"]["last"]
    assert fail_at <= clk.now_ns() < fail_at + 100 * MS     # stopped soon after the bus failed
    from rtctl_log.reader import open_log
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
    from firmware_sim.config import load_scenario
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
