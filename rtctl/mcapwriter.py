"""A chunked MCAP writer whose per-message cost is one ``struct.pack``.

Why not ``mcap.writer.Writer`` alone: its ``add_message`` builds a ``Message`` dataclass, a
per-channel message index entry and then writes the record field by field through
``RecordBuilder`` (seven Python calls and seeks), the largest single cost of the flight-record
writer (``tools/bench_recorder.py`` compares the two). The recorder's writer thread shares the
GIL with the real-time loop, so that time is taken from the tick's process.

This writer keeps the same interface (``start``, ``register_schema``, ``register_channel``,
``add_metadata``, ``add_attachment``, ``add_message``, ``flush``, ``finish``) and the same file
layout as ``Writer(compression=ZSTD)`` with every index; every record but the messages and their
message indexes is serialized by the ``mcap.records`` classes themselves. Message records are
packed into the open chunk (a bytearray) with one ``struct.pack`` of the fixed header; chunks are
compressed with zstandard (which releases the GIL) when ``flush`` is called or the chunk exceeds
``chunk_size``. Schemas and channels go to the data section when registered (the spec allows
them there or in chunks), so a truncated file has them ahead of any chunk that uses them.

Message indexes: the indexed readers (``@mcap/core``'s ``McapIndexedReader``, which Foxglove and
Lichtblick use) refuse a chunk index without them. Per message the writer appends the log time
and the record's offset in the chunk to its channel's ``array('Q')``, whose bytes are already the
MessageIndex record's entries (little-endian u64 pairs): when the chunk is closed, each channel's
record is a header and one ``tobytes``, written right after the chunk, and the per-channel counts
are the arrays' lengths. No per-message work at close (no dataclass per entry as in python-mcap's
writer), so the GIL is held for microseconds there; the chunk's time range is kept per message,
as before (a pass over the entries at close held it ~50-150 us a 128 kB chunk on a loaded 2-core
machine).
``message_indexes=False`` writes the layout from before (chunk indexes only), for measuring
what the indexes cost and for tests of ``rtctl-log reindex``.

``sliced=True``: a closed chunk is not compressed at once but in pieces of ``COMPRESS_PIECE``
bytes, each a zstd block of one frame, by :meth:`work`, which the owner calls with a deadline
in its idle time (a lock-step loop, while it waits for the other side: no thread). A worker
thread would wake on the core the other process is running on and take it from it for as long
as a whole chunk takes to compress: a stall of the other side. Chunks are written in order;
``flush`` and ``finish`` keep their meaning (``finish`` completes the pending work).
"""
from __future__ import annotations

import collections
import functools
import struct
import sys
import time
import zlib
from array import array
from collections import defaultdict

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (Attachment, AttachmentIndex, Channel, Chunk, ChunkIndex, DataEnd, Footer, Header,
                          Metadata, MetadataIndex, Schema, Statistics, SummaryOffset)
from mcap.writer import MCAP0_MAGIC

__all__ = ["ChunkedWriter"]

# opcode, record length, channel id, sequence, log time, publish time; then the data
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = _MESSAGE.size - 9      # the record's length counts what follows its 9-byte prefix
_MESSAGE_INDEX = struct.Struct("<BQHI")  # opcode, record length, channel id, byte length of the entries
_entries = functools.partial(array, "Q")
_SWAP = sys.byteorder != "little"       # MCAP is little-endian, array('Q') native
# ``sliced``: bytes compressed by one step of work(), a zstd block each: small enough for a
# step to fit in a lock-step wait, large enough that the blocks cost little compression
COMPRESS_PIECE = 8 << 10


class _Compressing:
    """``sliced``: a closed chunk and how far :meth:`ChunkedWriter.work` has compressed it."""

    __slots__ = ("data", "t0", "t1", "index", "flush", "pos", "comp", "parts", "crc")

    def __init__(self, data: bytearray, t0: int, t1: int, index, flush: bool):
        self.data, self.t0, self.t1, self.index, self.flush = data, t0, t1, index, flush   # flush: the stream, once written
        self.pos, self.comp, self.parts, self.crc = 0, None, [], 0


