"""`rtctl live` (issue 14, part 6): the passive listener and its Foxglove WebSocket server.

A client of our own on loopback speaks the Foxglove WebSocket protocol (serverInfo and advertise
in, subscribe out, binary message data frames, opcode 0x01: subscription id u32, log time u64,
payload). In-process, the view runs in a thread on python-can's ``virtual`` bus and the test
puts frames on the same bus with our Transmitter; across processes, the CLI on udp_multicast.
Every wait is on a condition with a generous deadline; silence is judged on a ManualClock.
"""
from __future__ import annotations

import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path

import can
import pytest

from conftest import ROOT, SCENARIOS, free_udp_port, unique_group
from hil import TRANSPORTS

pytest.importorskip("foxglove", reason="rtctl live needs foxglove-sdk (pip install 'rtctl[live]')")
ws_client = pytest.importorskip("websockets.sync.client", reason="the test's client needs websockets")

from rtctl.can.codec import Codec, ControllerState, Estimate, Transmitter  # noqa: E402
from rtctl.clock import NS, ManualClock  # noqa: E402
from rtctl.config import load_scenario  # noqa: E402
from rtctl.live import SCHEMAS, TOPICS, LiveServer, LiveView, schema  # noqa: E402
from rtctl.trajectory import make_trajectory  # noqa: E402

# what the Foxglove app offers; foxglove-sdk 0.30 picks foxglove.sdk.v1 (the same protocol, renamed)
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
WAIT = 10.0     # generous: the machine is shared


class FoxgloveClient:
    """A minimal Foxglove WebSocket client (the protocol's subset the view uses)."""

    def __init__(self, url: str):
        self._conn = ws_client.connect(url, subprotocols=SUBPROTOCOLS, proxy=None, open_timeout=WAIT,
                                       max_queue=4096, compression=None)
        self.ws = self._conn.__enter__()
        self.subprotocol = self.ws.subprotocol
        self.server_info = None
        self.channels: dict[str, dict] = {}     # topic -> advertised channel
        self.statuses: list[dict] = []          # op status / removeStatus
        self.subs: dict[int, str] = {}
        self.got: dict[str, list] = {}          # topic -> [(log_time, payload dict)]
        self._next_sub = 1
        self.wait_for(lambda: self.server_info is not None and len(self.channels) == len(TOPICS))

    def _read(self, timeout: float) -> bool:
        try:
            m = self.ws.recv(timeout=timeout)
        except TimeoutError:
            return False
        if isinstance(m, bytes):
            assert m[0] == 0x01, f"binary opcode {m[0]:#x}, expected message data"
            sub, log_time = struct.unpack_from("<IQ", m, 1)
            self.got.setdefault(self.subs[sub], []).append((log_time, json.loads(m[13:])))
            return True
        op = json.loads(m)
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            for ch in op["channels"]:
                self.channels[ch["topic"]] = ch
        elif op["op"] in ("status", "removeStatus"):
            self.statuses.append(op)
        return True

    def wait_for(self, cond, timeout: float = WAIT):
        deadline = time.monotonic() + timeout
        while not cond():
            left = deadline - time.monotonic()
            assert left > 0, "timed out waiting for a condition"
            self._read(min(left, 0.5))

    def subscribe(self, *topics: str) -> None:
        subs = []
        for t in topics:
            self.subs[self._next_sub] = t
            subs.append({"id": self._next_sub, "channelId": self.channels[t]["id"]})
            self._next_sub += 1
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def messages(self, topic: str) -> list[dict]:
        return [p for _, p in self.got.get(topic, [])]

    def close(self):
        self._conn.__exit__(None, None, None)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(SCENARIOS / "paper.yaml")


@pytest.fixture(scope="module")
def codec():
    return Codec.from_dbc()


