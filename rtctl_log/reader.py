"""Streaming, crash-tolerant reader of rtctl MCAP logs, shared by the subcommands.

Why not ``mcap.reader`` alone: (1) a log cut by SIGKILL has no summary or footer, and the
library's readers raise at the cut; this one walks the records and stops cleanly at the last
complete chunk, reporting the file as truncated; (2) speed: a 10-minute 1 kHz log holds millions
of messages, and a ``struct``-based walk over the decompressed chunk that yields only the
wanted topics is several times faster than building a record object per message.
The clean-file ``info`` path reads the summary section through ``mcap.reader``.
"""
from __future__ import annotations

import io
import json
import os
import struct
import sys
import time
from array import array
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.records import Attachment, Channel, Header, Metadata, Schema

try:
    import orjson

    loads: Callable = orjson.loads  # takes memoryviews, no copy
except ImportError:  # pragma: no cover
    orjson = None

    def loads(b):
        return json.loads(bytes(b))

MAGIC = b"\x89MCAP0\r\n"
OUR_TOPICS = {"/rtctl/tick", "/rtctl/stats", "/sim/truth", "/can/rx", "/can/tx", "/can/rejected",
              "/events", "/robot/pose", "/tf", "/reference"}
_REC = struct.Struct("<BQ").unpack_from          # opcode, length
_RECH = struct.Struct("<BQH").unpack_from        # opcode, length, channel id (if a message)
_TIME = struct.Struct("<Q").unpack_from          # log time (message body offset 6)
_CHUNK = struct.Struct("<QQQI").unpack_from      # start, end, uncompressed size, crc
_U32 = struct.Struct("<I").unpack_from
_U64 = struct.Struct("<Q").unpack_from
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 1, 2, 3, 4, 5, 6
OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 9, 12, 15


class LogError(Exception):
    """The file cannot be used (garbage, empty, not MCAP, foreign, truncated beyond repair), or
    does not have what was asked of it (a topic it lacks). The CLI prints it as one line and
    exits 2."""


class CommandError(Exception):
    """The command cannot do its work for a reason that is not the log's: an output path that
    cannot be written, a missing optional package. The CLI prints it as one line and exits 1."""


def replacing(out: str, binary: bool = False):
    """A temporary file beside ``out`` (same directory: ``os.replace`` is then atomic), open for
    writing, so that ``out`` is written only once the whole work has succeeded and is not
    touched before. It has the mode ``out`` has, or a new file's. ``CommandError`` if it cannot
    be made there. Returns ``(file object, temporary path)``; see ``finish_replacing``."""
    import tempfile
    if os.path.isdir(out):
        raise CommandError(f"{out}: is a directory (give a file name)")
    d = os.path.dirname(os.path.abspath(out))
    try:
        fd, tmp = tempfile.mkstemp(dir=d, prefix=f".{os.path.basename(out)}.", suffix=".part")
        try:
            mode = os.stat(out).st_mode & 0o7777
        except FileNotFoundError:
            umask = os.umask(0)
            os.umask(umask)
            mode = 0o666 & ~umask
        os.chmod(tmp, mode)
    except OSError as e:
        raise CommandError(f"cannot write {out}: {e.strerror or e}") from None
    return os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"newline": ""})), tmp


def finish_replacing(fh, tmp: str, out: str | None, ok: bool) -> None:
    """Close ``fh``; ``ok``: move ``tmp`` to ``out`` (``os.replace``), else remove it."""
    try:
        fh.close()
        if ok:
            os.replace(tmp, out)
    except OSError as e:
        ok = False
        raise CommandError(f"cannot write {out}: {e.strerror or e}") from None
    finally:
        if not ok:
            try:
                os.unlink(tmp)
            except FileNotFoundError:
                pass


@dataclass
class TopicInfo:
    topic: str
    schema: str
    encoding: str
    count: int = 0


