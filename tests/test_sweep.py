"""`rtctl sweep`: spec parsing and its errors, point expansion, local vs Dask, outputs."""
import csv
import json
import math
import struct
import subprocess
import sys

import pytest
import yaml

from conftest import CONFIG, ROOT, SCENARIOS
from rtctl import sweep as sw
from rtctl.config import load_scenario
from rtctl.configio import ConfigError

SMOKE = CONFIG / "sweeps" / "smoke.yaml"


def spec(tmp_path, name="spec", **body):
    body.setdefault("scenario", str(SCENARIOS / "paper.yaml"))
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(body, sort_keys=False))
    return p


@pytest.fixture(scope="module")
def smoke():
    s = sw.load_sweep(SMOKE)
    return s, sw.points(s)


@pytest.fixture(scope="module")
def local_rows(smoke):
    s, pts = smoke
    return sw.execute(s, pts, workers=2)


def test_smoke_spec_parses(smoke):
    s, pts = smoke
    assert s.name == "smoke" and s.axis_names == ("delay_s", "noise_peak_m", "variant")
    assert s.fixed == ("duration_s=12", "settle_s=2")
    assert len(pts) == 8 and [p.index for p in pts] == list(range(8))
    assert dict(pts[0].values) == {"delay_s": 0, "noise_peak_m": 0, "variant": "paper"}
    assert dict(pts[7].values) == {"delay_s": 0.1, "noise_peak_m": 0.1, "variant": "enhanced"}   # last axis fastest
    assert pts[7].overrides == ("duration_s=12", "settle_s=2", "sensors.estimates.delay_s=0.1", "sensors.estimates.X.peak=0.1",
                                "sensors.estimates.Y.peak=0.1", "controller.variant=enhanced")


@pytest.mark.process
def test_convenience_axes_reach_the_scenario(tmp_path):
    p = spec(tmp_path, set={"duration_s": 20, "rate_hz": 200}, axes={
        "noise_peak_m": [0.05], "soil_scale": [0.8], "seed": [2], "trajectory": [str(CONFIG / "trajectories" / "circle.yaml")],
        "sensors.estimates.jitter_s": [0.01, 1.0e-5]})
    s = sw.load_sweep(p)
    pts = sw.points(s)
    assert len(pts) == 2
    sc = load_scenario(s.scenario, pts[1].overrides)
    est = sc.sensors.estimates
    assert (est.X.peak, est.Y.peak, est.jitter_s) == (0.05, 0.05, 1e-5)   # 1e-5 survives the YAML round trip
    assert (sc.terrain.scale_mu, sc.terrain.scale_f_r, sc.sensors.seed) == (0.8, 0.8, 2)
    assert sc.controller.rate_hz == 200 and sc.duration_s == 20
    assert sc.trajectory.kind == "circle" and sc.trajectory.radius == 5.0


@pytest.mark.parametrize("body, where, expected", [
    ({"axes": {"delay_s": [0]}, "axis": {}}, "axis", "no such key"),
    ({"axes": {"delay_s": 0.06}}, "axes.delay_s", "a list of values"),
    ({"axes": {"delay_s": [0, -0.1]}}, "axes.delay_s[1]", "a non-negative number"),
    ({"axes": {"variant": ["paper", 3]}}, "axes.variant[1]", "a non-empty string"),
    ({"axes": {"delay_s": [0, 0]}}, "axes.delay_s", "distinct values"),
    ({"axes": {"sensors estimates": [0]}}, "axes.sensors estimates", "a dotted scenario key"),
    ({"axes": {"delay_s": {"min": 0, "max": 1}}}, "axes.delay_s", "a list of values"),   # ranges: random only
    ({"axes": {"delay_s": [0]}, "mode": "random"}, "samples", "a positive number of points"),
    ({"axes": {"delay_s": {"min": 0.1, "max": 0}}, "mode": "random", "samples": 3}, "axes.delay_s.max", ">= min"),
    ({"axes": {"delay_s": {"min": 0, "mx": 1}}, "mode": "random", "samples": 3}, "axes.delay_s.mx", "{min, max}"),
    ({"axes": {"noise_peak_m": [0], "sensors.estimates.X.peak": [0]}}, "axes.sensors.estimates.X.peak", "noise_peak_m sets"),
    ({"axes": {"delay_s": [0]}, "set": {"sensors.estimates.delay_s": 0.1}}, "set.sensors.estimates.delay_s", "not an axis"),
    ({"axes": {"delay_s": [0]}, "heatmap": {"x": "delay_s", "y": "noise"}}, "heatmap.y", "the name of an axis"),
    ({"axes": {"delay_s": [0]}, "scenario": "nope.yaml"}, "scenario", "does not exist"),
])
def test_spec_errors_name_file_key_and_expectation(tmp_path, body, where, expected):
    p = spec(tmp_path, **body)
    with pytest.raises(ConfigError) as err:
        sw.load_sweep(p)
    msg = str(err.value)
    assert msg.startswith(str(p)) and f": {where}: " in msg and expected in msg, msg


