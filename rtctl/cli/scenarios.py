"""`rtctl scenarios`: the shipped scenarios by name (what `rtctl sim NAME`, `rtctl run NAME`
and `firmware-sim NAME` accept), each with its one-line description; the shipped section files
a scenario of one's own can include by name (``robot: atrv2``); where they are installed.
Exit code 0."""
from __future__ import annotations

import json


def add_arguments(parser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def run(args) -> int:
    from ..resources import SECTION_DIRS, config_dir, describe, scenario_file, scenario_names, section_names
    scenarios = {name: describe(scenario_file(name)) for name in scenario_names()}
    sections = {s: section_names(s) for s in SECTION_DIRS}
    if args.json:
        print(json.dumps({"config_dir": str(config_dir()), "scenarios": scenarios, "sections": sections}))
        return 0
    width = max(map(len, scenarios))
    for name, text in scenarios.items():
        print(f"{name:<{width}}  {text}".rstrip())
    print(f"\nsection files (robot: atrv2, ...): "
          + "; ".join(f"{s}: {', '.join(names)}" for s, names in sections.items()))
    print(f"installed in {config_dir()}")
    return 0
