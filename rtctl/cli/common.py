"""Pieces shared by the subcommands: scenario arguments, summaries, errors."""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

from ..configio import ConfigError


def add_scenario_arguments(parser, positional: bool = True) -> None:
    if positional:
        parser.add_argument("scenario", help="scenario YAML (e.g. config/scenarios/paper.yaml) or a shipped scenario's name")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                        help="dotted override, e.g. --set controller.rate_hz=500 (repeatable)")


def scenario_path(name: str) -> Path:
    """A scenario file: ``name`` itself when it exists or ends in .yaml/.yml, else the shipped
    scenario of that name (``paper``, ``faults/estop``). An unknown name is a ConfigError that
    lists the shipped ones."""
    from ..resources import scenario_file, scenario_names
    p = Path(name)
    if p.exists():
        return p
    if p.suffix in (".yaml", ".yml"):
        raise ConfigError(f"{name}: no such file (the shipped scenarios go by name, without .yaml: "
                          f"{', '.join(scenario_names())}; rtctl scenarios lists them)")
    shipped = scenario_file(name)
    if shipped is None:
        raise ConfigError(f"{name}: no such file and no shipped scenario of that name "
                          f"(shipped: {', '.join(scenario_names())}; rtctl scenarios lists them)")
    return shipped


def sweep_path(name: str) -> Path:
    """A sweep spec: ``name`` itself when it exists or ends in .yaml/.yml, else the shipped sweep
    of that name (``smoke``, ``paper-robustness``); an unknown name lists the shipped ones."""
    from ..resources import shipped, sweep_names
    p = Path(name)
    if p.exists() or p.suffix in (".yaml", ".yml"):
        return p
    if name in sweep_names():
        return shipped("sweeps", f"{name}.yaml")
    raise ConfigError(f"{name}: no such file and no shipped sweep of that name (shipped: {', '.join(sweep_names())})")


def output_file_error(path, option: str = "--log") -> str | None:
    """Why a command could not write the output file ``path`` (checked before the work that
    writes it begins, touching nothing), or None: the folder must exist and be writable, and
    ``path`` must not be a folder. The message is the one line to print after ``error: ``."""
    p = Path(path)
    folder = p.parent
    if p.is_dir():
        return f"{option} {path}: is a directory (expected a file path)"
    if not folder.is_dir():
        return f"{option} {path}: no such directory {folder}/ (create it first)"
    if not os.access(p if p.exists() else folder, os.W_OK):
        return f"{option} {path}: permission denied" + ("" if p.exists() else f" (cannot create files in {folder}/)")
    return None


def output_dir_error(path, option: str = "--out") -> str | None:
    """:func:`output_file_error` for an output folder that the command creates if need be: ``path``
    must be a folder or not exist, and its nearest existing ancestor a folder one can write in."""
    p = Path(path)
    if p.exists():
        if not p.is_dir():
            return f"{option} {path}: exists and is not a directory"
        return None if os.access(p, os.W_OK) else f"{option} {path}: permission denied"
    q = p.absolute().parent
    while not q.exists():
        q = q.parent
    if not q.is_dir():
        return f"{option} {path}: {q} is not a directory"
    return None if os.access(q, os.W_OK) else f"{option} {path}: permission denied (cannot create {p} in {q}/)"


def unwritable(path, exc: OSError, existed: bool, option: str = "--log") -> str:
    """The one line for an output file that failed as it was written (disk full): what was begun
    of it is removed when it did not exist before (a header is no log), and the line says so."""
    if not existed and os.path.isfile(path):
        try:
            os.unlink(path)
        except OSError:
            pass
    return f"{option} {path}: cannot write ({exc.strerror or exc})" + ("" if existed else "; nothing left behind")


def add_dbc_argument(parser) -> None:
    parser.add_argument("--dbc", metavar="FILE.dbc",
                        help="the robot's own DBC (overrides bus.dbc; default: the shipped atrv2.dbc)")


def dbc_overrides(args) -> list[str]:
    """``--dbc FILE`` as the override ``bus.dbc=<absolute path>`` (JSON-quoted: valid YAML)."""
    dbc = getattr(args, "dbc", None)
    return [f"bus.dbc={json.dumps(str(Path(dbc).resolve()))}"] if dbc else []


def load(args, cls=None):
    """Load the scenario (into ``cls``: rtctl.config.load_scenario) or print the config error
    and return None."""
    from ..config import load_scenario
    try:
        return load_scenario(scenario_path(args.scenario), [*args.overrides, *dbc_overrides(args)], cls=cls)
    except ConfigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return None


def json_ready(v):
    """The one non-finite policy of our JSON outputs: NaN -> None (null: no value), inside dicts
    and lists too; infinities stay (Infinity: a diverged run), which Python's json reads back."""
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else v
    if isinstance(v, dict):
        return {k: json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [json_ready(x) for x in v]
    return v


def print_summary(summary: dict, as_json: bool, warnings=()) -> None:
    """One JSON object (``as_json``), or aligned ``key  value`` lines."""
    if as_json:
        out = json_ready(summary)
        if warnings:
            out["warnings"] = list(warnings)
        print(json.dumps(out, allow_nan=True), flush=True)
        return
    for w in warnings:
        print(f"warning: {w}")
    width = max(len(k) for k in summary)
    for k, v in summary.items():
        if isinstance(v, float):
            v = f"{v:.4f}"
        elif isinstance(v, dict) or isinstance(v, list) and any(isinstance(x, (dict, list)) for x in v):
            v = json.dumps(json_ready(v))
        elif isinstance(v, list):
            v = ", ".join(f"{x:.1f}" if isinstance(x, float) else str(x) for x in v)
        print(f"{k:<{width}}  {v}")
    sys.stdout.flush()
