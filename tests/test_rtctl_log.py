"""`rtctl-log`: a synthetic run with known numbers through the Recorder, then every subcommand."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import struct
import subprocess
import sys

import can
import numpy as np
import pytest
from mcap.writer import Writer

import rtctl.recorder as R
from rtctl.recorder import Recorder
from rtctl_log import main as cli
from rtctl_log.export import export_candump, export_csv, flatten
from rtctl_log.plot import DPI, FIGSIZE, plot
from rtctl_log.reader import LogError
from rtctl_log.summary import summarize

PY = sys.executable
N = 20000                     # ticks at 1 kHz
SETTLE = 5.0                  # metadata settle_s
SAT = range(2000, 2500)       # saturated ticks
RX_PER_TICK, TX_PER_TICK = 2, 3
REJECTS = {"bad_crc": 4, "unknown_id": 2}
EVENTS = [("INFO", "start"), ("INFO", "estimate ok"), ("WARNING", "soil change"), ("WARNING", "slip"),
          ("ERROR", "estimate stale"), ("INFO", "stop")]


def state(k):
    return "INIT" if k < 50 else "WAIT_ESTIMATE" if k < 100 else "RUNNING" if k < 19900 else \
        "FAULT" if k < 19950 else "STOPPED"


def known(k):
    """The run's ground truth, as formulas of the tick number."""
    t = k / 1000
    ex = 0.2 * math.exp(-3 * t) + 0.01 * math.sin(2 * math.pi * t)
    ey = 0.005 * math.cos(2 * math.pi * t)
    motor = (100 * math.sin(t), -80 * math.cos(t), 60.0 + k % 3, -125.0 if k in SAT else 10.0)
    return t, ex, ey, motor, (0.5 * t, math.sin(0.3 * t))


def tick(k):
    t, ex, ey, motor, (rx, ry) = known(k)
    has = k >= 50
    n = None if not has else 0.0
    wake = None if k < 50 else (k % 1000) * 1e-6
    vals = (t, k, state(k), wake, 1e-4 + (k % 7) * 1e-6,
            *(rx, ry, 0.5, 0.3, 0, 0, 0, 0), *((rx - ex, ry - ey, 0.0, 0.5, 0, 0.1, 0.001) if has else (None,) * 7),
            ex if has else float("nan"), ey if has else float("nan"), 0.1 * ex, 0.1 * ey, 0.01 * ex, 0.01 * ey,
            n, n, n, n, n, n, n, (0.0,) * 3, 2 * motor[0], 2 * motor[1], motor, k in SAT, k in SAT, False)
    return vals


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    path, truth = d / "run.mcap", d / "truth.mcap"
    grid = R.terrain_attachment(x=[-1, 5, 11], y=[-2, 0, 2], mu=[[0.3, 0.5, 0.9]] * 3, f_r=[[0.02] * 3] * 3)
    rec = Recorder(path, metadata={"rtctl": {"source": "sim", "scenario": "synthetic", "settle_s": str(SETTLE),
                                             "robot_a": "0.37", "robot_b": "0.55", "robot_t": "0.315"}},
                   attachments=[("atrv2.dbc", "text/plain", b"VERSION \"\""), grid], threaded=True)
    ch = {t: rec.register(t) for t in ("/events", "/can/rejected", "/robot/pose", "/tf", "/reference")}
    ct = rec.register("/rtctl/tick", encode=R.encode_tick)
    crx, ctx = rec.register("/can/rx", encode=R.encode_can), rec.register("/can/tx", encode=R.encode_can)
    frames = []
    rec.put(ch["/reference"], 0, R.path_scene_update(0, [(0.5 * t, math.sin(0.3 * t)) for t in range(21)],
                                                      robot=(0.37, 0.55, 0.315)))
    ev = iter(EVENTS)
    rej = [r for r, n in REJECTS.items() for _ in range(n)]
    for k in range(N):
        tn = k * 1_000_000
        rec.put(ct, tn, tick(k))
        for j in range(RX_PER_TICK + TX_PER_TICK):
            cid, ext = (0x100 + j, False) if j % 2 else (0x18FF0000 + j, True)
            data = bytes([(k + j + i) & 0xFF for i in range(j % 9 if j else 8)])
            rec.put(crx if j < RX_PER_TICK else ctx, tn, (k / 1000, cid, ext, data))
            frames.append((tn, cid, ext, data))
        if k % 3000 == 1000 and k < 17000:
            lvl, msg = next(ev)
            rec.put(ch["/events"], tn, R.log_message(tn, lvl, msg, name="ctl"))
        if k % 1000 == 7 and rej:
            rec.put(ch["/can/rejected"], tn, R.encode_reject((k / 1000, 0x7FF, False, b"\x00", rej.pop())))
        if k % 20 == 0 and k >= 50:
            X, Y = tick(k)[13:15]
            rec.put(ch["/robot/pose"], tn, R.pose_message(tn, X, Y, 0.1))
            rec.put(ch["/tf"], tn, R.transform_message(tn, X, Y, 0.1))
        if k % 4000 == 0:
            rec.set_stats(overruns=3, rejected=REJECTS)
        if k % 2000 == 0:
            while len(rec._q) > 20000:   # a synthetic producer outruns 1 kHz: keep the queue from filling
                import time
                time.sleep(0.005)
    rec.close()
    assert rec.dropped == 0
    with Recorder(truth, metadata={"rtctl": {"source": "sim"}}, threaded=False) as tr:
        c = tr.register("/sim/truth", encode=R.encode_truth)
        for h in range(2 * N):                      # 2 kHz plant, D 2 cm behind the reference in x
            t = h / 2000
            tr.put(c, h * 500_000, (t, 0, 0, 0, 0, 0, 0, 0.5 * t - 0.02, math.sin(0.3 * t), 0.5, 0.02, (0,) * 4, True))
    return {"path": str(path), "truth": str(truth), "frames": frames, "dir": d}


