"""firmware-sim: drives, estimator and events as a CAN node.

In-process on python-can ``virtual`` (a unique channel per test, ignore_config=True): the test
plays the controller with a Transmitter and steps the node tick by tick, so there is no
sleeping and no race: a frame sent on ``virtual`` is in the receiver's queue when ``send``
returns. The real-clock and subprocess tests wait on conditions with deadlines only.
"""
from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest
from mcap.reader import make_reader

from conftest import ROOT, SCENARIOS, free_udp_port, unique_group
from peers import recv_valid
from firmware_sim.node import FirmwareNode, run_lockstep, run_realtime, wait_answer
from rtctl.can.bus import BusConfig
from rtctl.can.codec import (Codec, ControllerState, DriveFault, DriveStatus, EStopSource, EstimateAssembler,
                             FaultCode)
from rtctl.clock import MONOTONIC, NS, ManualClock
from firmware_sim.config import Event, load_scenario
from rtctl.controller import TrackingController
from rtctl.recorder import Recorder
from rtctl.trajectory import make_trajectory
from rtctl.transport import Transport, open_transport

T = 0.002          # the paper controller's 500 Hz
WATCHDOG = 0.05
TIMEOUT = 10.0     # bounds a failing wait only; never a measured quantity


@pytest.fixture(scope="module")
def codec():
    return Codec.from_dbc()


def scenario(name="paper-constant", overrides=(), events=()):
    sc = load_scenario(SCENARIOS / f"{name}.yaml", ["duration_s=2", "settle_s=0", *overrides])
    for e in events:
        e.check()
    return dataclasses.replace(sc, events=tuple(events)) if events else sc


class Rig:
    """A FirmwareNode and a test-side controller on one fresh virtual channel."""

    def __init__(self, codec, sc, mode="lockstep", recorder=None):
        ch = f"fw-{uuid.uuid4().hex}"
        self.sim_bus = can.Bus(interface="virtual", channel=ch, ignore_config=True)
        self.ctl_bus = can.Bus(interface="virtual", channel=ch, ignore_config=True)
        self.node = FirmwareNode(sc, Transport(self.sim_bus, codec), mode=mode)
        if recorder is not None:
            self.node.set_recorder(recorder)
        self.ctl = Transport(self.ctl_bus, codec)
        self.est = EstimateAssembler(codec)
        self.codec = codec

    def drain(self):
        """Valid frames the controller has received so far, as (name, values); estimates fed
        to ``self.est``."""
        out = []
        while (r := recv_valid(self.ctl, 0.0)) is not None:
            out.append(r)
            if r[0].startswith("Estimate"):
                self.est.feed(*r)
        return out

    def answer(self, k, torques=(20.0,) * 4, enable=True):
        self.ctl.send_frames(self.ctl.tx.tick_frames(k, torques, ControllerState.RUNNING, enable=enable))

    def tick(self, k, torques=(20.0,) * 4, answer=True, enable=True):
        """One lock-step tick; returns the frames the controller saw before answering."""
        self.node.lockstep_begin(k)
        got = self.drain()
        if answer:
            self.answer(k, torques, enable)
        assert wait_answer(self.node, k, TIMEOUT if answer else 0.0) == answer
        self.node.end_tick()
        return got

    def close(self):
        self.sim_bus.shutdown()
        self.ctl_bus.shutdown()


@pytest.fixture
def rig(codec):
    rigs = []

    def make(sc=None, **kw):
        r = Rig(codec, sc or scenario(), **kw)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


def names(frames):
    return [n for n, _ in frames]


def drive_status(frames):
    return [DriveStatus(*v) for n, v in frames if n == "DriveStatus"]


# ----------------------------------------------------------------------------- lock-step

