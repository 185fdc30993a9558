"""The controller node's state machine, driven in-process on a virtual bus with an explicit clock."""
import itertools

import can
import pytest

from rtctl.can.codec import Codec, ControllerState, CtrlStatus, Estimate, FaultCode, Transmitter
from firmware_sim.config import load_scenario
from rtctl.node import ControllerNode

from conftest import SCENARIOS

_chan = itertools.count()
CODEC = Codec.from_dbc()


class Bench:
    """A node and a fake estimator on one virtual bus; ticks at k * T."""

    def __init__(self, *overrides):
        self.sc = load_scenario(SCENARIOS / "circle.yaml", list(overrides))
        ch = f"test-node-{next(_chan)}"
        self.peer = can.Bus(interface="virtual", channel=ch, ignore_config=True)
        self.bus = can.Bus(interface="virtual", channel=ch, ignore_config=True)
        self.node = ControllerNode(self.sc, CODEC, self.bus)
        self.tx = Transmitter(CODEC)
        self.T = self.sc.controller.period
        self.k = 0
        self.seq = 0

    def send(self, frames):
        for cid, data in frames:
            self.peer.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))

    def estimate(self, x=(24.82, 20.0, 0.0, 0.0, 0.0, 0.0)):
        self.seq += 1
        self.send(self.tx.estimate_frames(Estimate(self.seq, self.k * self.T, *x)))

    def tick(self):
        now = self.k * self.T
        msg = self.bus.recv(0.0)
        while msg is not None:
            self.node.receive(msg, now)
            msg = self.bus.recv(0.0)
        self.node.tick(now)
        self.k += 1
        status = None
        msg = self.peer.recv(0.0)
        while msg is not None:
            if msg.arbitration_id == CODEC.frame_id("CtrlStatus"):
                status = CtrlStatus(*CODEC.decode(msg.arbitration_id, msg.data)[2])
            msg = self.peer.recv(0.0)
        return status


def test_waits_for_an_estimate_then_runs():
    b = Bench()
    s = b.tick()
    assert s.state == ControllerState.WAIT_ESTIMATE
    b.estimate()
    assert b.tick().state == ControllerState.RUNNING


def test_a_tick_without_the_law_is_recorded_as_zeros_and_the_torque_commanded(tmp_path):
    """Waiting for an estimate the tick hands over only its time and torque; the record the
    writer builds from them is the idle output, as a running tick's has its law's."""
    import json

    from rtctl.recorder import Recorder
    from rtctl_log.reader import open_log
    rec = Recorder(tmp_path / "idle.mcap", inline=True)
    b = Bench()
    b.node = ControllerNode(b.sc, CODEC, b.bus, recorder=rec)
    for _ in range(3):
        assert b.tick().state == ControllerState.WAIT_ESTIMATE
        b.node.record(b.k * b.T, 0.0, 1e-5)
    while rec.write_for(1 << 30):
        pass
    rec.close()
    ticks = [json.loads(bytes(d)) for _, _, d in open_log(str(tmp_path / "idle.mcap")).messages(["/rtctl/tick"])]
    assert [m["state"] for m in ticks] == ["WAIT_ESTIMATE"] * 3 and rec.write_errors == 0
    assert all(m["motor_torque"] == [0.0] * 4 and m["t"] == 0.0 and (m["ctrl"]["u1"], m["ctrl"]["u2"]) == (0.0, 0.0) for m in ticks)


def test_singularity_fault_when_the_robot_cannot_move_while_the_reference_does():
    """The estimate keeps saying 'at rest' while the circle's reference moves at 1 m/s."""
    b = Bench("runtime.singular_s=0.5", "runtime.max_tracking_error_m=100")
    for _ in range(int(2.0 / b.T)):
        b.estimate()
        s = b.tick()
    assert s.state == ControllerState.STOPPED and s.fault == FaultCode.SINGULARITY


def test_stale_estimate_fault_and_rearm():
    b = Bench("runtime.stale_periods=10")
    b.estimate()
    b.tick()
    for _ in range(12):
        s = b.tick()
    assert s.state == ControllerState.STOPPED and s.fault == FaultCode.ESTIMATE_TIMEOUT
    b.node.rearm(b.k * b.T)
    assert b.tick().state == ControllerState.WAIT_ESTIMATE
    b.estimate()
    s = b.tick()
    assert s.state == ControllerState.RUNNING and s.fault == FaultCode.NONE


