"""Our logs through other readers (issue 14): the message indexes checked record by record, the
TypeScript readers Foxglove and Lichtblick use (``@mcap/core``'s ``McapIndexedReader`` and
``McapStreamReader``, run by node: tools/mcapjs) on logs of `rtctl sim`, `rtctl run` and
`firmware-sim`, every message against its schema with a standard validator, and `rtctl-log
reindex` of files written the old way."""
from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

import rtctl.recorder as R
from rtctl import schemas
from rtctl.recorder import Recorder
from rtctl_log import main as cli
from rtctl_log.info import info
from rtctl_log.reindex import reindex

from conftest import ROOT
from hil import Run

PY = sys.executable
MCAPJS = ROOT / "tools" / "mcapjs"
NODE = shutil.which("node")
MISSING = ("node is not installed" if NODE is None else
           "tools/mcapjs/node_modules is absent" if not (MCAPJS / "node_modules" / "@mcap" / "core").is_dir() else None)


def node_read(*paths) -> list[dict]:
    """What @mcap/core's two readers saw in each file (tools/mcapjs/read.mjs). Skips where
    node or the packages are absent, except in CI, where that is a failure."""
    if MISSING:
        why = f"{MISSING}: install with `npm ci --prefix tools/mcapjs` (node and npm)"
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    p = subprocess.run([NODE, str(MCAPJS / "read.mjs"), *map(str, paths)], capture_output=True, text=True, timeout=120)
    out = [json.loads(line) for line in p.stdout.splitlines()]
    assert len(out) == len(paths), p.stderr
    return out


def python_view(path) -> dict:
    """The same counts from the python mcap reader (summary and a pass over the messages)."""
    with open(path, "rb") as f:
        r = make_reader(f)
        summ = r.get_summary()
        topics: dict[str, int] = {}
        for _, ch, _ in r.iter_messages(log_time_order=False):
            topics[ch.topic] = topics.get(ch.topic, 0) + 1
        return {"schemas": len(summ.schemas), "channels": len(summ.channels), "chunks": len(summ.chunk_indexes),
                "messages": sum(topics.values()), "topics": topics,
                "metadata": sum(1 for _ in r.iter_metadata()), "attachments": sum(1 for _ in r.iter_attachments())}


def assert_readers_agree(js: dict, py: dict) -> None:
    ix, st = js["indexed"], js["stream"]
    assert "error" not in ix and "error" not in st, (ix, st)
    for got in (ix, st):
        for k in ("schemas", "channels", "messages", "topics", "metadata", "attachments"):
            assert got[k] == py[k], (k, got[k], py[k])
        assert got["bad_json"] == 0
    assert ix["chunks"] == ix["chunks_with_message_indexes"] == py["chunks"] > 0
    assert ix["statistics_messages"] == py["messages"] and ix["out_of_order"] == 0   # read in log-time order
    assert st["done"] and st["message_indexes"] >= py["chunks"]


def check_message_indexes(path) -> int:
    """Every chunk is followed by its MessageIndex records, where its chunk index says, and
    their entries are exactly the (log time, offset) of the chunk's messages of that channel.
    Returns the number of messages indexed."""
    data = Path(path).read_bytes()
    with open(path, "rb") as f:
        summ = make_reader(f).get_summary()
    total = 0
    for ci in summ.chunk_indexes:
        start = ci.chunk_start_offset
        chunk = Chunk.read(ReadDataStream(io.BytesIO(data[start + 9:start + ci.chunk_length])))
        raw = zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
        expect: dict[int, list] = {}
        pos = 0
        while pos < len(raw):
            op, length = raw[pos], int.from_bytes(raw[pos + 1:pos + 9], "little")
            assert op in (0x03, 0x04, 0x05), op    # schemas and channels may be repeated in chunks
            if op == 0x05:
                cid = int.from_bytes(raw[pos + 9:pos + 11], "little")
                expect.setdefault(cid, []).append((int.from_bytes(raw[pos + 15:pos + 23], "little"), pos))
            pos += 9 + length
        assert min(t for v in expect.values() for t, _ in v) == ci.message_start_time
        assert max(t for v in expect.values() for t, _ in v) == ci.message_end_time
        pos, end, got = start + ci.chunk_length, start + ci.chunk_length + ci.message_index_length, {}
        while pos < end:                        # the index records: contiguous, right after the chunk
            op, length = data[pos], int.from_bytes(data[pos + 1:pos + 9], "little")
            assert op == 0x07
            mi = MessageIndex.read(ReadDataStream(io.BytesIO(data[pos + 9:pos + 9 + length])))
            assert ci.message_index_offsets[mi.channel_id] == pos
            got[mi.channel_id] = mi.records
            pos += 9 + length
        assert pos == end and got == expect and set(ci.message_index_offsets) == set(expect)
        total += sum(map(len, got.values()))
    assert total == summ.statistics.message_count
    return total


