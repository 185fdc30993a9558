"""Operating the robot over a real bus (issue 14): `rtctl run` under an operator against
`firmware-sim` in real time, driven by `rtctl op` -- a whole session, and a controller killed
with SIGKILL and restarted mid-run. Processes on udp_multicast (their own group and port)."""
import json
import os
import signal
import subprocess
import sys
import time

import pytest

from conftest import ROOT
from hil import bus_args, messages, wait_for

pytestmark = [pytest.mark.realtime, pytest.mark.process, pytest.mark.hil]

OPERATED = ["runtime.start=operator", "trajectory.anchor=start_pose", "controller.variant=enhanced",
            "runtime.safe_stop=ramp", "duration_s=60", "settle_s=5",
            # three Python processes on two cores (each `rtctl op` starts one): 250 Hz, and the
            # estimate watchdogs tolerant of a host stall -- the session is what is tested here
            "controller.rate_hz=250", "runtime.stale_periods=250", "runtime.max_age_s=2.0"]


def sets(*kv):
    return [a for x in kv for a in ("--set", x)]


class Pair:
    """firmware-sim in real time and a controller on one bus; ``op`` runs `rtctl op`."""

    def __init__(self, tmp, extra=()):
        self.tmp, self.bus = tmp, bus_args("udp_multicast")
        self.common = self.bus + sets(*OPERATED, *extra)
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.env = env
        self.sim = subprocess.Popen([sys.executable, "-m", "firmware_sim.cli", "circle", *self.common, "--mode",
                                     "realtime", "--log", str(tmp / "sim.mcap"), "--json"],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
        self.ctls = []
        self.start_controller()

    def start_controller(self):
        n = len(self.ctls)
        p = subprocess.Popen([sys.executable, "-m", "rtctl.cli.main", "run", "circle", *self.common,
                              "--log", str(self.tmp / f"ctl{n}.mcap"), "--json"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=self.env)
        self.ctls.append(p)
        return p

    def op(self, command, timeout=5.0):
        p = subprocess.run([sys.executable, "-m", "rtctl.cli.main", "op", command, "circle", *self.bus, "--json",
                            "--timeout", str(timeout)], capture_output=True, text=True, cwd=ROOT, timeout=60)
        out = json.loads(p.stdout.strip().splitlines()[-1]) if p.stdout.strip() else None
        return p.returncode, out, p.stderr

    def close(self):
        for p in self.ctls:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        outs = [p.communicate(timeout=30) for p in self.ctls]
        self.sim.send_signal(signal.SIGTERM)
        sim_out = self.sim.communicate(timeout=30)
        return outs, sim_out


def events(path):
    return [m["message"] for _, m in messages(path, "/events")]


def test_a_session_through_rtctl_op(tmp_path):
    pair = Pair(tmp_path)
    try:
        wait_for(lambda: pair.op("status", 1.0)[0] == 0, 60, "the controller's status on the bus")
        rc, st, err = pair.op("status")
        assert rc == 0 and st["state"] == "DISARMED", (st, err)
        rc, st, _ = pair.op("start", 0.5)                    # not before ARM
        assert rc == 1 and st["state"] == "DISARMED"
        for cmd, state, then in (("arm", "ARMED", 0.5), ("start", "RUNNING", 6.0), ("hold", "HOLDING", 6.0),
                                 ("resume", "RUNNING", 4.0), ("abort", None, 1.5), ("reset", "DISARMED", 0.2),
                                 ("arm", "ARMED", 0.2), ("start", "RUNNING", 4.0)):
            rc, st, err = pair.op(cmd)
            assert rc == 0, (cmd, st, err)
            if state is not None:
                assert st["state"] == state, (cmd, st)
            time.sleep(then)      # the robot drives in real time meanwhile: this is the session's script
        rc, st, _ = pair.op("status")
        assert st["state"] == "RUNNING" and st["fault"] == "NONE"
    finally:
        pair.close()
    ev = events(tmp_path / "ctl0.mcap")
    order = [e for e in ev if e.startswith("state ")]
    want = ["INIT -> DISARMED", "DISARMED -> ARMED", "ARMED -> RUNNING", "RUNNING -> HOLDING", "HOLDING -> RUNNING",
            "RUNNING -> FAULT", "FAULT -> STOPPED", "STOPPED -> DISARMED", "DISARMED -> ARMED", "ARMED -> RUNNING"]
    got = [next((w for w in want if w in e), None) for e in order]
    assert [g for g in got if g][:len(want)] == want, order
    # tracking after each START and after RESUME, from the controller's own record: D's error
    ticks = [m for _, m in messages(tmp_path / "ctl0.mcap", "/rtctl/tick")]
    # the 3D view's reference: the configured path at the start, then the anchored one at each START
    refs = [m for _, m in messages(tmp_path / "ctl0.mcap", "/reference")]
    assert len(refs) == 3 and refs[2]["entities"][0]["lines"][0]["points"] != refs[0]["entities"][0]["lines"][0]["points"]
    from mcap.reader import make_reader
    with open(tmp_path / "ctl0.mcap", "rb") as f:
        assert "terrain.json" in {a.name for a in make_reader(f).iter_attachments()}   # the simulator's soil
    running = [t["error"]["pos_norm"] for t in ticks if t["state"] == "RUNNING" and "error" in t]
    assert len(running) > 1000
    assert max(running) < 0.3 and (sum(e * e for e in running) / len(running)) ** 0.5 < 0.06


def test_a_controller_killed_and_restarted_is_taken_at_once_and_moves_nothing_until_started(tmp_path):
    pair = Pair(tmp_path)
    try:
        wait_for(lambda: pair.op("status", 1.0)[0] == 0, 60, "the controller's status on the bus")
        assert pair.op("arm")[0] == 0 and pair.op("start")[0] == 0
        time.sleep(3.0)
        pair.ctls[0].send_signal(signal.SIGKILL)
        pair.ctls[0].wait(timeout=10)
        t_kill = time.monotonic()
        pair.start_controller()
        wait_for(lambda: pair.op("status", 1.0)[0] == 0, 60, "the restarted controller's status")
        rc, st, _ = pair.op("status")
        assert st["state"] == "DISARMED"       # it comes up disarmed: nothing resumes by itself
        time.sleep(1.0)
        rc, st, _ = pair.op("arm")
        assert rc == 0
        rc, st, _ = pair.op("start")
        assert rc == 0 and st["state"] == "RUNNING"
        time.sleep(2.0)
    finally:
        _, (sim_out, sim_err) = pair.close()
    summary = json.loads(sim_out.strip().splitlines()[-1])
    sim_ev = events(tmp_path / "sim.mcap")
    trips = [e for e in sim_ev if "watchdog" in e]
    assert trips, sim_ev[-10:]           # the drives went to zero after the kill (the watchdog)
    # the restarted controller's sets were taken at once: its Ticks continue from the wall clock,
    # so not one of its sets is refused as older than its predecessor's
    assert not summary["rejects"].get("stale_set"), summary["rejects"]
    # and applied: the truth shows torque again at the end, after the second START
    truth = [m for _, m in messages(tmp_path / "sim.mcap", "/sim/truth")]
    assert any(abs(a) > 1e-6 for m in truth[-200:] for a in m["applied_torque"])
    assert time.monotonic() > t_kill
