"""Issue 13, "It installs": the shipped config found with importlib.resources, scenarios of
one's own including shipped files by name, bus.dbc / --dbc, --version, python -m rtctl,
rtctl scenarios, and rtctl_log standing on its own. (The wheel itself: tools/wheel_check.sh,
run by .ci/run.)"""
import json
from dataclasses import replace
import subprocess
import sys
from importlib.metadata import version
from importlib.resources import files
from pathlib import Path

import pytest

from conftest import CONFIG, ROOT
from rtctl.can.codec import DEFAULT_DBC, Codec
from firmware_sim.config import load_scenario
from rtctl.configio import ConfigError
from rtctl.flightlog import run_attachments
from rtctl import resources

ENV = {"OPENBLAS_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"}


def cli(*args, cwd):
    """`python -m rtctl ...` from ``cwd`` (outside the checkout: the shipped files come from the package)."""
    return subprocess.run([sys.executable, "-m", "rtctl", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=120, env=ENV)


# ----------------------------------------------------------------------------- resources

def test_shipped_config_is_the_rtctl_config_package():
    root = resources.config_dir()
    assert root == Path(str(files("rtctl_config"))) and root.is_dir()
    assert resources.dbc_path() == root / "atrv2.dbc" == DEFAULT_DBC and DEFAULT_DBC.is_file()
    # in the checkout (editable install) the package is config/ itself, not a copy
    if (CONFIG / "atrv2.dbc").exists() and (ROOT / ".venv").exists():
        assert root.samefile(CONFIG)


def test_scenario_names_are_the_shipped_files():
    names = resources.scenario_names()
    assert {"paper", "robot", "circle", "faults/estop", "faults/replay"} <= set(names)
    on_disk = sorted(p.relative_to(resources.shipped("scenarios")).with_suffix("").as_posix()
                     for p in resources.shipped("scenarios").rglob("*.yaml"))
    assert names == on_disk
    assert resources.scenario_file("faults/estop") == resources.shipped("scenarios", "faults", "estop.yaml")
    assert resources.scenario_file("no-such") is None and resources.scenario_file("") is None


def test_section_file_rule():
    robot = resources.shipped("robot", "atrv2.yaml")
    assert resources.section_file("robot", "atrv2") == robot
    assert resources.section_file("robot", "../robot/atrv2.yaml") == robot
    assert resources.section_file("robot", "atrv2.yaml") == robot
    assert resources.section_file("trajectory", "figure8") == resources.shipped("trajectories", "figure8.yaml")
    assert resources.section_file("robot", "paper") is None        # a controller, not a robot
    assert resources.section_file("plant", "atrv2") is None        # no shipped plant files
    assert resources.section_names("terrain") == ["constant", "reference"]


# ----------------------------------------------------------------------------- including shipped files by name

def _own_scenario(tmp_path: Path, **sections) -> Path:
    d = tmp_path / "etc"
    d.mkdir(exist_ok=True)
    text = {"name": "own", "duration_s": 4.0, "settle_s": 1.0, "speed_check": "warn", "robot": "atrv2",
            "controller": {"include": "paper", "variant": "enhanced"}, "trajectory": "../trajectories/paper.yaml",
            "terrain": "reference"}
    text.update(sections)
    p = d / "own.yaml"
    p.write_text(json.dumps(text))     # JSON is YAML
    return p


def test_own_scenario_includes_shipped_files_by_name(tmp_path):
    own = load_scenario(_own_scenario(tmp_path))
    shipped = load_scenario(resources.scenario_file("robot"))
    assert own.robot == shipped.robot
    assert own.controller == shipped.controller and own.controller.variant == "enhanced"
    assert own.trajectory == replace(shipped.trajectory, anchor="world")    # the robot's begins where START is
    assert own.terrain == load_scenario(resources.scenario_file("paper")).terrain
    assert Path(own.terrain.file) == resources.shipped("terrain", "reference-grid.csv")   # the grid beside the shipped terrain


def test_a_file_of_ones_own_wins_over_the_shipped_one(tmp_path):
    (tmp_path / "robot").mkdir()
    text = resources.shipped("robot", "atrv2.yaml").read_text()
    assert "\nm: 116.0" in text
    (tmp_path / "robot" / "atrv2.yaml").write_text(text.replace("\nm: 116.0", "\nm: 99.0"))
    own = load_scenario(_own_scenario(tmp_path, robot="../robot/atrv2.yaml"))
    assert own.robot.m == 99.0
    assert load_scenario(_own_scenario(tmp_path, robot="atrv2")).robot.m != 99.0   # etc/atrv2 does not exist: shipped


def test_an_unknown_section_file_names_what_was_tried(tmp_path):
    path = _own_scenario(tmp_path, robot="atrv3")
    with pytest.raises(ConfigError) as e:
        load_scenario(path)
    msg = str(e.value)
    assert str(path) in msg and "'atrv3'" in msg and str(tmp_path / "etc" / "atrv3") in msg
    assert "robot/atrv3.yaml" in msg and "shipped: atrv2" in msg and "\n" not in msg
    with pytest.raises(ConfigError, match="a plant section has no shipped files"):
        load_scenario(_own_scenario(tmp_path, plant="full"))


# ----------------------------------------------------------------------------- the CLI

def test_version_and_python_m_rtctl(tmp_path):
    p = cli("--version", cwd=tmp_path)
    assert p.returncode == 0 and p.stdout.strip() == f"rtctl {version('rtctl')}", p.stderr
    p = subprocess.run([sys.executable, "-m", "rtctl", "sim", "paper", "--json", "--set", "duration_s=2",
                        "--set", "settle_s=1"], capture_output=True, text=True, cwd=tmp_path, timeout=120, env=ENV)
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["scenario"] == "paper"


def test_unknown_scenario_lists_the_shipped_ones(tmp_path):
    p = cli("sim", "papr", cwd=tmp_path)
    assert p.returncode == 2 and p.stdout == ""
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
    for name in resources.scenario_names():
        assert name in p.stderr
    assert p.stderr.startswith("error: papr: ")


def test_rtctl_scenarios_lists_names_and_descriptions(tmp_path):
    p = cli("scenarios", "--json", cwd=tmp_path)
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    assert list(d["scenarios"]) == resources.scenario_names()
    assert d["scenarios"]["paper"].startswith("Section 5 of the paper")
    assert d["sections"]["robot"] == ["atrv2"] and Path(d["config_dir"]) == resources.config_dir()
    text = cli("scenarios", cwd=tmp_path).stdout
    assert "faults/estop" in text and "The operator presses the e-stop" in text


# ----------------------------------------------------------------------------- bus.dbc / --dbc

def _broken_dbc(tmp_path: Path) -> Path:
    bad = tmp_path / "broken.dbc"
    bad.write_text(DEFAULT_DBC.read_text().replace('BA_ "E2EDataID" BO_ 32 40992;', ""))
    return bad


def test_bus_dbc_resolves_relative_to_its_file_and_is_attached(tmp_path):
    own = _own_scenario(tmp_path, bus={"dbc": "robot.dbc"})
    with pytest.raises(ConfigError, match=r"bus\.dbc: .*robot\.dbc'?: expected the path of a DBC file"):
        load_scenario(own)
    copy = tmp_path / "etc" / "robot.dbc"
    copy.write_bytes(DEFAULT_DBC.read_bytes() + b"\n")
    sc = load_scenario(own)
    assert Path(sc.bus.dbc) == copy
    assert load_scenario(resources.scenario_file("paper")).bus.dbc == ""
    atts = {name: data for name, _, data in run_attachments(sc)}
    assert atts["robot.dbc"] == copy.read_bytes() and "atrv2.dbc" not in atts
    assert "atrv2.dbc" in {name for name, _, _ in run_attachments(load_scenario(resources.scenario_file("paper")))}
    Codec.from_dbc(sc.bus.dbc)    # the copy is a valid DBC


@pytest.mark.parametrize("tool", ["rtctl", "firmware-sim"])
def test_dbc_option_builds_the_codec_from_that_file(tmp_path, tool):
    cmd = ([sys.executable, "-m", "rtctl", "run", "--no-log"] if tool == "rtctl"
           else [sys.executable, "-m", "firmware_sim.cli"])
    base = [*cmd, "paper", "--interface", "virtual", "--channel", f"dbc-{tool}"]
    # a DBC that breaks the protocol's rules: refused at start-up with the codec's reason, exit 2
    p = subprocess.run([*base, "--dbc", str(_broken_dbc(tmp_path))], capture_output=True, text=True,
                       cwd=tmp_path, timeout=120, env=ENV)
    assert p.returncode == 2 and "Sync: missing E2EDataID" in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert len([line for line in p.stderr.splitlines() if "warning:" not in line]) == 1   # one line of error
    # a missing one: a config error naming bus.dbc
    p = subprocess.run([*base, "--dbc", "nope.dbc"], capture_output=True, text=True, cwd=tmp_path, timeout=120, env=ENV)
    assert p.returncode == 2 and "bus.dbc" in p.stderr and str(tmp_path / "nope.dbc") in p.stderr, p.stderr


def test_rtctl_run_records_the_dbc_it_was_given(tmp_path):
    copy = tmp_path / "robot.dbc"
    copy.write_bytes(DEFAULT_DBC.read_bytes() + b"\n")
    p = subprocess.run([sys.executable, "-m", "rtctl", "run", "paper", "--interface", "virtual", "--channel",
                        "dbc-record", "--dbc", "robot.dbc", "--duration", "0.3", "--log", "run.mcap", "--json"],
                       capture_output=True, text=True, cwd=tmp_path, timeout=120, env=ENV)
    assert p.returncode == 0, p.stderr
    from rtctl_log.info import info
    atts = {a["name"]: a["size"] for a in info(str(tmp_path / "run.mcap"))["attachments"]}
    assert atts.get("robot.dbc") == copy.stat().st_size and "atrv2.dbc" not in atts, atts


# ----------------------------------------------------------------------------- rtctl_log on its own

def test_rtctl_log_imports_neither_rtctl_nor_firmware_sim():
    code = ("import sys, importlib\n"
            "from rtctl_log.main import SUBCOMMANDS\n"
            "for name in SUBCOMMANDS: importlib.import_module(f'rtctl_log.{name}')\n"
            "import rtctl_log.reader\n"
            "print(sorted({m.split('.')[0] for m in sys.modules}))\n")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd="/", timeout=60, env=ENV)
    assert p.returncode == 0, p.stderr
    tops = json.loads(p.stdout.replace("'", '"'))
    assert "mcap" in tops and "rtctl" not in tops and "firmware_sim" not in tops and "tools" not in tops