# ----------------------------------------------------------------------------- the writer's indexes

@pytest.mark.parametrize("mode", ["sync", "threaded", "inline"])
def test_message_indexes_point_at_every_message(tmp_path, mode):
    """Each writer mode (in-process simulator, writer thread, lock-step's sliced chunks), many
    chunks, channels interleaved and a record out of time order."""
    p = tmp_path / f"{mode}.mcap"
    rec = Recorder(p, metadata={"rtctl": {"source": "sim"}}, threaded=mode == "threaded", inline=mode == "inline",
                   chunk_size=8 << 10)
    tick, rx = rec.register("/rtctl/tick", encode=R.encode_tick), rec.register("/can/rx", encode=R.encode_can)
    ev = rec.register("/events")
    from test_recorder import tick_tuple
    for k in range(600):
        rec.put(tick, k * 1_000_000, tick_tuple(k))
        rec.put(rx, k * 1_000_000 + 5, (k / 1000, 0x100 + k % 3, False, bytes([k & 0xFF])))
        if k % 100 == 50:
            rec.put(ev, k * 1_000_000 - 3_000_000, R.log_message(k, "INFO", "late"))   # older than its neighbours
        if mode == "inline":
            rec.write_for(1_000_000)
    rec.close()
    assert check_message_indexes(p) == 600 * 2 + 6 + python_view(p)["topics"]["/rtctl/stats"]
    assert python_view(p)["chunks"] > 10


def test_old_layout_has_no_message_indexes(tmp_path):
    """``message_indexes=False``: the layout from before, chunk indexes without message indexes
    (what tools/bench_recorder.py [6] compares against)."""
    from rtctl.mcapwriter import ChunkedWriter
    p = tmp_path / "old.mcap"
    with open(p, "wb") as f:
        w = ChunkedWriter(f, chunk_size=4096, message_indexes=False)
        w.start("rtctl")
        cid = w.register_channel("/x", "json", w.register_schema("x", "jsonschema", b"{}"))
        for i in range(500):
            w.add_message(cid, i, b'{"i": %d}' % i, i)
        w.finish()
    with open(p, "rb") as f:
        r = make_reader(f)
        cis = r.get_summary().chunk_indexes
        assert len(cis) > 3 and all(ci.message_index_length == 0 and not ci.message_index_offsets for ci in cis)
        assert [m.log_time for _, _, m in r.iter_messages()] == list(range(500))
        assert r.get_summary().statistics.channel_message_counts == {cid: 500}


# ----------------------------------------------------------------------------- real logs

@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    p = tmp_path_factory.mktemp("sim") / "sim.mcap"
    subprocess.run([PY, "-m", "rtctl", "sim", "paper", "--set", "duration_s=3", "--set", "settle_s=1", "--log", str(p)],
                   check=True, capture_output=True, cwd=ROOT, timeout=300)
    return p


@pytest.fixture(scope="module")
def hil_logs(tmp_path_factory):
    """A lock-step HIL run on a udp_multicast bus of its own (Run: a fresh group and port)."""
    run = Run(tmp_path_factory.mktemp("hil"), "paper", "udp_multicast", sets=["duration_s=2", "settle_s=1"])
    try:
        _, sim = run.wait(timeout=240)
    finally:
        run.kill()
    assert run.ctl_rc == 0 and run.sim_rc == 0 and sim["ended"] == "complete", run.sim_err[-2000:] + run.ctl_err[-2000:]
    return {"rtctl run": run.ctl_log, "firmware-sim": run.sim_log}


