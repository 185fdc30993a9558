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
from firmware_sim import sweep as sw
from firmware_sim.config import load_scenario
from rtctl.configio import ConfigError

SMOKE = CONFIG / "sweeps" / "smoke.yaml"


def spec(tmp_path, name="spec", **body):
    """A spec file; ``scenario=None``: none (a scenario axis chooses it)."""
    body.setdefault("scenario", str(SCENARIOS / "paper.yaml"))
    if body["scenario"] is None:
        del body["scenario"]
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
    from firmware_sim.sim import simulate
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
    assert list(rows[0]) == ["index", "delay_s", "noise_peak_m", "variant", *sw.SUMMARY, "error", "wall_s", "cpu_s"]
    assert len(rows) == 8 and rows[5]["variant"] == "enhanced" and float(rows[5]["rms_error_m"]) == local_rows[5]["rms_error_m"]
    doc = json.loads((tmp_path / "results.json").read_text())
    assert sw.comparable(doc["rows"]) == sw.comparable(local_rows)
    for v in ("paper", "enhanced"):
        assert png_size(tmp_path / f"heatmap-{v}.png") == (640, 480)
    table = (tmp_path / "table.md").read_text()
    lines = table.splitlines()
    assert lines[0] == ("| delay (s) | peak noise (m) | paper RMS (m) | paper max (m) | paper torque >0.5 Hz (N m) "
                        "| enhanced RMS (m) | enhanced max (m) | enhanced torque >0.5 Hz (N m) |")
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
    from firmware_sim.sim import SideTorqueHighPass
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
    from firmware_sim.sim import simulate
    r = simulate(load_scenario(SCENARIOS / "paper.yaml", ["controller.variant=paper"]))
    assert not r.diverged and "torque_hp_rms_nm" in r.summary()
    # a swing of tens of N m at about 1.5 Hz: tick-to-tick steps of ~2 N m, tens of N m above 0.5 Hz
    assert r.torque_step_rms_nm < 5 and r.torque_hp_rms_nm > 20 and r.torque_hp_rms_nm > 8 * r.torque_step_rms_nm


# -- scale axes, the scenario axis, cross and cycle ----------------------------------------------

MISMATCH = CONFIG / "sweeps" / "robot-mismatch.yaml"


def test_scale_axes_set_scale_times_the_base_value_and_reproduce(tmp_path):
    p = spec(tmp_path, set={"robot.m": 120.0}, axes={
        "plant_mass_scale": [0.8, 1.25], "plant_inertia_scale": [1.5], "mu_hat_scale": [0.5], "f_r_hat_scale": [1.5]})
    s = sw.load_sweep(p)
    pts = sw.points(s)
    base = load_scenario(SCENARIOS / "paper.yaml")
    assert s.derived_keys == ("plant.robot.m", "plant.robot.I", "controller.mu_hat", "controller.f_r_hat")
    for p_, scale in zip(pts, (0.8, 1.25)):
        d = dict(p_.derived)
        # robot.m from set: (120), the rest the scenario's own
        assert d == {"plant.robot.m": scale * 120.0, "plant.robot.I": 1.5 * base.robot.I,
                     "controller.mu_hat": 0.5 * base.controller.mu_hat, "controller.f_r_hat": 1.5 * base.controller.f_r_hat}
        assert f"plant.robot.m={scale * 120.0!r}" in p_.overrides
        sc = load_scenario(p_.scenario, p_.overrides)      # rtctl sim paper --set ... (the point's overrides)
        assert sc.plant_robot.m == scale * 120.0 and sc.robot.m == 120.0 and sc.plant_robot.I == 1.5 * base.robot.I
        assert (sc.controller.mu_hat, sc.controller.f_r_hat) == (d["controller.mu_hat"], d["controller.f_r_hat"])
    assert sw.preflight(s)
    # the key a scale multiplies may not be an axis too (its base would be ambiguous)
    with pytest.raises(ConfigError, match=r"axes\.plant_mass_scale: 'robot\.m'.*axes\.robot\.m sets"):
        sw.load_sweep(spec(tmp_path, "both", axes={"plant_mass_scale": [1.1], "robot.m": [100.0]}))
    with pytest.raises(ConfigError, match=r"axes\.plant_mass_scale\[0\]: -1.*non-negative"):
        sw.load_sweep(spec(tmp_path, "neg", axes={"plant_mass_scale": [-1]}))
    with pytest.raises(ConfigError, match=r"axes\.plant_mass_scale: 0: the scenario refuses.*plant\.robot\.m"):
        sw.preflight(sw.load_sweep(spec(tmp_path, "zero", axes={"plant_mass_scale": [1.0, 0]})))