def test_pyproject_ships_no_tools_package():
    import tomllib
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    st = project["tool"]["setuptools"]
    assert not any(p == "tools" or p.startswith("tools.") for p in st["packages"])
    assert st["package-dir"]["rtctl_config"] == "config"
    assert project["project"]["scripts"]["rtctl-log"] == "rtctl_log.main:main"


def test_every_package_of_the_checkout_is_in_the_wheel_list():
    """pyproject.toml lists the packages (the config mapping rules out packages.find): a new
    subpackage must be listed too, or the wheel would lack it."""
    import tomllib
    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for top in ("rtctl", "firmware_sim", "rtctl_log")
             for p in (ROOT / top).rglob("__init__.py")}
    assert found | {"rtctl_config"} == listed


def test_rtctl_run_exits_3_on_an_internal_error(monkeypatch, capsys):
    """deploy/rtctl.service restarts on 3 (RestartPreventExitStatus=1 2 4): an exception must not
    leave with Python's 1, the fault stop's code."""
    import rtctl.cli.run as run_cmd
    from rtctl.cli.main import main

    def boom(*a, **k):
        raise RuntimeError("a bug")
    monkeypatch.setattr(run_cmd, "run_node", boom)
    assert main(["run", "paper", "--no-log", "--interface", "virtual"]) == 3
    err = capsys.readouterr().err
    assert "Traceback" in err and err.strip().splitlines()[-1] == "error: internal: RuntimeError: a bug"