# ----------------------------------------------------------------------------- summary

def expected_tracking(pos, t, settle, thr=0.05):
    after = [e for e, ti in zip(pos, t) if ti >= settle]
    last_above = max(i for i, e in enumerate(pos) if e >= thr)
    return {"rms": math.sqrt(sum(e * e for e in after) / len(after)), "max": max(after),
            "settling": t[last_above + 1], "final": pos[-1]}


@pytest.mark.process
def test_summary_reports_the_known_numbers(run):
    out = subprocess.run([PY, "-m", "rtctl_log.main", "summary", run["path"], "--json"],
                         capture_output=True, text=True, check=True)
    s = json.loads(out.stdout)
    ks = range(50, N)
    # tracking over the ticks the law ran (RUNNING): not the waiting, stopping or stopped ones
    law = [k for k in ks if state(k) == "RUNNING"]
    t = [known(k)[0] for k in law]
    pos = [math.hypot(known(k)[1], known(k)[2]) for k in law]
    exp = expected_tracking(pos, t, SETTLE)
    tr = s["tracking"]
    assert tr["settle_s"] == SETTLE and tr["n"] == len(law) == 19800
    assert s["stop"]["state"] == "FAULT" and s["stop"]["t"] == pytest.approx(19.9)
    assert tr["rms_m"] == pytest.approx(exp["rms"], rel=1e-12)
    assert tr["max_m"] == pytest.approx(exp["max"], rel=1e-12)
    assert tr["settling_time_s"] == pytest.approx(exp["settling"], abs=1e-12)
    assert tr["final_m"] == pytest.approx(exp["final"], rel=1e-12)
    # and against the analytic values: sqrt(0.01^2/2 + 0.005^2/2) once exp(-t) has died out
    assert tr["rms_m"] == pytest.approx(math.sqrt(0.01 ** 2 / 2 + 0.005 ** 2 / 2), rel=3e-3)   # 14.9 periods
    tq = s["torque"]
    motors = np.array([known(k)[3] for k in range(N)])
    assert tq["peak_abs_nm"] == pytest.approx(list(np.abs(motors).max(axis=0)), rel=1e-12)
    assert tq["peak_abs_nm"][3] == 125.0
    assert tq["saturated_fraction"] == pytest.approx(len(SAT) / N)
    wake = np.array([(k % 1000) * 1e-6 for k in ks])
    w = s["timing"]["wake_lateness_s"]
    assert w["n"] == N - 50 and w["max"] == pytest.approx(999e-6)
    assert [w["p50"], w["p99"], w["p99_9"]] == pytest.approx(list(np.percentile(wake, [50, 99, 99.9])))
    assert s["timing"]["compute_s"]["max"] == pytest.approx(1e-4 + 6e-6)
    assert s["timing"]["overruns"] == 3
    ev = s["events"]
    assert ev["by_level"] == {"INFO": 3, "WARNING": 2, "ERROR": 1}
    assert [(f["level"], f["message"]) for f in ev["faults"]] == [("ERROR", "estimate stale")]
    assert ev["faults"][0]["t"] == pytest.approx(13.0)
    assert [(c["from"], c["to"], c["t"]) for c in ev["state_changes"]] == [
        (None, "INIT", 0.0), ("INIT", "WAIT_ESTIMATE", 0.05), ("WAIT_ESTIMATE", "RUNNING", 0.1),
        ("RUNNING", "FAULT", 19.9), ("FAULT", "STOPPED", 19.95)]
    assert ev["ticks_by_state"]["FAULT"] == 50
    c = s["can"]
    assert (c["rx"], c["tx"]) == (RX_PER_TICK * N, TX_PER_TICK * N)
    assert c["rejected"] == REJECTS and c["rejected_stats"] == REJECTS
    assert c["bus_load_pct"] == pytest.approx(100 * 5 * N * 135 / ((N - 1) / 1000) / 1e6)
    assert s["log"]["dropped_records"] == 0 and not s["truncated"] and s["missing_ticks"] == 0
    assert s["ticks"] == N and s["rate_hz"] == pytest.approx(1000)
    assert s["tracking_truth"] is None


