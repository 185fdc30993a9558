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
                                            "simulation), 2 bad configuration or usage.")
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


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser(next((a for a in argv if not a.startswith("-")), None)).parse_args(argv)
    return int(args._module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
