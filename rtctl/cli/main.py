"""`rtctl` entry point: dispatches to one module per subcommand."""
from __future__ import annotations

import argparse
import importlib
import os
import sys

# Before numpy loads: one OpenBLAS thread. The small matrices here gain nothing from threads,
# and each extra OpenBLAS thread costs a 32 MB buffer (resident under mlockall) and a thread
# that may spin on the core the other node needs.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

# subcommand -> module under rtctl.cli; each module has add_arguments(parser) and run(args) -> int
SUBCOMMANDS = {
    "run": "Run the controller as a CAN node (the robot, or HIL against firmware-sim).",
    "op": "Send an operator command (arm, start, hold, resume, abort, reset) or read the controller's status.",
    "live": "Serve a live view of the bus to Foxglove (WebSocket on 127.0.0.1; needs rtctl[live]).",
    "scenarios": "List the shipped scenarios (and the section files a scenario can include by name).",
}
# Packages installed alongside add subcommands as entry points of this group: a module with
# HELP, add_arguments(parser) and run(args) (the simulator's sim, demo and sweep).
ENTRY_POINT_GROUP = "rtctl.commands"


def subcommands() -> dict:
    """name -> module loader: rtctl's own, then those registered by other packages (loaded only
    when called: a module's help is its HELP)."""
    from importlib.metadata import entry_points
    out = {name: (lambda name=name: importlib.import_module(f"rtctl.cli.{name}")) for name in SUBCOMMANDS}
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda ep: ep.name):
        out.setdefault(ep.name, ep.load)
    return out


def version() -> str:
    """The installed distribution's version (importlib.metadata), else the package's own."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version
    try:
        return dist_version("rtctl")
    except PackageNotFoundError:    # run from a checkout that is not installed
        from rtctl import __version__
        return __version__


def build_parser(wanted: str | None = None) -> argparse.ArgumentParser:
    """The parser; with ``wanted`` one of the subcommands, only that one's module is loaded
    (``rtctl run`` on the robot loads none of the simulator's)."""
    parser = argparse.ArgumentParser(prog="rtctl", description="Skid-steer trajectory-tracking controller",
                                     epilog="Exit codes: 0 success, 1 the run ended badly (a fault, a diverged "
                                            "simulation, a failed sweep point), 2 bad configuration or usage, "
                                            "3 an internal error, 4 (rtctl run) ran but its flight record is "
                                            "incomplete or absent, 130 interrupted (Ctrl-C), 141 stdout closed "
                                            "(a pipe's reader went away); each command's --help has its own.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    commands = subcommands()
    for name, load in commands.items():
        if wanted in commands and name != wanted:
            continue
        module = load()
        help_text = SUBCOMMANDS.get(name) or module.HELP
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


#: Ctrl-C (SIGINT) in a command that does not handle it itself (rtctl run and rtctl live make it a
#: clean stop): no traceback, the shell's code for a SIGINT death
EXIT_INTERRUPTED = 130
#: stdout's reader went away (``rtctl sim paper | head -1``): no traceback, the shell's code for
#: a SIGPIPE death (what a C program would report)
EXIT_BROKEN_PIPE = 141


def quiet_exits(run):
    """``run()``'s exit code, with Ctrl-C (KeyboardInterrupt) and a closed stdout
    (BrokenPipeError) ending quietly: no traceback, exit 130 or 141. A closed pipe is handled the
    way the Python docs' signal page advises: devnull over stdout, so that the interpreter's last
    flush at exit does not raise again. Used by rtctl and firmware-sim."""
    try:
        code = run()
        sys.stdout.flush()          # inside the try: the last buffered output may meet the closed pipe
        return code
    except KeyboardInterrupt:
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        try:
            devnull = os.open(os.devnull, os.O_WRONLY)
            os.dup2(devnull, sys.stdout.fileno())
            os.close(devnull)
        except (OSError, ValueError):
            pass
        return EXIT_BROKEN_PIPE


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)

    def run() -> int:
        args = build_parser(next((a for a in argv if not a.startswith("-")), None)).parse_args(argv)
        return int(args._module.run(args) or 0)
    return quiet_exits(run)


if __name__ == "__main__":
    sys.exit(main())
