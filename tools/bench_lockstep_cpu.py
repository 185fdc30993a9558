"""CPU time of a lock-step HIL tick: can two cores hold 4x real time?

Runs `rtctl run --sync` (SCHED_FIFO 80 when allowed) against `firmware-sim --mode lockstep` over
udp_multicast at 1 kHz, 10 s simulated, with and without both flight records and with and
without lock-step polling, and reads both processes' CPU time (utime + stime from
/proc/<pid>/stat) over the run. Without polling, CPU per tick C (us) bounds the real-time
factor on N cores at N * 1000 / C however the work is spread; with polling C includes the
time spent polling (it fills the wait), so it is no bound.

    .venv/bin/python tools/bench_lockstep_cpu.py
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

BIN = Path(sys.executable).parent
GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6188"


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(logs: bool, poll_us: int, port: int) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="rtctl-bench-cpu-"))
    sets = ["controller.rate_hz=1000", "duration_s=10", "settle_s=1", "bus.interface=udp_multicast",
            f"bus.channel={GROUP}", f"bus.extra.port={port}", f"runtime.lockstep_spin_us={poll_us}",
            f"firmware.lockstep_spin_us={poll_us}"]
    args = [a for s in sets for a in ("--set", s)]
    prio = ["--priority", "80"] if os.geteuid() == 0 else []
    ctl = subprocess.Popen([str(BIN / "rtctl"), "run", "paper", *args, "--sync", "--json", *prio,
                            *(["--log", str(tmp / "ctl.mcap")] if logs else ["--no-log"])],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(1.0)                     # the controller is listening before Sync 0
    sim = subprocess.Popen([str(BIN / "firmware-sim"), "paper", *args, "--mode", "lockstep", "--json",
                            *(["--log", str(tmp / "sim.mcap")] if logs else [])],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ctl0, last = cpu_s(ctl.pid), (0.0, 0.0)
    while sim.poll() is None:           # sample until the simulator ends (its /proc entry goes)
        try:
            last = (cpu_s(ctl.pid), cpu_s(sim.pid))
        except (OSError, IndexError):
            pass
        time.sleep(0.05)
    summary = json.loads(sim.stdout.read().strip().splitlines()[-1])
    ctl.communicate(timeout=60)
    per_tick = (last[0] - ctl0 + last[1]) / summary["ticks"] * 1e6
    return {"logs": logs, "poll_us": poll_us, "realtime_factor": summary["ticks_per_s"] / 1000,
            "cpu_us_per_tick": per_tick, "bound_2_cores": 2000 / per_tick}


def main() -> int:
    port = 46000 + os.getpid() % 1000
    print("| flight records | poll (us) | real-time factor | CPU of both processes (us/tick) | 2 cores hold at most |")
    print("|---|---|---|---|---|")
    for i, (logs, poll) in enumerate(((False, 0), (False, 300), (True, 0), (True, 300))):
        r = run(logs, poll, port + i)
        bound = f"{r['bound_2_cores']:.2f}x" if poll == 0 else "(includes polling: no bound)"
        print(f"| {'both' if logs else 'none'} | {poll} | {r['realtime_factor']:.2f}x | {r['cpu_us_per_tick']:.0f} | {bound} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
