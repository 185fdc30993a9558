"""Bad input and faults give one clear line and lose nothing (issue 14, part 7).

Each case as a user meets it, through the commands themselves: an unknown interface or scenario,
a bus that will not open, an output path that cannot be written (nothing is touched before the
work that writes it can succeed), Ctrl-C and a closed stdout (quiet, exit 130 and 141), a sweep
spec that only a real run would refuse, a log that cannot be written on the robot (logging off
at start, a warning at the moment a write fails, the summary still printed, exit 4), and a
stray datagram on the udp_multicast port (counted and dropped by every node). Processes on
udp_multicast get an ff11: group and a port of their own (hop limit 0).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from conftest import ROOT, free_udp_port, unique_group

pytestmark = pytest.mark.process      # each test runs a command

RTCTL = [sys.executable, "-m", "rtctl.cli.main"]
FIRMWARE_SIM = [sys.executable, "-m", "firmware_sim.cli"]
ENV = dict(os.environ, PYTHONUNBUFFERED="1")
TIMEOUT = 120       # generous: only bounds a failing test


def run(cmd, *args, cwd=ROOT, timeout=TIMEOUT):
    return subprocess.run([*cmd, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout, env=ENV)


def one_line(err: str) -> str:
    """The one line a bad input gives: no traceback, nothing else (but the scenario's own
    warnings, e.g. the paper trajectory's peak speed, which firmware-sim prints as it loads)."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith(("warning: ", "firmware-sim: warning: "))]
    assert len(lines) == 1, err
    return lines[0]


def udp_args(group=None, port=None):
    return ["--interface", "udp_multicast", "--channel", group or unique_group(),
            "--set", f"bus.extra.port={port or free_udp_port()}"]


def wait_for(predicate, timeout: float, what: str, proc=None):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process ended ({proc.returncode}) before {what}: {proc.stderr.read()[-2000:]}")
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def chunk_written(path: Path) -> bool:
    """The MCAP file at ``path`` has its first chunk (the run's records, after the header,
    metadata and attachments): the command is past its set-up and running."""
    try:
        data = path.read_bytes()
    except OSError:
        return False
    pos = 8                                     # the magic
    while pos + 9 <= len(data):
        op, length = data[pos], struct.unpack_from("<Q", data, pos + 1)[0]
        if op == 0x06:                          # Chunk
            return True
        pos += 9 + length
    return False


def popen(cmd, *args, cwd=ROOT):
    return subprocess.Popen([*cmd, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
                            env=ENV, start_new_session=True)


def interrupt(p) -> tuple[str, str]:
    """Ctrl-C as a terminal sends it: SIGINT to the whole process group."""
    os.killpg(p.pid, signal.SIGINT)
    return p.communicate(timeout=TIMEOUT)


def closed_log(path: Path) -> bool:
    """Closed cleanly: a summary and an index read back (python-mcap), the footer's magic at the end."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    return summary is not None and path.read_bytes().endswith(b"\x89MCAP0\r\n")


# ------------------------------------------------------------------ the bus


def test_run_unknown_interface_names_it_and_lists_the_known_ones():
    p = run(RTCTL, "run", "paper", "--interface", "nosuchbus", "--no-log")
    line = one_line(p.stderr)
    assert p.returncode == 2 and line.startswith("error: --interface 'nosuchbus': no such python-can interface")
    assert all(name in line for name in can.interfaces.VALID_INTERFACES)
    p = run(FIRMWARE_SIM, "paper", "--interface", "nosuchbus")
    assert p.returncode == 2 and "nosuchbus" in one_line(p.stderr) and "udp_multicast" in p.stderr


def _has_socketcan() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except (OSError, AttributeError):
        return False
    return True


@pytest.mark.skipif(_has_socketcan(), reason="this kernel has SocketCAN: the case is a kernel without it")
@pytest.mark.parametrize("cmd", ["rtctl", "firmware-sim"])
def test_socketcan_absent_names_the_bus_and_what_to_use_instead(cmd, tmp_path):
    existing = tmp_path / "kept.mcap"
    existing.write_bytes(b"an earlier flight record")
    args = ["paper", "--interface", "socketcan", "--channel", "can0", "--log", str(existing)]
    p = run(RTCTL, "run", *args) if cmd == "rtctl" else run(FIRMWARE_SIM, *args)
    line = one_line(p.stderr)
    assert p.returncode == 2
    assert "cannot open bus socketcan can0: this kernel has no SocketCAN" in line
    assert "--interface udp_multicast" in line and "ff11:" in line and "tools/vcan_qemu.sh" in line
    assert existing.read_bytes() == b"an earlier flight record"      # not touched: nothing could run


# ------------------------------------------------------------------ scenarios and outputs


@pytest.mark.parametrize("cmd", [["rtctl", "sim"], ["rtctl", "run"], ["firmware-sim"]])
@pytest.mark.parametrize("name, says", [("nosuch", "nosuch: no such file and no shipped scenario"),
                                        ("nosuch.yaml", "nosuch.yaml: no such file (the shipped scenarios go by name")])
def test_unknown_scenario_lists_the_shipped_ones(cmd, name, says):
    from rtctl.resources import scenario_names
    argv = [*(RTCTL if cmd[0] == "rtctl" else FIRMWARE_SIM), *cmd[1:]]
    p = run(argv, name, "--interface", "udp_multicast") if "sim" not in cmd else run(argv, name)
    line = one_line(p.stderr)
    assert p.returncode == 2 and line.startswith(f"{'firmware-sim: ' if cmd[0] == 'firmware-sim' else ''}error: {says}")
    assert all(name in line for name in scenario_names())


def test_sim_log_in_a_missing_directory_is_one_line_before_any_run(tmp_path):
    p = run(RTCTL, "sim", "paper", "--log", "/no/such/dir/x.mcap")
    assert p.returncode == 2 and one_line(p.stderr) == \
        "error: --log /no/such/dir/x.mcap: no such directory /no/such/dir/ (create it first)"
    assert p.stdout == ""                   # no summary: nothing ran
    p = run(RTCTL, "sim", "paper", "--log", str(tmp_path))
    assert p.returncode == 2 and "is a directory" in one_line(p.stderr)
    p = run(RTCTL, "demo", "--truth", "/no/such/dir/t.mcap")
    assert p.returncode == 2 and one_line(p.stderr).startswith("error: --truth /no/such/dir/t.mcap: no such directory")
    p = run(FIRMWARE_SIM, "paper", "--log", "/no/such/dir/x.mcap", *udp_args())
    assert p.returncode == 2 and one_line(p.stderr).startswith("firmware-sim: error: --log /no/such/dir/x.mcap")


def test_config_errors_leave_an_existing_output_as_it_was(tmp_path):
    existing = tmp_path / "kept.mcap"
    existing.write_bytes(b"an earlier flight record")
    bad = ["--set", "controller.d0=0.9"]
    for argv in ([*RTCTL, "sim", "paper", *bad], [*RTCTL, "demo", *bad], [*RTCTL, "run", "paper", *bad],
                 [*RTCTL, "run", "paper", "--interface", "nosuchbus"], [*FIRMWARE_SIM, "paper", *bad]):
        p = run(argv, "--log", str(existing))
        assert p.returncode == 2 and "Traceback" not in p.stderr, (argv, p.stderr)
        assert existing.read_bytes() == b"an earlier flight record", argv


def test_sweep_bad_spec_or_out_creates_nothing(tmp_path):
    spec = tmp_path / "bad.yaml"
    spec.write_text("scenario: paper\nbogus: 1\naxes:\n  delay_s: [0, 0.1]\n")
    out = tmp_path / "a" / "b"
    p = run(RTCTL, "sweep", str(spec), "--out", str(out))
    assert p.returncode == 2 and "bogus" in one_line(p.stderr) and not (tmp_path / "a").exists()
    # an --out that cannot be made: refused before the points run, not after
    blocker = tmp_path / "file"
    blocker.write_text("mine")
    p = run(RTCTL, "sweep", "smoke", "--out", str(blocker / "out"), "--workers", "1")
    assert p.returncode == 2 and one_line(p.stderr).startswith(f"error: --out {blocker / 'out'}: ")
    assert blocker.read_text() == "mine" and "points in" not in p.stderr


@pytest.mark.parametrize("spec, why", [
    ("axes:\n  controller.nonsense: [1, 2]\n", "controller.nonsense"),       # an unknown key
    ("axes:\n  controller.rate_hz: [-5, 500]\n", "rate_hz"),                 # a bad value
    ("axes:\n  duration_s: [3, 20]\n  settle_s: [1, 10]\n", "point 1"),      # only one point's combination
    ("scenario: broken.yaml\naxes:\n  delay_s: [0, 0.1]\n", "broken.yaml"),  # a scenario that does not load
])
def test_sweep_dry_run_on_nonsense_is_an_error(tmp_path, spec, why):
    (tmp_path / "broken.yaml").write_text("controller: {rate_hz: fast}\n")
    if not spec.startswith("scenario:"):
        spec = "scenario: paper\nmode: grid\n" + spec
    (tmp_path / "spec.yaml").write_text(spec)
    p = run(RTCTL, "sweep", str(tmp_path / "spec.yaml"), "--dry-run", cwd=tmp_path)
    assert p.returncode == 2 and why in one_line(p.stderr) and p.stdout == ""
    assert sorted(x.name for x in tmp_path.iterdir()) == ["broken.yaml", "spec.yaml"]


def test_sweep_dry_run_of_a_good_spec_lists_its_points():
    p = run(RTCTL, "sweep", "smoke", "--dry-run")
    assert p.returncode == 0 and len(p.stdout.splitlines()) == 8 and "Traceback" not in p.stderr


# ------------------------------------------------------------------ Ctrl-C and closed pipes


@pytest.mark.parametrize("command", ["sim", "demo"])
def test_ctrl_c_ends_quietly_and_closes_the_logs(tmp_path, command):
    log = tmp_path / "run.mcap"
    args = ["sim", "paper", "--log", str(log)] if command == "sim" else \
        ["demo", "--log", str(log), "--truth", str(tmp_path / "truth.mcap")]
    p = popen(RTCTL, *args)
    wait_for(lambda: chunk_written(log), 60, "the run's first chunk", p)
    out, err = interrupt(p)
    assert p.returncode == 130 and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert out == ""                        # no summary of a run that did not end
    for f in tmp_path.glob("*.mcap"):       # what was recorded is kept, each file closed
        assert closed_log(f), f


def _children(pid: int) -> list[int]:
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def _ignores_sigint(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    ign = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigIgn:")), 16)
    return bool(ign & (1 << (signal.SIGINT - 1)))


def _gone(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[1][0] in "ZX"
    except OSError:
        return True


def test_ctrl_c_in_a_sweep_stops_its_workers_and_writes_nothing(tmp_path):
    out = tmp_path / "out"
    p = popen(RTCTL, "sweep", "smoke", "--workers", "2", "--out", str(out))
    workers = wait_for(lambda: len(_children(p.pid)) >= 2 and all(map(_ignores_sigint, _children(p.pid)))
                       and _children(p.pid), 60, "two workers, running", p)
    _, err = interrupt(p)
    assert p.returncode == 130 and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    wait_for(lambda: all(map(_gone, workers)), 10, "the workers to end")
    assert not out.exists()


@pytest.mark.parametrize("args", [["sim", "paper", "--set", "duration_s=12"],
                                  ["sim", "paper", "--set", "duration_s=12", "--json"]])
def test_closed_stdout_ends_quietly(args):
    """``rtctl sim paper | head -1`` where head has gone before the summary is written."""
    p = popen(RTCTL, *args)
    p.stdout.close()                        # the reader is gone before a byte is written
    err = p.stderr.read()
    assert p.wait(timeout=TIMEOUT) == 141 and err.strip() == "", err


def test_firmware_sim_closed_stdout_ends_quietly():
    p = popen(FIRMWARE_SIM, "paper", *udp_args(), "--start-timeout", "0.5", "--json")
    p.stdout.close()
    err = p.stderr.read()
    assert p.wait(timeout=TIMEOUT) == 141 and "Traceback" not in err, err


# ------------------------------------------------------------------ the robot's flight record


def _stats(out: str) -> dict:
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.parametrize("log", ["/no/such/dir/x.mcap", "/dev/full"])
def test_run_with_an_unusable_log_runs_with_logging_off(log):
    p = run(RTCTL, "run", "paper", *udp_args(), "--duration", "0.5", "--log", log, "--json")
    assert p.returncode == 4, p.stderr
    assert "Traceback" not in p.stderr
    assert f"warning: flight record {log}: cannot write" in p.stderr and "running with logging off" in p.stderr
    stats = _stats(p.stdout)
    assert stats["log"] is None and "logging off" in stats["log_error"] and stats["ticks"] > 0
    assert stats["fault"] == "NONE"
    assert Path("/dev/full").exists()


def _mount_tmpfs(d: Path, size: str):
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    return d


def fill(d: Path) -> None:
    """Fill the file system of ``d`` to the last byte."""
    with open(d / "filler", "wb", buffering=0) as f:
        block = b"\0" * 4096
        try:
            while True:
                f.write(block)
        except OSError:
            pass
        try:
            while True:
                f.write(b"\0")
        except OSError:
            pass


@pytest.fixture
def small_fs(tmp_path):
    """A 4 MB tmpfs to fill up (root only)."""
    d = _mount_tmpfs(tmp_path / "small", "4m")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=False)


@pytest.fixture
def tiny_fs(tmp_path):
    """A 64 kB tmpfs: too small for a log's header and attachments (root only)."""
    d = tmp_path / "tiny"
    d.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", str(d)], check=False)


def test_run_disk_full_warns_at_once_goes_on_and_exits_4(small_fs):
    log = small_fs / "run.mcap"
    p = popen(RTCTL, "run", "paper", *udp_args(), "--log", str(log), "--json")
    wait_for(lambda: chunk_written(log), 60, "the run's first chunk", p)
    fill(small_fs)                          # the disk fills up during the run
    line = p.stderr.readline()              # the first line: the moment the next write failed
    assert line.startswith(f"warning: flight record {log}: write failed (OSError: [Errno 28]"), line
    assert p.poll() is None                 # ... said while the controller runs on
    out, err = interrupt(p)                 # SIGINT: its safe stop, then the summary
    assert p.returncode == 4 and "Traceback" not in err, err
    stats = _stats(out)
    assert stats["fault"] == "NONE" and stats["stop_requested"] and stats["log"] == str(log)
    assert stats["log_write_errors"] >= 1 and "No space left on device" in stats["log_error"]


# ------------------------------------------------------------------ stray datagrams


def _send_stray(group: str, port: int, n: int = 3) -> None:
    with socket.socket(socket.AF_INET6, socket.SOCK_DGRAM) as s:
        s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, 0)
        for i in range(n):
            s.sendto(b"not a CAN frame, just a datagram on the port %d" % i, (group, port))


@pytest.mark.parametrize("node", ["rtctl run", "firmware-sim"])
def test_stray_datagrams_are_counted_and_dropped_by_both_nodes(tmp_path, node):
    group, port = unique_group(), free_udp_port()
    log = tmp_path / "node.mcap"
    if node == "rtctl run":
        p = popen(RTCTL, "run", "paper", *udp_args(group, port), "--duration", "3", "--log", str(log), "--json")
    else:       # no controller answers: it gives up after --start-timeout (exit 1), not on the strays
        p = popen(FIRMWARE_SIM, "paper", *udp_args(group, port), "--start-timeout", "3", "--mode", "realtime",
                  "--log", str(log), "--json")
    wait_for(lambda: log.exists() and log.stat().st_size > 0, 60, "the node's log (its bus is open)", p)
    _send_stray(group, port)
    assert p.poll() is None                 # the strays reached a running node
    out, err = p.communicate(timeout=TIMEOUT)
    assert "Traceback" not in err and "CanOperationError" not in err, err
    stats = _stats(out)
    assert stats["stray_datagrams"] == 3
    if node == "rtctl run":
        assert p.returncode == 0 and stats["fault"] == "NONE" and stats["recv_failures"] == 0
    else:
        assert p.returncode == 1 and stats["ended"] == "start_timeout"


def test_simulators_on_a_full_disk_say_so_in_one_line(tiny_fs):
    """firmware-sim's --log that cannot take its header: refused before the run, nothing left
    behind; rtctl sim's log filling up mid-run: one line, what was written kept."""
    p = run(FIRMWARE_SIM, "paper", *udp_args(), "--start-timeout", "1", "--log", str(tiny_fs / "truth.mcap"))
    assert p.returncode == 2 and one_line(p.stderr) == \
        f"firmware-sim: error: --log {tiny_fs / 'truth.mcap'}: cannot write (No space left on device); nothing left behind"
    assert list(tiny_fs.iterdir()) == []
    p = run(RTCTL, "sim", "paper", "--log", str(tiny_fs / "sim.mcap"))
    assert p.returncode == 2 and one_line(p.stderr).startswith(
        f"error: --log {tiny_fs / 'sim.mcap'}: write failed (No space left on device)") and p.stdout == ""


@pytest.mark.parametrize("argv, codes", [
    ([*RTCTL, "run"], (0, 1, 2, 3, 4, 130, 141)),
    ([*RTCTL, "sim"], (0, 1, 2, 130, 141)),
    ([*RTCTL, "demo"], (0, 1, 2, 130, 141)),
    ([*RTCTL, "sweep"], (0, 1, 2, 130, 141)),
    (FIRMWARE_SIM, (0, 1, 2, 130, 141)),
])
def test_each_command_documents_its_exit_codes_in_its_help(argv, codes):
    import re
    p = run(argv, "--help")
    assert p.returncode == 0
    epilog = " ".join(p.stdout.split("Exit codes:", 1)[1].split())
    assert sorted(int(c) for c in re.findall(r"(?:^|[;,] )(\d+) ", epilog)) == sorted(codes), epilog