@dataclass
class LogFile:
    """One pass over the file. Construct with ``open_log``; iterate ``messages()`` once.

    After the pass: ``channels``, ``metadata``, ``attachments``, ``start_ns``/``end_ns``,
    ``truncated`` (no footer: the writer did not close it), ``damaged`` (bytes at the end that
    did not form a complete record or chunk) are filled in."""
    path: str
    size: int
    profile: str = ""
    library: str = ""
    schemas: dict = field(default_factory=dict)      # id -> (name, encoding)
    channels: dict = field(default_factory=dict)     # id -> TopicInfo
    metadata: dict = field(default_factory=dict)     # name -> {str: str}
    attachments: list = field(default_factory=list)  # (name, media_type, bytes)
    start_ns: int | None = None
    end_ns: int | None = None
    chunks: int = 0
    message_indexes: bool | None = None   # every chunk has them (known from a summary only)
    truncated: bool = True
    damaged: bool = False
    done: bool = False
    progress: Callable[[int, int], None] | None = None

    # -- the pass
    def messages(self, topics: Iterable[str] | None = None, max_chunks: int | None = None
                 ) -> Iterator[tuple[str, int, memoryview]]:
        """Yield ``(topic, log_time_ns, data)`` for ``topics`` (all if None) in file order,
        counting every channel's messages on the way (``max_chunks``: stop early, to probe)."""
        want = None if topics is None else set(topics)
        wanted: dict[int, str] = {}
        counts = array("q", [0]) * 65536   # channel id (u16) -> count; cheaper than a dict
        with open(self.path, "rb", buffering=1 << 20) as f:
            f.seek(len(MAGIC))
            dctx = zstandard.ZstdDecompressor()
            last_report = 0.0
            while True:
                pos = f.tell()
                head = f.read(9)
                if len(head) < 9:
                    self.damaged = len(head) > 0
                    break
                op, length = _REC(head)
                if length > self.size:
                    self.damaged = True
                    break
                body = f.read(length)
                if len(body) < length:
                    self.damaged = True
                    break
                try:
                    if op == OP_CHUNK:
                        buf = self._chunk_data(body, dctx)
                        self.chunks += 1
                    elif op in (OP_MESSAGE, OP_SCHEMA, OP_CHANNEL):
                        buf = head + body
                    else:
                        buf = None
                        if op == OP_METADATA:
                            m = Metadata.read(_stream(body))
                            self.metadata[m.name] = dict(m.metadata)
                        elif op == OP_ATTACHMENT:
                            a = Attachment.read(_stream(body))
                            self.attachments.append((a.name, a.media_type, a.data))
                        elif op in (OP_DATA_END, OP_FOOTER):
                            break  # the summary follows; counts come from our own pass
                except Exception:
                    self.damaged = True
                    break
                if buf is not None:
                    yield from self._walk(buf, want, wanted, counts)
                    if self.damaged or (max_chunks is not None and self.chunks >= max_chunks):
                        break
                if self.progress is not None and (now := time.monotonic()) - last_report > 0.2:
                    last_report = now
                    self.progress(pos, self.size)
            # a closed file ends with DataEnd, summary, Footer and the magic
            f.seek(max(self.size - 8, 0))
            self.truncated = f.read(8) != MAGIC
        for cid, info in self.channels.items():
            info.count = counts[cid]
        self.done = True
        if self.progress is not None:
            self.progress(self.size, self.size)

    def records(self) -> Iterator[tuple[int, memoryview]]:
        """Yield ``(opcode, body)`` of every record in file order, those inside chunks in their
        place (the chunk records themselves not), up to DataEnd or the last complete record, as
        ``messages`` walks them (``truncated``, ``damaged``, ``start_ns``/``end_ns`` and
        ``chunks`` are filled in the same way). For rewriting a file whole (``rtctl-log reindex``)."""
        with open(self.path, "rb", buffering=1 << 20) as f:
            f.seek(len(MAGIC))
            dctx = zstandard.ZstdDecompressor()
            while True:
                head = f.read(9)
                if len(head) < 9:
                    self.damaged = len(head) > 0
                    break
                op, length = _REC(head)
                body = f.read(length) if length <= self.size else b""
                if len(body) < length:
                    self.damaged = True
                    break
                if op in (OP_DATA_END, OP_FOOTER):
                    break
                if op != OP_CHUNK:
                    yield op, memoryview(body)
                    continue
                try:
                    buf = self._chunk_data(body, dctx)
                except Exception:
                    self.damaged = True
                    break
                self.chunks += 1
                mv, pos, n = memoryview(buf), 0, len(buf)
                while pos + 9 <= n:
                    op, length = _REC(buf, pos)
                    if pos + 9 + length > n:
                        break
                    yield op, mv[pos + 9:pos + 9 + length]
                    pos += 9 + length
                if pos != n:
                    self.damaged = True
                    break
            f.seek(max(self.size - 8, 0))
            self.truncated = f.read(8) != MAGIC
        self.done = True

    def _chunk_data(self, body: bytes, dctx) -> bytes:
        start, end, usize, _crc = _CHUNK(body, 0)
        n = _U32(body, 28)[0]
        comp = body[32:32 + n].decode()
        p = 32 + n
        rlen = _U64(body, p)[0]
        data = body[p + 8:p + 8 + rlen]
        if len(data) != rlen:
            raise ValueError("short chunk")
        if comp == "zstd":
            data = dctx.decompress(data, max_output_size=usize)
        elif comp == "lz4":
            import lz4.frame
            data = lz4.frame.decompress(data)
        elif comp:
            raise ValueError(f"unknown compression {comp}")
        if self.start_ns is None or start < self.start_ns:
            self.start_ns = start
        if self.end_ns is None or end > self.end_ns:
            self.end_ns = end
        return data

    def _walk(self, buf: bytes, want, wanted: dict, counts) -> Iterator[tuple[str, int, memoryview]]:
        """The hot loop: records inside one chunk (or one top-level record)."""
        mv = memoryview(buf)
        pos, n = 0, len(buf)
        get = wanted.get
        try:
            while pos < n:
                op, length, cid = _RECH(buf, pos)   # raises on a cut record: damaged
                nxt = pos + 9 + length
                if op == OP_MESSAGE:
                    counts[cid] += 1
                    topic = get(cid)
                    if topic is not None:
                        yield topic, _TIME(buf, pos + 15)[0], mv[pos + 31:nxt]
                    pos = nxt
                    continue
                body = pos + 9
                if op == OP_CHANNEL:
                    c = Channel.read(_stream(buf[body:nxt]))
                    sname, senc = self.schemas.get(c.schema_id, ("", ""))
                    self.channels[c.id] = TopicInfo(c.topic, sname, c.message_encoding)
                    if want is None or c.topic in want:
                        wanted[c.id] = c.topic
                elif op == OP_SCHEMA:
                    s = Schema.read(_stream(buf[body:nxt]))
                    self.schemas[s.id] = (s.name, s.encoding)
                pos = nxt
            if pos != n:
                self.damaged = True
        except Exception:  # a garbled record inside a chunk: stop here, keep what we have
            self.damaged = True

    # -- convenience
    @property
    def duration_s(self) -> float:
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def topic_counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for c in self.channels.values():
            out[c.topic] = out.get(c.topic, 0) + c.count
        return out

    def rtctl_meta(self) -> dict:
        return self.metadata.get("rtctl", {})

    def attachment(self, name: str) -> bytes | None:
        for n, _, data in self.attachments:
            if n == name:
                return data
        return None

    def check_ours(self) -> None:
        """Foreign MCAP (no rtctl metadata, profile or topics) -> LogError."""
        if self.profile == "rtctl" or "rtctl" in self.metadata:
            return
        if any(c.topic in OUR_TOPICS for c in self.channels.values()):
            return
        raise LogError(f"{self.path}: foreign MCAP file (no rtctl metadata or topics)")

    def check_recovered(self) -> None:
        """A truncated file from which nothing could be recovered -> LogError."""
        if self.truncated and not any(c.count for c in self.channels.values()):
            raise LogError(f"{self.path}: truncated beyond repair (no complete records after the header)")


