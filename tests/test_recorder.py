"""Flight recorder: schemas, timestamps, drops, crash safety."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time

import jsonschema
import pytest
from mcap.reader import make_reader

import rtctl.recorder as R
from rtctl import schemas
from rtctl.recorder import Recorder
from rtctl_log.info import info
from rtctl_log.reader import loads, open_log
from rtctl_log.summary import summarize

PY = sys.executable


def tick_tuple(k: int, **over) -> tuple:
    d = dict(zip(R.TICK_TUPLE, (
        k / 1000, k, "RUNNING", 1e-5, 2e-4, 1.0, 2.0, 0.1, 0.2, 0.0, 0.0, 0.0, 0.0,
        0.9, 2.0, 0.1, 0.5, 0.0, 0.1, 0.001, 0.003, -0.004, 0.0, 0.0, 0.0, 0.0,
        0.5, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, (0.0, 1.0, 2.0), 50.0, 60.0, (25.0, 30.0, 30.0, 25.0), False, False, False, (0.1, -0.2))))
    d.update(over)
    return tuple(d[k] for k in R.TICK_TUPLE)


def write_all_channels(path, threaded=True, n=1200):
    """One record or more on every contract topic; ``n`` ms of 1 kHz ticks (every shape of
    record from 40 on)."""
    rec = Recorder(path, metadata={"rtctl": {"source": "sim", "rate_hz": 1000, "robot_a": 0.37}},
                   attachments=[R.terrain_attachment(mu=0.5, f_r=0.02)], threaded=threaded)
    ch = {t: rec.register(t) for t in R.TOPIC_SCHEMAS if t != "/rtctl/stats"}
    tick = rec.register("/rtctl/tick", encode=R.encode_tick)   # a second channel, same schema
    for k in range(n):
        t = k * 1_000_000
        rec.put(tick, t, tick_tuple(k, **({"wake_lateness_s": None, "compute_s": None} if k % 2 else {})))
        if k % 20 == 0:
            rec.put(ch["/robot/pose"], t, R.pose_message(t, 1.0, 2.0, 0.3))
            rec.put(ch["/tf"], t, R.transform_message(t, 1.0, 2.0, 0.3))
            rec.put(ch["/sim/truth"], t, R.encode_truth((k / 1000, 1, 2, 0.3, 0.5, 0, 0.1, 1.2, 2.1, 0.5, 0.02,
                                                          (1, 2, 3, 4), True)))
        rec.put(ch["/can/rx"], t, R.encode_can((k / 1000, 0x123, False, b"\xde\xad\xbe\xef")))
        rec.put(ch["/can/tx"], t, R.encode_can((k / 1000, 0x18FF0001, True, bytes(range(8)))))
    rec.put(ch["/rtctl/tick"], 5, R.encode_tick(tick_tuple(0, state="INIT", **{"error.ex": float("nan")})))
    rec.put(ch["/can/rejected"], 7, R.encode_reject((0.0, 0x7FF, False, b"", "unknown_id")))
    rec.put(ch["/events"], 9, R.log_message(9, "WARNING", "soil estimate stale", name="observer", file="x.py", line=3))
    rec.put(ch["/reference"], 0, R.path_scene_update(0, [(0, 0), (1, 0.5), (2, 1)], robot=(0.37, 0.55, 0.315)))
    rec.close()
    return rec


def test_every_message_validates_against_its_schema(tmp_path):
    p = tmp_path / "all.mcap"
    write_all_channels(p, n=40)     # each kind of record twice (validating 1,200 of each adds nothing)
    seen = {}
    with open(p, "rb") as f:
        r = make_reader(f)
        for sch, ch, msg in r.iter_messages(log_time_order=False):
            assert ch.message_encoding == "json" and sch.encoding == "jsonschema"
            assert msg.publish_time == msg.log_time
            assert json.loads(sch.data) == schemas.load(sch.name), "the file carries the bundled schema"
            assert sch.name == R.TOPIC_SCHEMAS[ch.topic]
            if sch.name not in seen:   # a standard validator, nothing added to it
                seen[sch.name] = jsonschema.Draft202012Validator(json.loads(sch.data))
            assert b"null" not in msg.data, "absent values are left out, never null"
            seen[sch.name].validate(json.loads(msg.data))
    assert set(seen) == set(R.TOPIC_SCHEMAS.values())
    tick = json.loads(R.dumps(R.encode_tick(tick_tuple(1))))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**tick, "tick": None}, schemas.load("rtctl.Tick"))
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate({**tick, "error": {**tick["error"], "ex": None}}, schemas.load("rtctl.Tick"))
    del tick["motor_torque"], tick["error"]["ex"]     # absent is what the schema allows
    jsonschema.validate(tick, schemas.load("rtctl.Tick"))


def foxglove_parse(schema: dict, path: str = "") -> int:
    """The rules of Foxglove's JSON-schema parser (packages/mcap-support parseJsonSchema.ts):
    every object has "type": "object" and properties, every field exactly one type (or a oneOf
    of numeric consts), arrays typed items. Raises like Foxglove would; returns the field count."""
    assert schema.get("type") == "object", f"{path}: type must be 'object', got {schema.get('type')!r}"
    n = 0
    for name, f in schema["properties"].items():
        where = f"{path}.{name}"
        n += 1
        if "oneOf" in f:
            assert all(isinstance(a.get("const"), (int, float)) for a in f["oneOf"]), where
            continue
        t = f.get("type")
        assert t in ("boolean", "string", "number", "integer", "object", "array"), f"{where}: type {t!r}"
        if t == "string":
            assert f.get("contentEncoding") in (None, "base64"), where
        elif t == "object":
            n += foxglove_parse(f, where)
        elif t == "array":
            it = f["items"].get("type")
            assert it in ("boolean", "string", "number", "integer", "object"), f"{where}[]: type {it!r}"
            if it == "object":
                n += foxglove_parse(f["items"], where + "[]")
    return n


@pytest.mark.parametrize("name", schemas.names())
def test_every_schema_parses_in_foxglove(name):
    assert foxglove_parse(schemas.load(name), name) > 3
    assert "nullable" not in schemas.path(name).read_text(), "no non-standard keyword"


def test_foxglove_schemas_are_the_published_ones():
    """The stored Foxglove schemas are unmodified published files, and our helpers' messages
    pass them (the required fields of the 2.x schemas included)."""
    for name in ("Log", "PoseInFrame", "FrameTransform", "SceneUpdate"):
        s = schemas.load(f"foxglove.{name}")
        assert s["title"] == f"foxglove.{name}" and s["$comment"].startswith("Generated by")
        jsonschema.Draft202012Validator.check_schema(s)
    for name in schemas.names():
        jsonschema.Draft202012Validator.check_schema(schemas.load(name))
    v = lambda n, m: schemas.validator(n).validate(m)  # noqa: E731
    v("foxglove.Log", R.log_message(1_700_000_000_123_456_789, "ERROR", "fault", "ctl"))
    v("foxglove.PoseInFrame", R.pose_message(5, 1.0, 2.0, -3.0))
    v("foxglove.FrameTransform", R.transform_message(5, 1.0, 2.0, 3.0))
    v("foxglove.SceneUpdate", R.path_scene_update(5, [(0, 0), (1, 1)], robot=(0.37, 0.55, 0.315)))
    with pytest.raises(jsonschema.ValidationError):
        v("foxglove.Log", {**R.log_message(5, 2, "x"), "level": 9})
    assert R.stamp(1_700_000_000_123_456_789) == {"sec": 1_700_000_000, "nsec": 123_456_789}
    q = R.pose_message(0, 0, 0, math.pi / 2)["pose"]["orientation"]
    assert q["z"] == pytest.approx(math.sqrt(0.5)) and q["w"] == pytest.approx(math.sqrt(0.5))


def test_metadata_attachments_nan_and_stats(tmp_path):
    p = tmp_path / "all.mcap"
    rec = write_all_channels(p, threaded=False)
    assert rec.dropped == 0 and rec.write_errors == 0
    log = open_log(p)
    ticks, stats = [], []
    for topic, t, data in log.messages(["/rtctl/tick", "/rtctl/stats"]):
        (ticks if topic == "/rtctl/tick" else stats).append(loads(data))
    meta = log.metadata["rtctl"]
    for k in ("start_utc", "start_epoch_ns", "start_monotonic_ns"):   # test_start_time_in_the_metadata
        meta.pop(k)
    assert meta == {"source": "sim", "rate_hz": "1000", "robot_a": "0.37"}
    assert json.loads(log.attachment("terrain.json")) == {"kind": "constant", "mu": 0.5, "f_r": 0.02}
    init = [d for d in ticks if d["state"] == "INIT"][0]
    assert "ex" not in init["error"] and "pos_norm" not in init["error"]      # NaN: left out
    assert init["error"]["ey"] == -0.004
    assert "wake_lateness_s" not in ticks[1] and ticks[0]["wake_lateness_s"] == 1e-5   # None: left out
    assert stats[-1]["dropped_records"] == 0 and stats[-1]["t"] == pytest.approx(1.199)
    assert len(stats) >= 2, "periodic stats records as well as the final one"
    assert summarize(str(p))["tracking_truth"]["n"] > 0, "/sim/truth in the same file is used"


def test_start_time_in_the_metadata(tmp_path):
    """The wall-clock time of the start, as ISO 8601 UTC and epoch ns, and the CLOCK_MONOTONIC
    reading paired with it, in the rtctl metadata (added to what the caller gives, or alone)."""
    import datetime
    w0, m0 = time.time_ns(), time.monotonic_ns()
    with Recorder(tmp_path / "a.mcap", metadata={"rtctl": {"source": "run"}}, threaded=False):
        pass
    with Recorder(tmp_path / "b.mcap", threaded=False):
        pass
    w1, m1 = time.time_ns(), time.monotonic_ns()
    a, b = (info(str(tmp_path / n))["metadata"]["rtctl"] for n in ("a.mcap", "b.mcap"))
    assert a["source"] == "run" and set(b) == {"start_utc", "start_epoch_ns", "start_monotonic_ns"}
    for m in (a, b):
        epoch, mono = int(m["start_epoch_ns"]), int(m["start_monotonic_ns"])
        assert w0 <= epoch <= w1 and m0 <= mono <= m1
        assert m["start_utc"].endswith("Z") and len(m["start_utc"]) == len("2026-12-16T18:52:15.779029Z")
        utc = datetime.datetime.fromisoformat(m["start_utc"])
        assert utc.tzinfo is not None and utc.utcoffset() == datetime.timedelta(0)
        since = utc - datetime.datetime(1970, 1, 1, tzinfo=datetime.timezone.utc)
        assert since // datetime.timedelta(microseconds=1) == epoch // 1000


def test_stdlib_json_fallback_matches(monkeypatch):
    """Without orjson the stdlib path gives the same documents: an absent (None) or non-finite
    value is left out of its object, an array holding one is left out whole."""
    obj = R.encode_tick(tick_tuple(3, **{"error.ey": float("inf"), "ctrl.stabilizer": (float("nan"), 1.0),
                                         "estimate.age_s": None}))
    fast = json.loads(R.dumps(obj))
    slow = json.loads(R._dumps_stdlib(obj))
    assert fast == slow
    assert "ey" not in slow["error"] and "pos_norm" not in slow["error"] and slow["error"]["ex"] == 0.003
    assert "stabilizer" not in slow["ctrl"] and slow["ctrl"]["xi"] == 0.5 and "age_s" not in slow["estimate"]
    assert set(slow) == set(json.loads(R.dumps(R.encode_tick(tick_tuple(3)))))   # the rest as it was
    assert json.loads(R.dumps({"m": "null", "v": [1.0, 2.0]})) == {"m": "null", "v": [1.0, 2.0]}
    import numpy as np
    assert json.loads(R._dumps_stdlib({"a": np.arange(3), "b": np.float32(0.5)})) == {"a": [0, 1, 2], "b": 0.5}


def test_full_queue_drops_and_counts_and_put_never_blocks(tmp_path):
    p = tmp_path / "drop.mcap"
    rec = Recorder(p, queue_size=10, metadata={"rtctl": {"source": "sim"}})
    ch = rec.register("/can/rx", encode=R.encode_can)
    rec._lock.acquire()          # the writer is stuck (as behind a slow disk)
    try:
        worst = 0.0
        results = []
        for k in range(1000):
            a = time.perf_counter()
            results.append(rec.put(ch, k, (k / 1000, 1, False, b"\x01")))
            worst = max(worst, time.perf_counter() - a)
        assert results[:10] == [True] * 10 and not any(results[10:])
        assert rec.dropped == 990
        assert worst < 0.005, f"put took {worst * 1e3:.1f} ms"
    finally:
        rec._lock.release()
    rec.close()
    assert rec.put(ch, 2000, (2.0, 1, False, b"")) is False     # closed: refused, counted, no raise
    s = summarize(str(p))
    assert s["log"]["dropped_records"] == 990 and s["can"]["rx"] == 10


def test_paced_writer_writes_only_in_the_loops_slack_windows(tmp_path):
    """Once paced by open_window(), the writer writes only inside a window; records wait in the
    queue meanwhile. On a simulated clock: a window is open or closed by the clock alone, and
    each step waits for the writer thread to have seen the window (it clears the event once a
    window is over); those waits' bounds only end a failing test."""
    from rtctl.clock import ManualClock
    clk = ManualClock(50 * 10**9)
    p = tmp_path / "paced.mcap"
    rec = Recorder(p, metadata={"rtctl": {"source": "sim"}}, idle_s=30.0, clock=clk)
    ch = rec.register("/can/rx", encode=R.encode_can)

    def writer_done_with_the_window():
        deadline = time.monotonic() + 10
        while rec._window.is_set():
            assert time.monotonic() < deadline, "the writer never finished its window"
            time.sleep(0.001)
    rec.open_window(clk.now_ns())                  # a window that closed already (its guard)
    writer_done_with_the_window()                  # the writer is now paced
    for k in range(20):
        rec.put(ch, k, (k / 1000, 1, False, b"\x01"))
    rec.open_window(clk.now_ns())                  # another closed one, with 20 records queued
    writer_done_with_the_window()
    assert rec.backlog == 20                       # nothing written outside a window
    rec.open_window(clk.now_ns() + 10**9)          # 1 s to write in
    deadline = time.monotonic() + 10
    while rec.backlog:
        assert time.monotonic() < deadline
        time.sleep(0.001)
    clk.advance(10**9)                             # the window is over: the writer lets it go
    writer_done_with_the_window()
    for k in range(20, 25):
        rec.put(ch, k, (k / 1000, 1, False, b"\x01"))
    rec.open_window(clk.now_ns())
    writer_done_with_the_window()
    assert rec.backlog == 5                        # again: nothing outside a window
    rec.close()
    assert summarize(str(p))["can"]["rx"] == 25


