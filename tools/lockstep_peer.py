"""The floor of a lock-step controller on python-can: the peer `tools/bench_hil.py` measures
`rtctl run --sync` against, in the same run, beside the same `firmware-sim --mode lockstep`.

It does what the controller's lock-step loop does on the bus and nothing else: the same bus
(`can.Bus` from the scenario's config, the kernel drop of its own datagrams), the same polling
receive (`rtctl.loop.recv_polling`, `runtime.lockstep_spin_us`), the same scheduling
(`--priority`), and on each Sync it sends the five frames of a tick (TorqueCmd1-4 at zero
torque and CtrlStatus, from our compiled encoder, `Transmitter.tick_frames`). No validation,
no estimate assembly, no control law, no records, no collection during the run. It times what
`rtctl run` times: from the arrival of the last estimate frame taken before the Sync (the
kernel's receive timestamp) and from taking it, to the last frame sent.

Run: .venv/bin/python tools/lockstep_peer.py paper --set bus.extra.port=45123 ... (bench_hil
starts it); prints one JSON line: ticks and the two round trips (p50, p99, max in us).
"""
from __future__ import annotations

import argparse
import array
import gc
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rtctl.can.bus import EchoFilter, make_bus, scenario_bus_config, tick_messages  # noqa: E402
from rtctl.can.codec import ESTIMATE_MESSAGES, Codec, ControllerState, Transmitter  # noqa: E402
from rtctl.cli.common import scenario_path  # noqa: E402
from firmware_sim.config import load_scenario  # noqa: E402
from rtctl.loop import RealtimeSettings, percentiles, poll_budget_s, recv_polling  # noqa: E402


def run(scenario, timeout_s: float = 2.0, start_timeout_s: float = 60.0) -> dict:
    codec = Codec.from_dbc()
    tx = Transmitter(codec)
    bus = make_bus(scenario_bus_config(scenario.bus))
    mark = EchoFilter(bus=bus).mark
    msgs = tick_messages(codec, tx.tick_ids, mark)
    est_ids = frozenset(codec.frame_id(n) for n in ESTIMATE_MESSAGES)
    sync_id = codec.frame_id("Sync")
    decode_sync = codec.spec("Sync").decoder
    poll_s = poll_budget_s(scenario.runtime.lockstep_spin_us)
    zero, running = (0.0, 0.0, 0.0, 0.0), int(ControllerState.RUNNING)   # the simulator only reads the state
    from_arrival = array.array("d", bytes(8 * 200_000))
    taken = array.array("d", bytes(8 * 200_000))
    n = ticks = 0
    last_k = -1
    t_est = t_est_arrival = None
    clock, wall, send, recv = time.perf_counter_ns, time.time, bus.send, bus.recv
    wait = start_timeout_s
    gc.freeze()
    gc.disable()
    try:
        while True:
            msg = recv_polling(recv, wait, poll_s)
            if msg is None:
                break
            t_rx = clock()
            fid = msg.arbitration_id
            if fid in est_ids:
                t_est, t_est_arrival = t_rx, msg.timestamp
                continue
            if fid != sync_id:
                continue
            k = decode_sync(bytes(msg.data))[2][0]   # (name, counter, (tick, period))
            if k <= last_k:
                continue                        # a repeated Sync 0 of the start-up
            last_k, wait = k, timeout_s
            for cid, data in tx.tick_frames(k, zero, running):
                m = msgs[cid]
                m.data = data
                send(m, timeout=0.0005)
            t1, w1 = clock(), wall()
            if t_est is not None and n < len(taken):
                taken[n] = (t1 - t_est) / 1000.0
                from_arrival[n] = (w1 - t_est_arrival) * 1e6
                n += 1
            t_est = None
            ticks += 1
    finally:
        gc.enable()
        bus.shutdown()
    return {"ticks": ticks, "round_trip_us": percentiles(taken[:n]),
            "arrival_to_send_us": percentiles(from_arrival[:n]), "poll_us": poll_s * 1e6}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority (0: normal scheduling)")
    args = ap.parse_args(argv)
    sets = list(args.set) + ([f"runtime.sched_priority={args.priority}"] if args.priority else [])
    scenario = load_scenario(scenario_path(args.scenario), sets)
    rt = RealtimeSettings(scenario.runtime)
    try:
        out = run(scenario)
    finally:
        rt.close()
    out["realtime"] = {"applied": rt.applied, "refused": rt.refused}
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
