"""`rtctl-log` entry point: one module per subcommand, each with add_arguments(p) and run(args).

Unusable input (garbage, empty, truncated beyond repair, non-MCAP, foreign MCAP) exits 2 with
one line on stderr and no traceback; set RTCTL_LOG_DEBUG=1 to see one anyway.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from .reader import LogError

SUBCOMMANDS = {
    "info": "Topics, counts, duration, metadata, attachments; truncation and recovery.",
    "summary": "Tracking, torque, timing, events, CAN and recorder statistics of one log.",
    "plot": "PNG figures in the manner of the paper's figures 6-8, plus timing histograms.",
    "export": "CSV per topic, or the CAN frames as a candump -L log.",
    "compare": "Summaries of several logs side by side.",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtctl-log", description="Inspect rtctl flight-recorder logs (MCAP)")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_text in SUBCOMMANDS.items():
        module = importlib.import_module(f"rtctl_log.{name}")
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args._module.run(args) or 0)
    except LogError as e:
        print(f"rtctl-log: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        return 0
    except Exception as e:  # a file we could open but not make sense of
        if os.environ.get("RTCTL_LOG_DEBUG"):
            raise
        print(f"rtctl-log: error: {getattr(args, 'file', '')}: unreadable log ({type(e).__name__}: {e})",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