@pytest.mark.process
def test_summary_against_truth_and_settle_override(run):
    s = summarize(run["path"], truth=run["truth"], settle=1.0, threshold=0.1)
    tt = s["tracking_truth"]
    assert tt["rms_m"] == pytest.approx(0.02, abs=1e-9) and tt["max_m"] == pytest.approx(0.02, abs=1e-9)
    # from the first tick the law ran (0.1 s: before it, waiting for an estimate)
    assert tt["final_m"] == pytest.approx(0.02, abs=1e-9) and tt["settling_time_s"] == pytest.approx(0.1)
    assert s["tracking"]["settle_s"] == 1.0 and s["tracking"]["threshold_m"] == 0.1
    text = subprocess.run([PY, "-m", "rtctl_log.main", "summary", run["path"], "--truth", run["truth"]],
                          capture_output=True, text=True, check=True).stdout
    assert "tracking (truth)" in text and "ERROR" in text and "RUNNING -> FAULT" in text


def test_info_and_compare(run, capsys):
    assert cli.main(["info", run["path"], "--json"]) == 0
    i = json.loads(capsys.readouterr().out)
    counts = {t["topic"]: (t["schema"], t["count"]) for t in i["topics"]}
    assert counts["/rtctl/tick"] == ("rtctl.Tick", N)
    assert counts["/can/tx"] == ("rtctl.CanFrame", TX_PER_TICK * N)
    assert counts["/events"] == ("foxglove.Log", len(EVENTS))
    assert not i["truncated"] and i["duration_s"] == pytest.approx((N - 1) / 1000)
    assert i["metadata"]["rtctl"]["scenario"] == "synthetic"
    assert [a["name"] for a in i["attachments"]] == ["atrv2.dbc", "terrain.json"]
    assert cli.main(["compare", run["path"], run["path"]]) == 0
    table = capsys.readouterr().out
    assert "pos RMS [mm]" in table and table.count("run.mcap") == 2
    assert cli.main(["compare", run["path"], run["path"], "--json"]) == 0
    assert len(json.loads(capsys.readouterr().out)) == 2


# ----------------------------------------------------------------------------- export

def test_csv_export(run):
    out = run["dir"] / "csv"
    written = export_csv(run["path"], str(out))
    assert {p.split("/")[-1] for p in written} >= {"rtctl_tick.csv", "can_rx.csv", "events.csv", "reference.csv"}
    import csv
    with open(out / "rtctl_tick.csv") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == N
    assert {"log_time_ns", "error.pos_norm", "motor_torque[3]", "ctrl.stabilizer[2]", "ref.jy"} <= set(rows[0])
    r = rows[1234]
    assert int(r["log_time_ns"]) == 1234 * 1_000_000
    assert float(r["motor_torque[1]"]) == known(1234)[3][1]
    assert r["saturated"] == "false" and rows[2100]["saturated"] == "true"
    assert rows[0]["error.pos_norm"] == ""                       # null -> empty cell
    assert flatten({"a": {"b": [1, {"c": 2}]}}) == {"a.b[0]": 1, "a.b[1].c": 2}