def test_estop_latches_and_cannot_be_rearmed():
    b = Bench()
    b.estimate()
    b.tick()
    b.send([b.tx.frame("EStop", (3, int(FaultCode.OPERATOR), 0))])
    assert b.tick().state == ControllerState.STOPPED
    b.node.rearm(b.k * b.T)
    s = b.tick()
    assert s.state == ControllerState.STOPPED and s.fault == FaultCode.ESTOP


@pytest.mark.parametrize("ramp", [False, True])
def test_stop_request_is_a_safe_stop(ramp):
    b = Bench(*(["runtime.safe_stop=ramp", "runtime.ramp_s=0.1"] if ramp else []))
    for _ in range(50):
        b.estimate()
        b.tick()
    b.node.request_stop()
    states = []
    for _ in range(int(0.2 / b.T)):
        b.estimate()
        states.append(b.tick().state)
    assert states[0] == (ControllerState.FAULT if ramp else ControllerState.STOPPED)
    assert states[-1] == ControllerState.STOPPED
    assert b.node.torque == (0.0, 0.0, 0.0, 0.0) and b.node.fault == FaultCode.NONE


def test_lockstep_runs_a_repeated_sync_once():
    """firmware-sim repeats Sync 0 until someone answers; a slow first tick can still be busy
    when the repeat arrives. Stepping tick 0 twice would integrate the dynamic extension twice."""
    from rtctl.loop import run_lockstep
    b = Bench()
    b.estimate()
    for k in (0, 0, 1, 1, 2):
        b.send([b.tx.frame("Sync", (k, b.T))])
    stats = run_lockstep(b.node, b.bus, b.T, timeout_s=0.05, start_timeout_s=1.0)
    assert stats["sync_ticks"] == 3 and stats["sync_repeats"] == 2
    # the estimate -> commands round trip counts only the tick that had a new estimate
    assert stats["round_trip_us"]["ticks"] == 1 and stats["round_trip_us"]["p50"] > 0
    assert stats["sync_to_send_us"]["p50"] > 0
    ticks = []
    msg = b.peer.recv(0.0)
    while msg is not None:
        if msg.arbitration_id == CODEC.frame_id("CtrlStatus"):
            ticks.append(CtrlStatus(*CODEC.decode(msg.arbitration_id, msg.data)[2]).tick)
        msg = b.peer.recv(0.0)
    assert ticks == [0, 1, 2]


def watched_sync_node(path, events, record_in_tick=False):
    """A lock-step Bench whose inline recorder notes ("write", backlog) in ``events`` and whose
    tick (update ... sent) notes ("tick", k) and ("tick done", k); ``record_in_tick``: the tick also queues a
    record, so that a write inside it would show."""
    from rtctl.recorder import Recorder

    class Inline(Recorder):
        def write_for(self, budget_ns):
            events.append(("write", self.backlog))
            return super().write_for(budget_ns)
    rec = Inline(path, inline=True)
    b = Bench()
    b.node = ControllerNode(b.sc, CODEC, b.bus, recorder=rec, sync=True)
    update, sent, k = b.node.update, b.node.sent, []

    def watched_update(now, sync_tick=None):     # the tick begins
        events.append(("tick", sync_tick))
        k.append(sync_tick)
        if record_in_tick:
            rec.put(rec._stats_ch, 0, {"t": 0.0})
        return update(now, sync_tick=sync_tick)

    def watched_sent(*args):                     # ... and ends once its frames are out
        sent(*args)
        events.append(("tick done", k[-1]))
    b.node.update, b.node.sent = watched_update, watched_sent
    return b, rec


def test_lockstep_writes_its_flight_record_between_ticks_never_in_one(tmp_path):
    from rtctl.loop import run_lockstep

    events = []
    b, rec = watched_sync_node(tmp_path / "ls.mcap", events, record_in_tick=True)
    b.estimate()
    b.send([b.tx.frame("Sync", (0, b.T))])
    stats = run_lockstep(b.node, b.bus, b.T, timeout_s=0.05, start_timeout_s=1.0, writer=rec)
    assert stats["sync_ticks"] == 1
    for k in (1, 2):                          # the simulator's next ticks
        b.estimate()
        b.send([b.tx.frame("Sync", (k, b.T))])
        run_lockstep(b.node, b.bus, b.T, timeout_s=0.05, start_timeout_s=1.0, writer=rec)
    rec.close()
    ticks = [e for e in events if e[0] == "tick"]
    assert [k for _, k in ticks] == [0, 1, 2]
    # nothing written between a tick's start and its end, though records were queued
    for t in ticks:
        i = events.index(t)
        assert events[i + 1] == ("tick done", t[1])
    # after each tick the loop wrote its queue while waiting for the next Sync
    after = [events[events.index(("tick done", t[1])) + 1:] for t in ticks]
    assert all(e and e[0][0] == "write" and e[0][1] > 0 for e in after)
    import json

    from rtctl_log.reader import open_log
    log = open_log(str(tmp_path / "ls.mcap"))
    assert [json.loads(bytes(d))["tick"] for _, _, d in log.messages(["/rtctl/tick"])] == [0, 1, 2]
    assert not log.truncated and rec.dropped == 0


