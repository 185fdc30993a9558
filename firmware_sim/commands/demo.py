"""`rtctl demo`: the paper scenario (section 5) over a CAN bus, controller and simulator in
lock-step on python-can's in-process ``virtual`` bus; prints the summary."""
from __future__ import annotations

from rtctl.cli.common import output_file_error, print_summary

KEYS = ("scenario", "duration_s", "rate_hz", "settle_s", "rms_error_m", "max_error_m", "final_error_m",
        "peak_motor_torque_nm", "saturation_fraction", "diverged", "ticks")

HELP = "Run the paper scenario and print the summary."
EXIT_CODES = ("Exit codes: 0 the controller ended without a fault and the plant did not diverge, 1 otherwise, "
              "2 bad configuration or usage (nothing ran: an override, a --log or --truth that cannot be written), "
              "130 interrupted (Ctrl-C: the logs so far are closed), 141 stdout closed before the summary was written.")


def add_arguments(parser) -> None:
    parser.epilog = EXIT_CODES
    parser.add_argument("--log", metavar="FILE.mcap", help="the controller's flight record")
    parser.add_argument("--truth", metavar="FILE.mcap", help="the simulator's truth log")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def run(args) -> int:
    import sys
    import time

    from rtctl.configio import ConfigError
    from rtctl.resources import shipped

    from ..config import load_scenario
    from ..embedded import run_embedded
    try:
        scenario = load_scenario(shipped("scenarios", "paper.yaml"), args.overrides)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for option, path in (("--log", args.log), ("--truth", args.truth)):
        if path and output_file_error(path, option):    # before the run: nothing written
            print(f"error: {output_file_error(path, option)}", file=sys.stderr)
            return 2
    t0 = time.monotonic()
    ctl, sim = run_embedded(scenario, args.log, args.truth)
    wall = time.monotonic() - t0
    summary = {k: sim[k] for k in KEYS if k in sim}
    summary.update(transport="python-can virtual, lock-step", controller_state=ctl["state"], controller_fault=ctl["fault"],
                   frames_rejected=sum(ctl["rejected"].values()), wall_s=round(wall, 2))
    print_summary(summary, args.json, scenario.warnings)
    return 0 if ctl["fault"] == "NONE" and not sim["diverged"] else 1
