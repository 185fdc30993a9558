"""Real can-utils as independent peers of our nodes on SocketCAN vcan0 (issue 4).

- `candump -L` records a lock-step run; every recorded frame decodes with the DBC through
  cantools (an independent decoder), and `canplayer` replays the record onto the bus with the
  same frames;
- `cangen` floods the bus with random frames while the controller runs: it keeps tracking and
  counts them as rejected.

These need vcan0: natively, or inside the VM of tools/vcan_qemu.sh (CI runs them there).
"""
import shutil
import subprocess
import textwrap

import can
import cantools
import pytest

from firmware_sim.config import load_scenario
from firmware_sim.sim import simulate

from conftest import CONFIG, SCENARIOS
from hil import HAS_VCAN, Run, wait_for

pytestmark = [pytest.mark.vcan, pytest.mark.skipif(not HAS_VCAN, reason="no vcan0 here (tools/vcan_qemu.sh boots a kernel with one)"),
              pytest.mark.skipif(shutil.which("candump") is None, reason="can-utils not installed")]


def short_paper(tmp_path, seconds=2.0, extra=""):
    """The paper scenario, shortened (the VM runs everything under software emulation)."""
    p = tmp_path / "short.yaml"
    p.write_text(textwrap.dedent(f"""
        name: short-paper
        duration_s: {seconds}
        settle_s: 1.0
        robot: {SCENARIOS}/../robot/atrv2.yaml
        controller: {SCENARIOS}/../controller/paper.yaml
        trajectory: {SCENARIOS}/../trajectories/paper.yaml
        terrain: {SCENARIOS}/../terrain/reference.yaml
        initial: {{X: 0.0, Y: 0.0, theta_deg: 10.0, vx: 0.5, vy: 0.5, w: -2.2, xi: 0.0}}
        firmware: {{lockstep_timeout_s: 5.0}}
    """) + extra)
    return str(p)


def start_candump(path):
    """candump -L into a file; returns once it provably records (probe frames)."""
    fh = open(path, "w")
    # line-buffered, so that what candump has seen is in the file when we look
    proc = subprocess.Popen(["stdbuf", "-oL", "candump", "-r", str(1 << 23), "-L", "vcan0"], stdout=fh, stderr=subprocess.DEVNULL)
    bus = can.Bus(interface="socketcan", channel="vcan0", ignore_config=True)
    try:
        def seen():
            bus.send(can.Message(arbitration_id=0x7FF, data=b"\x01", is_extended_id=False))
            fh.flush()
            return "7FF#01" in open(path).read()
        wait_for(seen, 20, "candump to start")
    finally:
        bus.shutdown()
    return proc, fh


def test_candump_record_decodes_with_the_dbc_and_replays(tmp_path):
    log = tmp_path / "run.log"
    dump, fh = start_candump(log)
    try:
        run = Run(tmp_path, short_paper(tmp_path), "socketcan")
        ctl, sim = run.wait(timeout=600)
    finally:
        dump.terminate()
        dump.wait(timeout=10)
        fh.close()
    assert sim["ended"] == "complete" and ctl["fault"] == "NONE"
    frames = [m for m in can.io.CanutilsLogReader(str(log)) if m.arbitration_id != 0x7FF]
    assert len(frames) > 5 * 1000            # 1000 ticks: sync, 4 estimates, 4 torques, status ...
    db = cantools.database.load_file(str(CONFIG / "atrv2.dbc"))
    ids = {m.frame_id for m in db.messages}
    names = set()
    for f in frames:
        assert f.arbitration_id in ids
        msg = db.get_message_by_frame_id(f.arbitration_id)
        decoded = msg.decode(f.data, decode_choices=False)   # raises on a malformed frame
        names.add(msg.name)
        if msg.name.startswith("TorqueCmd"):
            assert abs(decoded["Torque"]) <= 125.0
    assert {"Sync", "TorqueCmd1", "TorqueCmd4", "EstimateX", "EstimateTime", "CtrlStatus"} <= names
    # replay (the first 500 frames of) the record with canplayer, one every 2 ms (paced, so that
    # candump under software emulation keeps up), and see the same frames come back
    part = tmp_path / "part.log"
    part.write_text("".join([line for line in open(log) if "7FF#" not in line][:500]))
    replay = tmp_path / "replay.log"
    dump2, fh2 = start_candump(replay)
    try:
        subprocess.run(["canplayer", "-t", "-g", "2", "-I", str(part)], check=True, timeout=300)
        seen = lambda: sum("7FF#" not in line for line in open(replay))  # noqa: E731
        try:
            wait_for(lambda: seen() >= 500, 120, "the replay to be recorded")
        except AssertionError:
            raise AssertionError(f"canplayer's replay: {seen()} of 500 frames recorded by candump") from None
    finally:
        dump2.terminate()
        dump2.wait(timeout=10)
        fh2.close()
    got = [(m.arbitration_id, bytes(m.data)) for m in can.io.CanutilsLogReader(str(replay)) if m.arbitration_id != 0x7FF]
    want = [(m.arbitration_id, bytes(m.data)) for m in frames[:500]]
    assert got == want


def test_cangen_flood_is_rejected_while_tracking_goes_on(tmp_path):
    flood = subprocess.Popen(["cangen", "vcan0", "-g", "2", "-I", "r", "-L", "8", "-D", "r"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        run = Run(tmp_path, short_paper(tmp_path, seconds=2.0), "socketcan")
        ctl, sim = run.wait(timeout=600)
    finally:
        flood.terminate()
        flood.wait(timeout=10)
    assert sim["ended"] == "complete"
    assert ctl["state"] == "RUNNING" and ctl["fault"] == "NONE", (run.ctl_lag_s, run.ctl_sigterm, ctl, run.ctl_err[-3000:])
    assert ctl["rejected"].get("unknown_id", 0) > 100            # the flood, counted
    ref = simulate(load_scenario(short_paper(tmp_path, seconds=2.0)), wire=True)
    # tracking as without the flood (to 2 mm: measured 0.3 mm; a random frame that lands on one
    # of our IDs is rejected, but the nodes then wait for the next frame of that ID)
    assert abs(sim["rms_error_m"] - ref.rms_error_m) < 0.002, (sim, ref.rms_error_m)
