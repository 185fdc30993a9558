"""Benchmark of the flight recorder and of `rtctl-log summary`.

Prints: (1) what the hand-off adds to a 1 kHz tick: as ``rtctl run`` does, one ``put_group``
per tick with the tick record and the 5 frames it sent (the 4 received frames are put by the
receiver thread between ticks: here too, outside the timed part), the loop paced as rtctl's
(``clock_nanosleep`` to absolute deadlines, the collector frozen and off), the writer thread
working in the windows the loop opens after each tick, 128 kB chunks; and the wake lateness of
that loop with and without the recorder (the writer shares the GIL); (2) the writer's sustained records/s against the 1 kHz data rate;
(3) bytes per tick on disk; (4) `rtctl-log summary` wall time on a generated 10-minute 1 kHz log;
(5) the cost of adding one message to a chunk, our writer against python-mcap's in the same run;
(6) what message indexes cost per message (our writer with and without them, interleaved pairs).

    python tools/bench_recorder.py [--minutes 10] [--keep DIR]
    python tools/bench_recorder.py --only-index    # (6) alone
"""
from __future__ import annotations

import argparse
import gc
import math
import os
import random
import subprocess
import sys
import tempfile
import time

from rtctl.loop import sleep_until
from rtctl.controller import ControlOutput
from rtctl.flightlog import encode_tick_parts
from rtctl.recorder import REALTIME_CHUNK, Recorder, encode_can, log_message

# As rtctl run at 1 kHz hands them over: the tick record and the tick's five sent frames in one
# put_group (the tick's hand-off), each received estimate frame on its own put (between ticks).
RX_PER_TICK = 4
TX_PER_TICK = 5
RECORDS_PER_TICK = 1 + RX_PER_TICK + TX_PER_TICK
RATE = 1000


def synth_tick(k: int, rnd=random.random) -> tuple:
    """A realistic ``TICK_TUPLE`` for tick k: circle reference, small errors, noisy numbers
    (full-precision floats, like the controller's, so that the on-disk size is honest)."""
    t = k / RATE
    w = 0.2
    x, y = 5 * math.cos(w * t), 5 * math.sin(w * t)
    e = 0.01 * math.sin(3 * t) + 1e-4 * rnd()
    return (t, k, "RUNNING", 5e-5 + 2e-5 * rnd(), 2e-4 + 5e-5 * rnd(),
            x, y, -w * y, w * x, -w * w * x, -w * w * y, w ** 3 * y, -w ** 3 * x,
            x - e, y + e, w * t + 1.5, 1.0 + 0.01 * rnd(), 0.02 * rnd(), w, 0.001,
            e, -e, 0.1 * e, -0.1 * e, 0.01 * rnd(), 0.01 * rnd(),
            1.0 + rnd(), rnd(), rnd(), rnd(), rnd(), rnd(), rnd(), tuple(rnd() for _ in range(10)),
            80 + rnd(), 90 + rnd(), (40 + rnd(), 45 + rnd(), 45 + rnd(), 40 + rnd()), False, False, False)


CAN_DATA = [bytes(random.getrandbits(8) for _ in range(8)) for _ in range(64)]
SENT_FRAMES = [[(0x10 + j, CAN_DATA[(k + 7 * j) & 63]) for j in range(TX_PER_TICK)] for k in range(64)]


def synth_parts(k: int, rnd=random.random) -> tuple:
    """What ControllerNode.record hands over for tick k (tick_tuple's arguments), from
    ``synth_tick``'s numbers: a ControlOutput, counters, estimate, stabilizer state."""
    s = synth_tick(k, rnd)
    out = ControlOutput()
    out.t, out.ref = s[0], s[5:13]
    (out.e1, out.e2, out.ev1, out.ev2, out.ea1, out.ea2, out.xi, out.u1, out.u2, out.v1, out.v2,
     out.r1, out.r2) = s[20:33]
    out.tau_left_raw, out.tau_right_raw, out.motor_torque = s[34], s[35], s[36]
    out.saturated, out.anti_windup, out.singular = s[37:40]
    return (out, k, "RUNNING", s[3], s[4], s[13:19], s[19], s[33], None)


def put_tick(rec: Recorder, ch, t_ns: int, parts: tuple, k: int) -> None:
    """The tick's hand-off, as ControllerNode.record: the parts and the sent frames (a
    generator the writer expands), one put_group."""
    now = parts[0].t
    rec.put_group(t_ns, ((ch[0], (parts[0], parts[1], parts[2], parts[3], parts[4], parts[5], parts[6],
                                  parts[7], None)),
                         (-1 - ch[2], ((now, cid, False, data) for cid, data in SENT_FRAMES[k & 63]))))