def test_csv_export_pads_when_fields_appear(tmp_path):
    p = tmp_path / "grow.mcap"
    with Recorder(p, metadata={"rtctl": {"source": "sim"}}, threaded=False) as rec:
        c = rec.register("/rtctl/stats", schema_name="rtctl.Stats")
        rec.put(c, 1, {"t": 0.0, "dropped_records": 0})
        rec.put(c, 2, {"t": 0.1, "dropped_records": 0, "overruns": 2})
    export_csv(str(p), str(tmp_path / "o"))
    lines = (tmp_path / "o" / "rtctl_stats.csv").read_text().splitlines()
    assert lines[0].startswith("log_time_ns,t,dropped_records") and "overruns" in lines[0]
    assert len({len(x.split(",")) for x in lines}) == 1


def _start_epoch_ns(path):
    return int(json.loads(subprocess.run([PY, "-m", "rtctl_log.main", "info", path, "--json"], capture_output=True,
                                         text=True, check=True).stdout)["metadata"]["rtctl"]["start_epoch_ns"])


def test_candump_export_reads_back(run):
    """Epoch time as candump -L writes it: the synthetic run's clock counts from 0 at the start
    (as a simulated one does), so its frames are placed from the start's wall-clock time."""
    out = run["dir"] / "can.log"
    n = export_candump(run["path"], str(out), iface="vcan1")
    frames = sorted(run["frames"], key=lambda f: f[0])
    assert n == len(frames)
    start = _start_epoch_ns(run["path"])
    first = out.read_text().splitlines()[0]
    assert first == f"({start // 10**9:010d}.{start % 10**9 // 1000:06d}) vcan1 18FF0000#0001020304050607"
    got = list(can.io.CanutilsLogReader(str(out)))
    assert len(got) == len(frames)
    for m, (tn, cid, ext, data) in zip(got, frames):
        assert (m.arbitration_id, m.is_extended_id, bytes(m.data), m.channel) == (cid, ext, data, "vcan1")
        assert m.timestamp == pytest.approx((start + tn) / 1e9, abs=2e-6)
    assert export_candump(run["path"], str(out), topics=["/can/tx"]) == TX_PER_TICK * N


def test_candump_time_bases(tmp_path, capsys):
    """A real-time run's log (CLOCK_MONOTONIC) maps through the metadata's pair; a log without
    the start in its metadata (older) ends at the file's modification time, and says so."""
    import time
    p = tmp_path / "rt.mcap"
    with Recorder(p, metadata={"rtctl": {"source": "run"}}, threaded=False) as rec:
        c = rec.register("/can/tx", encode=R.encode_can)
        mono = time.monotonic_ns()
        rec.put(c, mono, (0.0, 0x123, False, b"\x01"))
    start = _start_epoch_ns(str(p))
    meta = json.loads(subprocess.run([PY, "-m", "rtctl_log.main", "info", str(p), "--json"], capture_output=True,
                                     text=True, check=True).stdout)["metadata"]["rtctl"]
    export_candump(str(p), str(tmp_path / "rt.log"))
    line = (tmp_path / "rt.log").read_text()
    t = start + mono - int(meta["start_monotonic_ns"])
    assert line == f"({t // 10**9:010d}.{t % 10**9 // 1000:06d}) can0 123#01\n"
    assert abs(t - time.time_ns()) < 60 * 10**9
    old = tmp_path / "old.mcap"
    with open(old, "wb") as f:                       # as written before the start was recorded
        w = Writer(f)
        w.start(profile="rtctl", library="rtctl.recorder")
        w.add_metadata("rtctl", {"source": "sim"})
        cid = w.register_channel("/can/rx", "json", w.register_schema("rtctl.CanFrame", "jsonschema", b"{}"))
        for k in range(3):
            w.add_message(cid, k * 10**9, R.dumps(R.encode_can((k, 0x1, False, b""))), k * 10**9)
        w.finish()
    mtime = os.stat(old).st_mtime_ns
    capsys.readouterr()
    assert cli.main(["export", str(old), "--candump", str(tmp_path / "old.log")]) == 0
    assert "modification time" in capsys.readouterr().err
    stamps = [float(x.split()[0][1:-1]) for x in (tmp_path / "old.log").read_text().splitlines()]
    assert stamps == pytest.approx([(mtime - 2 * 10**9 + k * 10**9) / 1e9 for k in range(3)], abs=2e-6)


