"""`firmware-sim SCENARIO`: the robot (drives, estimator, plant) as a CAN node.

    firmware-sim paper --mode lockstep --interface udp_multicast \\
        --channel ff11:7079:7468:6f6e:6465:6d6f:6d63:6173 --set bus.extra.port=43113 --json

The bus is the scenario's ``bus`` section; ``--interface``/``--channel`` override it
(udp_multicast without a channel uses the host-local group). A datagram on the udp_multicast
port that is no CAN frame is counted (``stray_datagrams``) and dropped (rtctl.can.bus.make_bus).
The summary goes to stdout (one JSON object with ``--json``), diagnostics to stderr.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")   # before numpy loads; see rtctl/cli/main.py

from rtctl.cli.common import (add_dbc_argument, add_scenario_arguments, dbc_overrides, output_file_error,  # noqa: E402
                              print_summary, scenario_path, unwritable)
from rtctl.cli.main import quiet_exits  # noqa: E402

EXIT = {"complete": 0, "signal": 0, "controller_stopped": 0, "lockstep_timeout": 1, "start_timeout": 1}
EXIT_CODES = ("Exit codes: 0 the run ended (complete, SIGINT/SIGTERM, or the controller stopped and went quiet); "
              "1 no controller answered, or its lock-step answers stopped; 2 bad configuration or usage (a scenario, "
              "bus or DBC error, a bus that will not open, a --log that cannot be written: nothing ran); 130 Ctrl-C "
              "during start-up (in the run SIGINT ends it: 0); 141 stdout closed before the summary was written "
              "(a pipe's reader went away).")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="firmware-sim", description="Simulated ATRV-2 drives and estimator on CAN",
                                epilog=EXIT_CODES)
    add_scenario_arguments(p)
    p.add_argument("--interface", help="python-can interface (overrides bus.interface)")
    p.add_argument("--channel", help="bus channel (overrides bus.channel)")
    add_dbc_argument(p)
    p.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep",
                   help="lockstep: Sync per tick, wait for the controller (default); realtime: fixed rate")
    p.add_argument("--log", metavar="TRUTH.mcap", help="MCAP record: truth, CAN rx/tx/rejected, events")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    p.add_argument("--start-timeout", type=float, default=30.0, metavar="S",
                   help="give up when no controller answers within S seconds (default 30)")
    return p


def _warn_once(log: str):
    """The recorder's on_chunk_failed: the first failed write, said at that moment (the summary's
    log_write_errors counts them all)."""
    said = []

    def warn(error: str) -> None:
        if not said:
            said.append(error)
            print(f"firmware-sim: warning: --log {log}: write failed ({error}); the run goes on, the record is "
                  "incomplete", file=sys.stderr, flush=True)
    return warn


def main(argv: list[str] | None = None) -> int:
    return quiet_exits(lambda: _main(argv))


def _main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from rtctl.can.bus import BusConfigError, BusOpenError, scenario_bus_config, stray_datagrams
    from rtctl.can.codec import DEFAULT_DBC, Codec
    from rtctl.configio import ConfigError
    from rtctl.loop import poll_budget_s
    from rtctl.transport import open_transport

    from .config import load_scenario
    from .node import FirmwareNode, run_lockstep, run_realtime

    def fail(msg: str) -> int:
        print(f"firmware-sim: error: {msg}", file=sys.stderr)
        return 2

    try:
        scenario = load_scenario(scenario_path(args.scenario), [*args.overrides, *dbc_overrides(args)])
        cfg = scenario_bus_config(scenario.bus, args.interface, args.channel)
    except (ConfigError, BusConfigError) as exc:
        return fail(str(exc))
    if args.log and output_file_error(args.log):
        return fail(output_file_error(args.log))
    for w in scenario.warnings:
        print(f"firmware-sim: warning: {w}", file=sys.stderr)
    try:
        codec = Codec.from_dbc(scenario.bus.dbc or DEFAULT_DBC)
    except (OSError, ValueError) as exc:   # cantools' parse errors are ValueErrors too
        return fail(f"bus.dbc: {scenario.bus.dbc or DEFAULT_DBC}: {exc}")
    try:
        can_node = open_transport(cfg, codec)
    except BusOpenError as exc:  # one line: the bus, why, what instead
        return fail(str(exc))
    stopping = []
    handler = lambda signum, frame: stopping.append(signum)  # noqa: E731
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    rec = None
    try:
        try:
            node = FirmwareNode(scenario, can_node, mode=args.mode)
        except ValueError as exc:
            return fail(str(exc))
        if args.log:
            from rtctl.flightlog import run_attachments, run_metadata
            from rtctl.recorder import Recorder
            existed = os.path.lexists(args.log)
            try:
                rec = Recorder(args.log, metadata=run_metadata(scenario, "firmware-sim", mode=args.mode),
                               attachments=run_attachments(scenario, node.terrain.base), threaded=True,
                               inline=args.mode == "lockstep")   # lock-step writes while it waits
            except OSError as exc:      # e.g. disk full: before the run, so nothing ran
                return fail(unwritable(args.log, exc, existed))
            rec.on_chunk_failed = _warn_once(args.log)
            node.set_recorder(rec, time.monotonic() if args.mode == "realtime" else 0.0)
        stop = lambda: bool(stopping)  # noqa: E731
        t_wall = time.monotonic()
        if args.mode == "lockstep":
            ended = run_lockstep(node, stop=stop, start_timeout=args.start_timeout,
                                 poll_s=poll_budget_s(scenario.firmware.lockstep_spin_us))
        else:
            ended = run_realtime(node, stop=stop, start_timeout=args.start_timeout)
        wall = time.monotonic() - t_wall
        summary = node.summary(ended)
        summary.update(wall_s=round(wall, 3), ticks_per_s=round(node.ticks / wall, 1) if wall > 0 else None)
        node.log(node.now, "INFO", f"end of run ({ended}): {node.ticks} ticks")
    finally:
        if rec is not None:
            try:
                rec.close()
            except OSError as exc:      # its end could not be written (disk full): the summary still comes
                rec.write_errors += 1
                rec.last_error = f"{type(exc).__name__}: {exc}"
        can_node.shutdown()
        for s, h in old.items():
            signal.signal(s, h)
    summary.update(stray_datagrams=stray_datagrams(can_node.bus))
    if rec is not None:
        summary.update(log_dropped=rec.dropped, log_queue_peak=rec.queue_peak, log_write_errors=rec.write_errors,
                       log_error=rec.last_error)
    if ended in ("lockstep_timeout", "start_timeout"):
        print(f"firmware-sim: {'no controller answered' if ended == 'start_timeout' else 'the controller stopped answering'}"
              f" ({ended}) after {node.ticks} ticks", file=sys.stderr)
    summary.update(scenario.models())     # the controller's model and the robot simulated
    print_summary(summary, args.json)
    return EXIT[ended]


if __name__ == "__main__":
    sys.exit(main())