def test_flushes_are_paced_by_the_clock_so_a_crash_loses_at_most_one_interval(tmp_path):
    """On a simulated clock: 1 s of 1 kHz ticks, flushed every 0.25 s of the clock. What is on
    disk (flushed to the OS: what a SIGKILL leaves) is every tick up to the last flush, without
    gaps, and recovers as a truncated file; the rest is at most one interval."""
    from rtctl.clock import ManualClock
    clk = ManualClock(7 * 10**9)
    p = tmp_path / "paced.mcap"
    rec = Recorder(p, metadata={"rtctl": {"source": "sim"}}, threaded=False, flush_interval_s=0.25, clock=clk)
    ch = rec.register("/rtctl/tick", encode=R.encode_tick)
    for k in range(1000):
        clk.set(7 * 10**9 + k * 1_000_000)
        rec.put(ch, k * 1_000_000, tick_tuple(k))
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(p.read_bytes())                # the file as the OS has it now
    rec.close()
    log = open_log(cut)
    ks = [loads(d)["tick"] for _, _, d in log.messages(["/rtctl/tick"])]
    assert log.truncated and ks == list(range(751))   # flushed at 0.25, 0.5 and 0.75 s of the clock
    assert summarize(str(p))["ticks"] == 1000      # and close() wrote the rest


