"""Hardware-in-the-loop harness: `rtctl run` and `firmware-sim` as two processes on one bus.

Transports: ``udp_multicast`` on an interface-local ff11: group with hop_limit 0 (always,
here), and real SocketCAN ``vcan0`` where it exists (natively, or inside the QEMU VM of
tools/vcan_qemu.sh). Each run gets a multicast group and a UDP port of its own (a port that
is free when the run starts, not one counted from a fixed base): runs cannot hear each other,
nor another process's bus on this machine (a benchmark, another test session).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import free_udp_port, unique_group

ROOT = Path(__file__).resolve().parents[1]
HAS_VCAN = Path("/sys/class/net/vcan0").exists()
# Inside tools/vcan_qemu.sh everything runs under software emulation, 10-20x slower: the
# runs there are shortened (the checks are the same).
EMULATED = os.environ.get("RTCTL_VCAN") == "1"

NO_VCAN = pytest.mark.skipif(not HAS_VCAN, reason="no vcan0 here (needs a SocketCAN kernel; tools/vcan_qemu.sh boots one)")
TRANSPORTS = [
    pytest.param("udp_multicast", id="udp_multicast"),
    pytest.param("socketcan", id="vcan0", marks=[pytest.mark.vcan, NO_VCAN]),
]
# Long runs (14 s fault scenarios, real-time runs) on vcan0 only natively: under software
# emulation Python runs ~100 lock-step ticks/s and cannot hold a 500 Hz real-time loop.
TRANSPORTS_LONG = [
    pytest.param("udp_multicast", id="udp_multicast"),
    pytest.param("socketcan", id="vcan0", marks=[
        pytest.mark.vcan, NO_VCAN,
        pytest.mark.skipif(EMULATED, reason="too long or real-time: under QEMU's software emulation; "
                                            "runs on a native vcan0 (pytest -m vcan)")]),
]


def bus_args(transport: str) -> list[str]:
    if transport == "udp_multicast":
        return ["--set", "bus.interface=udp_multicast", "--set", f"bus.channel={unique_group()}",
                "--set", f"bus.extra.port={free_udp_port()}"]
    return ["--set", "bus.interface=socketcan", "--set", "bus.channel=vcan0"]


def _cmd(tool: str) -> list[str]:
    if tool == "rtctl":
        return [sys.executable, "-m", "rtctl.cli.main"]
    return [sys.executable, "-m", "firmware_sim.cli"]


class Run:
    """One controller + one simulator on a fresh bus."""

    def __init__(self, tmp: Path, scenario: str, transport: str, *, sets=(), sim_mode="lockstep",
                 ctl_args=(), sim_args=()):
        self.tmp = Path(tmp)
        self.ctl_log = self.tmp / "ctl.mcap"
        self.sim_log = self.tmp / "sim.mcap"
        if EMULATED:    # a lock-step answer takes ms there: polling for it only burns emulated CPU
            sets = ("runtime.lockstep_spin_us=0", "firmware.lockstep_spin_us=0", *sets)
        common = bus_args(transport) + [a for kv in sets for a in ("--set", kv)]
        sync = ["--sync"] if sim_mode == "lockstep" else []
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.ctl = subprocess.Popen(_cmd("rtctl") + ["run", scenario, *common, *sync, "--log", str(self.ctl_log),
                                                     "--json", *ctl_args],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)
        self.sim = subprocess.Popen(_cmd("firmware-sim") + [scenario, *common, "--mode", sim_mode, "--log",
                                                            str(self.sim_log), "--json", *sim_args],
                                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)

    def wait(self, timeout: float = 240.0):
        """Wait for both; returns (controller stats, simulator summary)."""
        try:
            sim_out, sim_err = self.sim.communicate(timeout=timeout)
        finally:
            t_sim_end = time.monotonic()
            self.ctl_sigterm = False
            if self.ctl.poll() is None:
                try:    # under emulation the controller may still be writing its flight record
                    self.ctl.wait(timeout=60 if EMULATED else 10)
                except subprocess.TimeoutExpired:
                    self.ctl_sigterm = True
                    self.ctl.send_signal(signal.SIGTERM)
        ctl_out, ctl_err = self.ctl.communicate(timeout=30)
        self.ctl_lag_s = time.monotonic() - t_sim_end     # how long the controller outlived the simulator
        self.ctl_rc, self.sim_rc = self.ctl.returncode, self.sim.returncode
        self.ctl_err, self.sim_err = ctl_err, sim_err
        return _last_json(ctl_out, ctl_err), _last_json(sim_out, sim_err)

    def kill(self):
        for p in (self.ctl, self.sim):
            if p.poll() is None:
                p.kill()


def _last_json(out: str, err: str) -> dict:
    for line in reversed(out.strip().splitlines()):
        if line.startswith("{"):
            return json.loads(line)
    raise AssertionError(f"no JSON summary; stderr:\n{err[-3000:]}")


def messages(path: Path, topic: str):
    """Decoded JSON messages of one topic of an MCAP flight record."""
    from rtctl_log.reader import open_log
    return [(t, json.loads(bytes(d))) for _, t, d in open_log(str(path)).messages([topic])]


def wait_for(predicate, timeout: float, what: str, poll: float = 0.02):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(poll)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")
