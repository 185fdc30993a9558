"""What one CAN frame costs in python-can, per transport, measured in the same run.

For each transport available here (``virtual`` always; ``udp_multicast`` on an interface-local
ff11: group with hop_limit 0; ``socketcan`` on vcan0 where it exists, e.g. inside
tools/vcan_qemu.sh), two buses A and B on one channel: the time of ``A.send`` and of the
``B.recv(0)`` that returns the frame, and on udp_multicast also A's ``recv`` of its own echo (a
cost SocketCAN does not have: it does not loop our frames back unless asked; rtctl's nodes have
the kernel drop them, ``rtctl.can.bus.EchoFilter``, so this is the cost that saves). Prints
p50/p99 per call and the ratio of each transport's send + recv to udp_multicast's, and the cost
of one tick of ``rtctl run`` in frames (5 sent, 4 estimate frames received), and on udp_multicast
the same with the 5 echoes taken in Python, as before the kernel dropped them.

    .venv/bin/python tools/bench_transport.py [--frames 20000] [--json]
    tools/vcan_qemu.sh .venv/bin/python tools/bench_transport.py    # adds socketcan on vcan0
"""
from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import can

GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6174"


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(q / 100 * len(xs)))] if xs else float("nan")


def open_pair(transport: str):
    if transport == "virtual":
        kw = dict(interface="virtual", channel=f"bench-transport-{os.getpid()}")
    elif transport == "udp_multicast":
        kw = dict(interface="udp_multicast", channel=GROUP, port=44000 + os.getpid() % 1000, hop_limit=0)
    else:
        kw = dict(interface="socketcan", channel="vcan0")
    return can.Bus(ignore_config=True, **kw), can.Bus(ignore_config=True, **kw)


def measure(transport: str, frames: int) -> dict:
    a, b = open_pair(transport)
    clock = time.perf_counter_ns
    send, recv, echo = [], [], []
    msg = can.Message(arbitration_id=0x101, data=bytes(range(8)), is_extended_id=False)
    try:
        for i in range(frames):
            t0 = clock()
            a.send(msg)
            t1 = clock()
            got = None
            while got is None:          # the frame is on its way: the first recv may be early
                t2 = clock()
                got = b.recv(0.0)
                t3 = clock()
            send.append(t1 - t0)
            recv.append(t3 - t2)
            if transport == "udp_multicast":
                t4 = clock()
                own = a.recv(0.0)
                t5 = clock()
                if own is not None:
                    echo.append(t5 - t4)
            if i % 1000 == 999:
                time.sleep(0.001)       # let the other core's work run; not a timing device
    finally:
        a.shutdown()
        b.shutdown()
    us = lambda xs: {"p50": pct(xs, 50) / 1e3, "p99": pct(xs, 99) / 1e3}
    out = {"send_us": us(send), "recv_us": us(recv)}
    if echo:
        out["own_echo_recv_us"] = us(echo)
    # one tick of rtctl run: 5 frames sent, 4 estimate frames received (the echoes are dropped
    # in the kernel); and on udp the same with its 5 own echoes received in Python
    out["tick_transport_p50_us"] = 5 * out["send_us"]["p50"] + 4 * out["recv_us"]["p50"]
    if echo:
        out["tick_with_echoes_p50_us"] = out["tick_transport_p50_us"] + 5 * out["own_echo_recv_us"]["p50"]
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    transports = ["virtual", "udp_multicast"]
    if Path("/sys/class/net/vcan0").exists():
        transports.append("socketcan")
    res = {t: measure(t, args.frames) for t in transports}
    base = res["udp_multicast"]["send_us"]["p50"] + res["udp_multicast"]["recv_us"]["p50"]
    base_tick = res["udp_multicast"]["tick_transport_p50_us"]
    for r in res.values():
        r["send_recv_ratio_to_udp"] = (r["send_us"]["p50"] + r["recv_us"]["p50"]) / base
        r["tick_ratio_to_udp"] = r["tick_transport_p50_us"] / base_tick
    if args.json:
        print(json.dumps(res))
        return
    print(f"python-can {can.__version__}, {args.frames} frames per transport, same run (us per call)")
    print("| transport | send p50 | send p99 | recv p50 | recv p99 | own echo p50 | send+recv vs udp | one tick's frames, p50 "
          "(with the echoes) | tick vs udp |")
    print("|---|---|---|---|---|---|---|---|---|")
    for t, r in res.items():
        e = r.get("own_echo_recv_us")
        echo = f"{e['p50']:.1f}" if e else "-"
        with_echoes = f" ({r['tick_with_echoes_p50_us']:.0f})" if "tick_with_echoes_p50_us" in r else ""
        print(f"| {t} | {r['send_us']['p50']:.1f} | {r['send_us']['p99']:.1f} | {r['recv_us']['p50']:.1f} | "
              f"{r['recv_us']['p99']:.1f} | {echo} | {r['send_recv_ratio_to_udp']:.2f} | "
              f"{r['tick_transport_p50_us']:.0f}{with_echoes} | {r['tick_ratio_to_udp']:.2f} |")


if __name__ == "__main__":
    main()