def test_lockstep_handshake_applies_tick_k_at_tick_k(rig):
    r = rig()
    for k in range(5):
        torques = (1.0 + k, 2.0 + k, -3.0 - k, 4.0 * k)
        got = r.tick(k, torques)
        # the estimate set of tick k comes before Sync(Tick=k, Period=T)
        assert names(got)[-1] == "Sync" and got[-1][1][0] == k and got[-1][1][1] == pytest.approx(T)
        assert {"EstimateX", "EstimateY", "EstimateYaw", "EstimateTime"} <= set(names(got))
        assert r.est.latest.seq == k + 1 and r.est.latest.time == pytest.approx(k * T, abs=1e-6)
        assert r.node.plant.applied == pytest.approx(torques)   # held over [kT, (k+1)T)
    assert r.node.sets_applied == 5 and r.node.rejects() == {}


def test_lockstep_writes_its_record_while_the_controller_computes(rig, tmp_path):
    """The wait for the controller's answer is the simulator's time to write (inline recorder),
    until the answer's first torque frame; the CtrlStatus that ended the last answer, still
    queued when the wait begins, does not end it."""
    writes = []

    class Inline(Recorder):
        def write_for(self, budget_ns):
            writes.append(self.backlog)
            return super().write_for(budget_ns)
    rec = Inline(tmp_path / "fw.mcap", inline=True)
    r = rig(recorder=rec)
    r.tick(0)                       # answered by TorqueCmd4; the set's CtrlStatus stays queued
    r.node.lockstep_begin(1)
    writes.clear()
    assert not wait_answer(r.node, 1, 0.0)      # no answer yet: the controller computes...
    assert writes and writes[0] > 0             # ...and the simulator writes its records
    r.drain()
    r.answer(1)
    writes.clear()
    assert wait_answer(r.node, 1, TIMEOUT)
    assert writes == []                         # the answer was there: taken, nothing written
    r.node.end_tick()
    rec.close()
    assert rec.dropped == 0 and rec.write_errors == 0


def test_plant_held_until_first_enabled_set(rig):
    r = rig()
    x0 = r.node.plant.full_state()
    for k in range(3):
        r.tick(k, enable=False)           # the controller is up but not driving yet
    assert r.node.plant.full_state() == x0 and not r.node.enabled
    r.tick(3)
    assert r.node.enabled and r.node.plant.full_state() != x0


def test_estimates_arrive_with_the_configured_delay(rig):
    delay = 0.01
    r = rig(scenario(overrides=[f"sensors.estimates.delay_s={delay}"]))
    for k in range(20):
        r.tick(k)
        latest = r.est.latest
        if k * T < delay - 1e-9:
            assert latest is None
        else:
            assert k * T - latest.time == pytest.approx(delay, abs=1e-6)


def test_watchdog_trips_within_watchdog_s_and_zeroes_all_motors(rig, tmp_path):
    rec = Recorder(tmp_path / "wd.mcap", threaded=False)
    r = rig(recorder=rec)
    for k in range(10):
        r.tick(k)
    k = 10
    while not r.node.watchdog:
        assert k < 100
        assert r.node.plant.applied == pytest.approx((20.0,) * 4)   # last set held meanwhile
        r.tick(k, answer=False)
        k += 1
    trip, = r.node.trips
    assert trip["t_last_command"] == pytest.approx(9 * T)
    assert WATCHDOG - T < trip["t_zero_torque"] - trip["t_last_command"] <= WATCHDOG + 1e-9
    assert r.node.plant.applied == [0.0, 0.0, 0.0, 0.0]
    st = drive_status([f for j in range(k, k + 12) for f in r.tick(j, answer=False)])
    assert st and st[-1].watchdog == 1 and st[-1].enabled == 0 and st[-1].fault == DriveFault.COMMAND_TIMEOUT
    r.tick(k + 12)                                   # a fresh set clears it
    assert not r.node.watchdog and r.node.plant.applied == pytest.approx((20.0,) * 4)
    rec.close()
    warn = [m for m in log_messages(tmp_path / "wd.mcap", "/events") if "watchdog" in m["message"]]
    assert warn[0]["level"] == 3 and "t = 0.0180 s" in warn[0]["message"] and "t = 0.0680 s" in warn[0]["message"]