@pytest.mark.skipif(shutil.which("log2asc") is None, reason="can-utils log2asc not installed (apt-get install can-utils)")
@pytest.mark.process
def test_candump_export_converts_with_log2asc(run):
    log = run["dir"] / "can2.log"
    asc = run["dir"] / "can2.asc"
    export_candump(run["path"], str(log))
    subprocess.run(["log2asc", "-I", str(log), "-O", str(asc), "can0"], check=True)
    text = asc.read_text()
    assert text.count("base hex  timestamps absolute") == 1 and text.startswith("date "), "one header"
    got = list(can.io.ASCReader(str(asc)))
    frames = sorted(run["frames"], key=lambda f: f[0])
    assert len(got) == len(frames)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in got] == [(c, e, d) for _, c, e, d in frames]


# ----------------------------------------------------------------------------- plots

def png_size(path):
    head = open(path, "rb").read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR"
    return struct.unpack(">II", head[16:24])


def test_plots(run, tmp_path):
    written = plot(run["path"], str(tmp_path))
    names = {p.split("/")[-1]: fig for p, fig in written}
    # fig6: 2 axes; fig7: 3; fig8: map + colour bar (grid terrain); timing: wake + compute
    assert {k: len(f.axes) for k, f in names.items()} == {
        "fig6_errors.png": 2, "fig7_acceleration_torque.png": 3, "fig8_path.png": 2, "timing.png": 2}
    for p, _ in written:
        assert png_size(p) == (int(FIGSIZE[0] * DPI), int(FIGSIZE[1] * DPI))
    ax = names["fig8_path.png"].axes[0]
    outlines = [l for l in ax.lines if len(l.get_xdata()) == 5]
    assert len(outlines) >= 8, "stroboscopic robot outlines"


def test_plot_without_timing_or_terrain(tmp_path, capsys):
    p = tmp_path / "sim.mcap"
    with Recorder(p, metadata={"rtctl": {"source": "sim"}}, threaded=False) as rec:
        c = rec.register("/rtctl/tick", encode=R.encode_tick)
        for k in range(100, 3000):
            v = list(tick(k))
            v[3] = v[4] = None
            rec.put(c, k * 1_000_000, tuple(v))
    assert cli.main(["plot", str(p), "-o", str(tmp_path / "o")]) == 0
    printed = capsys.readouterr().out.split()
    assert [x.split("/")[-1] for x in printed] == ["fig6_errors.png", "fig7_acceleration_torque.png", "fig8_path.png"]


@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory):
    """`rtctl sim --log` of the circle: the enhanced variant on a payload plant (m 150.8, I 30),
    and the paper variant on the plain robot."""
    from rtctl.cli.main import main as rtctl_main
    d = tmp_path_factory.mktemp("sim")
    common = ["--set", "duration_s=8", "--set", "settle_s=4", "--json"]
    logs = {"enhanced": d / "enhanced.mcap", "paper": d / "paper.mcap"}
    assert rtctl_main(["sim", "circle", "--set", "controller.variant=enhanced", "--set", "plant.robot.m=150.8",
                       "--set", "plant.robot.I=30", *common, "--log", str(logs["enhanced"])]) == 0
    assert rtctl_main(["sim", "circle", *common, "--log", str(logs["paper"])]) == 0
    return {k: str(v) for k, v in logs.items()}


def _true_lines(ax):
    return [l for l in ax.lines if l.get_linestyle() == "--"]


