"""Benchmark of the CAN path, printed side by side in one run:

1. encode + decode of all frames of one tick, our codec against cantools (tools/bench_codec.py);
2. lock-step HIL throughput over udp_multicast at 1 kHz, `rtctl run --sync` against
   `firmware-sim --mode lockstep` as two processes, as a real-time factor (no logs: the
   throughput of the loop itself), and the same with both flight records on;
3. inside `rtctl run`: from the arrival of the estimate frame that completed the set in use
   (the kernel's receive timestamp: it includes any time the frame waited in the socket) and
   from taking it off the bus, to the last command frame sent (the Sync's receive, validation,
   the law, the codec, five sends), p50 and p99, from the controller's own statistics of that
   run; and from taking the Sync;
4. both against a peer, run first in the same invocation against the same simulator:
   tools/lockstep_peer.py, the same bus, polling and priority and five sends a Sync and
   nothing else (python-can's and this machine's floor), as ratios.

Run: .venv/bin/python tools/bench_hil.py [--seconds 10]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from rtctl.loop import lockstep_throttle_warning, rt_throttle  # noqa: E402
GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
BIN = Path(sys.executable).parent


def lockstep(seconds: float, port: int, logs: Path | None, priority: int = 0, peer: bool = False):
    """One lock-step run of firmware-sim against `rtctl run --sync` (or, ``peer``, against
    tools/lockstep_peer.py: the transport's floor); the simulator's summary with the
    controller's statistics under "controller"."""
    sets = ["--set", "controller.rate_hz=1000", "--set", f"duration_s={seconds}", "--set", "settle_s=1",
            "--set", "bus.interface=udp_multicast", "--set", f"bus.channel={GROUP}", "--set", f"bus.extra.port={port}"]
    ctl_log = ["--log", str(logs / "ctl.mcap")] if logs else ["--no-log"]
    sim_log = ["--log", str(logs / "sim.mcap")] if logs else []
    prio = ["--priority", str(priority)] if priority else []
    cmd = ([sys.executable, str(ROOT / "tools" / "lockstep_peer.py"), "paper", *sets, *prio] if peer else
           [str(BIN / "rtctl"), "run", "paper", *sets, "--sync", *ctl_log, "--json", *prio])
    ctl = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim = subprocess.run([str(BIN / "firmware-sim"), "paper", *sets, "--mode", "lockstep", *sim_log, "--json"],
                         capture_output=True, text=True, timeout=600)
    out, _ = ctl.communicate(timeout=60)
    summary = json.loads(sim.stdout.strip().splitlines()[-1])
    summary["controller"] = json.loads(out.strip().splitlines()[-1])
    return summary


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--priority", type=int, default=80 if os.geteuid() == 0 else 0,
                    help="SCHED_FIFO priority of rtctl run, as on the robot (default 80 as root, else 0: off)")
    args = ap.parse_args(argv)
    print("== codec: one tick's frames (encode 4 torque + status, decode 4 estimate + drive status)")
    subprocess.run([sys.executable, str(ROOT / "tools" / "bench_codec.py"), "--reps", "20000"], check=True)
    port = 45000 + os.getpid() % 1000
    floor = lockstep(args.seconds, port + 2, None, args.priority, peer=True)
    plain = lockstep(args.seconds, port, None, args.priority)
    tmp = Path(tempfile.mkdtemp(prefix="rtctl-bench-hil-"))
    logged = lockstep(args.seconds, port + 1, tmp, args.priority)
    prio = f"SCHED_FIFO {args.priority}" if args.priority else "normal scheduling"
    print(f"\n== lock-step HIL over udp_multicast at 1 kHz, {args.seconds:g} s simulated, two processes "
          f"(the controller {prio}; both poll {plain['controller'].get('poll_us', '?')} us before sleeping in recv); "
          "the peer: tools/lockstep_peer.py, the same bus, polling and five sends a Sync, nothing else")
    throttled = lockstep_throttle_warning(args.priority, (plain['controller'].get('poll_us') or 0) / 1e6, rt_throttle())
    if throttled:       # rtctl run says so too, on its stderr
        print(f"   ({throttled}: a max round trip of ~40-50 ms is that, not the tick)")
    runs = (("peer (transport floor)", floor), ("rtctl run, no logs", plain), ("rtctl run, both records", logged))
    for name, s in runs:
        extra = "" if s is floor else f", rms {s['rms_error_m'] * 100:.2f} cm"
        if "log_dropped" in s:
            extra += (f"; records dropped: controller {s['controller'].get('log_dropped')}, simulator "
                      f"{s.get('log_dropped')} (its queue peak {s.get('log_queue_peak')})")
        ratio = "" if s is floor else f", {floor['ticks_per_s'] / s['ticks_per_s']:.2f}x the peer's time"
        print(f"{name:>24}: {s['ticks_per_s']:.0f} ticks/s = {s['ticks_per_s'] / 1000:.2f}x real time "
              f"(wall {s['wall_s']:.1f} s{extra}{ratio})")
    print("\n== the estimate set's last frame -> last command frame sent: from its arrival (the kernel's receive"
          " timestamp), from taking it off the bus, and (in brackets, rtctl run only) from taking the Sync;"
          " ratio: against the peer")
    fa, ft = floor["controller"]["arrival_to_send_us"], floor["controller"]["round_trip_us"]
    for name, s in runs:
        c = s["controller"]
        a, r = c.get("arrival_to_send_us") or {}, c["round_trip_us"]
        arr = f"p50 {a['p50']:.0f} / p99 {a['p99']:.0f} us" if a.get("p50") is not None else "n/a"
        line = f"{name:>24}: from arrival {arr};   taken: p50 {r['p50']:.0f} / p99 {r['p99']:.0f} us, max {r['max']:.0f} us"
        if s is not floor:
            y = c["sync_to_send_us"]
            line += f"   (Sync: p50 {y['p50']:.0f}, p99 {y['p99']:.0f});   ratio"
            if a.get("p50") is not None and fa.get("p50") is not None:
                line += (f" from arrival p50 {a['p50'] / fa['p50']:.2f}x (+{a['p50'] - fa['p50']:.0f} us), "
                         f"p99 {a['p99'] / fa['p99']:.2f}x;")
            line += f" taken p50 {r['p50'] / ft['p50']:.2f}x, p99 {r['p99'] / ft['p99']:.2f}x"
        print(line)


if __name__ == "__main__":
    main()