def test_repeated_replayed_and_stale_sets_do_not_feed_the_watchdog(rig):
    r = rig()

    def until_trip(k, frames_of):
        """Ticks from k on, sending ``frames_of()`` instead of a fresh set, until the watchdog trips."""
        while not r.node.watchdog:
            assert k < 200
            r.node.lockstep_begin(k)
            r.drain()
            r.ctl.send_frames(frames_of())
            wait_answer(r.node, k, 0.0)
            r.node.end_tick()
            k += 1
        return k

    r.tick(0)
    last = r.ctl.tx.tick_frames(1, (20.0,) * 4, ControllerState.RUNNING)[:4]
    r.node.lockstep_begin(1)
    r.ctl.send_frames(last)
    wait_answer(r.node, 1, 0.0)
    r.node.end_tick()
    k = until_trip(2, lambda: last)           # the same bytes again: a stuck or replaying sender
    trip = r.node.trips[-1]
    assert trip["t_last_command"] == pytest.approx(T)
    assert trip["t_zero_torque"] - trip["t_last_command"] <= WATCHDOG + 1e-9
    assert r.node.rejects() == {"repeated_counter": 4 * (k - 2)}
    r.tick(k)                                 # a fresh set clears it
    t_fresh, applied = k * T, r.node.sets_applied
    # fresh counters, but the Tick of an old set: complete and valid, yet stale
    k0 = k + 1
    k = until_trip(k0, lambda: r.ctl.tx.tick_frames(5, (20.0,) * 4, ControllerState.RUNNING)[:4])
    trip = r.node.trips[-1]
    assert trip["t_last_command"] == pytest.approx(t_fresh)
    assert trip["t_zero_torque"] - trip["t_last_command"] <= WATCHDOG + 1e-9
    # every one of them dropped as stale (the drives' assembler never resyncs to an old Tick)
    assert r.node.sets_applied == applied and r.node.rejects()["stale_set"] == k - k0


def test_bad_frames_are_rejected_and_counted_never_crash(rig, codec):
    r = rig()
    r.tick(0)
    r.node.lockstep_begin(1)
    good = r.ctl.tx.tick_frames(1, (20.0,) * 4, ControllerState.RUNNING)
    fid, data = good[0]
    bad = [can.Message(arbitration_id=fid, data=bytes([data[0] ^ 0x01]) + data[1:], is_extended_id=False),
           can.Message(arbitration_id=fid, data=data[:7], is_extended_id=False),
           can.Message(arbitration_id=0x555, data=data, is_extended_id=False),
           can.Message(arbitration_id=fid, data=data, is_extended_id=True),
           can.Message(arbitration_id=fid, is_remote_frame=True, dlc=8, is_extended_id=False),
           can.Message(arbitration_id=fid, data=b"", is_extended_id=False)]
    for m in bad:
        r.ctl_bus.send(m)
    r.ctl.send_frames(good)                  # the set is still good after all that
    assert wait_answer(r.node, 1, TIMEOUT)
    r.node.end_tick()
    assert r.node.rejects() == {"bad_crc": 1, "wrong_length": 2, "unknown_id": 1, "bad_frame_type": 2}
    assert r.node.sets_applied == 2 and r.node.plant.applied == pytest.approx((20.0,) * 4)
    # a set that lost a frame to a bad CRC is not applied; CtrlStatus still ends the tick's wait
    r.node.lockstep_begin(2)
    frames = r.ctl.tx.tick_frames(2, (50.0,) * 4, ControllerState.RUNNING)
    frames[2] = (frames[2][0], bytes([frames[2][1][0] ^ 0x80]) + frames[2][1][1:])
    r.ctl.send_frames(frames)
    assert wait_answer(r.node, 2, TIMEOUT)
    r.node.end_tick()
    assert r.node.sets_applied == 2 and r.node.plant.applied == pytest.approx((20.0,) * 4)


