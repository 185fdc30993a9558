"""The fixed-rate loop's helpers: receiving frames between ticks (SlackReceiver) and the loop itself."""
import itertools
import threading
import time

import can

from rtctl.loop import NS, SlackReceiver, run_fixed_rate

_chan = itertools.count()


def pair():
    ch = f"test-loop-{next(_chan)}"
    return (can.Bus(interface="virtual", channel=ch, ignore_config=True),
            can.Bus(interface="virtual", channel=ch, ignore_config=True))


def frame(i):
    return can.Message(arbitration_id=0x100 + i % 3, data=bytes([i % 256]), is_extended_id=False)


def test_slack_receiver_reads_only_inside_its_window_and_keeps_the_order():
    peer, bus = pair()
    rx = SlackReceiver(bus)
    try:
        for i in range(10):
            peer.send(frame(i))
        time.sleep(0.2)
        assert rx.in_slack == 0                       # no window yet: the frames wait on the bus
        rx.open_window(time.monotonic_ns() + int(0.3 * NS))
        deadline = time.monotonic() + 10
        while rx.in_slack < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert rx.in_slack == 10
        time.sleep(0.5)                               # the window has closed
        for i in range(10, 15):
            peer.send(frame(i))
        time.sleep(0.2)
        assert rx.in_slack == 10
        got = []
        rx.drain(lambda msg, now: got.append((msg.data[0], now)), 1.5)
        assert got == [(i, 1.5) for i in range(15)]   # collected ones first, then the bus, in order
        assert rx.in_tick == 5
    finally:
        rx.close()
        peer.shutdown()
        bus.shutdown()


class CountingNode:
    """The loop's view of a node: receive, tick, record, stop flags."""

    def __init__(self):
        self.ticks = 0
        self.frames = []
        self.overruns = 0
        self.stopped = False

    def receive(self, msg, now):
        self.frames.append(msg.data[0])

    def request_stop(self):
        self.stopped = True

    def tick(self, now):
        self.ticks += 1

    def record(self, now, lateness, compute):
        assert lateness >= 0 and compute >= 0


def test_fixed_rate_loop_receives_between_ticks_and_keeps_every_frame():
    """10 frames wait before the start (the first tick reads them itself); 40 more arrive while
    the loop runs, almost all of them inside the windows between ticks (10 ms period, the
    window ends 100 us before each wake-up)."""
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
    assert stats["rx_frames"]["in_slack"] + stats["rx_frames"]["in_tick"] == 50
    assert stats["rx_frames"]["in_slack"] >= 20                 # taken off the bus between ticks