class Bench:
    """The view in a thread on a virtual bus of its own, a sender and an observer on that bus."""

    def __init__(self, scenario, codec, clock=None, silence_s=1.0):
        chan = f"live-{uuid.uuid4().hex}"
        self.clock = clock or ManualClock(1 * NS)
        self.live = LiveServer(scenario, codec, port=0, clock=self.clock, silence_s=silence_s,
                               status_every_s=3600.0)  # the periodic status only when the test moves the clock
        self.listen = can.Bus(interface="virtual", channel=chan, ignore_config=True)
        self.sender = can.Bus(interface="virtual", channel=chan, ignore_config=True)
        self.observer = can.Bus(interface="virtual", channel=chan, ignore_config=True)
        self.tx = Transmitter(codec)
        self.sent = 0
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self.live.serve, args=(self.listen, self._stop.is_set, 0.02), daemon=True)
        self.thread.start()

    def send(self, frames):
        for fid, data in frames:
            self.sender.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            self.sent += 1

    def handled(self, n: int):
        """Wait until the view has taken ``n`` frames in all."""
        deadline = time.monotonic() + WAIT
        while self.live.view.frames < n:
            assert time.monotonic() < deadline, f"the view took {self.live.view.frames} of {n} frames"
            time.sleep(0.005)

    def client(self) -> FoxgloveClient:
        return FoxgloveClient(self.live.url)

    def close(self):
        self._stop.set()
        self.thread.join(WAIT)
        self.live.stop()
        for b in (self.listen, self.sender, self.observer):
            b.shutdown()


@pytest.fixture
def bench(scenario, codec):
    b = Bench(scenario, codec)
    yield b
    b.close()


def _validator(name):
    from rtctl.schemas import validator
    return validator(schema(name))


def test_topics_are_advertised_with_their_json_schemas(bench):
    c = bench.client()
    assert c.subprotocol in SUBPROTOCOLS
    assert bench.live.host == "127.0.0.1" and c.server_info["name"] == "rtctl live"
    for topic, name in TOPICS.items():
        ch = c.channels[topic]
        assert (ch["encoding"], ch["schemaName"], ch["schemaEncoding"]) == ("json", name, "jsonschema")
        assert json.loads(ch["schema"]) == schema(name)
    for s in SCHEMAS.values():     # Foxglove's parser takes one type per field
        import jsonschema
        jsonschema.Draft202012Validator.check_schema(s)
    c.close()


def test_subscriber_receives_the_frames_decoded(bench, codec):
    c = bench.client()
    c.subscribe(*TOPICS)
    c.wait_for(lambda: sum(bench.live.subscriptions.values()) == len(TOPICS))
    tx = bench.tx
    est = Estimate(seq=7, time=12.5, x=3.21, y=-1.5, theta=0.75, vx=0.4, vy=-0.01, w=0.2)
    torques = (10.0, -20.0, 30.5, -40.25)
    bench.send(tx.estimate_frames(est))
    bench.send(tx.tick_frames(42, torques, int(ControllerState.WAIT_ESTIMATE)))
    bench.send([tx.frame("DriveStatus", (0, 1, 0, 0, -30.25, 10.5, 0, 1, 0, 0, 42))])
    c.wait_for(lambda: all(c.messages(t) for t in ("/robot/pose", "/tf", "/rtctl/estimate", "/rtctl/status",
                                                   "/rtctl/torque_cmd", "/drive/status")))
    pose = c.messages("/robot/pose")[0]
    assert pose["frame_id"] == "world"
    assert pose["pose"]["position"]["x"] == pytest.approx(3.21, abs=1e-4)
    assert pose["pose"]["position"]["y"] == pytest.approx(-1.5, abs=1e-4)
    q = pose["pose"]["orientation"]
    assert 2 * math.atan2(q["z"], q["w"]) == pytest.approx(0.75, abs=1e-5)
    tf = c.messages("/tf")[0]
    assert (tf["parent_frame_id"], tf["child_frame_id"]) == ("world", "base_link")
    assert tf["translation"]["x"] == pytest.approx(3.21, abs=1e-4)
    e = c.messages("/rtctl/estimate")[0]
    assert (e["seq"], e["time"]) == (7, pytest.approx(12.5, abs=1e-6))
    assert (e["vx"], e["w"]) == (pytest.approx(0.4, abs=1e-4), pytest.approx(0.2, abs=1e-5))
    st = c.messages("/rtctl/status")[0]
    assert (st["tick"], st["state"], st["fault"], st["overruns"]) == (42, "WAIT_ESTIMATE", "NONE", 0)
    tq = c.messages("/rtctl/torque_cmd")[0]
    assert tq["tick"] == 42 and tq["enable"] == [1, 1, 1, 1]
    assert tq["torque"] == pytest.approx(list(torques), abs=0.005)
    assert (tq["left"], tq["right"]) == (pytest.approx(10.0 - 40.25, abs=0.01), pytest.approx(-20 + 30.5, abs=0.01))
    d = c.messages("/drive/status")[0]
    assert (d["torque_left"], d["torque_right"]) == (pytest.approx(-30.25, abs=0.01), pytest.approx(10.5, abs=0.01))
    assert d["saturated"] == [0, 1, 0, 0] and d["enabled"] is True and d["tick_echo"] == 42
    # each payload valid under its channel's schema, the Foxglove ones as published
    for topic in ("/robot/pose", "/tf", "/rtctl/estimate", "/rtctl/status", "/rtctl/torque_cmd", "/drive/status"):
        _validator(TOPICS[topic]).validate(c.messages(topic)[0])
    # the log time is the frame's receive time (wall clock), not 0 or a tick count
    assert abs(c.got["/robot/pose"][0][0] / NS - time.time()) < 60
    # not RUNNING: no tracking error yet
    assert not c.messages("/rtctl/tracking_error")
    c.close()