def test_estop_frame_latches_zero_torque(rig):
    r = rig()
    r.tick(0)
    r.ctl.send_frames((r.ctl.tx.frame("EStop", (int(EStopSource.RTCTL), int(FaultCode.TRACKING_ERROR), 0)),))
    seen = []
    for k in range(1, 15):
        seen += r.tick(k)                      # fresh sets keep coming: still latched
        assert r.node.estop and r.node.plant.applied == [0.0] * 4
    st = drive_status(seen)
    assert st[-1].estop_latched == 1 and st[-1].fault == DriveFault.ESTOP and st[-1].enabled == 0
    assert not r.node.trips                    # the watchdog is fed all along, e-stop is separate


def test_lockstep_timeouts_end_the_run(rig):
    r = rig(scenario(overrides=["firmware.lockstep_timeout_s=0.01"]))
    done = threading.Event()

    def answer_five():   # the controller answers ticks 0..4, then dies
        k = 0
        while k < 5 and not done.is_set():
            m = recv_valid(r.ctl, 0.05)
            if m and m[0] == "Sync":
                r.answer(m[1][0])
                k += 1
    th = threading.Thread(target=answer_five, daemon=True)
    th.start()
    try:
        ended = run_lockstep(r.node, max_timeouts=5, start_timeout=TIMEOUT)
    finally:
        done.set()
        th.join(TIMEOUT)
    assert ended == "lockstep_timeout" and r.node.lockstep_timeouts == 5 and r.node.ticks == 10


# ----------------------------------------------------------------------------- events

def ev(kind, at_s=0.02, duration_s=0.04, **kw):
    return Event(kind=kind, at_s=at_s, duration_s=duration_s, **kw)


def run_ticks(r, n, **kw):
    return [r.tick(k, **kw) for k in range(n)]


def test_event_freeze_stops_the_measurement_time(rig):
    r = rig(scenario(events=[ev("freeze")]))
    times = []
    for k in range(40):
        r.tick(k)
        times.append(r.est.latest.time if r.est.latest else None)
    assert times[9] == pytest.approx(9 * T, abs=1e-6)
    assert len({round(t, 6) for t in times[10:30]}) == 1            # frozen: same time, still published
    assert times[35] == pytest.approx(35 * T, abs=1e-6)


def test_event_delay_ages_the_estimates(rig):
    r = rig(scenario(events=[ev("delay", delay_s=0.01, duration_s=0.1)]))
    ages = []
    for k in range(40):
        r.tick(k)
        ages.append(k * T - r.est.latest.time)
    assert max(ages[:10]) < 1e-6 and ages[30] == pytest.approx(0.01, abs=1e-6)


def test_event_noise_perturbs_the_position(rig):
    r = rig(scenario(events=[ev("noise", peak=0.1, duration_s=0.2)]))
    err = []
    for k in range(40):
        truth = r.node.plant.full_state()
        r.tick(k)
        err.append(abs(r.est.latest.x - truth[0]))
    assert max(err[:10]) < 1e-4 and max(err[10:]) > 0.02 and max(err) <= 0.1 + 1e-4


def test_event_bus_drop_silences_the_sim_but_not_sync(rig):
    r = rig(scenario(events=[ev("bus_drop", duration_s=0.1)]))
    seen = run_ticks(r, 70)
    assert all(names(f) == ["Sync"] for f in seen[10:60])
    assert "EstimateX" in names(seen[9]) and "EstimateX" in names(seen[61])
    # the frames lost on the bus had used their alive counters: the controller rejects the
    # first frame of each ID after the drop as a counter jump (a lost set), then resyncs
    assert r.ctl.validator.rejects["counter_jump"] == 5
    assert r.node.discarded >= 5 * 50                  # the answers went nowhere
    trip, = r.node.trips
    assert trip["t_last_command"] == pytest.approx(9 * T) and trip["t_zero_torque"] == pytest.approx(9 * T + WATCHDOG)
    assert not r.node.watchdog                          # fresh sets after the drop clear it