def put_received(rec: Recorder, ch, t_ns: int, parts: tuple, k: int) -> None:
    """The received frames, as the receiver thread puts them (between ticks)."""
    now = parts[0].t
    for j in range(RX_PER_TICK):
        rec.put(ch[1], t_ns, (now, 0x40 + j, False, CAN_DATA[(k + j) & 63]))


def register_all(rec: Recorder):
    return rec.register("/rtctl/tick", encode=encode_tick_parts), rec.register("/can/rx", encode=encode_can), \
        rec.register("/can/tx", encode=encode_can)


def _pct(v, q):
    v = sorted(v)
    return v[min(len(v) - 1, int(q / 100 * len(v)))]


def paced_loop(rec: Recorder | None, seconds: float, priority: int = 0):
    """A 1 kHz loop paced as rtctl.loop's; returns (hand-off times per tick, lateness). With
    ``priority`` the loop thread runs SCHED_FIFO, as ``rtctl run`` on the robot (the recorder's
    writer, started before, stays SCHED_OTHER, as there)."""
    if priority:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    ticks = int(seconds * RATE)
    snaps = [synth_parts(k) for k in range(1000)]   # built up front: we time the hand-off, not the model
    ch = register_all(rec) if rec else None
    put_ns, late = [], []
    gc.collect()
    gc.freeze()
    gc.disable()
    try:
        t0 = time.monotonic_ns()
        for k in range(ticks):
            deadline = t0 + k * 1_000_000
            sleep_until(deadline)
            woke = time.monotonic_ns()
            late.append((woke - deadline) / 1e3)
            if rec:
                s = snaps[k % 1000]
                a = time.perf_counter_ns()
                put_tick(rec, ch, deadline, s, k)
                put_ns.append((time.perf_counter_ns() - a) / 1e3)
                rec.open_window(deadline + 1_000_000)   # as rtctl run: the writer works between ticks
                put_received(rec, ch, deadline, s, k)
            if k % 100 == 0:
                gc.collect(0)
    finally:
        gc.enable()
        gc.unfreeze()
        if priority:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return put_ns, late


def writer_rate(path: str, ticks: int) -> tuple[float, int]:
    """Records/s of the writer path (encode + JSON + MCAP + zstd + flushes) run synchronously."""
    rec = Recorder(path, metadata={"rtctl": {"source": "bench"}}, threaded=False, chunk_size=REALTIME_CHUNK)
    ch = register_all(rec)
    snaps = [synth_parts(k) for k in range(ticks)]
    a = time.perf_counter()
    for k, s in enumerate(snaps):
        t = k * 1_000_000
        put_tick(rec, ch, t, s, k)
        put_received(rec, ch, t, s, k)
    rec.close()
    dt = time.perf_counter() - a
    return ticks * RECORDS_PER_TICK / dt, os.path.getsize(path)


