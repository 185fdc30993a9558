"""Where a tick of `rtctl run` spends its time: our code against python-can's transport.

Runs the controller in this process (the same ``run_node`` as ``rtctl run``, 1 kHz, SCHED_FIFO
80, mlockall and cpu_dma_latency when allowed) against ``firmware-sim --mode realtime`` over
udp_multicast on an interface-local ff11: group, and times every python-can ``send``/``recv``
call made by the loop's thread inside a tick (the receiver thread's calls between ticks are not
in a tick and not counted). Per tick: compute (what the flight record's ``compute_s`` holds),
the transport's share of it, and the rest: our code (the state machine, the law, the codec);
and the flight-record hand-off the loop makes right after the tick (``ControllerNode.record``:
the tick record and the sent frames, one ``put_group``), with its peer timed the same way at
the same point of the same ticks: one ``deque.append`` of a tuple built beforehand, the least
any hand-off can cost here. Prints p50/p90/p99 of each.

    sudo .venv/bin/python tools/bench_tick.py [--seconds 20] [--json]
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import can  # noqa: E402

from firmware_sim.config import load_scenario  # noqa: E402

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6175"
BIN = Path(sys.executable).parent


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q / 100 * len(xs)))] if xs else float("nan")


class TransportTimer:
    """Wraps BusABC.send/recv (class level, so the bus the node opens is covered) and adds the
    time of the calls made by one thread to ``acc`` (ns)."""

    def __init__(self, thread_id: int):
        self.thread_id = thread_id
        self.acc = 0
        clock, me = time.perf_counter_ns, self
        orig_send, orig_recv = can.BusABC.send, can.BusABC.recv
        self._orig = (orig_send, orig_recv)

        def send(bus, msg, timeout=None):
            if threading.get_ident() != me.thread_id:
                return type(bus)._timer_send(bus, msg, timeout)
            t0 = clock()
            try:
                return type(bus)._timer_send(bus, msg, timeout)
            finally:
                me.acc += clock() - t0

        def recv(bus, timeout=None):
            if threading.get_ident() != me.thread_id:
                return orig_recv(bus, timeout)
            t0 = clock()
            try:
                return orig_recv(bus, timeout)
            finally:
                me.acc += clock() - t0

        self.send, self.recv = send, recv

    def install(self, bus_cls) -> None:
        bus_cls._timer_send = bus_cls.send    # the transport's own send (BusABC's is abstract)
        bus_cls.send = self.send
        can.BusABC.recv = self.recv


def transport_floor(seconds: float, port: int) -> dict:
    """The peer: a loop paced like ours (SCHED_FIFO 80 when allowed, clock_nanosleep to absolute
    1 kHz deadlines, the collector off) that does nothing but the tick's five python-can sends
    (prebuilt Messages) on the same kind of bus. What no tick that sends its frames through
    python-can can beat on this machine."""
    import gc

    from rtctl.loop import sleep_until
    bus = can.Bus(interface="udp_multicast", channel=GROUP, port=port, hop_limit=0, ignore_config=True)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(80))
    except OSError:
        pass
    msgs = [can.Message(arbitration_id=0x20 + i, data=bytes(8), is_extended_id=False) for i in range(5)]
    clock, out = time.perf_counter_ns, []
    gc.collect()
    gc.disable()
    try:
        t0 = time.monotonic_ns()
        for k in range(int(seconds * 1000)):
            sleep_until(t0 + k * 1_000_000)
            a = clock()
            for m in msgs:
                bus.send(m, timeout=0.0)
            out.append(clock() - a)
            while bus.recv(0.0) is not None:    # the echoes, outside the timed part
                pass
    finally:
        gc.enable()
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        bus.shutdown()
    return {q: pct(out[1000:], q) / 1e3 for q in (50, 90, 99)}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="extra scenario overrides for the controller (e.g. runtime.spin_us=50)")
    args = ap.parse_args(argv)
    import can.interfaces.udp_multicast as udp
    import rtctl.node as node_mod
    from rtctl.cli.run import run_node

    timer = TransportTimer(threading.get_ident())
    timer.install(udp.UdpMulticastBus)
    compute, transport, handoff, append = [], [], [], []
    orig_record = node_mod.ControllerNode.record
    clock = time.perf_counter_ns
    peer_q, peer_rec = collections.deque(maxlen=64), (0, 0.0, "RUNNING", None, 0.0)

    def record(node, now, lateness, compute_s):
        if lateness is not None:        # a fixed-rate tick: the loop hands its compute time
            compute.append(compute_s * 1e9)
            transport.append(timer.acc)
        t0 = clock()                    # the peer: the least any hand-off can be, at the same point
        peer_q.append(peer_rec)
        t1 = clock()
        orig_record(node, now, lateness, compute_s)
        if lateness is not None:
            handoff.append(clock() - t1)
            append.append(t1 - t0)
        timer.acc = 0                   # the next tick starts counting from here
    node_mod.ControllerNode.record = record

    port = 45000 + os.getpid() % 1000
    sets = ["controller.rate_hz=1000", "bus.interface=udp_multicast", f"bus.channel={GROUP}",
            f"bus.extra.port={port}", f"duration_s={args.seconds + 15}", "settle_s=10"]
    sim = subprocess.Popen([str(BIN / "firmware-sim"), "circle", "--mode", "realtime", "--json",
                            *sum((["--set", s] for s in sets), [])],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        # the peer first, on the same bus while firmware-sim publishes (it waits for Enable=1):
        # the same background load as the controller's run
        time.sleep(1.0)
        floor = transport_floor(min(args.seconds, 10.0), port)
        sc = load_scenario(ROOT / "config/scenarios/circle.yaml",
                           sets + ["runtime.sched_priority=80", "runtime.mlockall=true", "runtime.dma_latency=true", *args.set])
        with tempfile.TemporaryDirectory() as tmp:
            stats = run_node(sc, duration=args.seconds, log_path=str(Path(tmp) / "tick.mcap"))
    finally:
        sim.terminate()
        sim.wait(30)
    skip = 1000                         # the first second: start-up
    compute, transport, handoff, append = compute[skip:], transport[skip:], handoff[skip:], append[skip:]
    ours = [c - t for c, t in zip(compute, transport)]
    row = lambda xs: {q: pct(xs, q) / 1e3 for q in (50, 90, 99)}
    res = {"ticks": len(compute), "state": stats["state"], "fault": stats["fault"], "overruns": stats["overruns"],
           "realtime": stats["realtime"], "compute_us": row(compute), "transport_us": row(transport),
           "ours_us": row(ours), "log_handoff_us": row(handoff), "peer_append_us": row(append), "rx_frames_in_slack": stats.get("rx_frames_in_slack"),
           "floor_5_sends_us": floor}
    if args.json:
        print(json.dumps(res))
        return
    print(f"rtctl run at 1 kHz on udp_multicast, {len(compute)} ticks, state {stats['state']}, "
          f"overruns {stats['overruns']}, frames received between ticks: {stats.get('rx_frames_in_slack')}")
    if stats["state"] != "RUNNING":     # a safe stop mid-run: the law no longer ran in every tick
        print(f"WARNING: the controller stopped during the run (fault {stats['fault']}): the figures mix "
              "ticks with and without the law; run again")
    print("| per tick (us) | p50 | p90 | p99 |")
    print("|---|---|---|---|")
    for name, key in (("compute (as logged)", "compute_us"), ("python-can send/recv in the tick", "transport_us"),
                      ("our code (compute - transport)", "ours_us"),
                      ("flight-record hand-off after the tick (ControllerNode.record)", "log_handoff_us"),
                      ("peer, same ticks: one deque.append of a built tuple, just before it", "peer_append_us")):
        r = res[key]
        print(f"| {name} | {r[50]:.0f} | {r[90]:.0f} | {r[99]:.0f} |")
    f = res["floor_5_sends_us"]
    print(f"| peer, same session: a paced loop doing only the 5 sends | {f[50]:.0f} | {f[90]:.0f} | {f[99]:.0f} |")
    c = res["compute_us"]
    print(f"compute / peer: p50 {c[50] / f[50]:.2f}x, p99 {c[99] / f[99]:.2f}x")
    h, a = res["log_handoff_us"], res["peer_append_us"]
    print(f"hand-off - peer append: p50 {h[50] - a[50]:.1f} us, p99 {h[99] - a[99]:.1f} us")
    print(f"real-time settings: {stats['realtime']}")


if __name__ == "__main__":
    main()
