"""The parts the nodes are made of, on their own: the shared receive policy (Transport), the
drive firmware (Drives, pure) and the scripted bus faults (FaultyBus)."""
import itertools

import can
import pytest

from firmware_sim.drives import Drives
from firmware_sim.events import EventSchedule
from firmware_sim.faults import FaultyBus
from rtctl.can.bus import EchoFilter
from rtctl.can.codec import Codec, ControllerState, DriveFault, TorqueSet
from firmware_sim.config import Event
from rtctl.transport import Transport
from peers import recv_valid

CODEC = Codec.from_dbc()
_chan = itertools.count()


@pytest.fixture
def pair():
    ch = f"test-transport-{next(_chan)}"
    buses = [can.Bus(interface="virtual", channel=ch, ignore_config=True) for _ in range(2)]
    yield buses
    for b in buses:
        b.shutdown()


def test_the_python_echo_filter_drops_our_frames_once_and_a_second_sender_of_our_ids(pair):
    """The policy, not the transport: a bus that hands our own frames back (here a peer sending
    the same bytes) gets each dropped once; another frame on one of our IDs is a foreign
    sender's, dropped and counted, not validated."""
    ours, peer = pair
    t = Transport(ours, CODEC, echo_filter=EchoFilter())
    frames = t.tx.tick_frames(3, (1.0, 2.0, 3.0, 4.0), ControllerState.RUNNING)
    assert t.send_frames(frames) is None and t.sent == 5
    for fid, data in frames:            # the echoes
        peer.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
    other = Transport(peer, CODEC)
    other.send_frames(other.tx.tick_frames(9, (0.0,) * 4, ControllerState.RUNNING)[:1])   # foreign TorqueCmd1
    other.send_frames((other.tx.frame("Sync", (4, 0.002)),))
    assert recv_valid(t, 1.0) == ("Sync", (4, 0.002))
    assert t.echo.echoes == 5 and t.foreign_own_id == 1 and t.validator.accepted == 1
    assert sum(t.validator.rejects.values()) == 0


def test_a_failed_send_is_returned_with_how_many_went_out(pair):
    class Failing:
        def __init__(self, bus, after):
            self.bus, self.after, self.n = bus, after, 0

        def send(self, msg, timeout=None):
            if self.n == self.after:
                raise can.CanOperationError("bus off")
            self.n += 1
            self.bus.send(msg, timeout)
    t = Transport(Failing(pair[0], 2), CODEC)
    exc = t.send_frames(t.tx.tick_frames(1, (0.0,) * 4, ControllerState.RUNNING))
    assert isinstance(exc, can.CanOperationError) and t.sent == 2


def test_drives_apply_a_fresh_set_trip_their_watchdog_and_latch_an_estop():
    d = Drives(limit=125.0, watchdog_s=0.05, tick_echo_modulo=256)
    assert d.torques() == [0.0] * 4 and not d.expire(10.0)          # not enabled: no watchdog
    assert d.command(TorqueSet(300, (10.0, 200.0, -5.0, 1.0), (1, 1, 0, 1)), 1.0) == (False, True)
    assert d.torques() == [10.0, 200.0, 0.0, 1.0]                    # Enable=0 motor: zero
    s = d.status((10.0, 125.0, 0.0, 1.0), 300)
    assert (s.sat1, s.sat2, s.sat3) == (0, 1, 0) and s.torque_left == 11.0 and s.tick_echo == 300 % 256
    assert not d.expire(1.0 + 0.049) and d.expire(1.0 + 0.05) and d.torques() == [0.0] * 4
    assert d.status((0.0,) * 4, 300).fault == DriveFault.COMMAND_TIMEOUT
    assert d.command(TorqueSet(301, (1.0,) * 4, (1,) * 4), 1.1) == (True, False)   # cleared
    assert d.latch_estop() and not d.latch_estop() and d.torques() == [0.0] * 4
    assert d.status((0.0,) * 4, 301).fault == DriveFault.ESTOP and not d.expire(5.0)


def test_faulty_bus_drops_corrupts_and_swallows_as_the_events_say(pair):
    sent = []

    class Recording:
        def send_frames(self, frames):
            sent.append(list(frames))
            return None
    torque_ids = {CODEC.frame_id("TorqueCmd1")}
    fb = FaultyBus(Recording(), seed=1, swallowed_ids=torque_ids)
    frames = [(0x200, bytes(8))] * 200
    sched = EventSchedule((Event(at_s=1.0, kind="corrupt", duration_s=1.0, fraction=0.5),
                           Event(at_s=3.0, kind="bus_drop", duration_s=1.0),
                           Event(at_s=5.0, kind="replay", duration_s=1.0)))
    sched.update(1.5)
    fb.set_active(sched)
    out = fb.send_frames(frames)
    flipped = sum(d != bytes(8) for _, d in out)
    assert flipped == fb.corrupted and 60 < flipped < 140               # about half, one bit each
    assert all(bin(int.from_bytes(d, "little")).count("1") in (0, 1) for _, d in out)
    assert fb.send_frames(frames[:3], essential=True) == frames[:3]     # the Sync passes untouched
    sched.update(3.5)
    fb.set_active(sched)
    assert fb.send_frames(frames[:3]) is None and len(sent) == 2 and fb.swallows(0x300)
    assert fb.send_frames(frames[:1], essential=True) == frames[:1]
    sched.update(5.5)
    fb.set_active(sched)
    assert fb.swallows(CODEC.frame_id("TorqueCmd1")) and not fb.swallows(0x300) and fb.discarded == 2
