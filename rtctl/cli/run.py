"""`rtctl run SCENARIO`: the controller as a CAN node, at its fixed rate or one tick per Sync.

Every run leaves an MCAP flight record (``--log``, default ``rtctl-run-<time>.mcap``). A log
that cannot be written never stops the robot: unusable at start (no such directory, no
permission, disk full), the controller runs with logging off; a write that fails later (disk
full) is a warning on stderr at that moment and control goes on; either way the summary says
so (``log_error``) and the exit code is 4.
SIGINT/SIGTERM: safe stop, log flushed, exit 0. SIGUSR1: re-arm after a fault stop.
Exit codes: 0 clean, 1 ended in a fault, 2 bad configuration, 3 an internal error (an
exception: the traceback on stderr), 4 ran without a fault but its flight record is incomplete
or absent. deploy/rtctl.service restarts on 3 and on a crash by signal, not on 1 (a fault stop
is deliberate) or 2 (a restart would not fix the file). (EXIT_CODES below: the --help epilog.)
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from dataclasses import replace

from .common import add_dbc_argument, add_scenario_arguments, load

#: ``rtctl run``'s exit codes (its --help epilog; docs/on-the-robot.md)
EXIT_CODES = ("Exit codes: 0 the run ended cleanly (duration, end, SIGINT/SIGTERM); 1 it ended in a fault stop "
              "(whatever became of its record); "
              "2 bad configuration or usage (nothing ran: a scenario, bus or DBC error, a bus that will not open); "
              "3 an internal error (the traceback on stderr); 4 it ran without a fault but its flight record is "
              "incomplete or absent (a write failed, e.g. disk full, or the log was unusable at start and it ran "
              "with logging off); 130 Ctrl-C during start-up, before the loop (in the loop SIGINT is the safe stop: 0); "
              "141 stdout closed before the statistics were written. deploy/rtctl.service restarts on 3 and on a "
              "crash by signal, not on 1 (a fault stop is deliberate) or 2 (a restart would not fix the file).")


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
    parser.epilog = EXIT_CODES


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
    from ..can.bus import EchoFilter, UDP_MULTICAST, make_bus, scenario_bus_config, stray_datagrams
    from ..can.codec import DEFAULT_DBC, Codec
    from ..flightlog import run_attachments, run_metadata
    from ..loop import (RealtimeSettings, fifo_priority, lockstep_throttle_warning, poll_budget_s, rt_throttle,
                        run_fixed_rate, run_lockstep, warn)
    from ..node import ControllerNode
    from ..recorder import REALTIME_CHUNK, Recorder

    bus_cfg = scenario_bus_config(scenario.bus, interface, channel)
    codec = Codec.from_dbc(scenario.bus.dbc or DEFAULT_DBC)
    bus = make_bus(bus_cfg)
    log_error = None
    rec = None
    if log_path:
        existed = os.path.lexists(log_path)
        try:
            rec = Recorder(log_path, metadata=run_metadata(scenario, "run", mode="sync" if sync else "fixed-rate"),
                           attachments=run_attachments(scenario), chunk_size=REALTIME_CHUNK,
                           inline=sync)    # lock-step writes it while it waits
        except OSError as exc:  # the robot runs without its record rather than not at all
            log_error = f"{log_path}: cannot write ({exc.strerror or exc}); running with logging off"
            if not existed and os.path.isfile(log_path):
                try:                # the header we began, not a log: nothing would read it
                    os.unlink(log_path)
                except OSError:
                    pass
            print(f"warning: flight record {log_error}", file=sys.stderr, flush=True)
        else:
            rec.on_chunk_failed = _warn_once(log_path)
    udp = bus_cfg.interface == UDP_MULTICAST
    # udp_multicast: a non-blocking send (python-can polls the socket first for any timeout > 0,
    # a second syscall per frame; a local datagram socket does not fill up); elsewhere wait up
    # to 0.5 ms for the transmit queue (txqueuelen) before calling it a bus error
    # fixed rate: Ticks from the wall clock, so that the drives take a restarted controller's
    # sets as newer than its predecessor's at once; lock-step: the simulator's Sync ticks
    tick_base = 0 if sync else int(time.time() * scenario.controller.rate_hz)
    node = ControllerNode(scenario, codec, bus, echo_filter=EchoFilter(bus=bus) if udp else None,
                          recorder=rec, sync=sync, send_timeout_s=0.0 if udp else 0.0005,
                          tick_base=tick_base, duration_s=duration)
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
            # the node ends a --duration run with a hold at its end; the loop's own limit is a backstop
            loop_stats = run_fixed_rate(node, bus, scenario.controller.period, duration and duration + 10.0,
                                        scenario.runtime.spin_us,
                                        should_stop=lambda: signals.stop, exit_on_stop=exit_on_stop,
                                        should_rearm=signals.take_rearm,
                                        writer=rec,
                                        rx_in_slack=scenario.runtime.rx_in_slack)
    finally:
        rt.close()
        if rec is not None:
            rec.set_stats(overruns=node.overruns, rejected={k: v for k, v in node.validator.rejects.items() if v})
            try:
                rec.close()
            except OSError as exc:      # its end (summary, index) could not be written: disk full
                rec.write_errors += 1
                rec.last_error = f"{type(exc).__name__}: {exc}"
        bus.shutdown()
    stats = node.stats()
    stats.update(loop_stats)
    stats["realtime"] = {"applied": rt.applied, "refused": rt.refused}
    stats["stray_datagrams"] = stray_datagrams(bus)
    stats["log"] = log_path if rec is not None else None
    stats["stop_requested"] = signals.stop
    if rec is not None:
        stats["log_dropped"] = rec.dropped
        stats["log_write_errors"] = rec.write_errors
        if rec.write_errors:
            log_error = f"{log_path}: incomplete: {rec.write_errors} write(s) failed, the last: {rec.last_error}"
    stats["log_error"] = log_error
    return stats


def _warn_once(log_path):
    """The recorder's on_chunk_failed: the first failed write is a warning on stderr at once (from
    the writer, not the tick); the summary counts them all."""
    said = []

    def warn(error: str) -> None:
        if not said:
            said.append(error)
            print(f"warning: flight record {log_path}: write failed ({error}); control goes on, the record "
                  f"is incomplete (the summary and exit code 4 will say so)", file=sys.stderr, flush=True)
    return warn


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
    except (ValueError, OSError) as exc:   # BusConfigError and BusOpenError are ValueErrors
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
    if args.sync and not stats.get("sync_ticks"):
        print("error: no simulator: not one Sync frame arrived (start firmware-sim --mode lockstep on the same bus)",
              file=sys.stderr)
        return 1
    if stats["fault"] != "NONE":
        return 1
    return 4 if stats["log_error"] else 0