def test_bad_records_do_not_kill_the_writer(tmp_path):
    p = tmp_path / "bad.mcap"
    rec = Recorder(p, metadata={"rtctl": {"source": "sim"}})
    ch = rec.register("/can/rx", encode=R.encode_can)
    assert rec.put(ch, 1, ("not", "a", "frame")) is True         # fails in the writer thread
    assert rec.put(99, 2, {}) is True                             # unknown handle, same
    rec.put(ch, 3, (0.0, 5, False, b"\x05"))
    rec.close()
    assert rec.write_errors == 2 and "Error" in rec.last_error
    assert open_log(p) and summarize(str(p))["can"]["rx"] == 1


@pytest.mark.parametrize("threaded", [True, False])
def test_put_group_writes_a_ticks_records_of_several_channels_and_counts_drops(tmp_path, threaded):
    p = tmp_path / "group.mcap"
    rec = Recorder(p, metadata={"rtctl": {"source": "sim"}}, threaded=threaded, queue_size=1)
    ev = rec.register("/events")
    tx = rec.register("/can/tx", encode=R.encode_can)
    group = lambda t: ((ev, R.log_message(t, "INFO", f"tick {t}")),
                       (-1 - tx, [(t / 1e9, 0x100 + i, False, bytes([i])) for i in range(3)]))
    if threaded:
        rec._lock.acquire()                       # hold the writer: the queue fills
        try:
            assert rec.put_group(500, group(500))
            assert not rec.put_group(501, group(501))
            assert rec.dropped == 4                 # every record of the refused group
        finally:
            rec._lock.release()
    else:
        assert rec.put_group(500, group(500)) and rec.put_group(501, group(501))
    rec.close()
    log = open_log(p)
    frames = [(t, loads(d)["id"]) for _, t, d in log.messages(["/can/tx"])]
    texts = [(t, loads(d)["message"]) for _, t, d in log.messages(["/events"])]
    ts = (500,) if threaded else (500, 501)
    assert frames == [(t, 0x100 + i) for t in ts for i in range(3)]
    assert texts == [(t, f"tick {t}") for t in ts]