def test_adaptation_figure_for_an_enhanced_sim_log_only(sim_logs, tmp_path, capsys):
    assert cli.main(["plot", sim_logs["enhanced"], "-o", str(tmp_path / "e")]) == 0
    printed = [x.split("/")[-1] for x in capsys.readouterr().out.split()]
    assert printed == ["fig6_errors.png", "fig7_acceleration_torque.png", "fig8_path.png", "adaptation.png"]
    figs = {p.split("/")[-1]: f for p, f in plot(sim_logs["enhanced"], str(tmp_path / "e"))}
    fig = figs["adaptation.png"]
    assert png_size(tmp_path / "e" / "adaptation.png") == (int(FIGSIZE[0] * DPI), int(FIGSIZE[1] * DPI))
    ax_m, ax_I, ax_mu, ax_fr = fig.axes
    assert len(fig.axes) == 4
    # the estimates start from the controller's model, the true lines are the plant's
    m_est = ax_m.lines[0].get_ydata()
    assert m_est[0] == 116.0 and abs(m_est[-1] / 150.8 - 1) < 0.10
    assert [list(l.get_ydata()) for l in _true_lines(ax_m)] == [[150.8, 150.8]]
    assert [list(l.get_ydata()) for l in _true_lines(ax_I)] == [[30.0, 30.0]]
    # the soil under G on the reference terrain: varying, within the grid's range
    for ax in (ax_mu, ax_fr):
        (line,) = _true_lines(ax)
        y = np.asarray(line.get_ydata())
        assert y.size > 100 and np.ptp(y) > 0 and np.all((y > 0) & (y < 1.5))
    assert cli.main(["plot", sim_logs["paper"], "-o", str(tmp_path / "p")]) == 0
    printed = [x.split("/")[-1] for x in capsys.readouterr().out.split()]
    assert printed == ["fig6_errors.png", "fig7_acceleration_torque.png", "fig8_path.png"]
    assert not (tmp_path / "p" / "adaptation.png").exists()


def test_adaptation_truth_from_another_log(sim_logs, run, tmp_path):
    """--truth: the plant's values from the simulator's log (a HIL run's firmware-sim --log);
    a log without /sim/truth carries no truth."""
    figs = {p.split("/")[-1]: f for p, f in plot(sim_logs["enhanced"], str(tmp_path), truth=sim_logs["paper"])}
    assert [list(l.get_ydata()) for l in _true_lines(figs["adaptation.png"].axes[0])] == [[116.0, 116.0]]
    with pytest.raises(LogError, match="no /sim/truth"):
        plot(sim_logs["enhanced"], str(tmp_path), truth=run["path"])


# ----------------------------------------------------------------------------- bad input

def _foreign(path):
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="x")
        sid = w.register_schema("std_msgs/String", "ros2msg", b"string data")
        cid = w.register_channel("/chatter", "cdr", sid)
        w.add_message(cid, 1, b"\x00\x01\x00\x00hello", 1)
        w.finish()


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory, run):
    d = tmp_path_factory.mktemp("bad")
    files = {"garbage": d / "garbage.mcap", "empty": d / "empty.mcap", "text": d / "notes.txt",
             "magic_only": d / "magic.mcap", "foreign": d / "foreign.mcap", "header_cut": d / "cut.mcap",
             "missing": d / "does_not_exist.mcap", "magic_garbage": d / "mg.mcap"}
    files["garbage"].write_bytes(np.random.default_rng(1).bytes(5000))
    files["empty"].write_bytes(b"")
    files["text"].write_text("not a log\n")
    files["magic_only"].write_bytes(b"\x89MCAP0\r\n")
    files["magic_garbage"].write_bytes(b"\x89MCAP0\r\n" + b"\x01" + struct.pack("<Q", 10 ** 12) + b"zz")
    _foreign(files["foreign"])
    files["header_cut"].write_bytes(open(run["path"], "rb").read()[:30])
    return files


@pytest.mark.parametrize("kind", ["garbage", "empty", "text", "magic_only", "foreign", "header_cut", "missing",
                                  "magic_garbage"])
@pytest.mark.parametrize("cmd", [["info"], ["summary", "--json"], ["plot", "-o", "{tmp}"], ["export", "--csv", "{tmp}"],
                                 ["export", "--candump", "{tmp}/x.log"], ["compare"]])
def test_bad_input_exits_2_with_one_line(bad_files, kind, cmd, tmp_path, capsys):
    argv = [cmd[0], str(bad_files[kind]), *(a.format(tmp=tmp_path) for a in cmd[1:])]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rtctl-log: error: ") and "\n" not in err and "Traceback" not in err


@pytest.mark.process
def test_bad_input_through_the_console_script(bad_files):
    for kind, needle in (("garbage", "not an MCAP file"), ("empty", "empty file"), ("foreign", "foreign MCAP"),
                         ("header_cut", "truncated beyond repair")):
        p = subprocess.run([PY, "-m", "rtctl_log.main", "summary", str(bad_files[kind])],
                           capture_output=True, text=True)
        assert p.returncode == 2 and needle in p.stderr and "Traceback" not in p.stderr, p.stderr
        assert len(p.stderr.strip().splitlines()) == 1


# ----------------------------------------------------------------------------- user mistakes (issue 14)