def message_index(entries: dict) -> list[tuple[int, int, bytes]]:
    """A chunk's ``{channel id: array('Q') of (log time, offset in the chunk) pairs}``: per
    channel in order of id, ``(channel id, count, MessageIndex record)``, the entries in the
    order the messages were added (readers sort them). A header and one copy per channel."""
    out = []
    for cid in sorted(entries):
        a = entries[cid]
        if _SWAP:
            a = array("Q", a)
            a.byteswap()
        n = 8 * len(a)
        out.append((cid, len(a) // 2, _MESSAGE_INDEX.pack(Opcode.MESSAGE_INDEX, 6 + n, cid, n) + a.tobytes()))
    return out


class ChunkedWriter:
    """Writes an MCAP file to the binary stream ``stream`` (not closed by ``finish``)."""

    def __init__(self, stream, chunk_size: int = 1 << 20, zstd_level: int = 1, sliced: bool = False,
                 message_indexes: bool = True):
        self._out = stream
        self._chunk_size = int(chunk_size)
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        self._rb = RecordBuilder()
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._counts: defaultdict[int, int] = defaultdict(int)
        self._n_attachments = self._n_metadata = 0
        self._t_first: int | None = None    # over the whole file
        self._t_last = 0
        self._buf = bytearray()             # the open chunk's records (empty: no open chunk)
        self._chunk_t0: int | None = None    # message_indexes=False: tracked per message
        self._chunk_t1 = 0
        # the open chunk's message index: channel id -> (log time, offset in the chunk) pairs
        self._ix: defaultdict[int, array] | None = defaultdict(_entries) if message_indexes else None
        if not message_indexes:
            self.add_message = self._add_message_unindexed      # type: ignore[method-assign]
        # sliced: closed chunks being compressed, oldest first
        self._pending: collections.deque[_Compressing] | None = collections.deque() if sliced else None

    # -- records outside chunks
    def _emit(self) -> None:
        self._out.write(self._rb.end())

    def start(self, profile: str = "", library: str = "rtctl") -> None:
        self._out.write(MCAP0_MAGIC)
        Header(profile=profile, library=library).write(self._rb)
        self._emit()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        schema = self._schemas[sid] = Schema(id=sid, name=name, encoding=encoding, data=data)
        schema.write(self._rb)
        self._emit()
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict | None = None) -> int:
        cid = len(self._channels) + 1
        channel = self._channels[cid] = Channel(id=cid, topic=topic, message_encoding=message_encoding,
                                                schema_id=schema_id, metadata=dict(metadata or {}))
        channel.write(self._rb)
        self._emit()
        return cid

    def add_metadata(self, name: str, data: dict) -> None:
        rb = RecordBuilder()
        Metadata(name=name, metadata=data).write(rb)
        self._metadata_indexes.append(MetadataIndex(offset=self._out.tell(), length=rb.count, name=name))
        self._out.write(rb.end())
        self._n_metadata += 1

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        rb = RecordBuilder()
        Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type,
                   data=data).write(rb)
        self._attachment_indexes.append(AttachmentIndex(
            offset=self._out.tell(), length=rb.count, create_time=create_time, log_time=log_time,
            data_size=len(data), name=name, media_type=media_type))
        self._out.write(rb.end())
        self._n_attachments += 1

    # -- messages
    @property
    def chunk_bytes(self) -> int:
        """Bytes in the open chunk (records and their headers, uncompressed)."""
        return len(self._buf)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        buf = self._buf
        ix = self._ix[channel_id]
        ix.append(log_time)
        ix.append(len(buf))
        buf += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        t0 = self._chunk_t0
        if t0 is None or log_time < t0:
            self._chunk_t0 = log_time
        if log_time > self._chunk_t1:
            self._chunk_t1 = log_time
        if len(buf) > self._chunk_size:
            self._close_chunk()

    def _add_message_unindexed(self, channel_id: int, log_time: int, data: bytes, publish_time: int,
                               sequence: int = 0) -> None:
        """``add_message`` of ``message_indexes=False``: counted per message."""
        buf = self._buf
        buf += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, publish_time)
        buf += data
        self._counts[channel_id] += 1
        t0 = self._chunk_t0
        if t0 is None or log_time < t0:
            self._chunk_t0 = log_time
        if log_time > self._chunk_t1:
            self._chunk_t1 = log_time
        if len(buf) > self._chunk_size:
            self._close_chunk()

    @property
    def pending(self) -> bool:
        """``sliced``: closed chunks are still being compressed (:meth:`work` has more to do)."""
        return bool(self._pending)

    def _close_chunk(self, flush: bool = False) -> None:
        """Hand the open chunk over (to :meth:`work`, or write it now); ``flush``: then flush
        the stream."""
        if self._buf:
            data, t0, t1, index = self._buf, self._chunk_t0, self._chunk_t1, None
            if self._ix is not None:
                index = self._index(self._ix)
                self._ix = defaultdict(_entries)
            self._t_first = t0 if self._t_first is None else min(self._t_first, t0)
            self._t_last = max(self._t_last, t1)
            self._buf, self._chunk_t0, self._chunk_t1 = bytearray(), None, 0
        elif not flush:
            return
        else:
            data = None
        if self._pending is None:
            if data is not None:
                self._write_chunk(self._zstd.compress(data), zlib.crc32(data), len(data), t0, t1, index)
            if flush:
                self._out.flush()
        elif data is not None:
            self._pending.append(_Compressing(data, t0, t1, index, flush))
        elif self._pending:
            self._pending[-1].flush = True  # flush once the last pending chunk is written
        else:
            self._out.flush()

    def _index(self, entries: dict) -> list:
        """``message_index`` of a closed chunk, counted into the file's statistics."""
        index = message_index(entries)
        counts = self._counts
        for cid, n, _ in index:
            counts[cid] += n
        return index

    def work(self, deadline_ns: int, clock=time.perf_counter_ns) -> bool:
        """``sliced``: compress pending chunks, one ``COMPRESS_PIECE`` at a time, until
        ``deadline_ns`` (of ``clock``; at least one piece), and write each one finished, in
        order. Returns True if work remains."""
        pending = self._pending
        flush_block = zstandard.COMPRESSOBJ_FLUSH_BLOCK
        while pending:
            job = pending[0]
            data, pos = job.data, job.pos
            try:
                if job.comp is None:        # one stream at a time: compressobjs share the context
                    job.comp = self._zstd.compressobj(size=len(data))
                if pos < len(data):
                    piece = memoryview(data)[pos:pos + COMPRESS_PIECE]
                    job.parts += (job.comp.compress(piece), job.comp.flush(flush_block))
                    job.crc = zlib.crc32(piece, job.crc)
                    job.pos = pos + len(piece)
                else:
                    job.parts.append(job.comp.flush())
                    pending.popleft()
                    self._write_chunk(b"".join(job.parts), job.crc, len(data), job.t0, job.t1, job.index)
                    if job.flush:
                        self._out.flush()
            except Exception:               # the chunk is lost (the caller counts it), the next goes on
                if pending and pending[0] is job:
                    pending.popleft()
                raise
            if clock() >= deadline_ns:
                break
        return bool(pending)

    def _write_chunk(self, compressed: bytes, crc: int, size: int, t0: int, t1: int, index=None) -> None:
        """The chunk record, then its message indexes (``index`` from ``message_index``), and
        its entry for the summary's chunk index."""
        rb = RecordBuilder()
        Chunk(compression="zstd", data=compressed, message_start_time=t0, message_end_time=t1,
              uncompressed_crc=crc, uncompressed_size=size).write(rb)
        record = rb.end()
        offset = self._out.tell()
        offsets, pos = {}, offset + len(record)
        for cid, _, rec in index or ():
            offsets[cid] = pos
            pos += len(rec)
        self._out.write(record)
        for _, _, r in index or ():
            self._out.write(r)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t0, message_end_time=t1, chunk_start_offset=offset, chunk_length=len(record),
            message_index_offsets=offsets, message_index_length=pos - offset - len(record), compression="zstd",
            compressed_size=len(compressed), uncompressed_size=size))

    def flush(self) -> None:
        """Close the open chunk, write it and flush the stream (to the OS, no fsync); ``sliced``:
        once :meth:`work` has written it and the chunks before it."""
        self._close_chunk(flush=True)

    # -- the end
    def finish(self) -> None:
        """The last chunk, DataEnd, the summary (schemas, channels, statistics, chunk,
        attachment and metadata indexes), summary offsets and the footer."""
        self._close_chunk()
        if self._pending:
            self.work(1 << 62)
        DataEnd(data_section_crc=0).write(self._rb)
        self._emit()
        summary_start = self._out.tell()
        rb = RecordBuilder()
        offsets = []

        def group(opcode, records):
            start = rb.count
            for r in records:
                r.write(rb)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=rb.count - start))

        group(Opcode.SCHEMA, self._schemas.values())
        group(Opcode.CHANNEL, self._channels.values())
        group(Opcode.STATISTICS, [Statistics(
            message_count=sum(self._counts.values()), schema_count=len(self._schemas), channel_count=len(self._channels),
            attachment_count=self._n_attachments, metadata_count=self._n_metadata,
            chunk_count=len(self._chunk_indexes), message_start_time=self._t_first or 0,
            message_end_time=self._t_last, channel_message_counts=dict(self._counts))])
        group(Opcode.CHUNK_INDEX, self._chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, self._attachment_indexes)
        group(Opcode.METADATA_INDEX, self._metadata_indexes)
        summary_offset_start = summary_start + rb.count
        for o in offsets:
            o.write(rb)
        summary = rb.end()
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start),
                         zlib.crc32(summary))
        self._out.write(summary)
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc).write(self._rb)
        self._emit()
        self._out.write(MCAP0_MAGIC)
        self._out.flush()
