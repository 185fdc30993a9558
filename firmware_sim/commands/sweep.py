"""`rtctl sweep SPEC.yaml`: run a scenario over a grid (or random sample) of overrides in parallel.

Writes results.csv, results.json, table.md and heatmaps into --out and prints the markdown table.
Nothing is written before every point has run (a bad spec or --out creates nothing). Ctrl-C
cancels the points queued and terminates the workers.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from rtctl.cli.common import add_scenario_arguments, json_ready, output_dir_error, sweep_path
from rtctl.configio import ConfigError

HELP = "Run a scenario over a grid or random sample of overrides in parallel (local pool or Dask)."
EXIT_CODES = ("Exit codes: 0 every point ran (diverged runs are results; --dry-run: every point's scenario "
              "loads), 1 some point failed or the scheduler is unreachable, 2 a spec error or bad usage (nothing "
              "ran, nothing written: the spec, an override, a point's scenario refused, an --out that cannot be "
              "written), 130 interrupted (Ctrl-C: workers stopped, nothing written), 141 stdout closed before "
              "the table or JSON was written.")


class Progress:
    """``[#####.....] 34/72 ETA 12 s`` on one line of stderr."""

    def __init__(self, total: int, enabled: bool, stream=None, width: int = 30):
        self.total, self.enabled, self.stream, self.width = total, enabled, stream or sys.stderr, width
        self.t0 = time.monotonic()

    def __call__(self, done: int) -> None:
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        fill = self.width * done // max(self.total, 1)
        eta = f"ETA {elapsed / done * (self.total - done):.0f} s" if done else "ETA ?"
        if done == self.total:
            eta = f"done in {elapsed:.0f} s"
        self.stream.write(f"\r[{'#' * fill}{'.' * (self.width - fill)}] {done}/{self.total} {eta}   ")
        if done == self.total:
            self.stream.write("\n")
        self.stream.flush()


def add_arguments(parser) -> None:
    parser.epilog = EXIT_CODES
    parser.add_argument("spec", help="sweep spec YAML (e.g. config/sweeps/paper-robustness.yaml) or a shipped sweep's name")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: sweep-<name>/)")
    parser.add_argument("--workers", type=int, default=None, help=f"local worker processes (default: {os.cpu_count()})")
    parser.add_argument("--scheduler", metavar="ADDRESS", help="run on a Dask cluster, e.g. tcp://10.0.0.5:8786")
    parser.add_argument("--progress", action="store_true", help="progress bar on stderr even if it is not a terminal")
    parser.add_argument("--no-plots", action="store_true", help="no heatmap PNGs")
    parser.add_argument("--dry-run", action="store_true",
                        help="check the spec and every point's scenario as the run would, list the points' overrides, "
                             "and exit")
    parser.add_argument("--json", action="store_true", help="print a JSON summary instead of the table")
    add_scenario_arguments(parser, positional=False)


def run(args) -> int:
    from .. import sweep as sw
    try:
        spec = sw.load_sweep(sweep_path(args.spec), args.overrides)
        pts = sw.points(spec)
        warnings = sw.preflight(spec)
        if args.dry_run:
            sw.check_points(spec, pts)      # what each point's run would load
            for w in warnings:
                print(f"warning: {w}", file=sys.stderr)
            for p in pts:
                print(p.index, *([p.scenario] if spec.scenario_files else []), " ".join(f"--set {o}" for o in p.overrides))
            return 0
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.workers is not None and args.workers < 1:
        print(f"error: --workers {args.workers}: expected at least 1", file=sys.stderr)
        return 2
    out = Path(args.out or f"sweep-{spec.name}")
    if output_dir_error(out):       # before the points run, not after
        print(f"error: {output_dir_error(out)}", file=sys.stderr)
        return 2
    for w in warnings:
        print(f"warning: {w}", file=sys.stderr)
    progress = Progress(len(pts), args.progress or sys.stderr.isatty())
    t0 = time.perf_counter()
    try:
        rows = sw.execute(spec, pts, args.workers, args.scheduler, progress)
    except ImportError as exc:
        print(f"error: --scheduler needs dask[distributed] ({exc}); pip install 'rtctl[sweep]'", file=sys.stderr)
        return 2
    except OSError as exc:   # scheduler unreachable (distributed raises OSError / TimeoutError)
        print(f"error: --scheduler {args.scheduler}: {exc}", file=sys.stderr)
        return 1
    summary = sw.write_outputs(spec, rows, out, time.perf_counter() - t0, plots=not args.no_plots)
    for w in summary["warnings"]:
        print(f"warning: {w}", file=sys.stderr)
    for r in rows:
        if r["error"]:
            print(f"error: point {r['index']}: {r['error']}", file=sys.stderr)
    if args.json:
        print(json.dumps(json_ready(summary)))
    else:
        print((out / "table.md").read_text(), end="")
        print(f"\n{summary['points']} points in {summary['wall_s']:.1f} s, {summary['diverged']} diverged, "
              f"{summary['failed']} failed; results in {out}/", file=sys.stderr)
    return 1 if summary["failed"] else 0