@pytest.mark.process
def test_unknown_scenario_key_is_a_spec_error_before_any_run(tmp_path):
    p = spec(tmp_path, axes={"delay_s": [0], "sensors.estimates.dlay_s": [0.1]})
    s = sw.load_sweep(p)             # the spec itself is well formed ...
    with pytest.raises(ConfigError) as err:
        sw.preflight(s)              # ... the scenario refuses the key when the point loads
    msg = str(err.value)
    assert "axes.sensors.estimates.dlay_s: 0.1" in msg and "no such key" in msg and "delay_s" in msg, msg
    s = sw.load_sweep(spec(tmp_path, "typo", axes={"variant": ["paper", "enhancd"]}))
    with pytest.raises(ConfigError, match=r"axes\.variant: 'enhancd'.*one of 'paper', 'enhanced'"):
        sw.preflight(s)
    r = subprocess.run([sys.executable, "-m", "rtctl.cli.main", "sweep", str(p)], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert r.returncode == 2 and "dlay_s" in r.stderr and "Traceback" not in r.stderr


def test_random_sampling_is_reproducible(tmp_path):
    axes = {"delay_s": {"min": 0.0, "max": 0.15}, "seed": {"min": 0, "max": 9}, "variant": ["paper", "enhanced"]}
    a = sw.points(sw.load_sweep(spec(tmp_path, mode="random", samples=20, seed=7, axes=axes)))
    b = sw.points(sw.load_sweep(spec(tmp_path, mode="random", samples=20, seed=7, axes=axes)))
    c = sw.points(sw.load_sweep(spec(tmp_path, mode="random", samples=20, seed=8, axes=axes)))
    assert a == b and a != c and len(a) == 20
    vals = [dict(p.values) for p in a]
    assert all(0 <= v["delay_s"] <= 0.15 and isinstance(v["delay_s"], float) for v in vals)
    assert all(isinstance(v["seed"], int) and 0 <= v["seed"] <= 9 for v in vals)
    assert {v["variant"] for v in vals} == {"paper", "enhanced"}


@pytest.mark.process
def test_rows_are_the_scenario_summaries(smoke, local_rows):
    s, pts = smoke
    assert [r["index"] for r in local_rows] == list(range(8))
    assert all(r["error"] is None for r in local_rows)
    from rtctl.sim import simulate
    direct = simulate(load_scenario(s.scenario, pts[3].overrides)).summary()
    assert {k: local_rows[3][k] for k in direct} == direct
    assert any(r["diverged"] for r in local_rows) and math.isinf(next(r for r in local_rows if r["diverged"])["rms_error_m"])


@pytest.mark.process
def test_dask_cluster_gives_the_local_table(smoke, local_rows, monkeypatch):
    distributed = pytest.importorskip("distributed")
    s, pts = smoke

    def no_local_pool(*a, **kw):
        raise AssertionError("ran on the local pool, not on the cluster")
    monkeypatch.setattr(sw.cf, "ProcessPoolExecutor", no_local_pool)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        rows = sw.execute(s, pts, workers=2, scheduler=cluster.scheduler_address)
    assert sw.comparable(rows) == sw.comparable(local_rows)
    assert sw.markdown_table(rows, s.heatmap) == sw.markdown_table(local_rows, s.heatmap)


def png_size(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and data[12:16] == b"IHDR"
    return struct.unpack(">II", data[16:24])


@pytest.mark.process
def test_outputs(smoke, local_rows, tmp_path):
    s, _ = smoke
    summary = sw.write_outputs(s, local_rows, tmp_path, wall_s=1.0)
    with open(tmp_path / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["index", "delay_s", "noise_peak_m", "variant", *sw.SUMMARY, "error", "wall_s"]
    assert len(rows) == 8 and rows[5]["variant"] == "enhanced" and float(rows[5]["rms_error_m"]) == local_rows[5]["rms_error_m"]
    doc = json.loads((tmp_path / "results.json").read_text())
    assert sw.comparable(doc["rows"]) == sw.comparable(local_rows)
    for v in ("paper", "enhanced"):
        assert png_size(tmp_path / f"heatmap-{v}.png") == (640, 480)
    table = (tmp_path / "table.md").read_text()
    lines = table.splitlines()
    assert lines[0] == "| delay (s) | peak noise (m) | paper RMS (m) | paper max (m) | enhanced RMS (m) | enhanced max (m) |"
    body = [ln for ln in lines if ln.startswith("| 0")]
    assert len(body) == 4
    assert any("| diverged |" in ln or " div) |" in ln for ln in body)     # the diverged runs are marked in their cells
    assert summary["points"] == 8 and summary["failed"] == 0 and len(summary["cells"]) == 8


@pytest.mark.process
def test_cli_json_and_table(tmp_path):
    def cli(*args):
        return subprocess.run([sys.executable, "-m", "rtctl.cli.main", "sweep", str(SMOKE),
                               "--workers", "2", *args], capture_output=True, text=True, cwd=ROOT, timeout=120)
    r = cli("--out", str(tmp_path / "a"), "--json")
    out = json.loads(r.stdout)
    assert out["diverged"] > 0 and r.returncode == 0, r.stderr   # diverged points are results, not failures
    assert out["points"] == 8 and out["failed"] == 0 and out["out"] == str(tmp_path / "a")
    assert {c["by"] for c in out["cells"]} == {"paper", "enhanced"}
    r = cli("--out", str(tmp_path / "b"), "--no-plots")
    assert r.returncode == 0, r.stderr
    assert r.stdout == (tmp_path / "b" / "table.md").read_text() == (tmp_path / "a" / "table.md").read_text()
    assert not list((tmp_path / "b").glob("*.png"))


# -- torque_hp_rms_nm: slow torque reversals -----------------------------------------------------

def hp_rms(signal, period=0.002, duration=20.0, settle=10.0):
    from rtctl.sim import SideTorqueHighPass
    hp = SideTorqueHighPass(period, settle)
    for k in range(int(round(duration / period))):
        t = k * period
        hp.update(t, *signal(t))
    return hp.value()


def test_torque_high_pass_sees_a_slow_swing_and_not_a_steady_torque():
    swing = lambda t: (70 * math.sin(2 * math.pi * 1.5 * t), -70 * math.sin(2 * math.pi * 1.5 * t))
    expected = 70 / math.sqrt(2) * 1.5 / math.hypot(1.5, 0.5)      # the first-order high-pass's gain at 1.5 Hz
    assert hp_rms(swing) == pytest.approx(expected, rel=0.01)
    assert hp_rms(lambda t: (80.0, -35.0)) < 1e-9                   # a constant torque: nothing
    tau = 1 / (2 * math.pi * 0.5)
    assert hp_rms(lambda t: (80.0 + 5 * t, 0.0)) == pytest.approx(5 * tau / 2, rel=0.01)   # a ramp: slope x tau, one side
    assert hp_rms(lambda t: (70 * math.sin(2 * math.pi * 0.05 * t), 0.0)) < 0.1 * 70 / math.sqrt(2) / 2
    # one side only: the mean of the two sides' RMS
    assert hp_rms(lambda t: (swing(t)[0], 0.0)) == pytest.approx(expected / 2, rel=0.01)
    assert math.isnan(hp_rms(swing, duration=5.0))                  # nothing after settle_s


def test_torque_high_pass_reads_the_paper_variants_s_bend_swings():
    from rtctl.sim import simulate
    r = simulate(load_scenario(SCENARIOS / "paper.yaml", ["controller.variant=paper"]))
    assert not r.diverged and "torque_hp_rms_nm" in r.summary()
    # a swing of tens of N m at about 1.5 Hz: tick-to-tick steps of ~2 N m, tens of N m above 0.5 Hz
    assert r.torque_step_rms_nm < 5 and r.torque_hp_rms_nm > 20 and r.torque_hp_rms_nm > 8 * r.torque_step_rms_nm