def test_event_corrupt_flips_one_bit_in_the_frames_sent(rig):
    r = rig(scenario(events=[ev("corrupt", fraction=1.0)]))
    seen = run_ticks(r, 30)
    assert all(names(f) == ["Sync"] for f in seen[10:30])   # only Sync is spared
    assert r.ctl.validator.rejects["bad_crc"] == r.node.corrupted >= 4 * 20


def test_event_replay_is_rejected_and_trips_the_watchdog(rig):
    r = rig(scenario(events=[ev("replay", duration_s=0.1)]))
    run_ticks(r, 70)
    trip, = r.node.trips
    assert trip["t_zero_torque"] - trip["t_last_command"] <= WATCHDOG + 1e-9
    assert r.node.replayed == 4 * 50 and r.node.rejects()["repeated_counter"] == 4 * 50
    assert r.node.sets_applied < 70 - 45


def test_event_motor_fail_removes_one_motor(rig):
    r = rig(scenario(events=[ev("motor_fail", motor=3, gain=0.0)]))
    run_ticks(r, 15)
    assert r.node.plant.applied == pytest.approx([20.0, 20.0, 0.0, 20.0])   # active over [0.02, 0.06)
    for k in range(15, 31):
        r.tick(k)
    assert r.node.plant.applied == pytest.approx([20.0] * 4)


def test_event_soil_patch_changes_the_soil(rig):
    r = rig(scenario(events=[ev("soil_patch", at_s=0.01, duration_s=0.0, center=(0.0, 0.0), radius=1.0,
                                mu=0.3, f_r=0.4)]))
    run_ticks(r, 3)
    assert r.node.plant.mu == pytest.approx(0.895)
    for k in range(3, 10):
        r.tick(k)
    assert (r.node.plant.mu, r.node.plant.f_r) == pytest.approx((0.3, 0.4))


def test_event_estop_is_sent_and_latched(rig):
    r = rig(scenario(events=[ev("estop", at_s=0.01, duration_s=0.0)]))
    seen = run_ticks(r, 10)
    stop = [v for f in seen for n, v in f if n == "EStop"]
    assert stop == [(int(EStopSource.SIM), int(FaultCode.OPERATOR), 4)]
    assert r.node.estop and r.node.plant.applied == [0.0] * 4


def test_event_transitions_are_logged(rig, tmp_path):
    path = tmp_path / "ev.mcap"
    rec = Recorder(path, threaded=True)
    r = rig(scenario(events=[ev("freeze"), ev("motor_fail", motor=2, at_s=0.03, duration_s=0.01)]), recorder=rec)
    run_ticks(r, 40)
    r.node.poll(r.node.now)                  # the last CtrlStatus, still queued
    rec.close()
    msgs = [m["message"] for m in log_messages(path, "/events")]
    assert [m.split(":")[0] for m in msgs if m.startswith("event")] == ["event start"] * 2 + ["event end"] * 2
    assert sum(1 for _ in messages(path, "/sim/truth")) == 40
    assert sum(1 for _ in messages(path, "/can/tx")) == r.node.frames_tx
    assert sum(1 for _ in messages(path, "/can/rx")) == r.node.frames_rx == 5 * 40


# ----------------------------------------------------------------------------- real time