def test_lockstep_does_not_write_once_the_simulators_frames_have_begun(tmp_path):
    """From the first valid frame of the simulator's burst to the tick the loop only takes
    frames (a write slice begun in a gap would hold the rest in the socket); it writes after
    the tick, while the simulator steps."""
    from rtctl.loop import run_lockstep

    events = []

    class Gappy:
        """The simulator's burst with the bus found empty between its frames."""
        def __init__(self, frames):
            self.script = [x for f in frames for x in (can.Message(arbitration_id=f[0], data=f[1],
                                                                   is_extended_id=False), None)]

        def recv(self, timeout=None):
            while self.script:
                item = self.script.pop(0)
                if item is not None:
                    events.append(("frame", item.arbitration_id))
                    return item
                if timeout == 0.0:      # a look at an empty bus; a wait gets the next frame
                    return None
            return None
    b, rec = watched_sync_node(tmp_path / "gaps.mcap", events)
    burst = [*b.tx.estimate_frames(Estimate(1, 0.0, 24.82, 20.0, 0.0, 0.0, 0.0, 0.0)), b.tx.frame("Sync", (0, b.T))]
    stats = run_lockstep(b.node, Gappy(burst), b.T, timeout_s=0.05, start_timeout_s=0.05, writer=rec)
    rec.close()
    assert stats["sync_ticks"] == 1
    kinds = [e[0] for e in events]
    first, t = kinds.index("frame"), kinds.index("tick")
    assert kinds[first:t] == ["frame"] * len(burst)             # no write in the burst's gaps
    assert "write" in kinds[t:] and rec.dropped == 0          # the rx records, after the tick


def test_lockstep_round_trip_from_arrival_counts_the_wait_in_the_socket():
    import time

    from rtctl.loop import run_lockstep
    b = Bench()
    b.estimate()                          # arrives now, is taken only when the loop runs
    time.sleep(0.03)
    b.send([b.tx.frame("Sync", (0, b.T))])
    stats = run_lockstep(b.node, b.bus, b.T, timeout_s=0.05, start_timeout_s=1.0)
    assert stats["sync_ticks"] == 1 and stats["round_trip_us"]["ticks"] == 1
    assert stats["arrival_to_send_us"]["p50"] >= 30_000           # the 30 ms in the queue
    assert stats["round_trip_us"]["p50"] < 30_000                 # from taking it: without them


def test_update_computes_the_frames_and_write_sends_them():
    """read -> update -> write: update sends nothing and returns the period's five frames (the
    state they carry is the state after the step); write puts exactly those on the bus."""
    b = Bench()
    b.estimate()
    now = b.k * b.T
    msg = b.bus.recv(0.0)
    while msg is not None:
        b.node.receive(msg, now)
        msg = b.bus.recv(0.0)
    frames = b.node.update(now)
    assert b.peer.recv(0.0) is None
    assert [cid for cid, _ in frames] == [CODEC.frame_id(n) for n in
                                          ("TorqueCmd1", "TorqueCmd2", "TorqueCmd3", "TorqueCmd4", "CtrlStatus")]
    assert CtrlStatus(*CODEC.decode(*frames[-1])[2]).state == ControllerState.RUNNING == b.node.state
    b.node.sent(now, frames, *b.node.io.write(frames))      # write: the transport, then the node
    got = []
    while (m := b.peer.recv(0.0)) is not None:
        got.append((m.arbitration_id, bytes(m.data)))
    assert got == frames


def test_a_failed_send_is_a_bus_error_at_once():
    class Failing(can.BusABC):
        def __init__(self, bus):
            self.inner, self.channel_info = bus, "failing"
            super().__init__(channel="failing")

        def send(self, msg, timeout=None):
            raise can.CanOperationError("no buffer space")

        def _recv_internal(self, timeout):
            return self.inner.recv(timeout), False
    b = Bench()
    b.node = ControllerNode(b.sc, CODEC, Failing(b.bus))
    b.node.tick(0.0)
    assert b.node.state == ControllerState.FAULT and b.node.fault == FaultCode.BUS_ERROR
    assert b.node.stats()["send_failures"] == 1
