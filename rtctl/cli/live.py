"""`rtctl live [SCENARIO]`: a passive listener on the bus serving a live view to Foxglove.

It picks its bus as `rtctl run` does (the scenario's ``bus`` section, ``--interface``,
``--channel``, ``--set bus.extra.port=...``), never sends on it, and serves the Foxglove
WebSocket protocol on ``--host`` (127.0.0.1 by default) and ``--port`` (8765). In Foxglove:
Open connection -> Foxglove WebSocket -> ws://127.0.0.1:8765 (docs/live.md).

Exit codes: 0 ended by Ctrl-C or SIGTERM, 2 bad configuration or usage (foxglove-sdk not
installed, a bus that cannot be opened, a port in use), 3 an internal error.
"""
from __future__ import annotations

import os
import signal
import sys

from .common import add_dbc_argument, add_scenario_arguments, load

DEFAULT_SCENARIO = "robot"


def add_arguments(parser) -> None:
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                        help="scenario YAML or a shipped scenario's name, for the bus, the trajectory and the "
                             f"robot (default: {DEFAULT_SCENARIO})")
    add_scenario_arguments(parser, positional=False)
    parser.add_argument("--interface", help="python-can interface (overrides bus.interface)")
    parser.add_argument("--channel", help="python-can channel (overrides bus.channel)")
    add_dbc_argument(parser)
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to serve on (default 127.0.0.1: this machine only; the view has no "
                             "authentication)")
    parser.add_argument("--port", type=int, default=8765, help="WebSocket port (default 8765; 0: any free port)")
    parser.add_argument("--silence-s", type=float, default=1.0,
                        help="no valid frame for this long: the bus is reported silent (default 1 s)")
    parser.add_argument("--pose-hz", type=float, default=50.0,
                        help="publish /robot/pose, /tf and /rtctl/estimate at most this often (default 50; 0: every "
                             "estimate); the tick topics always at the bus's rate")
    parser.add_argument("--max-behind-s", type=float, default=0.5,
                        help="a view further behind the bus than this (it got too little CPU) drops the frames "
                             "queued and goes on from now, saying so on /events (default 0.5 s; 0: never)")
    parser.add_argument("--nice", type=int, default=10,
                        help="lower this process's priority by this much (default 10), so that on a shared "
                             "CPU the controller and the drives come first")


class _Stop:
    def __init__(self):
        self.stop = False
        signal.signal(signal.SIGINT, self._set)
        signal.signal(signal.SIGTERM, self._set)

    def _set(self, *_):
        self.stop = True


def run(args) -> int:
    from ..live import SdkMissing, require_sdk
    try:
        require_sdk()
    except SdkMissing as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not 0 <= args.port <= 65535:
        print(f"error: --port {args.port}: expected 0..65535", file=sys.stderr)
        return 2
    if not args.max_behind_s >= 0:
        print(f"error: --max-behind-s {args.max_behind_s}: expected 0 (never) or a positive number of seconds",
              file=sys.stderr)
        return 2
    if not args.silence_s > 0:
        print(f"error: --silence-s {args.silence_s}: expected a positive number of seconds", file=sys.stderr)
        return 2
    scenario = load(args)
    if scenario is None:
        return 2
    stop = _Stop()
    try:
        return _serve(scenario, args, stop)
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except Exception as exc:    # a bug: exit 3, with the traceback
        import traceback
        traceback.print_exc()
        print(f"error: internal: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 3


def _serve(scenario, args, stop) -> int:
    from ..can.bus import make_bus, scenario_bus_config
    from ..can.codec import DEFAULT_DBC, Codec
    from ..live import LiveServer, enlarge_receive_buffer

    ctl_cpu = scenario.runtime.cpu
    others = sorted(os.sched_getaffinity(0) - {ctl_cpu}) if ctl_cpu is not None else []
    # off the controller's own CPU (runtime.cpu) where there is another, and niced
    _step_aside(args.nice, others)
    bus_cfg = scenario_bus_config(scenario.bus, args.interface, args.channel)
    codec = Codec.from_dbc(scenario.bus.dbc or DEFAULT_DBC)
    try:
        bus = make_bus(bus_cfg)
    except Exception as exc:    # python-can's errors for an absent interface are of many kinds
        raise OSError(f"bus {bus_cfg.interface} {bus_cfg.channel}: cannot open it: {_why(exc, bus_cfg)}") from None
    enlarge_receive_buffer(bus)
    try:
        live = LiveServer(scenario, codec, host=args.host, port=args.port, silence_s=args.silence_s,
                          pose_hz=args.pose_hz, max_behind_s=args.max_behind_s)
        try:
            where = f"{bus_cfg.interface} {bus_cfg.channel}" + (f" port {bus_cfg.extra['port']}"
                                                                if "port" in bus_cfg.extra else "")
            off = f", off the controller's CPU {ctl_cpu}" if others else ""
            print(f"rtctl live: listening on {where} (never sending){off}; Foxglove WebSocket at {live.url}",
                  flush=True)
            if args.host not in ("127.0.0.1", "::1", "localhost"):
                print(f"warning: --host {args.host}: the view is open to the network, without authentication",
                      file=sys.stderr)
            live.serve(bus, should_stop=lambda: stop.stop)
        finally:
            live.stop()
    finally:
        bus.shutdown()
    return 0


def _step_aside(nice: int, cpus: list[int]) -> None:
    """``nice`` and the CPU set ``cpus`` (none: unchanged) for every thread this process has (on
    Linux both are per thread; a library may have started some, e.g. OpenBLAS at numpy's import);
    the threads started later (the server's) inherit them from the main thread."""
    tids = [int(t) for t in os.listdir("/proc/self/task")] if os.path.isdir("/proc/self/task") else [0]
    for tid in tids:
        try:
            if nice:
                os.setpriority(os.PRIO_PROCESS, tid, min(19, os.getpriority(os.PRIO_PROCESS, tid) + nice))
            if cpus:
                os.sched_setaffinity(tid, cpus)
        except (ProcessLookupError, PermissionError):   # a thread that ended meanwhile
            pass


def _why(exc: Exception, cfg) -> str:
    """python-can's error, and for the usual ones what to do instead."""
    import errno
    code = getattr(exc, "errno", None)
    if cfg.interface == "socketcan" and code == errno.EAFNOSUPPORT:
        return ("this machine has no SocketCAN (PF_CAN); on one host without it use --interface udp_multicast "
                "(the interface-local group), as rtctl run and firmware-sim do")
    if cfg.interface == "socketcan" and code == errno.ENODEV:
        return f"no CAN interface {cfg.channel!r} here (ip -details link show {cfg.channel})"
    return str(exc)