def test_realtime_on_an_explicit_clock(rig):
    """Time base in real time: bus time is the monotonic deadline; plant time starts at 0
    with the first enabled set; the watchdog counts in bus time; skipped deadlines are
    integrated over."""
    r = rig(mode="realtime")
    n = r.node
    x0 = n.plant.full_state()
    t0 = 1000.0                                         # EstimateTime wraps at 4294.967296 s
    for k in range(5):                                  # no controller yet: held state, clock time
        n.realtime_tick(t0 + k * T)
        r.drain()
        assert r.est.latest.time == pytest.approx(t0 + k * T, abs=1e-6) and r.est.latest.x == x0[0]
    assert n.t is None and n.plant.full_state() == x0
    r.answer(99, enable=False)                          # the controller is up, not driving yet
    n.realtime_tick(t0 + 4.5 * T)
    assert n.t is None
    r.answer(100)                                       # its first enabled set arrives
    n.realtime_tick(t0 + 5 * T)
    assert n.t == 0.0 and n.bus_offset == pytest.approx(t0 + 5 * T)
    for j in range(1, 11):
        r.answer(100 + j)
        n.realtime_tick(t0 + (5 + j) * T)
        r.drain()
        assert r.est.latest.time == pytest.approx(t0 + (5 + j) * T, abs=1e-6)   # measured now, no delay
    n.realtime_tick(t0 + 20 * T)                        # 4 deadlines skipped: plant catches up
    assert n.t == pytest.approx(15 * T)
    k = 21
    while not n.watchdog:
        assert k < 100
        n.realtime_tick(t0 + k * T)
        k += 1
    trip, = n.trips
    assert trip["t_last_command"] == pytest.approx(10 * T)
    assert WATCHDOG - T < trip["t_zero_torque"] - trip["t_last_command"] <= WATCHDOG + 1e-9


class ControllerInTheSlack(ManualClock):
    """A simulated clock on which the test's controller runs while the simulator sleeps to its
    next deadline: it answers each estimate set with the next tick, until ``quiet_after``
    answers; one wake-up (``late_at``: the deadline's index) comes ``late_ns`` late."""

    def __init__(self, rig, start_ns, quiet_after, late_at=None, late_ns=0):
        super().__init__(start_ns)
        self.rig, self.quiet_after, self.late_at, self.late_ns = rig, quiet_after, late_at, late_ns
        self.sent = []          # clock time (s) of each answer
        self.wakes = 0

    def sleep_until_ns(self, t_ns):
        for name, _ in self.rig.drain():
            if name == "EstimateTime" and len(self.sent) < self.quiet_after:
                self.rig.answer(len(self.sent))
                self.sent.append(self.now_ns() / NS)
        late = self.late_ns if self.wakes == self.late_at else 0
        self.wakes += 1
        super().sleep_until_ns(t_ns + late)


def test_realtime_loop_paces_skips_and_trips_the_watchdog_on_an_explicit_clock(rig):
    """run_realtime on a simulated clock, the controller answering between the simulator's
    ticks: 300 deadlines of 2 ms for 0.6 s; after a wake-up 7 ms late the two deadlines it
    passed are skipped and the newest runs at once; the watchdog trips 50 ms after the
    controller went quiet."""
    r = rig(scenario(overrides=["duration_s=0.6"]), mode="realtime")
    clk = ControllerInTheSlack(r, 1000 * NS, quiet_after=100, late_at=150, late_ns=7_000_000)
    ended = run_realtime(r.node, clk, start_timeout=TIMEOUT)
    assert ended == "complete" and len(clk.sent) == 100
    assert r.node.overruns == 2 and r.node.max_lateness_s == pytest.approx(0.007)
    # the plant starts with the first set (answered after tick 0, applied at tick 1) and runs 0.6 s
    assert r.node.ticks + r.node.overruns == 300 and r.node.bus_offset == pytest.approx(1000 + T)
    assert clk.now_ns() == pytest.approx((1000 + T + 0.6 - T) * NS, abs=1000)
    last = r.node.trips[-1]                                     # the trip after going quiet
    # the last answer, sent in the slack after a tick, is taken at the next deadline
    assert last["t_last_command"] + r.node.bus_offset == pytest.approx(clk.sent[-1] + T, abs=1e-9)
    assert WATCHDOG - T < last["t_zero_torque"] - last["t_last_command"] <= WATCHDOG + 1e-9
    assert r.node.plant.applied == [0.0] * 4


