"""The packages' one-way dependencies (issue 13): rtctl, what runs on the robot, imports nothing
of the simulator, the log tool or the tools; the log tool nothing of rtctl or the simulator; the
simulator builds on rtctl. Checked on the source (every import statement, also inside
functions) and at run time (what loading the robot's side actually pulls in)."""
import ast
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rtctl.config import Scenario, load_scenario, scenario_class
from rtctl.configio import ConfigError

from conftest import SCENARIOS

ROOT = Path(__file__).resolve().parent.parent

# package -> top-level modules it must never import
FORBIDDEN = {
    "rtctl": {"firmware_sim", "rtctl_log", "tools", "tests", "matplotlib", "dask", "distributed", "numba"},
    "rtctl_log": {"rtctl", "firmware_sim", "tools", "tests"},
    "firmware_sim": {"rtctl_log", "tools", "tests"},
}


def imported_tops(source: str, package: str) -> set[tuple[str, int]]:
    """(top-level module, line) of every import in a source, inside functions too; a relative
    import cannot leave its package, so it counts as the package."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {(a.name.split(".")[0], node.lineno) for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            out.add((package if node.level else node.module.split(".")[0], node.lineno))
    return out


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_imports_go_one_way(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for top, line in imported_tops(path.read_text(), package):
            if top in FORBIDDEN[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {top}")
    assert not bad, "\n".join(bad)


def test_the_checker_sees_imports_inside_functions():
    """The check itself can fail: imports inside a function, plain and from, are found."""
    tops = imported_tops("def f():\n    from firmware_sim.plant import make_plant\n    import tools.bench_core\n"
                         "    from . import config\n", "rtctl")
    assert {t for t, _ in tops} == {"firmware_sim", "tools", "rtctl"}


def test_the_robot_side_loads_nothing_of_the_simulator():
    """Every rtctl module imported, the robot's scenario loaded, `rtctl run`'s parser built and
    a ControllerNode made: neither firmware_sim nor rtctl_log is then in sys.modules."""
    code = textwrap.dedent(f"""
        import importlib, pkgutil, sys
        import can
        import rtctl
        for m in pkgutil.walk_packages(rtctl.__path__, "rtctl."):
            if m.name not in ("rtctl.live", "rtctl.__main__"):   # optional foxglove-sdk; runs the CLI
                importlib.import_module(m.name)
        from rtctl.cli.main import build_parser
        from rtctl.config import load_scenario
        from rtctl.can.codec import DEFAULT_DBC, Codec
        from rtctl.node import ControllerNode
        build_parser("run")
        sc = load_scenario({str(SCENARIOS / 'robot.yaml')!r})
        bus = can.Bus(interface="virtual", channel="arch", ignore_config=True)
        ControllerNode(sc, Codec.from_dbc(DEFAULT_DBC), bus)
        bus.shutdown()
        print(type(sc).__name__, sorted(m for m in sys.modules if m.split(".")[0] in ("firmware_sim", "rtctl_log")))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert p.returncode == 0, p.stderr
    assert p.stdout.split() == ["Scenario", "[]"], p.stdout


def test_a_file_with_the_simulators_sections_loads_through_the_registered_extension():
    """The simulator registers its sections by entry point; rtctl names none of them."""
    assert scenario_class(["robot", "controller"]) is Scenario
    sc = load_scenario(SCENARIOS / "paper.yaml")
    assert type(sc).__module__ == "firmware_sim.config" and isinstance(sc, Scenario)
    assert sc.plant.model == "full"
    # the controller's own view of the same file has no simulator sections at all
    own = load_scenario(SCENARIOS / "robot.yaml")
    assert type(own) is Scenario and not hasattr(own, "plant")


def test_a_simulator_section_is_unknown_to_the_robot_alone(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(f"robot: {SCENARIOS}/../robot/atrv2.yaml\nplant: {{model: full}}\n")
    with pytest.raises(ConfigError, match=r"plant: .*no such key"):
        load_scenario(p, cls=Scenario)


def test_the_input_mode_is_the_controllers():
    sc = load_scenario(SCENARIOS / "enhanced-raw.yaml")
    assert sc.controller.input == "raw"
    with pytest.raises(ConfigError, match=r"sensors\.mode"):
        load_scenario(SCENARIOS / "paper.yaml", ["sensors.mode=raw"])
