"""`rtctl run SCENARIO`: the controller as a CAN node, at its fixed rate or one tick per Sync.

Every run leaves an MCAP flight record (``--log``, default ``rtctl-run-<time>.mcap``).
SIGINT/SIGTERM: safe stop, log flushed, exit 0. SIGUSR1: re-arm after a fault stop.
Exit codes: 0 clean, 1 ended in a fault, 2 bad configuration, 3 an internal error (an
exception: the traceback on stderr). deploy/rtctl.service restarts on 3 and on a crash by
signal, not on 1 (a fault stop is deliberate) or 2 (a restart would not fix the file).
"""
from __future__ import annotations

import json
import signal
import sys
import time
from dataclasses import replace

from .common import add_dbc_argument, add_scenario_arguments, load


def add_arguments(parser) -> None:
    add_scenario_arguments(parser)
    parser.add_argument("--interface", help="python-can interface (overrides bus.interface)")
    parser.add_argument("--channel", help="python-can channel (overrides bus.channel)")
    add_dbc_argument(parser)
    parser.add_argument("--sync", action="store_true", help="lock-step: one tick per Sync frame")
    parser.add_argument("--duration", type=float, help="stop after this many seconds (default: run until a signal)")
    parser.add_argument("--exit-on-stop", action="store_true", help="exit once a fault has stopped the robot")
    parser.add_argument("--log", help="flight record path (MCAP)")
    parser.add_argument("--no-log", action="store_true", help="do not write a flight record")
    parser.add_argument("--priority", type=int, help="SCHED_FIFO priority (runtime.sched_priority)")
    parser.add_argument("--cpu", type=int, help="CPU affinity (runtime.cpu)")
    parser.add_argument("--mlockall", action="store_true", default=None, help="lock memory (runtime.mlockall)")
    parser.add_argument("--dma-latency", action="store_true", default=None, help="hold /dev/cpu_dma_latency at 0")
    parser.add_argument("--json", action="store_true", help="print the final statistics as one JSON object")


class Signals:
    def __init__(self):
        self.stop = False
        self.rearm = False
        signal.signal(signal.SIGINT, self._stop)
        signal.signal(signal.SIGTERM, self._stop)
        signal.signal(signal.SIGUSR1, self._rearm)

    def _stop(self, *_):
        self.stop = True

    def _rearm(self, *_):
        self.rearm = True

    def take_rearm(self) -> bool:
        r, self.rearm = self.rearm, False
        return r


def run_node(scenario, *, sync=False, duration=None, log_path=None, exit_on_stop=False, signals=None,
             interface=None, channel=None):
    """Plain function behind the command; returns the statistics dict."""
    from ..can.bus import EchoFilter, UDP_MULTICAST, make_bus, scenario_bus_config
    from ..can.codec import DEFAULT_DBC, Codec
    from ..flightlog import run_attachments, run_metadata
    from ..loop import (RealtimeSettings, fifo_priority, lockstep_throttle_warning, poll_budget_s, rt_throttle,
                        run_fixed_rate, run_lockstep, warn)
    from ..node import ControllerNode
    from ..recorder import REALTIME_CHUNK, Recorder

    bus_cfg = scenario_bus_config(scenario.bus, interface, channel)
    codec = Codec.from_dbc(scenario.bus.dbc or DEFAULT_DBC)
    bus = make_bus(bus_cfg)
    rec = Recorder(log_path, metadata=run_metadata(scenario, "run", mode="sync" if sync else "fixed-rate"),
                   attachments=run_attachments(scenario), chunk_size=REALTIME_CHUNK,
                   inline=sync) if log_path else None    # lock-step writes it while it waits
    udp = bus_cfg.interface == UDP_MULTICAST
    # udp_multicast: a non-blocking send (python-can polls the socket first for any timeout > 0,
    # a second syscall per frame; a local datagram socket does not fill up); elsewhere wait up
    # to 0.5 ms for the transmit queue (txqueuelen) before calling it a bus error
    node = ControllerNode(scenario, codec, bus, echo_filter=EchoFilter(bus=bus) if udp else None,
                          recorder=rec, sync=sync, send_timeout_s=0.0 if udp else 0.0005)
    rt = RealtimeSettings(scenario.runtime)
    signals = signals or Signals()
    try:
        if sync:
            poll_s = poll_budget_s(scenario.runtime.lockstep_spin_us)
            throttled = lockstep_throttle_warning(fifo_priority(), poll_s, rt_throttle())
            if throttled:
                warn(throttled)
            loop_stats = run_lockstep(node, bus, scenario.controller.period, should_stop=lambda: signals.stop,
                                      exit_on_stop=exit_on_stop, poll_s=poll_s, writer=rec)
        else:
            loop_stats = run_fixed_rate(node, bus, scenario.controller.period, duration, scenario.runtime.spin_us,
                                        should_stop=lambda: signals.stop, exit_on_stop=exit_on_stop,
                                        should_rearm=signals.take_rearm,
                                        writer=rec,
                                        rx_in_slack=scenario.runtime.rx_in_slack)
    finally:
        rt.close()
        if rec is not None:
            rec.set_stats(overruns=node.overruns, rejected={k: v for k, v in node.validator.rejects.items() if v})
            rec.close()
        bus.shutdown()
    stats = node.stats()
    stats.update(loop_stats)
    stats["realtime"] = {"applied": rt.applied, "refused": rt.refused}
    stats["log"] = log_path
    stats["stop_requested"] = signals.stop
    if rec is not None:
        stats["log_dropped"] = rec.dropped
    return stats


def run(args) -> int:
    scenario = load(args)
    if scenario is None:
        return 2
    rt = scenario.runtime
    rt = replace(rt, **{k: v for k, v in (("sched_priority", args.priority), ("cpu", args.cpu),
                                          ("mlockall", args.mlockall), ("dma_latency", args.dma_latency)) if v is not None})
    scenario = replace(scenario, runtime=rt)
    log_path = None if args.no_log else (args.log or time.strftime("rtctl-run-%Y%m%d-%H%M%S.mcap"))
    try:
        stats = run_node(scenario, sync=args.sync, duration=args.duration, log_path=log_path, exit_on_stop=args.exit_on_stop,
                         interface=args.interface, channel=args.channel)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:   # a bug: exit 3, not Python's 1 (which is the fault stop's code)
        import traceback
        traceback.print_exc()
        print(f"error: internal: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 3
    if args.json:
        print(json.dumps(stats))
    else:
        for k, v in stats.items():
            print(f"{k:<14} {v}")
    return 1 if stats["fault"] != "NONE" else 0
