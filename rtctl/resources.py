"""The shipped configuration: robot, controller, trajectories, terrain, scenarios, sweeps and
the DBC, installed as the package ``rtctl_config`` (``config/`` in the repository, mapped by
pyproject.toml) and found with :mod:`importlib.resources` -- the same from a wheel and from an
editable install. The one place that knows where the shipped files are.
"""
from __future__ import annotations

from importlib.resources import files
from pathlib import Path

PACKAGE = "rtctl_config"
DBC_NAME = "atrv2.dbc"
# A scenario section given by name resolves in this folder of the shipped config.
SECTION_DIRS = {"robot": "robot", "controller": "controller", "trajectory": "trajectories", "terrain": "terrain"}


def config_dir() -> Path:
    """The shipped config folder on the file system (pip installs wheels unpacked)."""
    root = files(PACKAGE)
    if not isinstance(root, Path):     # a zip import: the YAML includes need real files
        raise RuntimeError(f"the shipped config ({PACKAGE}) is not on the file system: {root}")
    return root


def shipped(*parts: str) -> Path:
    """A path inside the shipped config, e.g. ``shipped("robot", "atrv2.yaml")`` (may not exist)."""
    return config_dir().joinpath(*parts)


def dbc_path() -> Path:
    """The shipped DBC (``bus.dbc`` empty)."""
    return shipped(DBC_NAME)


def _names(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).with_suffix("").as_posix() for p in folder.rglob("*.yaml"))


def scenario_names() -> list[str]:
    """The shipped scenarios by name: ``paper``, ``robot``, ``faults/estop``, ..."""
    return _names(shipped("scenarios"))


def section_names(section: str) -> list[str]:
    """The shipped files of one scenario section (``robot`` -> ``["atrv2"]``)."""
    return _names(shipped(SECTION_DIRS[section])) if section in SECTION_DIRS else []


def sweep_names() -> list[str]:
    return _names(shipped("sweeps"))


def scenario_file(name: str) -> Path | None:
    """The shipped scenario ``name`` (``paper``, ``faults/estop``), or None."""
    if not name or ".." in Path(name).parts or Path(name).is_absolute():
        return None
    p = shipped("scenarios", f"{name}.yaml")
    return p if p.is_file() else None


def section_file(section: str, ref: str) -> Path | None:
    """The shipped file a section reference names, or None. The rule: the reference's file
    name, with ``.yaml`` added when it has no suffix, in the section's shipped folder --
    ``robot: atrv2`` and ``robot: ../robot/atrv2.yaml`` both name ``robot/atrv2.yaml``."""
    if section not in SECTION_DIRS or not ref:
        return None
    name = Path(ref).name
    if not Path(name).suffix:
        name += ".yaml"
    p = shipped(SECTION_DIRS[section], name)
    return p if p.is_file() else None


def describe(path: Path) -> str:
    """A shipped file's first comment line (its one-line description), or ''."""
    for line in path.read_text().splitlines():
        line = line.strip()
        if line.startswith("#"):
            return line.lstrip("#").strip()
        if line:
            break
    return ""