@pytest.mark.realtime
def test_realtime_loop_paces_and_trips_the_watchdog(rig):
    """The real-time tier: CLOCK_MONOTONIC, the controller in a thread."""
    r = rig(scenario(overrides=["duration_s=0.6"]), mode="realtime")
    quiet_after = 100
    sent = []
    stop = threading.Event()

    def controller():        # answers each estimate set with the next tick, then goes quiet
        k = 0
        while not stop.is_set() and k < quiet_after:
            m = recv_valid(r.ctl, 0.05)
            if m and m[0] == "EstimateTime":
                r.answer(k)
                sent.append(time.monotonic())
                k += 1
    th = threading.Thread(target=controller, daemon=True)
    th.start()
    t_start = time.monotonic()
    try:
        ended = run_realtime(r.node, MONOTONIC, start_timeout=TIMEOUT)
    finally:
        stop.set()
        th.join(TIMEOUT)
    wall = time.monotonic() - t_start
    assert ended == "complete" and len(sent) == quiet_after
    assert r.node.ticks + r.node.overruns == pytest.approx(300, abs=2)
    assert 0.5 < wall < 5.0                                     # paced, not free-running
    last = r.node.trips[-1]                                     # the trip after going quiet
    assert last["t_last_command"] + r.node.bus_offset == pytest.approx(sent[-1], abs=0.05)
    assert WATCHDOG - T <= last["t_zero_torque"] - last["t_last_command"] <= WATCHDOG + 0.05
    assert r.node.plant.applied == [0.0] * 4


# ----------------------------------------------------------------------------- against firmware_sim.sim

def test_bus_run_matches_the_in_process_sim(rig):
    """The real controller answering over the bus tracks like the in-process loop (the
    differences are the wire's quantization: 0.1 mm, 1e-4 rad, 1 mm/s, 0.005 N m)."""
    from firmware_sim.sim import simulate
    sc = scenario(overrides=["duration_s=6", "settle_s=4"])
    r = rig(sc)
    ctrl = TrackingController(sc.robot, sc.controller, make_trajectory(sc.trajectory), sc.initial.xi)
    for k in range(r.node.n_ticks):
        r.node.lockstep_begin(k)
        r.drain()
        e = r.est.latest
        out = ctrl.step(k * T, e.x, e.y, e.theta, e.vx, e.vy, e.w)
        r.answer(k, out.motor_torque)
        wait_answer(r.node, k, TIMEOUT)
        r.node.end_tick()
    bus, ref = r.node.summary(), simulate(sc).summary()
    assert bus["ticks"] == ref["ticks"] and not bus["diverged"]
    assert bus["rms_error_m"] == pytest.approx(ref["rms_error_m"], rel=0.1, abs=0.005)
    assert bus["max_error_m"] == pytest.approx(ref["max_error_m"], rel=0.1, abs=0.005)
    assert bus["peak_motor_torque_nm"] == pytest.approx(ref["peak_motor_torque_nm"], rel=0.02)


# ----------------------------------------------------------------------------- helpers, files

def messages(path, topic):
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(topics=[topic]):
            yield json.loads(m.data)


def log_messages(path, topic):
    return list(messages(path, topic))


def test_fault_scenarios_load_with_an_expectation():
    files = sorted((SCENARIOS / "faults").glob("*.yaml"))
    kinds = set()
    for f in files:
        sc = load_scenario(f)
        assert sc.events and sc.expect.get("state") in ("RUNNING", "STOPPED"), f
        assert 10 <= sc.duration_s <= 20 and not sc.warnings, f
        if sc.expect["state"] == "STOPPED":
            assert sc.expect["fault"] in FaultCode.__members__, f
        else:
            assert sc.expect["max_error_m"] > 0, f
        kinds |= {e.kind for e in sc.events}
    assert kinds == {"delay", "noise", "freeze", "bus_drop", "corrupt", "replay", "motor_fail", "soil_patch", "estop"}