def test_put_is_thread_safe_with_many_producers(tmp_path):
    p = tmp_path / "mt.mcap"
    rec = Recorder(p, queue_size=1 << 20, metadata={"rtctl": {"source": "sim"}})
    chs = [rec.register("/can/rx", encode=R.encode_can), rec.register("/can/tx", encode=R.encode_can)]

    def produce(i):
        for k in range(5000):
            rec.put(chs[i], k * 1000, (k / 1e6, k & 0x7FF, False, b"\x00"))
    th = [threading.Thread(target=produce, args=(i,)) for i in range(2)]
    [t.start() for t in th]
    [t.join() for t in th]
    rec.close()
    assert rec.dropped == 0
    counts = {t["topic"]: t["count"] for t in info(str(p))["topics"]}
    assert counts["/can/rx"] == 5000 and counts["/can/tx"] == 5000


CHILD = textwrap.dedent("""
    import sys, time
    from rtctl.recorder import Recorder, encode_tick
    sys.path.insert(0, {testdir!r})
    from test_recorder import tick_tuple
    rec = Recorder({path!r}, metadata={{"rtctl": {{"source": "sim", "settle_s": "0"}}}}, flush_interval_s=0.25)
    ch = rec.register("/rtctl/tick", encode=encode_tick)
    t0 = time.monotonic_ns()
    print("t0", t0, flush=True)
    k = 0
    while True:
        deadline = t0 + k * 1_000_000
        now = time.monotonic_ns()
        if deadline > now:
            time.sleep((deadline - now) / 1e9)
        rec.put(ch, k * 1_000_000, tick_tuple(k))
        if k % 50 == 0:
            print(k, flush=True)
        k += 1
""")


