"""HIL: `rtctl run` and `firmware-sim` as separate processes over a bus (issues 3, 4 and 6).

Every test runs on udp_multicast here and on SocketCAN vcan0 wherever it exists.
"""
import json
import math
import signal
import time
import warnings

import pytest
import yaml

from firmware_sim.config import load_scenario
from firmware_sim.sim import simulate

from conftest import ROOT, SCENARIOS
from hil import EMULATED, TRANSPORTS, TRANSPORTS_LONG, Run, messages, wait_for

pytestmark = pytest.mark.hil
SHORT = ["duration_s=4", "settle_s=2"] if EMULATED else ["duration_s=16", "settle_s=10"]
# Lock-step equality needs every tick answered: a tick that times out (a hiccup of the emulated
# VM can exceed the default 1 s) is stepped with the previous torques and the runs part.
NO_TIMEOUT = ["firmware.lockstep_timeout_s=30"]
# Real-time runs whose subject is not the stale-estimate watchdog widen it from 25 periods
# (50 ms) to 0.5 s: on a shared CI VM a process can stall for more than 50 ms (CI saw it twice),
# and the robot's watchdog tripping on the host's stall is not what they test (test_node and
# the freeze scenario below test that watchdog).
STALL_TOLERANT = "runtime.stale_periods=250"


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_lockstep_paper_equals_in_process_with_the_wire_modelled(tmp_path, transport):
    run = Run(tmp_path, "paper", transport, sets=SHORT + NO_TIMEOUT)
    ctl, sim = run.wait()
    assert run.sim_rc == 0 and sim["ended"] == "complete", run.sim_err[-2000:]
    assert sim["lockstep_timeouts"] == 0
    assert ctl["fault"] == "NONE" and ctl["rejected"] == {}
    ref = simulate(load_scenario(SCENARIOS / "paper.yaml", SHORT), wire=True, keep_path=True)
    # exactly the in-process numbers once the codec's quantization is modelled
    assert sim["rms_error_m"] == pytest.approx(ref.rms_error_m, rel=1e-9, abs=1e-12)
    assert sim["max_error_m"] == pytest.approx(ref.max_error_m, rel=1e-9, abs=1e-12)
    truth = messages(run.sim_log, "/sim/truth")
    assert len(truth) == len(ref.path)
    worst = max(math.hypot(m["zx"] - p[0], m["zy"] - p[1]) for (_, m), p in zip(truth, ref.path))
    assert worst < 1e-9
    # and within 5 mm of the unquantized in-process run (measured 0.7 mm over 16 s)
    plain = simulate(load_scenario(SCENARIOS / "paper.yaml", SHORT), keep_path=True)
    assert max(math.hypot(a[0] - b[0], a[1] - b[1]) for a, b in zip(ref.path, plain.path)) < 0.005


@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_enhanced_over_the_bus_equals_in_process(tmp_path, transport):
    """Issue 6: one enhanced scenario over the bus gives the in-process result."""
    sets = ["duration_s=16", "settle_s=10"]
    run = Run(tmp_path, "enhanced-delay-noise", transport, sets=sets + NO_TIMEOUT)
    ctl, sim = run.wait()
    assert sim["ended"] == "complete" and ctl["fault"] == "NONE" and sim["lockstep_timeouts"] == 0
    ref = simulate(load_scenario(SCENARIOS / "enhanced-delay-noise.yaml", sets), wire=True)
    assert sim["rms_error_m"] == pytest.approx(ref.rms_error_m, rel=1e-9)
    assert sim["rms_error_m"] < 0.03