# ----------------------------------------------------------------------------- subprocess

def firmware_sim_cmd():
    exe = Path(sys.executable).with_name("firmware-sim")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "firmware_sim.cli"]


class FakeController(threading.Thread):
    """Answers every Sync with a torque set, on udp_multicast, until stopped."""

    def __init__(self, codec, group, port, answer_limit=None):
        super().__init__(daemon=True)
        self.node = open_transport(BusConfig(interface="udp_multicast", channel=group, extra={"port": port}), codec)
        self.stop, self.answered, self.limit = threading.Event(), 0, answer_limit

    def run(self):
        while not self.stop.is_set():
            m = recv_valid(self.node, 0.05)
            if m and m[0] == "Sync" and (self.limit is None or self.answered < self.limit):
                self.node.send_frames(self.node.tx.tick_frames(m[1][0], (10.0,) * 4, ControllerState.RUNNING))
                self.answered += 1

    def close(self):
        self.stop.set()
        self.join(TIMEOUT)
        self.node.shutdown()


def start_sim(group, port, *extra):
    cmd = firmware_sim_cmd() + ["paper-constant", "--set", "settle_s=0", "--set", f"bus.extra.port={port}",
                                "--interface", "udp_multicast", "--channel", group, "--json", *extra]
    return subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.fixture
def sim_beside_fake_controller(codec):
    """A FakeController on a fresh group and port, and a starter for firmware-sim on the same
    bus; whatever was started is killed and closed afterwards."""
    group, port = unique_group(), free_udp_port()
    ctl = FakeController(codec, group, port)
    ctl.start()
    procs = []

    def start(*extra):
        procs.append(start_sim(group, port, *extra))
        return procs[-1]
    try:
        yield ctl, start
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
        ctl.close()


@pytest.mark.hil
def test_subprocess_lockstep_over_udp_multicast(sim_beside_fake_controller, tmp_path):
    ctl, start = sim_beside_fake_controller
    log = tmp_path / "truth.mcap"
    p = start("--set", "duration_s=1", "--mode", "lockstep", "--log", str(log))
    out, err = p.communicate(timeout=120)
    assert p.returncode == 0, err
    s = json.loads(out)
    assert s["ended"] == "complete" and s["mode"] == "lockstep" and s["ticks"] == 500
    assert s["sets_applied"] == 500 and s["lockstep_timeouts"] == 0 and s["rejects"] == {}
    assert s["estimate_sets"] == 500 and s["watchdog_trips"] == [] and s["controller_state"] == "RUNNING"
    assert sum(1 for _ in messages(log, "/sim/truth")) == 500


@pytest.mark.hil
def test_subprocess_sigterm_stops_cleanly(sim_beside_fake_controller, tmp_path):
    ctl, start = sim_beside_fake_controller
    log = tmp_path / "truth.mcap"
    p = start("--set", "duration_s=50", "--log", str(log))
    deadline = time.monotonic() + 60
    while ctl.answered < 200:
        assert time.monotonic() < deadline and p.poll() is None, p.stderr.read() if p.poll() is not None else ""
        time.sleep(0.01)
    p.send_signal(signal.SIGTERM)
    out, err = p.communicate(timeout=30)
    assert p.returncode == 0, err
    s = json.loads(out)
    assert s["ended"] == "signal" and 199 <= s["ticks"] < 25000   # tick 199 may be cut short
    assert sum(1 for _ in messages(log, "/sim/truth")) == s["ticks"]   # the log was closed properly


@pytest.mark.process
def test_cli_config_errors_exit_2():
    p = subprocess.run(firmware_sim_cmd() + ["paper", "--set", "controller.d0=0.9"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "controller.d0" in p.stderr and "Traceback" not in p.stderr
    p = subprocess.run(firmware_sim_cmd() + ["paper", "--interface", "udp_multicast", "--channel", "239.1.2.3"],
                       cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "ff11" in p.stderr and "Traceback" not in p.stderr
