import json
import subprocess
import sys

import pytest

from conftest import ROOT, SCENARIOS

pytestmark = pytest.mark.process      # each test runs the CLI

KEYS = {"scenario", "duration_s", "rate_hz", "settle_s", "rms_error_m", "max_error_m", "final_error_m",
        "peak_motor_torque_nm", "saturation_fraction", "diverged"}


def rtctl(*args):
    return subprocess.run([sys.executable, "-m", "rtctl.cli.main", *args], capture_output=True, text=True, cwd=ROOT, timeout=300)


def test_sim_json_summary():
    p = rtctl("sim", str(SCENARIOS / "paper-constant.yaml"), "--set", "duration_s=12", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert KEYS <= out.keys()
    assert out["duration_s"] == 12 and out["rate_hz"] == 500 and out["diverged"] is False
    assert 0 < out["rms_error_m"] < 0.05


def test_sim_bad_override_exits_2_with_message():
    p = rtctl("sim", "paper", "--set", "controller.d0=0.9")
    assert p.returncode == 2
    assert "controller.d0" in p.stderr and "0 < d0 < a" in p.stderr and "Traceback" not in p.stderr


def test_demo_runs_the_paper_scenario_over_the_virtual_bus():
    p = rtctl("demo", "--set", "duration_s=12", "--json")
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    assert out["transport"].startswith("python-can virtual") and out["controller_state"] == "RUNNING"
    from firmware_sim.config import load_scenario
    from firmware_sim.sim import simulate
    ref = simulate(load_scenario(SCENARIOS / "paper.yaml", ["duration_s=12"]), wire=True)
    assert out["rms_error_m"] == ref.rms_error_m   # the bus run is the in-process run, bit for bit