@pytest.mark.realtime
def test_sigkill_loses_at_most_half_a_second(tmp_path):
    path = tmp_path / "killed.mcap"
    child = subprocess.Popen([PY, "-c", CHILD.format(path=str(path), testdir=os.path.dirname(__file__))],
                             stdout=subprocess.PIPE, text=True)
    try:
        t0 = int(child.stdout.readline().split()[1])
        while int(child.stdout.readline()) < 2500:     # >= 2.5 s of records put
            pass
        killed_at = time.monotonic_ns()
        os.kill(child.pid, signal.SIGKILL)
    finally:
        child.kill()
        child.wait()
    # the child puts tick k no earlier than t0 + k ms, so it had put at most this many:
    last_possible = (killed_at - t0) // 1_000_000
    i = info(str(path))
    assert i["truncated"] and i["recovered"]
    s = summarize(str(path))
    assert s["truncated"]
    n = s["ticks"]
    assert s["missing_ticks"] == 0, "everything before the cut is there, without gaps"
    assert n - 1 >= last_possible - 500, f"lost {last_possible - (n - 1)} ms of records"
    assert n >= 2000
    assert s["log"]["stats_seen"] and s["log"]["dropped_records"] == 0
    cli = subprocess.run([PY, "-m", "rtctl_log.main", "info", str(path)], capture_output=True, text=True)
    assert cli.returncode == 0 and "TRUNCATED" in cli.stdout