def test_scenario_axis_chooses_each_points_base_and_preflight_checks_each(tmp_path):
    (tmp_path / "mine.yaml").write_text((SCENARIOS / "circle.yaml").read_text().replace("../", str(CONFIG) + "/"))
    p = spec(tmp_path, scenario=None, axes={"scenario": ["spline-from-rest", "mine.yaml"], "plant_mass_scale": [1.1]},
             set={"robot.m": 100.0})
    s = sw.load_sweep(p)
    pts = sw.points(s)
    assert [dict(q.values)["scenario"] for q in pts] == ["spline-from-rest", "mine.yaml"]
    assert pts[0].scenario == str(SCENARIOS / "spline-from-rest.yaml") and pts[1].scenario == str(tmp_path / "mine.yaml")
    assert s.scenario == "" and all(dict(q.derived) == {"plant.robot.m": 1.1 * 100.0} for q in pts)
    assert [load_scenario(q.scenario, q.overrides).name for q in pts] == ["spline-from-rest", "circle"]
    assert sw.preflight(s) == ()
    # a value one base scenario refuses: named with the axis and the scenario (the spline ends at 30 s)
    s = sw.load_sweep(spec(tmp_path, "dur", scenario=None, axes={"scenario": ["paper", "spline-from-rest"],
                                                                 "duration_s": [20.0, 35.0]}))
    with pytest.raises(ConfigError, match=r"axes\.duration_s: 35\.0: the scenario refuses this value \(on spline-from-rest\)"):
        sw.preflight(s)
    for body, where, expected in (
            ({"scenario": "paper", "axes": {"scenario": ["circle"]}}, "scenario", "no scenario: with a scenario axis"),
            ({"scenario": None, "axes": {"delay_s": [0]}}, "scenario", "or a scenario axis"),
            ({"scenario": None, "axes": {"scenario": ["nope"]}}, "axes.scenario[0]", "does not exist"),
            ({"axes": {"delay_s": [0]}, "set": {"scenario": "circle"}}, "set.scenario", "a scenario key")):
        with pytest.raises(ConfigError) as err:
            sw.load_sweep(spec(tmp_path, "bad", **body))
        assert f": {where}: " in str(err.value) and expected in str(err.value), str(err.value)




