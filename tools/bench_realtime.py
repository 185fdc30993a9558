"""Real-time benchmark: `rtctl run` against `firmware-sim` (real time) beside cyclictest.

In one session on this machine, one after the other (they would fight for the 2 cores), then
together:

1. ``cyclictest -m -p 80 -i 1000`` for the run length, every wake-up recorded (-v);
2. ``rtctl run`` at 1 kHz, SCHED_FIFO 80, mlockall, cpu_dma_latency 0 (as cyclictest), against
   ``firmware-sim --mode realtime`` over udp_multicast on an interface-local ff11: group;
3. the same pair at 500 Hz, and cyclictest at a 2 ms interval;
4. the 500 Hz pair once more with cyclictest -i 2000 running beside it (the machine's wake-ups
   under our load: a busy VM is preempted by its host more often than an idle one);

then prints both wake-lateness distributions side by side (p50, p99, p99.9, max), the ratio
of the p99s, the overruns against cyclictest's wake-ups later than one period (cyclictest, like
our loop, skips the deadlines a stall made it miss: a 50 ms SIGSTOP shows as one late wake-up,
so its late wake-ups compare with our overrun *ticks*; our counter counts skipped deadlines), the tick's
compute time (p50, p99, including codec and logging hand-off), and resident memory at start and
at the end (``--soak 600`` runs a 10-minute 500 Hz soak and reports the growth per minute).

Run as root: sudo .venv/bin/python tools/bench_realtime.py [--seconds 60] [--reps 2] [--soak 600] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BIN = Path(sys.executable).parent
GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q / 100 * len(xs)))] if xs else float("nan")


def cyclictest(seconds: float, interval_us: int) -> list[float]:
    """Wake-up latencies in microseconds, one per loop."""
    loops = int(seconds * 1e6 / interval_us)
    out = subprocess.run(["cyclictest", "-m", "-p", "80", "-i", str(interval_us), "-l", str(loops), "-q", "-v"],
                         capture_output=True, text=True, check=True).stdout
    lat = []
    for line in out.splitlines():
        m = re.match(r"\s*\d+:\s*\d+:\s*(\d+)\s*$", line)
        if m:
            lat.append(float(m.group(1)))
    return lat


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


SPIN_US = 0     # --spin-us: rtctl run sleeps to this long before each deadline, then spins


def hil_run(rate_hz: float, seconds: float, port: int, log: Path, sample_rss_every: float = 0.0, extra=()):
    common = ["--set", f"controller.rate_hz={rate_hz}", "--set", "bus.interface=udp_multicast",
              "--set", f"bus.channel={GROUP}", "--set", f"bus.extra.port={port}",
              "--set", f"duration_s={seconds + 15}", "--set", "settle_s=10", *extra]
    # the 5 m circle at 1 m/s from rest (config/scenarios/circle.yaml): a trajectory without an end
    sim = subprocess.Popen([str(BIN / "firmware-sim"), "circle", "--mode", "realtime", *common, "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    spin = ["--set", f"runtime.spin_us={SPIN_US}"] if SPIN_US else []
    ctl = subprocess.Popen([str(BIN / "rtctl"), "run", "circle", *common, *spin, "--priority", "80", "--mlockall",
                            "--dma-latency", "--duration", str(seconds), "--log", str(log), "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    rss = []
    t0 = time.monotonic()
    time.sleep(2.0)
    while ctl.poll() is None:
        try:
            rss.append((time.monotonic() - t0, rss_kb(ctl.pid)))
        except OSError:
            break
        time.sleep(sample_rss_every or 1.0)
    out, err = ctl.communicate()
    sim.terminate()
    sim.communicate(timeout=30)
    if ctl.returncode not in (0, 1):
        raise SystemExit(f"rtctl run failed ({ctl.returncode}): {err}")
    stats = json.loads(out.strip().splitlines()[-1])
    late, comp = [], []
    from rtctl_log.reader import open_log
    for _, _, data in open_log(str(log)).messages(["/rtctl/tick"]):
        msg = json.loads(bytes(data))
        if msg.get("wake_lateness_s") is not None:
            late.append(msg["wake_lateness_s"] * 1e6)
            comp.append(msg["compute_s"] * 1e6)
    return stats, late[int(rate_hz):], comp[int(rate_hz):], rss  # skip the first second (start-up)


def row(name, xs):
    return f"| {name} | {len(xs)} | {pct(xs, 50):.0f} | {pct(xs, 99):.0f} | {pct(xs, 99.9):.0f} | {max(xs) if xs else float('nan'):.0f} |"


def session(seconds: float, port: int, tmp: Path) -> dict:
    """cyclictest and rtctl run at 1 kHz, then both at 500 Hz (2 ms), one after the other."""
    res = {}
    ct1 = cyclictest(seconds, 1000)
    st1, late1, comp1, rss1 = hil_run(1000, seconds, port, tmp / f"run1k-{port}.mcap")
    ct2 = cyclictest(seconds, 2000)
    st2, late2, comp2, rss2 = hil_run(500, seconds, port + 1, tmp / f"run500-{port}.mcap")
    # the same pair again with cyclictest running beside it: the machine's wake-ups under the
    # load of our two processes (a busy VM gets preempted by its host more than an idle one)
    ct3 = []
    beside = threading.Thread(target=lambda: (time.sleep(3.0), ct3.extend(cyclictest(seconds - 3.0, 2000))))
    beside.start()
    st3, late3, comp3, _ = hil_run(500, seconds, port + 2, tmp / f"run500b-{port}.mcap")
    beside.join()
    dist = lambda xs: {q: pct(xs, q) for q in (50, 99, 99.9)} | {"max": max(xs), "n": len(xs)}
    res["cyclictest_1k_us"], res["rtctl_1k_us"] = dist(ct1), dist(late1)
    res["cyclictest_500_us"], res["rtctl_500_us"] = dist(ct2), dist(late2)
    res["p99_ratio_1k"] = pct(late1, 99) / pct(ct1, 99)
    res["overruns_1k"] = st1["overruns"]
    res["cyclictest_1k_late_over_1ms"] = sum(v > 1000 for v in ct1)
    res["overruns_500"] = st2["overruns"]
    res["cyclictest_500_late_over_2ms"] = sum(v > 2000 for v in ct2)
    over = [(a, b) for a, b in zip(late2, comp2) if a + b > 2000]
    res["overrun_ticks_500"] = len(over)
    # what made them late: the wake-up itself (the VM did not run us) or a stall inside the tick
    res["overrun_ticks_500_late_wake"] = sum(a > 1000 for a, _ in over)
    res["overrun_ticks_500_long_tick"] = sum(b > 1000 for _, b in over)
    res["overrun_500_longest_us"] = max((a + b for a, b in over), default=0.0)
    res["beside_overruns_500"] = st3["overruns"]
    res["beside_overrun_ticks_500"] = sum(a + b > 2000 for a, b in zip(late3, comp3))
    res["beside_cyclictest_500_us"] = dist(ct3)
    res["beside_cyclictest_500_late_over_2ms"] = sum(v > 2000 for v in ct3)
    res["compute_1k_us"] = {"p50": pct(comp1, 50), "p99": pct(comp1, 99)}
    res["compute_500_us"] = {"p50": pct(comp2, 50), "p99": pct(comp2, 99)}
    res["rss_kb_start_end_1k"] = [rss1[0][1], rss1[-1][1]] if rss1 else None
    res["realtime_applied"] = st1["realtime"]
    return res


def print_session(res: dict, seconds: float) -> None:
    print(f"wake lateness, {seconds:g} s each, same session (us); rtctl run "
          + (f"sleeps to {SPIN_US} us before each deadline, then spins" if SPIN_US else "sleeps to each deadline"))
    print("| loop | wake-ups | p50 | p99 | p99.9 | max |")
    print("|---|---|---|---|---|---|")
    for name, key in (("cyclictest -m -p 80 -i 1000", "cyclictest_1k_us"), ("rtctl run, 1 kHz", "rtctl_1k_us"),
                      ("cyclictest -m -p 80 -i 2000", "cyclictest_500_us"), ("rtctl run, 500 Hz", "rtctl_500_us")):
        d = res[key]
        print(f"| {name} | {d['n']} | {d[50]:.0f} | {d[99]:.0f} | {d[99.9]:.0f} | {d['max']:.0f} |")
    print(f"p99 ratio rtctl / cyclictest at 1 kHz: {res['p99_ratio_1k']:.2f}")
    print(f"1 kHz: overruns {res['overruns_1k']}, cyclictest wake-ups later than 1 ms: {res['cyclictest_1k_late_over_1ms']}")
    print(f"500 Hz: overruns {res['overruns_500']} (deadlines skipped, in {res['overrun_ticks_500']} ticks that ended "
          f"after the next deadline), cyclictest wake-ups later than 2 ms: {res['cyclictest_500_late_over_2ms']}")
    print(f"  of those ticks {res['overrun_ticks_500_late_wake']} woke more than 1 ms late and "
          f"{res['overrun_ticks_500_long_tick']} computed for more than 1 ms (stalled inside the tick); "
          f"the longest ended {res['overrun_500_longest_us'] / 1000:.1f} ms after its deadline")
    b = res["beside_cyclictest_500_us"]
    print(f"500 Hz with cyclictest -i 2000 running beside it: overruns {res['beside_overruns_500']} "
          f"(in {res['beside_overrun_ticks_500']} ticks), cyclictest "
          f"wake-ups later than 2 ms {res['beside_cyclictest_500_late_over_2ms']} of {b['n']} "
          f"(p50 {b[50]:.0f}, p99 {b[99]:.0f}, max {b['max']:.0f} us)")
    print(f"tick compute (us): 1 kHz p50 {res['compute_1k_us']['p50']:.0f} p99 {res['compute_1k_us']['p99']:.0f}; "
          f"500 Hz p50 {res['compute_500_us']['p50']:.0f} p99 {res['compute_500_us']['p99']:.0f}")
    if res["rss_kb_start_end_1k"]:
        a, b = res["rss_kb_start_end_1k"]
        print(f"RSS of rtctl run: {a / 1024:.1f} MB at start, {b / 1024:.1f} MB after {seconds:g} s")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--reps", type=int, default=1, help="repeat the whole session (a shared VM's noise drifts)")
    ap.add_argument("--soak", type=float, default=0.0, help="also a soak of this many seconds at 500 Hz (RSS growth)")
    ap.add_argument("--spin-us", type=int, default=0, help="runtime.spin_us for rtctl run (sleep, then spin the last N us)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    global SPIN_US
    SPIN_US = args.spin_us
    tmp = Path(tempfile.mkdtemp(prefix="rtctl-bench-"))
    port = 43000 + os.getpid() % 2000
    out = {"sessions": []}
    for rep in range(args.reps):
        res = session(args.seconds, port + 3 * rep, tmp)
        out["sessions"].append(res)
        if not args.json:
            if args.reps > 1:
                print(f"== session {rep + 1} of {args.reps}")
            print_session(res, args.seconds)
    if args.soak:
        st3, _, _, rss3 = hil_run(500, args.soak, port + 3 * args.reps, tmp / "soak.mcap", sample_rss_every=5.0)
        minutes = (rss3[-1][0] - rss3[0][0]) / 60
        out["soak_rss_kb_start_end"] = [rss3[0][1], rss3[-1][1]]
        out["soak_rss_growth_kb_per_min"] = (rss3[-1][1] - rss3[0][1]) / max(minutes, 1e-9)
        out["soak_overruns"] = st3["overruns"]
        if not args.json:
            print(f"soak {args.soak:g} s at 500 Hz: RSS {out['soak_rss_kb_start_end'][0] / 1024:.1f} -> "
                  f"{out['soak_rss_kb_start_end'][1] / 1024:.1f} MB, {out['soak_rss_growth_kb_per_min']:.0f} kB/min, "
                  f"overruns {out['soak_overruns']}")
    if args.json:
        print(json.dumps(out))
    else:
        print(f"real-time settings: {out['sessions'][0]['realtime_applied']}")


if __name__ == "__main__":
    main()