def test_tracking_error_against_the_configured_reference(bench, scenario):
    """Lock-step (Sync on the bus): the trajectory's time is Tick x T; fixed rate: counted from
    the tick at which RUNNING began, skipped deadlines included."""
    c = bench.client()
    c.subscribe("/rtctl/tracking_error", "/events", "/rtctl/status")
    c.wait_for(lambda: sum(bench.live.subscriptions.values()) == 3)
    tx, traj, T, d0 = bench.tx, make_trajectory(scenario.trajectory), scenario.controller.period, scenario.controller.d0
    running = int(ControllerState.RUNNING)

    def estimate_off_reference(seq, t, ex, ey, theta=0.3):
        ref = traj.sample(t)
        # G placed so that point D is (ex, ey) short of the reference
        x, y = ref[0] - ex - d0 * math.cos(theta), ref[1] - ey - d0 * math.sin(theta)
        bench.send(tx.estimate_frames(Estimate(seq, t, x, y, theta, 1.0, 0.0, 0.0)))

    # fixed rate: WAIT_ESTIMATE at tick 100, RUNNING from tick 101; at tick 151 with 3 deadlines skipped, t = 53 T
    bench.send(tx.tick_frames(100, (0.0,) * 4, int(ControllerState.WAIT_ESTIMATE)))
    bench.send(tx.tick_frames(101, (0.0,) * 4, running))
    estimate_off_reference(1, 53 * T, 0.05, -0.02)
    bench.send(tx.tick_frames(151, (1.0,) * 4, running, overruns=3))
    c.wait_for(lambda: c.messages("/rtctl/tracking_error"))
    assert len(c.messages("/rtctl/tracking_error")) == 1     # tick 101 came before any estimate
    e = c.messages("/rtctl/tracking_error")[-1]
    assert e["tick"] == 151 and e["t"] == pytest.approx(53 * T)
    assert (e["ex"], e["ey"]) == (pytest.approx(0.05, abs=2e-4), pytest.approx(-0.02, abs=2e-4))
    assert e["norm"] == pytest.approx(math.hypot(0.05, 0.02), abs=2e-4)
    _validator("rtctl.live.TrackingError").validate(e)
    c.wait_for(lambda: any("WAIT_ESTIMATE -> RUNNING" in m["message"] for m in c.messages("/events")))
    # lock-step: a Sync makes Tick x T the time
    bench.send([tx.frame("Sync", (2000, T))])
    estimate_off_reference(2, 2000 * T, -0.1, 0.03)
    bench.send(tx.tick_frames(2000, (1.0,) * 4, running))
    c.wait_for(lambda: any(m["tick"] == 2000 for m in c.messages("/rtctl/tracking_error")))
    e = c.messages("/rtctl/tracking_error")[-1]
    assert e["t"] == pytest.approx(2000 * T)
    assert (e["ex"], e["ey"]) == (pytest.approx(-0.1, abs=2e-4), pytest.approx(0.03, abs=2e-4))
    # a fault: an ERROR event naming it, and no error published outside RUNNING
    n_err = len(c.messages("/rtctl/tracking_error"))
    bench.send(tx.tick_frames(2001, (0.0,) * 4, int(ControllerState.FAULT), fault=9))
    c.wait_for(lambda: any(m["message"] == "state RUNNING -> FAULT fault TRACKING_ERROR" and m["level"] == 4
                           for m in c.messages("/events")))
    c.wait_for(lambda: c.messages("/rtctl/status")[-1]["tick"] == 2001)
    assert c.messages("/rtctl/status")[-1]["fault"] == "TRACKING_ERROR"
    assert len(c.messages("/rtctl/tracking_error")) == n_err
    c.close()


