"""What `rtctl live` costs the controller, and what one client gets from it.

In one invocation, repetitions alternating without and with `rtctl live` listening on the same
bus (its order swapped every repetition, so a drift of the machine's load hits both alike),
with one Foxglove WebSocket client (in this process: a client of our own, as tests/test_live.py
has) subscribed to every topic:

1. lock-step HIL over udp_multicast, `rtctl run --sync` against `firmware-sim --mode lockstep`,
   measured as tools/bench_hil.py does (its command lines, 1 kHz, no logs): the hand-off of the
   estimate into the commands (from taking the estimate set's last frame off the bus, and from
   its arrival, to the last command frame sent) and the tick (from taking the Sync), p50 and
   p99 from the controller's own statistics, and the ticks per second;
2. real time: `rtctl run` at a fixed rate against `firmware-sim --mode realtime`: the tick's
   compute time and wake-up lateness (p50, p99) from the controller's flight record, overruns;

and, in the runs with the view, how many messages of each tick topic the client received
against what the view published and against the controller's ticks, at what rate (in the frames' time),
how late (the frame's receive time at the view to the client's, one wall clock), and what the
view itself counted (frames, lost by the alive counters, rejected).

The machine is shared: medians over the repetitions and each repetition's ratio (with / without)
are printed, then every run.

Run: .venv/bin/python tools/bench_live.py [--reps 5] [--seconds 10] [--rate 500] [--json]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import statistics
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from rtctl.can.bus import HOST_LOCAL_GROUP  # noqa: E402
from rtctl.live import TICK_TOPICS, TOPICS  # noqa: E402

BIN = Path(sys.executable).parent
GROUP = HOST_LOCAL_GROUP    # as bench_hil; each run on a port of its own


def live_cmd() -> list[str]:
    """`rtctl live`, through the entry point once it is registered there."""
    from rtctl.cli.main import SUBCOMMANDS
    if "live" in SUBCOMMANDS:
        return [str(BIN / "rtctl"), "live"]
    return [sys.executable, "-c", "import argparse, sys; from rtctl.cli import live; "
            "p = argparse.ArgumentParser(prog='rtctl live'); live.add_arguments(p); sys.exit(live.run(p.parse_args()))"]


class Live:
    """`rtctl live` on the run's bus and one client subscribed to every topic, counting."""

    def __init__(self, port: int, rate_hz: float):
        from websockets.sync.client import connect
        self.proc = subprocess.Popen([*live_cmd(), "paper", "--interface", "udp_multicast", "--channel", GROUP,
                                      "--set", f"bus.extra.port={port}", "--set", f"controller.rate_hz={rate_hz}",
                                      "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                     cwd=ROOT, env=dict(os.environ, PYTHONUNBUFFERED="1"))
        line = self.proc.stdout.readline()
        if "ws://" not in line:
            raise SystemExit(f"rtctl live did not start: {line}{self.proc.stderr.read()}")
        self.conn = connect(line.rsplit(" ", 1)[-1].strip(), subprotocols=["foxglove.websocket.v1", "foxglove.sdk.v1"],
                            proxy=None, compression=None, max_queue=None)
        self.ws = self.conn.__enter__()
        self.counts = dict.fromkeys(TOPICS, 0)
        self.first: dict[str, int] = {}        # log times (the frame's receive time at the view), ns
        self.last: dict[str, int] = {}
        self.latency_us: dict[str, list] = {t: [] for t in TICK_TOPICS}    # log time -> the client has it
        self.status = None
        self.behind: list[float] = []       # each status's behind_max_s: how far the view lagged
        self.ticks: set[int] = set()
        self._stop = False
        channels = {}
        while len(channels) < len(TOPICS):
            m = json.loads(self.ws.recv(timeout=30))
            if m["op"] == "advertise":
                channels.update({c["topic"]: c["id"] for c in m["channels"]})
        self.by_sub = dict(enumerate(TOPICS, 1))
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": i, "channelId": channels[t]} for i, t in self.by_sub.items()]}))
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 30     # a new /live/status subscriber gets the status at once
        while self.status is None:
            if time.monotonic() > deadline:
                raise SystemExit("rtctl live: no status within 30 s of subscribing")
            time.sleep(0.01)
        self.cpu0 = self.cpu_s()

    def cpu_s(self) -> float:
        """The view's CPU so far (all its threads: Python's and the server's)."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def _read(self):
        import orjson
        wall, status_sub = time.time_ns, next(i for i, t in self.by_sub.items() if t == "/rtctl/status")
        live_sub = next(i for i, t in self.by_sub.items() if t == "/live/status")
        while not self._stop:
            try:
                m = self.ws.recv(timeout=0.2)
            except TimeoutError:
                continue
            except Exception:
                return
            if not isinstance(m, bytes):
                continue
            now = wall()
            sub, log_time = struct.unpack_from("<IQ", m, 1)
            topic = self.by_sub[sub]
            self.counts[topic] += 1
            self.first.setdefault(topic, log_time)
            self.last[topic] = log_time
            lat = self.latency_us.get(topic)
            if lat is not None:
                lat.append((now - log_time) / 1000.0)
            if sub == status_sub:       # the distinct ticks: a repeat or a loss shows
                self.ticks.add(orjson.loads(m[13:])["tick"])
            elif sub == live_sub:
                self.status = orjson.loads(m[13:])
                self.behind.append(self.status["behind_max_s"])

    def close(self) -> dict:
        """After the run: wait for the view to call the bus silent (its counts are final then)."""
        deadline = time.monotonic() + 10
        while (self.status or {}).get("bus") != "silent" and time.monotonic() < deadline:
            time.sleep(0.05)
        self._stop = True
        self.thread.join(5)
        cpu_s = self.cpu_s() - self.cpu0     # from the subscription on: start-up left out
        self.conn.__exit__(None, None, None)
        self.proc.send_signal(signal.SIGINT)
        _, err = self.proc.communicate(timeout=30)
        if self.proc.returncode != 0:
            raise SystemExit(f"rtctl live ended with {self.proc.returncode}: {err}")
        # the rate in the frames' own time (their receive times at the view): the bus's, as delivered
        rates = {t: (self.counts[t] - 1) * 1e9 / (self.last[t] - self.first[t]) if self.counts[t] > 1 else 0.0
                 for t in TOPICS}
        return {"counts": self.counts, "rate_hz": rates, "distinct_status_ticks": len(self.ticks),
                "latency_us": {t: bench_hil_pct(v) for t, v in self.latency_us.items()}, "view": self.status,
                "cpu_s": cpu_s, "behind_max_s": max(self.behind, default=0.0)}


def lockstep_pair(seconds: float, port: int, priority: int) -> dict:
    """tools/bench_hil.py's lock-step run (its command lines, 1 kHz, no logs), with DriveStatus
    sent after every applied set (firmware.drive_status_hz at the rate, as the DBC describes it;
    the simulator's default is 50 Hz): every frame of a tick is then a tick topic's."""
    sets = ["--set", "controller.rate_hz=1000", "--set", f"duration_s={seconds}", "--set", "settle_s=1",
            "--set", "bus.interface=udp_multicast", "--set", f"bus.channel={GROUP}", "--set", f"bus.extra.port={port}",
            "--set", "firmware.drive_status_hz=1000"]
    prio = ["--priority", str(priority)] if priority else []
    ctl = subprocess.Popen([str(BIN / "rtctl"), "run", "paper", *sets, "--sync", "--no-log", "--json", *prio],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sim = subprocess.run([str(BIN / "firmware-sim"), "paper", *sets, "--mode", "lockstep", "--json"],
                         capture_output=True, text=True, timeout=600)
    out, err = ctl.communicate(timeout=60)
    if ctl.returncode not in (0, 1) or sim.returncode not in (0, 1):
        raise SystemExit(f"lock-step run failed: rtctl run {ctl.returncode} {err[-500:]}; firmware-sim "
                         f"{sim.returncode} {sim.stderr[-500:]}")
    summary = json.loads(sim.stdout.strip().splitlines()[-1])
    summary["controller"] = json.loads(out.strip().splitlines()[-1])
    return summary


def realtime_pair(seconds: float, port: int, rate_hz: float, log: Path, priority: int) -> dict:
    """`rtctl run` at a fixed rate against firmware-sim in real time (bench_realtime's pair, the
    paper scenario): the controller's statistics and, from its flight record, each tick's compute
    time and wake-up lateness (us), the first second (start-up) left out."""
    common = ["--set", f"controller.rate_hz={rate_hz}", "--set", "bus.interface=udp_multicast",
              "--set", f"bus.channel={GROUP}", "--set", f"bus.extra.port={port}", "--set", f"duration_s={seconds + 15}",
              "--set", "settle_s=1", "--set", f"firmware.drive_status_hz={rate_hz}"]
    sim = subprocess.Popen([str(BIN / "firmware-sim"), "paper", "--mode", "realtime", *common, "--json"],
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    prio = ["--priority", str(priority)] if priority else []
    ctl = subprocess.run([str(BIN / "rtctl"), "run", "paper", *common, *prio, "--duration", str(seconds),
                          "--log", str(log), "--json"], capture_output=True, text=True, timeout=seconds + 120)
    sim.terminate()
    sim.communicate(timeout=30)
    if ctl.returncode not in (0, 1):
        raise SystemExit(f"rtctl run failed ({ctl.returncode}): {ctl.stderr}")
    stats = json.loads(ctl.stdout.strip().splitlines()[-1])
    late, comp, running = [], [], 0
    for rec in tick_records(log):
        if rec.get("wake_lateness_s") is not None:
            late.append(rec["wake_lateness_s"] * 1e6)
            comp.append(rec["compute_s"] * 1e6)
            running += rec.get("state") == "RUNNING"
    skip = int(rate_hz)
    stats["lateness_us"] = bench_hil_pct(late[skip:])
    stats["compute_us"] = bench_hil_pct(comp[skip:])
    stats["running_ticks"] = running
    return stats


def tick_records(path: Path):
    """The /rtctl/tick records of an MCAP file, read with the mcap package's stream reader (no
    index needed)."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    with open(path, "rb") as f:
        chan = None
        for rec in StreamReader(f, skip_magic=False).records:
            if isinstance(rec, Channel) and rec.topic == "/rtctl/tick":
                chan = rec.id
            elif isinstance(rec, Message) and rec.channel_id == chan:
                yield json.loads(rec.data)


def bench_hil_pct(xs) -> dict:
    xs = sorted(xs)
    if not xs:
        return {"p50": None, "p99": None, "max": None, "n": 0}
    return {"p50": xs[len(xs) // 2], "p99": xs[min(len(xs) - 1, int(0.99 * len(xs)))], "max": xs[-1], "n": len(xs)}


def one(kind: str, with_live: bool, seconds: float, rate_hz: float, port: int, priority: int, tmp: Path) -> dict:
    live = Live(port, rate_hz) if with_live else None
    try:
        if kind == "lockstep":
            s = lockstep_pair(seconds, port, priority)
            c = s["controller"]
            out = {"ticks": c["ticks"], "ticks_per_s": s["ticks_per_s"], "wall_s": s["wall_s"],
                   "handoff_taken_us": c["round_trip_us"], "handoff_arrival_us": c["arrival_to_send_us"],
                   "tick_us": c["sync_to_send_us"], "fault": c["fault"]}
        else:
            s = realtime_pair(seconds, port, rate_hz, tmp / f"rt-{port}.mcap", priority)
            out = {"ticks": s["ticks"], "ticks_per_s": s["ticks"] / seconds, "overruns": s["overruns"],
                   "compute_us": s["compute_us"], "lateness_us": s["lateness_us"], "fault": s["fault"],
                   "running_ticks": s["running_ticks"]}
    finally:
        got = live.close() if live is not None else None
    if got is not None:
        out["live"] = got
        pub = got["view"]["published"]
        # what the client got of what the view published, and (one per tick) of what the controller sent
        out["delivered"] = {t: got["counts"][t] / pub[t] if pub.get(t) else 0.0 for t in TICK_TOPICS}
        out["of_ticks"] = {t: got["counts"][t] / out["ticks"] for t in ("/rtctl/status", "/rtctl/torque_cmd")}
    return out


METRICS = {"lockstep": (("handoff_taken_us", "p50"), ("handoff_taken_us", "p99"), ("handoff_arrival_us", "p99"),
                        ("tick_us", "p50"), ("tick_us", "p99")),
           "realtime": (("compute_us", "p50"), ("compute_us", "p99"), ("lateness_us", "p99"))}


def report(kind: str, runs: list[tuple[bool, dict]], rate_hz: float) -> None:
    off = [r for w, r in runs if not w]
    on = [r for w, r in runs if w]
    med = statistics.median
    print(f"\n== {kind}: {len(off)} runs without rtctl live, {len(on)} with it and one client (alternating)")
    for key, q in METRICS[kind]:
        a = [r[key][q] for r in off if r[key][q] is not None]
        b = [r[key][q] for r in on if r[key][q] is not None]
        ratios = [y / x for x, y in zip(a, b)]    # per repetition (the pair run back to back)
        print(f"{key + ' ' + q:>24}: without {med(a):7.1f} us (runs {min(a):.0f}-{max(a):.0f}), "
              f"with {med(b):7.1f} us (runs {min(b):.0f}-{max(b):.0f});  ratio median {med(ratios):.2f} "
              f"(per repetition {', '.join(f'{x:.2f}' for x in ratios)})")
    a, b = [r["ticks_per_s"] for r in off], [r["ticks_per_s"] for r in on]
    print(f"{'ticks/s':>24}: without {med(a):.0f}, with {med(b):.0f};  ratio median "
          f"{med([y / x for x, y in zip(a, b)]):.2f}")
    if kind == "realtime":
        print(f"{'overruns':>24}: without {[r['overruns'] for r in off]}, with {[r['overruns'] for r in on]}")
    print(f"{'faults':>24}: without {[r['fault'] for r in off]}, with {[r['fault'] for r in on]}")
    print(f"   the client's tick topics: received / published by the view, received / the controller's ticks (one "
          f"frame or set a tick), the rate received (Hz, in the frames' time) against the controller's ticks/s:")
    for t in TICK_TOPICS:
        d = [r["delivered"][t] for r in on]
        hz = [r["live"]["rate_hz"][t] for r in on]
        ot = [r["of_ticks"][t] for r in on] if t in on[0]["of_ticks"] else None
        lat = [r["live"]["latency_us"][t] for r in on if r["live"]["latency_us"][t]["n"]] or [
            {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}]
        print(f"{t:>24}: {med(d):.4f} of the published (runs {min(d):.4f}-{max(d):.4f})"
              + (f", {med(ot):.4f} of the ticks (runs {min(ot):.4f}-{max(ot):.4f})" if ot else "")
              + f", {med(hz):.0f} Hz (runs {min(hz):.0f}-{max(hz):.0f}) against {med(b):.0f};  latency (frame "
                f"received by the view -> by the client) p50 {med([x['p50'] for x in lat]) / 1000:.1f} ms, p99 "
                f"{med([x['p99'] for x in lat]) / 1000:.1f} ms, max {max(x['max'] for x in lat) / 1000:.0f} ms")
    cpu = [r["live"]["cpu_s"] / r["ticks"] * 1e6 for r in on]
    print(f"   the view's CPU (all its threads, from the client's subscription to the end) a controller tick: median "
          f"{med(cpu):.0f} us (runs {min(cpu):.0f}-{max(cpu):.0f}); the most a frame waited for the view (its "
          f"receive time to the view taking it): {[round(r['live']['behind_max_s'] * 1000) for r in on]} ms")
    views = [r["live"]["view"] for r in on]
    print(f"   the view's own counts: frames {[v['frames'] for v in views]}, dropped to catch up (--max-behind-s) "
          f"{[v.get('dropped_behind') for v in views]}, lost (alive counter gaps) "
          f"{[v['lost'] for v in views]}, rejected {[v['rejected'] for v in views]}; distinct CtrlStatus ticks "
          f"received {[r['live']['distinct_status_ticks'] for r in on]} of {[r['ticks'] for r in on]}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=5, help="repetitions of each pair of runs (default 5)")
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds a lock-step run, wall seconds a "
                                                                  "real-time run (default 10)")
    ap.add_argument("--lockstep-rate", type=float, default=1000.0, help="lock-step controller rate (bench_hil: 1000)")
    ap.add_argument("--rate", type=float, default=500.0, help="real-time controller rate (default 500, as on the robot)")
    ap.add_argument("--only", choices=("lockstep", "realtime"), help="one of the two parts")
    ap.add_argument("--priority", type=int, default=80 if os.geteuid() == 0 else 0,
                    help="SCHED_FIFO priority of rtctl run, as on the robot (default 80 as root, else 0: off)")
    ap.add_argument("--json", action="store_true", help="also print every run as one JSON object")
    args = ap.parse_args(argv)
    if args.lockstep_rate != 1000.0:
        raise SystemExit("--lockstep-rate: bench_hil's lock-step runs are at 1000 Hz only")
    tmp = Path(tempfile.mkdtemp(prefix="rtctl-bench-live-"))
    base = 46000 + os.getpid() % 500 * 2
    kinds = [args.only] if args.only else ["lockstep", "realtime"]
    results = {}
    print(f"rtctl live bench: {args.reps} repetitions, {args.seconds:g} s runs, rtctl run at "
          f"{'SCHED_FIFO ' + str(args.priority) if args.priority else 'normal scheduling'}; `rtctl live` at nice 10 "
          f"(its default); the client in this process; {os.cpu_count()} CPUs", flush=True)
    for kind in kinds:
        runs = []
        rate = args.lockstep_rate if kind == "lockstep" else args.rate
        for rep in range(args.reps):
            order = (False, True) if rep % 2 == 0 else (True, False)
            for with_live in order:
                port = base + len(runs) % 2
                r = one(kind, with_live, args.seconds, rate, port, args.priority, tmp)
                runs.append((with_live, r))
                key, q = METRICS[kind][1]
                extra = f", client got {r['of_ticks']['/rtctl/status']:.4f} of the CtrlStatus" if with_live else ""
                print(f"  {kind} rep {rep + 1} {'with   ' if with_live else 'without'} live: {key} {q} "
                      f"{r[key][q]:.0f} us, {r['ticks_per_s']:.0f} ticks/s{extra}", flush=True)
        # pair each repetition's two runs, whatever their order, for the ratios
        runs.sort(key=lambda wr: wr[0])
        report(kind, runs, rate)
        results[kind] = [{"with_live": w, **r} for w, r in runs]
    if args.json:
        print(json.dumps(results))


if __name__ == "__main__":
    main()