def validate_messages(path, every: int = 1) -> dict:
    """Validate the messages of ``path`` against the schemas in the file with a standard
    validator (nothing added to it): every message, or with ``every`` > 1 the first 100 of each
    channel and every ``every``-th after (jsonschema takes ~1 ms a tick record on the CI
    machine). Returns the count validated per schema."""
    n: dict[str, int] = {}
    seen: dict[int, int] = {}
    with open(path, "rb") as f:
        validators = {}
        for sch, ch, msg in make_reader(f).iter_messages(log_time_order=False):
            assert sch.encoding == "jsonschema" and b"null" not in msg.data, (ch.topic, msg.data[:200])
            k = seen[ch.id] = seen.get(ch.id, -1) + 1
            if k >= 100 and k % every:
                continue
            v = validators.get(sch.id)
            if v is None:
                s = json.loads(sch.data)
                jsonschema.Draft202012Validator.check_schema(s)
                v = validators[sch.id] = jsonschema.Draft202012Validator(s)
            doc = json.loads(msg.data)
            if not v.is_valid(doc):
                v.validate(doc)             # raises, with the reason
            n[sch.name] = n.get(sch.name, 0) + 1
    return n


@pytest.mark.process
def test_sim_log_through_both_typescript_readers_and_a_standard_validator(sim_log):
    py = python_view(sim_log)
    assert py["topics"]["/rtctl/tick"] == 1500 and py["topics"]["/sim/truth"] == 1500
    check_message_indexes(sim_log)
    counts = validate_messages(sim_log)
    assert counts["rtctl.Tick"] == 1500 and counts["foxglove.SceneUpdate"] == 1
    (js,) = node_read(sim_log)
    assert_readers_agree(js, py)


@pytest.mark.hil
def test_hil_logs_through_both_typescript_readers_and_a_standard_validator(hil_logs):
    js = node_read(*hil_logs.values())
    for (who, path), got in zip(hil_logs.items(), js):
        py = python_view(path)
        assert py["topics"]["/can/rx"] > 4000 and py["topics"]["/can/tx"] > 4000, who
        assert py["topics"].get("/rtctl/tick" if who == "rtctl run" else "/sim/truth") == 1000, who
        check_message_indexes(path)
        counts = validate_messages(path, every=10)
        assert counts["rtctl.CanFrame"] > 2 * 100 + 2 * 400, who
        assert_readers_agree(got, py)


# ----------------------------------------------------------------------------- rtctl-log reindex

def old_writer_log(path, n=3000, use_chunking=True):
    """A log as the recorder wrote it before message indexes (python-mcap's Writer, every
    index but the message indexes; the same layout as the old ChunkedWriter): ticks and CAN
    frames on their schemas, metadata and an attachment."""
    from test_recorder import tick_tuple
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=32 << 10, compression=CompressionType.ZSTD, use_chunking=use_chunking,
                   index_types=IndexType.ALL & ~IndexType.MESSAGE)
        w.start(profile="rtctl", library="rtctl.recorder")
        w.add_metadata("rtctl", {"source": "sim", "scenario": "old"})
        w.add_attachment(create_time=0, log_time=0, name="terrain.json", media_type="application/json",
                         data=b'{"kind": "constant", "mu": 0.5, "f_r": 0.02}')
        sid = {n: w.register_schema(n, "jsonschema", schemas.schema_bytes(n)) for n in ("rtctl.Tick", "rtctl.CanFrame")}
        tick = w.register_channel("/rtctl/tick", "json", sid["rtctl.Tick"])
        rx = w.register_channel("/can/rx", "json", sid["rtctl.CanFrame"], metadata={"bus": "can0"})
        for k in range(n):
            t = 1_000_000_000 + k * 1_000_000
            w.add_message(tick, t, R.dumps(R.encode_tick(tick_tuple(k))), t + 1, sequence=k)
            w.add_message(rx, t, R.dumps(R.encode_can((k / 1000, 0x123, False, b"\x01\x02"))), t, sequence=7)
        w.finish()