def message_cost(n: int = 50_000, reps: int = 5) -> tuple[float, float]:
    """us per message added to an open chunk: ours (rtctl.mcapwriter.ChunkedWriter) and its
    peer, python-mcap's Writer (zstd chunks, with message indexes as ours), the same CAN-frame
    JSON messages into memory; medians of ``reps`` runs, interleaved."""
    import io

    from mcap.writer import CompressionType, Writer

    from rtctl.mcapwriter import ChunkedWriter
    from rtctl.recorder import dumps
    data = dumps(encode_can((1.234567, 0x101, False, bytes(range(8)))))
    ours, peer = [], []
    for _ in range(reps):
        for out, make in ((ours, lambda f: ChunkedWriter(f, chunk_size=1 << 20)),
                          (peer, lambda f: Writer(f, chunk_size=1 << 20, compression=CompressionType.ZSTD))):
            w = make(io.BytesIO())
            w.start("rtctl", "bench")
            cid = w.register_channel("/can/rx", "json", w.register_schema("rtctl.CanFrame", "jsonschema", b"{}"))
            add = w.add_message
            a = time.perf_counter()
            for i in range(n):
                add(cid, i, data, i)
            out.append((time.perf_counter() - a) / n * 1e6)
            w.finish()
    return sorted(ours)[reps // 2], sorted(peer)[reps // 2]


def index_cost(ticks: int = 5000, reps: int = 41) -> dict:
    """What message indexes cost per message: ``ChunkedWriter`` with and without them
    (``message_indexes=False``: the layout from before), each run writing ``ticks`` ticks of
    the 1 kHz mix (a tick record and 9 CAN frames each) through 128 kB chunks into memory and
    closing the file, so the index work at every chunk's close and in the summary is counted
    with the per-message appends. The two run in pairs, alternating which goes first, in the
    same process, timed in the thread's CPU time (a shared machine's preemptions are not
    counted); returns the medians of each and the percentiles of the pairs' differences (us per
    message)."""
    import io

    from rtctl.flightlog import encode_tick_parts as enc
    from rtctl.mcapwriter import ChunkedWriter
    from rtctl.recorder import dumps
    tick_data = [dumps(enc(synth_parts(k))) for k in range(64)]
    can_data = [dumps(encode_can((k / RATE, 0x40 + j, False, CAN_DATA[(k + j) & 63]))) for k in range(64) for j in range(9)]
    per_tick = 1 + RX_PER_TICK + TX_PER_TICK
    n = ticks * per_tick

    def one(indexed: bool) -> float:
        w = ChunkedWriter(io.BytesIO(), chunk_size=REALTIME_CHUNK, message_indexes=indexed)
        w.start("rtctl", "bench")
        tick = w.register_channel("/rtctl/tick", "json", w.register_schema("rtctl.Tick", "jsonschema", b"{}"))
        sid = w.register_schema("rtctl.CanFrame", "jsonschema", b"{}")
        rx, tx = w.register_channel("/can/rx", "json", sid), w.register_channel("/can/tx", "json", sid)
        add = w.add_message
        a = time.thread_time_ns()
        for k in range(ticks):
            t = k * 1_000_000
            add(tick, t, tick_data[k & 63], t)
            base = (k & 63) * 9
            for j in range(TX_PER_TICK):
                add(tx, t, can_data[base + j], t)
            for j in range(TX_PER_TICK, 9):
                add(rx, t, can_data[base + j], t)
        w.finish()
        return (time.thread_time_ns() - a) / n / 1e3

    gc.collect()
    with_ix, without, diff = [], [], []
    for r in range(reps):
        if r % 2:
            b, a = one(False), one(True)
        else:
            a, b = one(True), one(False)
        with_ix.append(a)
        without.append(b)
        diff.append(a - b)
    return {"with": _pct(with_ix, 50), "without": _pct(without, 50), "diff_p10": _pct(diff, 10),
            "diff_p50": _pct(diff, 50), "diff_p90": _pct(diff, 90), "reps": reps, "messages": n}


def generate_log(path: str, minutes: float) -> int:
    """A `minutes`-long 1 kHz log (ticks, CAN, events), written synchronously."""
    rec = Recorder(path, metadata={"rtctl": {"source": "bench", "rate_hz": str(RATE), "settle_s": "10"}},
                   threaded=False, chunk_size=REALTIME_CHUNK)
    ch = register_all(rec)
    ev = rec.register("/events")
    n = int(minutes * 60 * RATE)
    rnd = random.Random(1).random
    for k in range(n):
        s = synth_parts(k, rnd)
        t = k * 1_000_000
        put_tick(rec, ch, t, s, k)
        put_received(rec, ch, t, s, k)
        if k % 60000 == 0:
            rec.put(ev, t, log_message(t, "INFO", f"minute {k // 60000}"))
    rec.close()
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="length of the generated log for the summary timing")
    ap.add_argument("--paced-s", type=float, default=3.0, help="length of each paced 1 kHz loop")
    ap.add_argument("--reps", type=int, default=3, help="paced loop pairs (without / with recorder)")
    ap.add_argument("--keep", metavar="DIR", help="keep the generated logs in DIR")
    ap.add_argument("--priority", type=int, default=80 if os.geteuid() == 0 else 0,
                    help="SCHED_FIFO priority of the loop thread, as rtctl run on the robot (default 80 as root, else 0: off)")
    ap.add_argument("--only-index", action="store_true", help="measure only (6), the message indexes' cost")
    args = ap.parse_args(argv)
    if args.only_index:
        ix = index_cost()
        print(f"message indexes: {ix['with']:.3f} us per message with, {ix['without']:.3f} us without (medians of "
              f"{ix['reps']} interleaved pairs, {ix['messages']:,} messages each); difference per pair "
              f"p10 {ix['diff_p10']:+.3f}, p50 {ix['diff_p50']:+.3f}, p90 {ix['diff_p90']:+.3f} us")
        return 0
    tmp = args.keep or tempfile.mkdtemp(prefix="bench_rec_")
    os.makedirs(tmp, exist_ok=True)
    try:
        import orjson  # noqa: F401
        backend = "orjson"
    except ImportError:
        backend = "stdlib json"
    print(f"JSON backend: {backend}; python {sys.version.split()[0]}; load average {os.getloadavg()[0]:.2f}; "
          f"loop thread {'SCHED_FIFO ' + str(args.priority) if args.priority else 'SCHED_OTHER'}")

    put_us, dropped, lines = [], 0, []
    for rep in range(args.reps):          # alternate, since a shared VM's noise drifts
        _, late0 = paced_loop(None, args.paced_s, args.priority)
        rec = Recorder(os.path.join(tmp, "paced.mcap"), metadata={"rtctl": {"source": "bench"}},
                       chunk_size=REALTIME_CHUNK)
        p, late1 = paced_loop(rec, args.paced_s, args.priority)
        rec.close()
        put_us += p
        dropped += rec.dropped
        for name, late in (("without recorder", late0), ("with recorder   ", late1)):
            lines.append(f"    rep {rep + 1} wake lateness {name}: p50 {_pct(late, 50):.0f} us, "
                         f"p99 {_pct(late, 99):.0f} us, p99.9 {_pct(late, 99.9):.0f} us, max {max(late):.0f} us")
    print(f"[1] hand-off per tick (the tick record + its {TX_PER_TICK} sent frames in one put_group; "
          f"{RX_PER_TICK} received frames put between ticks), writer thread "
          f"running, {len(put_us)} ticks: p50 {_pct(put_us, 50):.1f} us, p99 {_pct(put_us, 99):.1f} us, "
          f"max {max(put_us):.1f} us; dropped {dropped}")
    print("\n".join(lines))

    rate, size = writer_rate(os.path.join(tmp, "rate.mcap"), 20000)
    need = RATE * RECORDS_PER_TICK
    print(f"[2] writer sustained {rate:,.0f} records/s vs {need:,} records/s at 1 kHz "
          f"-> headroom x{rate / need:.1f} (writer CPU {need / rate * 100:.1f} % of a core at 1 kHz)")
    print(f"[3] {size / 20000:.0f} bytes per tick on disk (tick + {RX_PER_TICK + TX_PER_TICK} CAN frames, zstd chunks)")
    ours, peer = message_cost()
    print(f"[5] adding one message to a chunk: rtctl.mcapwriter {ours:.2f} us, python-mcap's Writer "
          f"{peer:.2f} us (peer, same run): {peer / ours:.1f}x")
    ix = index_cost()
    print(f"[6] message indexes: {ix['with']:.3f} us per message with, {ix['without']:.3f} us without (medians of "
          f"{ix['reps']} interleaved pairs, {ix['messages']:,} messages each, chunk close and summary included); "
          f"difference per pair p10 {ix['diff_p10']:+.3f}, p50 {ix['diff_p50']:+.3f}, p90 {ix['diff_p90']:+.3f} us")

    path = os.path.join(tmp, "ten_minutes.mcap")
    a = time.perf_counter()
    n = generate_log(path, args.minutes)
    gen = time.perf_counter() - a
    a = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "rtctl_log.main", "summary", path, "--json"],
                         capture_output=True, text=True)
    dt = time.perf_counter() - a
    ok = "ok" if out.returncode == 0 else f"FAILED rc={out.returncode}: {out.stderr.strip()}"
    print(f"[4] rtctl-log summary of a {args.minutes:g}-minute 1 kHz log ({n:,} ticks, "
          f"{os.path.getsize(path) / 1e6:.0f} MB, generated in {gen:.0f} s): {dt:.1f} s wall ({ok})")
    if backend == "orjson":
        a = time.perf_counter()
        code = ("import sys; sys.modules['orjson'] = None\n"
                "from rtctl_log.main import main; sys.exit(main(['summary', sys.argv[1], '--json']))")
        out = subprocess.run([sys.executable, "-c", code, path], capture_output=True, text=True)
        print(f"    the same with the stdlib json (orjson hidden): {time.perf_counter() - a:.1f} s wall "
              f"({'ok' if out.returncode == 0 else 'FAILED'})")
    if not args.keep:
        for f in os.listdir(tmp):
            os.unlink(os.path.join(tmp, f))
        os.rmdir(tmp)
    return 0


if __name__ == "__main__":
    sys.exit(main())
