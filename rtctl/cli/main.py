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
    "sim": "Run a scenario in-process (controller and plant on a simulated clock).",
    "demo": "Run the paper scenario and print the summary.",
    "run": "Run the controller as a CAN node (the robot, or HIL against firmware-sim).",
    "sweep": "Run a scenario over a grid or random sample of overrides in parallel (local pool or Dask).",
    "scenarios": "List the shipped scenarios (and the section files a scenario can include by name).",
}


def version() -> str:
    """The installed distribution's version (importlib.metadata), else the package's own."""
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as dist_version
    try:
        return dist_version("rtctl")
    except PackageNotFoundError:    # run from a checkout that is not installed
        from rtctl import __version__
        return __version__


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="rtctl", description="Skid-steer trajectory-tracking controller",
                                     epilog="Exit codes: 0 success, 1 the run ended badly (a fault, a diverged "
                                            "simulation), 2 bad configuration or usage.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {version()}")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, help_text in SUBCOMMANDS.items():
        module = importlib.import_module(f"rtctl.cli.{name}")
        p = sub.add_parser(name, help=help_text, description=help_text)
        module.add_arguments(p)
        p.set_defaults(_module=module)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args._module.run(args) or 0)


if __name__ == "__main__":
    sys.exit(main())