def all_records(path):
    with open(path, "rb") as f:
        r = make_reader(f)
        msgs = [(c.topic, c.metadata, s.name, m.sequence, m.log_time, m.publish_time, m.data)
                for s, c, m in r.iter_messages(log_time_order=False)]
        return msgs, [(m.name, m.metadata) for m in r.iter_metadata()], \
            [(a.name, a.media_type, a.data) for a in r.iter_attachments()]


def test_reindex_rewrites_an_old_log_with_every_index(tmp_path, capsys):
    old, new = tmp_path / "old.mcap", tmp_path / "new.mcap"
    old_writer_log(old)
    with open(old, "rb") as f:
        assert all(ci.message_index_length == 0 for ci in make_reader(f).get_summary().chunk_indexes)
    before = old.read_bytes()
    assert info(str(old))["message_indexes"] is False
    assert cli.main(["info", str(old)]) == 0
    assert f"rtctl-log reindex {old} rewrites it" in capsys.readouterr().out
    assert cli.main(["reindex", str(old), "-o", str(new)]) == 0
    assert "6000 messages" in capsys.readouterr().out
    assert old.read_bytes() == before
    assert all_records(new) == all_records(old)      # every record kept: sequences, both times, data
    assert check_message_indexes(new) == 6000 and info(str(new))["message_indexes"] is True
    if not MISSING:
        js_old, js_new = node_read(old, new)
        assert "without message indexes" in js_old["indexed"]["error"]   # what Foxglove said of old logs
        assert_readers_agree(js_new, python_view(new))
    assert cli.main(["reindex", str(old)]) == 0        # in place
    assert all_records(old) == all_records(new) and check_message_indexes(old) == 6000
    assert not [p for p in os.listdir(tmp_path) if p.endswith(".part")]


def test_reindex_of_truncated_and_unchunked_files(tmp_path):
    full, cut, flat = tmp_path / "full.mcap", tmp_path / "cut.mcap", tmp_path / "flat.mcap"
    old_writer_log(full)
    cut.write_bytes(full.read_bytes()[:len(full.read_bytes()) * 2 // 3])       # the writer killed
    out = tmp_path / "cut-indexed.mcap"
    r = reindex(str(cut), str(out))
    assert r["truncated"] and 0 < r["messages"] < 6000
    msgs = all_records(out)[0]
    assert msgs == all_records(full)[0][:len(msgs)] and len(msgs) == r["messages"]
    assert check_message_indexes(out) == r["messages"] and not info(str(out))["truncated"]
    old_writer_log(flat, n=500, use_chunking=False)    # messages outside chunks: now chunked and indexed
    reindex(str(flat), str(tmp_path / "flat-indexed.mcap"))
    assert all_records(tmp_path / "flat-indexed.mcap") == all_records(flat)
    assert check_message_indexes(tmp_path / "flat-indexed.mcap") == 1000


def test_reindex_never_touches_out_when_it_cannot_succeed(tmp_path, capsys):
    out = tmp_path / "out.mcap"
    out.write_bytes(b"precious")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"\x89MCAP0\r\n" + os.urandom(300))
    assert cli.main(["reindex", str(junk), "-o", str(out)]) == 2
    assert cli.main(["reindex", str(tmp_path / "missing.mcap"), "-o", str(out)]) == 2
    assert out.read_bytes() == b"precious"
    good = tmp_path / "good.mcap"
    old_writer_log(good, n=10)
    capsys.readouterr()
    assert cli.main(["reindex", str(good), "-o", str(tmp_path / "no" / "such" / "dir.mcap")]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("rtctl-log: error: cannot write") and "\n" not in err and "good.mcap" not in err
    assert sorted(os.listdir(tmp_path)) == ["good.mcap", "junk.mcap", "out.mcap"]    # no temporary file left
