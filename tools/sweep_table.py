"""Print the markdown table of a sweep's results.json (e.g. to refresh the README without re-running).

    python tools/sweep_table.py sweep-paper-robustness/results.json
"""
from __future__ import annotations

import argparse
import json
import sys

from firmware_sim.sweep import HeatmapSpec, markdown_table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", help="results.json written by `rtctl sweep`")
    ap.add_argument("--value", help="summary field to average instead of the sweep's heatmap value (e.g. final_error_m)")
    args = ap.parse_args(argv)
    with open(args.results) as f:
        doc = json.load(f)
    hm = HeatmapSpec(**doc["heatmap"]) if doc.get("heatmap") else None
    if hm is not None and args.value:
        hm = HeatmapSpec(hm.x, hm.y, args.value, hm.by)
    sys.stdout.write(markdown_table(doc["rows"], hm, tuple(doc["axes"])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
