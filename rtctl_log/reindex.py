"""`rtctl-log reindex IN [-o OUT]`: rewrite a log with every index.

Logs written before the recorder wrote message indexes have chunk indexes without them, which
the indexed readers (``@mcap/core``'s ``McapIndexedReader``: Foxglove, Lichtblick) refuse; a log
whose writer was killed has no summary at all. This rewrites the file with the same records,
in the same order (schemas, channels, metadata, attachments, every message with its channel,
sequence, log and publish time) through python-mcap's ``Writer`` with every index: zstd chunks,
each followed by its message indexes, and the summary (statistics, chunk, attachment and
metadata indexes). Schema and channel ids are given anew in order of appearance (the same ids in
our logs, whose ids count from 1 in that order). A truncated file keeps what could be read of
it. (python-mcap's writer, not rtctl's faster one: this package depends on mcap alone.)

The new file is written beside OUT (or IN, without ``-o``) under a temporary name and moved
over it only once complete: OUT is not touched if anything fails on the way.
"""
from __future__ import annotations

import os
import struct

from mcap.records import Attachment, Channel, Header, Metadata, Schema

from .reader import (OP_ATTACHMENT, OP_CHANNEL, OP_HEADER, OP_MESSAGE, OP_METADATA, OP_SCHEMA, CommandError,
                     LogError, _stream, finish_replacing, open_log, replacing)

CHUNK_SIZE = 1 << 20
_MSG = struct.Struct("<HIQQ").unpack_from     # channel id, sequence, log time, publish time


def add_arguments(p) -> None:
    p.add_argument("file", help="the log to rewrite")
    p.add_argument("-o", "--output", metavar="OUT", help="write the indexed file here (default: replace FILE "
                   "once the new file is complete)")


def run(args) -> int:
    r = reindex(args.file, args.output)
    note = " (truncated: what could be read of it)" if r["truncated"] else ""
    print(f"{r['output']}\t{r['messages']} messages, {r['channels']} channels{note}")
    return 0


def reindex(path: str, out: str | None = None) -> dict:
    """Rewrite ``path`` with every index to ``out`` (default: ``path`` itself); returns what
    was written."""
    from mcap.writer import CompressionType, Writer

    out = out or path
    log = open_log(path)
    fh, tmp = replacing(out, binary=True)
    ok = False
    n = 0
    try:
        w = Writer(fh, chunk_size=CHUNK_SIZE, compression=CompressionType.ZSTD)
        schemas: dict[int, int] = {0: 0}       # id in the file -> id in the new file (0: no schema)
        channels: dict[int, int] = {}
        started = False
        for op, body in log.records():
            if op == OP_MESSAGE:
                cid, seq, t_log, t_pub = _MSG(body, 0)
                try:
                    w.add_message(channels[cid], t_log, bytes(body[22:]), t_pub, seq)
                except KeyError:
                    raise LogError(f"{path}: a message of channel {cid} before that channel's record") from None
                n += 1
            elif op == OP_HEADER and not started:
                h = Header.read(_stream(body))
                w.start(profile=h.profile, library=h.library)
                started = True
            elif op == OP_SCHEMA:
                s = Schema.read(_stream(body))
                if s.id not in schemas:         # a schema may be repeated (in every chunk)
                    schemas[s.id] = w.register_schema(s.name, s.encoding, s.data)
            elif op == OP_CHANNEL:
                c = Channel.read(_stream(body))
                if c.id not in channels:
                    try:
                        sid = schemas[c.schema_id]
                    except KeyError:
                        raise LogError(f"{path}: channel {c.topic} before its schema's record") from None
                    channels[c.id] = w.register_channel(c.topic, c.message_encoding, sid, dict(c.metadata))
            elif op == OP_METADATA:
                m = Metadata.read(_stream(body))
                w.add_metadata(m.name, dict(m.metadata))
            elif op == OP_ATTACHMENT:
                a = Attachment.read(_stream(body))
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            # the rest (message, chunk, attachment and metadata indexes, statistics, summary
            # offsets) is written anew by the writer
        if log.truncated and not n:     # (open_log has refused a foreign file already)
            raise LogError(f"{path}: truncated beyond repair (no complete message after the header)")
        w.finish()
        fh.flush()
        os.fsync(fh.fileno())
        ok = True
    except OSError as e:
        raise CommandError(f"cannot write {out}: {e.strerror or e}") from None
    finally:
        finish_replacing(fh, tmp, out, ok)
    return {"output": out, "messages": n, "channels": len(channels), "truncated": log.truncated}
