"""`rtctl sim SCENARIO`: controller and plant in one process on a simulated clock."""
from __future__ import annotations

import sys

from rtctl.cli.common import add_scenario_arguments, load, output_file_error, print_summary

HELP = "Run a scenario in-process (controller and plant on a simulated clock)."
EXIT_CODES = ("Exit codes: 0 the run completed, 1 it diverged, 2 bad configuration or usage (nothing ran: the "
              "scenario, an override, a --log that cannot be written; or the disk filled as the log was written: "
              "the error says so), 130 interrupted (Ctrl-C: the --log so far "
              "is closed, complete as far as it goes), 141 stdout closed before the summary was written.")


def add_arguments(parser) -> None:
    parser.epilog = EXIT_CODES
    add_scenario_arguments(parser)
    parser.add_argument("--log", metavar="FILE.mcap", help="write an MCAP flight record")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--wire", action="store_true",
                        help="pass estimates and torques through the CAN codec (reproduces a lock-step HIL run)")


def run_sim(scenario, log_path=None, wire=False):
    """Plain function behind the command: returns the SimResult."""
    from ..sim import simulate
    if log_path is None:
        return simulate(scenario, wire=wire)
    from ..flightlog import SimRecorder
    with SimRecorder(log_path, scenario, source="sim") as rec:
        result = simulate(scenario, recorder=rec, wire=wire)
        rec.finish(result)
    return result


def run(args) -> int:
    from ..config import SimScenario
    scenario = load(args, SimScenario)
    if scenario is None:
        return 2
    if args.log and output_file_error(args.log):     # before the run: nothing written, nothing lost
        print(f"error: {output_file_error(args.log)}", file=sys.stderr)
        return 2
    try:
        result = run_sim(scenario, args.log, args.wire)
    except OSError as exc:          # the log failed as it was written (disk full): no summary of a cut run
        print(f"error: --log {args.log}: write failed ({exc.strerror or exc}); the run stopped, what was "
              f"written is kept (incomplete)", file=sys.stderr)
        return 2
    print_summary({**result.summary(), **scenario.models()}, args.json, scenario.warnings)
    return 1 if result.diverged else 0
