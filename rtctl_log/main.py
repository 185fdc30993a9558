"""`rtctl-log` entry point: one module per subcommand, each with add_arguments(p) and run(args).

Exit codes (one line on stderr, no traceback; set RTCTL_LOG_DEBUG=1 to see one anyway):
0 done; 1 the command could not do its work for a reason that is not the log's (an output that
cannot be written, matplotlib missing for ``plot``); 2 the log is unusable (garbage, empty,
truncated beyond repair, non-MCAP, foreign MCAP) or lacks what was asked (``--topics`` it does
not have, no CAN for ``--candump``), or bad usage; 130 interrupted (Ctrl-C). A closed pipe
(``rtctl-log summary X | head -1``) ends quietly with 0. No output file is touched before the
work that writes it has succeeded.
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from .reader import CommandError, LogError

EPILOG = ("Exit codes: 0 done; 1 an output cannot be written or a package is missing (not the log's fault); "
          "2 the log is unusable or lacks what was asked, or bad usage; 130 interrupted.")

SUBCOMMANDS = {
    "info": "Topics, counts, duration, metadata, attachments; truncation and recovery.",
    "summary": "Tracking, torque, timing, events, CAN and recorder statistics of one log.",
    "plot": "PNG figures in the manner of the paper's figures 6-8, plus timing histograms.",
    "export": "CSV per topic, or the CAN frames as a candump -L log.",
    "compare": "Summaries of several logs side by side.",
    "reindex": "Rewrite a log with every index (older logs without message indexes, truncated ones).",
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtctl-log", description="Inspect rtctl flight-recorder logs (MCAP)",
                                     epilog=EPILOG)
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_text in SUBCOMMANDS.items():
        module = importlib.import_module(f"rtctl_log.{name}")
        p = sub.add_parser(name, help=help_text, description=help_text, epilog=EPILOG)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def _quiet_stdout() -> None:
    """After a closed pipe: stdout to /dev/null, so that the interpreter's last flush at exit
    does not fail again and print a warning."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
    except KeyboardInterrupt:
        return 130
    try:
        try:
            return int(args._module.run(args) or 0)
        finally:
            sys.stdout.flush()      # a closed pipe shows here, inside the handlers below
    except LogError as e:
        print(f"rtctl-log: error: {e}", file=sys.stderr)
        return 2
    except CommandError as e:
        print(f"rtctl-log: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        _quiet_stdout()
        return 0
    except Exception as e:  # a file we could open but not make sense of
        if os.environ.get("RTCTL_LOG_DEBUG"):
            raise
        if isinstance(e, OSError) and e.filename is not None and os.path.abspath(str(e.filename)) != \
                os.path.abspath(str(getattr(args, "file", ""))):
            print(f"rtctl-log: error: cannot write {e.filename}: {e.strerror or e}", file=sys.stderr)
            return 1
        print(f"rtctl-log: error: {getattr(args, 'file', '')}: unreadable log ({type(e).__name__}: {e})",
              file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