def test_joining_a_fixed_rate_run_already_running_publishes_no_error(bench):
    c = bench.client()
    c.subscribe("/rtctl/tracking_error", "/rtctl/status")
    c.wait_for(lambda: sum(bench.live.subscriptions.values()) == 2)
    bench.send(bench.tx.estimate_frames(Estimate(1, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)))
    for k in (500, 501):
        bench.send(bench.tx.tick_frames(k, (0.0,) * 4, int(ControllerState.RUNNING)))
    c.wait_for(lambda: len(c.messages("/rtctl/status")) == 2)
    assert not c.messages("/rtctl/tracking_error")
    assert bench.live.view.status(bench.clock.now_ns())["tracking_error"].startswith("unknown")
    c.close()


def test_late_subscriber_gets_the_scene_and_the_frames_from_then_on(bench, scenario):
    first = bench.client()
    first.subscribe("/rtctl/status")
    first.wait_for(lambda: bench.live.subscriptions["/rtctl/status"] == 1)
    running = int(ControllerState.RUNNING)
    for k in range(10):
        bench.send(bench.tx.tick_frames(k, (0.0,) * 4, running))
    first.wait_for(lambda: len(first.messages("/rtctl/status")) == 10)
    late = bench.client()
    late.subscribe("/rtctl/status", "/reference")
    late.wait_for(lambda: bench.live.subscriptions["/rtctl/status"] == 2)
    late.wait_for(lambda: late.messages("/reference"))
    for k in range(10, 20):
        bench.send(bench.tx.tick_frames(k, (0.0,) * 4, running))
    late.wait_for(lambda: len(late.messages("/rtctl/status")) == 10)
    first.wait_for(lambda: len(first.messages("/rtctl/status")) == 20)
    assert [m["tick"] for m in late.messages("/rtctl/status")] == list(range(10, 20))
    assert [m["tick"] for m in first.messages("/rtctl/status")] == list(range(20))
    scene = late.messages("/reference")[0]
    _validator("foxglove.SceneUpdate").validate(scene)
    ents = {e["id"]: e for e in scene["entities"]}
    assert set(ents) == {"reference", "robot"}
    pts = ents["reference"]["lines"][0]["points"]
    ref0 = make_trajectory(scenario.trajectory).sample(0.0)
    assert (pts[0]["x"], pts[0]["y"]) == (pytest.approx(ref0[0]), pytest.approx(ref0[1]))
    cube = ents["robot"]["cubes"][0]
    rb = scenario.robot
    assert ents["robot"]["frame_id"] == "base_link"
    assert (cube["size"]["x"], cube["size"]["y"]) == (pytest.approx(rb.a + rb.b), pytest.approx(2 * rb.t))
    assert not first.messages("/reference")     # the first did not ask for it
    first.close()
    late.close()