def _stream(b) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(bytes(b)))


def open_log(path, progress: bool | None = None) -> LogFile:
    """Check the file is an MCAP with a header and identify it; LogError otherwise.

    ``progress``: True forces a progress bar on stderr, None shows one for big files on a tty.
    """
    path = str(path)
    try:
        size = os.path.getsize(path)
        with open(path, "rb") as f:
            head = f.read(len(MAGIC) + 9)
            if size == 0:
                raise LogError(f"{path}: empty file")
            if head[:len(MAGIC)] != MAGIC:
                raise LogError(f"{path}: not an MCAP file (bad magic)")
            if len(head) < len(MAGIC) + 9:
                raise LogError(f"{path}: truncated beyond repair (no header)")
            op, length = _REC(head, len(MAGIC))
            body = f.read(length) if length < (1 << 20) else b""
            if op != OP_HEADER or len(body) != length:
                raise LogError(f"{path}: truncated beyond repair (bad header)")
            h = Header.read(_stream(body))
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    except LogError:
        raise
    except Exception as e:
        raise LogError(f"{path}: unreadable MCAP header ({type(e).__name__})") from None
    log = LogFile(path=path, size=size, profile=h.profile, library=h.library)
    if log.profile != "rtctl":  # not ours by the header: look at metadata and the first chunk
        probe = LogFile(path=path, size=size, profile=h.profile)
        for _ in probe.messages([], max_chunks=1):
            pass
        probe.check_ours()
    if progress or (progress is None and size > (64 << 20) and sys.stderr.isatty()):
        log.progress = _bar
    return log


def _bar(done: int, total: int) -> None:
    frac = done / total if total else 1.0
    n = int(frac * 30)
    sys.stderr.write(f"\r[{'#' * n}{'.' * (30 - n)}] {frac * 100:5.1f}% of {total / 1e6:.0f} MB")
    if done >= total:
        sys.stderr.write("\n")
    sys.stderr.flush()


# ----------------------------------------------------------------------------- columns

class Columns:
    """Growable float64 columns (array('d')), turned into numpy arrays at the end; the only
    per-message memory a summary keeps."""

    def __init__(self, names: Iterable[str]):
        self.names = list(names)
        self._a = {n: array("d") for n in self.names}
        self.append = [self._a[n].append for n in self.names]

    def arrays(self) -> dict[str, np.ndarray]:
        return {n: np.frombuffer(a, dtype=np.float64) if len(a) else np.zeros(0) for n, a in self._a.items()}


def num(v) -> float:
    """JSON number, or null (older logs) or None (a field left out) -> float (NaN)."""
    return float("nan") if v is None else float(v)
