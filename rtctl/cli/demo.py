"""`rtctl demo`: the paper scenario (section 5), summary printed."""
from __future__ import annotations

from .common import CONFIG_DIR, print_summary


def add_arguments(parser) -> None:
    parser.add_argument("--log", metavar="FILE.mcap", help="write an MCAP flight record")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")


def run(args) -> int:
    from ..config import load_scenario
    from .sim import run_sim
    scenario = load_scenario(CONFIG_DIR / "scenarios" / "paper.yaml", args.overrides)
    result = run_sim(scenario, args.log)
    print_summary(result.summary(), args.json, scenario.warnings)
    return 1 if result.diverged else 0