def test_cross_runs_every_draw_with_each_value_and_cycle_balances(tmp_path):
    axes = {"delay_s": {"min": 0.0, "max": 0.15}, "plant_mass_scale": {"min": 0.8, "max": 1.3}}
    body = dict(scenario=None, mode="random", samples=10, seed=3, axes=axes)
    plain = sw.points(sw.load_sweep(spec(tmp_path, "plain", **{**body, "scenario": str(SCENARIOS / "paper.yaml")})))
    s = sw.load_sweep(spec(tmp_path, "x", **body, cycle={"scenario": ["paper", "circle", "figure8", "spline-from-rest"]},
                           cross={"variant": ["paper", "enhanced"]}))
    pts = sw.points(s)
    assert len(pts) == 20 and [q.index for q in pts] == list(range(20)) and [q.draw for q in pts] == [i // 2 for i in range(20)]
    assert s.axis_names == ("delay_s", "plant_mass_scale", "scenario", "variant")
    vals = [dict(q.values) for q in pts]
    assert [v["variant"] for v in vals] == ["paper", "enhanced"] * 10
    assert [v["scenario"] for v in vals[::2]] == ["paper", "circle", "figure8", "spline-from-rest"] * 2 + ["paper", "circle"]
    for a, b in zip(pts[::2], pts[1::2]):       # a pair: the same sampled point, the variant apart
        assert a.values[:3] == b.values[:3] and a.derived == b.derived and a.scenario == b.scenario
        assert [o for o in a.overrides if "variant" not in o] == [o for o in b.overrides if "variant" not in o]
    # the draws are those of the sweep without cross and cycle (same seed): adding them changes no draw
    assert [q.values for q in plain] == [q.values[:2] for q in pts[::2]]
    assert sw.preflight(s)        # the paper scenario's speed warning, scoped to its points
    for extra, where, expected in (({"cross": {"variant": "paper"}}, "cross.variant", "a list of values"),
                                   ({"cross": {"delay_s": [0.0]}}, "cross.delay_s", "named once"),
                                   ({"cycle": {"variant": ["paper"]}, "cross": {"controller.variant": ["paper"]}},
                                    "cross.controller.variant", "cycle.variant sets")):
        with pytest.raises(ConfigError) as err:
            sw.load_sweep(spec(tmp_path, "bad", **{**body, "scenario": str(SCENARIOS / "paper.yaml")}, **extra))
        assert f": {where}: " in str(err.value) and expected in str(err.value), str(err.value)
    with pytest.raises(ConfigError, match=r": heatmap\.x: 'scenario': expected a numeric axis"):
        sw.load_sweep(spec(tmp_path, "hm", **body, cycle={"scenario": ["paper", "circle"]},
                           heatmap={"x": "scenario", "y": "delay_s"}))
    with pytest.raises(ConfigError, match=r": heatmap\.bins: \[0\.1, 0\.0\]: expected at least two increasing"):
        sw.load_sweep(spec(tmp_path, "hm", **body, cycle={"scenario": ["paper", "circle"]},
                           heatmap={"x": "delay_s", "y": "plant_mass_scale", "bins": [0.1, 0.0]}))
    with pytest.raises(ConfigError, match=r": cross: .*no cross/cycle with mode: grid"):
        sw.load_sweep(spec(tmp_path, "grid", axes={"delay_s": [0.0]}, cross={"variant": ["paper"]}))


def test_a_mixed_random_sweep_runs_records_and_reproduces(tmp_path):
    p = spec(tmp_path, "mixed", scenario=None, mode="random", samples=4, seed=1, set={"duration_s": 12.0, "settle_s": 2.0},
             axes={"plant_mass_scale": {"min": 0.8, "max": 1.3}, "delay_s": {"min": 0.0, "max": 0.15}},
             cycle={"scenario": ["paper", "spline-from-rest"]}, cross={"variant": ["paper", "enhanced"]},
             heatmap={"x": "delay_s", "y": "plant_mass_scale", "by": "variant", "bins": [0.0, 0.06, 0.15]})
    s = sw.load_sweep(p)
    pts = sw.points(s)
    rows = sw.execute(s, pts, workers=1)
    from firmware_sim.sim import simulate
    r = rows[3]
    assert (r["draw"], r["variant"], r["scenario"]) == (1, "enhanced", "spline-from-rest")
    assert r["plant.robot.m"] == r["plant_mass_scale"] * 116.0 and r["cpu_s"] > 0
    direct = simulate(load_scenario(r["scenario_file"], r["overrides"])).summary()
    assert {k: r[k] for k in direct if k != "scenario"} == {k: v for k, v in direct.items() if k != "scenario"}
    summary = sw.write_outputs(s, rows, tmp_path / "out", wall_s=1.0, plots=False)
    with open(tmp_path / "out" / "results.csv") as f:
        head = next(csv.reader(f))
    assert head[:6] == ["index", "draw", "plant_mass_scale", "delay_s", "scenario", "variant"] and head[6] == "plant.robot.m"
    assert head[-3:] == ["error", "wall_s", "cpu_s"] and summary["points"] == 8
    doc = json.loads((tmp_path / "out" / "results.json").read_text())
    assert doc["rows"][3]["overrides"] == r["overrides"] and doc["scenario"]["paper"] == str(SCENARIOS / "paper.yaml")
    table = (tmp_path / "out" / "table.md").read_text().splitlines()
    assert table[0] == ("| variant | delay (s) | points | diverged | failed | mean RMS (m) | worst RMS (m) | worst max (m) "
                        "| mean torque >0.5 Hz (N m) |")
    bands = [ln.split(" | ")[:3] for ln in table[2:] if ln.startswith("| ")]
    assert sum(int(b[2]) for b in bands) == 8 and {b[0] for b in bands} == {"| paper", "| enhanced"}
    assert all(b[1] in ("[0, 0.06]", "(0.06, 0.15]") for b in bands)
    lo = sum(1 for q in rows if q["variant"] == "paper" and q["delay_s"] <= 0.06)
    assert ["| paper", "[0, 0.06]", str(lo)] in bands or lo == 0


def test_robot_mismatch_spec():
    s = sw.load_sweep(MISMATCH)
    pts = sw.points(s)
    assert s.samples >= 300 and len(pts) == s.samples
    ranges = {a.name: (a.low, a.high) for a in s.axes if a.low is not None}
    assert ranges["plant_mass_scale"] == (0.8, 1.3) and ranges["plant_inertia_scale"] == (0.8, 1.5)
    assert ranges["mu_hat_scale"] == ranges["f_r_hat_scale"] == (0.5, 1.5)
    assert ranges["delay_s"] == (0.0, 0.15) and ranges["noise_peak_m"] == (0.0, 0.1)
    cells = [(dict(q.values)["scenario"], dict(q.values)["variant"]) for q in pts]
    assert {c: cells.count(c) for c in set(cells)} == {(n, v): len(pts) // 8 for n in ("paper", "circle", "figure8", "spline-from-rest")
                                                      for v in ("paper", "enhanced")}      # balanced
    q = pts[1]
    sc = load_scenario(q.scenario, q.overrides)
    assert sc.plant_robot.m == dict(q.values)["plant_mass_scale"] * sc.robot.m
    assert sc.controller.mu_hat == dict(q.values)["mu_hat_scale"] * 0.895 and sc.controller.variant == "enhanced"


def test_mismatch_report_counts_the_aims_per_variant_and_band():
    sys.path.insert(0, str(ROOT / "tools"))
    import mismatch_report as mr

    def row(i, variant, delay, rms, mx, diverged=False, error=None, scenario="paper"):
        return {"index": i, "draw": i // 2, "variant": variant, "delay_s": delay, "rms_error_m": rms, "max_error_m": mx,
                "diverged": diverged, "error": error, "scenario": scenario, "torque_hp_rms_nm": 10.0, "cpu_s": 1.0,
                "scenario_file": "/x/paper.yaml", "overrides": ["sensors.estimates.delay_s=0.06"]}
    rows = [row(0, "paper", 0.06, 0.04, 0.2), row(1, "enhanced", 0.06, 0.04, 0.14),          # max over 15 cm: paper misses
            row(2, "paper", 0.1, math.inf, math.inf, True), row(3, "enhanced", 0.1, 0.09, 0.5),  # no max aim above 60 ms
            row(4, "paper", 0.01, 0.02, 0.05), row(5, "enhanced", 0.01, 0.051, 0.06, scenario="circle"),
            row(6, "paper", 0.149, 0.2, 0.3), row(7, "enhanced", 0.149, None, None, None, error="ValueError: x")]   # a failed run: no summary
    text, bad = mr.report({"name": "t", "rows": rows, "wall_s": 3.0})
    assert bad == 2          # index 5 (RMS 5.1 cm at 10 ms) and 7 (failed)
    lines = text.splitlines()
    assert "| paper | [0, 60] ms | 2 | 0 | 0 | 0.040 | 0.200 | 1 | 10.0 |" in lines
    assert "| paper | (60, 150] ms | 2 | 1 | 0 | 0.200 | 0.300 | 2 | 10.0 |" in lines
    assert "| enhanced | [0, 60] ms | 2 | 0 | 0 | 0.051 | 0.140 | 1 | 10.0 |" in lines
    assert "| enhanced | (60, 150] ms | 2 | 0 | 1 | 0.090 | 0.500 | 1 | 10.0 |" in lines
    assert "Enhanced: 2 of 4 points miss the aim." in text and "paper 1/3, circle 1/1" in text
    assert "lower in 1 of 4 draws" in text and "diverges where the enhanced does not in 1" in text
    worst = [ln for ln in lines if ln.startswith("- index")]
    assert worst[0].startswith("- index 7") and worst[1].startswith("- index 5")
    assert "rtctl sim /x/paper.yaml --set sensors.estimates.delay_s=0.06" in text


def test_check_points_loads_every_point_as_its_run_would(tmp_path):
    """The preflight loads one column of values at a time; a combination refused only together
    (settle_s >= duration_s on one point) is caught by check_points (what --dry-run runs)."""
    s = sw.load_sweep(spec(tmp_path, scenario=str(SCENARIOS / "paper.yaml"), mode="grid",
                           axes={"duration_s": [3, 20], "settle_s": [1, 10]}))
    pts = sw.points(s)
    sw.preflight(s)                         # each column loads: (3, 1) and (20, 10)
    with pytest.raises(ConfigError, match=r"point 1 \(duration_s=3, settle_s=10\) is refused: .*settle_s"):
        sw.check_points(s, pts)
    sw.check_points(s, [p for p in pts if p.index != 1])