def test_truncation_at_every_point_is_recovered_or_rejected_cleanly(tmp_path):
    """Cut a clean file at many offsets: the reader never raises, keeps a prefix of the
    messages, and flags the file truncated."""
    p = tmp_path / "full.mcap"
    rec = Recorder(p, metadata={"rtctl": {"source": "sim"}}, threaded=False, flush_interval_s=0)
    ch = rec.register("/rtctl/tick", encode=R.encode_tick)
    for k in range(300):
        rec.put(ch, k * 1_000_000, tick_tuple(k))
    rec.close()
    data = p.read_bytes()
    q = tmp_path / "cut.mcap"
    prev = -1
    for cut in range(64, len(data), max(1, len(data) // 97)):
        q.write_bytes(data[:cut])
        log = open_log(q)
        ks = [loads(d)["tick"] for _, _, d in log.messages(["/rtctl/tick"])]
        assert ks == list(range(len(ks))) and log.truncated
        assert len(ks) >= prev
        prev = len(ks)
    assert prev > 250


def test_inline_recorder_writes_only_when_the_loop_lets_it(tmp_path):
    p = tmp_path / "inline.mcap"
    before = {t.name for t in threading.enumerate()}
    rec = Recorder(p, metadata={"rtctl": {"source": "sim"}}, inline=True, chunk_size=4096)
    assert {t.name for t in threading.enumerate()} == before    # no writer thread, no chunk worker
    ch = rec.register("/can/rx", encode=R.encode_can)
    for i in range(2000):
        rec.put(ch, i, (i / 1000, 1, False, b"\x01"))
    assert rec.backlog == 2000                         # nothing written until the loop says so (no thread)
    assert rec.write_for(0) is True and rec.backlog == 1999    # a zero budget: one entry
    while rec.write_for(1_000_000):                    # 1 ms slices
        pass
    assert rec.backlog == 0
    rec.close()
    assert rec.write_errors == 0 and summarize(str(p))["can"]["rx"] == 2000
    with open(p, "rb") as f:                           # several chunks, in order
        r = make_reader(f)
        assert len(r.get_summary().chunk_indexes) > 3
        assert [m.log_time for _, _, m in r.iter_messages(topics=["/can/rx"])] == list(range(2000))


def test_sliced_writer_compresses_a_closed_chunk_in_pieces_and_writes_it_whole(tmp_path):
    """Lock-step's writer compresses in the loop's waits: one piece per work() step past its
    deadline, the chunk written (and the file flushed, if asked) once the last piece is done."""
    from rtctl.mcapwriter import COMPRESS_PIECE, ChunkedWriter
    p = tmp_path / "sliced.mcap"
    with open(p, "wb") as f:
        w = ChunkedWriter(f, chunk_size=1 << 30, sliced=True)
        w.start(profile="rtctl")
        sid = w.register_schema("x", "jsonschema", b"{}")
        cid = w.register_channel("/x", "json", sid)
        payloads = [json.dumps({"i": i, "v": math.sin(i)}).encode() for i in range(4000)]
        for i, d in enumerate(payloads):
            w.add_message(cid, i, d, i)
        size = w.chunk_bytes
        f.flush()
        on_disk = os.path.getsize(p)
        w.flush()                                     # closes the chunk: nothing compressed yet
        steps = 0
        while w.work(0):                              # deadline already passed: one piece a step
            steps += 1
            assert os.path.getsize(p) == on_disk     # no part of the chunk on disk before it is done
        assert steps == -(-size // COMPRESS_PIECE)   # every piece its own step, then the write
        assert os.path.getsize(p) > on_disk          # written and flushed without finish()
        assert not w.pending
        w.finish()
    with open(p, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        assert len(r.get_summary().chunk_indexes) == 1
        assert [m.data for _, _, m in r.iter_messages()] == payloads
