"""`rtctl-log compare`: the summaries of several logs side by side (one column per log)."""
from __future__ import annotations

import json
import os

from .summary import summarize


def add_arguments(p) -> None:
    p.add_argument("files", nargs="+", metavar="FILE")
    p.add_argument("--settle", type=float, metavar="S", help="as in summary")
    p.add_argument("--threshold", type=float, default=0.05, metavar="M", help="as in summary")
    p.add_argument("--json", action="store_true", help="machine-readable output (a list of summaries)")


def run(args) -> int:
    sums = compare(args.files, settle=args.settle, threshold=args.threshold)
    print(json.dumps(sums, indent=2) if args.json else table(sums))
    return 0


def compare(files, settle=None, threshold=0.05) -> list[dict]:
    return [summarize(f, settle=settle, threshold=threshold) for f in files]


def _get(s: dict, path: str):
    for k in path.split("."):
        if s is None:
            return None
        s = s[int(k)] if isinstance(s, list) else s.get(k)
    return s


# (label, path in the summary, scale, format)
ROWS = [
    ("source", "source", None, "{}"),
    ("duration [s]", "duration_s", 1, "{:.2f}"),
    ("ticks", "ticks", None, "{}"),
    ("rate [Hz]", "rate_hz", 1, "{:.1f}"),
    ("pos RMS [mm]", "tracking.rms_m", 1e3, "{:.2f}"),
    ("pos max [mm]", "tracking.max_m", 1e3, "{:.2f}"),
    ("settling [s]", "tracking.settling_time_s", 1, "{:.2f}"),
    ("final [mm]", "tracking.final_m", 1e3, "{:.2f}"),
    ("truth RMS [mm]", "tracking_truth.rms_m", 1e3, "{:.2f}"),
    ("truth max [mm]", "tracking_truth.max_m", 1e3, "{:.2f}"),
    ("peak tau FL [Nm]", "torque.peak_abs_nm.0", 1, "{:.1f}"),
    ("peak tau FR [Nm]", "torque.peak_abs_nm.1", 1, "{:.1f}"),
    ("peak tau RR [Nm]", "torque.peak_abs_nm.2", 1, "{:.1f}"),
    ("peak tau RL [Nm]", "torque.peak_abs_nm.3", 1, "{:.1f}"),
    ("saturated [%]", "torque.saturated_fraction", 100, "{:.2f}"),
    ("wake p99 [us]", "timing.wake_lateness_s.p99", 1e6, "{:.0f}"),
    ("wake max [us]", "timing.wake_lateness_s.max", 1e6, "{:.0f}"),
    ("compute p99 [us]", "timing.compute_s.p99", 1e6, "{:.0f}"),
    ("overruns", "timing.overruns", None, "{}"),
    ("faults", "events.faults", len, "{}"),
    ("CAN rx", "can.rx", None, "{}"),
    ("CAN tx", "can.tx", None, "{}"),
    ("bus load [%]", "can.bus_load_pct", 1, "{:.1f}"),
    ("dropped records", "log.dropped_records", None, "{}"),
    ("truncated", "truncated", None, "{}"),
]


def table(sums: list[dict]) -> str:
    cells = [["", *(os.path.basename(s["file"]) for s in sums)]]
    for label, path, scale, fmt in ROWS:
        row = [label]
        for s in sums:
            v = _get(s, path)
            if v is not None and scale is not None:
                v = scale(v) if callable(scale) else v * scale
            row.append("-" if v is None else fmt.format(v))
        cells.append(row)
    widths = [max(len(r[i]) for r in cells) for i in range(len(cells[0]))]
    return "\n".join("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths)))
                     for r in cells)
