"""`rtctl op COMMAND`: the operator's console. Sends an OperatorCmd frame (ARM, START, HOLD,
RESUME, ABORT, RESET) to the controller on the scenario's bus and repeats it until the
controller's CtrlStatus shows its effect; `status` only listens. Prints the controller's state.

Exit codes: 0 the controller is in the state the command leads to; 1 it did not get there
within --timeout (or no controller is on the bus); 2 bad configuration or usage.
"""
from __future__ import annotations

import json
import sys
import time

from .common import add_dbc_argument, dbc_overrides

HELP = "Send an operator command (arm, start, hold, resume, abort, reset) or read the controller's status."
COMMANDS = ("arm", "start", "hold", "resume", "abort", "reset", "status")
# what each command leads to (a safe stop passes FAULT on its way to STOPPED)
TARGETS = {"arm": {"ARMED"}, "start": {"RUNNING"}, "hold": {"HOLDING"}, "resume": {"RUNNING"},
           "abort": {"FAULT", "STOPPED"}, "reset": {"DISARMED", "WAIT_ESTIMATE", "RUNNING"}}
REPEAT_S = 0.05      # a lost or rejected frame is sent again after this long


def add_arguments(parser) -> None:
    parser.add_argument("command", choices=COMMANDS)
    parser.add_argument("scenario", nargs="?", default="robot",
                        help="the controller's scenario, for its bus (default: the shipped robot scenario)")
    parser.add_argument("--trajectory", type=int, default=0,
                        help="start: 0 the scenario's trajectory, k the k-th of its trajectories list")
    parser.add_argument("--interface", help="python-can interface (overrides bus.interface)")
    parser.add_argument("--channel", help="python-can channel (overrides bus.channel)")
    add_dbc_argument(parser)
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--timeout", type=float, default=2.0, help="seconds to wait for the controller (default 2)")
    parser.add_argument("--json", action="store_true", help="print the final status as one JSON object")


def operate(bus, codec, command: str, trajectory: int = 0, timeout: float = 2.0, clock=time.monotonic) -> dict | None:
    """Send ``command`` until CtrlStatus shows its target state (or only listen, ``status``);
    returns the last status seen ({"state", "fault", "tick", "overruns", "reached"}) or None."""
    from ..can.codec import ControllerState, CtrlStatus, FaultCode, FrameValidator, OperatorCommand, Transmitter
    import can
    tx, validator = Transmitter(codec), FrameValidator(codec)
    status_id, op_id = codec.frame_id("CtrlStatus"), codec.frame_id("OperatorCmd")
    target = TARGETS.get(command)
    last, next_send = None, 0.0
    deadline = clock() + timeout
    while clock() < deadline:
        if target is not None and clock() >= next_send:
            _, data = tx.frame("OperatorCmd", (int(OperatorCommand[command.upper()]), trajectory))
            bus.send(can.Message(arbitration_id=op_id, data=data, is_extended_id=False))
            next_send = clock() + REPEAT_S
        msg = bus.recv(0.01)
        if msg is None or msg.arbitration_id != status_id:
            continue
        r = validator.check_message(msg)
        if r is None:
            continue
        st = CtrlStatus(*r[1])
        try:
            state = ControllerState(st.state).name
        except ValueError:
            state = int(st.state)
        last = {"state": state, "fault": FaultCode(st.fault).name if st.fault in FaultCode._value2member_map_ else st.fault,
                "tick": st.tick, "overruns": st.overruns}
        if target is None or state in target:
            last["reached"] = True
            return last
    if last is not None:
        last["reached"] = False
    return last


def run(args) -> int:
    from ..can.bus import BusConfigError, make_bus, scenario_bus_config
    from ..can.codec import DEFAULT_DBC, Codec
    from ..config import load_scenario
    from ..configio import ConfigError
    from .common import scenario_path
    try:
        scenario = load_scenario(scenario_path(args.scenario), [*args.overrides, *dbc_overrides(args)])
        cfg = scenario_bus_config(scenario.bus, args.interface, args.channel)
    except (ConfigError, BusConfigError) as exc:
        print(f"rtctl op: error: {exc}", file=sys.stderr)
        return 2
    codec = Codec.from_dbc(scenario.bus.dbc or DEFAULT_DBC)
    try:
        bus = make_bus(cfg)
    except (OSError, ValueError) as exc:
        print(f"rtctl op: error: bus {cfg.interface} {cfg.channel}: {exc}", file=sys.stderr)
        return 2
    try:
        last = operate(bus, codec, args.command, args.trajectory, args.timeout)
    finally:
        bus.shutdown()
    if last is None:
        print(f"rtctl op: error: no controller status on {cfg.interface} {cfg.channel} within {args.timeout:g} s",
              file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(last))
    else:
        print(f"state {last['state']}  fault {last['fault']}  tick {last['tick']}")
    if not last["reached"]:
        print(f"rtctl op: error: {args.command}: the controller is {last['state']} after {args.timeout:g} s",
              file=sys.stderr)
        return 1
    return 0