def test_the_bus_going_silent_and_coming_back(bench):
    """Judged on the view's ManualClock: silent only once the clock has moved silence_s past the
    last valid frame, whatever the wall time."""
    c = bench.client()
    c.subscribe("/live/status", "/events")
    c.wait_for(lambda: sum(bench.live.subscriptions.values()) == 2)
    view = bench.live.view
    bench.send(bench.tx.tick_frames(1, (0.0,) * 4, int(ControllerState.RUNNING)))
    bench.handled(5)
    time.sleep(0.2)                     # wall time passes; the view's clock does not
    assert not view.silent
    bench.clock.advance(int(0.9 * NS))
    bench.send(bench.tx.tick_frames(2, (0.0,) * 4, int(ControllerState.RUNNING)))   # 0.9 s later: still heard
    bench.handled(10)
    bench.clock.advance(int(0.9 * NS))
    time.sleep(0.2)
    assert not view.silent, "silent 0.9 s after the last frame, with silence_s 1.0"
    bench.clock.advance(int(0.2 * NS))
    c.wait_for(lambda: any(m["bus"] == "silent" for m in c.messages("/live/status")))
    st = [m for m in c.messages("/live/status") if m["bus"] == "silent"][0]
    assert st["silent_for_s"] == pytest.approx(1.1, abs=1e-6)
    assert st["frames"] == 10 and st["accepted"] == 10
    _validator("rtctl.live.Status").validate(st)
    c.wait_for(lambda: any(m["level"] == 3 and "no valid frame on the bus for 1.1 s" in m["message"]
                           for m in c.messages("/events")))
    c.wait_for(lambda: any(s["op"] == "status" and s.get("id") == "bus" for s in c.statuses))
    # the bus comes back
    bench.send(bench.tx.tick_frames(3, (0.0,) * 4, int(ControllerState.RUNNING)))
    c.wait_for(lambda: c.messages("/live/status")[-1]["bus"] == "receiving")
    c.wait_for(lambda: any(s["op"] == "removeStatus" and "bus" in s.get("statusIds", []) for s in c.statuses))
    assert any("heard again" in m["message"] for m in c.messages("/events"))
    c.close()


def test_invalid_frames_are_counted_not_published_and_the_view_never_sends(bench):
    c = bench.client()
    c.subscribe("/rtctl/status")
    c.wait_for(lambda: sum(bench.live.subscriptions.values()) == 1)
    fid, data = bench.tx.tick_frames(5, (0.0,) * 4, int(ControllerState.RUNNING))[-1]
    bad = bytes([data[0] ^ 0xFF]) + data[1:]
    bench.send([(fid, bad), (fid, data), (fid, data)])     # bad CRC, valid, repeated counter
    bench.send([(0x7FF, bytes(8))])                         # not in the DBC: ignored, not even checked
    bench.handled(4)
    c.subscribe("/live/status")     # a new subscriber gets the status at once
    c.wait_for(lambda: c.messages("/live/status"))
    st = c.messages("/live/status")[0]
    assert st["rejected"] == {"bad_crc": 1, "repeated_counter": 1}
    assert (st["accepted"], st["ignored"], st["frames"]) == (1, 1, 4)
    assert [m["tick"] for m in c.messages("/rtctl/status")] == [5]
    # passive: all the observer ever saw on the bus is what the test sent
    seen = 0
    while bench.observer.recv(0.2) is not None:
        seen += 1
    assert seen == bench.sent == 4
    c.close()


# ----------------------------------------------------------------------------- the command

def live_cmd() -> list[str]:
    """`rtctl live`, through rtctl's entry point once it is registered there."""
    from rtctl.cli.main import SUBCOMMANDS
    if "live" in SUBCOMMANDS:
        return [sys.executable, "-m", "rtctl.cli.main", "live"]
    return [sys.executable, "-c", "import argparse, sys; from rtctl.cli import live; "
            "p = argparse.ArgumentParser(prog='rtctl live'); live.add_arguments(p); sys.exit(live.run(p.parse_args()))"]


def _wait_line(proc, timeout=WAIT * 3) -> str:
    out: list[str] = []
    t = threading.Thread(target=lambda: out.append(proc.stdout.readline()), daemon=True)
    t.start()
    t.join(timeout)
    assert out and out[0], "rtctl live printed nothing"
    return out[0]