def test_the_service_restarts_on_what_rtctl_run_documents():
    import configparser
    unit = configparser.ConfigParser(strict=False, interpolation=None)
    unit.read_string((ROOT / "deploy" / "rtctl.service").read_text())
    svc = unit["Service"]
    assert svc["Restart"] == "on-failure" and svc["RestartPreventExitStatus"].split() == ["1", "2", "4"]
    from rtctl.cli.run import EXIT_CODES     # what `rtctl run --help` says of each code
    for code, what in (("1", "fault stop"), ("2", "bad configuration"), ("3", "internal error"), ("4", "flight record")):
        assert f"{code} " in EXIT_CODES and what in EXIT_CODES.split(f"; {code} " if code != "1" else f"; {code} ")[1][:80]
    assert svc["User"] == "rtctl" and "/etc/rtctl/robot.yaml" in svc["ExecStart"]


def test_shipped_sweeps_by_name_and_a_sweep_of_ones_own_on_a_shipped_scenario(tmp_path):
    from firmware_sim.sweep import load_sweep
    p = cli("sweep", "smoke", "--dry-run", cwd=tmp_path)
    assert p.returncode == 0 and len(p.stdout.splitlines()) == 8, p.stderr      # 2 x 2 x 2 points
    p = cli("sweep", "smok", "--dry-run", cwd=tmp_path)
    assert p.returncode == 2 and "paper-robustness" in p.stderr and len(p.stderr.strip().splitlines()) == 1
    spec = tmp_path / "mine.yaml"
    for ref, expect in (("paper", "paper"), ("../scenarios/paper.yaml", "paper"), ("faults/estop", "faults/estop")):
        spec.write_text(json.dumps({"scenario": ref, "mode": "grid", "axes": {"delay_s": [0, 0.1]}}))
        assert Path(load_sweep(spec).scenario) == resources.scenario_file(expect)
    spec.write_text(json.dumps({"scenario": "../robot/atrv2", "mode": "grid", "axes": {"delay_s": [0]}}))
    with pytest.raises(ConfigError, match="or a shipped scenario's name"):
        load_sweep(spec)
    assert resources.scenario_file("../robot/atrv2") is None