def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert err.startswith("rtctl-log: error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def test_plot_into_an_existing_file_is_not_blamed_on_the_log(run, tmp_path, capsys):
    f = tmp_path / "taken.png"
    f.write_bytes(b"mine")
    assert cli.main(["plot", run["path"], "-o", str(f)]) == 1
    err = _one_line(capsys)
    assert str(f) in err and "not a directory" in err and "unreadable" not in err
    assert f.read_bytes() == b"mine"


@pytest.mark.process
def test_plot_without_matplotlib_says_so(run, tmp_path):
    code = ("import sys; sys.modules['matplotlib'] = None\n"
            "from rtctl_log.main import main; sys.exit(main(sys.argv[1:]))")
    p = subprocess.run([PY, "-c", code, "plot", run["path"], "-o", str(tmp_path / "o")], capture_output=True, text=True)
    assert p.returncode == 1, p.stderr
    assert p.stderr.strip().splitlines() == [
        "rtctl-log: error: plot needs matplotlib, which is not installed here: pip install 'rtctl[plots]' "
        "(or pip install matplotlib)"]
    assert not (tmp_path / "o").exists()


def test_candump_of_a_log_without_can_leaves_out_as_it_was(tmp_path, capsys):
    p = tmp_path / "nocan.mcap"
    with Recorder(p, metadata={"rtctl": {"source": "sim"}}, threaded=False) as rec:
        c = rec.register("/rtctl/tick", encode=R.encode_tick)
        rec.put(c, 1, tick(100))
    out = tmp_path / "keep.log"
    out.write_text("(1700000000.000000) can0 123#01\n")
    for argv in (["export", str(p), "--candump", str(out)],
                 ["export", str(p), "--candump", str(out), "--topics", "/can/rx"]):
        assert cli.main(argv) == 2
        assert "/can/rx" in _one_line(capsys)
        assert out.read_text() == "(1700000000.000000) can0 123#01\n"
    cut = tmp_path / "cut.mcap"                       # no summary: found out only after the pass
    cut.write_bytes(p.read_bytes()[:-200])
    assert cli.main(["export", str(cut), "--candump", str(out)]) == 2
    assert "no CAN topics" in _one_line(capsys) and out.read_text() == "(1700000000.000000) can0 123#01\n"
    assert sorted(os.listdir(tmp_path)) == ["cut.mcap", "keep.log", "nocan.mcap"]


def test_unknown_topics_are_an_error_listing_the_logs(run, tmp_path, capsys):
    out = tmp_path / "csv"
    assert cli.main(["export", run["path"], "--csv", str(out), "--topics", "/rtctl/tick", "/nope"]) == 2
    err = _one_line(capsys)
    assert "no topic /nope" in err and "/rtctl/tick" not in err.split("it has:")[0]
    assert all(t in err.split("it has:")[1] for t in ("/can/rx", "/can/tx", "/events", "/rtctl/tick"))
    assert not out.exists()
    assert cli.main(["export", run["path"], "--candump", str(tmp_path / "x.log"), "--topics", "/nope"]) == 2
    assert "/can/rx" in _one_line(capsys) and not (tmp_path / "x.log").exists()
    written = export_csv(run["path"], str(out), ["/events"])
    assert list(written.values()) == [len(EVENTS)] and os.listdir(out) == ["events.csv"]


def test_outputs_that_cannot_be_written_are_named(run, tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    for argv in (["export", run["path"], "--csv", str(f)], ["export", run["path"], "--candump", str(tmp_path)],
                 ["export", run["path"], "--candump", str(tmp_path / "no" / "dir" / "x.log")],
                 ["plot", run["path"], "-o", str(f / "sub")]):
        assert cli.main(argv) == 1, argv
        err = _one_line(capsys)
        assert "unreadable" not in err and run["path"] not in err, err
    assert f.read_text() == "x" and sorted(os.listdir(tmp_path)) == ["file"]


@pytest.mark.process
def test_ctrl_c_and_a_closed_pipe_end_quietly(run):
    p = subprocess.Popen([PY, "-m", "rtctl_log.main", "summary", run["path"], "--progress"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    first = p.stderr.read(1)                       # the progress bar: the pass has begun
    assert first == b"\r"
    p.send_signal(signal.SIGINT)
    err = p.stderr.read().decode()
    assert p.wait(timeout=60) == 130 and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    r, w = os.pipe()
    os.close(r)                                    # nobody will read: every write fails (EPIPE)
    try:
        p = subprocess.run([PY, "-m", "rtctl_log.main", "summary", run["path"]], stdout=w, stderr=subprocess.PIPE,
                           text=True, timeout=120)
    finally:
        os.close(w)
    assert p.returncode == 0 and p.stderr == ""
    p = subprocess.run(["bash", "-c", f"set -o pipefail; {PY} -m rtctl_log.main info {run['path']} | head -1"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0 and p.stderr == "" and p.stdout.startswith(run["path"])


def test_logs_written_with_nulls_read_as_before(tmp_path):
    """A log from before absent values were left out (null for None and NaN, in objects and
    arrays) gives the same summary, plot columns and CSV cells as today's log of the same ticks."""
    import orjson
    ks = range(40, 1500)                              # INIT ticks (no estimate) and RUNNING ones
    new, old = tmp_path / "new.mcap", tmp_path / "old.mcap"
    with Recorder(new, metadata={"rtctl": {"source": "sim", "settle_s": "0.5"}}, threaded=False) as rec:
        c = rec.register("/rtctl/tick", encode=R.encode_tick)
        for k in ks:
            rec.put(c, k * 1_000_000, tick(k))
    with open(old, "wb") as f:
        w = Writer(f)
        w.start(profile="rtctl", library="rtctl.recorder")
        w.add_metadata("rtctl", {"source": "sim", "settle_s": "0.5"})
        cid = w.register_channel("/rtctl/tick", "json", w.register_schema("rtctl.Tick", "jsonschema", b"{}"))
        for k in ks:
            d = R.encode_tick(tick(k))
            d.setdefault("wake_lateness_s", None)
            if d["motor_torque"][0] != d["motor_torque"][0]:
                d["motor_torque"] = [None] * 4
            data = orjson.dumps(d)                    # NaN -> null, None -> null: the old encoding
            assert b"null" in data or k >= 50
            w.add_message(cid, k * 1_000_000, data, k * 1_000_000)
        w.finish()
    s_new, s_old = summarize(str(new)), summarize(str(old))
    for s in (s_new, s_old):
        s.pop("file"), s["log"].pop("topics"), s["log"].pop("stats_seen"), s["log"].pop("dropped_records")
    # tracking over the RUNNING ticks only (100..1499): not the INIT and WAIT_ESTIMATE ones
    assert s_new == s_old and s_new["tracking"]["n"] == sum(state(k) == "RUNNING" for k in ks)
    from rtctl_log.plot import load
    a, b = load(str(new)), load(str(old))
    for k in ("t", "pos", "ex", "X", "m0", "wake"):
        np.testing.assert_array_equal(a[k], b[k])
    assert np.isnan(a["ex"][0]) and np.isnan(a["wake"][0]) and not np.isnan(a["ex"][-1])
    import csv
    rows = {}
    for p in (new, old):
        export_csv(str(p), str(tmp_path / p.stem))
        with open(tmp_path / p.stem / "rtctl_tick.csv") as f:
            rows[p.stem] = list(csv.DictReader(f))
    assert len(rows["new"]) == len(rows["old"]) == len(ks) and set(rows["new"][0]) == set(rows["old"][0])
    assert rows["new"] == rows["old"]          # the same cells (dicts: column order aside)


def test_a_stopped_run_is_drawn_and_summed_over_the_ticks_the_law_ran(run):
    """Issue 14: the waiting and stopped ticks carry zeros; they are neither drawn (no line back
    to the origin) nor in the RMS, and the stop is named with its time."""
    from rtctl_log.plot import fig6, load
    d = load(run["path"])
    law = np.array([state(k) == "RUNNING" for k in range(N)])
    assert np.isnan(d["pos"][~law]).all() and np.isnan(d["rx"][~law]).all() and np.isfinite(d["pos"][law]).all()
    assert [c[2] for c in d["changes"]] == ["INIT", "WAIT_ESTIMATE", "RUNNING", "FAULT", "STOPPED"]
    fig = fig6(d)
    xs = [line.get_xdata()[0] for line in fig.axes[0].get_lines() if len(line.get_xdata()) == 2]
    assert pytest.approx(19.9) in xs             # the fault, marked
    text = subprocess.run([PY, "-m", "rtctl_log.main", "summary", run["path"]], capture_output=True, text=True,
                          check=True).stdout
    assert "stopped: FAULT at 19.900 s" in text