@pytest.mark.process
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_rtctl_live_across_processes(codec, transport):
    """`rtctl live` as its own process: on udp_multicast (a group and port of its own), and on a
    real SocketCAN vcan0 where there is one."""
    from rtctl.can.bus import BusConfig, make_bus
    if transport == "udp_multicast":
        group, port = unique_group(), free_udp_port()
        bus_args = ["--interface", "udp_multicast", "--channel", group, "--set", f"bus.extra.port={port}"]
        where, bus_cfg = f"udp_multicast {group} port {port}", BusConfig(interface="udp_multicast", channel=group,
                                                                         extra={"port": port})
    else:
        bus_args = ["--interface", "socketcan", "--channel", "vcan0"]
        where, bus_cfg = "socketcan vcan0", BusConfig(interface="socketcan", channel="vcan0")
    cpus = sorted(os.sched_getaffinity(0))
    # the controller pinned to a CPU (runtime.cpu, as the robot's scenario does): the view keeps off it
    pin = ["--set", f"runtime.cpu={cpus[0]}"] if len(cpus) > 1 else []
    proc = subprocess.Popen([*live_cmd(), "paper", *bus_args, *pin, "--port", "0"], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=dict(os.environ, PYTHONUNBUFFERED="1"))
    try:
        line = _wait_line(proc)
        assert where in line
        # niced (--nice 10 by default) and, with another CPU, off the controller's, all its threads
        for task in Path(f"/proc/{proc.pid}/task").iterdir():
            stat = (task / "stat").read_text().rsplit(")", 1)[1].split()
            assert int(stat[16]) == min(19, os.nice(0) + 10), f"thread {task.name} not niced"
            if pin:
                allowed = (task / "status").read_text().split("Cpus_allowed_list:")[1].split()[0]
                assert str(cpus[0]) not in _cpu_list(allowed), f"thread {task.name} on the controller's CPU"
        url = line.rsplit(" ", 1)[-1].strip()
        assert url.startswith("ws://127.0.0.1:")
        c = FoxgloveClient(url)
        c.subscribe("/rtctl/status", "/robot/pose")
        sender = make_bus(bus_cfg)
        tx = Transmitter(codec)
        try:
            # the subscription takes effect in the server's own time: send until a frame comes through
            k, deadline = 0, time.monotonic() + WAIT * 3
            while not c.messages("/rtctl/status"):
                assert time.monotonic() < deadline and proc.poll() is None
                for fid, data in tx.tick_frames(k, (0.0,) * 4, int(ControllerState.RUNNING)):
                    sender.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
                k += 1
                c._read(0.1)
            first = c.messages("/rtctl/status")[0]["tick"]
            for fid, data in tx.estimate_frames(Estimate(3, 2.0, 1.25, 2.5, -0.5, 0.0, 0.0, 0.0)):
                sender.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            c.wait_for(lambda: c.messages("/robot/pose"))
            p = c.messages("/robot/pose")[0]["pose"]["position"]
            assert (p["x"], p["y"]) == (pytest.approx(1.25, abs=1e-4), pytest.approx(2.5, abs=1e-4))
            c.wait_for(lambda: c.messages("/rtctl/status")[-1]["tick"] == k - 1)
            assert [m["tick"] for m in c.messages("/rtctl/status")] == list(range(first, k))
        finally:
            sender.shutdown()
            c.close()
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=WAIT * 3)
        assert proc.returncode == 0 and err == ""       # Ctrl-C: quiet
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def _cpu_list(text: str) -> set[str]:
    """/proc's "0-2,5" as {"0", "1", "2", "5"}."""
    out = set()
    for part in text.split(","):
        a, _, b = part.partition("-")
        out.update(str(i) for i in range(int(a), int(b or a) + 1))
    return out


def _run_live(args, env=None, timeout=WAIT * 6):
    return subprocess.run([*live_cmd(), *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ, **(env or {})))


@pytest.mark.process
def test_bad_input_gives_one_line_and_exit_2(tmp_path):
    r = _run_live(["nosuch-scenario"])
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "no shipped scenario" in r.stderr
    r = _run_live(["paper", "--interface", "nosuchbus"])
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "nosuchbus" in r.stderr
    r = _run_live(["paper", "--port", "70000"])
    assert r.returncode == 2 and r.stderr.strip() == "error: --port 70000: expected 0..65535"
    # a port already taken: one line naming it
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        taken = s.getsockname()[1]
        r = _run_live(["paper", "--interface", "udp_multicast", "--channel", unique_group(),
                       "--set", f"bus.extra.port={free_udp_port()}", "--port", str(taken)])
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and f"127.0.0.1:{taken}" in r.stderr, r.stderr