@pytest.mark.realtime
@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_realtime_run_tracks_and_reports_its_overruns(tmp_path, transport):
    """10 s in real time at the default rate (500 Hz), a circle from rest on the reference terrain."""
    # a stall of the host over 50 ms is reported as a warning; the estimates must still arrive at their rate
    run = Run(tmp_path, "circle", transport, sets=["duration_s=12", "settle_s=8", STALL_TOLERANT],
              sim_mode="realtime", ctl_args=["--duration", "10"])
    ctl, sim = run.wait()
    gaps, longest_gap_s, n_received, n_sent = estimate_gaps(run)
    # --duration ends under control: held at the run's end (issue 14), no fault
    if not (ctl["state"] == "HOLDING" and ctl["fault"] == "NONE"):   # say what stopped it, and whose stall it was
        pytest.fail(f"controller {ctl}\nits last events {[m['message'] for _, m in messages(run.ctl_log, '/events')][-5:]}\n"
                    f"{gaps}\nsimulator: " + str({k: sim.get(k) for k in (
                        "ended", "ticks", "overruns", "max_lateness_s", "estimate_sets", "estimates_dropped",
                        "frames_rx", "rejects", "tx_errors", "log_dropped", "log_queue_peak")}))
    if longest_gap_s > 0.05:
        warnings.warn(f"a host stall: no estimate for {longest_gap_s * 1e3:.0f} ms (the default watchdog trips at 50 ms)\n{gaps}")
    # the estimates arrived at the rate they were sent: sets of 500 Hz, or what a simulator the host
    # kept from real time managed (its 12 s against the controller's 10)
    if n_sent < 0.9 * 12 * 500:
        warnings.warn(f"the simulator fell behind real time: {n_sent} estimate sets in 12 s\n{gaps}")
    assert n_received > 0.9 * min(10 * 500, n_sent * 10 / 12), gaps
    assert isinstance(ctl["overruns"], int)
    ticks = [m for _, m in messages(run.ctl_log, "/rtctl/tick")]
    assert len(ticks) > 4000
    running = [m for m in ticks if m["state"] == "RUNNING"]
    assert all(m["wake_lateness_s"] is not None and m["compute_s"] is not None for m in running)
    late = sorted(m["wake_lateness_s"] for m in running)
    assert late[len(late) // 2] < 0.002          # generous: the median wake-up within a period
    # the controller's own overrun count goes out in its status frames (saturating at 255) and
    # into the log; the last frame can only miss an overrun of the very last tick
    stats = [m for _, m in messages(run.ctl_log, "/rtctl/stats")]
    assert stats[-1].get("overruns") == ctl["overruns"]
    from rtctl.can.codec import Codec, CtrlStatus
    codec = Codec.from_dbc()
    status_id = codec.frame_id("CtrlStatus")
    sent = [CtrlStatus(*codec.decode(m["id"], bytes.fromhex(m["data"]))[2]).overruns
            for _, m in messages(run.ctl_log, "/can/tx") if m["id"] == status_id]
    assert len(sent) > 4000 and sent == sorted(sent)
    assert min(ctl["overruns"], 255) - 3 <= sent[-1] <= min(ctl["overruns"], 255)
    errors = [m["error"]["pos_norm"] for m in running[-1000:]]
    assert max(errors) < 0.3


def estimate_gaps(run) -> tuple[str, float, int, int]:
    """The longest waits between EstimateTime frames, sent (the simulator's record, in its tick
    time) and received (the controller's, wall time), with when they ended: what a stale-estimate
    fault needs to say which side stalled. Returns that text, the longest wait the controller
    saw (s), how many it received and how many the simulator sent."""
    from rtctl.can.codec import Codec
    tid = Codec.from_dbc().frame_id("EstimateTime")

    def gaps(path, topic):      # (gap s, when it ended s), shortest first; and the frame count
        ts = [t for t, m in messages(path, topic) if m["id"] == tid]
        return sorted(((b - a) / 1e9, (b - ts[0]) / 1e9) for a, b in zip(ts, ts[1:])), len(ts)
    sent, received = gaps(run.sim_log, "/can/tx"), gaps(run.ctl_log, "/can/rx")
    text = "\n".join(f"EstimateTime {who}: {n} frames, longest gaps (ms, ending at s): "
                     + ", ".join(f"{g * 1e3:.1f} at {t:.2f}" for g, t in reversed(gs[-3:]))
                     for who, (gs, n) in (("sent by the simulator", sent), ("received by the controller", received)))
    rx_gaps, n_rx = received
    return text, rx_gaps[-1][0] if rx_gaps else math.inf, n_rx, sent[1]


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_injected_delay_and_noise_reach_the_controller(tmp_path, transport):
    run = Run(tmp_path, "enhanced-delay-noise", transport, sets=["duration_s=3" if EMULATED else "duration_s=6", "settle_s=1"])
    ctl, sim = run.wait()
    ticks = [m for _, m in messages(run.ctl_log, "/rtctl/tick") if m["state"] == "RUNNING"]
    diffs = []
    ages = [m["estimate"]["age_s"] for m in ticks[100:]]
    assert min(ages) == pytest.approx(0.06, abs=1e-6) and max(ages) == pytest.approx(0.06, abs=0.0021)
    # the controller's raw received estimates carry the simulator's noise: each EstimateX
    # against the truth at the measurement time of its set (EstimateTime, same Seq)
    from rtctl.can.codec import Codec
    codec = Codec.from_dbc()
    xid, tid = codec.frame_id("EstimateX"), codec.frame_id("EstimateTime")
    truth = {round(m["t"] / 0.002): m["X"] for _, m in messages(run.sim_log, "/sim/truth")}
    xs, times = {}, {}
    for _, m in messages(run.ctl_log, "/can/rx"):
        if m["id"] in (xid, tid):
            name, _, vals = codec.decode(m["id"], bytes.fromhex(m["data"]))
            (xs if m["id"] == xid else times)[vals[0]] = vals[1]
            if vals[0] in xs and vals[0] in times:
                k = round(times[vals[0]] / 0.002)
                if k in truth:
                    diffs.append(xs.pop(vals[0]) - truth[k])
                times.pop(vals[0])
    assert len(diffs) > 500
    assert 0.09 < max(abs(d) for d in diffs) <= 0.1 + 1e-3     # uniform in [-0.1, 0.1] m
    assert abs(sum(diffs) / len(diffs)) < 0.01


_fault_runs: dict = {}


def fault_run(tmp_path_factory, transport: str, name: str, sets=()):
    """faults/NAME on ``transport``, run once a session: the scenarios' test and the tests of a
    scenario's particular checks read the same run (each is two processes for 14 s of plant)."""
    key = (transport, name, tuple(sets))
    if key not in _fault_runs:
        run = Run(tmp_path_factory.mktemp(f"fault-{name.replace('/', '-')}"), f"faults/{name}", transport, sets=sets)
        _fault_runs[key] = (run, *run.wait())
    return _fault_runs[key]


@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_corrupted_frames_are_rejected_and_counted_while_tracking_goes_on(tmp_path_factory, transport):
    run, ctl, sim = fault_run(tmp_path_factory, transport, "corrupt")
    assert ctl["state"] == "RUNNING" and ctl["fault"] == "NONE"
    assert ctl["rejected"].get("bad_crc", 0) > 10
    rejected = [m for _, m in messages(run.ctl_log, "/can/rejected")]
    assert sum(m["reason"] == "bad_crc" for m in rejected) == ctl["rejected"]["bad_crc"]
    assert sim["max_error_m"] < 0.15


@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_repeated_frames_are_rejected_and_do_not_feed_the_watchdog(tmp_path_factory, transport):
    run, ctl, sim = fault_run(tmp_path_factory, transport, "replay")
    assert sim["rejects"].get("repeated_counter", 0) > 0
    trip = sim["watchdog_trips"][0]
    # the replayed copies start at t = 10 s; the watchdog trips 50 ms after the last fresh set
    assert trip["t_last_command"] == pytest.approx(10.0, abs=0.01)
    assert trip["t_zero_torque"] - trip["t_last_command"] <= 0.05 + 0.002
    assert ctl["state"] == "STOPPED" and ctl["fault"] == "DRIVE_WATCHDOG"


def fault_cases():
    for path in sorted((SCENARIOS / "faults").glob("*.yaml")):
        expect = yaml.safe_load(path.read_text()).get("expect") or {}
        yield pytest.param(path.stem, expect, id=path.stem)


def fault_params():
    """Every fault scenario on udp_multicast and on a native vcan0. Under QEMU's software
    emulation (~100 lock-step ticks/s, ~45 s a scenario even so) one scenario per safe-stop
    path runs on vcan0, at 100 Hz with a 2 ms plant step (the same events and checks, a tenth
    of the work): the tracking tolerances of the others are set at 500 Hz, and freeze and
    delay-stale reach the same ESTIMATE_TIMEOUT as bus-drop (all six passed there: 255 s)."""
    for t in TRANSPORTS:
        for case in fault_cases():
            name, expect = case.values
            marks = list(t.marks)
            if t.id == "vcan0" and EMULATED and name not in EMULATED_FAULTS:
                marks.append(pytest.mark.skip(reason="under emulation only one scenario per safe-stop path"))
            yield pytest.param(t.values[0], name, expect, id=f"{name}-{t.id}", marks=marks)


EMULATED_FAULTS = {"estop", "bus-drop", "corrupt-heavy", "replay"}   # ESTOP, ESTIMATE_TIMEOUT, ESTIMATE_INVALID, DRIVE_WATCHDOG
EMULATED_SETS = ["controller.rate_hz=100", "plant.max_step_s=0.002"]


@pytest.mark.parametrize("transport, name, expect", list(fault_params()))
def test_fault_scenarios_end_in_their_expected_state(tmp_path_factory, transport, name, expect):
    run, ctl, sim = fault_run(tmp_path_factory, transport, name, EMULATED_SETS if EMULATED else ())
    assert ctl["state"] == expect["state"], (ctl, run.ctl_err[-1500:])
    if "fault" in expect:
        assert ctl["fault"] == expect["fault"]
    if "max_error_m" in expect:
        assert sim["max_error_m"] <= expect["max_error_m"]
    if expect["state"] == "STOPPED":
        # after the fault every torque command is zero (safe_stop: zero)
        ticks = [m for _, m in messages(run.ctl_log, "/rtctl/tick")]
        k = next(i for i, m in enumerate(ticks) if m["state"] in ("FAULT", "STOPPED"))
        assert all(v == 0.0 for m in ticks[k:] for v in m["motor_torque"])
        events = [m["message"] for _, m in messages(run.ctl_log, "/events")]
        assert any(f"fault {expect['fault']}" in e for e in events)


@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_tracking_error_fault_stops_safely(tmp_path, transport):
    run = Run(tmp_path, "paper", transport, sets=SHORT + ["runtime.max_tracking_error_m=0.05"])
    ctl, _ = run.wait()
    assert ctl["state"] == "STOPPED" and ctl["fault"] == "TRACKING_ERROR"


@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_ramp_safe_stop(tmp_path, transport):
    """safe_stop: ramp -- after an e-stop-free fault the torques fall linearly to zero."""
    run = Run(tmp_path, "faults/freeze", transport, sets=["runtime.safe_stop=ramp", "runtime.ramp_s=0.2"])
    ctl, _ = run.wait()
    assert ctl["state"] == "STOPPED"
    ticks = [m for _, m in messages(run.ctl_log, "/rtctl/tick")]
    k = next(i for i, m in enumerate(ticks) if m["state"] == "FAULT")
    mags = [max(abs(v) for v in m["motor_torque"]) for m in ticks[k - 1:k + 120]]
    assert mags[0] > 5
    assert all(b <= a + 1e-9 for a, b in zip(mags, mags[1:]))     # never rising
    assert mags[-1] == 0.0 and any(0 < m < mags[0] for m in mags)  # through values in between


@pytest.mark.realtime
@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_kill9_of_the_controller_zeroes_every_motor_within_the_watchdog_timeout(tmp_path, transport):
    # the simulator runs on for the rest of its 12 s after the kill (its summary is read at its end)
    run = Run(tmp_path, "circle", transport, sets=["duration_s=12"], sim_mode="realtime", ctl_args=["--duration", "25"])
    try:
        wait_for(lambda: run.ctl_log.exists() and run.ctl_log.stat().st_size > 200_000, 30, "the controller running")
        time.sleep(0.5)
        run.ctl.kill()                      # SIGKILL: no safe stop, no last frame
        ctl_rc = run.ctl.wait(timeout=10)
        assert ctl_rc == -signal.SIGKILL
        sim_out, _ = run.sim.communicate(timeout=60)
    finally:
        run.kill()
    from hil import _last_json
    sim = _last_json(sim_out, "")
    trip = sim["watchdog_trips"][-1]        # the kill's (a real-time hiccup may have tripped it before)
    dt = trip["t_zero_torque"] - trip["t_last_command"]
    assert 0.05 - 1e-6 <= dt <= 0.05 + 0.006   # watchdog 50 ms, checked on the 2 ms ticks (+ one late wake-up)
    truth = [m for _, m in messages(run.sim_log, "/sim/truth") if m["t"] > trip["t_zero_torque"] + 0.003]
    assert truth and all(v == 0.0 for m in truth for v in m["applied_torque"])


@pytest.mark.realtime
@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_sigterm_mid_run_exits_0_with_zero_torque_and_a_complete_log(tmp_path, transport):
    run = Run(tmp_path, "circle", transport, sets=["duration_s=30", STALL_TOLERANT], sim_mode="realtime", ctl_args=["--duration", "25"])
    try:
        wait_for(lambda: run.ctl_log.exists() and run.ctl_log.stat().st_size > 200_000, 30, "the controller running")
        run.ctl.send_signal(signal.SIGTERM)
        assert run.ctl.wait(timeout=10) == 0
    finally:
        run.sim.send_signal(signal.SIGTERM)
        run.sim.communicate(timeout=30)
        run.kill()
    from rtctl.can.codec import Codec
    codec = Codec.from_dbc()
    torque_ids = {codec.frame_id(f"TorqueCmd{i}") for i in range(1, 5)}
    tx = [m for _, m in messages(run.ctl_log, "/can/tx") if m["id"] in torque_ids]
    last = [codec.decode(m["id"], bytes.fromhex(m["data"]))[2][2] for m in tx[-4:]]
    assert last == [0.0, 0.0, 0.0, 0.0]
    import subprocess
    import sys
    info = subprocess.run([sys.executable, "-m", "rtctl_log.main", "info", str(run.ctl_log), "--json"],
                          capture_output=True, text=True, cwd=ROOT)
    assert info.returncode == 0
    import json
    d = json.loads(info.stdout)
    assert not d.get("truncated", False)
    events = [m["message"] for _, m in messages(run.ctl_log, "/events")]
    assert any("stop requested" in e for e in events)


@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_raw_sensors_over_the_bus(tmp_path, transport):
    """Issue 6: firmware-sim publishes GPS fixes, gyro and wheel speeds; the controller fuses
    them. The wire quantizes them (1 mm, 1e-5 rad/s, 1e-3 rad/s), so the result is close to,
    not equal to, the in-process one."""
    sets = ["duration_s=20", "settle_s=10"]
    run = Run(tmp_path, "enhanced-raw", transport, sets=sets)
    ctl, sim = run.wait()
    assert sim["ended"] == "complete" and ctl["state"] == "RUNNING" and ctl["fault"] == "NONE"
    ref = simulate(load_scenario(SCENARIOS / "enhanced-raw.yaml", sets))
    assert sim["rms_error_m"] <= 0.05
    assert abs(sim["rms_error_m"] - ref.rms_error_m) < 0.01


@pytest.mark.parametrize("transport", TRANSPORTS_LONG)
def test_enhanced_adapts_to_a_payload_only_the_simulator_has(tmp_path, transport):
    """Issue 12: firmware-sim drives a payload robot (m 150.8 kg, I 30 kg m^2, set on its side
    only); `rtctl run`, the enhanced variant, has the ATRV-2's 116 kg and 20 kg m^2. In lock-step
    over the bus it tracks the circle within a few cm after settling, as the same mismatch does
    in process; each log's metadata carries the two models as that side knew them."""
    sets = ["duration_s=12", "settle_s=8", "controller.variant=enhanced"]
    payload = ["plant.robot.m=150.8", "plant.robot.I=30"]
    no_spin = ["runtime.lockstep_spin_us=0", "firmware.lockstep_spin_us=0"]   # the same run, less CPU on shared cores
    run = Run(tmp_path, "circle", transport, sets=sets + NO_TIMEOUT + no_spin,
              sim_args=[a for kv in payload for a in ("--set", kv)])    # the payload on the simulator's side only
    ctl, sim = run.wait()
    assert run.sim_rc == 0 and sim["ended"] == "complete", run.sim_err[-2000:]
    assert ctl["fault"] == "NONE" and sim["lockstep_timeouts"] == 0
    assert sim["rms_error_m"] < 0.04 and sim["max_error_m"] < 0.10
    # near, not bit for bit, the in-process run: this closed loop turns a 1e-13 s change of the
    # measurement times (the bus's t_m = now - age) into ~1e-4 m of RMS, with or without adaptation
    ref = simulate(load_scenario(SCENARIOS / "circle.yaml", sets + payload), wire=True)
    assert sim["rms_error_m"] == pytest.approx(ref.rms_error_m, abs=0.003)
    from rtctl_log.reader import open_log
    models = {}
    for side, path in (("ctl", run.ctl_log), ("sim", run.sim_log)):
        log = open_log(str(path))
        for _ in log.messages([]):
            pass
        meta = log.rtctl_meta()
        models[side] = {k: json.loads(meta[k]) for k in ("robot", "plant_robot")}
    assert (models["sim"]["robot"]["m"], models["sim"]["robot"]["I"]) == (116.0, 20.0)
    assert (models["sim"]["plant_robot"]["m"], models["sim"]["plant_robot"]["I"]) == (150.8, 30.0)
    assert models["ctl"]["robot"] == models["ctl"]["plant_robot"] == models["sim"]["robot"]   # the controller was not told
    # the controller's estimates, in its tick records, found the payload
    est = [m["adaptation"] for _, m in messages(run.ctl_log, "/rtctl/tick") if "adaptation" in m]
    assert est[0]["m"] == 116.0 and abs(est[-1]["m"] / 150.8 - 1) < 0.10 and abs(est[-1]["I"] / 30.0 - 1) < 0.10