@pytest.mark.process
def test_without_foxglove_sdk_rtctl_imports_and_live_says_what_to_install(tmp_path):
    # a foxglove that cannot be imported, first on the path: as on the robot without the extra
    (tmp_path / "foxglove").mkdir()
    (tmp_path / "foxglove" / "__init__.py").write_text("raise ImportError('No module named foxglove')\n")
    env = {"PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    r = subprocess.run([sys.executable, "-c", "import rtctl.live, rtctl.cli.live, rtctl.cli.main, rtctl.node; print('ok')"],
                       cwd=ROOT, capture_output=True, text=True, env=dict(os.environ, **env), timeout=WAIT * 6)
    assert r.returncode == 0 and r.stdout == "ok\n", r.stderr
    r = _run_live(["paper"], env=env)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert "foxglove-sdk" in r.stderr and "pip install" in r.stderr and "Traceback" not in r.stderr


def test_pose_at_most_pose_hz_the_tick_topics_every_frame(scenario, codec):
    """The view alone (no server): frames with their receive times, publish recorded."""
    out = []
    view = LiveView(scenario, codec, lambda topic, t_ns, data: out.append((topic, t_ns, data)),
                    clock=ManualClock(0), pose_hz=50.0)
    tx = Transmitter(codec)
    t0 = 1_800_000_000.0
    for i, dt_ms in enumerate((0, 5, 10, 20, 25, 40)):
        ts = t0 + dt_ms / 1000
        for fid, data in tx.estimate_frames(Estimate(i, i * 0.005, 1.0, 2.0, 0.0, 0.0, 0.0, 0.0)):
            view.handle(can.Message(timestamp=ts, arbitration_id=fid, data=data, is_extended_id=False))
        for fid, data in tx.tick_frames(i, (0.0,) * 4, int(ControllerState.WAIT_ESTIMATE)):
            view.handle(can.Message(timestamp=ts, arbitration_id=fid, data=data, is_extended_id=False))
    poses = [t for topic, t, _ in out if topic == "/robot/pose"]
    assert [round((t / NS - t0) * 1000) for t in poses] == [0, 20, 40]     # 50 Hz: every 20 ms at most
    assert len([1 for topic, _, _ in out if topic == "/tf"]) == 3
    assert [json.loads(p)["tick"] for topic, _, p in out if topic == "/rtctl/status"] == list(range(6))
    assert len([1 for topic, _, _ in out if topic == "/rtctl/torque_cmd"]) == 6



def test_a_view_too_far_behind_drops_the_backlog_and_goes_on_from_now(scenario, codec):
    """Frames whose receive time is more than max_behind_s old when the view takes them (it got
    too little CPU): the queued ones are dropped at once, counted, said on /events; the view then
    takes the next frames as new (no counter reject for the gap)."""
    chan = f"live-{uuid.uuid4().hex}"
    offset = [10 * NS]      # the view's wall clock: 10 s ahead of the frames' stamps, then 0
    live = LiveServer(scenario, codec, port=0, clock=ManualClock(NS), max_behind_s=0.5,
                      wall_ns=lambda: time.time_ns() + offset[0])
    listen = can.Bus(interface="virtual", channel=chan, ignore_config=True)
    sender = can.Bus(interface="virtual", channel=chan, ignore_config=True)
    tx = Transmitter(codec)
    try:
        events = []
        live.view.event = lambda t_ns, level, text: events.append((level, text))
        for k in range(4):
            for fid, data in tx.tick_frames(k, (0.0,) * 4, int(ControllerState.RUNNING)):
                sender.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        rounds = iter([False, True])
        live.serve(listen, should_stop=lambda: next(rounds), poll_s=WAIT)   # one burst
        v = live.view
        assert v.dropped_behind == 20 and v.frames == 20 and v.last_tick is None     # none of them used
        accepted = v.validator.accepted
        assert events == [(3, "the view was 10.00 s behind the bus: dropped 20 frames to catch up")]
        offset[0] = 0
        for k in range(4, 6):       # counters continue from where the sender is: a gap of 4 ticks
            for fid, data in tx.tick_frames(k, (0.0,) * 4, int(ControllerState.RUNNING)):
                sender.send(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        rounds = iter([False, True])
        live.serve(listen, should_stop=lambda: next(rounds), poll_s=WAIT)
        assert v.last_tick == 5 and v.validator.accepted - accepted == 10 and not any(v.validator.rejects.values())
        st = v.status(v.clock.now_ns())
        assert st["dropped_behind"] == 20 and st["behind_max_s"] >= 10.0
    finally:
        live.stop()
        listen.shutdown()
        sender.shutdown()
